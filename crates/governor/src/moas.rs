//! Maximal Output Admissible Sets with packet loss (thesis 3.3).
//!
//! For the extended state z = (x, u), Ā = [[A, B], [0, I]] and C̄ = [C D]:
//!
//! * F_k = C ⊕_{l=0..k} A^l W (eq. 3.11: k + 1 disturbances, which is what separates the
//!   controller's nominal prediction x̂(t) = A x_{t-1} + B u_{t-1} from x_t and then k more steps),
//! * O∞(i) = {z : C̄ Ā^k z ∈ Y ~ F_{k+i} ∀ k >= 0} (eq. 3.17),
//! * O_ε = {z : (C (I-A)^{-1} B + D) u ∈ (1-ε)(Y ~ F∞)} (eq. 3.13),
//! * Õ∞(i) = O∞(i) ∩ O_ε (eq. 3.18).
//!
//! # Why the stopping rule holds for every later k
//!
//! The thesis' finite-determination argument (proof of Thm 3.1 point 6) stops at the first t
//! whose next rows are implied; with a tightening that grows with k, the rows k > t + 1 are not
//! shifted copies of rows already present, so that test alone does not cover them. We use a
//! certificate that covers every k at once.
//!
//! Write e = x - x̄(u) with x̄(u) = (I - A)^{-1} B u. Then C̄ Ā^k z = C A^k e + D̄ u with the
//! steady-state gain D̄ = C (I-A)^{-1} B + D, so row l of step k reads
//!
//! ```text
//! H_l C A^k e + H_l D̄ u <= h_l - σ_l(F_{k+i}).
//! ```
//!
//! Let Õ_t(0) be a bounded outer set for some t (Õ∞(i) ⊆ Õ_t(0) for all i, and S too), E a box
//! with |e_d| <= E_d on it (2n LPs), and μ_l = max H_l D̄ u over it (an LP per row): at most
//! (1-ε)(h_l - σ_l(F∞)) by O_ε, and 0 for a row without steady-state gain (the Segway's tilt
//! and voltage). With the margin δ_l = h_l - σ_l(F∞) - μ_l, row (k, l) is implied for blackout
//! i whenever
//!
//! ```text
//! |H_l C A^k| · E <= δ_l + σ_l(F∞) - σ_l(F_{k+i})        (*)
//! ```
//!
//! and such rows are dropped (screening). For all k >= K at once: with M such that
//! ||A^M||_F <= 1/2 and k = K + r + sM, ||H_l C A^k||_2 <= max_{r<M} ||H_l C A^{K+r}||_2, so
//! (*) holds for every k >= K as soon as max_{r<M} ||H_l C A^{K+r}||_2 ||E||_2 <= δ_l.
//! The smallest such K bounds the prediction steps.
//!
//! The screening needs no LP per row, which matters: the Segway's pre-stabilized loop has a slow
//! wheel-position mode (spectral radius 0.974 at 10 ms, pinned in `plant::builtin`'s tests), so
//! many prediction steps are screened. The rows it keeps are a sound description of the set but
//! many are implied by others; an LP per kept row then removes those
//! ([`crate::polytope::Polytope::irredundant`]: each row is kept only if the rows kept so far do
//! not imply it, then every kept row the others imply is dropped). What remains are the facets
//! of Õ∞(i), and t_i is the largest prediction step among them. The screening remains the proof
//! that no row past k_end is needed; the LPs only choose among the rows it kept.
//!
//! For blackouts longer than the last exactly computed set we use the tail set
//! S = {z ∈ O_ε : C̄ Ā^k z ∈ Y ~ F∞ ∀ k}: S ⊆ Õ∞(i) for every i, so an input admissible for S is
//! admissible for Õ∞(i) (safe, slightly conservative: the gap σ(F∞) - σ(F_{k+i}) decays like
//! ρ(A)^i).

use nalgebra::{DMatrix, DVector};
use plant::LinearModel;

use crate::GovernorError;
use crate::lp::LpOutcome;
use crate::polytope::Polytope;

