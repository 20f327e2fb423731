//! `safeloop analyze`: estimation over lossy links (the `estimation` crate).
//!
//! - `tails`: is the remote estimate safe at this loss rate? Lyapunov and mean-square
//!   conditions, the tail exponent, Hill and log-log estimates (thesis ch. 2).
//! - `arrivals`: arrival probabilities of two or more sensors, closed form (or numerical
//!   integration) against Monte Carlo (thesis 6.2).
//! - `power`: which power policy should the sensors run? Lemma 6.1's bounds and the policies'
//!   error covariance against mean transmit power (thesis 6.3-6.6).

mod arrivals;
mod common;
mod plot;
mod power;
mod report;
mod tails;

use anyhow::Result;

pub use arrivals::ArrivalsArgs;
pub use power::PowerArgs;
pub use report::{Curve, CurvePoint, Horizon, PowerReport, TailsReport, Thresholds};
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
