//! Plot helpers shared by every command that draws: the drawings of simulated runs
//! ([`plot_run`], [`plot_runs`]) and of recorded MCAP logs ([`plot_log`]).

mod envelope;
mod log;
mod run;
mod style;

pub use envelope::envelope;
pub use log::{LOG_PLOT_WIDTH, LOG_TOPICS, log_plot_height, plot_log, plot_log_png, plot_logs_png};
pub use run::{LabeledRun, plot_run, plot_runs};
pub use style::ensure_font;

use daemon::log::LogError;

/// A drawing that could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to draw.
    #[error("plot {path}: {reason}")]
    Empty {
        /// Output file.
        path: String,
        /// What is missing.
        reason: String,
    },
    /// The run log to draw could not be read or decoded (the error names the file).
    #[error("plot: {0}")]
    Log(#[from] LogError),
    /// plotters failed (typically: the file cannot be written).
    #[error("plot {path}: {reason}")]
    Draw {
        /// Output file.
        path: String,
        /// The backend's message.
        reason: String,
    },
}
