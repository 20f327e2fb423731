//! The plant process as a sans-IO state machine: what `safeloop-plant` does with each message
//! of the actuator, without the link, the clock or the log (those are in its shell).
//!
//! Lock-step: the plant advances exactly one period per accepted input, so the discrete-time
//! model stays exact however late the actuator is. Per input u_k of step k, in the order of
//! the simulator's engine:
//!
//! 1. the record of step k is taken from the **true** state x_k, the measurement of x_k that
//!    was reported, u_k and the constrained output y_k = C x_k + D u_k (with the plant's own
//!    output map, so the nonlinear Segway reports its true tilt and saturated voltage);
//! 2. w_k is drawn (also when the plant has fallen, so that the streams stay aligned);
//! 3. the plant advances with u_k and w_k unless it has fallen;
//! 4. x_{k+1} is measured once and reported as the state of step k+1.
//!
//! Each state is measured exactly once, whatever the number of HELLOs that ask for it, so the
//! sensor-noise stream does not depend on timing; x_0, the known initial condition, is reported
//! as given. A state or output that is not finite counts as a violation
//! ([`crate::violation`]) and as fallen: the plant stops there.
//!
//! Sessions. The plant is physical: it keeps its state across actuator restarts. A HELLO
//! (new session, or a repeated one of the current session) is answered with the current
//! measured state as step 0 of that session, and re-synchronizes the step count: the first
//! input after it may carry any step (an actuator that lost the plant re-HELLOs and goes on at
//! its own step). After that, inputs must come in order: an input of another session, or of a
//! step other than the next, is refused with a [`ProcessError`] and the plant does not move
//! (it is a duplicate, or it belongs to a dead session; the actuator re-HELLOs when it gets no
//! answer).
//!
//! Bad inputs. An input of the right session and step but of the wrong length or with a
//! non-finite entry is refused ([`Stepped::refused`]), and the plant still advances one
//! period **holding the previous input** (zero before the first valid one): that is what a
//! zero-order-hold actuator stage does when handed garbage, and the actuator, which waits for
//! x_{k+1}, stays in lock-step. The record of the step names the input actually applied.

use nalgebra::DVector;
use serde::Serialize;

use crate::disturbance::Disturbance;
use crate::model::{LinearModel, Plant};

pub use crate::violation::VIOLATION_TOLERANCE;
use crate::violation::ViolationRule;

/// What the plant reports to the actuator: x_step of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct StateOut {
    /// The session it answers.
    pub session: u64,
    /// The step of the state.
    pub step: u64,
    /// The measured state.
    pub x: Vec<f64>,
    /// Whether the plant has fallen (it no longer moves).
    pub fallen: bool,
}

/// What happened at one step, from the plant's true state (the `/plant/state` log record).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// The step k (the actuator's numbering).
    pub step: u64,
    /// k times the period, in seconds.
    pub time: f64,
    /// The true state x_k.
    pub x: Vec<f64>,
    /// The measured x_k the actuator was given.
    pub x_meas: Vec<f64>,
    /// The input applied during step k.
    pub u: Vec<f64>,
    /// The true constrained output y_k.
    pub y: Vec<f64>,
    /// Whether some row of H y <= h was violated beyond [`VIOLATION_TOLERANCE`].
    pub violation: bool,
    /// max over the rows of H y - h at this step: negative inside the constraints.
    pub max_excess: f64,
    /// Whether the plant had fallen at step k.
    pub fallen: bool,
}

/// Why an input was not applied as sent (the plant held the previous one).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    /// Not one entry per plant input.
    #[error("input of step {step} has {got} entries, the plant has {expected} inputs")]
    Length {
        /// The step.
        step: u64,
        /// The plant's m.
        expected: usize,
        /// The entries sent.
        got: usize,
    },
    /// NaN or infinite.
    #[error("input of step {step}: entry {index} is {value}, not a finite number")]
    NonFinite {
        /// The step.
        step: u64,
        /// Which entry.
        index: usize,
        /// Its value.
        value: f64,
    },
}

impl InputError {
    /// The process exit code this error calls for: 2, the input sent is at fault.
    pub fn exit_code(&self) -> u8 {
        match self {
            InputError::Length { .. } | InputError::NonFinite { .. } => 2,
        }
    }
}

