//! The MCAP writer: one channel per topic, chunks written whole, flushes by size, time and
//! event level.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::panic::Location;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions, Writer};

use super::records::{Level, LogEvent, Timestamp};
use super::{EVENTS_TOPIC, LogError, META_NAME, Record, RunMeta};

/// How a [`RunLog`] cuts chunks; the defaults are what the daemons use.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogOptions {
    /// Target uncompressed chunk size in bytes (a chunk is written once it exceeds this).
    pub chunk_size: u64,
    /// Flush when a message's log time is this much past the last flush.
    pub flush_interval_ns: u64,
    /// Compress chunks with zstd.
    pub compress: bool,
    /// What to do when the file already exists.
    pub existing: Existing,
}

/// What [`RunLog::create_with`] does when the log file already exists. Nothing a user recorded
/// is lost unless they ask for it: the default refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Existing {
    /// Fail with [`LogError::Exists`] (the CLI: the user is there to choose).
    #[default]
    Refuse,
    /// Write next to it under a UTC-stamped name ([`stamped_path`]): a restarted daemon keeps
    /// the crashed run's log and its own.
    Rename,
    /// Truncate it (only on the user's explicit request, e.g. `--force`).
    Overwrite,
}

impl Default for LogOptions {
    fn default() -> Self {
        Self {
            chunk_size: 64 * 1024,
            flush_interval_ns: 500_000_000,
            compress: true,
            existing: Existing::Refuse,
        }
    }
}

/// Opens the file to write under `policy`; `create_new` makes "does it exist" and "create it"
/// one step, so two processes starting at once cannot both take the same name.
fn open_new(path: &Path, policy: Existing) -> Result<(File, PathBuf), LogError> {
    let io = |path: &Path, source| LogError::Io {
        path: path.to_owned(),
        source,
    };
    if policy == Existing::Overwrite {
        return File::create(path)
            .map(|f| (f, path.to_owned()))
            .map_err(|e| io(path, e));
    }
    let mut candidate = path.to_owned();
    for attempt in 0..1000u32 {
        match File::options()
            .write(true)
            .create_new(true)
            .open(&candidate)
        {
            Ok(f) => return Ok((f, candidate)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                if policy == Existing::Refuse {
                    return Err(LogError::Exists { path: candidate });
                }
                candidate = stamped_path(path, &super::utc_stamp(super::now_ns()), attempt);
            }
            Err(e) => return Err(io(&candidate, e)),
        }
    }
    Err(LogError::Exists { path: candidate })
}

/// `dir/stem-STAMP.ext` for `dir/stem.ext` (`-STAMP-N` for the `attempt` >= 1st clash), the
/// name a log takes when its configured name is taken.
pub fn stamped_path(path: &Path, stamp: &str, attempt: u32) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "log".to_owned());
    let mut name = format!("{stem}-{stamp}");
    if attempt > 0 {
        name.push_str(&format!("-{attempt}"));
    }
    if let Some(ext) = path.extension() {
        name.push('.');
        name.push_str(&ext.to_string_lossy());
    }
    path.with_file_name(name)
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
    /// Creates `path` and writes `meta`, with the default [`LogOptions`] (an existing file is
    /// refused).
    pub fn create(path: &Path, meta: &RunMeta) -> Result<RunLog, LogError> {
        Self::create_with(path, meta, LogOptions::default())
    }

    /// Creates the log and writes `meta`, durably before returning. The file is `path`, or a
    /// stamped name next to it when `path` exists and `options.existing` says
    /// [`Existing::Rename`]; [`RunLog::path`] tells which.
    pub fn create_with(
        path: &Path,
        meta: &RunMeta,
        options: LogOptions,
    ) -> Result<RunLog, LogError> {
        let (file, path) = open_new(path, options.existing)?;
        let path = path.as_path();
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

    /// Appends `rec` to `topic` at `log_time_ns` (see [`now_ns`](super::now_ns)), registering
    /// the topic's channel on first use.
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
