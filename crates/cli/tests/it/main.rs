//! The integration tests of this crate, one binary: a module per subject.

mod cli;
mod consistency;
mod exit_codes;
mod golden;
mod plot_log;
mod replay;
mod scenario;
mod sweep;
