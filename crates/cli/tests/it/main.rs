//! The integration tests of this crate, one binary: a module per subject.

mod analyze;
mod cli;
mod consistency;
mod exit_codes;
mod golden;
mod info;
mod multi;
mod plot_log;
mod replay;
mod scenario;
mod signals;
mod sweep;
mod trace_stats;
