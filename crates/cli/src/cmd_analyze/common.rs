//! Helpers the `analyze` subcommands share: flag errors, number parsing, printing.

use anyhow::Result;
use estimation::EstimationError;

use crate::error::CmdError;

/// An estimation error as the command's error: a bad parameter names its flag (exit 2), a
/// numerical failure stays what it is (exit 1).
pub(crate) fn flag_error(e: EstimationError) -> anyhow::Error {
    match e {
        EstimationError::Parameter { name, reason } => {
            CmdError::option(format!("--{}", name.replace('_', "-")), reason).into()
        }
        other => other.into(),
    }
}

/// Parses a finite number.
pub(crate) fn parse_finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("`{s}` is not a finite number")),
    }
}

/// Prints `text` on stdout; a closed pipe is not an error.
pub(crate) fn emit(text: &str) -> Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}
