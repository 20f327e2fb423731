//! Reference Reset (eqs. 3.22-3.27): the input admissible for every uplink pattern of the
//! blackout, held by the plant.
//!
//! # The discard rule under noise
//!
//! Thesis 3.5 discards v_t (sends an empty packet) when ||r - v_t|| > ||r - u_{t-i_t-1}||, so
//! that the known applied input s_t = u_{t-i_t-1} never moves away from r (step 2 of the proof
//! of Prop. 3.3). Here the rule has one exception: **at i_t = 0, when the known applied input
//! u_{t-1} is not itself admissible at the predicted state x̂(t)**, v_t is sent. Below, "u_s
//! admissible" means (x̂(t), u_s) ∈ Õ∞(0), checked with the same rows and tolerance as v_t.
//!
//! Why: on a plant the model does not cover (a nonlinear robot, quantized and noisy sensors
//! beyond W), the measured state jitters, the admissible interval moves with it and can leave
//! u_{t-1} outside. The thesis rule then keeps u_{t-1}, an input the controller has just
//! computed to be inadmissible, and does so exactly when the interval has moved towards the
//! origin, i.e. it keeps the stale, larger input. The exception sends the closest admissible
//! input instead (the most recent admissible one).
//!
//! What still holds, and why:
//! - **Prop. 3.1 (feasibility) and 3.2 (safety)** do not use the discard rule: every v_t sent is
//!   a solution of (3.26)-(3.27), and the proof of 3.1 only uses that each sent v_{t-j} was
//!   admissible for its blackout. Sending v_t instead of an empty packet adds an admissible
//!   candidate, so both hold unchanged, for every W.
//! - **Prop. 3.3 (convergence, W = {0})**: the exception never fires when the model is exact.
//!   At i_t = 0 the downlink of t-1 arrived, so Prop. 3.1 gives (x̂(t), u_{t-1}) ∈ Õ∞(0):
//!   u_{t-1} is admissible and v_t, the admissible input closest to r, is at least as close to r
//!   as u_{t-1}, so the thesis rule would not discard it either. The same argument holds for
//!   any disturbance inside the design's W (Prop. 3.1 holds for every w ∈ W). So on every run
//!   the model covers, the governor is the thesis' step for step and the proof of 3.3 applies
//!   as it is; the exception changes behaviour only on a run where x̂(t) left what W covers,
//!   where 3.1-3.3 give no guarantee to keep.
//! - Blackouts (i_t > 0) keep the thesis rule: there the held input is unknown (one of u_s and
//!   the inputs sent since), and admissibility of u_s alone would not say which one is held.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use wire::{Command, Downlink};

use super::core::{Core, Prediction, RgOptions, V_FREE_ROW_TOL, closest_admissible};
use super::design::{RgDesign, WorstCase};

use crate::worst_case::{self, Row};
use crate::{Controller, Diagnostics, GovernorError};

/// Reference Reset (eqs. 3.22-3.27): the v admissible for every uplink pattern of the blackout,
/// applied by a zero-order hold.
#[derive(Clone)]
pub struct ReferenceReset(Core);

impl ReferenceReset {
    /// Starts from the known initial condition (x_0, u_0) reported as step `initial.step`.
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
        if core.opts.worst_case == WorstCase::DynamicProgram && core.design.model.m() == 1 {
            return Self::decide_scalar_lazy(core, i, target);
        }
        let pred = Prediction::new(&core.design, &core.history, i);
        let inputs = core.inputs();
        let len = pred.coef.nrows();
        // c_r = b_r - max_Θ (row r at x̂(t, Θ)).
        let c: Vec<f64> = match (core.opts.worst_case, pred.m) {
            (WorstCase::DynamicProgram | WorstCase::FullDynamicProgram, 1) => {
                let scalars: Vec<Option<f64>> = inputs.iter().map(|v| v.map(|v| v[0])).collect();
                let mut ws = worst_case::RrScalar::new(&scalars);
                (0..pred.rows())
                    .map(|r| {
                        pred.rhs[r]
                            - pred.free[r]
                            - ws.worst_rev(&pred.coef.as_slice()[r * len..(r + 1) * len])
                    })
                    .collect()
            }
            (method, _) => (0..pred.rows())
                .map(|r| {
                    let coef = pred.row_coef(r);
                    let row = Row {
                        coef: &coef,
                        inputs: &inputs,
                    };
                    let worst = match method {
                        WorstCase::BruteForce => worst_case::rr_brute_force(&row),
                        _ => worst_case::rr_worst_case(&row),
                    };
                    pred.rhs[r] - pred.free[r] - worst
                })
                .collect(),
        };
        let Some(v) = closest_admissible(&pred.g_u, &c, target)? else {
            core.diag.infeasible += 1;
            return Ok(None);
        };
        // Never move away from r compared with the last known applied input (3.5), unless
        // that input is known to be inadmissible now (module docs).
        let u_s = &core.history.u_s;
        let keeps_admissible =
            i > 0 || (0..pred.rows()).all(|r| (pred.g_u.row(r) * u_s)[0] <= c[r] + V_FREE_ROW_TOL);
        if (target - &v).norm() > (target - u_s).norm() && keeps_admissible {
            core.diag.discarded += 1;
            return Ok(None);
        }
        Ok(Some(v))
    }
}

