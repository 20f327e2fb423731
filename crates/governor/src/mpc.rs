//! MPC for Tracking over lossy links (thesis ch. 4) and the Networked MPC baseline \[59\] (sec. 3.8).
//!
//! * [`MpcDesign`]: the offline part shared by every run of a plant: Q, R, the Riccati P and the
//!   terminal gain K of Assumption 4.1 (thesis sign: u = K x, A + B K Schur), the steady-state
//!   parametrization (x̄, ū) = M θ of eq. 4.8 and the terminal set for tracking (eq. 4.10-4.13).
//! * [`qp::TrackingQp`]: problem 4.15 for Clarabel, set up once and updated in place; with Õ∞,
//!   solved first by a warm-started dense active-set method (`dense.rs`), Clarabel the fallback.
//! * [`MpcTracking`]: the remote controller of sec. 4.3 (estimator 4.16-4.18, law 4.19).
//! * [`NetworkedMpc`]: the baseline with fictitious delay τ, merged sequences and soft constraints.
//!
//! The plant-side halves (mismatch detection 4.20-4.22 and the sequence buffer of \[59\]) live in
//! `actuator::mpc`, which must not depend on a solver.

mod dense;
mod layout;
mod networked;
pub mod qp;
pub mod robust;
mod template;
mod tracking;

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use nalgebra::{DMatrix, DVector};
use plant::LinearModel;

use crate::GovernorError;
use crate::moas::{Moas, MoasOptions};

pub use dense::DenseFailure;
pub use networked::{NetworkedMpc, NetworkedOptions};
pub use qp::{DenseStats, QpData, QpSolution, QpStatus, QpTemplate, TrackingQp};
pub use tracking::{MpcStats, MpcTracking};

/// Terminal condition of problem 4.15.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Terminal {
    /// (x(N), x̄, ū) in Õ∞ for tracking (the largest admissible invariant set, eq. 4.13).
    Moas,
    /// x(N) = x̄ with (x̄, ū) in (1 - ε) Z (the singleton terminal set of sec. 4.6).
    SteadyState,
    /// No terminal constraint (the Networked MPC baseline).
    None,
}

impl std::str::FromStr for Terminal {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "moas" => Ok(Self::Moas),
            "steady-state" => Ok(Self::SteadyState),
            other => Err(format!(
                "unknown terminal condition `{other}`: expected moas or steady-state"
            )),
        }
    }
}

impl Terminal {
    /// The name used on the command line and in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Terminal::Moas => "moas",
            Terminal::SteadyState => "steady-state",
            Terminal::None => "none",
        }
    }
}

