//! Baselines of thesis 5.7.
//!
//! * Leader-follower with implicit communication: agent 1 (the leader) follows the trajectory
//!   of a standard RG on its own model (its own tilt and voltage limits, ideal channel),
//!   regardless of the others; each follower k measures its distance d to agent k-1 ideally and
//!   sets its position reference to p_k + K (d - d*), d* = 0.5 m, which is the law
//!   u = K (d - d*) read as a correction of the follower's own position. No network is used.
//! * Slow communication: [`crate::Strategy::Central`] on a design at T = 0.1 s with perfect
//!   links (the CLI's `rg-slow`).

use std::sync::Arc;

use nalgebra::DVector;

use crate::controller::{Commands, Feedback, MultiRg};
use crate::design::{DesignOptions, MultiDesign};
use crate::scheduler::RoundRobin;
use crate::system::REST_DISTANCE;
use crate::{MultiError, MultiSystem};

/// The leader-follower law of 5.7 for a line of agents.
pub struct LeaderFollower {
    leader: MultiRg,
    gain: f64,
    radius: f64,
    n: usize,
    last_leader: Option<DVector<f64>>,
    last_x: Option<Vec<f64>>,
}

impl LeaderFollower {
    /// For the Segway line of `design` with follower gain `gain` (finite, >= 0).
    pub fn new(design: &Arc<MultiDesign>, gain: f64) -> Result<Self, MultiError> {
        if !(gain.is_finite() && gain >= 0.0) {
            return Err(MultiError::Invalid(format!(
                "--gain {gain}: must be a finite number >= 0"
            )));
        }
        let sys = &design.system;
        let block =
            plant::builtin::model("segway", plant::Loop::PreStabilized, Some(sys.model.period))
                .map_err(MultiError::Plant)?;
        if sys.sensors.iter().any(|s| s.len() != block.n()) || !sys.decoupled() {
            return Err(MultiError::Invalid(format!(
                "{}: leader-follower is defined for a line of Segways",
                sys.name
            )));
        }
        let one = MultiSystem::from_blocks(
            "leader",
            std::slice::from_ref(&block),
            &["agent 1".into()],
            &[],
        )?;
        let leader_design = Arc::new(MultiDesign::new(one, DesignOptions::default())?);
        let leader = MultiRg::new(
            leader_design,
            Box::new(RoundRobin::single(1)),
            DVector::zeros(block.n()),
            DVector::zeros(1),
        );
        Ok(Self {
            leader,
            gain,
            radius: block.c_out[(0, 0)],
            n: sys.n_actuators(),
            last_leader: None,
            last_x: None,
        })
    }

    /// The inputs of step `t` from the true state x(t) (ideal sensing) and the reference.
    pub fn step(&mut self, t: u64, x: &DVector<f64>, r: &DVector<f64>) -> Commands {
        let ack = self.last_leader.as_ref().map(|v| v.as_slice().to_vec());
        let meas = self.last_x.as_ref().map(|x| x[0..4].to_vec());
        let acks = [ack.as_deref()];
        let measurements = [meas.as_deref()];
        let cmd = self.leader.step(
            t,
            &Feedback {
                acks: &acks,
                measurements: &measurements,
            },
            &r.rows(0, 1).into_owned(),
        );
        if let Some(v) = &cmd[0] {
            self.last_leader = Some(v.clone());
        }
        self.last_x = Some(x.iter().copied().collect());
        let mut out: Commands = vec![None; self.n];
        out[0] = self.last_leader.clone();
        for k in 1..self.n {
            let d = REST_DISTANCE + self.radius * (x[4 * (k - 1)] - x[4 * k]);
            let target = x[4 * k] + self.gain * (d - REST_DISTANCE) / self.radius;
            out[k] = Some(DVector::from_element(1, target));
        }
        out
    }
}
