//! Reference Governors over lossy links (thesis 3.5): Reference Reset with a zero-order hold,
//! Additive Update with an integrator, and the event-based baseline of 3.8.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use wire::{Command, Downlink};

use crate::lp::{self, QpOutcome};
use crate::moas::{Moas, MoasOptions};
use crate::worst_case::{self, Row};
use crate::{Controller, Diagnostics, GovernorError};

/// How the worst case over arrival patterns is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorstCase {
    /// Polynomial dynamic program, evaluated lazily: only the rows that decide the admissible
    /// interval get the exact program (the default).
    DynamicProgram,
    /// The same dynamic program on every row (the reference for the lazy evaluation).
    FullDynamicProgram,
    /// Enumeration of all 2^i patterns (the oracle; only for short blackouts).
    BruteForce,
}

/// Longest blackout for which [`WorstCase::BruteForce`] is accepted.
pub const BRUTE_FORCE_LIMIT: usize = 20;

/// The model and its MOAS family, computed once and shared by every run and controller.
#[derive(Debug)]
pub struct RgDesign {
    /// The pre-stabilized design model.
    pub model: LinearModel,
    /// Õ∞(i) for the model.
    pub moas: Moas,
    /// A^l B (column-major n x m) for l = 0..=POWERS, the impulse responses every step reuses.
    ab: Vec<DMatrix<f64>>,
    /// tail[l] = Σ_{l' >= l, l' <= POWERS} ||A^l' B||_2, for the cheap bounds of old steps.
    tail: Vec<f64>,
    /// prefix[l] = Σ_{l' <= l} A^l' B.
    prefix: Vec<DMatrix<f64>>,
    /// For a single input: column l is A^l B, l = 0..=POWERS.
    ab_cols: DMatrix<f64>,
    /// Per set (the exact ones, then the tail): coefficient tables, built on first use.
    tables: Vec<std::sync::OnceLock<CoefTable>>,
}

/// Lags covered by the coefficient table of the tail set (longer blackouts bound the rest).
const TABLE_LAGS: usize = 1024;

/// Row coefficients c_{r,l} = G_r A^l B of one set (single input), with prefix sums of their
/// positive and negative parts over l: the sign-aware bounds of a block of lags cost O(1).
/// Stored lag-major (one contiguous column per row), the order the exact evaluation reads.
#[derive(Debug)]
struct CoefTable {
    /// lags x rows: c[(l, r)].
    c: DMatrix<f64>,
    /// pos[(l, r)] = Σ_{l' < l} max(c_{r,l'}, 0); (lags + 1) x rows.
    pos: DMatrix<f64>,
    /// neg[(l, r)] = Σ_{l' < l} min(c_{r,l'}, 0).
    neg: DMatrix<f64>,
}

impl CoefTable {
    fn new(g_x: &DMatrix<f64>, ab_cols: &DMatrix<f64>, lags: usize) -> Self {
        let c = ab_cols.columns(0, lags).transpose() * g_x.transpose();
        let rows = c.ncols();
        let mut pos = DMatrix::zeros(lags + 1, rows);
        let mut neg = DMatrix::zeros(lags + 1, rows);
        for r in 0..rows {
            for l in 0..lags {
                let v = c[(l, r)];
                pos[(l + 1, r)] = pos[(l, r)] + v.max(0.0);
                neg[(l + 1, r)] = neg[(l, r)] + v.min(0.0);
            }
        }
        Self { c, pos, neg }
    }

    fn lags(&self) -> usize {
        self.c.nrows()
    }

    /// c_{r,l} for l = 0..lags, contiguous.
    fn row(&self, r: usize) -> &[f64] {
        let n = self.c.nrows();
        &self.c.as_slice()[r * n..(r + 1) * n]
    }
}

/// Impulse responses precomputed per design; longer blackouts extend them on the fly.
const POWERS: usize = 2048;

