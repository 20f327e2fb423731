//! The Reference Reset interval of short blackouts (the exact sets, i <= `LAZY_EXACT_STEPS`) as
//! dense products over all rows at once: the rows of each set are split by the sign of g ahead
//! of time and their coefficients laid out lag by lag, so the free response and the cheap bound
//! of every row are a few contiguous multiply-adds per lag, with no per-row dispatch. The free
//! state A^(i+1) x_s is extended by one step along a blackout instead of recomputed.
//!
//! Every number is the one the lazy step computes (the same operations in the same order per
//! row), and the deciding rows are refined by the same exact program until they are exact: the
//! decisions are bit for bit those of [`super::lazy::interval`], which still serves longer
//! blackouts and [`WorstCase::Baseline`].

use nalgebra::DVector;

use super::core::{Core, GroupScratch, LANES, LazyTables, V_FREE_ROW_TOL};
use super::design::{RgDesign, WorstCase};
use super::lazy::{self, LAZY_EXACT_STEPS};

/// The admissible interval of the new input for blackout `i`, as [`super::lazy::interval`].
pub(super) fn interval(core: &mut Core, i: usize) -> Option<(f64, f64)> {
    if core.opts.worst_case == WorstCase::Baseline
        || i >= core.design.moas.sets.len()
        || i > LAZY_EXACT_STEPS
    {
        return lazy::interval(core, i);
    }
    let Core {
        design,
        history,
        scratch,
        diag,
        lazy_tables,
        ..
    } = core;
    let sc = &mut scratch.lazy;
    let design: &RgDesign = design;
    let model = &design.model;
    let n = model.n();
    let tables: &LazyTables = lazy_tables;
    let st = lazy::set_tables(design, tables, i);

    // A^(i+1) x_s by the same products as from scratch: the previous step of this blackout left
    // A^i x_s.
    if sc.xv.len() != n {
        (sc.xv, sc.xv_next) = (DVector::zeros(n), DVector::zeros(n));
        sc.xv_key = None;
    }
    let from = match sc.xv_key {
        Some((s, k)) if s == history.s && k == i => i + 1,
        Some((s, k)) if s == history.s && k + 1 == i => i,
        _ => {
            sc.xv.copy_from(&history.x_s);
            0
        }
    };
    for _ in from..=i {
        model.a.mul_to(&sc.xv, &mut sc.xv_next);
        std::mem::swap(&mut sc.xv, &mut sc.xv_next);
    }
    sc.xv_key = Some((history.s, i));
    lazy::candidates(sc, history);

    let x = sc.xv.as_slice();
    let lags = i + 1;
    for ((grp, gs), side) in st.groups.iter().zip(sc.groups.iter_mut()).zip(0..) {
        let blocks = grp.b.len();
        gs.free.clear();
        gs.free.resize(blocks, [0.0; LANES]);
        gs.val.clear();
        gs.val.resize(blocks, [0.0; LANES]);
        gs.exact.clear();
        gs.exact.resize(blocks * LANES, false);
        let rows = gs.free.iter_mut().zip(gs.val.iter_mut());
        for (k, (free, val)) in rows.enumerate() {
            // G_r x: summed from 0.0 in column order, as the row's dot product.
            let mut f = [0.0f64; LANES];
            for (c, xd) in grp.gx[k * n..(k + 1) * n].iter().zip(x) {
                for q in 0..LANES {
                    f[q] += c[q] * xd;
                }
            }
            *free = f;
            // The bound: every lag with the candidate range of its own step.
            for (lag, c) in grp.coef[k * lags..(k + 1) * lags].iter().enumerate() {
                let (h, l) = (sc.hi[i - lag], sc.lo[i - lag]);
                for q in 0..LANES {
                    f[q] += (c[q] * h).max(c[q] * l);
                }
            }
            let (b, g) = (&grp.b[k], &grp.g[k]);
            for q in 0..LANES {
                let slack = b[q] - f[q];
                val[q] = if side == 2 { slack } else { slack / g[q] };
            }
        }
    }

    let mut runs_ready = false;
    // The deciding rows, chosen as the lazy step chooses them: the first smallest upper bound
    // (g > 0), the first largest lower bound (g < 0), the last violated g = 0 row. A full scan
    // also keeps the runner-up, so that a refined row that stays ahead of it needs no rescan.
    let mut hi = Scan::new(sc.groups[0].val.as_flattened(), false);
    let mut lo = Scan::new(sc.groups[1].val.as_flattened(), true);
    loop {
        let zero = sc.groups[2].val.as_flattened();
        let zero_bad = zero.iter().rposition(|v| *v < -V_FREE_ROW_TOL);
        let pending = [
            (0, hi.best.map(|x| x.0)),
            (1, lo.best.map(|x| x.0)),
            (2, zero_bad),
        ];
        if pending
            .iter()
            .all(|&(side, k)| k.is_none_or(|k| sc.groups[side].exact[k]))
        {
            if zero_bad.is_some() {
                return None;
            }
            let lo = lo.best.map_or(f64::NEG_INFINITY, |x| x.1);
            let hi = hi.best.map_or(f64::INFINITY, |x| x.1);
            return Some((lo, hi));
        }
        if !runs_ready {
            // One line per step, as the lazy step on the exact sets.
            lazy::runs(sc, false);
            runs_ready = true;
        }
        for (side, k) in pending {
            let Some(k) = k else { continue };
            let grp = &st.groups[side];
            let gs: &mut GroupScratch = &mut sc.groups[side];
            if gs.exact[k] {
                continue;
            }
            gs.exact[k] = true;
            // Padding never decides (its bounds are ±inf); if it did, it would stay a bound.
            let Some(&r) = grp.idx.get(k) else { continue };
            let p = &st.prefix[r * (st.lags + 1)..(r + 1) * (st.lags + 1)];
            let (blk, q) = (k / LANES, k % LANES);
            let worst = lazy::worst(p, i, &sc.runs, &mut sc.env);
            let slack = grp.b[blk][q] - gs.free[blk][q] - worst;
            let v = if side == 2 {
                slack
            } else {
                slack / grp.g[blk][q]
            };
            gs.val[blk][q] = v;
            diag.exact_rows += 1;
            match side {
                0 => hi.refined(k, v, gs.val.as_flattened()),
                1 => lo.refined(k, v, gs.val.as_flattened()),
                _ => {}
            }
        }
    }
}

