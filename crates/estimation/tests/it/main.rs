//! Integration tests of the estimation crate, one binary: a module per subject.

mod arrivals;
mod kalman;
mod policy;
mod tails;

/// Whether the full-size runs were asked for (`SAFELOOP_FULL=1`).
pub fn full() -> bool {
    std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1")
}