impl RgDesign {
    /// Validates the model and builds the MOAS family.
    pub fn new(model: LinearModel, opts: &MoasOptions) -> Result<Arc<Self>, GovernorError> {
        let moas = Moas::build(&model, opts)?;
        let mut ab = Vec::with_capacity(POWERS + 1);
        let mut p = model.b.clone();
        for _ in 0..=POWERS {
            let next = &model.a * &p;
            ab.push(p);
            p = next;
        }
        let mut tail = vec![0.0; POWERS + 2];
        for l in (0..=POWERS).rev() {
            tail[l] = tail[l + 1] + ab[l].norm();
        }
        let mut prefix: Vec<DMatrix<f64>> = Vec::with_capacity(POWERS + 1);
        for p in &ab {
            let next = match prefix.last() {
                Some(last) => last + p,
                None => p.clone(),
            };
            prefix.push(next);
        }
        let ab_cols = DMatrix::from_fn(model.n(), POWERS + 1, |d, l| ab[l][(d, 0)]);
        let tables = (0..moas.sets.len() + 1)
            .map(|_| std::sync::OnceLock::new())
            .collect();
        Ok(Arc::new(Self {
            tables,
            model,
            moas,
            ab,
            tail,
            prefix,
            ab_cols,
        }))
    }

    /// The coefficient table of the set used for blackout `i` (single input only).
    fn table(&self, i: usize) -> &CoefTable {
        let (slot, set, lags) = if i < self.moas.sets.len() {
            (i, &self.moas.sets[i], i + 1)
        } else {
            (self.moas.sets.len(), &self.moas.tail, TABLE_LAGS + 1)
        };
        self.tables[slot].get_or_init(|| CoefTable::new(&set.g_x, &self.ab_cols, lags))
    }

    /// A^l B.
    fn ab(&self, l: usize) -> std::borrow::Cow<'_, DMatrix<f64>> {
        match self.ab.get(l) {
            Some(p) => std::borrow::Cow::Borrowed(p),
            None => {
                let mut p = self.ab[POWERS].clone();
                for _ in POWERS..l {
                    p = &self.model.a * p;
                }
                std::borrow::Cow::Owned(p)
            }
        }
    }

    /// Σ_{l = from..=to} A^l B.
    fn ab_sum(&self, from: usize, to: usize) -> DMatrix<f64> {
        if from > to {
            return DMatrix::zeros(self.model.n(), self.model.m());
        }
        let upto = |l: usize| -> DMatrix<f64> {
            match self.prefix.get(l) {
                Some(p) => p.clone(),
                None => (POWERS + 1..=l).fold(self.prefix[POWERS].clone(), |acc, k| {
                    acc + self.ab(k).as_ref()
                }),
            }
        };
        let hi = upto(to);
        if from == 0 { hi } else { hi - upto(from - 1) }
    }

    /// An upper bound of Σ_{l = from..=to} ||A^l B||_2 (exact up to POWERS; past it the
    /// geometric decay of a Schur-stable A is bounded by the sum up to POWERS, which is safe
    /// because it only ever loosens a bound that is then refined exactly).
    fn tail_sum(&self, from: usize, to: usize) -> f64 {
        if from > to {
            return 0.0;
        }
        let to_c = to.min(POWERS);
        let within = if from <= to_c {
            self.tail[from] - self.tail[to_c + 1]
        } else {
            0.0
        };
        if to > POWERS {
            within + self.tail[0]
        } else {
            within
        }
    }
}

/// Tuning of the RR / AU governors.
#[derive(Debug, Clone)]
pub struct RgOptions {
    /// Longest downlink blackout L handled; past it, empty packets.
    pub max_blackout: usize,
    /// Worst-case evaluation method.
    pub worst_case: WorstCase,
}

impl Default for RgOptions {
    fn default() -> Self {
        Self {
            max_blackout: 1000,
            worst_case: WorstCase::DynamicProgram,
        }
    }
}

/// What the controller knows: the last reported (x_s, u_s) and what it sent since.
#[derive(Debug, Clone)]
struct History {
    s: u64,
    x_s: DVector<f64>,
    u_s: DVector<f64>,
    /// sent[k] is the command (input or increment) sent for step s + 1 + k; `None` = empty.
    sent: Vec<Option<DVector<f64>>>,
}

impl History {
    fn new(initial: &Downlink, n: usize, m: usize) -> Result<Self, GovernorError> {
        check_downlink(initial, n, m)?;
        Ok(Self {
            s: initial.step,
            x_s: DVector::from_column_slice(&initial.x),
            u_s: DVector::from_column_slice(&initial.u),
            sent: Vec::new(),
        })
    }

    /// Takes a newer report; stale, duplicate or malformed ones are ignored (returns false).
    fn on_downlink(&mut self, d: &Downlink, n: usize, m: usize) -> bool {
        if d.step <= self.s || check_downlink(d, n, m).is_err() {
            return false;
        }
        let drop = ((d.step - self.s) as usize).min(self.sent.len());
        self.sent.drain(..drop);
        self.s = d.step;
        self.x_s = DVector::from_column_slice(&d.x);
        self.u_s = DVector::from_column_slice(&d.u);
        true
    }

