//! Reference Reset (eqs. 3.22-3.27): the input admissible for every uplink pattern of the
//! blackout, held by the plant.

use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::core::{Core, Prediction, RgOptions, closest_admissible};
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
        // Never move away from r compared with the last known applied input (3.5).
        if (target - &v).norm() > (target - &core.history.u_s).norm() {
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
        let Some((lo, hi)) = super::lazy::interval(core, i) else {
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
        if (target - &v).norm() > (target - &core.history.u_s).norm() {
            core.diag.discarded += 1;
            return Ok(None);
        }
        Ok(Some(v))
    }
}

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
