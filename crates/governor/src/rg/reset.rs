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

use nalgebra::DVector;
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
        if matches!(
            core.opts.worst_case,
            WorstCase::DynamicProgram | WorstCase::Baseline
        ) && core.design.model.m() == 1
        {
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
    /// The scalar-input step: the interval of the lazy exact evaluation ([`super::lazy`]), the
    /// same as with every row evaluated exactly.
    fn decide_scalar_lazy(
        core: &mut Core,
        i: usize,
        target: &DVector<f64>,
    ) -> Result<Option<DVector<f64>>, GovernorError> {
        let Some((lo, hi)) = super::dense::interval(core, i) else {
            core.diag.infeasible += 1;
            return Ok(None);
        };
        // A NaN bound (from a state no finite arithmetic survives) is no range either, and
        // `clamp` panics on it.
        if lo.is_nan() || hi.is_nan() || lo > hi || !target[0].is_finite() {
            core.diag.infeasible += 1;
            return Ok(None);
        }
        let v = DVector::from_element(1, target[0].clamp(lo, hi));
        let u_s = core.history.u_s[0];
        // In v units, loose enough that rounding of [lo, hi] never fires it.
        let tol = U_S_TOL * (1.0 + u_s.abs());
        let keeps_admissible = i > 0 || (u_s >= lo - tol && u_s <= hi + tol);
        if (target - &v).norm() > (target - &core.history.u_s).norm() && keeps_admissible {
            core.diag.discarded += 1;
            return Ok(None);
        }
        Ok(Some(v))
    }
}

/// Relative tolerance (v units) of the check that the known applied input is still admissible:
/// far above the rounding of the interval, far below what a model mismatch moves it by.
const U_S_TOL: f64 = 1e-6;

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
