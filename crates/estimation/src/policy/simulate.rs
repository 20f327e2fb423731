//! Running a policy: the long-run mean of Tr P(t+1|t) and of the transmit power (normalized
//! by P_max, as the axes of thesis Figs. 6.6-6.8).

use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::EstimationError;
use crate::policy::grid::{CovarianceGrid, draw};
use crate::policy::{PowerProblem, threshold};

/// How a policy picks the next powers from the current covariance.
#[derive(Debug, Clone, Copy)]
pub enum Policy<'a> {
    /// Minimize C(P, u) by enumeration at the exact covariance (K = 1).
    OneStep,
    /// The psi form of the one-step policy (Proposition 6.3, decoupled systems).
    Psi,
    /// The action stored at the nearest grid point (value iteration, finite horizon).
    Lookup {
        /// The grid.
        grid: &'a CovarianceGrid,
        /// The action index of each grid point.
        actions: &'a [usize],
    },
    /// Always the same action.
    Fixed(usize),
}

/// A policy's long-run averages.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Performance {
    /// Mean Tr P(t+1|t).
    pub mean_trace: f64,
    /// Mean total transmit power over P_max.
    pub mean_power: f64,
    /// Fraction of slots with two or more sensors transmitting.
    pub simultaneous: f64,
    /// Steps averaged.
    pub steps: usize,
}

/// The action `policy` takes at covariance `p`.
pub fn act(
    problem: &PowerProblem,
    policy: Policy<'_>,
    p: &DMatrix<f64>,
) -> Result<usize, EstimationError> {
    Ok(match policy {
        Policy::OneStep => problem.one_step(p)?.0,
        Policy::Psi => threshold::psi_policy(problem, p)?,
        Policy::Lookup { grid, actions } => actions[grid.nearest(p)],
        Policy::Fixed(u) => u,
    })
}

/// Runs `policy` for `burn_in + steps` steps from P(0) = Q and averages the last `steps`.
pub fn simulate(
    problem: &PowerProblem,
    policy: Policy<'_>,
    burn_in: usize,
    steps: usize,
    seed: u64,
) -> Result<Performance, EstimationError> {
    if steps == 0 {
        return Err(EstimationError::parameter("steps", "need at least 1"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut p = problem.system.q.clone();
    let (mut trace, mut power, mut simultaneous) = (0.0, 0.0, 0usize);
    let pmax = problem.p_max.iter().cloned().fold(0.0, f64::max);
    for t in 0..burn_in + steps {
        let u = act(problem, policy, &p)?;
        let outcome = draw(&problem.probs[u], &mut rng);
        p = problem.system.next(&p, outcome)?;
        if t >= burn_in {
            trace += p.trace();
            power += problem.actions[u].iter().sum::<f64>() / pmax;
            if problem.actions[u].iter().filter(|&&x| x > 0.0).count() >= 2 {
                simultaneous += 1;
            }
        }
    }
    Ok(Performance {
        mean_trace: trace / steps as f64,
        mean_power: power / steps as f64,
        simultaneous: simultaneous as f64 / steps as f64,
        steps,
    })
}
