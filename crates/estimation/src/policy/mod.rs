//! Transmission power allocation for remote estimation (thesis 6.3-6.6).
//!
//! - [`PowerProblem`]: system, channel, action set, power weight mu and discount beta, with the
//!   outcome distribution of every action and the one-step cost C(P, u) of (6.33).
//! - [`systems`]: the two-drones and two-Segways examples of 6.6.
//! - [`bounds`]: the existence conditions of Lemma 6.1.
//! - [`grid`]: the discretized covariance space (k-means on visited covariances, as in 6.6).
//! - [`dp`]: value iteration (infinite horizon), finite horizon, brute force on small grids.
//! - [`threshold`]: the one-step-ahead policy of decoupled systems (Propositions 6.3 and 6.5).
//! - [`simulate`]: a policy's mean error-covariance trace and mean transmit power.

pub mod bounds;
pub mod dp;
pub mod grid;
pub mod simulate;
pub mod systems;
pub mod threshold;

use nalgebra::DMatrix;
use serde::Serialize;

use crate::arrivals;
use crate::channel::{Channel, Receiver};
use crate::error::{EstimationError, check_positive};
use crate::kalman::MultiSensorSystem;

/// Nodes per axis of the numerical integration used for more than two sensors.
const INTEGRATION_POINTS: usize = 200;

/// The hardware a policy may use: power levels per sensor and whether several sensors may
/// transmit in one slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Hardware {
    /// `levels` evenly spaced powers from 0 to P_max (levels >= 2), any combination of sensors.
    Levels(usize),
    /// "Simple tx" of 6.6: powers {0, P_max} and at most one sensor per slot.
    SingleTransmitter,
}

/// A power allocation problem: everything a policy needs besides the current covariance.
#[derive(Debug, Clone)]
pub struct PowerProblem {
    /// The system and its sensors.
    pub system: MultiSensorSystem,
    /// The channel and receiver.
    pub channel: Channel,
    /// Each sensor's maximum transmit power P_i,max.
    pub p_max: Vec<f64>,
    /// The admissible power vectors (6.30).
    pub actions: Vec<Vec<f64>>,
    /// P(outcome | action): `probs[u][mask]`.
    pub probs: Vec<Vec<f64>>,
    /// Weight mu of the transmit power in the cost (6.33).
    pub mu: f64,
    /// Discount factor beta of (6.32) and (6.42).
    pub beta: f64,
}

impl PowerProblem {
    /// Builds the action set of `hardware` and the outcome distribution of every action
    /// (closed forms for two sensors, numerical integration beyond).
    pub fn new(
        system: MultiSensorSystem,
        channel: Channel,
        p_max: Vec<f64>,
        hardware: Hardware,
        mu: f64,
        beta: f64,
    ) -> Result<Self, EstimationError> {
        channel.validate()?;
        let n = system.sensors();
        if channel.sensors() != n || p_max.len() != n {
            return Err(EstimationError::Dimension(format!(
                "{n} sensors, {} channel gains, {} maximum powers",
                channel.sensors(),
                p_max.len()
            )));
        }
        for &p in &p_max {
            check_positive("p_max", p)?;
        }
        crate::error::check_non_negative("mu", mu)?;
        if !(beta > 0.0 && beta <= 1.0) {
            return Err(EstimationError::parameter(
                "beta",
                format!("{beta} is not in (0, 1]"),
            ));
        }
        let actions = enumerate_actions(&p_max, hardware)?;
        let probs = actions
            .iter()
            .map(|u| outcome_distribution(&channel, u))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(PowerProblem {
            system,
            channel,
            p_max,
            actions,
            probs,
            mu,
            beta,
        })
    }

    /// The same problem with another power weight (the outcome table is reused).
    pub fn with_mu(&self, mu: f64) -> Self {
        PowerProblem { mu, ..self.clone() }
    }

    /// Number of outcomes 2^N.
    pub fn outcomes(&self) -> usize {
        1 << self.system.sensors()
    }

