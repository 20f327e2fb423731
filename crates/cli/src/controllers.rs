//! A controller name paired with the smart actuator it is designed for. The registry itself
//! (names, options, cached designs) lives in [`governor::registry`], where the controller daemon
//! finds it too.

use actuator::{ActuatorSpec, SmartActuator};
use governor::Controller;
use plant::LinearModel;
use wire::Downlink;

pub use governor::registry::{
    ControllerError, ControllerOptions, Family, NAMES, family, mpc_design, rg_design,
};

/// The plant-side actuator that controller `name` is designed for. For `mpc-tracking` this
/// builds the MPC design (its terminal gain K goes to the actuator).
pub fn actuator_spec(
    name: &str,
    model: &LinearModel,
    opts: &ControllerOptions,
) -> Result<ActuatorSpec, ControllerError> {
    match name {
        "none" | "rg-event" | "rg-rr" => Ok(ActuatorSpec::ZeroOrderHold {}),
        "rg-au" => Ok(ActuatorSpec::Integrator {}),
        "mpc-tracking" => {
            let design = mpc_design(model, opts, opts.terminal).map_err(|source| {
                ControllerError::Governor {
                    name: name.to_string(),
                    source,
                }
            })?;
            Ok(ActuatorSpec::Mpc {
                gain: design.gain_rows(),
            })
        }
        "networked-mpc" => Ok(ActuatorSpec::SequenceBuffer {}),
        _ => Err(ControllerError::Unknown {
            name: name.to_string(),
        }),
    }
}

/// A remote controller paired with the smart actuator it is designed for.
pub type Pair = (Box<dyn Controller>, Box<dyn SmartActuator>);

/// A controller and its actuator, both started from the known initial condition `initial`
/// (state x_0 measured and input u_0 applied at step 0).
pub fn build(
    name: &str,
    model: &LinearModel,
    initial: &Downlink,
    opts: &ControllerOptions,
) -> Result<Pair, ControllerError> {
    let spec = actuator_spec(name, model, opts)?;
    let controller = governor::registry::controller(name, model, initial, opts)?;
    let actuator =
        spec.build(&initial.x, initial.u.clone())
            .map_err(|e| ControllerError::Design {
                name: name.to_string(),
                reason: e.to_string(),
            })?;
    Ok((controller, actuator))
}
