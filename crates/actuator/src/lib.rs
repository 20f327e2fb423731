//! Smart actuators: the simple plant-side law f() that turns arrived packets into applied inputs.
//!
//! Each actuator is a sans-IO state machine: the simulator, the actuator daemon and replay all
//! call [`SmartActuator::apply`] once per step with whatever packet arrived for that step.
//! This crate must stay free of solvers (it runs on small plant-side boards).

pub mod monitor;
pub mod mpc;
pub mod node;
pub mod spec;
pub mod tube;
pub use monitor::{Monitor, MonitorSet, MonitorSpec, StartStatus};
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
    /// The admissibility monitor's set is malformed or missing.
    #[error("actuator monitor: {0}")]
    Monitor(String),
}

impl ActuatorError {
    /// The process exit code this error calls for: 2, the initial input or the monitor set
    /// given is at fault.
    pub fn exit_code(&self) -> u8 {
        match self {
            ActuatorError::InitialInput(_) | ActuatorError::Monitor(_) => 2,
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
    /// Commands refused by the admissibility monitor (always 0 without one).
    fn inadmissible(&self) -> u64 {
        0
    }
    /// `n` ticks ran without a measured state (a plant-state timeout): the plant got no new
    /// input, so plan entries meant for those ticks never ran. Call it before the next
    /// `apply`; the MPC and tube actuators then re-check what is left of their plan at that
    /// step's x (a gap in `apply`'s steps does the same). The RG laws ignore it.
    fn on_skipped(&mut self, _n: u64) {}
    /// Decides the input of step 0 from the measured x_0 (see [`StartStatus`]); without a
    /// monitor the input the actuator was built with is kept.
    fn start(&mut self, _x0: &[f64]) -> StartStatus {
        StartStatus::Unchecked
    }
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

/// The monitor of an RG actuator and its count of refused commands.
#[derive(Debug, Clone, Default)]
struct Guard {
    monitor: Option<Monitor>,
    inadmissible: u64,
}

impl Guard {
    fn new(monitor: Option<Monitor>, m: usize) -> Result<Self, ActuatorError> {
        if let Some(mon) = &monitor
            && mon.m() != m
        {
            return Err(ActuatorError::Monitor(format!(
                "the set is for {} inputs, the actuator has {m}",
                mon.m()
            )));
        }
        Ok(Guard {
            monitor,
            inadmissible: 0,
        })
    }

    /// Whether `u` may be applied at measured state `x` (counts a refusal).
    fn allows(&mut self, x: &[f64], u: &[f64]) -> bool {
        let ok = self.monitor.as_ref().is_none_or(|mon| mon.admits(x, u));
        self.inadmissible += u64::from(!ok);
        ok
    }

    /// Step 0: keeps `u` if admissible for x_0, else replaces it by an admissible input.
    fn start(&self, x0: &[f64], u: &mut [f64]) -> StartStatus {
        let Some(mon) = &self.monitor else {
            return StartStatus::Unchecked;
        };
        match mon.start_input(x0, u) {
            Some(v) if v.as_slice() == u => StartStatus::Admissible,
            Some(v) => {
                u.copy_from_slice(&v);
                StartStatus::Adjusted
            }
            None => StartStatus::NoAdmissibleInput,
        }
    }
}

/// Zero-order hold (eq. 3.20): u_t = theta_t v_t + (1 - theta_t) u_{t-1}. Used by Reference Reset.
/// With a monitor, v is applied only if (x_t, v) is admissible.
#[derive(Debug, Clone)]
pub struct ZeroOrderHold {
    u: Vec<f64>,
    rejected: u64,
    guard: Guard,
}

impl ZeroOrderHold {
    /// A hold that starts by applying `u0`, without a monitor.
    pub fn new(u0: Vec<f64>) -> Result<Self, ActuatorError> {
        Self::monitored(u0, None)
    }

    /// A hold that starts by applying `u0` and checks every command with `monitor`.
    pub fn monitored(u0: Vec<f64>, monitor: Option<Monitor>) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        let guard = Guard::new(monitor, u0.len())?;
        Ok(Self {
            u: u0,
            rejected: 0,
            guard,
        })
    }
}

impl SmartActuator for ZeroOrderHold {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        if let Some(v) = input_for_step(t, uplink, self.u.len(), &mut self.rejected)
            && self.guard.allows(x, v)
        {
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
    fn inadmissible(&self) -> u64 {
        self.guard.inadmissible
    }
    fn start(&mut self, x0: &[f64]) -> StartStatus {
        self.guard.start(x0, &mut self.u)
    }
}

/// Discrete integrator (eq. 3.21): u_t = u_{t-1} + theta_t v_t. Used by Additive Update.
/// With a monitor, an increment is applied only if (x_t, u_{t-1} + v) is admissible; without
/// one, an increment that would make u non-finite is still refused (counted as rejected).
#[derive(Debug, Clone)]
pub struct Integrator {
    u: Vec<f64>,
    rejected: u64,
    guard: Guard,
}

impl Integrator {
    /// An integrator that starts by applying `u0`, without a monitor.
    pub fn new(u0: Vec<f64>) -> Result<Self, ActuatorError> {
        Self::monitored(u0, None)
    }

    /// An integrator that starts by applying `u0` and checks every increment with `monitor`.
    pub fn monitored(u0: Vec<f64>, monitor: Option<Monitor>) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        let guard = Guard::new(monitor, u0.len())?;
        Ok(Self {
            u: u0,
            rejected: 0,
            guard,
        })
    }
}

impl SmartActuator for Integrator {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        if let Some(v) = input_for_step(t, uplink, self.u.len(), &mut self.rejected) {
            let next: Vec<f64> = self.u.iter().zip(v).map(|(u, dv)| u + dv).collect();
            if next.iter().any(|v| !v.is_finite()) {
                // Two increments of 1e308 overflow: nothing downstream can carry an inf.
                self.rejected += 1;
            } else if self.guard.allows(x, &next) {
                self.u = next;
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
    fn inadmissible(&self) -> u64 {
        self.guard.inadmissible
    }
    fn start(&mut self, x0: &[f64]) -> StartStatus {
        self.guard.start(x0, &mut self.u)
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
