//! MCAP run logs: one JSON channel per topic with a JSON Schema derived from its record type,
//! so that Foxglove opens them, and a reader that keeps everything readable from a log cut
//! short by a kill.
//!
//! # Format
//! - A metadata record named `"safeloop"` holds the [`RunMeta`] (role, config text, plant, ...).
//! - Each topic gets one channel, registered on its first message, with message encoding
//!   `json` and a `jsonschema` schema named [`Record::SCHEMA_NAME`]. A topic carries one record
//!   type; writing another type to it is an error.
//! - `/events` carries [`LogEvent`]s in the standard `foxglove.Log` schema (Foxglove's Log panel).
//!
//! The schemas stay inside what Foxglove's JSON Schema reader accepts (`@foxglove/mcap-support`
//! `parseJsonSchema`): every object has `"type": "object"` and `properties`, a field has one
//! type (no `["object", "null"]`), arrays hold scalars or objects (never arrays), and `oneOf`
//! is only used for numeric constants. Hence two departures from the wire types' own serde
//! form: an absent `Option` field is left out instead of written as `null`, and a
//! [`wire::Command`] is logged as `{"kind": "Empty" | "Input" | "Sequence", "input": [..],
//! "q": .., "inputs": [{"u": [..]}, ..]}` (only the fields of its kind present) instead of the
//! externally tagged enum, whose `"Empty"` string and `[[..]]` sequence Foxglove rejects.
//!
//! # Durability
//! A daemon may be SIGKILLed, and nothing a user recorded may be lost. Chunks are built in
//! memory and written whole (`disable_seeking`), so the file is always a sequence of complete
//! records followed by at most one partial record, which [`read_log`] recognizes. A chunk is
//! written when it reaches [`LogOptions::chunk_size`] (64 KiB), on [`RunLog::flush`], every
//! [`LogOptions::flush_interval_ns`] of log time (0.5 s), and after every event of level
//! [`Level::Warning`] or above; the daemons' log thread also flushes every 100 ms of wall time
//! ([`crate::background::FLUSH_EVERY`]), taking the queued records in batches every 20 ms
//! ([`crate::background::BATCH_EVERY`]). So a SIGKILLed daemon loses at most its last 120 ms
//! of records and what was still queued for the log thread. No
//! `fsync` while running: the page cache survives a killed process, and an `fsync` would stall
//! the loop; [`RunLog::finish`] syncs once at the end.
//!
//! # Compression
//! Chunks are zstd-compressed (only the mcap crate's `zstd` feature is enabled: `lz4` would
//! compile a second C library for nothing Foxglove needs), single-threaded, because the
//! daemons share two cores with the plant and the 64 KiB chunks are too small for threads.
//!
//! # Layout
//! - [`RunLog`] (`writer`): channels, chunks, flushes, events.
//! - The record types (`records`) and their logged forms of the wire types (`repr`).
//! - `schemas`: the JSON Schemas, derived from the record types with `schemars` (only
//!   `foxglove.Log`, Foxglove's own schema, is copied by hand).
//! - [`read_log`] (`reader`): the sequential reader that survives a cut.

mod info;
mod reader;
mod records;
mod repr;
mod schemas;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use info::{LogInfo, SafetyInfo, TopicInfo, summarize};
pub use reader::{LogContents, LoggedMessage, read_log};
pub use records::{
    ActuatorTick, Arrival, ControllerStep, Level, LogEvent, PlantState, Rejections, SessionStart,
    Timestamp, Timing,
};
pub use writer::{Existing, LogOptions, RunLog, stamped_path};

/// The name of the metadata record that holds the [`RunMeta`].
pub const META_NAME: &str = "safeloop";

/// The topic of [`RunLog::event`].
pub const EVENTS_TOPIC: &str = "/events";

/// Wall-clock nanoseconds since the UNIX epoch, the log time of every record (0 before 1970).
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// UTC calendar fields of `ns` nanoseconds since the UNIX epoch: (year, month, day, hour,
/// minute, second, nanosecond).
fn civil(ns: u64) -> (i64, u64, u64, u64, u64, u64, u64) {
    let secs = ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // H. Hinnant's civil_from_days: exact for every day of the proleptic Gregorian calendar.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u64;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u64;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (
        year,
        month,
        day,
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        ns % 1_000_000_000,
    )
}

/// `YYYYMMDDTHHMMSSZ` (ISO 8601 basic, safe in file names) of `ns` since the UNIX epoch, UTC.
pub fn utc_stamp(ns: u64) -> String {
    let (y, mo, d, h, mi, s, _) = civil(ns);
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z")
}

