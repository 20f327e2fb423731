//! The scalar-input Reference Reset interval, exact but lazy, without allocation per step.
//!
//! Every row first gets a cheap upper bound of its worst case (exact coefficients for the last
//! `LAZY_EXACT_STEPS` steps, sign-aware block bounds for older ones); then only the rows that
//! decide the interval [lo, hi] get the exact dynamic program, until the deciding row on each
//! side is exact. A bound never exceeds the row's true worst case, so every other row is at most
//! as tight as its bound says: the interval is the one of every row evaluated exactly.
//!
//! The exact program works on runs: consecutive relative steps that all carry the same
//! candidate value x. Inside a run every g(j) - S_j x is the same K (an arrival inside the run
//! holds the value the run already holds), so the run's lines g(j) - S_j y all pass through
//! (x, K) and their upper envelope is the two lines of the smallest and largest S_j. A long
//! blackout mostly repeats one input (the reference once it is admissible), so a row costs a
//! scan of its prefix sums plus O(R log R) envelope work for R runs, instead of O(i log i).
//! Runs are merged for the tail set only (blackouts past the exact sets): on the exact sets every
//! step keeps its own line, so short blackouts take bit for bit the decisions they took before.

use nalgebra::{DMatrix, DVector, RowDVector};

use super::core::{
    Core, Envelope, Group, History, LazyScratch, LazyTables, Line, Run, SetTables, V_FREE_ROW_TOL,
};
use super::design::RgDesign;

/// Steps of a blackout whose coefficients enter the cheap bounds one by one, with the candidate
/// range of their own step (older steps are bounded by blocks).
pub(super) const LAZY_EXACT_STEPS: usize = 24;

/// The per-set tables of blackout `i`, built on first use.
pub(super) fn set_tables<'a>(design: &RgDesign, tables: &'a LazyTables, i: usize) -> &'a SetTables {
    let exact = i < design.moas.sets.len();
    let slot = if exact { i } else { design.moas.sets.len() };
    tables.sets[slot].get_or_init(|| {
        let set = design.moas.set(i);
        // The exact sets compute their free response step by step (see `interval`).
        let map = if exact {
            DMatrix::zeros(0, 0)
        } else {
            set.g_x.transpose()
        };
        let table = design.table(i);
        let lags = table.lags();
        let rows = set.rows();
        let mut prefix = Vec::with_capacity(rows * (lags + 1));
        for r in 0..rows {
            let mut acc = 0.0;
            prefix.push(acc);
            for c in table.row(r) {
                acc += c;
                prefix.push(acc);
            }
        }
        SetTables {
            free_map: map.as_slice().to_vec(),
            lags,
            prefix,
            groups: if exact {
                Group::split(set, table)
            } else {
                Vec::new()
            },
        }
    })
}

fn pow2<'a>(design: &RgDesign, tables: &'a LazyTables) -> &'a [DMatrix<f64>] {
    tables.pow2.get_or_init(|| {
        let mut out = vec![design.model.a.clone()];
        for b in 1..64 {
            let p = &out[b - 1];
            out.push(p * p);
        }
        out
    })
}

impl Line {
    fn at(&self, x: f64) -> f64 {
        self.slope * x + self.intercept
    }
}

impl Envelope {
    fn clear(&mut self) {
        self.nodes.iter_mut().for_each(|n| *n = None);
    }

    fn insert(&mut self, line: Line) {
        if !self.xs.is_empty() {
            self.insert_at(1, 0, self.xs.len() - 1, line);
        }
    }

