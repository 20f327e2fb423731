//! What the three daemon shells share: their error type and exit codes, the `[log]` section,
//! key loading, the run log on its own thread, the stop flag, and the `main` of each binary.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};
use wire::Key;

use crate::background::Background;
use crate::config::{ConfigError, resolve_relative};
use crate::log::{Existing, Level, LogError, LogOptions, Record, RunLog, RunMeta, now_ns};
use crate::plant_link::LinkError;

/// Everything that stops a daemon; each variant names the field or resource at fault.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// The configuration file could not be read or parsed.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A field parsed but its value is unusable.
    #[error("{path}: key `{field}`: {reason}")]
    Field {
        /// The configuration file.
        path: String,
        /// The dotted key (`controller.reference`), or the command-line flag.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The key file could not be read or holds no key.
    #[error("network.key_file `{path}`")]
    Key {
        /// The key file.
        path: String,
        /// Why.
        #[source]
        source: wire::KeyError,
    },
    /// A socket could not be opened or used.
    #[error("{what} {addr}")]
    Socket {
        /// Which socket.
        what: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The iceoryx2 link between the actuator and the plant (including: no plant answers).
    #[error("plant link")]
    PlantLink(#[from] LinkError),
    /// The run log could not be written.
    #[error("log")]
    Log(#[from] LogError),
    /// A thread could not be started.
    #[error("cannot start the {what} thread")]
    Thread {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The SIGINT/SIGTERM handler could not be installed.
    #[error("cannot install the SIGINT/SIGTERM handler")]
    Signal(#[from] ctrlc::Error),
    /// The summary could not be written to stdout.
    #[error("cannot write the summary")]
    Output(#[source] std::io::Error),
    /// The controller refused the actuator's session: the two configurations disagree.
    #[error("handshake refused")]
    Refused(#[source] governor::node::NodeError),
    /// Another plant runs on this service (it holds the service's lock file).
    #[error(
        "service `{service}` is already served by another safeloop-plant (pid {pid}, lock {path}): one plant per service"
    )]
    ServiceBusy {
        /// The service.
        service: String,
        /// The pid the holder wrote into the lock file.
        pid: String,
        /// The lock file.
        path: String,
    },
    /// The service's lock file cannot be created or locked.
    #[error("lock file {path}")]
    Lock {
        /// The lock file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The lock directory or lock file is unsafe to write (another user could own or redirect
    /// it): refused rather than written through.
    #[error("refusing lock path {path}: {reason}")]
    LockRefused {
        /// The directory or file refused.
        path: String,
        /// Why.
        reason: String,
    },
}

impl ShellError {
    /// 2 when the user's input is at fault (configuration, field, key, service name), 1 for a
    /// runtime failure (socket, log write, plant link, thread, signal handler, output).
    pub fn exit_code(&self) -> u8 {
        match self {
            ShellError::Config(_)
            | ShellError::Field { .. }
            | ShellError::Key { .. }
            | ShellError::Refused(_)
            | ShellError::ServiceBusy { .. }
            | ShellError::LockRefused { .. } => 2,
            // An invalid service name is written in the configuration (or on the command line).
            ShellError::PlantLink(LinkError::ServiceName { .. }) => 2,
            ShellError::Socket { .. }
            | ShellError::PlantLink(_)
            | ShellError::Log(_)
            | ShellError::Thread { .. }
            | ShellError::Signal(_)
            | ShellError::Output(_)
            | ShellError::Lock { .. } => 1,
        }
    }
}

/// A [`ShellError::Field`] for the configuration file `origin`.
pub fn field(origin: &Path, field: &'static str, reason: impl Into<String>) -> ShellError {
    ShellError::Field {
        path: origin.display().to_string(),
        field,
        reason: reason.into(),
    }
}

/// `[log]`: where the run log goes.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LogSection {
    /// The MCAP file to write, relative to the configuration file.
    pub path: PathBuf,
}

/// The log path of an optional `[log]` section, resolved against the configuration file.
pub fn log_path(origin: &Path, log: Option<&LogSection>) -> Option<PathBuf> {
    log.map(|l| resolve_relative(origin, &l.path))
}

/// `--log PATH` as given on a command line: relative to the working directory, like any
/// command-line path (an absolute path survives [`log_path`] unchanged).
pub fn log_override(path: PathBuf) -> LogSection {
    let path = match std::path::absolute(&path) {
        Ok(abs) => abs,
        Err(_) => path,
    };
    LogSection { path }
}

/// Reads the key file `key_file` (relative to the configuration file `origin`).
pub fn load_key(origin: &Path, key_file: &Path) -> Result<Key, ShellError> {
    let path = resolve_relative(origin, key_file);
    Key::from_file(&path).map_err(|source| ShellError::Key {
        path: path.display().to_string(),
        source,
    })
}

/// A run log written on its own thread, or none: the daemons log only when configured to.
pub struct ShellLog(Option<Background>);

impl ShellLog {
    /// Creates the log at `path` with `meta`, or no log for `None`. An existing log is never
    /// overwritten: a restarted daemon writes next to it under a UTC-stamped name and says so
    /// on stderr and in the new log.
    pub fn open(path: Option<&Path>, meta: &RunMeta) -> Result<Self, ShellError> {
        let Some(p) = path else {
            return Ok(ShellLog(None));
        };
        let options = LogOptions {
            existing: Existing::Rename,
            ..LogOptions::default()
        };
        let log = RunLog::create_with(p, meta, options)?;
        let renamed = (log.path() != p).then(|| log.path().to_owned());
        let shell = ShellLog(Some(Background::spawn(log)?));
        if let Some(actual) = renamed {
            let msg = format!(
                "log {} exists (an earlier run's): kept, this run logs to {}",
                p.display(),
                actual.display()
            );
            eprintln!("{}: {msg}", meta.role().unwrap_or("safeloop"));
            shell.event(Level::Warning, msg);
        }
        Ok(shell)
    }

    /// Queues `rec` on `topic`, stamped now.
    pub fn write<T: Record + Send + 'static>(&self, topic: &'static str, rec: T) {
        if let Some(l) = &self.0 {
            l.write(topic, now_ns(), rec);
        }
    }

    /// Queues an event, stamped now, naming the caller's file and line.
    #[track_caller]
    pub fn event(&self, level: Level, message: impl Into<String>) {
        if let Some(l) = &self.0 {
            l.event(now_ns(), level, message.into());
        }
    }

    /// Whether anything is logged (a record not logged need not be built).
    pub fn is_open(&self) -> bool {
        self.0.is_some()
    }

    /// Writes everything queued and finishes the file.
    pub fn finish(self) -> Result<(), ShellError> {
        match self.0 {
            Some(l) => Ok(l.finish()?),
            None => Ok(()),
        }
    }
}

/// A flag that SIGINT and SIGTERM set: the daemons finish their logs and print a summary.
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, ShellError> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))?;
    Ok(stop)
}

/// Prints `summary` as one line of JSON on stdout (what the daemons report at exit).
pub fn print_summary<T: Serialize>(summary: &T) -> Result<(), ShellError> {
    use std::io::Write as _;
    let line = serde_json::to_string(summary).map_err(|e| ShellError::Output(e.into()))?;
    writeln!(std::io::stdout(), "{line}").map_err(ShellError::Output)
}

/// `error: MESSAGE: CAUSE: ...`, each cause once: a cause whose text its parent's message
/// already shows (some errors print their source inline) is not repeated.
pub fn render(err: &dyn std::error::Error) -> String {
    format!("error: {}", chain(err))
}

/// An error and its causes on one line, `a: b: c`, skipping a cause whose text the line
/// already ends with (a wrapper that quotes its source).
pub fn chain(err: &dyn std::error::Error) -> String {
    let mut out = err.to_string();
    let mut source = err.source();
    while let Some(cause) = source {
        let text = cause.to_string();
        if !out.ends_with(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = cause.source();
    }
    out
}

/// The `main` of a daemon binary: runs `body`, prints `NAME: error: ...` with the cause chain
/// on failure and returns the error's exit code.
pub fn main(name: &str, body: impl FnOnce() -> Result<(), ShellError>) -> ExitCode {
    match body() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: {}", render(&e));
            ExitCode::from(e.exit_code())
        }
    }
}

