//! The integration tests of this crate, one binary: a module per subject.

mod exit_codes;
mod process;
