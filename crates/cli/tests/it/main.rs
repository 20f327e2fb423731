//! The integration tests of this crate, one binary: a module per subject.

mod cli;
mod exit_codes;
mod golden;
mod multi;
mod plot_log;
mod replay;