    /// mu times the total transmit power of action `u`.
    pub fn power_cost(&self, u: usize) -> f64 {
        self.mu * self.actions[u].iter().sum::<f64>()
    }

    /// Tr g(P, gamma) for every outcome gamma: the one-step traces every action mixes.
    pub fn next_traces(&self, predicted: &DMatrix<f64>) -> Result<Vec<f64>, EstimationError> {
        (0..self.outcomes() as u32)
            .map(|m| Ok(self.system.next(predicted, m)?.trace()))
            .collect()
    }

    /// C(P, u) = E[Tr g(P, u)] + mu sum(u) (6.33) for every action, from `next_traces`.
    pub fn costs_from_traces(&self, traces: &[f64]) -> Vec<f64> {
        (0..self.actions.len())
            .map(|u| {
                let e: f64 = self.probs[u].iter().zip(traces).map(|(p, t)| p * t).sum();
                e + self.power_cost(u)
            })
            .collect()
    }

    /// The action minimizing the one-step cost C(P, u) by enumeration (the K = 1 policy), and
    /// its cost; ties go to the lower total power, then to the lower index.
    pub fn one_step(&self, predicted: &DMatrix<f64>) -> Result<(usize, f64), EstimationError> {
        let costs = self.costs_from_traces(&self.next_traces(predicted)?);
        Ok(argmin(&costs, |u| self.actions[u].iter().sum()))
    }
}

/// The index and value of the smallest entry; near-ties (1e-12 relative) go to the smaller
/// `tie(u)`, then to the lower index.
pub(crate) fn argmin(values: &[f64], tie: impl Fn(usize) -> f64) -> (usize, f64) {
    let mut best = 0;
    for u in 1..values.len() {
        let tol = 1e-12 * values[best].abs().max(1.0);
        if values[u] < values[best] - tol || (values[u] <= values[best] + tol && tie(u) < tie(best))
        {
            best = u;
        }
    }
    (best, values[best])
}

/// The power vectors of `hardware`.
pub fn enumerate_actions(
    p_max: &[f64],
    hardware: Hardware,
) -> Result<Vec<Vec<f64>>, EstimationError> {
    let n = p_max.len();
    match hardware {
        Hardware::SingleTransmitter => {
            let mut out = vec![vec![0.0; n]];
            for i in 0..n {
                let mut u = vec![0.0; n];
                u[i] = p_max[i];
                out.push(u);
            }
            Ok(out)
        }
        Hardware::Levels(m) => {
            if m < 2 {
                return Err(EstimationError::parameter(
                    "levels",
                    format!("{m}: need at least 2 (0 and P_max)"),
                ));
            }
            let total = m
                .checked_pow(n as u32)
                .filter(|&t| t <= 4096)
                .ok_or_else(|| {
                    EstimationError::parameter("levels", format!("{m}^{n} actions: at most 4096"))
                })?;
            let mut out = Vec::with_capacity(total);
            for code in 0..total {
                let mut c = code;
                let u = (0..n)
                    .map(|i| {
                        let level = c % m;
                        c /= m;
                        p_max[i] * level as f64 / (m - 1) as f64
                    })
                    .collect();
                out.push(u);
            }
            Ok(out)
        }
    }
}

/// P(outcome | powers): closed form for two sensors, numerical integration otherwise.
pub fn outcome_distribution(
    channel: &Channel,
    powers: &[f64],
) -> Result<Vec<f64>, EstimationError> {
    if channel.sensors() == 2 {
        Ok(arrivals::closed_form(channel, powers)?.to_vec())
    } else {
        arrivals::integrate(channel, powers, INTEGRATION_POINTS)
    }
}

/// A receiver's name as the policy comparison of 6.6 calls it.
pub fn policy_name(receiver: Receiver, hardware: Hardware) -> String {
    match hardware {
        Hardware::SingleTransmitter => "Simple tx".into(),
        Hardware::Levels(m) => match receiver {
            Receiver::Simple => format!("Simple rc (M = {m})"),
            Receiver::Sic => format!("SIC (M = {m})"),
        },
    }
}
