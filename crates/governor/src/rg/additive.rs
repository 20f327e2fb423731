//! Additive Update (eqs. 3.28-3.32): increments admissible for every uplink pattern,
//! integrated by the plant.

use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::core::{Core, Prediction, RgOptions, closest_admissible, scalar_interval};
use super::design::{RgDesign, WorstCase};

use crate::worst_case::{self, Row};
use crate::{Controller, Diagnostics, GovernorError};

/// Above this many non-zero pending increments, Additive Update stops enumerating the possible
/// applied inputs for its cost (2^k of them) and uses their interval hull instead.
pub const AU_EXACT_COST_LIMIT: usize = 14;

/// Additive Update (eqs. 3.28-3.32): increments admissible for every uplink pattern, applied by
/// an integrator.
#[derive(Clone)]
pub struct AdditiveUpdate(Core);

impl AdditiveUpdate {
    /// Starts from the known initial condition (x_0, u_0).
    pub fn new(
        design: Arc<RgDesign>,
        initial: &Downlink,
        opts: RgOptions,
    ) -> Result<Self, GovernorError> {
        Core::new(design, initial, opts).map(Self)
    }

    fn decide(
        core: &mut Core,
        i: usize,
        target: &DVector<f64>,
    ) -> Result<Option<DVector<f64>>, GovernorError> {
        let pred = Prediction::new(&core.design, &core.history, i);
        let inputs = core.inputs();
        let len = pred.coef.nrows();
        let scalars: Vec<Option<f64>> = inputs.iter().map(|v| v.map(|v| v[0])).collect();
        let c: Vec<f64> = (0..pred.rows())
            .map(|r| {
                let worst = if pred.m == 1 && core.opts.worst_case != WorstCase::BruteForce {
                    let coef = &pred.coef.as_slice()[r * len..(r + 1) * len];
                    worst_case::au_scalar_rev(coef, &scalars, pred.g_u[(r, 0)])
                } else {
                    let coef = pred.row_coef(r);
                    let row = Row {
                        coef: &coef,
                        inputs: &inputs,
                    };
                    let extra: Vec<f64> = pred.g_u.row(r).iter().copied().collect();
                    match core.opts.worst_case {
                        WorstCase::BruteForce => worst_case::au_brute_force(&row, &extra),
                        _ => worst_case::au_worst_case(&row, &extra),
                    }
                };
                pred.rhs[r] - pred.free[r] - worst
            })
            .collect();
        let pending: Vec<&DVector<f64>> = core.history.sent.iter().flatten().collect();
        let u_all = pending
            .iter()
            .fold(core.history.u_s.clone(), |acc, d| acc + *d);
        let v = if pred.m == 1 {
            scalar_interval(&pred.g_u, &c).map(|(lo, hi)| {
                DVector::from_element(
                    1,
                    au_scalar_choice(target[0], core.history.u_s[0], &pending, u_all[0], lo, hi),
                )
            })
        } else {
            // Vector inputs: cost evaluated at the all-arrived input (documented simplification).
            closest_admissible(&pred.g_u, &c, &(target - &u_all))?
        };
        let Some(v) = v else {
            core.diag.infeasible += 1;
            return Ok(None);
        };
        // A zero increment changes nothing: send an empty packet and keep the uncertainty small.
        Ok((v.amax() > 1e-12).then_some(v))
    }
}

/// Scalar AU step: the v in [lo, hi] minimizing min_Θ |r - û(Θ) - v| (eq. 3.31), ties broken
/// towards the all-arrived input.
fn au_scalar_choice(
    r: f64,
    u_s: f64,
    pending: &[&DVector<f64>],
    u_all: f64,
    lo: f64,
    hi: f64,
) -> f64 {
    let nonzero: Vec<f64> = pending.iter().map(|d| d[0]).filter(|d| *d != 0.0).collect();
    let candidates: Vec<f64> = if nonzero.len() <= AU_EXACT_COST_LIMIT {
        let mut sums = vec![u_s];
        for d in &nonzero {
            let more: Vec<f64> = sums.iter().map(|s| s + d).collect();
            sums.extend(more);
        }
        sums
    } else {
        // Interval hull of the reachable applied inputs.
        let neg: f64 = nonzero.iter().filter(|d| **d < 0.0).sum();
        let pos: f64 = nonzero.iter().filter(|d| **d > 0.0).sum();
        let (a, b) = (u_s + neg, u_s + pos);
        vec![(r - u_all.clamp(lo, hi)).clamp(a, b)]
    };
    let mut best = (f64::INFINITY, f64::INFINITY, 0.0);
    for u_hat in candidates {
        let v = (r - u_hat).clamp(lo, hi);
        let key = ((r - u_hat - v).abs(), (u_hat - u_all).abs());
        if key.0 < best.0 - 1e-15 || ((key.0 - best.0).abs() <= 1e-15 && key.1 < best.1) {
            best = (key.0, key.1, v);
        }
    }
    best.2
}

impl Controller for AdditiveUpdate {
    fn name(&self) -> &'static str {
        "rg-au"
    }

    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        self.0.compute(t, downlink, r, Self::decide)
    }

    fn diagnostics(&self) -> Diagnostics {
        self.0.diag.clone()
    }
}
