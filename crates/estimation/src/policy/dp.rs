//! Dynamic programming on the covariance grid: value iteration for the discounted
//! infinite-horizon problem (optimality equation 6.40), backward induction for the finite
//! horizon (6.42), policy evaluation, and brute force over all stationary policies of a small
//! grid. The one-step cost uses the exact next covariances; the continuation value that of
//! the nearest grid point.

use nalgebra::DMatrix;
use serde::Serialize;

use crate::error::EstimationError;
use crate::policy::grid::CovarianceGrid;
use crate::policy::{PowerProblem, argmin};

/// Where each grid point goes under each outcome, and the exact trace it reaches.
#[derive(Debug, Clone)]
pub struct Transitions {
    /// `next[d][mask]`: the grid point nearest to g(P_d, mask).
    pub next: Vec<Vec<usize>>,
    /// `costs[d][u]`: C(P_d, u) of (6.33), exact.
    pub costs: Vec<Vec<f64>>,
}

impl Transitions {
    /// Tabulates the grid's transitions and one-step costs for `problem`.
    pub fn new(problem: &PowerProblem, grid: &CovarianceGrid) -> Result<Self, EstimationError> {
        let mut next = Vec::with_capacity(grid.len());
        let mut costs = Vec::with_capacity(grid.len());
        for p in &grid.centroids {
            let mut row = Vec::with_capacity(problem.outcomes());
            for m in 0..problem.outcomes() as u32 {
                row.push(grid.nearest(&problem.system.next(p, m)?));
            }
            next.push(row);
            costs.push(problem.costs_from_traces(&problem.next_traces(p)?));
        }
        Ok(Transitions { next, costs })
    }
}

/// A value function and its greedy policy on the grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solution {
    /// Value of each grid point.
    pub value: Vec<f64>,
    /// Action index at each grid point.
    pub policy: Vec<usize>,
    /// Iterations (value iteration) or stages (finite horizon) run.
    pub iterations: usize,
    /// max |V_k+1 - V_k| of the last iteration (0 for the finite horizon).
    pub residual: f64,
}

/// Q(d, u) = C(P_d, u) + beta sum_gamma p(gamma | u) V(next(d, gamma)) for every action.
pub fn q_values(problem: &PowerProblem, tr: &Transitions, value: &[f64], d: usize) -> Vec<f64> {
    (0..problem.actions.len())
        .map(|u| {
            let cont: f64 = problem.probs[u]
                .iter()
                .zip(&tr.next[d])
                .map(|(p, &j)| p * value[j])
                .sum();
            tr.costs[d][u] + problem.beta * cont
        })
        .collect()
}

/// One Bellman backup: the new value and greedy action of every grid point.
fn backup(problem: &PowerProblem, tr: &Transitions, value: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut v = Vec::with_capacity(value.len());
    let mut pol = Vec::with_capacity(value.len());
    for d in 0..value.len() {
        let q = q_values(problem, tr, value, d);
        let (u, best) = argmin(&q, |u| problem.actions[u].iter().sum());
        v.push(best);
        pol.push(u);
    }
    (v, pol)
}

/// Value iteration from V = 0 until max |V_k+1 - V_k| <= `tolerance` (a contraction of modulus
/// beta, so the value is then within tolerance beta / (1 - beta) of the fixed point).
pub fn value_iteration(
    problem: &PowerProblem,
    tr: &Transitions,
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution, EstimationError> {
    if problem.beta >= 1.0 {
        return Err(EstimationError::parameter(
            "beta",
            "value iteration needs beta < 1",
        ));
    }
    let mut value = vec![0.0; tr.next.len()];
    for it in 1..=max_iterations {
        let (v, policy) = backup(problem, tr, &value);
        let residual = v
            .iter()
            .zip(&value)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        value = v;
        if residual <= tolerance {
            return Ok(Solution {
                value,
                policy,
                iterations: it,
                residual,
            });
        }
    }
    Err(EstimationError::Numerical(format!(
        "value iteration: no convergence to {tolerance} in {max_iterations} iterations"
    )))
}

/// Backward induction over `horizon` stages from V_0 = 0: the value V_K and the first-stage
/// policy of the K-step problem (K = 1 is the one-step-ahead policy on the grid).
pub fn finite_horizon(
    problem: &PowerProblem,
    tr: &Transitions,
    horizon: usize,
) -> Result<Solution, EstimationError> {
    if horizon == 0 {
        return Err(EstimationError::parameter(
            "horizon",
            "need at least 1 stage",
        ));
    }
    let mut value = vec![0.0; tr.next.len()];
    let mut policy = vec![0; tr.next.len()];
    for _ in 0..horizon {
        let (v, pol) = backup(problem, tr, &value);
        value = v;
        policy = pol;
    }
    Ok(Solution {
        value,
        policy,
        iterations: horizon,
        residual: 0.0,
    })
}

/// The discounted value of a stationary policy on the grid: (I - beta T_pi)^-1 c_pi.
pub fn evaluate_policy(
    problem: &PowerProblem,
    tr: &Transitions,
    policy: &[usize],
) -> Result<Vec<f64>, EstimationError> {
    let d = policy.len();
    let mut m = DMatrix::<f64>::identity(d, d);
    let mut c = nalgebra::DVector::<f64>::zeros(d);
    for (i, &u) in policy.iter().enumerate() {
        c[i] = tr.costs[i][u];
        for (mask, &p) in problem.probs[u].iter().enumerate() {
            m[(i, tr.next[i][mask])] -= problem.beta * p;
        }
    }
    let v = m
        .lu()
        .solve(&c)
        .ok_or_else(|| EstimationError::Numerical("policy evaluation: singular system".into()))?;
    Ok(v.iter().copied().collect())
}

/// The best stationary deterministic policy by enumerating all |U|^D of them (small grids
/// only): its value (pointwise, the minimum over policies) and the policy attaining it.
pub fn brute_force(
    problem: &PowerProblem,
    tr: &Transitions,
) -> Result<(Vec<f64>, Vec<usize>), EstimationError> {
    let d = tr.next.len();
    let a = problem.actions.len();
    let total = (a as u64)
        .checked_pow(d as u32)
        .filter(|&t| t <= 1_000_000)
        .ok_or_else(|| EstimationError::parameter("grid", format!("{a}^{d} policies: too many")))?;
    let mut best: Option<(f64, Vec<f64>, Vec<usize>)> = None;
    for code in 0..total {
        let mut c = code;
        let policy: Vec<usize> = (0..d)
            .map(|_| {
                let u = (c % a as u64) as usize;
                c /= a as u64;
                u
            })
            .collect();
        let v = evaluate_policy(problem, tr, &policy)?;
        let sum: f64 = v.iter().sum();
        if best.as_ref().is_none_or(|(s, _, _)| sum < *s) {
            best = Some((sum, v, policy));
        }
    }
    best.map(|(_, v, p)| (v, p))
        .ok_or_else(|| EstimationError::Numerical("no policy".into()))
}