    /// Blackout length i_t for computing step t, padding steps nothing was sent for.
    fn prepare(&mut self, t: u64) -> Option<usize> {
        if t <= self.s {
            return None;
        }
        let i = (t - 1 - self.s) as usize;
        if self.sent.len() < i {
            self.sent.resize(i, None);
        }
        self.sent.truncate(i);
        Some(i)
    }
}

fn check_downlink(d: &Downlink, n: usize, m: usize) -> Result<(), GovernorError> {
    if d.x.len() != n || d.u.len() != m {
        return Err(GovernorError::Dimension {
            what: "downlink (x, u)".into(),
            expected: format!("({n}, {m})"),
            found: format!("({}, {})", d.x.len(), d.u.len()),
        });
    }
    if d.x.iter().chain(&d.u).any(|v| !v.is_finite()) {
        return Err(GovernorError::Invalid(
            "downlink carries a non-finite value".into(),
        ));
    }
    Ok(())
}

/// For blackout i: the rows of Õ∞(i) split into (G, g, b) and the per-row coefficients of the
/// inputs applied during the blackout, with the nominal free response G A^{i+1} x_s.
struct Prediction {
    g_u: DMatrix<f64>,
    rhs: DVector<f64>,
    free: DVector<f64>,
    /// Column r holds G_r A^l B for l = 0..=i (m entries each, l-major).
    coef: DMatrix<f64>,
    i: usize,
    m: usize,
}

impl Prediction {
    fn new(design: &RgDesign, h: &History, i: usize) -> Self {
        let (a, b) = (&design.model.a, &design.model.b);
        let (n, m) = (design.model.n(), design.model.m());
        let set = design.moas.set(i);
        let mut x = h.x_s.clone();
        let mut powers = DMatrix::zeros(n, (i + 1) * m);
        let mut ab = b.clone();
        for l in 0..=i {
            x = a * x;
            powers.columns_mut(l * m, m).copy_from(&ab);
            ab = a * ab;
        }
        let free = &set.g_x * x;
        let coef = powers.transpose() * set.g_x.transpose();
        Self {
            g_u: set.g_u.clone(),
            rhs: set.poly.b.clone(),
            free,
            coef,
            i,
            m,
        }
    }

    /// Coefficient slices of row r in relative-step order j = 0..=i (j = 0 is u_s).
    fn row_coef(&self, r: usize) -> Vec<&[f64]> {
        let len = self.coef.nrows();
        let col = &self.coef.as_slice()[r * len..(r + 1) * len];
        (0..=self.i)
            .map(|j| &col[(self.i - j) * self.m..(self.i - j + 1) * self.m])
            .collect()
    }

    fn rows(&self) -> usize {
        self.rhs.len()
    }
}

/// A row that does not depend on v (its state part rides exactly on a limit) is taken as
/// satisfied within this rounding tolerance: no choice of v could change it, and refusing to
/// send anything because of a -1e-13 would only stall the governor.
const V_FREE_ROW_TOL: f64 = 1e-9;

