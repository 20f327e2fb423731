//! The integration tests of this crate, one binary: a module per subject.

mod analyze;
mod cli;
mod exit_codes;
mod golden;
mod plot_log;
mod replay;
