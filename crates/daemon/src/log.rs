//! MCAP run logs: one JSON channel per topic with a hand-written JSON Schema, so that Foxglove
//! opens them, and a reader that keeps everything readable from a log cut short by a kill.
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
//! [`Level::Warning`] or above. So a SIGKILL loses at most the last half second of records. No
//! `fsync` while running: the page cache survives a killed process, and an `fsync` would stall
//! the loop; [`RunLog::finish`] syncs once at the end.
//!
//! # Compression
//! Chunks are zstd-compressed (only the mcap crate's `zstd` feature is enabled: `lz4` would
//! compile a second C library for nothing Foxglove needs), single-threaded, because the
//! daemons share two cores with the plant and the 64 KiB chunks are too small for threads.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read};
use std::panic::Location;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use mcap::records::{MessageHeader, Metadata, Record as McapRecord};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions, Writer};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use wire::{Command, Downlink, RejectCounters, Uplink};

use crate::ticker::LatenessSummary;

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

/// What went wrong with a run log; every variant names the file or the topic.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created, opened, read or written.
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

/// A type that is logged as JSON messages with a JSON Schema (draft 2020-12).
///
/// The schema is hand-written and must describe the serde representation exactly (the tests
/// check every sample against it) and stay in the subset Foxglove reads (see the module doc).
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

/// How a [`RunLog`] cuts chunks; the defaults are what the daemons use.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogOptions {
    /// Target uncompressed chunk size in bytes (a chunk is written once it exceeds this).
    pub chunk_size: u64,
    /// Flush when a message's log time is this much past the last flush.
    pub flush_interval_ns: u64,
    /// Compress chunks with zstd.
    pub compress: bool,
}

impl Default for LogOptions {
    fn default() -> Self {
        Self {
            chunk_size: 64 * 1024,
            flush_interval_ns: 500_000_000,
            compress: true,
        }
    }
}

/// A registered channel: its id, the schema it was registered with, its next sequence number.
#[derive(Debug)]
struct Channel {
    id: u16,
    schema: &'static str,
    sequence: u32,
}

type McapWriter = Writer<NoSeek<BufWriter<File>>>;

/// An MCAP run log being written. Finish it with [`RunLog::finish`]; dropping it finishes it
/// too, ignoring errors.
pub struct RunLog {
    path: PathBuf,
    /// `None` only once finished (or while finishing in `drop`).
    writer: Option<McapWriter>,
    channels: HashMap<String, Channel>,
    /// The `name` of events: the process that logs them.
    name: String,
    options: LogOptions,
    last_flush_ns: Option<u64>,
    /// Reused JSON buffer: a daemon writes several records per step.
    buf: Vec<u8>,
}

impl std::fmt::Debug for RunLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunLog")
            .field("path", &self.path)
            .field("topics", &self.channels.keys().collect::<Vec<_>>())
            .field("finished", &self.writer.is_none())
            .finish()
    }
}

impl RunLog {
    /// Creates (truncates) `path` and writes `meta`, with the default [`LogOptions`].
    pub fn create(path: &Path, meta: &RunMeta) -> Result<RunLog, LogError> {
        Self::create_with(path, meta, LogOptions::default())
    }

