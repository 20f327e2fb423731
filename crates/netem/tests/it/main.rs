//! The integration tests of this crate, one binary: a module per subject.

mod bad_input;
mod bundled_traces;
mod channel_rates;
mod common;
mod determinism;
mod exit_codes;
mod perlink;
mod spec_roundtrip;
mod stats;
mod trace_format;
