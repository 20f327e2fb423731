//! The controller registry: a name on the command line or in a daemon's configuration becomes
//! a remote controller state machine, with its design (MOAS family, MPC terminal set) built once
//! per process and shared.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use plant::LinearModel;
use wire::Downlink;

use crate::mpc::{MpcDesign, MpcOptions, MpcTracking, NetworkedMpc, NetworkedOptions, Terminal};
use crate::rg::{AdditiveUpdate, EventRg, ReferenceReset, RgDesign, RgOptions, WorstCase};
use crate::{Controller, GovernorError, MoasOptions, Naive};

/// Which plant-side configuration a controller family expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Reference Governor family: the plant is pre-stabilized by its inner loop.
    ReferenceGovernor,
    /// MPC family: the plant runs open loop, the actuator carries the fallback law.
    Mpc,
}

/// Names accepted by `--controller`.
pub const NAMES: &[&str] = &[
    "none",
    "rg-event",
    "rg-rr",
    "rg-au",
    "mpc-tracking",
    "networked-mpc",
];

/// Tuning shared by the controllers; each uses the fields that concern it.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// Longest downlink blackout L the governor handles; past it, empty packets.
    pub max_blackout: usize,
    /// Steady-state margin epsilon of O_eps (eq. 3.13).
    pub epsilon: f64,
    /// Õ∞(i) is computed exactly up to this blackout length; longer ones use the tail set.
    pub exact_blackouts: usize,
    /// Evaluate the worst case over arrival patterns by enumeration (oracle; short L only).
    pub brute_force: bool,
    /// MPC prediction horizon N.
    pub horizon: usize,
    /// MPC for Tracking terminal condition.
    pub terminal: Terminal,
    /// Networked MPC fictitious delay τ.
    pub tau: usize,
    /// MPC solve deadline: a later solution is sent as no packet.
    pub deadline: Option<std::time::Duration>,
    /// MPC relative constraint margin (robustness to a nonlinear plant), in [0, 1).
    pub margin: f64,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        Self {
            max_blackout: 1000,
            epsilon: 0.01,
            exact_blackouts: 20,
            brute_force: false,
            horizon: 50,
            terminal: Terminal::Moas,
            tau: 30,
            deadline: None,
            margin: 0.0,
        }
    }
}

/// Errors raised while building a controller.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    /// The name is not one of [`NAMES`].
    #[error("unknown controller `{name}` (known: {})", NAMES.join(", "))]
    Unknown { name: String },
    /// The controller could not be designed for this plant.
    #[error("controller `{name}`: {reason}")]
    Design { name: String, reason: String },
    /// The design or the start of the controller failed; the cause says why.
    #[error("controller `{name}` cannot be built")]
    Governor {
        name: String,
        #[source]
        source: GovernorError,
    },
}

impl ControllerError {
    /// The process exit code this error calls for: 2 for a name or a design the inputs make
    /// impossible, the cause's code when the governor failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            ControllerError::Unknown { .. } | ControllerError::Design { .. } => 2,
            ControllerError::Governor { source, .. } => source.exit_code(),
        }
    }
}

/// The family a controller name belongs to, so the right plant variant can be built first.
pub fn family(name: &str) -> Result<Family, ControllerError> {
    match name {
        "none" | "rg-event" | "rg-rr" | "rg-au" => Ok(Family::ReferenceGovernor),
        "mpc-tracking" | "networked-mpc" => Ok(Family::Mpc),
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
}

/// The designs built so far, by key: a Monte Carlo sweep of thousands of runs must not
/// rebuild a MOAS or an MPC terminal set each time.
fn cached<T: Send + Sync + 'static>(
    cache: &'static OnceLock<Mutex<HashMap<String, Arc<T>>>>,
    key: String,
    build: impl FnOnce() -> Result<Arc<T>, GovernorError>,
) -> Result<Arc<T>, GovernorError> {
    let cache = cache.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(d) = cache
        .lock()
        .map_err(|_| GovernorError::Internal("design cache poisoned".into()))?
        .get(&key)
    {
        return Ok(d.clone());
    }
    let design = build()?;
    if let Ok(mut c) = cache.lock() {
        c.insert(key, design.clone());
    }
    Ok(design)
}