    /// Creates (truncates) `path` and writes `meta`, durably before returning.
    pub fn create_with(
        path: &Path,
        meta: &RunMeta,
        options: LogOptions,
    ) -> Result<RunLog, LogError> {
        let file = File::create(path).map_err(|source| LogError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mcap_err = |source| LogError::Mcap {
            path: path.to_owned(),
            source,
        };
        let write_options = WriteOptions::new()
            .compression(options.compress.then_some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size))
            .disable_seeking(true)
            .library(concat!("safeloop-daemon ", env!("CARGO_PKG_VERSION")));
        let mut writer = write_options
            .create(NoSeek::new(BufWriter::new(file)))
            .map_err(mcap_err)?;
        writer
            .write_metadata(&Metadata {
                name: META_NAME.to_owned(),
                metadata: meta.entries.clone(),
            })
            .map_err(mcap_err)?;
        writer.flush().map_err(mcap_err)?;
        Ok(RunLog {
            path: path.to_owned(),
            writer: Some(writer),
            channels: HashMap::new(),
            name: meta.role().unwrap_or("safeloop").to_owned(),
            options,
            last_flush_ns: None,
            buf: Vec::with_capacity(1024),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, source: mcap::McapError) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Appends `rec` to `topic` at `log_time_ns` (see [`now_ns`]), registering the topic's
    /// channel on first use.
    pub fn write<T: Record>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        rec: &T,
    ) -> Result<(), LogError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, rec).map_err(|source| LogError::Encode {
            path: self.path.clone(),
            topic: topic.to_owned(),
            source,
        })?;
        let channel = self.channel(topic, T::SCHEMA_NAME, T::json_schema())?;
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        channel.sequence = channel.sequence.wrapping_add(1);
        let writer = self.writer.as_mut().expect("RunLog used after finish");
        if let Err(e) = writer.write_to_known_channel(&header, &self.buf) {
            return Err(self.mcap_err(e));
        }
        match self.last_flush_ns {
            Some(last) if log_time_ns >= last => {
                if log_time_ns - last >= self.options.flush_interval_ns {
                    self.flush()?;
                    self.last_flush_ns = Some(log_time_ns);
                }
            }
            // The first message starts the flush clock; a wall clock stepped back restarts it.
            _ => self.last_flush_ns = Some(log_time_ns),
        }
        Ok(())
    }

    /// The channel of `topic`, registered with `schema` if new.
    fn channel(
        &mut self,
        topic: &str,
        schema: &'static str,
        text: &str,
    ) -> Result<&mut Channel, LogError> {
        if !self.channels.contains_key(topic) {
            let writer = self.writer.as_mut().expect("RunLog used after finish");
            let registered = writer
                .add_schema(schema, "jsonschema", text.as_bytes())
                .and_then(|schema_id| {
                    writer.add_channel(schema_id, topic, "json", &BTreeMap::new())
                });
            let id = registered.map_err(|e| self.mcap_err(e))?;
            self.channels.insert(
                topic.to_owned(),
                Channel {
                    id,
                    schema,
                    sequence: 0,
                },
            );
        }
        let channel = self.channels.get_mut(topic).expect("inserted above");
        if channel.schema != schema {
            return Err(LogError::TopicType {
                path: self.path.clone(),
                topic: topic.to_owned(),
                registered: channel.schema.to_owned(),
                requested: schema.to_owned(),
            });
        }
        Ok(channel)
    }

    /// Logs a human-readable event on [`EVENTS_TOPIC`] (`foxglove.Log`), naming the caller's
    /// file and line; events of level [`Level::Warning`] and above are flushed at once, since
    /// they are what one reads after a crash.
    #[track_caller]
    pub fn event(&mut self, log_time_ns: u64, level: Level, message: &str) -> Result<(), LogError> {
        self.event_at(log_time_ns, level, message, Location::caller())
    }

    /// [`RunLog::event`] naming `caller` as its source, for wrappers that queue events to
    /// another thread (capture `Location::caller()` in a `#[track_caller]` function there).
    pub fn event_at(
        &mut self,
        log_time_ns: u64,
        level: Level,
        message: &str,
        caller: &'static Location<'static>,
    ) -> Result<(), LogError> {
        let event = LogEvent {
            timestamp: Timestamp::from_ns(log_time_ns),
            level,
            message: message.to_owned(),
            name: self.name.clone(),
            file: caller.file().to_owned(),
            line: caller.line(),
        };
        self.write(EVENTS_TOPIC, log_time_ns, &event)?;
        if level >= Level::Warning {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the open chunk and hands everything to the OS: all records written so far
    /// survive a kill of this process.
    pub fn flush(&mut self) -> Result<(), LogError> {
        let writer = self.writer.as_mut().expect("RunLog used after finish");
        if let Err(e) = writer.flush() {
            return Err(self.mcap_err(e));
        }
        self.last_flush_ns = None;
        Ok(())
    }

    /// Writes the summary section (indexes, statistics) and syncs the file to disk.
    pub fn finish(mut self) -> Result<(), LogError> {
        let mut writer = self.writer.take().expect("RunLog used after finish");
        if let Err(e) = writer.finish() {
            return Err(self.mcap_err(e));
        }
        let file = writer
            .into_inner()
            .into_inner()
            .into_inner()
            .map_err(|e| LogError::Io {
                path: self.path.clone(),
                source: e.into_error(),
            })?;
        file.sync_all().map_err(|source| LogError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        if let Some(mut writer) = self.writer.take() {
            // Best effort: a drop cannot report, and must not panic while unwinding. The
            // BufWriter flushes itself when the writer is dropped.
            let _ = writer.finish();
        }
    }
}

/// Severity of a [`LogEvent`], numbered as `foxglove.LogLevel` (0 = UNKNOWN is not written).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(into = "u8", try_from = "u8")]
pub enum Level {
    /// Diagnostics for developers.
    Debug = 1,
    /// Normal operation (started, connected, finished).
    Info = 2,
    /// Something to look at (a blackout, a missed deadline burst); flushed at once.
    Warning = 3,
    /// The run is degraded (plant link lost, fallback engaged); flushed at once.
    Error = 4,
    /// The daemon stops; flushed at once.
    Fatal = 5,
}

impl From<Level> for u8 {
    fn from(level: Level) -> u8 {
        level as u8
    }
}

impl TryFrom<u8> for Level {
    type Error = String;

    fn try_from(n: u8) -> Result<Self, String> {
        Ok(match n {
            1 => Level::Debug,
            2 => Level::Info,
            3 => Level::Warning,
            4 => Level::Error,
            5 => Level::Fatal,
            _ => return Err(format!("log level {n} is not 1..=5")),
        })
    }
}

/// A point in time as `foxglove.Log` writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Timestamp {
    /// Whole seconds since the UNIX epoch.
    pub sec: u64,
    /// Nanoseconds within the second, 0..=999_999_999.
    pub nsec: u32,
}

impl Timestamp {
    /// From nanoseconds since the UNIX epoch.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the UNIX epoch (saturating).
    pub fn as_ns(&self) -> u64 {
        self.sec
            .saturating_mul(1_000_000_000)
            .saturating_add(u64::from(self.nsec))
    }
}

/// An event on [`EVENTS_TOPIC`], in the standard `foxglove.Log` schema (the Log panel).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct LogEvent {
    /// When it happened.
    pub timestamp: Timestamp,
    /// Severity.
    pub level: Level,
    /// What happened.
    pub message: String,
    /// The process that logged it (the run's role).
    pub name: String,
    /// The source file of the call.
    pub file: String,
    /// The source line of the call.
    pub line: u32,
}