    fn insert_at(&mut self, mut node: usize, mut lo: usize, mut hi: usize, mut line: Line) {
        loop {
            let Some(mut cur) = self.nodes[node] else {
                self.nodes[node] = Some(line);
                return;
            };
            let mid = (lo + hi) / 2;
            let (xl, xm, xr) = (self.xs[lo], self.xs[mid], self.xs[hi]);
            if line.at(xm) > cur.at(xm) {
                std::mem::swap(&mut cur, &mut line);
                self.nodes[node] = Some(cur);
            }
            if lo == hi {
                return;
            }
            // `cur` wins at mid; in exact arithmetic the loser wins on one side at most. Points
            // a few ulps apart can make rounding claim both: then it goes to both, still exact
            // (every stored line is a real candidate), never dropping a line that wins.
            let left = line.at(xl) > cur.at(xl);
            let right = line.at(xr) > cur.at(xr);
            match (left, right) {
                (true, true) => {
                    self.insert_at(2 * node, lo, mid, line);
                    (node, lo) = (2 * node + 1, mid + 1);
                }
                (true, false) => (node, hi) = (2 * node, mid),
                (false, true) => (node, lo) = (2 * node + 1, mid + 1),
                (false, false) => return,
            }
        }
    }

    /// The envelope at `x = xs[idx]` (-inf when empty).
    fn query(&self, idx: usize, x: f64) -> f64 {
        let (mut node, mut lo, mut hi) = (1usize, 0usize, self.xs.len() - 1);
        let mut best = f64::NEG_INFINITY;
        loop {
            match self.nodes[node] {
                Some(l) => best = best.max(l.at(x)),
                None => return best,
            }
            if lo == hi {
                return best;
            }
            let mid = (lo + hi) / 2;
            if idx <= mid {
                (node, hi) = (2 * node, mid);
            } else {
                (node, lo) = (2 * node + 1, mid + 1);
            }
        }
    }
}

/// The exact worst case of one row from its prefix sums `p` (P[L] = Σ_{l < L} c_l, L <= i + 1).
pub(super) fn worst(p: &[f64], i: usize, runs: &[Run], env: &mut Envelope) -> f64 {
    env.clear();
    for run in runs.iter().rev() {
        let x = env.xs[run.slot];
        let k = env.query(run.slot, x).max(0.0);
        if run.p == 0 {
            // S_0 = P[i + 1]: u_s held from the start of the blackout.
            return p[i + 1] * x + k;
        }
        // S_j = P[i - j + 1] for j in p..=q.
        let s = &p[i + 1 - run.q..=i + 1 - run.p];
        let (mut s_min, mut s_max) = (f64::INFINITY, f64::NEG_INFINITY);
        // Plain comparisons (the sums are finite): min/max instructions, no NaN handling.
        for &v in s {
            s_min = if v < s_min { v } else { s_min };
            s_max = if v > s_max { v } else { s_max };
        }
        env.insert(Line {
            slope: -s_max,
            intercept: k + s_max * x,
        });
        if s_min != s_max {
            env.insert(Line {
                slope: -s_min,
                intercept: k + s_min * x,
            });
        }
    }
    // runs always start with relative step 0 (u_s is always known).
    f64::NEG_INFINITY
}

/// The candidates of the blackout (u_s, then what was sent; `None` = empty) and, per relative
/// step j, the largest and smallest of those of steps 0..=j (what can be held at j).
pub(super) fn candidates(sc: &mut LazyScratch, history: &History) {
    sc.scalars.clear();
    sc.scalars.push(Some(history.u_s[0]));
    sc.scalars
        .extend(history.sent.iter().map(|v| v.as_ref().map(|v| v[0])));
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
}

/// The runs of the candidates (merged when `merge`, else one per step) and their distinct
/// values, the envelope's query points.
pub(super) fn runs(sc: &mut LazyScratch, merge: bool) {
    let env = &mut sc.env;
    env.xs.clear();
    env.xs.extend(sc.scalars.iter().flatten().copied());
    env.xs.sort_by(f64::total_cmp);
    // By bits: -0.0 and 0.0 are distinct query points under total_cmp.
    env.xs.dedup_by(|a, b| a.to_bits() == b.to_bits());
    env.nodes.resize(4 * env.xs.len().max(1), None);
    sc.runs.clear();
    for (j, v) in sc.scalars.iter().enumerate() {
        let Some(v) = v else { continue };
        match sc.runs.last_mut() {
            Some(run) if merge && run.q + 1 == j && env.xs[run.slot].to_bits() == v.to_bits() => {
                run.q = j;
            }
            _ => {
                // Every candidate is a query point: the search always finds it.
                let (Ok(slot) | Err(slot)) = env.xs.binary_search_by(|p| p.total_cmp(v));
                sc.runs.push(Run { p: j, q: j, slot });
            }
        }
    }
}