/// Everything of a model a design depends on, as a cache key.
fn model_key(model: &LinearModel) -> String {
    format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{}",
        model.name,
        model.a,
        model.b,
        model.c,
        model.d,
        model.h,
        model.h_rhs,
        model.bw,
        model.period
    )
}

/// The MOAS family of a model, built once per (model, options) and shared by every run.
pub fn rg_design(
    model: &LinearModel,
    opts: &ControllerOptions,
) -> Result<Arc<RgDesign>, GovernorError> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<RgDesign>>>> = OnceLock::new();
    let key = format!(
        "{}|{}|{}",
        model_key(model),
        opts.epsilon,
        opts.exact_blackouts
    );
    cached(&CACHE, key, || {
        let moas = MoasOptions {
            epsilon: opts.epsilon,
            exact_blackouts: opts.exact_blackouts,
            ..MoasOptions::default()
        };
        RgDesign::new(model.clone(), &moas)
    })
}

/// The MPC design of a model (open loop), cached like [`rg_design`]; the Segway gets the weights
/// of thesis sec. 4.6-4.7. The Networked MPC never uses a terminal set, so it skips building one.
pub fn mpc_design(
    model: &LinearModel,
    opts: &ControllerOptions,
    terminal: Terminal,
) -> Result<Arc<MpcDesign>, GovernorError> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<MpcDesign>>>> = OnceLock::new();
    let key = format!(
        "{}|{}|{}|{:?}|{:?}|{}",
        model_key(model),
        opts.epsilon,
        opts.horizon,
        terminal,
        opts.deadline,
        opts.margin
    );
    cached(&CACHE, key, || {
        let base = if model.name == "segway" {
            MpcOptions::segway()
        } else {
            MpcOptions::default()
        };
        let mpc = MpcOptions {
            horizon: opts.horizon,
            terminal,
            epsilon: opts.epsilon,
            deadline: opts.deadline,
            margin: opts.margin,
            ..base
        };
        MpcDesign::new(model, &mpc)
    })
}

/// The remote controller `name`, started from the known initial condition `initial` (the state
/// measured and the input applied at the step of `initial`; a daemon uses the first downlink
/// packet it receives).
pub fn controller(
    name: &str,
    model: &LinearModel,
    initial: &Downlink,
    opts: &ControllerOptions,
) -> Result<Box<dyn Controller>, ControllerError> {
    let design_err = |source: GovernorError| ControllerError::Governor {
        name: name.to_string(),
        source,
    };
    let rg_opts = RgOptions {
        max_blackout: opts.max_blackout,
        worst_case: if opts.brute_force {
            WorstCase::BruteForce
        } else {
            WorstCase::DynamicProgram
        },
    };
    let design = || rg_design(model, opts).map_err(design_err);
    match name {
        "none" => Ok(Box::new(Naive)),
        "rg-event" => {
            let c = EventRg::new(design()?, initial).map_err(design_err)?;
            Ok(Box::new(c))
        }
        "rg-rr" => {
            let c = ReferenceReset::new(design()?, initial, rg_opts).map_err(design_err)?;
            Ok(Box::new(c))
        }
        "rg-au" => {
            let c = AdditiveUpdate::new(design()?, initial, rg_opts).map_err(design_err)?;
            Ok(Box::new(c))
        }
        "mpc-tracking" => {
            let design = mpc_design(model, opts, opts.terminal).map_err(design_err)?;
            let c = MpcTracking::new(design, initial).map_err(design_err)?;
            Ok(Box::new(c))
        }
        "networked-mpc" => {
            let design = mpc_design(model, opts, Terminal::None).map_err(design_err)?;
            let c = NetworkedMpc::new(design, initial, NetworkedOptions { tau: opts.tau })
                .map_err(design_err)?;
            Ok(Box::new(c))
        }
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
}