impl Record for LogEvent {
    const SCHEMA_NAME: &'static str = "foxglove.Log";
    fn json_schema() -> &'static str {
        // foxglove-sdk schemas/jsonschema/Log.json, less its optional message_id and lineage.
        r#"{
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
}"#
    }
}

/// The plant's step as the plant process saw it (topic `/plant/state`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct PlantState {
    /// Step index.
    pub step: u64,
    /// Simulated time, `step * period`, in seconds.
    pub time: f64,
    /// True state: violations are judged on it, never on a measurement.
    pub x: Vec<f64>,
    /// Measured state, as handed to the actuator.
    pub x_meas: Vec<f64>,
    /// Input applied during the step.
    pub u: Vec<f64>,
    /// Constrained output y = C x + D u.
    pub y: Vec<f64>,
    /// Whether some row of H y <= h is violated.
    pub violation: bool,
    /// max over rows of (H y - h): negative inside the constraints.
    pub max_excess: f64,
    /// The nonlinear Segway fell (tilt past pi/2) and stopped.
    pub fallen: bool,
}

/// Schema text of a `Vec<f64>` property with a description.
macro_rules! num_array {
    ($desc:literal) => {
        concat!(
            r#"{ "type": "array", "items": { "type": "number" }, "description": ""#,
            $desc,
            r#"" }"#
        )
    };
}