/// Why a message was ignored (the plant did not move).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProcessError {
    /// An input while no session is open (before any HELLO, or after BYE).
    #[error("input of session {session:#x} step {step}, but no session is open (no HELLO yet)")]
    NoSession {
        /// Its session.
        session: u64,
        /// Its step.
        step: u64,
    },
    /// An input of another session than the open one.
    #[error("input of session {got:#x} step {step}, but session {current:#x} is open")]
    WrongSession {
        /// The open session.
        current: u64,
        /// The input's session.
        got: u64,
        /// Its step.
        step: u64,
    },
    /// An input out of order (a duplicate, or a gap).
    #[error("input of step {got}, but the plant is at step {expected}")]
    Step {
        /// The step the plant is at.
        expected: u64,
        /// The input's step.
        got: u64,
    },
    /// The initial state does not fit the model.
    #[error("x0: {reason}")]
    X0 {
        /// Why.
        reason: String,
    },
}

impl ProcessError {
    /// The process exit code this error calls for: 2, the message or initial state handed to
    /// the plant is at fault (a peer's or the configuration's), not the plant.
    pub fn exit_code(&self) -> u8 {
        match self {
            ProcessError::NoSession { .. }
            | ProcessError::WrongSession { .. }
            | ProcessError::Step { .. }
            | ProcessError::X0 { .. } => 2,
        }
    }
}

/// One accepted input: the state to report and the record of the step.
#[derive(Debug, Clone, PartialEq)]
pub struct Stepped {
    /// x_{k+1}, to publish.
    pub state: StateOut,
    /// The record of step k.
    pub record: StepRecord,
    /// Set when the input was refused and the previous one held instead.
    pub refused: Option<InputError>,
}

/// Running statistics since the process started; serialized as the daemon's exit summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Periods simulated (one per accepted input).
    pub steps: u64,
    /// Steps with some violated row.
    pub violations: u64,
    /// The largest excess max(0, H y - h) of any row at any step (0 when always inside).
    pub max_excess: f64,
    /// max |y_i| over the steps, per constrained output.
    pub max_abs_y: Vec<f64>,
    /// Whether the plant has fallen.
    pub fallen: bool,
    /// Inputs refused (wrong length or non-finite); the previous input was held.
    pub refused: u64,
    /// Inputs ignored (no or another session, out of order); the plant did not move.
    pub ignored: u64,
    /// HELLOs that opened a new session.
    pub sessions: u64,
}

/// The plant process: a [`Plant`], its disturbance source and the session bookkeeping.
pub struct PlantProcess {
    plant: Box<dyn Plant>,
    disturbance: Disturbance,
    rule: ViolationRule,
    x_meas: DVector<f64>,
    u_held: DVector<f64>,
    session: Option<u64>,
    // None right after a HELLO: the next input sets the step.
    next_step: Option<u64>,
    stats: Stats,
}

impl std::fmt::Debug for PlantProcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantProcess")
            .field("model", &self.plant.model().name)
            .field("session", &self.session)
            .field("next_step", &self.next_step)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

fn finite(v: &[f64]) -> Option<(usize, f64)> {
    v.iter().copied().enumerate().find(|(_, x)| !x.is_finite())
}

impl PlantProcess {
    /// Starts the plant at `x0` (true state, design-model coordinates).
    pub fn new(
        mut plant: Box<dyn Plant>,
        disturbance: Disturbance,
        x0: &[f64],
    ) -> Result<Self, ProcessError> {
        let model = plant.model();
        let (n, m, p) = (model.n(), model.m(), model.p());
        if x0.len() != n {
            return Err(ProcessError::X0 {
                reason: format!(
                    "{} entries given, plant `{}` has {n} states",
                    x0.len(),
                    model.name
                ),
            });
        }
        if let Some((i, v)) = finite(x0) {
            return Err(ProcessError::X0 {
                reason: format!("entry {i} is {v}, not a finite number"),
            });
        }
        let rule = ViolationRule::new(model);
        plant.reset(&DVector::from_column_slice(x0));
        // x_0 is the known initial condition both sides start from (it is not measured): the
        // first measurement is x_1's, as in the simulator, so the sensor-noise stream is the
        // same in both.
        let x_meas = DVector::from_column_slice(x0);
        let fallen = plant.fallen();
        Ok(PlantProcess {
            plant,
            disturbance,
            rule,
            x_meas,
            u_held: DVector::zeros(m),
            session: None,
            next_step: None,
            stats: Stats {
                steps: 0,
                violations: 0,
                max_excess: 0.0,
                max_abs_y: vec![0.0; p],
                fallen,
                refused: 0,
                ignored: 0,
                sessions: 0,
            },
        })
    }

    /// The plant's design model.
    pub fn model(&self) -> &LinearModel {
        self.plant.model()
    }

    /// The open session, if any.
    pub fn session(&self) -> Option<u64> {
        self.session
    }

    /// The statistics so far.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The true state now.
    pub fn true_state(&self) -> Vec<f64> {
        self.plant.state().as_slice().to_vec()
    }

