//! The daemon crate's IO on real sockets, processes and namespaces, in one test binary: the
//! three daemons as processes (the binaries Cargo builds for this package), the loss proxy and
//! the trace recorder on loopback, and across two network namespaces.
//!
//! Tests that measure time take [`harness::serial`]: they share two cores, and a loop is judged
//! against a bare sleep loop measured during the same run.

mod harness;
mod loops;
mod netns;
mod plant;
mod proxy;
mod recorder;
