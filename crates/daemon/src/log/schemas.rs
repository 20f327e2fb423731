//! The JSON Schemas of the records: derived from the record types with `schemars`, inlined
//! into one self-contained object per record so that Foxglove reads them (see the module doc
//! of [`crate::log`]).
//!
//! The wire and ticker types a record embeds have no `JsonSchema` of their own (their crates do
//! not depend on `schemars`), so their logged form is described here by a mirror struct with
//! the same fields; the tests fail if a mirror misses a field, since every property of a sample
//! must be in its schema.

use schemars::JsonSchema;
use schemars::generate::SchemaSettings;
use serde_json::Value;

/// The schema of `T`, titled `name`, as JSON text.
pub(super) fn derived<T: JsonSchema>(name: &str) -> String {
    let mut schema = SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator()
        .into_root_schema_for::<T>();
    schema.insert("title".into(), name.into());
    let mut value = schema.to_value();
    drop_null_defaults(&mut value);
    serde_json::to_string_pretty(&value).expect("a schema is JSON")
}

/// Removes `"default": null`, which schemars writes for a `#[serde(default)]` `Option` field
/// described by its inner type: the field is left out when absent, never `null`.
fn drop_null_defaults(v: &mut Value) {
    match v {
        Value::Object(map) => {
            if map.get("default").is_some_and(Value::is_null) {
                map.remove("default");
            }
            map.values_mut().for_each(drop_null_defaults);
        }
        Value::Array(items) => items.iter_mut().for_each(drop_null_defaults),
        _ => {}
    }
}

/// Implements [`Record`](super::Record) for a record type with a derived schema, generated on
/// first use.
macro_rules! derived_record {
    ($t:ty, $name:literal) => {
        impl $crate::log::Record for $t {
            const SCHEMA_NAME: &'static str = $name;
            fn json_schema() -> &'static str {
                static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
                TEXT.get_or_init(|| $crate::log::schemas::derived::<$t>($name))
            }
        }
    };
}
pub(super) use derived_record;

/// A [`wire::Downlink`]: the measurement (x_t, u_t, s_t) of one step.
// Mirrors only describe: they are never built.
#[allow(dead_code)]
#[derive(JsonSchema)]
pub(super) struct DownlinkSchema {
    /// Step of the measurement.
    step: u64,
    /// Measured state.
    x: Vec<f64>,
    /// Input applied.
    u: Vec<f64>,
    /// Actuator status.
    s: Vec<f64>,
}

/// A [`wire::RejectCounters`]: datagrams accepted and rejected by reason.
#[allow(dead_code)]
#[derive(JsonSchema)]
pub(super) struct RejectCountersSchema {
    /// Accepted packets.
    accepted: u64,
    /// Not well-formed.
    malformed: u64,
    /// Authentication tag mismatch.
    bad_tag: u64,
    /// Another session.
    other_session: u64,
    /// Kind not for this end.
    wrong_kind: u64,
    /// Duplicates and replays.
    duplicate: u64,
    /// For a past step.
    late: u64,
    /// For a future step.
    early: u64,
    /// Numbers outside the design's dimensions or magnitudes.
    invalid: u64,
    /// Downlinks of a session without a matching hello.
    unverified: u64,
}

/// A [`crate::ticker::LatenessSummary`]: a ticker's lateness so far.
#[allow(dead_code)]
#[derive(JsonSchema)]
pub(super) struct LatenessSchema {
    /// Ticks.
    count: u64,
    /// Ticks later than the threshold.
    missed: u64,
    /// missed / count.
    missed_fraction: f64,
    /// Missed-deadline threshold (us).
    threshold_us: f64,
    /// Mean lateness (us).
    mean_us: f64,
    /// Median lateness (us).
    p50_us: f64,
    /// 90th percentile lateness (us).
    p90_us: f64,
    /// 99th percentile lateness (us).
    p99_us: f64,
    /// Maximum lateness (us).
    max_us: f64,
}

/// `foxglove.Log`, Foxglove's own schema (foxglove-sdk `schemas/jsonschema/Log.json`, less its
/// optional `message_id` and `lineage`): copied, not derived, because Foxglove's Log panel
/// knows the type by this exact schema, levels as numbered constants included.
pub(super) const FOXGLOVE_LOG: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "foxglove.Log",
  "description": "A log message",
  "type": "object",
  "properties": {
    "timestamp": {
      "type": "object",
      "title": "time",
      "properties": {
        "sec": { "type": "integer", "minimum": 0 },
        "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 }
      },
      "required": ["sec", "nsec"],
      "description": "Timestamp of log message"
    },
    "level": {
      "title": "foxglove.LogLevel",
      "description": "Log level",
      "oneOf": [
        { "title": "UNKNOWN", "const": 0, "description": "Unknown log level" },
        { "title": "DEBUG", "const": 1, "description": "Debug log level" },
        { "title": "INFO", "const": 2, "description": "Info log level" },
        { "title": "WARNING", "const": 3, "description": "Warning log level" },
        { "title": "ERROR", "const": 4, "description": "Error log level" },
        { "title": "FATAL", "const": 5, "description": "Fatal log level" }
      ]
    },
    "message": { "type": "string", "description": "Log message" },
    "name": { "type": "string", "description": "Process or node name" },
    "file": { "type": "string", "description": "Filename" },
    "line": { "type": "integer", "minimum": 0, "description": "Line number in the file" }
  },
  "required": ["timestamp", "level", "message", "name", "file", "line"]
}"#;