impl Record for PlantState {
    const SCHEMA_NAME: &'static str = "safeloop.PlantState";
    fn json_schema() -> &'static str {
        concat!(
            r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.PlantState",
  "description": "The plant's step as the plant process saw it",
  "type": "object",
  "properties": {
    "step": { "type": "integer", "minimum": 0, "description": "Step index" },
    "time": { "type": "number", "description": "Simulated time (s)" },
    "x": "#,
            num_array!("True state"),
            r#",
    "x_meas": "#,
            num_array!("Measured state"),
            r#",
    "u": "#,
            num_array!("Input applied during the step"),
            r#",
    "y": "#,
            num_array!("Constrained output"),
            r#",
    "violation": { "type": "boolean", "description": "Some row of H y <= h is violated" },
    "max_excess": { "type": "number", "description": "max over rows of H y - h (negative = inside)" },
    "fallen": { "type": "boolean", "description": "The plant fell and stopped" }
  },
  "required": ["step", "time", "x", "x_meas", "u", "y", "violation", "max_excess", "fallen"]
}"#
        )
    }
}

/// Schema text of a logged [`wire::Command`] (see [`command_repr`]).
macro_rules! command_schema {
    () => {
        r#"{
      "type": "object",
      "description": "The command; only the fields of its kind are present",
      "properties": {
        "kind": { "type": "string", "enum": ["Empty", "Input", "Sequence"], "description": "Empty, Input (v_t) or Sequence (U_t, q_t)" },
        "input": { "type": "array", "items": { "type": "number" }, "description": "Input: the reference or input update v_t" },
        "q": { "type": "integer", "minimum": 0, "description": "Sequence: time stamp q_t" },
        "inputs": {
          "type": "array",
          "description": "Sequence: inputs[k] is for step + k",
          "items": {
            "type": "object",
            "properties": { "u": { "type": "array", "items": { "type": "number" } } },
            "required": ["u"]
          }
        }
      },
      "required": ["kind"]
    }"#
    };
}

/// The actuator's step (topic `/actuator/tick`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ActuatorTick {
    /// Step index.
    pub step: u64,
    /// How late the ticker woke for this step.
    pub lateness_us: f64,
    /// Measured state handed to the actuator.
    pub x: Vec<f64>,
    /// The uplink packet accepted for this step, if any (absent from the JSON when none).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "uplink_repr")]
    pub uplink: Option<Uplink>,
    /// Input applied.
    pub u: Vec<f64>,
    /// Actuator status s_t sent on the downlink.
    pub s: Vec<f64>,
    /// The plant process answered in time.
    pub plant_ok: bool,
}

impl Record for ActuatorTick {
    const SCHEMA_NAME: &'static str = "safeloop.ActuatorTick";
    fn json_schema() -> &'static str {
        concat!(
            r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.ActuatorTick",
  "description": "The actuator's step",
  "type": "object",
  "properties": {
    "step": { "type": "integer", "minimum": 0, "description": "Step index" },
    "lateness_us": { "type": "number", "description": "Ticker lateness (us)" },
    "x": "#,
            num_array!("Measured state handed to the actuator"),
            r#",
    "uplink": {
      "type": "object",
      "description": "The uplink packet accepted for this step; absent when none",
      "properties": {
        "step": { "type": "integer", "minimum": 0, "description": "Step the command is for" },
        "command": "#,
            command_schema!(),
            r#"
      },
      "required": ["step", "command"]
    },
    "u": "#,
            num_array!("Input applied"),
            r#",
    "s": "#,
            num_array!("Actuator status"),
            r#",
    "plant_ok": { "type": "boolean", "description": "The plant answered in time" }
  },
  "required": ["step", "lateness_us", "x", "u", "s", "plant_ok"]
}"#
        )
    }
}

