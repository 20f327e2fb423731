//! A state jump the plant reports: for the RG actuators (zero-order hold, integrator) with a
//! monitor, the pair (measured x_t, held input) left the monitor's set M although the pair of
//! the step before was in it. M is robustly invariant under holding the input for every
//! disturbance in W, so that cannot happen while the plant follows its model: the plant moved
//! by more than the model and W explain (pushed, re-placed, reset by its driver). The actuator
//! then starts a new session from the measured state, as after a plant restart.

use std::time::{Duration, Instant};

use actuator::{ActuatorSpec, Monitor};

/// At most one new session per this long: a model that does not match the plant (the monitor
/// is built on the design model) must not make every step a session start.
const AT_MOST_EVERY: Duration = Duration::from_secs(1);

/// Watches the measured states for jumps.
#[derive(Default)]
pub(super) struct JumpWatch {
    monitor: Option<Monitor>,
    /// Whether the last step's (x, u) was in M.
    inside: bool,
    /// Whether this step's (x, held input) is in M.
    now: bool,
    last: Option<Instant>,
}

impl JumpWatch {
    /// A watch for `spec`: only the RG actuators with a monitor set have one.
    pub(super) fn new(spec: &ActuatorSpec) -> Self {
        let monitor = match spec {
            ActuatorSpec::ZeroOrderHold { .. } | ActuatorSpec::Integrator { .. } => {
                actuator::monitor::from_spec(spec.monitor()).ok().flatten()
            }
            _ => None,
        };
        JumpWatch {
            monitor,
            inside: false,
            now: false,
            last: None,
        }
    }

    /// Step t's measured state `x` with the input `held` since t-1: whether it jumped.
    pub(super) fn jumped(&mut self, x: &[f64], held: &[f64]) -> bool {
        let Some(m) = &self.monitor else {
            return false;
        };
        self.now = m.admits(x, held);
        let jump =
            self.inside && !self.now && self.last.is_none_or(|l| l.elapsed() >= AT_MOST_EVERY);
        if jump {
            self.last = Some(Instant::now());
            self.inside = false;
        }
        jump
    }

    /// This step's input was applied: the pair the next step is judged from is in M if the
    /// held one was, or if the input `changed` (the actuator's own monitor admitted it at
    /// this x), so one set check per tick suffices.
    pub(super) fn applied(&mut self, changed: bool) {
        self.inside = self.monitor.is_some() && (changed || self.now);
    }

    /// A session started at `x` with input `u`.
    pub(super) fn started(&mut self, x: &[f64], u: &[f64]) {
        self.inside = self.monitor.as_ref().is_some_and(|m| m.admits(x, u));
    }

    /// No state this step (or a new session): nothing to compare the next one with.
    pub(super) fn forget(&mut self) {
        self.inside = false;
    }
}
