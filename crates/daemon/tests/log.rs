//! Run logs: every record type round-trips and matches its JSON Schema (in the subset Foxglove
//! reads), and a log cut short, at any byte or by SIGKILL, still yields what was flushed.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, EVENTS_TOPIC, Level, LogContents, LogError, LogEvent,
    LogOptions, LoggedMessage, PlantState, Record, Rejections, RunLog, RunMeta, SessionStart,
    Timestamp, Timing, read_log,
};
use daemon::ticker::LatenessSummary;
use serde_json::Value;
use wire::{Command, Downlink, RejectCounters, Uplink};

// ---------------------------------------------------------------------------------------------
// Samples

fn plant_states() -> Vec<PlantState> {
    vec![
        PlantState {
            step: 0,
            time: 0.0,
            x: vec![0.0; 4],
            x_meas: vec![0.0; 4],
            u: vec![0.0],
            y: vec![0.0, 0.0],
            violation: false,
            max_excess: -0.1,
            fallen: false,
        },
        PlantState {
            step: 7,
            time: 0.035,
            x: vec![0.1, -0.2, 1e-300, 3.5e12],
            x_meas: vec![0.1, -0.2, 0.0, 3.5e12],
            u: vec![-11.0],
            y: vec![0.1025, -11.0],
            violation: true,
            max_excess: 0.0025,
            fallen: true,
        },
    ]
}

fn commands() -> Vec<Command> {
    vec![
        Command::Empty,
        Command::Input(vec![1.5]),
        Command::Input(vec![]),
        Command::Sequence {
            q: 41,
            inputs: vec![vec![0.5, -0.5], vec![0.25, 1.0], vec![]],
        },
        Command::Sequence {
            q: 0,
            inputs: vec![],
        },
    ]
}

fn actuator_ticks() -> Vec<ActuatorTick> {
    let mut v = vec![ActuatorTick {
        step: 1,
        lateness_us: 57.25,
        x: vec![0.0, 0.1],
        uplink: None,
        u: vec![0.0],
        s: vec![],
        plant_ok: true,
    }];
    for (i, c) in commands().into_iter().enumerate() {
        v.push(ActuatorTick {
            step: 2 + i as u64,
            lateness_us: 1200.0,
            x: vec![0.5, -0.1],
            uplink: Some(Uplink {
                step: 2 + i as u64,
                command: c,
            }),
            u: vec![1.0],
            s: vec![3.0, 1.0],
            plant_ok: i % 2 == 0,
        });
    }
    v
}

fn controller_steps() -> Vec<ControllerStep> {
    commands()
        .into_iter()
        .enumerate()
        .map(|(i, command)| ControllerStep {
            step: 10 + i as u64,
            downlink: (i % 2 == 1).then(|| Downlink {
                step: 9 + i as u64,
                x: vec![0.1, 0.2, 0.3, 0.4],
                u: vec![0.7],
                s: if i == 3 { vec![2.0, 0.0] } else { vec![] },
            }),
            r: vec![5.0],
            command,
            solve_us: 4800.5,
            sent: i != 2,
            feasible: i != 0,
        })
        .collect()
}

fn arrivals() -> Vec<Arrival> {
    (0..5)
        .map(|k| Arrival {
            step: k,
            arrived: k % 2 == 0,
        })
        .collect()
}

fn rejections() -> Vec<Rejections> {
    vec![
        Rejections::from_counters(&RejectCounters::default(), 0),
        Rejections {
            counters: RejectCounters {
                accepted: 1000,
                malformed: 1,
                bad_tag: 2,
                other_session: 3,
                wrong_kind: 4,
                duplicate: 5,
                late: 6,
                early: 7,
            },
            overflow: 8,
        },
    ]
}

fn timings() -> Vec<Timing> {
    vec![Timing {
        role: "actuator".into(),
        lateness: LatenessSummary {
            count: 12000,
            missed: 3,
            missed_fraction: 0.00025,
            threshold_us: 2500.0,
            mean_us: 80.5,
            p50_us: 60.5,
            p90_us: 110.5,
            p99_us: 400.5,
            max_us: 31000.25,
        },
    }]
}

