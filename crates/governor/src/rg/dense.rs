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

use super::core::{Core, GroupScratch, LazyTables, V_FREE_ROW_TOL};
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

    for ((grp, gs), side) in st.groups.iter().zip(sc.groups.iter_mut()).zip(0..) {
        let len = grp.idx.len();
        // G_r x: summed from 0.0 in column order, as the row's dot product.
        gs.free.clear();
        gs.free.resize(len, 0.0);
        for (xd, col) in sc.xv.iter().zip(grp.gx.chunks_exact(len.max(1))) {
            for (f, c) in gs.free.iter_mut().zip(col) {
                *f += c * xd;
            }
        }
        // The bound: every lag with the candidate range of its own step.
        gs.val.clear();
        gs.val.extend_from_slice(&gs.free);
        for (lag, c) in grp.coef.chunks_exact(len.max(1)).take(i + 1).enumerate() {
            let (h, l) = (sc.hi[i - lag], sc.lo[i - lag]);
            for (u, c) in gs.val.iter_mut().zip(c) {
                *u += (c * h).max(c * l);
            }
        }
        for ((u, b), g) in gs.val.iter_mut().zip(&grp.b).zip(&grp.g) {
            let slack = b - *u;
            *u = if side == 2 { slack } else { slack / g };
        }
        gs.exact.clear();
        gs.exact.resize(len, false);
    }

    let mut runs_ready = false;
    loop {
        // The deciding rows, chosen as the lazy step chooses them: the first smallest upper
        // bound (g > 0), the first largest lower bound (g < 0), the last violated g = 0 row.
        let [up, down, zero] = &sc.groups;
        let hi_row = first_best(&up.val, |v, b| v < b);
        let lo_row = first_best(&down.val, |v, b| v > b);
        let zero_bad = zero.val.iter().rposition(|v| *v < -V_FREE_ROW_TOL);
        let pending = [
            (0, hi_row.map(|x| x.0)),
            (1, lo_row.map(|x| x.0)),
            (2, zero_bad),
        ];
        if pending
            .iter()
            .all(|&(side, k)| k.is_none_or(|k| sc.groups[side].exact[k]))
        {
            if zero_bad.is_some() {
                return None;
            }
            let lo = lo_row.map_or(f64::NEG_INFINITY, |x| x.1);
            let hi = hi_row.map_or(f64::INFINITY, |x| x.1);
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
            let r = grp.idx[k];
            let p = &st.prefix[r * (st.lags + 1)..(r + 1) * (st.lags + 1)];
            let slack = grp.b[k] - gs.free[k] - lazy::worst(p, i, &sc.runs, &mut sc.env);
            gs.val[k] = if side == 2 { slack } else { slack / grp.g[k] };
            gs.exact[k] = true;
            diag.exact_rows += 1;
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
