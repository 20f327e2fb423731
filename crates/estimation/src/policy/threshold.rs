//! The one-step-ahead policy of decoupled systems (thesis 6.5). By Proposition 6.3 the action
//! minimizing C(P, u) maximizes sum_i psi_i(P_i) p_i(u) - mu sum(u): a choice among linear
//! functions of psi(P), hence thresholds in psi. (Eq. 6.44 prints "+ mu u" on both sides; the
//! cost (6.33) adds the power, so the maximized quantity subtracts it.) Proposition 6.5 writes
//! the regions out for two sensors with powers {0, P_max}.

use nalgebra::DMatrix;

use crate::arrivals::marginals;
use crate::error::EstimationError;
use crate::policy::{PowerProblem, argmin};

/// The action maximizing sum_i psi_i(P) p_i(u) - mu sum(u) (Proposition 6.3), valid when the
/// system is decoupled and each sensor observes its own subsystem.
pub fn psi_policy(
    problem: &PowerProblem,
    predicted: &DMatrix<f64>,
) -> Result<usize, EstimationError> {
    let n = problem.system.sensors();
    let psi = (0..n)
        .map(|i| problem.system.psi(predicted, i))
        .collect::<Result<Vec<_>, _>>()?;
    let scores: Vec<f64> = (0..problem.actions.len())
        .map(|u| {
            let p = marginals(&problem.probs[u], n);
            let gain: f64 = psi.iter().zip(&p).map(|(s, p)| s * p).sum();
            problem.power_cost(u) - gain
        })
        .collect();
    Ok(argmin(&scores, |u| problem.actions[u].iter().sum()).0)
}

/// Which action Proposition 6.5 prescribes for two sensors with powers {0, P_max}: the outcome
/// mask of the sensors that transmit ((1, 0) is 1, (0, 1) is 2, (1, 1) is 3).
pub fn proposition_6_5(problem: &PowerProblem, psi: [f64; 2]) -> Result<u32, EstimationError> {
    let find = |mask: u32| {
        problem
            .actions
            .iter()
            .position(|u| {
                (0..2).all(|i| {
                    (u[i] > 0.0) == (mask & (1 << i) != 0)
                        && (u[i] == 0.0 || u[i] == problem.p_max[i])
                })
            })
            .ok_or_else(|| {
                EstimationError::parameter(
                    "levels",
                    "Proposition 6.5 needs powers {0, P_max} for both sensors",
                )
            })
    };
    if problem.system.sensors() != 2 {
        return Err(EstimationError::parameter(
            "sensors",
            "Proposition 6.5 is for 2 sensors",
        ));
    }
    let (a10, a01, a11) = (find(1)?, find(2)?, find(3)?);
    let q1 = marginals(&problem.probs[a10], 2)[0];
    let q2 = marginals(&problem.probs[a01], 2)[1];
    let both = marginals(&problem.probs[a11], 2);
    let (mu1, mu2) = (problem.mu * problem.p_max[0], problem.mu * problem.p_max[1]);
    let s00 = psi[0] < mu1 / q1 && psi[1] < mu2 / q2;
    let s11 = (q1 - both[0]) * psi[0] + mu2 < both[1] * psi[1]
        && (q2 - both[1]) * psi[1] + mu1 < both[0] * psi[0];
    Ok(if s00 {
        0
    } else if s11 {
        3
    } else if q1 * psi[0] - mu1 > q2 * psi[1] - mu2 {
        1
    } else {
        2
    })
}