/// The controller's step (topic `/controller/step`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ControllerStep {
    /// The step the command is for.
    pub step: u64,
    /// The newest downlink handed to the controller, if any (absent from the JSON when none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub downlink: Option<Downlink>,
    /// Reference.
    pub r: Vec<f64>,
    /// The command computed.
    #[serde(with = "command_repr")]
    pub command: Command,
    /// Solver time (us).
    pub solve_us: f64,
    /// The command was sent (in time).
    pub sent: bool,
    /// The optimization problem was feasible.
    pub feasible: bool,
}

impl Record for ControllerStep {
    const SCHEMA_NAME: &'static str = "safeloop.ControllerStep";
    fn json_schema() -> &'static str {
        concat!(
            r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.ControllerStep",
  "description": "The controller's step",
  "type": "object",
  "properties": {
    "step": { "type": "integer", "minimum": 0, "description": "Step the command is for" },
    "downlink": {
      "type": "object",
      "description": "The newest downlink handed to the controller; absent when none",
      "properties": {
        "step": { "type": "integer", "minimum": 0, "description": "Step of the measurement" },
        "x": "#,
            num_array!("Measured state"),
            r#",
        "u": "#,
            num_array!("Input applied"),
            r#",
        "s": "#,
            num_array!("Actuator status"),
            r#"
      },
      "required": ["step", "x", "u", "s"]
    },
    "r": "#,
            num_array!("Reference"),
            r#",
    "command": "#,
            command_schema!(),
            r#",
    "solve_us": { "type": "number", "description": "Solver time (us)" },
    "sent": { "type": "boolean", "description": "The command was sent" },
    "feasible": { "type": "boolean", "description": "The problem was feasible" }
  },
  "required": ["step", "r", "command", "solve_us", "sent", "feasible"]
}"#
        )
    }
}

/// Whether the packet of a step arrived (topics `/link/uplink`, `/link/downlink`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct Arrival {
    /// Step index.
    pub step: u64,
    /// theta_t (uplink) or gamma_t (downlink).
    pub arrived: bool,
}

impl Record for Arrival {
    const SCHEMA_NAME: &'static str = "safeloop.Arrival";
    fn json_schema() -> &'static str {
        r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.Arrival",
  "description": "Whether the packet of a step arrived in time",
  "type": "object",
  "properties": {
    "step": { "type": "integer", "minimum": 0, "description": "Step index" },
    "arrived": { "type": "boolean", "description": "Arrived in time" }
  },
  "required": ["step", "arrived"]
}"#
    }
}

/// The receive filter's counters (topics `/actuator/rejections`, `/controller/rejections`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct Rejections {
    /// Accepted and rejected datagrams by reason (flattened into this object in the JSON).
    #[serde(flatten)]
    pub counters: RejectCounters,
    /// Datagrams dropped because a queue was full.
    pub overflow: u64,
}

impl Record for Rejections {
    const SCHEMA_NAME: &'static str = "safeloop.Rejections";
    fn json_schema() -> &'static str {
        r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.Rejections",
  "description": "Datagrams accepted and rejected by reason, since the start",
  "type": "object",
  "properties": {
    "accepted": { "type": "integer", "minimum": 0, "description": "Accepted packets" },
    "malformed": { "type": "integer", "minimum": 0, "description": "Not well-formed" },
    "bad_tag": { "type": "integer", "minimum": 0, "description": "Authentication tag mismatch" },
    "other_session": { "type": "integer", "minimum": 0, "description": "Another session" },
    "wrong_kind": { "type": "integer", "minimum": 0, "description": "Kind not for this end" },
    "duplicate": { "type": "integer", "minimum": 0, "description": "Duplicates and replays" },
    "late": { "type": "integer", "minimum": 0, "description": "For a past step" },
    "early": { "type": "integer", "minimum": 0, "description": "For a future step" },
    "overflow": { "type": "integer", "minimum": 0, "description": "Dropped: queue full" }
  },
  "required": ["accepted", "malformed", "bad_tag", "other_session", "wrong_kind", "duplicate", "late", "early", "overflow"]
}"#
    }
}