/// `YYYY-MM-DDTHH:MM:SS.mmmZ` (ISO 8601) of `ns` since the UNIX epoch, UTC.
pub fn utc_iso(ns: u64) -> String {
    let (y, mo, d, h, mi, s, n) = civil(ns);
    format!(
        "{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{:03}Z",
        n / 1_000_000
    )
}

/// What went wrong with a run log; every variant names the file or the topic.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// A log to read could not be opened (missing, unreadable): the path given is at fault.
    #[error("{}: cannot open the log: {source}", path.display())]
    Open {
        /// The log file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The log to write already exists and the policy is [`Existing::Refuse`]: nothing a user
    /// recorded is overwritten.
    #[error(
        "{}: the log already exists; choose another path or pass --force to overwrite it",
        path.display()
    )]
    Exists {
        /// The existing file.
        path: PathBuf,
    },
    /// The file could not be created, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The log file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP writer failed (usually an I/O error underneath).
    #[error("{}: {source}", path.display())]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The writer's error.
        source: mcap::McapError,
    },
    /// The file does not start like an MCAP file.
    #[error("{}: not an MCAP file ({reason})", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
    /// A record could not be encoded as JSON.
    #[error("{}: topic {topic}: cannot encode the record as JSON: {source}", path.display())]
    Encode {
        /// The log file.
        path: PathBuf,
        /// The topic written to.
        topic: String,
        /// The encoder's error.
        source: serde_json::Error,
    },
    /// A topic was written with two record types.
    #[error("{}: topic {topic} carries {registered} records, not {requested}", path.display())]
    TopicType {
        /// The log file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The schema the topic was registered with.
        registered: String,
        /// The schema of the rejected record.
        requested: String,
    },
    /// [`LogContents::records`] asked for another type than the topic's schema.
    #[error("{}: topic {topic}, message {index}: schema {found}, expected {expected}", path.display())]
    SchemaMismatch {
        /// The log file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Index of the message among the topic's messages.
        index: usize,
        /// The requested schema.
        expected: String,
        /// The channel's schema.
        found: String,
    },
    /// The background log thread ([`crate::background`]) could not start or panicked.
    #[error("run log thread: {0}")]
    Thread(String),
    /// A logged message does not decode as the requested record type.
    #[error("{}: topic {topic}, message {index}: {source}", path.display())]
    Decode {
        /// The log file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Index of the message among the topic's messages.
        index: usize,
        /// The decoder's error.
        source: serde_json::Error,
    },
}

impl LogError {
    /// The process exit code this error calls for: 2 when the path or the file given is at
    /// fault (missing, existing, not a log, not the expected records), 1 for a runtime failure.
    pub fn exit_code(&self) -> u8 {
        match self {
            LogError::Open { .. }
            | LogError::Exists { .. }
            | LogError::NotMcap { .. }
            | LogError::SchemaMismatch { .. }
            | LogError::Decode { .. } => 2,
            LogError::Io { .. }
            | LogError::Mcap { .. }
            | LogError::Encode { .. }
            | LogError::TopicType { .. }
            | LogError::Thread(_) => 1,
        }
    }
}

/// A type that is logged as JSON messages with a JSON Schema (draft 2020-12).
///
/// The schema must describe the serde representation exactly (the tests check every sample
/// against it) and stay in the subset Foxglove reads (see the module doc). The record types of
/// this module derive theirs from their own definition.
pub trait Record: Serialize + DeserializeOwned {
    /// The schema name of the channel (how Foxglove recognizes its own types).
    const SCHEMA_NAME: &'static str;
    /// The JSON Schema text.
    fn json_schema() -> &'static str;
}

/// The run's metadata: free-form key/value pairs (role, config text, plant, controller,
/// period, session, version, ...), written once as the `"safeloop"` metadata record.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunMeta {
    /// The pairs, sorted by key as MCAP stores them.
    pub entries: BTreeMap<String, String>,
}

impl RunMeta {
    /// Metadata with only `role` (`"actuator"`, `"controller"`, `"plant"`).
    pub fn new(role: impl Into<String>) -> Self {
        Self::default().with("role", role)
    }

    /// Adds or replaces `key`.
    pub fn with(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.insert(key, value);
        self
    }

    /// Adds or replaces `key`.
    pub fn insert(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.entries.insert(key.into(), value.into());
    }

    /// The value of `key`.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.get(key).map(String::as_str)
    }

    /// The role, if set.
    pub fn role(&self) -> Option<&str> {
        self.get("role")
    }
}