/// Feasible set of the new input as rows g v <= c; `None` when some row is violated whatever v.
fn scalar_interval(g: &DMatrix<f64>, c: &[f64]) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (r, c_r) in c.iter().enumerate() {
        let g_r = g[(r, 0)];
        if g_r.abs() < 1e-14 {
            if *c_r < -V_FREE_ROW_TOL {
                return None;
            }
        } else if g_r > 0.0 {
            hi = hi.min(c_r / g_r);
        } else {
            lo = lo.max(c_r / g_r);
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// The point of {v : g v <= c} closest to `target`, or `None` if the set is empty.
fn closest_admissible(
    g: &DMatrix<f64>,
    c: &[f64],
    target: &DVector<f64>,
) -> Result<Option<DVector<f64>>, GovernorError> {
    if g.ncols() == 1 {
        return Ok(
            scalar_interval(g, c).map(|(lo, hi)| DVector::from_element(1, target[0].clamp(lo, hi)))
        );
    }
    match lp::project(target, g, &DVector::from_column_slice(c)) {
        QpOutcome::Optimal(v) => {
            // The QP is solved to ~1e-10; never send a point outside the set.
            let slack = g * &v - DVector::from_column_slice(c);
            Ok((slack.max() <= 0.0).then_some(v))
        }
        QpOutcome::Infeasible => Ok(None),
        QpOutcome::Failed(e) => Err(GovernorError::Solver(e)),
    }
}

/// What RR and AU share: the design, the bookkeeping of the blackout, the counters.
#[derive(Clone)]
struct Core {
    design: Arc<RgDesign>,
    opts: RgOptions,
    history: History,
    diag: Diagnostics,
}

/// One governor decision: the new input (or increment) for blackout `i`, or `None` (empty).
type Decide = fn(&mut Core, usize, &DVector<f64>) -> Result<Option<DVector<f64>>, GovernorError>;

impl Core {
    fn new(
        design: Arc<RgDesign>,
        initial: &Downlink,
        opts: RgOptions,
    ) -> Result<Self, GovernorError> {
        if opts.worst_case == WorstCase::BruteForce && opts.max_blackout > BRUTE_FORCE_LIMIT {
            return Err(GovernorError::Invalid(format!(
                "brute-force worst case enumerates 2^L patterns: max_blackout {} exceeds {BRUTE_FORCE_LIMIT}",
                opts.max_blackout
            )));
        }
        let history = History::new(initial, design.model.n(), design.model.m())?;
        Ok(Self {
            design,
            opts,
            history,
            diag: Diagnostics::default(),
        })
    }

    /// The candidates of the blackout: u_s, then what was sent for each step since.
    fn inputs(&self) -> Vec<Option<&[f64]>> {
        std::iter::once(Some(self.history.u_s.as_slice()))
            .chain(
                self.history
                    .sent
                    .iter()
                    .map(|v| v.as_ref().map(|v| v.as_slice())),
            )
            .collect()
    }

    /// Takes the downlink packet, decides, records what was sent for step t.
    fn compute(
        &mut self,
        t: u64,
        downlink: Option<&Downlink>,
        r: &[f64],
        decide: Decide,
    ) -> Command {
        let (n, m) = (self.design.model.n(), self.design.model.m());
        if let Some(d) = downlink
            && !self.history.on_downlink(d, n, m)
        {
            self.diag.ignored_downlinks += 1;
        }
        self.diag.computed += 1;
        let Some(i) = self.history.prepare(t) else {
            return Command::Empty;
        };
        let v = if r.len() != m || r.iter().any(|x| !x.is_finite()) {
            self.diag.infeasible += 1;
            None
        } else if i > self.opts.max_blackout {
            self.diag.beyond_limit += 1;
            None
        } else {
            decide(self, i, &DVector::from_column_slice(r)).unwrap_or_else(|_| {
                self.diag.solver_failures += 1;
                None
            })
        };
        self.history.sent.push(v.clone());
        match v {
            Some(v) => Command::Input(v.as_slice().to_vec()),
            None => Command::Empty,
        }
    }
}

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
    /// The scalar-input step, exact but lazy: every row first gets a cheap upper bound of its
    /// worst case (exact coefficients for the last `LAZY_EXACT_STEPS` steps, a norm bound for
    /// older ones); then only the rows that decide the interval [lo, hi] get the exact dynamic
    /// program, until the deciding row on each side is exact. A bound never exceeds the row's
    /// true slack, so every other row is at most as tight as its bound says: the interval is
    /// the same as with every row evaluated exactly, at a fraction of the cost for long
    /// blackouts (the Segway's sets have ~1,400 rows).
    fn decide_scalar_lazy(
        core: &mut Core,
        i: usize,
        target: &DVector<f64>,
    ) -> Result<Option<DVector<f64>>, GovernorError> {
        let design = core.design.clone();
        let model = &design.model;
        let set = design.moas.set(i);
        let rows = set.rows();
        let mut x = core.history.x_s.clone();
        for _ in 0..=i {
            x = &model.a * x;
        }
        let free = &set.g_x * x;
        let scalars: Vec<Option<f64>> = core.inputs().iter().map(|v| v.map(|v| v[0])).collect();
        // Candidates that can be held at relative step j are those of steps 0..=j.
        let (mut hi, mut lo) = (Vec::with_capacity(i + 1), Vec::with_capacity(i + 1));
        let (mut h, mut l) = (f64::NEG_INFINITY, f64::INFINITY);
        for v in &scalars {
            if let Some(v) = v {
                h = h.max(*v);
                l = l.min(*v);
            }
            hi.push(h);
            lo.push(l);
        }
        let table = design.table(i);
        let in_table = i.min(table.lags() - 1);
        let recent = i.min(LAZY_EXACT_STEPS);
        // Older lags are bounded block by block ([a, b], doubling in length): a step of the
        // block holds a candidate of relative steps 0..=i-a, a value in [lo, hi], so the block
        // adds at most hi Σ c⁺ + lo Σ c⁻ (prefix sums of the table). Lags past the table (only
        // for blackouts longer than TABLE_LAGS) get mid G_r Σ A^l B + ||G_r|| half Σ ||A^l B||.
        let mut blocks: Vec<(usize, usize, f64, f64)> = Vec::new(); // (a, b, lo, hi)
        let mut a = recent + 1;
        while a <= in_table {
            let b = (2 * a).min(in_table);
            let j = i - a;
            blocks.push((a, b, lo[j], hi[j]));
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
        let mut slack: Vec<f64> = (0..rows)
            .map(|r| {
                let mut ub = free[r];
                for &(a, b, lo_b, hi_b) in &blocks {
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
                set.poly.b[r] - ub
            })
            .collect();
        let mut exact = vec![false; rows];
        let mut ws = worst_case::RrScalar::new(&scalars);
        let mut coef_rev = vec![0.0; i + 1];
        // Lags past the table (very long blackouts) come from the impulse responses.
        let responses = (in_table < i).then(|| {
            DMatrix::from_fn(model.n(), i - in_table, |d, k| {
                design.ab(in_table + 1 + k)[(d, 0)]
            })
        });
        let mut refine = |r: usize, slack: &mut [f64], exact: &mut [bool]| {
            coef_rev[..=in_table].copy_from_slice(&table.row(r)[..=in_table]);
            if let Some(resp) = &responses {
                let row = set.g_x.row(r) * resp;
                coef_rev[in_table + 1..].copy_from_slice(row.as_slice());
            }
            slack[r] = set.poly.b[r] - free[r] - ws.worst_rev(&coef_rev);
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
                    refine(r, &mut slack, &mut exact);
                    core.diag.exact_rows += 1;
                }
                None => {
                    if zero_bad.is_some() {
                        core.diag.infeasible += 1;
                        return Ok(None);
                    }
                    let lo = lo_row.map_or(f64::NEG_INFINITY, |x| x.1);
                    let hi = hi_row.map_or(f64::INFINITY, |x| x.1);
                    if lo > hi {
                        core.diag.infeasible += 1;
                        return Ok(None);
                    }
                    let v = DVector::from_element(1, target[0].clamp(lo, hi));
                    if (target - &v).norm() > (target - &core.history.u_s).norm() {
                        core.diag.discarded += 1;
                        return Ok(None);
                    }
                    return Ok(Some(v));
                }
            }
        }
    }
}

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

/// Event-based RG (3.8): a standard RG on each received state as if the channel were ideal;
/// while nothing arrives it re-sends its last v. The baseline that shows why (3.27) is needed.
#[derive(Clone)]
pub struct EventRg {
    design: Arc<RgDesign>,
    last_v: DVector<f64>,
    last_step: u64,
    diag: Diagnostics,
}

impl EventRg {
    /// Starts from the known initial condition (x_0, u_0).
    pub fn new(design: Arc<RgDesign>, initial: &Downlink) -> Result<Self, GovernorError> {
        check_downlink(initial, design.model.n(), design.model.m())?;
        Ok(Self {
            last_v: DVector::from_column_slice(&initial.u),
            last_step: initial.step,
            design,
            diag: Diagnostics::default(),
        })
    }
}

impl Controller for EventRg {
    fn name(&self) -> &'static str {
        "rg-event"
    }

    fn compute(&mut self, _t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        let (n, m) = (self.design.model.n(), self.design.model.m());
        self.diag.computed += 1;
        let fresh = downlink.filter(|d| d.step > self.last_step && check_downlink(d, n, m).is_ok());
        if let (Some(d), true) = (fresh, r.len() == m && r.iter().all(|x| x.is_finite())) {
            self.last_step = d.step;
            let model = &self.design.model;
            let x_hat = &model.a * DVector::from_column_slice(&d.x)
                + &model.b * DVector::from_column_slice(&d.u);
            let set = self.design.moas.set(0);
            let c: Vec<f64> = (&set.poly.b - &set.g_x * x_hat).iter().copied().collect();
            match closest_admissible(&set.g_u, &c, &DVector::from_column_slice(r)) {
                Ok(Some(v)) => self.last_v = v,
                Ok(None) => self.diag.infeasible += 1,
                Err(_) => self.diag.solver_failures += 1,
            }
        }
        Command::Input(self.last_v.as_slice().to_vec())
    }

    fn diagnostics(&self) -> Diagnostics {
        self.diag.clone()
    }
}