impl std::fmt::Display for Terminal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for Terminal {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Terminal {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Tuning of [`MpcDesign`].
#[derive(Debug, Clone)]
pub struct MpcOptions {
    /// Prediction horizon N >= 1.
    pub horizon: usize,
    /// Terminal condition.
    pub terminal: Terminal,
    /// State weight Q (n x n, positive definite); `None` = identity.
    pub q: Option<DMatrix<f64>>,
    /// Input weight R (m x m, positive definite); `None` = identity.
    pub r: Option<DMatrix<f64>>,
    /// Offset weight T = `offset_weight` * P (sec. 4.6 uses T = 10 P).
    pub offset_weight: f64,
    /// Steady-state margin ε in (0, 1) of O_ε (eq. 4.13).
    pub epsilon: f64,
    /// A solve slower than this is not sent (it becomes a lost packet); `None` = never late.
    pub deadline: Option<Duration>,
    /// Relative tightening of every bound h used in the design, in [0, 1): robustness margin for
    /// a plant that is not the linear model (the guarantees are for the model only).
    pub margin: f64,
}

impl Default for MpcOptions {
    fn default() -> Self {
        Self {
            horizon: 50,
            terminal: Terminal::Moas,
            q: None,
            r: None,
            offset_weight: 10.0,
            epsilon: 0.01,
            deadline: None,
            margin: 0.0,
        }
    }
}

impl MpcOptions {
    /// The weights of thesis sec. 4.6-4.7 for the Segway: Q = diag(10, 1000, 1, 1), R = 1.
    pub fn segway() -> Self {
        Self {
            q: Some(DMatrix::from_diagonal(&DVector::from_row_slice(&[
                10.0, 1000.0, 1.0, 1.0,
            ]))),
            r: Some(DMatrix::identity(1, 1)),
            ..Self::default()
        }
    }
}

/// The tracking terminal set in (x, v) coordinates, v = ū - K x̄ (what the actuator's wrap holds).
#[derive(Debug, Clone)]
pub struct TerminalRows {
    /// Columns acting on x(N).
    pub g_x: DMatrix<f64>,
    /// Columns acting on v.
    pub g_v: DMatrix<f64>,
    /// Right-hand side.
    pub b: DVector<f64>,
}

/// The offline design of an MPC for Tracking (shared, read-only, by every controller instance).
#[derive(Debug, Clone)]
pub struct MpcDesign {
    /// The plant model (open loop) with h backed off by [`BACKOFF`]: an interior-point solution
    /// lies on its constraints to ~1e-8 only, and the margin keeps that off the real limits.
    pub model: LinearModel,
    /// Horizon N.
    pub horizon: usize,
    /// Terminal condition.
    pub terminal: Terminal,
    /// State weight Q.
    pub q: DMatrix<f64>,
    /// Input weight R.
    pub r: DMatrix<f64>,
    /// Riccati solution P = (A+BK)' P (A+BK) + Q + K' R K (Assumption 4.1 item 3).
    pub p: DMatrix<f64>,
    /// Terminal gain in the thesis sign (u = ū + K (x - x̄), A + B K Schur).
    pub k: DMatrix<f64>,
    /// Offset weight T (n x n) on x̄ - x̄_r.
    pub t_off: DMatrix<f64>,
    /// x̄ = M_x θ (n x n_θ): a basis of the steady states (eq. 4.8).
    pub m_x: DMatrix<f64>,
    /// ū = M_u θ (m x n_θ).
    pub m_u: DMatrix<f64>,
    /// θ_r = `ref_map` r: the steady state whose tracked output is closest to r (least squares).
    pub ref_map: DMatrix<f64>,
    /// Terminal rows for [`Terminal::Moas`].
    pub terminal_rows: Option<TerminalRows>,
    /// ε of O_ε.
    pub epsilon: f64,
    /// Deadline of one solve.
    pub deadline: Option<Duration>,
    /// QP data per variant (tracking, Networked MPC hard, soft, tracking soft), built on first
    /// use.
    templates: [OnceLock<Arc<QpTemplate>>; 4],
}

/// The QP variants a design can set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Problem 4.15 with the design's terminal condition.
    Tracking,
    /// The Networked MPC problem: θ fixed to the set-point, no terminal constraint.
    NetworkedHard,
    /// The same with soft stage constraints.
    NetworkedSoft,
    /// Problem 4.15 with soft stage constraints and the hard terminal condition: the recovery
    /// problem of [`MpcTracking`] when the plant is not the model.
    TrackingSoft,
}

/// Relative back-off of every constraint bound h (1e-6 |h|, at least 1e-6).
pub const BACKOFF: f64 = 1e-6;

fn invalid(msg: impl Into<String>) -> GovernorError {
    GovernorError::Invalid(msg.into())
}

fn check_weight(name: &str, w: &DMatrix<f64>, dim: usize) -> Result<(), GovernorError> {
    if w.shape() != (dim, dim) {
        return Err(GovernorError::Dimension {
            what: format!("MPC weight {name}"),
            expected: format!("{dim}x{dim}"),
            found: format!("{}x{}", w.nrows(), w.ncols()),
        });
    }
    if w.iter().any(|v| !v.is_finite()) || (w - w.transpose()).amax() > 1e-9 * w.amax().max(1.0) {
        return Err(invalid(format!(
            "MPC weight {name} must be finite and symmetric"
        )));
    }
    let min = w.clone().symmetric_eigen().eigenvalues.min();
    if min <= 0.0 {
        return Err(invalid(format!(
            "MPC weight {name} must be positive definite (smallest eigenvalue {min:e})"
        )));
    }
    Ok(())
}

/// An orthonormal basis of the null space of `m` (columns), from its SVD.
fn null_space(m: &DMatrix<f64>) -> DMatrix<f64> {
    let cols = m.ncols();
    // Pad to a square matrix so that the SVD returns a full V.
    let mut sq = DMatrix::zeros(cols.max(m.nrows()), cols);
    sq.view_mut((0, 0), m.shape()).copy_from(m);
    let svd = sq.svd(false, true);
    let Some(vt) = svd.v_t else {
        return DMatrix::zeros(cols, 0);
    };
    let smax = svd.singular_values.max().max(1.0);
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&i| svd.singular_values[i] <= 1e-10 * smax)
        .collect();
    let mut out = DMatrix::zeros(cols, keep.len());
    for (j, &i) in keep.iter().enumerate() {
        out.set_column(j, &vt.row(i).transpose());
    }
    out
}

impl MpcDesign {
    /// Designs the controller for `model` (open loop; it may be unstable).
    ///
    /// Errors: a horizon of 0, bad weights, a non-stabilizable (A, B) (the Riccati equation has
    /// no stabilizing solution), no steady state, or a terminal set that cannot be built.
    pub fn new(model: &LinearModel, opts: &MpcOptions) -> Result<Arc<Self>, GovernorError> {
        Self::with_terminal(model, opts, None)
    }