fn session_starts() -> Vec<SessionStart> {
    vec![SessionStart {
        // Above 2^53: JSON must keep every bit.
        session: 0x17f3_a5c2_9e01_b347,
        initial: Downlink {
            step: 0,
            x: vec![0.0; 4],
            u: vec![0.0],
            s: vec![],
        },
    }]
}

fn log_events() -> Vec<LogEvent> {
    vec![
        LogEvent {
            timestamp: Timestamp::from_ns(1_700_000_000_123_456_789),
            level: Level::Info,
            message: "started".into(),
            name: "actuator".into(),
            file: "src/daemon.rs".into(),
            line: 42,
        },
        LogEvent {
            timestamp: Timestamp { sec: 0, nsec: 0 },
            level: Level::Fatal,
            message: "plant link lost: \"x\"\n\u{e9}".into(),
            name: String::new(),
            file: String::new(),
            line: 0,
        },
    ]
}

// ---------------------------------------------------------------------------------------------
// A small structural JSON Schema checker and Foxglove's rules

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

// ---------------------------------------------------------------------------------------------
// Round trips

fn meta() -> RunMeta {
    RunMeta::new("actuator")
        .with("config", "[loop]\nperiod = \"5ms\"\n# \u{e9}t\u{e9}\n")
        .with("plant", "segway")
        .with("session", "0x17f3a5c29e01b347")
        .with("version", env!("CARGO_PKG_VERSION"))
}

fn write_all<T: Record>(log: &mut RunLog, topic: &str, t0: u64, samples: &[T]) {
    for (i, s) in samples.iter().enumerate() {
        log.write(topic, t0 + i as u64 * 5_000_000, s).unwrap();
    }
}

fn assert_round_trip<T: Record + PartialEq + std::fmt::Debug>(
    c: &LogContents,
    topic: &str,
    t0: u64,
    samples: &[T],
) {
    let got = c.records::<T>(topic).unwrap();
    let want: Vec<(u64, T)> = samples
        .iter()
        .enumerate()
        .map(|(i, s)| (t0 + i as u64 * 5_000_000, s.clone_via_json()))
        .collect();
    assert_eq!(got, want, "topic {topic}");
}

/// Clone through serde, because the record types need not be Clone for the trait.
trait CloneViaJson {
    fn clone_via_json(&self) -> Self;
}

impl<T: Record> CloneViaJson for T {
    fn clone_via_json(&self) -> Self {
        serde_json::from_value(serde_json::to_value(self).unwrap()).unwrap()
    }
}

#[test]
fn every_record_type_and_the_metadata_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let mut log = RunLog::create(&path, &meta()).unwrap();
    write_all(&mut log, "/plant/state", 1_000, &plant_states());
    write_all(&mut log, "/actuator/tick", 2_000, &actuator_ticks());
    write_all(&mut log, "/controller/step", 3_000, &controller_steps());
    write_all(&mut log, "/link/uplink", 4_000, &arrivals());
    write_all(&mut log, "/link/downlink", 4_001, &arrivals());
    write_all(&mut log, "/actuator/rejections", 5_000, &rejections());
    write_all(&mut log, "/controller/timing", 6_000, &timings());
    write_all(&mut log, "/controller/session", 7_000, &session_starts());
    write_all(&mut log, EVENTS_TOPIC, 8_000, &log_events());
    log.finish().unwrap();

    let c = read_log(&path).unwrap();
    assert!(!c.truncated, "{:?}", c.truncation);
    assert_eq!(c.meta, meta());
    assert_round_trip(&c, "/plant/state", 1_000, &plant_states());
    assert_round_trip(&c, "/actuator/tick", 2_000, &actuator_ticks());
    assert_round_trip(&c, "/controller/step", 3_000, &controller_steps());
    assert_round_trip(&c, "/link/uplink", 4_000, &arrivals());
    assert_round_trip(&c, "/link/downlink", 4_001, &arrivals());
    assert_round_trip(&c, "/actuator/rejections", 5_000, &rejections());
    assert_round_trip(&c, "/controller/timing", 6_000, &timings());
    assert_round_trip(&c, "/controller/session", 7_000, &session_starts());
    assert_round_trip(&c, EVENTS_TOPIC, 8_000, &log_events());
    // The samples themselves, not only their JSON images, survive.
    let ticks = c.records::<ActuatorTick>("/actuator/tick").unwrap();
    assert_eq!(
        ticks.into_iter().map(|(_, t)| t).collect::<Vec<_>>(),
        actuator_ticks()
    );
    let steps = c.records::<ControllerStep>("/controller/step").unwrap();
    assert_eq!(
        steps.into_iter().map(|(_, t)| t).collect::<Vec<_>>(),
        controller_steps()
    );
    assert_eq!(
        c.records::<SessionStart>("/controller/session").unwrap()[0]
            .1
            .session,
        0x17f3_a5c2_9e01_b347
    );
    let schema_names: Vec<&str> = c
        .topic("/link/uplink")
        .map(|m| m.schema_name.as_str())
        .collect();
    assert_eq!(schema_names, vec!["safeloop.Arrival"; 5]);
}

