//! The offline part shared by every run of a plant: the MOAS family and the impulse responses
//! and coefficient tables the worst-case evaluation reuses every step.

use std::sync::Arc;

use nalgebra::DMatrix;
use plant::LinearModel;

use crate::GovernorError;
use crate::moas::{Moas, MoasOptions};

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
    /// [`WorstCase::DynamicProgram`] without the dense path of short blackouts (the step as it
    /// was before it): the same decisions, kept only so that a benchmark measures both in one run.
    #[doc(hidden)]
    Baseline,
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
    pub(super) ab: Vec<DMatrix<f64>>,
    /// tail[l] = Σ_{l' >= l, l' <= POWERS} ||A^l' B||_2, for the cheap bounds of old steps.
    pub(super) tail: Vec<f64>,
    /// prefix[l] = Σ_{l' <= l} A^l' B.
    pub(super) prefix: Vec<DMatrix<f64>>,
    /// For a single input: column l is A^l B, l = 0..=POWERS.
    pub(super) ab_cols: DMatrix<f64>,
    /// Per set (the exact ones, then the tail): coefficient tables, built on first use.
    pub(super) tables: Vec<std::sync::OnceLock<CoefTable>>,
}

/// Lags covered by the coefficient table of the tail set (longer blackouts bound the rest).
pub(super) const TABLE_LAGS: usize = 1024;

/// Row coefficients c_{r,l} = G_r A^l B of one set (single input), with prefix sums of their
/// positive and negative parts over l: the sign-aware bounds of a block of lags cost O(1).
/// Stored lag-major (one contiguous column per row), the order the exact evaluation reads.
#[derive(Debug)]
pub(super) struct CoefTable {
    /// lags x rows: c[(l, r)].
    pub(super) c: DMatrix<f64>,
    /// pos[(l, r)] = Σ_{l' < l} max(c_{r,l'}, 0); (lags + 1) x rows.
    pub(super) pos: DMatrix<f64>,
    /// neg[(l, r)] = Σ_{l' < l} min(c_{r,l'}, 0).
    pub(super) neg: DMatrix<f64>,
}

impl CoefTable {
    pub(super) fn new(g_x: &DMatrix<f64>, ab_cols: &DMatrix<f64>, lags: usize) -> Self {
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

    pub(super) fn lags(&self) -> usize {
        self.c.nrows()
    }

    /// c_{r,l} for l = 0..lags, contiguous.
    pub(super) fn row(&self, r: usize) -> &[f64] {
        let n = self.c.nrows();
        &self.c.as_slice()[r * n..(r + 1) * n]
    }
}

/// Impulse responses precomputed per design; longer blackouts extend them on the fly.
pub(super) const POWERS: usize = 2048;

impl RgDesign {
    /// Validates the model and builds the MOAS family.
    pub fn new(model: LinearModel, opts: &MoasOptions) -> Result<Arc<Self>, GovernorError> {
        let moas = Moas::build(&model, opts)?;
        Self::from_moas(model, moas)
    }

    /// The design around a MOAS family built earlier for `model` (e.g. read from a cache).
    /// Errors: a family whose dimensions do not match the model.
    pub fn from_moas(model: LinearModel, moas: Moas) -> Result<Arc<Self>, GovernorError> {
        model.validate()?;
        let dim = model.n() + model.m();
        let bad = moas.n != model.n()
            || moas.m != model.m()
            || moas.sets.iter().chain([&moas.tail]).any(|s| {
                s.poly.dim() != dim
                    || s.g_x.shape() != (s.rows(), model.n())
                    || s.g_u.shape() != (s.rows(), model.m())
                    || s.origin.len() != s.rows()
            });
        if bad {
            return Err(GovernorError::Dimension {
                what: "MOAS family".into(),
                expected: format!("sets over (x, u) of dimension {dim}"),
                found: format!("n = {}, m = {}", moas.n, moas.m),
            });
        }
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
    pub(super) fn table(&self, i: usize) -> &CoefTable {
        let (slot, set, lags) = if i < self.moas.sets.len() {
            (i, &self.moas.sets[i], i + 1)
        } else {
            (self.moas.sets.len(), &self.moas.tail, TABLE_LAGS + 1)
        };
        self.tables[slot].get_or_init(|| CoefTable::new(&set.g_x, &self.ab_cols, lags))
    }

    /// A^l B.
    pub(super) fn ab(&self, l: usize) -> std::borrow::Cow<'_, DMatrix<f64>> {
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
    pub(super) fn ab_sum(&self, from: usize, to: usize) -> DMatrix<f64> {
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
    pub(super) fn tail_sum(&self, from: usize, to: usize) -> f64 {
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