impl Rejections {
    /// The counters of a receive filter plus the queue overflows.
    pub fn from_counters(counters: &RejectCounters, overflow: u64) -> Self {
        Self {
            counters: *counters,
            overflow,
        }
    }
}

/// The start of a session: the initial condition both sides know (topics
/// `/actuator/session`, `/controller/session`); replay starts a state machine from it.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct SessionStart {
    /// The session id (JSON keeps all 64 bits; Foxglove displays it as a float).
    pub session: u64,
    /// The initial downlink (x_0, u_0, s_0) the session starts from.
    pub initial: Downlink,
}

impl Record for SessionStart {
    const SCHEMA_NAME: &'static str = "safeloop.SessionStart";
    fn json_schema() -> &'static str {
        concat!(
            r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.SessionStart",
  "description": "The start of a session and its initial condition",
  "type": "object",
  "properties": {
    "session": { "type": "integer", "minimum": 0, "description": "Session id" },
    "initial": {
      "type": "object",
      "description": "The initial downlink the session starts from",
      "properties": {
        "step": { "type": "integer", "minimum": 0, "description": "Step of the initial condition" },
        "x": "#,
            num_array!("Initial state"),
            r#",
        "u": "#,
            num_array!("Initial input"),
            r#",
        "s": "#,
            num_array!("Initial actuator status"),
            r#"
      },
      "required": ["step", "x", "u", "s"]
    }
  },
  "required": ["session", "initial"]
}"#
        )
    }
}

/// A daemon's ticker lateness so far (topics `/actuator/timing`, `/controller/timing`).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct Timing {
    /// Which daemon.
    pub role: String,
    /// The ticker's summary (flattened into this object in the JSON).
    #[serde(flatten)]
    pub lateness: LatenessSummary,
}

impl Record for Timing {
    const SCHEMA_NAME: &'static str = "safeloop.Timing";
    fn json_schema() -> &'static str {
        r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "safeloop.Timing",
  "description": "Ticker lateness of a daemon so far",
  "type": "object",
  "properties": {
    "role": { "type": "string", "description": "Which daemon" },
    "count": { "type": "integer", "minimum": 0, "description": "Ticks" },
    "missed": { "type": "integer", "minimum": 0, "description": "Ticks later than the threshold" },
    "missed_fraction": { "type": "number", "description": "missed / count" },
    "threshold_us": { "type": "number", "description": "Missed-deadline threshold (us)" },
    "mean_us": { "type": "number", "description": "Mean lateness (us)" },
    "p50_us": { "type": "number", "description": "Median lateness (us)" },
    "p90_us": { "type": "number", "description": "90th percentile lateness (us)" },
    "p99_us": { "type": "number", "description": "99th percentile lateness (us)" },
    "max_us": { "type": "number", "description": "Maximum lateness (us)" }
  },
  "required": ["role", "count", "missed", "missed_fraction", "threshold_us", "mean_us", "p50_us", "p90_us", "p99_us", "max_us"]
}"#
    }
}

/// [`wire::Command`] as logged: an object with a `kind` and only that kind's fields.
mod command_repr {
    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use wire::Command;

    #[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Eq)]
    enum Kind {
        Empty,
        Input,
        Sequence,
    }