/// The deciding row of one side: the first entry with the best value.
struct Scan {
    best: Option<(usize, f64)>,
    /// The larger value is better (lower bounds).
    max: bool,
    /// A NaN was seen: keep the lazy step's rule (the first entry wins even when NaN).
    nan: bool,
}

impl Scan {
    fn new(vals: &[f64], max: bool) -> Self {
        let mut scan = Scan {
            best: None,
            max,
            nan: false,
        };
        scan.full(vals);
        scan
    }

    /// The best value by a fold the compiler vectorizes, then its first position; with a NaN
    /// the lazy step's scan itself.
    fn full(&mut self, vals: &[f64]) {
        self.nan = vals.iter().fold(false, |a, v| a | v.is_nan());
        self.best = if self.nan {
            first_best(vals, |v, b| if self.max { v > b } else { v < b })
        } else if self.max {
            let m = (vals.iter()).fold(f64::NEG_INFINITY, |m, &v| if v > m { v } else { m });
            vals.iter().position(|&v| v == m).map(|k| (k, m))
        } else {
            let m = (vals.iter()).fold(f64::INFINITY, |m, &v| if v < m { v } else { m });
            vals.iter().position(|&v| v == m).map(|k| (k, m))
        };
    }

    /// Row k, the best, now holds v: it stays the best iff no other entry goes before it (a
    /// better value, or the same one earlier); otherwise scan again.
    fn refined(&mut self, k: usize, v: f64, vals: &[f64]) {
        let beaten = if self.max {
            let early = vals[..k].iter().fold(false, |a, &w| a | (w >= v));
            early | vals[k + 1..].iter().fold(false, |a, &w| a | (w > v))
        } else {
            let early = vals[..k].iter().fold(false, |a, &w| a | (w <= v));
            early | vals[k + 1..].iter().fold(false, |a, &w| a | (w < v))
        };
        if self.nan || v.is_nan() || beaten {
            self.full(vals);
        } else {
            self.best = Some((k, v));
        }
    }
}

/// The first entry that no later one beats (`better(v, best)`), the first one even when NaN.
fn first_best(vals: &[f64], better: impl Fn(f64, f64) -> bool) -> Option<(usize, f64)> {
    let (&first, rest) = vals.split_first()?;
    let mut best = (0, first);
    for (k, &v) in rest.iter().enumerate() {
        if better(v, best.1) {
            best = (k + 1, v);
        }
    }
    Some(best)
}

#[cfg(test)]
pub(super) mod tests {
    use std::sync::{Arc, OnceLock};

    use nalgebra::DVector;
    use plant::builtin::{self, Loop};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use wire::{Command, Downlink};

    use crate::Controller;
    use crate::moas::MoasOptions;
    use crate::rg::{AdditiveUpdate, ReferenceReset, RgDesign, RgOptions, WorstCase};