/// Tuning of the MOAS construction.
#[derive(Debug, Clone)]
pub struct MoasOptions {
    /// Steady-state margin ε in (0, 1) of O_ε.
    pub epsilon: f64,
    /// Õ∞(i) is computed exactly for i = 0..=exact_blackouts; longer blackouts use S ⊆ Õ∞(i).
    pub exact_blackouts: usize,
    /// Give up when the sets are not determined after this many prediction steps.
    pub max_steps: usize,
    /// Remove the redundant rows (the facets only, the default). `false` keeps every row the
    /// screening keeps, with the margin ε (h - σ∞) for every row: the construction before the
    /// redundancy removal, the same sets with more rows (kept for comparisons).
    pub minimal: bool,
}

impl Default for MoasOptions {
    fn default() -> Self {
        Self {
            epsilon: 0.01,
            exact_blackouts: 20,
            max_steps: 5000,
            minimal: true,
        }
    }
}

/// Which row family a MOAS row came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RowOrigin {
    /// The steady-state margin O_ε.
    Epsilon,
    /// Constraint row `row` of H at prediction step `k`.
    Step {
        /// Prediction step.
        k: usize,
        /// Row of H.
        row: usize,
    },
}

/// One set Õ∞(i) (or S) over z = (x, u), without redundant rows.
#[derive(Debug, Clone)]
pub struct MoasSet {
    /// The blackout length i, or `None` for the tail set S used past the exact ones.
    pub blackout: Option<usize>,
    /// Its non-redundant rows (normalized).
    pub poly: Polytope,
    /// Origin of each row of `poly`.
    pub origin: Vec<RowOrigin>,
    /// Determination index t_i: the largest prediction step keeping a row.
    pub t_star: usize,
    /// Rows the screening kept before the redundancy removal (O_ε included).
    pub screened: usize,
    /// The x-columns G of the rows (the governors evaluate G x̂ + g v <= b every step).
    pub g_x: DMatrix<f64>,
    /// The u-columns g of the rows.
    pub g_u: DMatrix<f64>,
}

impl MoasSet {
    /// Number of rows (each a facet: none is implied by the others).
    pub fn rows(&self) -> usize {
        self.poly.rows()
    }
}

/// The family Õ∞(0), ..., Õ∞(L_exact) plus the tail set S, for one model.
#[derive(Debug, Clone)]
pub struct Moas {
    /// State dimension n.
    pub n: usize,
    /// Input dimension m.
    pub m: usize,
    /// Õ∞(i) for i = 0..=exact_blackouts.
    pub sets: Vec<MoasSet>,
    /// S = {z ∈ O_ε : C̄ Ā^k z ∈ Y ~ F∞ ∀k}, used for longer blackouts.
    pub tail: MoasSet,
    /// Prediction steps k >= k_end are implied for every blackout (the certificate above).
    pub k_end: usize,
    /// The box E on e = x - x̄(u) used by the screening.
    pub ebox: DVector<f64>,
    /// Support of F∞ along each constraint row (includes a rigorous tail bound).
    pub sigma_inf: DVector<f64>,
    /// ε used for O_ε.
    pub epsilon: f64,
}

impl Moas {
    /// The set for a blackout of `i` steps (exact up to the last computed one, S beyond).
    pub fn set(&self, i: usize) -> &MoasSet {
        self.sets.get(i).unwrap_or(&self.tail)
    }