    /// Borrowing form, so that logging a command copies nothing.
    #[derive(Serialize)]
    struct Out<'a> {
        kind: Kind,
        #[serde(skip_serializing_if = "Option::is_none")]
        input: Option<&'a [f64]>,
        #[serde(skip_serializing_if = "Option::is_none")]
        q: Option<u64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        inputs: Option<Rows<'a>>,
    }

    struct Rows<'a>(&'a [Vec<f64>]);

    impl Serialize for Rows<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            #[derive(Serialize)]
            struct Row<'a> {
                u: &'a [f64],
            }
            s.collect_seq(self.0.iter().map(|u| Row { u }))
        }
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct In {
        kind: Kind,
        #[serde(default)]
        input: Option<Vec<f64>>,
        #[serde(default)]
        q: Option<u64>,
        #[serde(default)]
        inputs: Option<Vec<RowIn>>,
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct RowIn {
        u: Vec<f64>,
    }

    pub fn serialize<S: Serializer>(c: &Command, s: S) -> Result<S::Ok, S::Error> {
        let out = match c {
            Command::Empty => Out {
                kind: Kind::Empty,
                input: None,
                q: None,
                inputs: None,
            },
            Command::Input(v) => Out {
                kind: Kind::Input,
                input: Some(v),
                q: None,
                inputs: None,
            },
            Command::Sequence { q, inputs } => Out {
                kind: Kind::Sequence,
                input: None,
                q: Some(*q),
                inputs: Some(Rows(inputs)),
            },
        };
        out.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Command, D::Error> {
        let c = In::deserialize(d)?;
        match (c.kind, c.input, c.q, c.inputs) {
            (Kind::Empty, None, None, None) => Ok(Command::Empty),
            (Kind::Input, Some(v), None, None) => Ok(Command::Input(v)),
            (Kind::Sequence, None, Some(q), Some(rows)) => Ok(Command::Sequence {
                q,
                inputs: rows.into_iter().map(|r| r.u).collect(),
            }),
            (Kind::Empty, ..) => Err(D::Error::custom("an Empty command has no other fields")),
            (Kind::Input, ..) => Err(D::Error::custom("an Input command has exactly `input`")),
            (Kind::Sequence, ..) => Err(D::Error::custom(
                "a Sequence command has exactly `q` and `inputs`",
            )),
        }
    }
}

/// `Option<wire::Uplink>` as logged: the uplink with its command in [`command_repr`] form.
mod uplink_repr {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use wire::{Command, Uplink};

    #[derive(Serialize)]
    struct Out<'a> {
        step: u64,
        command: CommandRef<'a>,
    }

    struct CommandRef<'a>(&'a Command);

    impl Serialize for CommandRef<'_> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            super::command_repr::serialize(self.0, s)
        }
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct In {
        step: u64,
        #[serde(with = "super::command_repr")]
        command: Command,
    }

    pub fn serialize<S: Serializer>(u: &Option<Uplink>, s: S) -> Result<S::Ok, S::Error> {
        match u {
            Some(u) => Out {
                step: u.step,
                command: CommandRef(&u.command),
            }
            .serialize(s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Uplink>, D::Error> {
        Ok(Option::<In>::deserialize(d)?.map(|u| Uplink {
            step: u.step,
            command: u.command,
        }))
    }
}

/// One message read back from a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    /// Its topic.
    pub topic: String,
    /// The schema name of its channel (checked by [`LogContents::records`]).
    pub schema_name: String,
    /// Its log time (ns since the UNIX epoch).
    pub log_time_ns: u64,
    /// The message.
    pub json: serde_json::Value,
}

/// Everything readable from a log, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct LogContents {
    /// The file read.
    pub path: PathBuf,
    /// The `"safeloop"` metadata (empty if the file was cut before it, or is not ours).
    pub meta: RunMeta,
    /// Messages of `json` channels in file order (log order for one writer).
    pub messages: Vec<LoggedMessage>,
    /// The file does not end with a complete MCAP footer: cut short (kill -9, disk full) or
    /// unreadable past some point; `messages` holds everything before that point.
    pub truncated: bool,
    /// Why reading stopped early, when `truncated`.
    pub truncation: Option<String>,
}

