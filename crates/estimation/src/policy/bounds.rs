//! The existence conditions of a stationary optimal policy (Lemma 6.1): a set J of sensors
//! with (A, C_J) detectable, the perfect multi-packet reception probability p_mp (6.36), the
//! worst-channel arrival probability p_wc (6.37), and Lambda(A) = 1 - 1/prod|lambda_u|^2.

use serde::Serialize;

use crate::error::EstimationError;
use crate::policy::{PowerProblem, outcome_distribution};

/// Lemma 6.1 evaluated for one sensor set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExistenceBounds {
    /// The sensor set J (0-based).
    pub set: Vec<usize>,
    /// p_mp: every sensor of J at P_max, the others silent, all of J received (6.36).
    pub p_mp: f64,
    /// p_wc: the smallest arrival probability of a sensor of J transmitting alone at P_max (6.37).
    pub p_wc: f64,
    /// Lambda(A) = 1 - 1/prod |unstable eigenvalues|^2.
    pub lambda_a: f64,
    /// Lambda(A^|J|).
    pub lambda_a_j: f64,
    /// Condition 1: p_mp > Lambda(A).
    pub condition_mp: bool,
    /// Condition 2: p_wc > Lambda(A^|J|).
    pub condition_wc: bool,
    /// For a system with one unstable eigenvalue: condition 1 holds iff |lambda_u| < this.
    pub eigenvalue_bound_mp: f64,
    /// For a system with one unstable eigenvalue: condition 2 holds iff |lambda_u| < this.
    pub eigenvalue_bound_wc: f64,
}

/// Lemma 6.1's quantities for the sensor set `set` of `problem`.
pub fn existence_bounds(
    problem: &PowerProblem,
    set: &[usize],
) -> Result<ExistenceBounds, EstimationError> {
    let n = problem.system.sensors();
    if set.is_empty() || set.iter().any(|&i| i >= n) {
        return Err(EstimationError::parameter(
            "set",
            format!("{set:?}: sensors are 0..{n}"),
        ));
    }
    let mut u = vec![0.0; n];
    let mut mask = 0u32;
    for &i in set {
        u[i] = problem.p_max[i];
        mask |= 1 << i;
    }
    let p_mp = outcome_distribution(&problem.channel, &u)?[mask as usize];
    let mut p_wc = f64::INFINITY;
    for &i in set {
        let mut alone = vec![0.0; n];
        alone[i] = problem.p_max[i];
        p_wc = p_wc.min(outcome_distribution(&problem.channel, &alone)?[1 << i]);
    }
    let prod: f64 = problem
        .system
        .a
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .filter(|&m| m > 1.0)
        .map(|m| m * m)
        .product();
    let j = set.len() as i32;
    let lambda_a = 1.0 - 1.0 / prod;
    let lambda_a_j = 1.0 - 1.0 / prod.powi(j);
    Ok(ExistenceBounds {
        set: set.to_vec(),
        p_mp,
        p_wc,
        lambda_a,
        lambda_a_j,
        condition_mp: p_mp > lambda_a,
        condition_wc: p_wc > lambda_a_j,
        eigenvalue_bound_mp: (1.0 - p_mp).powf(-0.5),
        eigenvalue_bound_wc: (1.0 - p_wc).powf(-0.5 / j as f64),
    })
}
