//! What RR and AU share: the history of the blackout, the prediction of the rows of Õ∞(i),
//! the admissible set of the new input, and the per-step bookkeeping.

use std::sync::Arc;

use std::sync::OnceLock;

use nalgebra::{DMatrix, DVector, RowDVector};
use wire::{Command, Downlink};

use super::design::{BRUTE_FORCE_LIMIT, CoefTable, RgDesign, WorstCase};
use crate::lp::{self, QpOutcome};
use crate::{Diagnostics, GovernorError};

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
pub(super) struct History {
    pub(super) s: u64,
    pub(super) x_s: DVector<f64>,
    pub(super) u_s: DVector<f64>,
    /// sent[k] is the command (input or increment) sent for step s + 1 + k; `None` = empty.
    pub(super) sent: Vec<Option<DVector<f64>>>,
    /// Vectors of commands no longer needed, reused for new ones (no allocation per step).
    pub(super) pool: Vec<DVector<f64>>,
}

impl History {
    pub(super) fn new(initial: &Downlink, n: usize, m: usize) -> Result<Self, GovernorError> {
        check_downlink(initial, n, m)?;
        Ok(Self {
            s: initial.step,
            x_s: DVector::from_column_slice(&initial.x),
            u_s: DVector::from_column_slice(&initial.u),
            sent: Vec::new(),
            pool: Vec::new(),
        })
    }

    /// Takes a newer report; stale, duplicate or malformed ones are ignored (returns false).
    pub(super) fn on_downlink(&mut self, d: &Downlink, n: usize, m: usize) -> bool {
        if d.step <= self.s || check_downlink(d, n, m).is_err() {
            return false;
        }
        let drop = ((d.step - self.s) as usize).min(self.sent.len());
        for v in self.sent.drain(..drop).flatten() {
            if self.pool.len() < POOL {
                self.pool.push(v);
            }
        }
        self.s = d.step;
        // check_downlink holds the dimensions: copied in place, no allocation.
        self.x_s.copy_from_slice(&d.x);
        self.u_s.copy_from_slice(&d.u);
        true
    }

    /// A vector of length m holding `value` everywhere, from the pool when one is left.
    pub(super) fn vector(&mut self, m: usize, value: f64) -> DVector<f64> {
        match self.pool.pop() {
            Some(mut v) if v.len() == m => {
                v.fill(value);
                v
            }
            _ => DVector::from_element(m, value),
        }
    }

