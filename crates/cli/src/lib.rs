//! safeloop's command-line library: the subcommands, plots and the demo; the closed loop itself
//! is the `sim` crate (re-exported as [`sim`]).

pub mod cmd_moas;
pub mod cmd_netem;
pub mod cmd_record;
pub mod cmd_replay;
pub mod cmd_setup;
pub mod cmd_trace;
pub mod demo;
pub mod error;
pub mod plot;
pub mod sim_log;
pub mod sim_multi;
pub mod sim_multi_out;

/// The simulator: the `sim` crate, re-exported so the command line's library has one path.
pub mod sim {
    pub use ::sim::*;
}