    /// The Segway's design, built once for the tests of this binary.
    pub(in crate::rg) fn segway() -> Arc<RgDesign> {
        static DESIGN: OnceLock<Arc<RgDesign>> = OnceLock::new();
        DESIGN
            .get_or_init(|| {
                let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
                RgDesign::new(model, &MoasOptions::default()).unwrap()
            })
            .clone()
    }

    /// A closed loop on the design model with both links lossy (bursts of lost downlinks up to
    /// `longest`), driving `fast` and `slow` with the same packets; every command must be the
    /// same bits. `integrator` applies commands as increments. Returns (inputs, longest blackout).
    pub(in crate::rg) fn same_commands(
        fast: &mut dyn Controller,
        slow: &mut dyn Controller,
        design: &RgDesign,
        integrator: bool,
        seed: u64,
        steps: u64,
    ) -> (usize, usize) {
        let model = &design.model;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut x = DVector::zeros(model.n());
        let mut u = DVector::zeros(1);
        let gain = model
            .reference_to_input(&DVector::from_element(1, 1.0))
            .unwrap()[0];
        let mut r = vec![0.0];
        let (mut inputs, mut blackout, mut longest, mut burst) = (0, 0, 0, 0usize);
        let mut last: Option<Downlink> = None;
        for t in 1..=steps {
            if rng.random_bool(0.02) {
                r = vec![gain * rng.random_range(-6.0..6.0)];
            }
            let (a, b) = (
                fast.compute(t, last.as_ref(), &r),
                slow.compute(t, last.as_ref(), &r),
            );
            let bits = |c: &Command| match c {
                Command::Input(v) => v.iter().map(|v| v.to_bits()).collect(),
                _ => Vec::new(),
            };
            assert_eq!(bits(&a), bits(&b), "t={t}: {a:?} vs {b:?}");
            assert_eq!(
                matches!(a, Command::Empty),
                matches!(b, Command::Empty),
                "t={t}"
            );
            if let Command::Input(v) = &a {
                inputs += 1;
                if rng.random_bool(0.6) {
                    u[0] = if integrator { u[0] + v[0] } else { v[0] };
                }
            }
            x = &model.a * &x + &model.b * &u;
            // Lost downlinks: mostly i.i.d., sometimes a burst past the exact sets.
            if burst == 0 && rng.random_bool(0.01) {
                burst = rng.random_range(5..40);
            }
            let arrives = burst == 0 && rng.random_bool(0.5);
            burst = burst.saturating_sub(1);
            blackout = if arrives { 0 } else { blackout + 1 };
            longest = longest.max(blackout);
            last = arrives.then(|| Downlink {
                step: t,
                x: x.as_slice().to_vec(),
                u: u.as_slice().to_vec(),
                s: vec![],
            });
        }
        (inputs, longest)
    }

    #[test]
    fn the_dense_step_decides_bit_for_bit_as_the_lazy_step() {
        let start = std::time::Instant::now();
        let design = segway();
        let initial = Downlink {
            step: 0,
            x: vec![0.0; design.model.n()],
            u: vec![0.0],
            s: vec![],
        };
        let opts = |w| RgOptions {
            max_blackout: 1000,
            worst_case: w,
        };
        for seed in 0..3 {
            let mut fast =
                ReferenceReset::new(design.clone(), &initial, opts(WorstCase::DynamicProgram))
                    .unwrap();
            let mut slow =
                ReferenceReset::new(design.clone(), &initial, opts(WorstCase::Baseline)).unwrap();
            let (inputs, longest) = same_commands(&mut fast, &mut slow, &design, false, seed, 3000);
            assert!(inputs > 1000, "seed {seed}: only {inputs} inputs");
            // Past the exact sets too (the lazy step serves both there).
            assert!(
                longest > design.moas.sets.len(),
                "longest blackout {longest}"
            );
            let exact = fast.diagnostics().exact_rows;
            assert_eq!(
                exact,
                slow.diagnostics().exact_rows,
                "the same rows refined"
            );
        }
        // Also the Additive Update's step from the tables against its prediction.
        let mut fast =
            AdditiveUpdate::new(design.clone(), &initial, opts(WorstCase::DynamicProgram)).unwrap();
        let mut slow =
            AdditiveUpdate::new(design.clone(), &initial, opts(WorstCase::Baseline)).unwrap();
        let (inputs, _) = same_commands(&mut fast, &mut slow, &design, true, 9, 3000);
        assert!(inputs > 500, "AU: only {inputs} inputs");
        assert!(start.elapsed().as_secs() < 20, "{:?}", start.elapsed());
    }
}
