//! The controller registry: a name on the command line becomes a remote controller state
//! machine and the smart actuator it is designed for.

use actuator::{SmartActuator, ZeroOrderHold};
use governor::{Controller, Naive};
use plant::LinearModel;
use wire::Downlink;

/// Which plant-side configuration a controller family expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Reference Governor family: the plant is pre-stabilized by its inner loop.
    ReferenceGovernor,
    /// MPC family: the plant runs open loop, the actuator carries the fallback law.
    Mpc,
}

/// Names accepted by `--controller`.
pub const NAMES: &[&str] = &["none"];

/// Tuning shared by the controllers; each uses the fields that concern it.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// Longest downlink blackout L the governor handles; past it, empty packets.
    pub max_blackout: usize,
    /// Steady-state margin epsilon of O_eps (eq. 3.13).
    pub epsilon: f64,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        Self {
            max_blackout: 100,
            epsilon: 0.01,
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
}

/// The family a controller name belongs to, so the right plant variant can be built first.
pub fn family(name: &str) -> Result<Family, ControllerError> {
    match name {
        "none" => Ok(Family::ReferenceGovernor),
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
}

/// A controller and its actuator, both started from the known initial condition `initial`
/// (state x_0 measured and input u_0 applied at step 0).
pub fn build(
    name: &str,
    _model: &LinearModel,
    initial: &Downlink,
    _opts: &ControllerOptions,
) -> Result<(Box<dyn Controller>, Box<dyn SmartActuator>), ControllerError> {
    let design = |e: actuator::ActuatorError| ControllerError::Design {
        name: name.to_string(),
        reason: e.to_string(),
    };
    match name {
        "none" => Ok((
            Box::new(Naive),
            Box::new(ZeroOrderHold::new(initial.u.clone()).map_err(design)?),
        )),
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
}