    /// A HELLO of `session`: opens it (or re-synchronizes it) and answers x_0 of it, the
    /// current measured state.
    pub fn on_hello(&mut self, session: u64) -> StateOut {
        if self.session != Some(session) {
            self.stats.sessions += 1;
        }
        self.session = Some(session);
        self.next_step = None;
        StateOut {
            session,
            step: 0,
            x: self.x_meas.as_slice().to_vec(),
            fallen: self.plant.fallen(),
        }
    }

    /// A BYE of `session`; returns whether it closed the open session (else it is ignored).
    pub fn on_bye(&mut self, session: u64) -> bool {
        if self.session == Some(session) {
            self.session = None;
            self.next_step = None;
            true
        } else {
            false
        }
    }

    /// A copy in the current state (`None` when its plant cannot be copied).
    pub fn fork(&self) -> Option<PlantProcess> {
        Some(PlantProcess {
            plant: self.plant.fork()?,
            disturbance: self.disturbance.clone(),
            rule: self.rule.clone(),
            x_meas: self.x_meas.clone(),
            u_held: self.u_held.clone(),
            session: self.session,
            next_step: self.next_step,
            stats: self.stats.clone(),
        })
    }

    /// The input of `step`: advances one period (see the module doc for what is refused).
    pub fn on_input(
        &mut self,
        session: u64,
        step: u64,
        u: &[f64],
    ) -> Result<Stepped, ProcessError> {
        self.on_input_with(session, step, u, None)
    }

    /// [`PlantProcess::on_input`] with the disturbance w_k (state coordinates, Bw w̄) imposed
    /// instead of drawn, for tests that put it at chosen vertices of W.
    pub fn on_input_with(
        &mut self,
        session: u64,
        step: u64,
        u: &[f64],
        w: Option<&DVector<f64>>,
    ) -> Result<Stepped, ProcessError> {
        let ignored = match (self.session, self.next_step) {
            (None, _) => Some(ProcessError::NoSession { session, step }),
            (Some(current), _) if current != session => Some(ProcessError::WrongSession {
                current,
                got: session,
                step,
            }),
            (Some(_), Some(expected)) if expected != step => Some(ProcessError::Step {
                expected,
                got: step,
            }),
            // The state of step + 1 must be nameable.
            (Some(_), _) if step == u64::MAX => Some(ProcessError::Step {
                expected: self.next_step.unwrap_or(0),
                got: step,
            }),
            _ => None,
        };
        if let Some(e) = ignored {
            self.stats.ignored += 1;
            return Err(e);
        }

        let m = self.plant.model().m();
        let refused = if u.len() != m {
            Some(InputError::Length {
                step,
                expected: m,
                got: u.len(),
            })
        } else {
            finite(u).map(|(index, value)| InputError::NonFinite { step, index, value })
        };
        if refused.is_some() {
            self.stats.refused += 1;
        } else {
            self.u_held = DVector::from_column_slice(u);
        }
        let u_vec = self.u_held.clone();

        let x_true = self.plant.state();
        let y = self.plant.constrained_output(&u_vec);
        // Signed, as the log's schema has it; a non-finite output is a violation of every row.
        let check = self.rule.check(self.plant.model(), &y);
        let (violation, max_excess) = (check.violated, check.max_signed);
        let x_finite = x_true.iter().all(|v| v.is_finite());
        let fallen = self.plant.fallen() || !x_finite;
        let w = match w {
            Some(w) => w.clone(),
            None => self.disturbance.draw(),
        };
        if !fallen {
            self.plant.step(&u_vec, &w);
        }
        let x_meas = std::mem::replace(&mut self.x_meas, self.plant.measure());

        let s = &mut self.stats;
        s.steps += 1;
        s.violations += u64::from(violation);
        s.max_excess = s.max_excess.max(max_excess.max(0.0));
        for (mx, yi) in s.max_abs_y.iter_mut().zip(y.iter()) {
            *mx = mx.max(yi.abs());
        }
        s.fallen |= fallen || self.plant.fallen();
        self.next_step = Some(step + 1);

        let record = StepRecord {
            step,
            time: step as f64 * self.plant.model().period,
            x: x_true.as_slice().to_vec(),
            x_meas: x_meas.as_slice().to_vec(),
            u: u_vec.as_slice().to_vec(),
            y: y.as_slice().to_vec(),
            violation,
            max_excess,
            fallen,
        };
        Ok(Stepped {
            state: StateOut {
                session,
                step: step + 1,
                x: self.x_meas.as_slice().to_vec(),
                fallen: self.plant.fallen(),
            },
            record,
            refused,
        })
    }
}
