//! Every sample matches its record's JSON Schema, and the schema stays in the subset
//! Foxglove's reader accepts.

use daemon::log::{ControllerStep, Record};
use serde_json::Value;

use super::samples::*;

/// Checks `v` against the keywords our schemas use: type, properties, required, items, enum,
/// oneOf of constants, minimum, maximum. Stricter than JSON Schema in one respect: a property
/// missing from `properties` is an error, so a field added to a record cannot go undocumented.
fn check(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    if let Some(alts) = schema.get("oneOf").and_then(Value::as_array) {
        return if alts.iter().any(|a| a.get("const") == Some(v)) {
            Ok(())
        } else {
            Err(format!("{at}: {v} is none of the oneOf constants"))
        };
    }
    let ty = schema
        .get("type")
        .and_then(Value::as_str)
        .ok_or_else(|| format!("{at}: schema has no single type"))?;
    let ok = match ty {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "number" => v.is_number(),
        "integer" => v.is_u64() || v.is_i64(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        other => return Err(format!("{at}: unexpected schema type {other}")),
    };
    if !ok {
        return Err(format!("{at}: {v} is not of type {ty}"));
    }
    if let Some(min) = schema.get("minimum").and_then(Value::as_f64)
        && v.as_f64().unwrap() < min
    {
        return Err(format!("{at}: {v} < minimum {min}"));
    }
    if let Some(max) = schema.get("maximum").and_then(Value::as_f64)
        && v.as_f64().unwrap() > max
    {
        return Err(format!("{at}: {v} > maximum {max}"));
    }
    if let Some(options) = schema.get("enum").and_then(Value::as_array)
        && !options.contains(v)
    {
        return Err(format!("{at}: {v} not in enum {options:?}"));
    }
    match v {
        Value::Object(map) => {
            let props = schema
                .get("properties")
                .and_then(Value::as_object)
                .ok_or_else(|| format!("{at}: object schema without properties"))?;
            for req in schema
                .get("required")
                .and_then(Value::as_array)
                .into_iter()
                .flatten()
            {
                let req = req.as_str().unwrap();
                if !map.contains_key(req) {
                    return Err(format!("{at}: required property {req} missing"));
                }
            }
            for (k, val) in map {
                let sub = props
                    .get(k)
                    .ok_or_else(|| format!("{at}: property {k} is not in the schema"))?;
                check(sub, val, &format!("{at}.{k}"))?;
            }
        }
        Value::Array(items) => {
            let sub = schema
                .get("items")
                .ok_or_else(|| format!("{at}: array schema without items"))?;
            for (i, item) in items.iter().enumerate() {
                check(sub, item, &format!("{at}[{i}]"))?;
            }
        }
        _ => {}
    }
    Ok(())
}

/// The rules of Foxglove's JSON Schema reader (`parseJsonSchema` in `@foxglove/mcap-support`):
/// a schema it throws on leaves the topic undecodable in Foxglove.
fn foxglove_accepts(schema: &Value, at: &str) -> Result<(), String> {
    if schema.get("type").and_then(Value::as_str) != Some("object") {
        return Err(format!("{at}: not \"type\": \"object\""));
    }
    let props = schema
        .get("properties")
        .and_then(Value::as_object)
        .ok_or_else(|| format!("{at}: no properties"))?;
    for (name, field) in props {
        let at = format!("{at}.{name}");
        if let Some(alts) = field.get("oneOf").and_then(Value::as_array) {
            if !alts
                .iter()
                .all(|a| a.get("const").is_some_and(Value::is_number))
            {
                return Err(format!(
                    "{at}: oneOf alternatives must be numeric constants"
                ));
            }
            continue;
        }
        match field.get("type").and_then(Value::as_str) {
            Some("boolean" | "number" | "integer") => {}
            Some("string") if field.get("contentEncoding").is_none() => {}
            Some("object") => foxglove_accepts(field, &at)?,
            Some("array") => {
                let items = field
                    .get("items")
                    .ok_or_else(|| format!("{at}: no items"))?;
                match items.get("type").and_then(Value::as_str) {
                    Some("boolean" | "number" | "integer") => {}
                    Some("string") if items.get("contentEncoding").is_none() => {}
                    Some("object") => foxglove_accepts(items, &format!("{at}[]"))?,
                    other => return Err(format!("{at}: array items of type {other:?}")),
                }
            }
            other => return Err(format!("{at}: type {other:?}")),
        }
    }
    Ok(())
}

fn schema_of<T: Record>() -> Value {
    let schema: Value = serde_json::from_str(T::json_schema())
        .unwrap_or_else(|e| panic!("{}: schema is not JSON: {e}", T::SCHEMA_NAME));
    assert_eq!(
        schema.get("title").and_then(Value::as_str),
        Some(T::SCHEMA_NAME),
        "schema title"
    );
    schema
}

fn assert_samples_match_schema<T: Record>(samples: &[T]) {
    let schema = schema_of::<T>();
    foxglove_accepts(&schema, T::SCHEMA_NAME).unwrap();
    for (i, s) in samples.iter().enumerate() {
        let v = serde_json::to_value(s).unwrap();
        if let Err(e) = check(&schema, &v, T::SCHEMA_NAME) {
            panic!("sample {i} of {}: {e}\n{v}", T::SCHEMA_NAME);
        }
    }
}

#[test]
fn every_sample_matches_its_schema_and_foxglove_reads_the_schema() {
    assert_samples_match_schema(&plant_states());
    assert_samples_match_schema(&actuator_ticks());
    assert_samples_match_schema(&controller_steps());
    assert_samples_match_schema(&arrivals());
    assert_samples_match_schema(&rejections());
    assert_samples_match_schema(&timings());
    assert_samples_match_schema(&session_starts());
    assert_samples_match_schema(&log_events());
}

#[test]
fn the_checker_rejects_what_it_should() {
    // A checker that accepts everything would make the test above worthless.
    let schema = schema_of::<ControllerStep>();
    let good = serde_json::to_value(&controller_steps()[3]).unwrap();
    check(&schema, &good, "ok").unwrap();
    let mut missing = good.clone();
    missing.as_object_mut().unwrap().remove("solve_us");
    assert!(
        check(&schema, &missing, "m")
            .unwrap_err()
            .contains("solve_us")
    );
    let mut extra = good.clone();
    extra["surprise"] = Value::from(1);
    assert!(
        check(&schema, &extra, "e")
            .unwrap_err()
            .contains("surprise")
    );
    let mut wrong = good.clone();
    wrong["command"]["inputs"][0]["u"][0] = Value::from("x");
    assert!(check(&schema, &wrong, "w").is_err());
    let mut kind = good;
    kind["command"]["kind"] = Value::from("Other");
    assert!(check(&schema, &kind, "k").is_err());
    // And Foxglove's rules reject the wire form of a Command.
    let wire_form: Value = serde_json::from_str(
        r#"{"type":"object","properties":{"inputs":{"type":"array","items":{"type":"array","items":{"type":"number"}}}}}"#,
    )
    .unwrap();
    assert!(foxglove_accepts(&wire_form, "w").is_err());
}

#[test]
fn commands_are_logged_in_the_kind_form() {
    let steps = controller_steps();
    let j = |i: usize| serde_json::to_value(&steps[i]).unwrap()["command"].clone();
    assert_eq!(j(0), serde_json::json!({"kind": "Empty"}));
    assert_eq!(j(1), serde_json::json!({"kind": "Input", "input": [1.5]}));
    assert_eq!(
        j(3),
        serde_json::json!({"kind": "Sequence", "q": 41, "inputs": [{"u": [0.5, -0.5]}, {"u": [0.25, 1.0]}, {"u": []}]})
    );
    // An absent Option is left out, never null.
    let tick = serde_json::to_value(&actuator_ticks()[0]).unwrap();
    assert!(tick.get("uplink").is_none());
    // Inconsistent kind forms do not decode.
    for bad in [
        r#"{"kind": "Empty", "input": [1.0]}"#,
        r#"{"kind": "Input"}"#,
        r#"{"kind": "Sequence", "q": 1}"#,
        r#"{"kind": "Input", "input": [1.0], "extra": 1}"#,
    ] {
        let mut v = serde_json::to_value(&steps[0]).unwrap();
        v["command"] = serde_json::from_str(bad).unwrap();
        assert!(
            serde_json::from_value::<ControllerStep>(v).is_err(),
            "{bad} decoded"
        );
    }
}