    /// Builds the family for `model`. Errors: non-Schur A, empty Y ~ F∞, bad dimensions.
    pub fn build(model: &LinearModel, opts: &MoasOptions) -> Result<Self, GovernorError> {
        model.validate()?;
        if !(opts.epsilon > 0.0 && opts.epsilon < 1.0) {
            return Err(GovernorError::Invalid(format!(
                "epsilon = {} must lie in (0, 1)",
                opts.epsilon
            )));
        }
        let rho = spectral_radius(&model.a);
        if rho >= 1.0 - 1e-12 {
            return Err(GovernorError::NotStable {
                spectral_radius: rho,
            });
        }
        let (n, m) = (model.n(), model.m());
        let tight = Tightening::new(model, opts.max_steps + opts.exact_blackouts + 1)?;
        let sigma_inf = tight.sigma_inf.clone();
        let y_inf: DVector<f64> = &model.h_rhs - &sigma_inf;
        if let Some((row, margin)) = y_inf.iter().enumerate().find(|(_, v)| **v <= 0.0) {
            return Err(GovernorError::EmptySet {
                row,
                margin: *margin,
            });
        }
        let ia = DMatrix::<f64>::identity(n, n) - &model.a;
        let gain = ia.lu().solve(&model.b).ok_or(GovernorError::NotStable {
            spectral_radius: rho,
        })?;
        let eps_poly = epsilon_rows(model, &gain, &y_inf, opts.epsilon)?;
        let rows = RowGenerator::new(model);

        // The e-box, first over a bounded outer set Õ_t(0), then refined over the screened set.
        let mut t_outer = 2 * (n + m);
        let (mut ebox, outer) = loop {
            let outer = rows
                .stack(0..=t_outer, |k| &model.h_rhs - tight.sigma(k))
                .stacked(&eps_poly.a, &eps_poly.b)
                .normalized()?;
            if let Some(b) = error_box(&outer, &gain)? {
                break (b, outer);
            }
            t_outer *= 2;
            if t_outer > opts.max_steps {
                return Err(GovernorError::Invalid(format!(
                    "Õ_t(0) is unbounded for every t <= {}: (Ā, C̄) is not observable or C (I-A)^-1 B + D lacks rank m (Thm 3.1 point 2)",
                    opts.max_steps
                )));
            }
        };
        let margin = if opts.minimal {
            screening_margin(model, &gain, &outer, &y_inf, opts.epsilon)
        } else {
            &y_inf * opts.epsilon
        };
        let mut k_end = tail_index(model, &ebox, &margin, opts.max_steps)?;
        let ctx = Screen {
            model,
            rows: &rows,
            tight: &tight,
            eps_poly: &eps_poly,
            margin: &margin,
            minimal: opts.minimal,
        };
        // One refinement: the box over the screened Õ∞(0) is tighter and still valid for all i.
        let (first, _) = ctx.screened(&ebox, k_end, Some(0));
        // A refinement the solver cannot settle keeps the outer box (valid, only looser).
        if let Ok(Some(b)) = error_box(&first, &gain) {
            ebox = b;
            k_end = tail_index(model, &ebox, &margin, opts.max_steps)?;
        }
        // Õ∞(i+1) ⊆ Õ∞(i) share most facets: each set's facets are tried first for the next.
        let mut sets: Vec<MoasSet> = Vec::with_capacity(opts.exact_blackouts + 1);
        for i in 0..=opts.exact_blackouts {
            let set = ctx.set(
                &ebox,
                k_end,
                Some(i),
                sets.last().map(|s| s.origin.as_slice()),
            );
            sets.push(set);
        }
        let tail = ctx.set(&ebox, k_end, None, sets.last().map(|s| s.origin.as_slice()));
        Ok(Self {
            n,
            m,
            sets,
            tail,
            k_end,
            ebox,
            sigma_inf,
            epsilon: opts.epsilon,
        })
    }
}

/// Everything the screening of one set needs.
struct Screen<'a> {
    model: &'a LinearModel,
    rows: &'a RowGenerator,
    tight: &'a Tightening,
    eps_poly: &'a Polytope,
    margin: &'a DVector<f64>,
    minimal: bool,
}