impl LogContents {
    /// The messages of `topic`, in file order.
    pub fn topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a LoggedMessage> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    /// The records of `topic` decoded as `T`, with their log times.
    pub fn records<T: Record>(&self, topic: &str) -> Result<Vec<(u64, T)>, LogError> {
        self.topic(topic)
            .enumerate()
            .map(|(index, m)| {
                if m.schema_name != T::SCHEMA_NAME {
                    return Err(LogError::SchemaMismatch {
                        path: self.path.clone(),
                        topic: topic.to_owned(),
                        index,
                        expected: T::SCHEMA_NAME.to_owned(),
                        found: m.schema_name.clone(),
                    });
                }
                let rec = T::deserialize(&m.json).map_err(|source| LogError::Decode {
                    path: self.path.clone(),
                    topic: topic.to_owned(),
                    index,
                    source,
                })?;
                Ok((m.log_time_ns, rec))
            })
            .collect()
    }
}

/// Reads a log sequentially. A file cut short (a daemon killed mid-run) is not an error: it
/// yields every message before the cut, with `truncated` set. A file that is missing, or that
/// does not start with the MCAP magic, is an error naming the path.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let io_err = |source| LogError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = File::open(path).map_err(io_err)?;
    let len = file.metadata().map_err(io_err)?.len();

    let mut magic = Vec::with_capacity(mcap::MAGIC.len());
    (&mut file)
        .take(mcap::MAGIC.len() as u64)
        .read_to_end(&mut magic)
        .map_err(io_err)?;
    let mut contents = LogContents {
        path: path.to_owned(),
        meta: RunMeta::default(),
        messages: Vec::new(),
        truncated: false,
        truncation: None,
    };
    if magic.len() < mcap::MAGIC.len() && mcap::MAGIC.starts_with(&magic) {
        // Killed between creating the file and writing its first bytes.
        contents.truncated = true;
        contents.truncation = Some(format!("the file ends after {} bytes", magic.len()));
        return Ok(contents);
    }
    if magic != mcap::MAGIC {
        return Err(LogError::NotMcap {
            path: path.to_owned(),
            reason: format!("it starts with {magic:02x?}"),
        });
    }

    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_validate_chunk_crcs(true)
            // No record is longer than the file: a cut or damaged length must not allocate more.
            .with_record_length_limit(usize::try_from(len).unwrap_or(usize::MAX)),
    );
    // Schema id -> name; channel id -> (topic, schema name), for json channels only.
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (String, String)> = HashMap::new();
    let mut stop: Option<String> = None;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = file.read(reader.insert(need)).map_err(io_err)?;
                reader.notify_read(n);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(e) => {
                stop = Some(e.to_string());
                break;
            }
        };
        match mcap::parse_record(opcode, data) {
            Ok(McapRecord::Schema { header, .. }) => {
                schemas.insert(header.id, header.name);
            }
            Ok(McapRecord::Channel(c)) => {
                if c.message_encoding == "json" {
                    let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    channels.insert(c.id, (c.topic, schema));
                }
            }
            Ok(McapRecord::Metadata(m)) if m.name == META_NAME => {
                contents.meta = RunMeta {
                    entries: m.metadata,
                };
            }
            Ok(McapRecord::Message { header, data }) => {
                let Some((topic, schema)) = channels.get(&header.channel_id) else {
                    continue;
                };
                match serde_json::from_slice(&data) {
                    Ok(json) => contents.messages.push(LoggedMessage {
                        topic: topic.clone(),
                        schema_name: schema.clone(),
                        log_time_ns: header.log_time,
                        json,
                    }),
                    Err(e) => {
                        stop = Some(format!("a message on {topic} is not JSON: {e}"));
                        break;
                    }
                }
            }
            Ok(_) => {}
            Err(e) => {
                stop = Some(e.to_string());
                break;
            }
        }
    }
    if let Some(reason) = stop {
        contents.truncated = true;
        contents.truncation = Some(reason);
    }
    Ok(contents)
}