/// Serializes an id as a decimal string, so that JSON readers that parse numbers as doubles
/// (jq, JavaScript) read it exactly.
pub fn as_decimal_string<S: serde::Serializer>(id: &u64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&id.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("outer: {0}")]
    struct Inline(#[source] std::io::Error);

    #[test]
    fn render_prints_each_cause_once() {
        let e = ShellError::Thread {
            what: "log",
            source: std::io::Error::other("no memory"),
        };
        assert_eq!(render(&e), "error: cannot start the log thread: no memory");
        let inline = Inline(std::io::Error::other("disk full"));
        assert_eq!(render(&inline), "error: outer: disk full");
    }

    #[test]
    fn exit_codes_split_input_from_runtime() {
        assert_eq!(
            field(Path::new("c.toml"), "loop.u0", "empty").exit_code(),
            2
        );
        let key = ShellError::Key {
            path: "k".into(),
            source: wire::KeyError::Format {
                path: "k".into(),
                found: "3 bytes".into(),
            },
        };
        assert_eq!(key.exit_code(), 2);
        let sock = ShellError::Socket {
            what: "network.listen",
            addr: SocketAddr::from(([127, 0, 0, 1], 1)),
            source: std::io::Error::other("in use"),
        };
        assert_eq!(sock.exit_code(), 1);
        assert_eq!(
            ShellError::Output(std::io::Error::other("x")).exit_code(),
            1
        );
    }
}