    /// The same, with the tracking terminal set of [`Terminal::Moas`] given (a disk cache's
    /// copy of an earlier build of this design) instead of built; `None` builds it. Rows of
    /// the wrong shape or not finite are refused with [`GovernorError::Invalid`].
    pub fn with_terminal(
        model: &LinearModel,
        opts: &MpcOptions,
        terminal: Option<TerminalRows>,
    ) -> Result<Arc<Self>, GovernorError> {
        model.validate()?;
        if opts.horizon == 0 {
            return Err(invalid(
                "MPC horizon N = 0: the prediction horizon must be at least 1 step",
            ));
        }
        if opts.horizon > 10_000 {
            return Err(invalid(format!(
                "MPC horizon N = {} is unreasonably long (at most 10000)",
                opts.horizon
            )));
        }
        if !(opts.epsilon > 0.0 && opts.epsilon < 1.0) {
            return Err(invalid(format!(
                "epsilon = {} must lie in (0, 1)",
                opts.epsilon
            )));
        }
        if !(opts.offset_weight.is_finite() && opts.offset_weight > 0.0) {
            return Err(invalid(format!(
                "offset weight {} must be a positive finite number (T = weight * P must be positive definite)",
                opts.offset_weight
            )));
        }
        if !(opts.margin.is_finite() && (0.0..1.0).contains(&opts.margin)) {
            return Err(invalid(format!(
                "constraint margin {} must lie in [0, 1)",
                opts.margin
            )));
        }
        let (n, m) = (model.n(), model.m());
        let q = opts.q.clone().unwrap_or_else(|| DMatrix::identity(n, n));
        let r = opts.r.clone().unwrap_or_else(|| DMatrix::identity(m, m));
        check_weight("Q", &q, n)?;
        check_weight("R", &r, m)?;
        let (k_lqr, p) = plant::lqr::dare(&model.a, &model.b, &q, &r).map_err(|e| {
            GovernorError::NotStabilizable {
                model: model.name.clone(),
                reason: e.to_string(),
            }
        })?;
        let k = -k_lqr;
        let ak = &model.a + &model.b * &k;
        let rho = crate::moas::spectral_radius(&ak);
        if !rho.is_finite() || rho >= 1.0 - 1e-9 {
            return Err(GovernorError::NotStabilizable {
                model: model.name.clone(),
                reason: format!("A + B K has spectral radius {rho:.6} >= 1"),
            });
        }
        // Steady states: [A - I, B] (x̄; ū) = 0 (eq. 4.8), parametrized so that θ is free.
        let mut ss = DMatrix::zeros(n, n + m);
        ss.view_mut((0, 0), (n, n))
            .copy_from(&(&model.a - DMatrix::identity(n, n)));
        ss.view_mut((0, n), (n, m)).copy_from(&model.b);
        let basis = null_space(&ss);
        if basis.ncols() == 0 {
            return Err(invalid(format!(
                "model `{}` has no steady state besides the origin: nothing to track",
                model.name
            )));
        }
        let m_x = basis.rows(0, n).into_owned();
        let m_u = basis.rows(n, m).into_owned();
        let gain = &model.c_out * &m_x;
        let ref_map = gain
            .pseudo_inverse(1e-10)
            .map_err(|e| invalid(e.to_string()))?;
        let t_off = &p * opts.offset_weight;
        let mut model = model.clone();
        model.h_rhs = model
            .h_rhs
            .map(|h| h * (1.0 - opts.margin) - BACKOFF * h.abs().max(1.0));
        let model = &model;
        let terminal_rows = match (opts.terminal, terminal) {
            (Terminal::Moas, Some(rows)) => {
                let r = rows.b.len();
                if rows.g_x.shape() != (r, n)
                    || rows.g_v.shape() != (r, m)
                    || r == 0
                    || rows
                        .g_x
                        .iter()
                        .chain(&rows.g_v)
                        .chain(&rows.b)
                        .any(|v| !v.is_finite())
                {
                    return Err(invalid(format!(
                        "given terminal rows do not fit the design (n = {n}, m = {m})"
                    )));
                }
                Some(rows)
            }
            (Terminal::Moas, None) => Some(tracking_moas(model, &k, opts.epsilon)?),
            (Terminal::SteadyState | Terminal::None, _) => None,
        };
        Ok(Arc::new(Self {
            model: model.clone(),
            horizon: opts.horizon,
            terminal: opts.terminal,
            q,
            r,
            p,
            k,
            t_off,
            m_x,
            m_u,
            ref_map,
            terminal_rows,
            epsilon: opts.epsilon,
            deadline: opts.deadline,
            templates: Default::default(),
        }))
    }