#[test]
fn events_name_the_caller_and_the_role() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("events.mcap");
    let mut log = RunLog::create(&path, &RunMeta::new("controller")).unwrap();
    let line = line!() + 1;
    log.event(
        1_500_000_000_000_000_001,
        Level::Warning,
        "blackout of 40 steps",
    )
    .unwrap();
    // What a wrapper that queues events to a thread passes on.
    let elsewhere = std::panic::Location::caller();
    log.event_at(2, Level::Debug, "queued", elsewhere).unwrap();
    log.finish().unwrap();
    let events = read_log(&path)
        .unwrap()
        .records::<LogEvent>(EVENTS_TOPIC)
        .unwrap();
    assert_eq!(events.len(), 2);
    assert_eq!(events[1].1.line, elsewhere.line());
    assert_eq!(events[1].1.level, Level::Debug);
    let (t, e) = &events[0];
    assert_eq!(*t, 1_500_000_000_000_000_001);
    assert_eq!(
        e.timestamp,
        Timestamp {
            sec: 1_500_000_000,
            nsec: 1
        }
    );
    assert_eq!(e.timestamp.as_ns(), *t);
    assert_eq!(e.level, Level::Warning);
    assert_eq!(e.name, "controller");
    assert!(e.file.ends_with("log.rs"), "{}", e.file);
    assert_eq!(e.line, line);
    let raw = &read_log(&path).unwrap().messages[0].json;
    assert_eq!(raw["level"], Value::from(3));
}