/// The admissible interval of the new input for blackout `i` (scalar input, zero-order hold):
/// `None` when a row that does not depend on v is violated. The bounds may be NaN or crossed;
/// the caller decides what that means.
pub(super) fn interval(core: &mut Core, i: usize) -> Option<(f64, f64)> {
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
    let set = design.moas.set(i);
    let rows = set.rows();
    let tables: &LazyTables = lazy_tables;
    let st = set_tables(design, tables, i);
    let table = design.table(i);

    // The nominal free response G A^(i+1) x_s: for the exact sets step by step (the same
    // arithmetic as the evaluation of every row, bit for bit), for the tail by binary powers.
    let exact_set = i < design.moas.sets.len();
    sc.free.clear();
    if exact_set {
        if sc.xv.len() != n {
            (sc.xv, sc.xv_next, sc.xt) =
                (DVector::zeros(n), DVector::zeros(n), RowDVector::zeros(n));
        }
        sc.xv_key = None;
        sc.xv.copy_from(&history.x_s);
        for _ in 0..=i {
            model.a.mul_to(&sc.xv, &mut sc.xv_next);
            std::mem::swap(&mut sc.xv, &mut sc.xv_next);
        }
        sc.xt.tr_copy_from(&sc.xv);
        sc.free
            .extend((0..rows).map(|r| set.g_x.row(r).dot(&sc.xt)));
    } else {
        sc.x.clear();
        sc.x.extend_from_slice(history.x_s.as_slice());
        let pw = pow2(design, tables);
        let mut e = i + 1;
        let mut b = 0;
        while e > 0 {
            if e & 1 == 1 {
                let a = &pw[b.min(63)];
                sc.tmp.clear();
                sc.tmp
                    .extend((0..n).map(|d| (0..n).map(|k| a[(d, k)] * sc.x[k]).sum::<f64>()));
                std::mem::swap(&mut sc.x, &mut sc.tmp);
            }
            e >>= 1;
            b += 1;
        }
        sc.free.extend(
            st.free_map
                .chunks_exact(n)
                .map(|g| g.iter().zip(&sc.x).map(|(a, b)| a * b).sum::<f64>()),
        );
    }

    candidates(sc, history);
    let (hi, lo) = (&sc.hi, &sc.lo);
    let in_table = i.min(table.lags() - 1);
    let recent = i.min(LAZY_EXACT_STEPS);
    // Older lags are bounded block by block ([a, b], doubling in length): a step of the block
    // holds a candidate of relative steps 0..=i-a, a value in [lo, hi], so the block adds at
    // most hi Σ c⁺ + lo Σ c⁻ (prefix sums of the table). Lags past the table (only for
    // blackouts longer than the tail table) get mid G_r Σ A^l B + ||G_r|| half Σ ||A^l B||.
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
    let lp1 = table.lags() + 1;
    let (pos, neg) = (table.pos.as_slice(), table.neg.as_slice());
    sc.slack.clear();
    for r in 0..rows {
        let mut ub = sc.free[r];
        let (pos_r, neg_r) = (&pos[r * lp1..(r + 1) * lp1], &neg[r * lp1..(r + 1) * lp1]);
        for &(a, b, lo_b, hi_b) in &sc.blocks {
            ub += hi_b * (pos_r[b + 1] - pos_r[a]) + lo_b * (neg_r[b + 1] - neg_r[a]);
        }
        if let Some((mid, spread, sum)) = &beyond {
            ub += mid * sum[r] + set.g_x.row(r).norm() * spread;
        }
        for (lag, c) in table.row(r)[..=recent].iter().enumerate() {
            let j = i - lag;
            ub += (c * hi[j]).max(c * lo[j]);
        }
        sc.slack.push(set.poly.b[r] - ub);
    }

    // Runs are merged past the exact sets only: there the blackouts are long; within them
    // every step keeps its own line, the arithmetic of the evaluation of every row.
    runs(sc, !exact_set);
    sc.exact.clear();
    sc.exact.resize(rows, false);
    // Lags past the table (very long blackouts) come from the impulse responses.
    let responses = (in_table < i)
        .then(|| DMatrix::from_fn(n, i - in_table, |d, k| design.ab(in_table + 1 + k)[(d, 0)]));
    let g_u = set.g_u.as_slice();
    loop {
        // The deciding rows: the one with the smallest upper bound (g > 0) and the one with
        // the largest lower bound (g < 0); rows with g = 0 must have non-negative slack.
        let mut hi_row: Option<(usize, f64)> = None;
        let mut lo_row: Option<(usize, f64)> = None;
        let mut zero_bad: Option<usize> = None;
        for (r, (slack, &g)) in sc.slack.iter().zip(g_u).enumerate() {
            if g.abs() < 1e-14 {
                if *slack < -V_FREE_ROW_TOL {
                    zero_bad = Some(r);
                }
            } else if g > 0.0 {
                let v = slack / g;
                if hi_row.is_none_or(|(_, b)| v < b) {
                    hi_row = Some((r, v));
                }
            } else {
                let v = slack / g;
                if lo_row.is_none_or(|(_, b)| v > b) {
                    lo_row = Some((r, v));
                }
            }
        }
        // Every deciding row not yet exact is refined before the next scan: the interval at the
        // end is the same whichever rows were refined, once its deciding rows are exact.
        let pending = [zero_bad, hi_row.map(|x| x.0), lo_row.map(|x| x.0)];
        if pending.iter().flatten().all(|&r| sc.exact[r]) {
            if zero_bad.is_some() {
                return None;
            }
            let lo = lo_row.map_or(f64::NEG_INFINITY, |x| x.1);
            let hi = hi_row.map_or(f64::INFINITY, |x| x.1);
            return Some((lo, hi));
        }
        for r in pending.into_iter().flatten() {
            if sc.exact[r] {
                continue;
            }
            let p: &[f64] = match &responses {
                None => &st.prefix[r * (st.lags + 1)..(r + 1) * (st.lags + 1)],
                Some(resp) => {
                    let tail = set.g_x.row(r) * resp;
                    let buf = &mut sc.long_prefix;
                    buf.clear();
                    buf.extend_from_slice(&st.prefix[r * (st.lags + 1)..][..=in_table + 1]);
                    let mut acc = buf[in_table + 1];
                    for c in tail.iter() {
                        acc += c;
                        buf.push(acc);
                    }
                    buf
                }
            };
            sc.slack[r] = set.poly.b[r] - sc.free[r] - worst(p, i, &sc.runs, &mut sc.env);
            sc.exact[r] = true;
            diag.exact_rows += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::worst_case::{Row, rr_brute_force};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn runs_of(values: &[Option<f64>], env: &mut Envelope) -> Vec<Run> {
        env.xs = values.iter().flatten().copied().collect();
        env.xs.sort_by(f64::total_cmp);
        env.xs.dedup();
        env.nodes = vec![None; 4 * env.xs.len().max(1)];
        let mut runs: Vec<Run> = Vec::new();
        for (j, v) in values.iter().enumerate() {
            let Some(v) = v else { continue };
            let slot = env.xs.binary_search_by(|p| p.total_cmp(v)).unwrap();
            match runs.last_mut() {
                Some(r) if r.q + 1 == j && r.slot == slot => r.q = j,
                _ => runs.push(Run { p: j, q: j, slot }),
            }
        }
        runs
    }

    #[test]
    fn run_compressed_program_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut long_runs = 0;
        for i in 0..=14 {
            for _ in 0..60 {
                let coef: Vec<f64> = (0..=i).map(|_| rng.random_range(-1.0..1.0)).collect();
                // Few distinct values, so that runs (and empty packets inside them) are common.
                let pool = [0.5, -1.25, 2.0, 0.5 + 4.0 * f64::EPSILON];
                let values: Vec<Option<f64>> = (0..=i)
                    .map(|j| {
                        if j > 0 && rng.random_bool(0.15) {
                            None
                        } else {
                            Some(pool[rng.random_range(0..pool.len())])
                        }
                    })
                    .collect();
                let mut env = Envelope::default();
                let runs = runs_of(&values, &mut env);
                long_runs += runs.iter().filter(|r| r.q > r.p).count();
                // coef[l] multiplies the input held at relative step i - l.
                let mut p = vec![0.0];
                for c in &coef {
                    p.push(p.last().unwrap() + c);
                }
                let fast = worst(&p, i, &runs, &mut env);
                let by_step: Vec<Vec<f64>> = (0..=i).map(|j| vec![coef[i - j]]).collect();
                let c: Vec<&[f64]> = by_step.iter().map(|v| v.as_slice()).collect();
                let vals: Vec<Vec<f64>> = values.iter().map(|v| vec![v.unwrap_or(0.0)]).collect();
                let inputs: Vec<Option<&[f64]>> = values
                    .iter()
                    .zip(&vals)
                    .map(|(v, x)| v.map(|_| x.as_slice()))
                    .collect();
                let bf = rr_brute_force(&Row {
                    coef: &c,
                    inputs: &inputs,
                });
                assert!(
                    (fast - bf).abs() <= 1e-12 * (1.0 + bf.abs()),
                    "i={i}: {fast} vs {bf} ({values:?})"
                );
            }
        }
        assert!(
            long_runs > 300,
            "only {long_runs} runs longer than one step"
        );
    }
}

#[cfg(test)]
mod long_blackouts {
    use std::sync::Arc;

    use nalgebra::DVector;
    use plant::builtin::{self, Loop};
    use wire::{Command, Downlink};

    use crate::Controller;
    use crate::moas::MoasOptions;
    use crate::rg::{ReferenceReset, RgDesign, RgOptions, WorstCase};

    #[test]
    fn lazy_runs_equal_every_row_exact_past_the_coefficient_table() {
        let start = std::time::Instant::now();
        let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
        let design: Arc<RgDesign> = RgDesign::new(model, &MoasOptions::default()).unwrap();
        // From rest towards 5 m: the inputs settle on one value (long runs), and the blackout
        // outgrows the tail set's coefficient table (1,025 lags).
        let r = design
            .model
            .reference_to_input(&DVector::from_element(1, 5.0))
            .unwrap()
            .as_slice()
            .to_vec();
        let initial = Downlink {
            step: 0,
            x: vec![0.0; design.model.n()],
            u: vec![0.0],
            s: vec![],
        };
        let steps = 1030u64;
        let opts = |w| RgOptions {
            max_blackout: steps as usize,
            worst_case: w,
        };
        let mut lazy =
            ReferenceReset::new(design.clone(), &initial, opts(WorstCase::DynamicProgram)).unwrap();
        let mut full = ReferenceReset::new(
            design.clone(),
            &initial,
            opts(WorstCase::FullDynamicProgram),
        )
        .unwrap();
        let mut inputs = 0;
        let mut repeats = 0;
        let mut last = None;
        for t in 1..=steps {
            let (a, b) = (lazy.compute(t, None, &r), full.compute(t, None, &r));
            match (&a, &b) {
                (Command::Input(x), Command::Input(y)) => {
                    assert!(
                        (x[0] - y[0]).abs() <= 1e-9 * (1.0 + y[0].abs()),
                        "t={t}: {a:?} vs {b:?}"
                    );
                    inputs += 1;
                    repeats += usize::from(last == Some(x[0]));
                    last = Some(x[0]);
                }
                (Command::Empty, Command::Empty) => {}
                _ => panic!("t={t}: {a:?} vs {b:?}"),
            }
        }
        assert!(inputs > 900, "only {inputs} inputs");
        assert!(
            repeats > 500,
            "only {repeats} repeated inputs: no long runs"
        );
        // The lazy step refined few rows: the bounds settled the rest.
        let all_rows = steps * design.moas.tail.rows() as u64;
        assert!(lazy.diagnostics().exact_rows < all_rows / 2);
        // The exact program on every row of 1,030 steps dominates; generous for a loaded CI.
        assert!(start.elapsed().as_secs() < 120, "{:?}", start.elapsed());
    }
}
