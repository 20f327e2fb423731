//! The sequential reader: everything before a cut, and the cut itself reported.

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use mcap::records::Record as McapRecord;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::{LogError, META_NAME, Record, RunMeta};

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
    let mut file = File::open(path).map_err(|source| LogError::Open {
        path: path.to_owned(),
        source,
    })?;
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
