//! What one step of a run was, as the plant side saw it (true state) and as the channels
//! decided: the record the engine returns, the summary accumulates and the plots draw.

use serde::Serialize;
use wire::Command;

/// What the controller handed to the uplink at a step.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Sent {
    /// Nothing (step 0: the initial condition needs no command).
    Nothing,
    /// An empty packet.
    Empty,
    /// An input update.
    Input(Vec<f64>),
    /// An input sequence with its time stamp (MPC family).
    Sequence {
        /// Time stamp q_t.
        q: u64,
        /// The inputs, one per step from the target step on.
        inputs: Vec<Vec<f64>>,
    },
}

impl From<&Command> for Sent {
    fn from(c: &Command) -> Self {
        match c {
            Command::Empty => Sent::Empty,
            Command::Input(v) => Sent::Input(v.clone()),
            Command::Sequence { q, inputs } => Sent::Sequence {
                q: *q,
                inputs: inputs.clone(),
            },
        }
    }
}

/// One step of a run, as the plant side saw it (true state) and as the channels decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// Step index.
    pub t: u64,
    /// t * T in seconds.
    pub time: f64,
    /// Desired reference r_t, in tracked-output units.
    pub r: Vec<f64>,
    /// True state x_t.
    pub x: Vec<f64>,
    /// Measured state (what the actuator and the downlink got).
    pub x_meas: Vec<f64>,
    /// Applied input u_t.
    pub u: Vec<f64>,
    /// True constrained output y_t = C x_t + D u_t.
    pub y: Vec<f64>,
    /// True tracked output C_out x_t.
    pub tracked: Vec<f64>,
    /// The command computed for this step.
    pub sent: Sent,
    /// theta_t: the uplink packet of step t reached the actuator in time.
    pub theta: bool,
    /// gamma_t: the downlink packet of step t reaches the controller in time for step t+1.
    pub gamma: bool,
    /// Steps since the actuator last received a packet (0 iff theta_t).
    pub blackout_up: u64,
    /// Downlink blackout the controller was in when computing step t (thesis A.3:
    /// bo_t = 0 iff gamma_{t-1}, else bo_{t-1} + 1).
    pub blackout_down: u64,
    /// Θ_t: the packet of step t changed what the actuator applies. For the MPC family the
    /// mismatch variable of thesis eq. 4.20 (the sequence of step t was adopted, s_t = t); for
    /// the others, a non-empty packet arrived. Step 0 (the known initial condition) is true.
    pub consistent: bool,
    /// The actuator status s_t sent on the downlink (empty for the RG actuators).
    pub s: Vec<f64>,
    /// Some row of H y_t <= h is violated ([`plant::violation`]).
    pub violation: bool,
    /// The plant has fallen and no longer moves.
    pub fallen: bool,
}
