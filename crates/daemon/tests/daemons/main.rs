//! The daemon crate's integration tests, one binary: the configuration loader, the ticker, the
//! run logs, the iceoryx2 plant link, and the IO on real sockets, processes and namespaces (the
//! three daemons as processes, the binaries Cargo builds for this package; the loss proxy and
//! the trace recorder on loopback and across two network namespaces).
//!
//! Tests that measure time or spawn processes take [`harness::serial`]: they share two cores,
//! and a loop is judged against a bare sleep loop measured during the same run.

mod attacks;
mod bins;
mod config;
mod fuzz;
mod harden;
mod harness;
mod keys;
mod log;
mod loops;
mod multi;
mod netns;
mod plant;
mod plant_link;
mod proxy;
mod recorder;
mod restarts;
mod ticker;
