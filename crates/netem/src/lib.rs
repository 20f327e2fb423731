//! Channel models, trace files and blackout statistics for safeloop.
//!
//! - [`channel`]: seeded arrival processes (perfect, Bernoulli, piecewise,
//!   Gilbert-Elliott, trace replay) built from textual [`ChannelSpec`]s.
//! - [`trace`]: the trace file format of `traces/README.md`.
//! - [`stats`]: blackout lengths, tails and the i.i.d. reference (thesis Fig. 2.2).
//! - [`synth`]: the synthetic heavy-tailed model behind the bundled traces.
//! - [`proxy`]: the loss proxy's decisions by step index (the sockets are the daemon crate's).
//! - [`recorder`]: the trace recorder's state: what to send when, what a reply means, the
//!   trace rows it yields (the sockets and threads are the daemon crate's).
//!
//! Nothing here does IO beyond reading and writing trace files.

#![warn(missing_docs)]

pub mod channel;
pub mod error;
pub mod proxy;
pub mod recorder;
pub mod stats;
pub mod synth;
pub mod trace;

pub use channel::{ArrivalProcess, ChannelSpec, Link};
pub use error::NetemError;
pub use stats::{BlackoutStats, TraceStats};
pub use trace::{TraceFile, TraceRow};