#[test]
fn wrong_types_are_errors_naming_the_topic_and_index() {
    /// Claims to be an Arrival but is not: its second message cannot decode as one.
    #[derive(serde::Serialize, serde::Deserialize)]
    struct FakeArrival {
        step: String,
    }
    impl Record for FakeArrival {
        const SCHEMA_NAME: &'static str = "safeloop.Arrival";
        fn json_schema() -> &'static str {
            r#"{"type":"object","properties":{"step":{"type":"string"}}}"#
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("types.mcap");
    let mut log = RunLog::create(&path, &RunMeta::new("test")).unwrap();
    log.write("/link/uplink", 1, &arrivals()[0]).unwrap();
    log.write("/link/uplink", 2, &FakeArrival { step: "two".into() })
        .unwrap();
    let e = log.write("/link/uplink", 3, &timings()[0]).unwrap_err();
    assert!(matches!(e, LogError::TopicType { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("/link/uplink") && msg.contains("safeloop.Timing"),
        "{msg}"
    );
    log.finish().unwrap();

    let c = read_log(&path).unwrap();
    let e = c.records::<Arrival>("/link/uplink").unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, LogError::Decode { index: 1, .. }), "{msg}");
    assert!(
        msg.contains("/link/uplink") && msg.contains("message 1"),
        "{msg}"
    );
    assert!(msg.contains("types.mcap"), "{msg}");
    let e = c.records::<Timing>("/link/uplink").unwrap_err();
    assert!(
        matches!(e, LogError::SchemaMismatch { index: 0, .. }),
        "{e}"
    );
    // A topic that was never written is simply empty.
    assert!(c.records::<Arrival>("/nope").unwrap().is_empty());
}

#[test]
fn bad_files_are_errors_naming_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let e = read_log(&missing).unwrap_err();
    assert!(matches!(e, LogError::Io { .. }));
    assert!(e.to_string().contains("missing.mcap"), "{e}");

    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "this is a text file, not a log\n").unwrap();
    let e = read_log(&text).unwrap_err();
    assert!(matches!(e, LogError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("notes.mcap"), "{e}");

    let unwritable = dir.path().join("no-such-dir").join("run.mcap");
    let e = RunLog::create(&unwritable, &RunMeta::new("x")).unwrap_err();
    assert!(e.to_string().contains("no-such-dir"), "{e}");

    // MCAP magic followed by garbage: nothing readable, reported as cut short, no panic.
    let garbage = dir.path().join("garbage.mcap");
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.extend((0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    std::fs::write(&garbage, &bytes).unwrap();
    let c = read_log(&garbage).unwrap();
    assert!(c.truncated && c.messages.is_empty());
}

#[test]
fn dropping_a_log_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.mcap");
    {
        let mut log = RunLog::create(&path, &meta()).unwrap();
        write_all(&mut log, "/link/uplink", 0, &arrivals());
    }
    let c = read_log(&path).unwrap();
    assert!(!c.truncated, "{:?}", c.truncation);
    assert_eq!(c.records::<Arrival>("/link/uplink").unwrap().len(), 5);
}

// ---------------------------------------------------------------------------------------------
// Durability

/// A log of a few hundred mixed messages in many small chunks.
fn write_mixed(path: &Path, options: LogOptions) -> usize {
    let mut log = RunLog::create_with(path, &meta(), options).unwrap();
    let mut n = 0;
    for k in 0..30u64 {
        let t = k * 5_000_000;
        for s in plant_states() {
            log.write("/plant/state", t, &PlantState { step: k, ..s })
                .unwrap();
            n += 1;
        }
        for a in actuator_ticks() {
            log.write("/actuator/tick", t, &ActuatorTick { step: k, ..a })
                .unwrap();
            n += 1;
        }
        log.write(
            "/link/uplink",
            t,
            &Arrival {
                step: k,
                arrived: k % 3 != 0,
            },
        )
        .unwrap();
        n += 1;
        if k % 10 == 0 {
            log.event(t, Level::Info, &format!("step {k}")).unwrap();
            n += 1;
        }
    }
    log.finish().unwrap();
    n
}

#[test]
fn a_log_cut_at_any_byte_yields_a_prefix() {
    let dir = tempfile::tempdir().unwrap();
    for (name, compress) in [("zstd", true), ("plain", false)] {
        let path = dir.path().join(format!("full-{name}.mcap"));
        let n = write_mixed(
            &path,
            LogOptions {
                chunk_size: 2048,
                compress,
                ..LogOptions::default()
            },
        );
        let full = read_log(&path).unwrap();
        assert!(!full.truncated, "{name}: {:?}", full.truncation);
        assert_eq!(full.messages.len(), n);
        let bytes = std::fs::read(&path).unwrap();
        let cut_path = dir.path().join(format!("cut-{name}.mcap"));
        let mut last_count = 0;
        let mut partial = 0;
        for cut in (0..bytes.len()).step_by(97) {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let c = read_log(&cut_path).unwrap_or_else(|e| panic!("{name}: cut at {cut}: {e}"));
            assert!(
                c.truncated,
                "{name}: cut at {cut} of {} not flagged",
                bytes.len()
            );
            assert!(c.truncation.is_some());
            let got = c.messages.len();
            assert!(got <= n, "{name}: cut at {cut}: {got} messages of {n}");
            assert_eq!(
                c.messages[..],
                full.messages[..got],
                "{name}: cut at {cut}: not a prefix"
            );
            assert!(
                got >= last_count,
                "{name}: cut at {cut}: fewer messages than a shorter cut"
            );
            last_count = got;
            if got > 0 {
                assert_eq!(c.meta, meta(), "{name}: cut at {cut}: metadata lost");
            }
            if got > 0 && got < n {
                partial += 1;
            }
        }
        // Small chunks: most cuts fall after some complete chunk and before the last.
        assert!(
            partial > 10,
            "{name}: only {partial} cuts gave a partial log"
        );
        assert!(
            last_count >= n * 9 / 10,
            "{name}: the last cut kept {last_count} of {n}"
        );
    }
}

#[test]
fn flushes_happen_every_half_second_of_log_time() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flush.mcap");
    let mut log = RunLog::create(&path, &meta()).unwrap();
    let len = || std::fs::metadata(&path).unwrap().len();
    let after_create = len();
    let copy_and_read = || -> Vec<LoggedMessage> {
        let copy = dir.path().join("copy.mcap");
        std::fs::copy(&path, &copy).unwrap();
        let c = read_log(&copy).unwrap();
        assert!(c.truncated);
        assert_eq!(c.meta, meta(), "metadata is on disk from the start");
        c.messages
    };
    // 0.4 s of log time in small records: still in the open chunk.
    for k in 0..5u64 {
        log.write(
            "/link/uplink",
            k * 100_000_000,
            &Arrival {
                step: k,
                arrived: true,
            },
        )
        .unwrap();
    }
    assert_eq!(
        len(),
        after_create,
        "a chunk was written before the flush interval"
    );
    assert!(copy_and_read().is_empty());
    // The record at 0.5 s triggers the flush, and everything so far is on disk.
    log.write(
        "/link/uplink",
        500_000_000,
        &Arrival {
            step: 5,
            arrived: true,
        },
    )
    .unwrap();
    assert!(len() > after_create);
    assert_eq!(copy_and_read().len(), 6);
    // An explicit flush writes the rest.
    log.write(
        "/link/uplink",
        500_000_001,
        &Arrival {
            step: 6,
            arrived: false,
        },
    )
    .unwrap();
    log.flush().unwrap();
    assert_eq!(copy_and_read().len(), 7);
    // A warning is flushed at once.
    log.event(500_000_002, Level::Warning, "look").unwrap();
    assert_eq!(copy_and_read().len(), 8);
    log.finish().unwrap();
}

