//! Remote controllers for safeloop.
//!
//! Every controller is a sans-IO state machine ([`Controller`]): it is handed the downlink
//! packet that arrived (if any) and the reference, and returns the command for the next step.
//! The sets and solvers behind the Reference Governors live in [`polytope`], [`moas`], [`lp`]
//! and [`worst_case`].

pub mod lp;
pub mod moas;
pub mod monitor;
pub mod mpc;
pub mod naive;
pub mod node;
pub mod polytope;
pub mod reference;
pub mod rg;
pub mod worst_case;

pub use moas::{Moas, MoasOptions, MoasSet};
pub use naive::Naive;
pub use polytope::Polytope;
pub use rg::{AdditiveUpdate, EventRg, ReferenceReset, RgDesign, RgOptions, WorstCase};

use wire::{Command, Downlink};

/// Which plant-side configuration a controller family expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Family {
    /// Reference Governor family: the plant is pre-stabilized by its inner loop.
    ReferenceGovernor,
    /// MPC family: the plant runs open loop, the actuator carries the fallback law.
    Mpc,
}

/// Errors raised while designing a controller.
#[derive(Debug, thiserror::Error)]
pub enum GovernorError {
    /// The plant model failed validation.
    #[error(transparent)]
    Model(#[from] plant::PlantError),
    /// A dimension disagrees.
    #[error("{what}: dimension {found}, expected {expected}")]
    Dimension {
        /// The input whose dimension is wrong.
        what: String,
        /// Dimension the design calls for.
        expected: String,
        /// Dimension actually given.
        found: String,
    },
    /// A RG needs a Schur-stable A (pre-stabilize the plant first).
    #[error(
        "A is not Schur stable (spectral radius {spectral_radius:.6} >= 1): the Reference Governor needs a pre-stabilized plant"
    )]
    NotStable {
        /// Spectral radius of A, at least 1.
        spectral_radius: f64,
    },
    /// Y ~ F∞ does not contain the origin: no input is admissible forever.
    #[error(
        "Y ~ F_inf does not contain the origin (constraint row {row}: h - sigma(F_inf) = {margin:.6e} <= 0): the disturbance set W is too large for the constraints, the MOAS is empty"
    )]
    EmptySet {
        /// Index of the first constraint row with no margin left.
        row: usize,
        /// h - sigma(F_inf) for that row, not positive.
        margin: f64,
    },
    /// The iteration did not terminate.
    #[error("the MOAS is not finitely determined within {steps} prediction steps")]
    NotFinitelyDetermined {
        /// Prediction steps tried before giving up.
        steps: usize,
    },
    /// An invalid option or value.
    #[error("{0}")]
    Invalid(String),
    /// Clarabel failed.
    #[error("solver: {0}")]
    Solver(String),
    /// A broken invariant of the crate itself (a bug, or a numerical breakdown on valid data).
    #[error("internal: {0}")]
    Internal(String),
    /// (A, B) has no stabilizing Riccati solution, so no terminal law exists (MPC, Assumption 4.1).
    #[error("model `{model}`: (A, B) is not stabilizable: {reason}")]
    NotStabilizable {
        /// Name of the plant model.
        model: String,
        /// Why the Riccati solution failed.
        reason: String,
    },
    /// The MPC problem has no feasible point from the initial condition (Proposition 4.1).
    #[error("infeasible initial state: {reason}")]
    InfeasibleInitialState {
        /// Why no feasible point exists.
        reason: String,
    },
}

impl GovernorError {
    /// The process exit code this error calls for: 2 when the model, an option or the design
    /// they ask for is at fault (e.g. an empty MOAS for the given constraints), 1 when a solver
    /// failed numerically or an invariant broke.
    pub fn exit_code(&self) -> u8 {
        match self {
            GovernorError::Model(e) => e.exit_code(),
            GovernorError::Dimension { .. }
            | GovernorError::NotStable { .. }
            | GovernorError::EmptySet { .. }
            | GovernorError::NotFinitelyDetermined { .. }
            | GovernorError::Invalid(_)
            | GovernorError::NotStabilizable { .. }
            | GovernorError::InfeasibleInitialState { .. } => 2,
            GovernorError::Solver(_) | GovernorError::Internal(_) => 1,
        }
    }
}

/// Counters a controller keeps about its own decisions.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Diagnostics {
    /// Steps computed.
    pub computed: u64,
    /// Steps where no admissible input existed (an empty packet was sent).
    pub infeasible: u64,
    /// Admissible inputs discarded because they moved away from the reference.
    pub discarded: u64,
    /// Steps whose blackout exceeded the configured bound L.
    pub beyond_limit: u64,
    /// Downlink packets ignored (stale, duplicate or malformed).
    pub ignored_downlinks: u64,
    /// Solver failures (treated as infeasible: nothing is sent).
    pub solver_failures: u64,
    /// Constraint rows whose worst case was evaluated exactly (the rest were settled by bounds).
    pub exact_rows: u64,
}

/// A remote controller g(I_t^C).
pub trait Controller: Send {
    /// Short name as used on the command line (`none`, `rg-rr`, ...).
    fn name(&self) -> &'static str;
    /// Computes the command for step `t` (sent during (t-1, t)). `downlink` is the newest packet
    /// that reached the controller since the previous call (gamma_{t-1} = 1 means the packet of
    /// step t-1 is here); `r` is the desired reference r_t in input units.
    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command;
    /// Counters about the decisions taken so far.
    fn diagnostics(&self) -> Diagnostics {
        Diagnostics::default()
    }
    /// A copy in the current state, for a loop forked at a branch point (exhaustive pattern
    /// tests); `None` when the controller cannot be copied.
    fn fork(&self) -> Option<Box<dyn Controller>> {
        None
    }
    /// The concrete controller, for tests that inspect its state inside a node.
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        None
    }
}
