//! `safeloop analyze`: estimation over lossy links (the `estimation` crate).
//!
//! - `tails`: is the remote estimate safe at this loss rate? Lyapunov and mean-square
//!   conditions, the tail exponent, Hill and log-log estimates (thesis ch. 2).
//! - `arrivals`: arrival probabilities of two or more sensors, closed form (or numerical
//!   integration) against Monte Carlo (thesis 6.2).
//! - `power`: which power policy should the sensors run? Lemma 6.1's bounds and the policies'
//!   error covariance against mean transmit power (thesis 6.3-6.6).

mod arrivals;
mod plot;
mod power;
mod tails;

use anyhow::Result;
use estimation::EstimationError;

use crate::error::CmdError;

pub use arrivals::ArrivalsArgs;
pub use power::PowerArgs;
pub use tails::TailsArgs;

/// The subcommands of `safeloop analyze`.
#[derive(clap::Subcommand, Debug)]
pub enum AnalyzeCmd {
    /// Heavy tails of the estimation error with intermittent observations (thesis ch. 2).
    Tails(TailsArgs),
    /// Arrival probabilities with multi-packet reception, with and without SIC (thesis 6.2).
    Arrivals(ArrivalsArgs),
    /// Sensor transmit-power policies: bounds, value iteration, baselines (thesis 6.3-6.6).
    Power(Box<PowerArgs>),
}

/// Runs one `safeloop analyze` subcommand.
pub fn run(cmd: AnalyzeCmd) -> Result<()> {
    match cmd {
        AnalyzeCmd::Tails(args) => tails::run(&args),
        AnalyzeCmd::Arrivals(args) => arrivals::run(&args),
        AnalyzeCmd::Power(args) => power::run(&args),
    }
}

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
