//! Additive Update (eqs. 3.28-3.32): increments admissible for every uplink pattern,
//! integrated by the plant.

use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::core::{
    AuScratch, Core, Prediction, RgOptions, V_FREE_ROW_TOL, closest_admissible, scalar_interval,
};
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
        if core.design.model.m() == 1
            && core.opts.worst_case == WorstCase::DynamicProgram
            && i < core.design.table(i).lags()
        {
            return Ok(Self::decide_scalar(core, i, target[0]));
        }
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
            let au = &mut core.scratch.au;
            scalar_interval(&pred.g_u, &c).map(|(lo, hi)| {
                let pending = pending.iter().map(|d| d[0]);
                let (u_s, u_all) = (core.history.u_s[0], u_all[0]);
                let v = au_scalar_choice(target[0], u_s, pending, u_all, (lo, hi), au);
                DVector::from_element(1, v)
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

    /// The scalar step from the per-set tables without allocation: the same numbers, in the same
    /// order, as the prediction above (free response G A^(i+1) x_s summed column by column, the
    /// worst case of each row summed from the newest increment to u_s).
    fn decide_scalar(core: &mut Core, i: usize, r: f64) -> Option<DVector<f64>> {
        let Core {
            design,
            history,
            scratch,
            diag,
            lazy_tables,
            ..
        } = core;
        let design: &RgDesign = design;
        let model = &design.model;
        let n = model.n();
        let set = design.moas.set(i);
        let st = super::lazy::set_tables(design, lazy_tables, i);
        let au = &mut scratch.au;
        if au.x.len() != n {
            (au.x, au.x_next) = (DVector::zeros(n), DVector::zeros(n));
        }
        au.x.copy_from(&history.x_s);
        for _ in 0..=i {
            model.a.mul_to(&au.x, &mut au.x_next);
            std::mem::swap(&mut au.x, &mut au.x_next);
        }
        let u_s = history.u_s[0];
        au.inputs.clear();
        au.inputs.push(Some(u_s));
        au.inputs
            .extend(history.sent.iter().map(|v| v.as_ref().map(|v| v[0])));
        let lp1 = st.lags + 1;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut violated = false;
        for (row, p) in st.prefix.chunks_exact(lp1).enumerate() {
            let mut free = set.g_x[(row, 0)] * au.x[0];
            for d in 1..n {
                free += set.g_x[(row, d)] * au.x[d];
            }
            let g = set.g_u[(row, 0)];
            let mut worst = 0.0;
            for (j, d) in au.inputs.iter().enumerate().skip(1).rev() {
                if let Some(d) = d {
                    worst += ((p[i - j + 1] + g) * d).max(0.0);
                }
            }
            worst += (p[i + 1] + g) * u_s;
            let c = set.poly.b[row] - free - worst;
            // The rows as `scalar_interval` reads them; a NaN bound (an overflowed state) is a
            // violated row, never one that `min`/`max` would silently skip.
            if c.is_nan() {
                violated = true;
            } else if g.abs() < 1e-14 {
                violated |= c < -V_FREE_ROW_TOL;
            } else if g > 0.0 {
                hi = hi.min(c / g);
            } else {
                lo = lo.max(c / g);
            }
        }
        // NaN bounds are no interval either.
        let ordered = lo <= hi;
        if violated || !ordered {
            diag.infeasible += 1;
            return None;
        }
        let pending = history.sent.iter().flatten().map(|d| d[0]);
        let u_all = pending.clone().fold(u_s, |acc, d| acc + d);
        let v = au_scalar_choice(r, u_s, pending, u_all, (lo, hi), au);
        // A zero increment changes nothing: send an empty packet and keep the uncertainty small.
        (v.abs() > 1e-12).then(|| history.vector(1, v))
    }
}

/// Scalar AU step: the v in [lo, hi] minimizing min_Θ |r - û(Θ) - v| (eq. 3.31), ties broken
/// towards the all-arrived input; the buffers of `au` hold the reachable inputs.
fn au_scalar_choice(
    r: f64,
    u_s: f64,
    pending: impl Iterator<Item = f64>,
    u_all: f64,
    (lo, hi): (f64, f64),
    au: &mut AuScratch,
) -> f64 {
    au.nonzero.clear();
    au.nonzero.extend(pending.filter(|d| *d != 0.0));
    au.sums.clear();
    if au.nonzero.len() <= AU_EXACT_COST_LIMIT {
        au.sums.push(u_s);
        for d in &au.nonzero {
            for k in 0..au.sums.len() {
                au.sums.push(au.sums[k] + d);
            }
        }
    } else {
        // Interval hull of the reachable applied inputs.
        let neg: f64 = au.nonzero.iter().filter(|d| **d < 0.0).sum();
        let pos: f64 = au.nonzero.iter().filter(|d| **d > 0.0).sum();
        let (a, b) = (u_s + neg, u_s + pos);
        au.sums.push((r - u_all.clamp(lo, hi)).clamp(a, b));
    }
    let mut best = (f64::INFINITY, f64::INFINITY, 0.0);
    for &u_hat in &au.sums {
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

#[cfg(test)]
mod tests {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    use wire::{Command, Downlink};

    use super::*;
    use crate::rg::dense::tests::segway;

    /// Counts the allocations of the calling thread (tests run on several threads at once).
    struct Counting;

    thread_local! {
        static ALLOCS: Cell<u64> = const { Cell::new(0) };
    }

    fn count() {
        ALLOCS.with(|c| c.set(c.get() + 1));
    }

    // SAFETY: every call is forwarded to the system allocator unchanged.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            count();
            // SAFETY: the caller's contract, passed on.
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: the caller's contract, passed on.
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
            count();
            // SAFETY: the caller's contract, passed on.
            unsafe { System.realloc(ptr, layout, size) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    #[test]
    fn a_step_allocates_nothing_but_the_command_it_returns() {
        let design = segway();
        let model = &design.model;
        let r = model
            .reference_to_input(&DVector::from_element(1, 3.0))
            .unwrap()[0];
        let mut au = AdditiveUpdate::new(
            design.clone(),
            &Downlink {
                step: 0,
                x: vec![0.0; model.n()],
                u: vec![0.0],
                s: vec![],
            },
            RgOptions::default(),
        )
        .unwrap();
        // Blackouts of every length 0..=24, twice: the first pass grows the buffers and the
        // tables; the second must not allocate except the returned command.
        let (mut t, mut x, mut u) = (0u64, DVector::zeros(model.n()), 0.0);
        let (mut measured, mut sent) = (0, 0);
        for pass in 0..2 {
            for blackout in 0..=24u64 {
                for k in 0..=blackout {
                    t += 1;
                    let report = (k == 0).then(|| Downlink {
                        step: t - 1,
                        x: x.as_slice().to_vec(),
                        u: vec![u],
                        s: vec![],
                    });
                    let before = ALLOCS.with(Cell::get);
                    let command = au.compute(t, report.as_ref(), &[r]);
                    let allocs = ALLOCS.with(Cell::get) - before;
                    if let Command::Input(v) = &command {
                        u += v[0];
                        sent += u64::from(pass == 1);
                    }
                    if pass == 1 {
                        let expected = u64::from(matches!(command, Command::Input(_)));
                        assert_eq!(allocs, expected, "t={t}, blackout {blackout}: {command:?}");
                        measured += 1;
                    }
                    drop(report);
                    x = &model.a * &x + &model.b * DVector::from_element(1, u);
                }
            }
        }
        assert!(
            measured > 300 && sent > 50,
            "{measured} steps, {sent} inputs"
        );
        // The counter sees the step before it: the prediction allocates its matrices.
        let mut old = AdditiveUpdate::new(
            design.clone(),
            &Downlink {
                step: t,
                x: x.as_slice().to_vec(),
                u: vec![u],
                s: vec![],
            },
            RgOptions {
                worst_case: WorstCase::Baseline,
                ..RgOptions::default()
            },
        )
        .unwrap();
        let before = ALLOCS.with(Cell::get);
        old.compute(t + 1, None, &[r]);
        assert!(ALLOCS.with(Cell::get) - before > 3);
    }
}