impl Screen<'_> {
    /// Rows k < k_end of Õ∞(i) (or of S for `None`) that condition (*) cannot drop, plus O_ε,
    /// normalized, with their origins.
    fn screened(
        &self,
        ebox: &DVector<f64>,
        k_end: usize,
        blackout: Option<usize>,
    ) -> (Polytope, Vec<RowOrigin>) {
        let model = self.model;
        let q = model.q();
        let mut new_rows = Vec::new();
        let mut new_rhs = Vec::new();
        let mut origin = vec![RowOrigin::Epsilon; self.eps_poly.rows()];
        let mut hca = &model.h * &model.c;
        for k in 0..k_end {
            let sigma = match blackout {
                Some(i) => self.tight.sigma(k + i),
                None => self.tight.sigma_inf.clone(),
            };
            let raw = self.rows.step(k);
            for l in 0..q {
                let lhs: f64 = hca
                    .row(l)
                    .iter()
                    .zip(ebox.iter())
                    .map(|(a, e)| a.abs() * e)
                    .sum();
                let allowed = self.margin[l] + (self.tight.sigma_inf[l] - sigma[l]).max(0.0);
                if lhs > allowed {
                    let norm = raw.row(l).norm();
                    if norm > 1e-300 {
                        new_rows.push(raw.row(l) / norm);
                        new_rhs.push((model.h_rhs[l] - sigma[l]) / norm);
                        origin.push(RowOrigin::Step { k, row: l });
                    }
                }
            }
            hca = &hca * &model.a;
        }
        let poly = if new_rows.is_empty() {
            self.eps_poly.clone()
        } else {
            self.eps_poly.stacked(
                &DMatrix::from_rows(&new_rows),
                &DVector::from_column_slice(&new_rhs),
            )
        };
        (poly, origin)
    }

    /// Õ∞(i) (or S) without redundant rows: the screened rows, each kept only if the others do
    /// not imply it (an LP per row). `seed` lists the origins of a neighbouring set's facets,
    /// tried first: they are mostly facets here too, and the other rows then meet small LPs.
    fn set(
        &self,
        ebox: &DVector<f64>,
        k_end: usize,
        blackout: Option<usize>,
        seed: Option<&[RowOrigin]>,
    ) -> MoasSet {
        let (screened, origin) = self.screened(ebox, k_end, blackout);
        let seeded: std::collections::HashSet<RowOrigin> =
            seed.unwrap_or(&[]).iter().copied().collect();
        let (mut order, rest): (Vec<usize>, Vec<usize>) =
            (0..screened.rows()).partition(|&j| seeded.contains(&origin[j]));
        order.extend(rest);
        let keep = if self.minimal {
            screened.irredundant(&order)
        } else {
            (0..screened.rows()).collect()
        };
        let poly = screened.select_indices(&keep);
        let origin: Vec<RowOrigin> = keep.iter().map(|&j| origin[j]).collect();
        let t_star = origin
            .iter()
            .filter_map(|o| {
                if let RowOrigin::Step { k, .. } = o {
                    Some(*k)
                } else {
                    None
                }
            })
            .max()
            .unwrap_or(0);
        let (n, m) = (self.model.n(), self.model.m());
        let g_x = poly.a.columns(0, n).into_owned();
        let g_u = poly.a.columns(n, m).into_owned();
        MoasSet {
            blackout,
            poly,
            origin,
            t_star,
            screened: screened.rows(),
            g_x,
            g_u,
        }
    }
}

/// Per constraint row l, the margin h_l - σ_l(F∞) - max H_l D̄ u (over the bounded outer set
/// Õ_t(0), which contains every Õ∞(i) and S) that condition (*) may spend on the transient.
/// O_ε alone gives ε (h_l - σ_l(F∞)); a row with no steady-state gain (H_l D̄ = 0 up to
/// rounding: the Segway's tilt and voltage) has the whole h_l - σ_l(F∞), and using it screens
/// far more rows. The LP value is padded by its accuracy, and the margin never drops below the
/// ε one, which is always valid.
fn screening_margin(
    model: &LinearModel,
    gain: &DMatrix<f64>,
    outer: &Polytope,
    y_inf: &DVector<f64>,
    eps: f64,
) -> DVector<f64> {
    let (n, m) = (model.n(), model.m());
    let hd = &model.h * (&model.c * gain + &model.d);
    DVector::from_fn(model.q(), |l, _| {
        let fallback = eps * y_inf[l];
        let mut c = DVector::zeros(n + m);
        for j in 0..m {
            c[n + j] = hd[(l, j)];
        }
        match outer.support(&c) {
            LpOutcome::Optimal(v, _) => (y_inf[l] - v - 1e-8 * (1.0 + v.abs())).max(fallback),
            _ => fallback,
        }
    })
}