const CHILD_ENV: &str = "SAFELOOP_TEST_KILLED_LOG";
const FLUSHED: u64 = 300;
const FLUSHED_MARKER: &str = "SAFELOOP-CHILD-FLUSHED";

/// Not a test of its own: the body of the child process that
/// `a_sigkilled_writer_keeps_what_it_flushed` spawns and kills. Without the variable it does
/// nothing.
#[test]
fn sigkilled_writer_child() {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut log = RunLog::create(Path::new(&path), &RunMeta::new("killed-child")).unwrap();
    // 1 us of log time apart: only the explicit flush below writes them.
    for k in 0..FLUSHED {
        log.write(
            "/link/uplink",
            k * 1_000,
            &Arrival {
                step: k,
                arrived: k % 3 != 0,
            },
        )
        .unwrap();
    }
    log.event(FLUSHED * 1_000, Level::Warning, "about to be killed")
        .unwrap();
    // libtest prints "test name ... " without a newline first: the marker ends that line.
    println!("{FLUSHED_MARKER}");
    // Keep writing (unflushed) until killed; give up after a minute.
    let give_up = Instant::now() + Duration::from_secs(60);
    let mut k = FLUSHED;
    while Instant::now() < give_up {
        log.write(
            "/link/uplink",
            k * 1_000,
            &Arrival {
                step: k,
                arrived: true,
            },
        )
        .unwrap();
        k += 1;
        std::thread::sleep(Duration::from_micros(200));
    }
    std::process::abort();
}

#[test]
fn a_sigkilled_writer_keeps_what_it_flushed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = Process::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "sigkilled_writer_child",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.ends_with(FLUSHED_MARKER) {
                let _ = tx.send(());
            }
        }
    });
    let flushed = rx.recv_timeout(Duration::from_secs(60));
    // Let it write some unflushed records first, so the kill lands mid-chunk.
    std::thread::sleep(Duration::from_millis(50));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    flushed.expect("the child never reported its flush");

    let c = read_log(&path).unwrap();
    assert!(
        c.truncated,
        "a killed writer cannot have written the footer"
    );
    assert_eq!(c.meta, RunMeta::new("killed-child"));
    let arrivals = c.records::<Arrival>("/link/uplink").unwrap();
    assert!(
        arrivals.len() as u64 >= FLUSHED,
        "only {} arrivals survived",
        arrivals.len()
    );
    for (i, (t, a)) in arrivals.iter().enumerate() {
        assert_eq!(a.step, i as u64, "not a prefix");
        assert_eq!(*t, i as u64 * 1_000);
    }
    let events = c.records::<LogEvent>(EVENTS_TOPIC).unwrap();
    assert_eq!(events.len(), 1);
    assert_eq!(events[0].1.message, "about to be killed");
    assert_eq!(events[0].1.name, "killed-child");
}