impl ReferenceReset {
    /// The scalar-input step, exact but lazy: every row first gets a cheap upper bound of its
    /// worst case (exact coefficients for the last `LAZY_EXACT_STEPS` steps, a norm bound for
    /// older ones); then only the rows that decide the interval [lo, hi] get the exact dynamic
    /// program, until the deciding row on each side is exact. A bound never exceeds the row's
    /// true slack, so every other row is at most as tight as its bound says: the interval is
    /// the same as with every row evaluated exactly, at a fraction of the cost for long
    /// blackouts on sets with many rows.
    fn decide_scalar_lazy(
        core: &mut Core,
        i: usize,
        target: &DVector<f64>,
    ) -> Result<Option<DVector<f64>>, GovernorError> {
        let design = core.design.clone();
        let model = &design.model;
        let set = design.moas.set(i);
        let rows = set.rows();
        let Core {
            history,
            scratch,
            diag,
            ..
        } = &mut *core;
        let sc = scratch;
        sc.x.copy_from(&history.x_s);
        for _ in 0..=i {
            model.a.mul_to(&sc.x, &mut sc.x_next);
            std::mem::swap(&mut sc.x, &mut sc.x_next);
        }
        sc.free.clear();
        sc.free
            .extend((0..rows).map(|r| set.g_x.row(r).dot(&sc.x.transpose())));
        sc.scalars.clear();
        sc.scalars.push(Some(history.u_s[0]));
        sc.scalars
            .extend(history.sent.iter().map(|v| v.as_ref().map(|v| v[0])));
        // Candidates that can be held at relative step j are those of steps 0..=j.
        sc.hi.clear();
        sc.lo.clear();
        let (mut h, mut l) = (f64::NEG_INFINITY, f64::INFINITY);
        for v in &sc.scalars {
            if let Some(v) = v {
                h = h.max(*v);
                l = l.min(*v);
            }
            sc.hi.push(h);
            sc.lo.push(l);
        }
        let (hi, lo) = (&sc.hi, &sc.lo);
        let table = design.table(i);
        let in_table = i.min(table.lags() - 1);
        let recent = i.min(LAZY_EXACT_STEPS);
        // Older lags are bounded block by block ([a, b], doubling in length): a step of the
        // block holds a candidate of relative steps 0..=i-a, a value in [lo, hi], so the block
        // adds at most hi Σ c⁺ + lo Σ c⁻ (prefix sums of the table). Lags past the table (only
        // for blackouts longer than TABLE_LAGS) get mid G_r Σ A^l B + ||G_r|| half Σ ||A^l B||.
        sc.blocks.clear();
        let mut a = recent + 1;
        while a <= in_table {
            let b = (2 * a).min(in_table);
            let j = i - a;
            sc.blocks.push((a, b, lo[j], hi[j]));
            a = b + 1;
        }
        let beyond = (in_table < i).then(|| {
            let j = i - in_table - 1;
            let (mid, half) = ((hi[j] + lo[j]) / 2.0, (hi[j] - lo[j]) / 2.0);
            let sum = (&set.g_x * design.ab_sum(in_table + 1, i))
                .column(0)
                .into_owned();
            (mid, half * design.tail_sum(in_table + 1, i), sum)
        });
        sc.slack.clear();
        for r in 0..rows {
            let mut ub = sc.free[r];
            for &(a, b, lo_b, hi_b) in &sc.blocks {
                ub += hi_b * (table.pos[(b + 1, r)] - table.pos[(a, r)])
                    + lo_b * (table.neg[(b + 1, r)] - table.neg[(a, r)]);
            }
            if let Some((mid, spread, sum)) = &beyond {
                ub += mid * sum[r] + set.g_x.row(r).norm() * spread;
            }
            for (lag, c) in table.row(r).iter().enumerate().take(recent + 1) {
                let j = i - lag;
                ub += (c * hi[j]).max(c * lo[j]);
            }
            sc.slack.push(set.poly.b[r] - ub);
        }
        sc.exact.clear();
        sc.exact.resize(rows, false);
        sc.ws.reset(&sc.scalars);
        sc.coef_rev.clear();
        sc.coef_rev.resize(i + 1, 0.0);
        // Lags past the table (very long blackouts) come from the impulse responses.
        let responses = (in_table < i).then(|| {
            DMatrix::from_fn(model.n(), i - in_table, |d, k| {
                design.ab(in_table + 1 + k)[(d, 0)]
            })
        });
        let (slack, exact, coef_rev, ws, free) = (
            &mut sc.slack,
            &mut sc.exact,
            &mut sc.coef_rev,
            &mut sc.ws,
            &sc.free,
        );
        let mut refine = |r: usize, slack: &mut [f64], exact: &mut [bool]| {
            coef_rev[..=in_table].copy_from_slice(&table.row(r)[..=in_table]);
            if let Some(resp) = &responses {
                let row = set.g_x.row(r) * resp;
                coef_rev[in_table + 1..].copy_from_slice(row.as_slice());
            }
            slack[r] = set.poly.b[r] - free[r] - ws.worst_rev(coef_rev);
            exact[r] = true;
        };
        let g_u = &set.g_u;
        // The deciding rows: the one with the smallest upper bound (g > 0) and the one with the
        // largest lower bound (g < 0); rows with g = 0 must have non-negative slack.
        loop {
            let mut hi_row: Option<(usize, f64)> = None;
            let mut lo_row: Option<(usize, f64)> = None;
            let mut zero_bad: Option<usize> = None;
            for r in 0..rows {
                let g = g_u[(r, 0)];
                if g.abs() < 1e-14 {
                    if slack[r] < -V_FREE_ROW_TOL {
                        zero_bad = Some(r);
                    }
                } else if g > 0.0 {
                    let v = slack[r] / g;
                    if hi_row.is_none_or(|(_, b)| v < b) {
                        hi_row = Some((r, v));
                    }
                } else {
                    let v = slack[r] / g;
                    if lo_row.is_none_or(|(_, b)| v > b) {
                        lo_row = Some((r, v));
                    }
                }
            }
            let pending = [zero_bad, hi_row.map(|x| x.0), lo_row.map(|x| x.0)]
                .into_iter()
                .flatten()
                .find(|&r| !exact[r]);
            match pending {
                Some(r) => {
                    refine(r, slack, exact);
                    diag.exact_rows += 1;
                }
                None => {
                    if zero_bad.is_some() {
                        diag.infeasible += 1;
                        return Ok(None);
                    }
                    let lo = lo_row.map_or(f64::NEG_INFINITY, |x| x.1);
                    let hi = hi_row.map_or(f64::INFINITY, |x| x.1);
                    // A NaN bound (from a state no finite arithmetic survives) is no range
                    // either, and `clamp` panics on it.
                    if lo.is_nan() || hi.is_nan() || lo > hi || !target[0].is_finite() {
                        diag.infeasible += 1;
                        return Ok(None);
                    }
                    let v = DVector::from_element(1, target[0].clamp(lo, hi));
                    let u_s = history.u_s[0];
                    // In v units, loose enough that rounding of [lo, hi] never fires it.
                    let tol = U_S_TOL * (1.0 + u_s.abs());
                    let keeps_admissible = i > 0 || (u_s >= lo - tol && u_s <= hi + tol);
                    if (target - &v).norm() > (target - &history.u_s).norm() && keeps_admissible {
                        diag.discarded += 1;
                        return Ok(None);
                    }
                    return Ok(Some(v));
                }
            }
        }
    }
}

/// Relative tolerance (v units) of the check that the known applied input is still admissible:
/// far above the rounding of the interval, far below what a model mismatch moves it by.
const U_S_TOL: f64 = 1e-6;

/// Steps of a blackout whose coefficients enter the cheap bounds one by one, with the candidate
/// range of their own step (older steps are bounded by blocks).
const LAZY_EXACT_STEPS: usize = 24;

impl Controller for ReferenceReset {
    fn name(&self) -> &'static str {
        "rg-rr"
    }

    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        self.0.compute(t, downlink, r, Self::decide)
    }

    fn diagnostics(&self) -> Diagnostics {
        self.0.diag.clone()
    }
}
