//! Smart actuators: the simple plant-side law f() that turns arrived packets into applied inputs.
//!
//! Each actuator is a sans-IO state machine: the simulator, the actuator daemon and replay all
//! call [`SmartActuator::apply`] once per step with whatever packet arrived for that step.
//! This crate must stay free of solvers (it runs on small plant-side boards).

pub mod mpc;
pub mod node;
pub mod spec;
pub mod tube;
pub use mpc::{MpcActuator, SequenceBuffer};
pub use spec::ActuatorSpec;
pub use tube::TubeActuator;

use wire::{Command, Uplink};

/// Errors raised when building an actuator.
#[derive(Debug, thiserror::Error)]
pub enum ActuatorError {
    /// The initial input has the wrong dimension or a non-finite entry.
    #[error("actuator initial input: {0}")]
    InitialInput(String),
}

impl ActuatorError {
    /// The process exit code this error calls for: 2, the initial input given is at fault.
    pub fn exit_code(&self) -> u8 {
        match self {
            ActuatorError::InitialInput(_) => 2,
        }
    }
}

/// A plant-side law u_t = f(I_t^P).
pub trait SmartActuator: Send {
    /// Applies step `t`. `uplink` is the packet that arrived for this step (theta_t = 1), if any;
    /// a packet for any other step is late or early and is ignored (late = lost). `x` is the
    /// measured state, which laws such as the MPC fallback need. Returns u_t.
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64>;
    /// The input currently applied (u_{t-1} before `apply(t)`).
    fn current(&self) -> &[f64];
    /// Actuator status s_t sent on the downlink (empty for the RG actuators).
    fn status(&self) -> Vec<f64> {
        Vec::new()
    }
    /// Packets ignored because they named another step.
    fn rejected(&self) -> u64;
    /// A copy in the current state, for a loop forked at a branch point; `None` when the
    /// actuator cannot be copied.
    fn fork(&self) -> Option<Box<dyn SmartActuator>> {
        None
    }
    /// The concrete actuator, for tests that inspect its state inside a node.
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        None
    }
}

fn check_initial(u0: &[f64]) -> Result<(), ActuatorError> {
    if u0.is_empty() {
        return Err(ActuatorError::InitialInput("empty vector".into()));
    }
    if let Some((i, v)) = u0.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(ActuatorError::InitialInput(format!("entry {i} is {v}")));
    }
    Ok(())
}

/// The input carried by `uplink` if it is for step `t` and has the right dimension.
fn input_for_step<'a>(
    t: u64,
    uplink: Option<&'a Uplink>,
    m: usize,
    rejected: &mut u64,
) -> Option<&'a [f64]> {
    let up = uplink?;
    if up.step != t {
        *rejected += 1;
        return None;
    }
    match &up.command {
        Command::Empty => None,
        Command::Input(v) if v.len() == m && v.iter().all(|x| x.is_finite()) => Some(v),
        // A malformed input or a command meant for another actuator kind.
        Command::Input(_) | Command::Sequence { .. } => {
            *rejected += 1;
            None
        }
    }
}

/// Zero-order hold (eq. 3.20): u_t = theta_t v_t + (1 - theta_t) u_{t-1}. Used by Reference Reset.
#[derive(Debug, Clone)]
pub struct ZeroOrderHold {
    u: Vec<f64>,
    rejected: u64,
}

impl ZeroOrderHold {
    /// A hold that starts by applying `u0`.
    pub fn new(u0: Vec<f64>) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        Ok(Self { u: u0, rejected: 0 })
    }
}

impl SmartActuator for ZeroOrderHold {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, _x: &[f64]) -> Vec<f64> {
        if let Some(v) = input_for_step(t, uplink, self.u.len(), &mut self.rejected) {
            self.u.copy_from_slice(v);
        }
        self.u.clone()
    }
    fn current(&self) -> &[f64] {
        &self.u
    }
    fn rejected(&self) -> u64 {
        self.rejected
    }
}

/// Discrete integrator (eq. 3.21): u_t = u_{t-1} + theta_t v_t. Used by Additive Update.
#[derive(Debug, Clone)]
pub struct Integrator {
    u: Vec<f64>,
    rejected: u64,
}

impl Integrator {
    /// An integrator that starts by applying `u0`.
    pub fn new(u0: Vec<f64>) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        Ok(Self { u: u0, rejected: 0 })
    }
}

impl SmartActuator for Integrator {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, _x: &[f64]) -> Vec<f64> {
        if let Some(v) = input_for_step(t, uplink, self.u.len(), &mut self.rejected) {
            for (u, dv) in self.u.iter_mut().zip(v) {
                *u += dv;
            }
        }
        self.u.clone()
    }
    fn current(&self) -> &[f64] {
        &self.u
    }
    fn rejected(&self) -> u64 {
        self.rejected
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn up(step: u64, v: f64) -> Uplink {
        Uplink {
            step,
            command: Command::Input(vec![v]),
        }
    }

    #[test]
    fn hold_keeps_last_arrived_value() {
        let mut a = ZeroOrderHold::new(vec![0.5]).unwrap();
        assert_eq!(a.apply(1, None, &[]), vec![0.5]);
        assert_eq!(a.apply(2, Some(&up(2, 1.5)), &[]), vec![1.5]);
        assert_eq!(a.apply(3, Some(&Uplink::empty(3)), &[]), vec![1.5]);
        assert_eq!(a.apply(4, None, &[]), vec![1.5]);
    }

    #[test]
    fn late_packet_is_lost_not_applied() {
        let mut a = ZeroOrderHold::new(vec![0.0]).unwrap();
        assert_eq!(a.apply(5, Some(&up(4, 9.0)), &[]), vec![0.0]);
        assert_eq!(a.rejected(), 1);
        let mut i = Integrator::new(vec![0.0]).unwrap();
        assert_eq!(i.apply(5, Some(&up(6, 9.0)), &[]), vec![0.0]);
        assert_eq!(i.rejected(), 1);
    }

    #[test]
    fn wrong_dimension_or_nan_is_rejected() {
        let mut a = ZeroOrderHold::new(vec![0.0]).unwrap();
        let bad = Uplink {
            step: 1,
            command: Command::Input(vec![1.0, 2.0]),
        };
        assert_eq!(a.apply(1, Some(&bad), &[]), vec![0.0]);
        let nan = Uplink {
            step: 2,
            command: Command::Input(vec![f64::NAN]),
        };
        assert_eq!(a.apply(2, Some(&nan), &[]), vec![0.0]);
        assert_eq!(a.rejected(), 2);
        assert!(ZeroOrderHold::new(vec![]).is_err());
        assert!(Integrator::new(vec![f64::INFINITY]).is_err());
    }

    #[test]
    fn integrator_adds_arrived_increments() {
        let mut a = Integrator::new(vec![1.0]).unwrap();
        assert_eq!(a.apply(1, Some(&up(1, 0.25)), &[]), vec![1.25]);
        assert_eq!(a.apply(2, None, &[]), vec![1.25]);
        assert_eq!(a.apply(3, Some(&up(3, -1.0)), &[]), vec![0.25]);
    }
}

#[cfg(test)]
mod exit_code_tests {
    use super::*;

    #[test]
    fn a_bad_initial_input_is_2() {
        let e = check_initial(&[]).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let e = check_initial(&[f64::NAN]).unwrap_err();
        assert_eq!(e.exit_code(), 2);
    }
}
