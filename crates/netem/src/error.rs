//! The one error type of the crate.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in netem; every variant names the input at fault.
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
    /// A file could not be read or written.
    // The OS error is part of the message, not a `source`: printers of error chains
    // would otherwise say it twice.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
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
