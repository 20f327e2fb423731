//! The one error type of the crate.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in netem; every variant names the input or output at fault.
#[derive(Debug, thiserror::Error)]
pub enum NetemError {
    /// A channel spec string (`bernoulli:0.9`, ...) that does not parse or is out of range.
    #[error("invalid channel spec `{spec}`: {field}: {reason}")]
    Spec {
        /// The spec string as given.
        spec: String,
        /// The part of the spec at fault.
        field: String,
        /// Why it was rejected.
        reason: String,
    },
    /// An input file (a trace) could not be read.
    #[error("{}: cannot be read", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        error: std::io::Error,
    },
    /// An output file could not be written.
    #[error("{}: cannot be written", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        error: std::io::Error,
    },
    /// A trace file whose text is malformed.
    #[error("{}line {line}: {reason}", path_prefix(path.as_deref()))]
    Trace {
        /// The file, when the text came from one.
        path: Option<PathBuf>,
        /// 1-based line number (one past the last line for "missing" errors).
        line: usize,
        /// Why the line was rejected.
        reason: String,
    },
    /// A trace that parses but cannot be used as asked (wrong period, missing link).
    #[error("trace {}: {reason}", path.display())]
    TraceUse {
        /// The file.
        path: PathBuf,
        /// Why it cannot be used.
        reason: String,
    },
    /// A parameter outside its domain (period, duration, synthetic model).
    #[error("invalid {field}: {reason}")]
    Param {
        /// The parameter.
        field: String,
        /// Why it was rejected.
        reason: String,
    },
}

fn path_prefix(path: Option<&Path>) -> String {
    match path {
        Some(p) => format!("{}: ", p.display()),
        None => String::new(),
    }
}

impl NetemError {
    /// The process exit code this error calls for: 2 when a spec, a parameter or an input
    /// file is at fault, 1 when an output cannot be written.
    pub fn exit_code(&self) -> u8 {
        match self {
            NetemError::Spec { .. }
            | NetemError::Io { .. }
            | NetemError::Trace { .. }
            | NetemError::TraceUse { .. }
            | NetemError::Param { .. } => 2,
            NetemError::Write { .. } => 1,
        }
    }

    pub(crate) fn spec(spec: &str, field: impl Into<String>, reason: impl Into<String>) -> Self {
        NetemError::Spec {
            spec: spec.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn param(field: impl Into<String>, reason: impl Into<String>) -> Self {
        NetemError::Param {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Attaches a file path to a trace parse error that came from a string.
    pub(crate) fn with_path(self, p: &Path) -> Self {
        match self {
            NetemError::Trace {
                path: None,
                line,
                reason,
            } => NetemError::Trace {
                path: Some(p.to_path_buf()),
                line,
                reason,
            },
            other => other,
        }
    }
}

/// Checks that a sampling period is usable.
pub(crate) fn check_period(period: f64) -> Result<(), NetemError> {
    if period.is_finite() && period > 0.0 {
        Ok(())
    } else {
        Err(NetemError::param(
            "period",
            format!("{period} s is not a positive finite number of seconds"),
        ))
    }
}