    /// Blackout length i_t for computing step t, padding steps nothing was sent for.
    pub(super) fn prepare(&mut self, t: u64) -> Option<usize> {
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

/// Command vectors kept for reuse (the longest run of reports dropped at once rarely exceeds it).
const POOL: usize = 64;

pub(super) fn check_downlink(d: &Downlink, n: usize, m: usize) -> Result<(), GovernorError> {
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
pub(super) struct Prediction {
    pub(super) g_u: DMatrix<f64>,
    pub(super) rhs: DVector<f64>,
    pub(super) free: DVector<f64>,
    /// Column r holds G_r A^l B for l = 0..=i (m entries each, l-major).
    pub(super) coef: DMatrix<f64>,
    pub(super) i: usize,
    pub(super) m: usize,
}

impl Prediction {
    pub(super) fn new(design: &RgDesign, h: &History, i: usize) -> Self {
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
    pub(super) fn row_coef(&self, r: usize) -> Vec<&[f64]> {
        let len = self.coef.nrows();
        let col = &self.coef.as_slice()[r * len..(r + 1) * len];
        (0..=self.i)
            .map(|j| &col[(self.i - j) * self.m..(self.i - j + 1) * self.m])
            .collect()
    }

    pub(super) fn rows(&self) -> usize {
        self.rhs.len()
    }
}

/// A row that does not depend on v (its state part rides exactly on a limit) is taken as
/// satisfied within this rounding tolerance: no choice of v could change it, and refusing to
/// send anything because of a -1e-13 would only stall the governor.
pub(super) const V_FREE_ROW_TOL: f64 = 1e-9;

/// Feasible set of the new input as rows g v <= c; `None` when some row is violated whatever v.
pub(super) fn scalar_interval(g: &DMatrix<f64>, c: &[f64]) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (r, c_r) in c.iter().enumerate() {
        let g_r = g[(r, 0)];
        // A NaN bound (an overflowed state) is no interval; `min`/`max` would skip the row.
        if c_r.is_nan() {
            return None;
        }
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
pub(super) fn closest_admissible(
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
pub(super) struct Core {
    pub(super) design: Arc<RgDesign>,
    pub(super) opts: RgOptions,
    pub(super) history: History,
    pub(super) diag: Diagnostics,
    /// Buffers of the scalar step, reused: no allocation per step once grown.
    pub(super) scratch: Scratch,
    /// The reference of the step being decided, reused.
    target: DVector<f64>,
    /// The tables of the lazy RR step, per set, built on first use (shared by forks).
    pub(super) lazy_tables: Arc<LazyTables>,
}

/// The per-set tables of the lazy step, built on first use by one controller (and its forks).
#[derive(Debug)]
pub(super) struct LazyTables {
    pub(super) sets: Vec<OnceLock<SetTables>>,
    /// A^(2^b), b = 0..64: the free response of the tail set for any blackout in log steps.
    pub(super) pow2: OnceLock<Vec<DMatrix<f64>>>,
}

#[derive(Debug)]
pub(super) struct SetTables {
    /// Row-major rows x n: G_x of the tail set (empty for the exact sets).
    pub(super) free_map: Vec<f64>,
    /// Lags covered (the coefficient table's).
    pub(super) lags: usize,
    /// Per row, lags + 1 entries: P[L] = Σ_{l < L} c_{r,l}, summed in lag order.
    pub(super) prefix: Vec<f64>,
    /// The exact sets' rows split by the sign of g (g > 0, g < 0, g = 0) for the dense step of
    /// short blackouts; empty for the tail set.
    pub(super) groups: Vec<Group>,
}

/// The rows of one exact set whose g has one sign, laid out for products over all rows at once:
/// in blocks of [`LANES`] rows, each block's numbers lane by lane.
#[derive(Debug, Default)]
pub(super) struct Group {
    /// Their indices in the set, in order.
    pub(super) idx: Vec<usize>,
    /// Per block, G_x column by column: gx[k * n + d][q] = G_{idx[k LANES + q], d}.
    pub(super) gx: Vec<[f64; LANES]>,
    /// Per block, lag by lag: coef[k * lags + l][q] = c_{idx[k LANES + q], l}.
    pub(super) coef: Vec<[f64; LANES]>,
    /// Per block, the right-hand sides b.
    pub(super) b: Vec<[f64; LANES]>,
    /// Per block, the v-coefficients g.
    pub(super) g: Vec<[f64; LANES]>,
}

/// Rows of a [`Group`] computed at once (groups are padded to a multiple of it).
pub(super) const LANES: usize = 8;

impl Group {
    /// The rows of `set` split by the sign of g (g > 0, g < 0, |g| < 1e-14: the test of the
    /// lazy step), each group in the set's order, with the coefficients of `table`. Each group
    /// is padded to whole blocks with rows 0 <= +inf (g = 1, or -1 on the g < 0 side), which
    /// bound v by ±inf and so never decide it.
    pub(super) fn split(set: &crate::moas::MoasSet, table: &CoefTable) -> Vec<Group> {
        let (n, lags) = (set.g_x.ncols(), table.lags());
        let sign = |g: f64| {
            if g.abs() < 1e-14 {
                2
            } else if g > 0.0 {
                0
            } else {
                1
            }
        };
        (0..3)
            .map(|side| {
                let idx: Vec<usize> = (0..set.rows())
                    .filter(|&r| sign(set.g_u[(r, 0)]) == side)
                    .collect();
                let pad_g = if side == 1 { -1.0 } else { 1.0 };
                // Lane q of block k: row idx[k LANES + q], or the padding value.
                let lanes = |k: usize, f: &dyn Fn(usize) -> f64, pad: f64| {
                    std::array::from_fn(|q| idx.get(k * LANES + q).map_or(pad, |&r| f(r)))
                };
                let blocks = idx.len().div_ceil(LANES);
                let mut group = Group::default();
                for k in 0..blocks {
                    for d in 0..n {
                        group.gx.push(lanes(k, &|r| set.g_x[(r, d)], 0.0));
                    }
                    for l in 0..lags {
                        group.coef.push(lanes(k, &|r| table.row(r)[l], 0.0));
                    }
                    group.b.push(lanes(k, &|r| set.poly.b[r], f64::INFINITY));
                    group.g.push(lanes(k, &|r| set.g_u[(r, 0)], pad_g));
                }
                group.idx = idx;
                group
            })
            .collect()
    }
}

/// The working memory of one row group in the dense step (padded as the group).
#[derive(Clone, Debug, Default)]
pub(super) struct GroupScratch {
    /// G_r A^(i+1) x_s.
    pub(super) free: Vec<[f64; LANES]>,
    /// The bound of v the row gives (the slack itself for g = 0), exact once refined.
    pub(super) val: Vec<[f64; LANES]>,
    /// Refined by the exact program.
    pub(super) exact: Vec<bool>,
}

/// The working memory of the scalar Additive Update step, reused across steps.
#[derive(Clone, Debug, Default)]
pub(super) struct AuScratch {
    pub(super) x: DVector<f64>,
    pub(super) x_next: DVector<f64>,
    /// The candidate of each relative step (u_s, then the increments; `None` = empty).
    pub(super) inputs: Vec<Option<f64>>,
    pub(super) nonzero: Vec<f64>,
    pub(super) sums: Vec<f64>,
}

impl LazyTables {
    /// Empty tables for `slots` sets (the exact ones, then the tail).
    pub(super) fn new(slots: usize) -> Self {
        Self {
            sets: (0..slots).map(|_| OnceLock::new()).collect(),
            pow2: OnceLock::new(),
        }
    }

    /// The tables of `design`, shared by every controller built on it while it lives: they
    /// depend on the design only, and a batch of runs would otherwise build them once per run.
    pub(super) fn shared(design: &Arc<RgDesign>) -> Arc<Self> {
        type Registry = Vec<(std::sync::Weak<RgDesign>, Arc<LazyTables>)>;
        static REGISTRY: std::sync::Mutex<Registry> = std::sync::Mutex::new(Vec::new());
        let fresh = || Arc::new(LazyTables::new(design.moas.sets.len() + 1));
        // A poisoned registry only loses the sharing.
        let Ok(mut registry) = REGISTRY.lock() else {
            return fresh();
        };
        // A design that is gone can never be upgraded again: its entry goes, and an address
        // reused by a new design never finds the old tables.
        registry.retain(|(d, _)| d.strong_count() > 0);
        let weak = Arc::downgrade(design);
        if let Some((_, t)) = registry.iter().find(|(d, _)| d.ptr_eq(&weak)) {
            return t.clone();
        }
        let tables = fresh();
        registry.push((weak, tables.clone()));
        tables
    }
}

/// A line y -> slope y + intercept of the envelope.
#[derive(Clone, Copy, Debug)]
pub(super) struct Line {
    pub(super) slope: f64,
    pub(super) intercept: f64,
}

/// Upper envelope of lines over the sorted distinct candidate values (a Li Chao tree).
#[derive(Clone, Debug, Default)]
pub(super) struct Envelope {
    pub(super) xs: Vec<f64>,
    pub(super) nodes: Vec<Option<Line>>,
}

/// A run of relative steps p..=q that all hold candidate `xs[slot]`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Run {
    pub(super) p: usize,
    pub(super) q: usize,
    pub(super) slot: usize,
}

/// The working memory of the lazy step, reused across steps.
#[derive(Clone, Debug, Default)]
pub(super) struct LazyScratch {
    pub(super) xv: DVector<f64>,
    pub(super) xv_next: DVector<f64>,
    pub(super) xt: RowDVector<f64>,
    pub(super) x: Vec<f64>,
    pub(super) tmp: Vec<f64>,
    pub(super) free: Vec<f64>,
    pub(super) scalars: Vec<Option<f64>>,
    pub(super) hi: Vec<f64>,
    pub(super) lo: Vec<f64>,
    pub(super) blocks: Vec<(usize, usize, f64, f64)>,
    pub(super) slack: Vec<f64>,
    pub(super) exact: Vec<bool>,
    pub(super) runs: Vec<Run>,
    pub(super) env: Envelope,
    /// Prefix sums of a row whose lags run past the coefficient table (very long blackouts).
    pub(super) long_prefix: Vec<f64>,
    /// The dense step's row groups (see [`Group`]).
    pub(super) groups: [GroupScratch; 3],
    /// (s, i) of the free state held in `xv` (A^(i+1) x_s), to extend it by one step.
    pub(super) xv_key: Option<(u64, usize)>,
}

/// The working memory of one scalar RR step.
#[derive(Clone)]
pub(super) struct Scratch {
    pub(super) lazy: LazyScratch,
    pub(super) au: AuScratch,
}

impl Scratch {
    fn new() -> Self {
        Self {
            lazy: LazyScratch::default(),
            au: AuScratch::default(),
        }
    }
}

/// One governor decision: the new input (or increment) for blackout `i`, or `None` (empty).
pub(super) type Decide =
    fn(&mut Core, usize, &DVector<f64>) -> Result<Option<DVector<f64>>, GovernorError>;

impl Core {
    pub(super) fn new(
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
            scratch: Scratch::new(),
            target: DVector::zeros(design.model.m()),
            lazy_tables: LazyTables::shared(&design),
            design,
            opts,
            history,
            diag: Diagnostics::default(),
        })
    }

    /// The candidates of the blackout: u_s, then what was sent for each step since.
    pub(super) fn inputs(&self) -> Vec<Option<&[f64]>> {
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
    pub(super) fn compute(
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
            // The reference in a reused vector (taken out for the call, which borrows self).
            let mut target = std::mem::replace(&mut self.target, DVector::zeros(0));
            if target.len() != m {
                target = DVector::zeros(m);
            }
            target.copy_from_slice(r);
            let v = decide(self, i, &target).unwrap_or_else(|_| {
                self.diag.solver_failures += 1;
                None
            });
            self.target = target;
            v
        };
        let command = match &v {
            Some(v) => Command::Input(v.as_slice().to_vec()),
            None => Command::Empty,
        };
        self.history.sent.push(v);
        command
    }
}