    /// The QP data of a variant, shared by every controller of this design.
    pub fn template(&self, which: Variant) -> Result<Arc<QpTemplate>, GovernorError> {
        let (slot, terminal, fixed, soft) = match which {
            Variant::Tracking => (0, self.terminal, false, false),
            Variant::NetworkedHard => (1, Terminal::None, true, false),
            Variant::NetworkedSoft => (2, Terminal::None, true, true),
            Variant::TrackingSoft => (3, self.terminal, false, true),
        };
        if let Some(t) = self.templates[slot].get() {
            return Ok(t.clone());
        }
        let t = Arc::new(QpTemplate::new(self, terminal, fixed, soft)?);
        // A concurrent builder may have won the race; both built the same data.
        Ok(self.templates[slot].get_or_init(|| t).clone())
    }

    /// A fresh Clarabel instance of a variant.
    pub fn qp(&self, which: Variant) -> Result<TrackingQp, GovernorError> {
        TrackingQp::new(self.template(which)?)
    }

    /// State dimension n.
    pub fn n(&self) -> usize {
        self.model.n()
    }
    /// Input dimension m.
    pub fn m(&self) -> usize {
        self.model.m()
    }
    /// Dimension of the steady-state parameter θ.
    pub fn n_theta(&self) -> usize {
        self.m_x.ncols()
    }
    /// θ_r for a reference r (tracked-output units), or `None` on a dimension mismatch.
    pub fn theta_for(&self, r: &[f64]) -> Option<DVector<f64>> {
        (r.len() == self.ref_map.ncols() && r.iter().all(|v| v.is_finite()))
            .then(|| &self.ref_map * DVector::from_column_slice(r))
    }
    /// The wrap v = ū - K x̄ of a steady state (the last entry of U_t, eq. 4.19).
    pub fn wrap(&self, x_bar: &DVector<f64>, u_bar: &DVector<f64>) -> DVector<f64> {
        u_bar - &self.k * x_bar
    }
    /// The gain K as rows (what the plant-side actuator is configured with).
    pub fn gain_rows(&self) -> Vec<Vec<f64>> {
        (0..self.m())
            .map(|i| self.k.row(i).iter().copied().collect())
            .collect()
    }
}

/// Õ∞ for tracking: the MOAS of the closed loop x+ = (A + B K) x + B v with the constant v =
/// ū - K x̄ (so that y = (C + D K) x + D v). Its steady state for v is exactly x̄, and the O_ε
/// rows of [`Moas`] then say (x̄, ū) ∈ (1 - ε) Z: the set of eq. 4.13 in (x, v) coordinates.
fn tracking_moas(
    model: &LinearModel,
    k: &DMatrix<f64>,
    epsilon: f64,
) -> Result<TerminalRows, GovernorError> {
    let n = model.n();
    let closed = LinearModel {
        name: format!("{} under u = Kx + v", model.name),
        a: &model.a + &model.b * k,
        b: model.b.clone(),
        c: &model.c + &model.d * k,
        d: model.d.clone(),
        h: model.h.clone(),
        h_rhs: model.h_rhs.clone(),
        bw: DMatrix::zeros(n, 1),
        period: model.period,
        c_out: model.c_out.clone(),
        output_names: model.output_names.clone(),
        state_names: model.state_names.clone(),
    };
    let moas = Moas::build(
        &closed,
        &MoasOptions {
            epsilon,
            exact_blackouts: 0,
            ..MoasOptions::default()
        },
    )?;
    // The screened set keeps rows that others imply; an LP per row, once per design, removes
    // them so that every solve of the horizon carries only the facets.
    let poly = moas.set(0).poly.remove_redundant()?;
    Ok(TerminalRows {
        g_x: poly.a.columns(0, n).into_owned(),
        g_v: poly.a.columns(n, model.m()).into_owned(),
        b: poly.b,
    })
}

/// The steady-state parameter θ (and x̄_r = M_x θ) of the last reference seen: references
/// rarely change between steps, and the least-squares solve behind them is not free.
#[derive(Debug, Clone, Default)]
pub(crate) struct ThetaCache(Option<(Vec<f64>, DVector<f64>, DVector<f64>)>);

impl ThetaCache {
    /// (θ, x̄_r) for reference `r`, or `None` when `r` has no steady state.
    pub(crate) fn get(
        &mut self,
        design: &MpcDesign,
        r: &[f64],
    ) -> Option<(DVector<f64>, DVector<f64>)> {
        if let Some((raw, th, xr)) = &self.0
            && raw.as_slice() == r
        {
            return Some((th.clone(), xr.clone()));
        }
        let th = design.theta_for(r)?;
        let xr = &design.m_x * &th;
        self.0 = Some((r.to_vec(), th.clone(), xr.clone()));
        Some((th, xr))
    }
}
