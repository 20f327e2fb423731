//! safeloop's command-line library: the subcommands, plots and the demo; the closed loop itself
//! is the `sim` crate (re-exported as [`sim`]).

pub mod args;
pub mod cmd_analyze;
pub mod cmd_info;
pub mod cmd_moas;
pub mod cmd_netem;
pub mod cmd_record;
pub mod cmd_replay;
pub mod cmd_setup;
pub mod cmd_sim;
pub mod cmd_sweep;
pub mod cmd_trace;
pub mod demo;
pub mod demo_multi;
pub mod error;
pub mod plot;
pub mod sim_csv;
pub mod sim_log;
pub mod sim_multi;
pub mod sim_multi_out;
pub mod sim_multi_setup;
pub mod sweep_grid;
pub mod sweep_merge;

use std::io::Write as _;

use anyhow::Context as _;

/// Prints `text` and a newline on stdout; a closed pipe (`| head`) is not an error.
pub fn emit(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("stdout"),
        _ => Ok(()),
    }
}

/// The simulator: the `sim` crate, re-exported so the command line's library has one path.
pub mod sim {
    pub use ::sim::*;
}
