//! The closed loop of safeloop without IO: the controller catalogue, the typed run
//! configuration, and the one loop implementation that `safeloop sim`, the demo, replay checks
//! and the tests run — the daemons' own state machines on a virtual clock ([`engine`]).
//!
//! Nothing here opens a socket, a file (besides a trace a channel spec names) or a thread
//! (besides rayon's pool in [`run_batch`]).

#![warn(missing_docs)]

pub mod catalogue;
pub mod config;
pub mod designs;
pub mod engine;
pub mod mismatch;
pub mod record;
pub mod run;
pub mod scenario;
pub mod settling;
pub mod summary;

pub use catalogue::{CatalogueError, ControllerKind, ControllerOptions, DesignCache, MpcWeights};
pub use config::{ControllerSection, Design, FieldError};
pub use engine::{
    Engine, Forced, Forkable, Parts, SIM_SESSION, Sent, StepDetail, StepRecord, StepSink,
};
pub use governor::reference::{self, ParseError, Reference, ReferenceMap, parse_seconds};
pub use plant::disturbance::{Disturbance, DisturbanceMode};
pub use run::{Batch, RunSeeds, SimConfig, output_limits, run_batch, run_batch_with};
pub use summary::{LoopInfo, PerLink, Quantiles, RunStats, SettlingAgainst, Summary};

use netem::NetemError;
use netem::channel::Link;
use plant::PlantError;

/// Everything that can stop a simulation from being set up or run; each names the input at
/// fault.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// `--plant` could not be built.
    #[error("--plant `{name}`")]
    Plant {
        /// The plant name as given.
        name: String,
        /// Why.
        #[source]
        error: PlantError,
    },
    /// `--controller` is unknown, its settings are out of their domain, or it cannot be
    /// designed for this plant.
    #[error(transparent)]
    Controller(#[from] CatalogueError),
    /// A channel spec could not be turned into an arrival process (bad trace file, period).
    #[error("{link} channel `{spec}`")]
    Channel {
        /// The link.
        link: Link,
        /// The spec as given.
        spec: String,
        /// Why.
        #[source]
        error: NetemError,
    },
    /// The reference does not fit the plant.
    #[error("--reference `{spec}`: {reason}")]
    Reference {
        /// The reference spec.
        spec: String,
        /// Why.
        reason: String,
    },
    /// A numeric parameter is out of its domain.
    #[error("--{field}: {reason}")]
    Param {
        /// The option.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The run log (a [`StepSink`]) could not be written.
    #[error("--log: {0}")]
    Log(String),
    /// A part of the loop broke the interface contract (a bug, not a user error).
    #[error("internal: {0}")]
    Internal(String),
}

impl SimError {
    /// The process exit code this error calls for: the cause's code for a plant, controller
    /// or channel, 2 for a bad reference or option, 1 for a log that cannot be written or a bug.
    pub fn exit_code(&self) -> u8 {
        match self {
            SimError::Plant { error, .. } => error.exit_code(),
            SimError::Controller(e) => e.exit_code(),
            SimError::Channel { error, .. } => error.exit_code(),
            SimError::Reference { .. } | SimError::Param { .. } => 2,
            SimError::Log(_) | SimError::Internal(_) => 1,
        }
    }
}