/// Smallest K such that condition (*) holds for every k >= K and every row (see module docs).
fn tail_index(
    model: &LinearModel,
    ebox: &DVector<f64>,
    margin: &DVector<f64>,
    max_steps: usize,
) -> Result<usize, GovernorError> {
    let mut m_pow = 1usize;
    let mut apow = model.a.clone();
    while apow.norm() > 0.5 {
        apow *= &model.a;
        m_pow += 1;
        if m_pow > max_steps {
            return Err(GovernorError::NotFinitelyDetermined { steps: max_steps });
        }
    }
    let enorm = ebox.norm();
    let hc = &model.h * &model.c;
    // norms[k][l] = ||H_l C A^k||_2, kept for a window of M steps.
    let mut window: std::collections::VecDeque<DVector<f64>> = std::collections::VecDeque::new();
    let mut hca = hc.clone();
    for k in 0..max_steps + m_pow {
        window.push_back(DVector::from_iterator(
            model.q(),
            hca.row_iter().map(|r| r.norm()),
        ));
        hca = &hca * &model.a;
        if window.len() == m_pow {
            let start = k + 1 - m_pow;
            let worst = window
                .iter()
                .fold(DVector::zeros(model.q()), |acc: DVector<f64>, v| acc.sup(v));
            if (0..model.q()).all(|l| worst[l] * enorm <= margin[l]) {
                return Ok(start);
            }
            window.pop_front();
        }
    }
    Err(GovernorError::NotFinitelyDetermined { steps: max_steps })
}

/// max |e_d| over the polytope for e = x - (I-A)^{-1} B u, or `None` if unbounded (or unsettled).
fn error_box(poly: &Polytope, gain: &DMatrix<f64>) -> Result<Option<DVector<f64>>, GovernorError> {
    let (n, m) = (gain.nrows(), gain.ncols());
    let mut out = DVector::zeros(n);
    for d in 0..n {
        for sign in [1.0, -1.0] {
            let mut c = DVector::zeros(n + m);
            c[d] = sign;
            for j in 0..m {
                c[n + j] = -sign * gain[(d, j)];
            }
            match poly.support(&c) {
                // LP accuracy is ~1e-9; a slightly larger box is only more conservative.
                LpOutcome::Optimal(v, _) => {
                    out[d] = f64::max(out[d], v.abs() * (1.0 + 1e-6) + 1e-9)
                }
                // Clarabel reports some unbounded LPs as stalls; both mean "try a larger t".
                LpOutcome::Unbounded | LpOutcome::Failed(_) => return Ok(None),
                LpOutcome::Infeasible => {
                    return Err(GovernorError::Invalid("Õ_t(0) is empty".into()));
                }
            }
        }
    }
    Ok(Some(out))
}

/// The O_ε rows [0, H D̄] z <= (1-ε) (h - σ∞), normalized.
fn epsilon_rows(
    model: &LinearModel,
    gain: &DMatrix<f64>,
    y_inf: &DVector<f64>,
    eps: f64,
) -> Result<Polytope, GovernorError> {
    let (n, m) = (model.n(), model.m());
    let dc = &model.c * gain + &model.d;
    let mut a = DMatrix::zeros(model.q(), n + m);
    a.view_mut((0, n), (model.q(), m))
        .copy_from(&(&model.h * dc));
    Polytope::new(a, y_inf * (1.0 - eps))?.normalized()
}

/// Spectral radius via the complex eigenvalues of A.
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|e| e.norm())
        .fold(0.0, f64::max)
}

/// Supports σ(F_k) along the constraint rows H_l, for k up to a bound, and σ(F∞).
struct Tightening {
    /// cumulative[k][l] = σ(F_k, H_l') = Σ_{j<=k} ||Bw' (A')^j C' H_l'||_1.
    cumulative: Vec<DVector<f64>>,
    sigma_inf: DVector<f64>,
}

