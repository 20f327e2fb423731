//! Multi-agent Reference Governor over a shared lossy network (thesis ch. 5), sans-IO.
//!
//! One remote controller, N_A smart actuators (zero-order hold, 5.9) and N_S sensors, each
//! with its own links: γ_i (sensor -> controller), ν_i (actuator's applied input ->
//! controller) and θ_i (controller -> actuator).
//!
//! * [`system`]: the joint plant and the builtins `segway-pair`, `segway-line:N` (A.2);
//! * [`scheduler`]: the actuator scheduler (5.10-5.16) as a trait, modified round robin;
//! * [`controller`]: the state estimator (5.17-5.28) as per-actuator hypotheses and the RG
//!   for the selected actuators (5.32) over Õ∞ of the joint system, admissible for every Λ;
//! * [`colouring`]: parallel updates of colour classes of the interaction graph, with the
//!   proof that the guarantees hold;
//! * [`monitor`]: the per-agent admissibility monitor of each smart actuator;
//! * [`viability`]: Assumption 5.1.2, whether convergence is guaranteed, and U' when not;
//! * [`user`]: multi-agent plants from TOML files;
//! * [`baselines`]: leader-follower with implicit communication, the slow centralized RG;
//! * [`closed_loop`]: the simulated loop and its statistics.

pub mod baselines;
pub mod closed_loop;
pub mod colouring;
pub mod controller;
pub mod design;
pub mod monitor;
pub mod scheduler;
pub mod system;
pub mod user;
pub mod viability;

pub use closed_loop::{LinkSpecs, RunConfig, RunResult, RunStats, StepRecord, Strategy};
pub use controller::{Feedback, MultiRg};
pub use design::{DesignOptions, MultiDesign};
pub use system::MultiSystem;

/// Errors of the multi-agent design and simulation.
#[derive(Debug, thiserror::Error)]
pub enum MultiError {
    /// A plant name, option or dimension is out of its domain.
    #[error("{0}")]
    Invalid(String),
    /// The plant model failed validation.
    #[error(transparent)]
    Plant(plant::PlantError),
    /// The MOAS of the joint system could not be built.
    #[error(transparent)]
    Governor(#[from] governor::GovernorError),
    /// A channel spec could not become an arrival process.
    #[error("channel: {0}")]
    Channel(#[from] netem::NetemError),
}

impl MultiError {
    /// The process exit code: 2 for input at fault, 1 for runtime failures.
    pub fn exit_code(&self) -> u8 {
        match self {
            MultiError::Invalid(_) => 2,
            MultiError::Plant(e) => e.exit_code(),
            MultiError::Governor(e) => e.exit_code(),
            MultiError::Channel(e) => e.exit_code(),
        }
    }
}