impl Tightening {
    fn new(model: &LinearModel, horizon: usize) -> Result<Self, GovernorError> {
        let at = model.a.transpose();
        let q = model.q();
        let bw = &model.bw;
        let term = |dirs: &DMatrix<f64>| -> DVector<f64> {
            DVector::from_iterator(
                q,
                (0..q).map(|l| {
                    (bw.transpose() * dirs.column(l))
                        .iter()
                        .map(|v| v.abs())
                        .sum()
                }),
            )
        };
        // σ(F∞): sum the terms, then bound the rest rigorously. With M such that
        // ||A^M||_F <= 1/2 and j = N + r + sM: ||Bw'(A')^j v||_1 <= sqrt(d) ||Bw||_F 2^-s ||(A')^{N+r} v||_2.
        let mut m_pow = 1usize;
        let mut apow = model.a.clone();
        while apow.norm() > 0.5 {
            apow *= &model.a;
            m_pow += 1;
            if m_pow > 1_000_000 {
                return Err(GovernorError::NotStable {
                    spectral_radius: spectral_radius(&model.a),
                });
            }
        }
        let scale = (bw.ncols() as f64).sqrt() * bw.norm() / (1.0 - 0.5);
        let mut dirs = model.c.transpose() * model.h.transpose(); // column l = C' H_l'
        let mut cumulative = Vec::with_capacity(horizon + 1);
        let mut sum = DVector::zeros(q);
        let mut j = 0usize;
        loop {
            if j > horizon && j.is_multiple_of(m_pow) {
                let mut probe = dirs.clone();
                let mut bound = DVector::zeros(q);
                for _ in 0..m_pow {
                    for l in 0..q {
                        bound[l] += probe.column(l).norm();
                    }
                    probe = &at * probe;
                }
                let bound = bound * scale;
                if bound.amax() <= 1e-13 * (1.0 + sum.amax()) || j > 100 * horizon + 100_000 {
                    sum += bound;
                    break;
                }
            }
            sum += term(&dirs);
            if j <= horizon {
                cumulative.push(sum.clone());
            }
            dirs = &at * dirs;
            j += 1;
        }
        Ok(Self {
            cumulative,
            sigma_inf: sum,
        })
    }

    /// σ(F_k) along every constraint row; past the precomputed horizon, σ(F∞) (safe: larger).
    fn sigma(&self, k: usize) -> DVector<f64> {
        self.cumulative
            .get(k)
            .cloned()
            .unwrap_or_else(|| self.sigma_inf.clone())
    }
}

/// Generates the rows H C̄ Ā^k of prediction step k over z = (x, u).
struct RowGenerator {
    /// hcbar_pows[k] = H C̄ Ā^k, extended on demand.
    pows: std::cell::RefCell<Vec<DMatrix<f64>>>,
    abar: DMatrix<f64>,
}

impl RowGenerator {
    fn new(model: &LinearModel) -> Self {
        let (n, m) = (model.n(), model.m());
        let mut abar = DMatrix::zeros(n + m, n + m);
        abar.view_mut((0, 0), (n, n)).copy_from(&model.a);
        abar.view_mut((0, n), (n, m)).copy_from(&model.b);
        abar.view_mut((n, n), (m, m)).fill_with_identity();
        let mut cbar = DMatrix::zeros(model.p(), n + m);
        cbar.view_mut((0, 0), (model.p(), n)).copy_from(&model.c);
        cbar.view_mut((0, n), (model.p(), m)).copy_from(&model.d);
        Self {
            pows: std::cell::RefCell::new(vec![&model.h * cbar]),
            abar,
        }
    }

    /// Rows of the steps in `ks` with bounds `rhs(k)`, as one polytope.
    fn stack(
        &self,
        ks: std::ops::RangeInclusive<usize>,
        rhs: impl Fn(usize) -> DVector<f64>,
    ) -> Polytope {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for k in ks {
            let rows = self.step(k);
            let bound = rhs(k);
            for l in 0..rows.nrows() {
                a.push(rows.row(l).into_owned());
                b.push(bound[l]);
            }
        }
        Polytope {
            a: DMatrix::from_rows(&a),
            b: DVector::from_column_slice(&b),
        }
    }

    /// H C̄ Ā^k.
    fn step(&self, k: usize) -> DMatrix<f64> {
        let mut pows = self.pows.borrow_mut();
        while pows.len() <= k {
            let next = pows.last().expect("seeded with k = 0") * &self.abar;
            pows.push(next);
        }
        pows[k].clone()
    }
}
