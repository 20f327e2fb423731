//! Problem 4.15 (and the Networked MPC problem of \[59\]) as one Clarabel QP.
//!
//! # Why the sparse form
//!
//! The states stay decision variables (z = x_0, u_0, x_1, ..., u_{N-1}, x_N, θ [, slacks]) and
//! the dynamics are equality rows: (N + 1) n + N m + n_θ variables. Condensing for an interior-point
//! method makes the Hessian and the constraint rows dense (every terminal row then touches all
//! N inputs), while the sparse KKT system is banded and Clarabel's sparse LDL factors it in
//! O(N). The solve times of both forms are measured by `cargo bench -p governor --bench mpc`.
//!
//! # The dense solver in front of Clarabel
//!
//! For [`Terminal::Moas`] tracking, [`TrackingQp::new`] first tries the condensed problem with
//! a warm-started dual active-set method (`dense.rs`): an interior-point method on the condensed
//! form is slow, an active-set method restarted from the previous active set is not (~16
//! iterations of O(rows x N) each; the bench prints both in the same run). Its solution is
//! mapped back to z, every row above is checked at it to 1e-9, and on any failure or
//! violation the same step is solved by Clarabel, so the controller never gets less than before.
//!
//! # What changes per step
//!
//! Only vectors: b on the rows x_0 = x̂ (and θ = θ_r when θ is fixed), and q on the θ columns
//! (the offset cost ||M_x θ - x̄_r||_T). P, A and the cones are set up once; presolve is off so
//! that Clarabel accepts the in-place updates, and there is no warm start (Clarabel has none).

use std::sync::Arc;
use std::time::{Duration, Instant};

use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::{DMatrix, DVector};

use super::dense::{DenseFailure, DenseWork};
use super::template::dense;
use super::{MpcDesign, Terminal};
use crate::GovernorError;

pub use super::layout::Layout;
pub use super::template::{QpData, QpTemplate};

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Solved (possibly to reduced accuracy).
    Optimal,
    /// No feasible point.
    Infeasible,
    /// Numerical trouble or iteration limit.
    Failed,
}

/// A minimizer of the problem.
#[derive(Debug, Clone)]
pub struct QpSolution {
    /// Status.
    pub status: QpStatus,
    /// u(0..N).
    pub u: Vec<DVector<f64>>,
    /// x(0..=N).
    pub x: Vec<DVector<f64>>,
    /// θ.
    pub theta: DVector<f64>,
    /// x̄ = M_x θ.
    pub x_bar: DVector<f64>,
    /// ū = M_u θ.
    pub u_bar: DVector<f64>,
    /// 1/2 z'Pz + q'z at the minimizer.
    pub objective: f64,
    /// Iterations: interior-point (Clarabel) or active-set (the dense path, including the
    /// warm start's equality solves).
    pub iterations: u32,
    /// Largest slack (soft problems; 0 otherwise).
    pub max_slack: f64,
    /// Wall time of the solve (timed here: Clarabel's own figure may include setup).
    pub time: Duration,
    /// The raw decision vector.
    pub z: Vec<f64>,
}

fn base_settings() -> DefaultSettingsBuilder<f64> {
    let mut b = DefaultSettingsBuilder::default();
    b.verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        // The offset cost makes |V| ~ 1e5 while some directions are flat: the default relative
        // gap (1e-8) then leaves errors ~1e-2 in z. Two or three more iterations fix that.
        .tol_gap_abs(1e-9)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-9)
        .max_iter(100);
    b
}

/// The settings of every solve: [`Terminal::Moas`] is factored with a small static
/// regularization and no iterative refinement, the other variants keep the refined settings
/// of [`refined_settings`].
///
/// Why: the KKT error that iterative refinement corrected came from Clarabel's static
/// regularization (1e-8 on a KKT matrix whose P entries reach ~1e6). With 1e-11 the factored
/// matrix is close enough to the true one that refinement has nothing left to do, and skipping
/// it (a residual product and often a second triangular solve per KKT solve) halves the solve
/// time (the bench prints the ratio against [`refined_settings`] in the same run). Measured on
/// the Segway, N = 50, 1,600 closed-loop steps: the plans re-simulated from the true state keep
/// the whole 1e-6 back-off to the real limits, the terminal rows hold to ~1e-10 (the refined
/// solves: ~1e-8), and the tests/mpc.rs cross-check is 1.7e-9 (refined: 6.8e-9). Dynamic
/// regularization stays on and guards against tiny pivots. The badly conditioned x(N) = x̄
/// terminal loses accuracy this way (8e-7 against the dense KKT solve), so it keeps the
/// refined settings, as does the Networked MPC baseline (not measured here).
fn settings(terminal: Terminal) -> DefaultSettings<f64> {
    if terminal != Terminal::Moas {
        return refined_settings(terminal);
    }
    base_settings()
        .static_regularization_constant(1e-11)
        .iterative_refinement_enable(false)
        .build()
        .expect("static Clarabel settings are valid")
}

/// The settings before the tuning of `settings()` (iterative refinement on, Clarabel's default
/// static regularization): what every variant but [`Terminal::Moas`] still uses, and the
/// same-run baseline of the benchmark.
#[doc(hidden)]
pub fn refined_settings(terminal: Terminal) -> DefaultSettings<f64> {
    let ir_tol = if terminal == Terminal::SteadyState {
        1e-13
    } else {
        1e-9
    };
    base_settings()
        // Iterative refinement stays on: without it (at the default static regularization) the
        // solutions lose accuracy (1e-5 against a dense KKT solve with x(N) = x̄), and on the
        // nonlinear Segway the less accurate solves failed often enough to make the robot fall
        // over a perfect channel. Its default tolerances (1e-13) cost ~2x the solve time,
        // though; 1e-9 keeps the tests/mpc.rs cross-check at 1e-8 and the nonlinear runs
        // unchanged, except for the badly conditioned equality terminal, which keeps the
        // defaults.
        .iterative_refinement_reltol(ir_tol)
        .iterative_refinement_abstol(ir_tol)
        .build()
        .expect("static Clarabel settings are valid")
}

/// Counters of the dense active-set path of a [`TrackingQp`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DenseStats {
    /// Solves attempted with the dense active-set method.
    pub solves: u64,
    /// Of those, solves handed to Clarabel (every failure below).
    pub fallbacks: u64,
    /// The dense method found the problem infeasible (Clarabel then decides the status).
    pub infeasible: u64,
    /// The iteration cap was hit.
    pub iteration_cap: u64,
    /// Dependent rows, non-finite numbers or a failed optimality check.
    pub numerical: u64,
    /// The mapped-back solution violated a sparse row by more than 1e-9.
    pub check: u64,
    /// Active-set iterations summed over the accepted dense solves.
    pub iterations: u64,
}

/// Largest violation of a row of the sparse problem accepted from the dense solve.
const CHECK_TOL: f64 = 1e-9;

/// One Clarabel instance of a [`QpTemplate`], updated in place every step, and for
/// [`Terminal::Moas`] tracking the warm-started dense active-set solver it falls back from.
pub struct TrackingQp {
    tpl: Arc<QpTemplate>,
    solver: DefaultSolver<f64>,
    settings: DefaultSettings<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    dense: Option<DenseWork>,
    warm: bool,
    dense_stats: DenseStats,
}

impl std::fmt::Debug for TrackingQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackingQp")
            .field("layout", &self.tpl.layout)
            .finish_non_exhaustive()
    }
}

impl Clone for TrackingQp {
    fn clone(&self) -> Self {
        // Clarabel's solver is not Clone; a fresh setup from the same data solves identically.
        let mut out = Self::with_settings(self.tpl.clone(), self.settings.clone())
            .expect("the template was accepted before");
        out.q.clone_from(&self.q);
        out.b.clone_from(&self.b);
        out.dense.clone_from(&self.dense);
        out.warm = self.warm;
        out.dense_stats = self.dense_stats;
        out
    }
}

impl TrackingQp {
    /// Sets up Clarabel once for `tpl`, and the dense active-set solver when `tpl` has a
    /// condensed form (then tried first every step, Clarabel being the fallback).
    pub fn new(tpl: Arc<QpTemplate>) -> Result<Self, GovernorError> {
        let mut out = Self::clarabel(tpl)?;
        out.dense = out.tpl.dense.as_ref().map(DenseWork::new);
        Ok(out)
    }

    /// Clarabel alone with the settings [`TrackingQp::new`] uses (the benchmark's and the
    /// tests' reference).
    #[doc(hidden)]
    pub fn clarabel(tpl: Arc<QpTemplate>) -> Result<Self, GovernorError> {
        let settings = settings(tpl.layout.terminal);
        Self::with_settings(tpl, settings)
    }

    /// Whether the dense solver starts from the previous active set (on by default).
    #[doc(hidden)]
    pub fn set_warm_start(&mut self, on: bool) {
        self.warm = on;
    }

    /// Counters of the dense path (all zero when it is not in use).
    pub fn dense_stats(&self) -> DenseStats {
        self.dense_stats
    }

    /// Clarabel alone with explicit settings (the benchmark's same-run baseline).
    #[doc(hidden)]
    pub fn with_settings(
        tpl: Arc<QpTemplate>,
        settings: DefaultSettings<f64>,
    ) -> Result<Self, GovernorError> {
        let nz = tpl.layout.vars();
        let mut cones: Vec<SupportedConeT<f64>> = Vec::with_capacity(2);
        if tpl.n_eq > 0 {
            cones.push(ZeroConeT(tpl.n_eq));
        }
        cones.push(NonnegativeConeT(tpl.b0.len() - tpl.n_eq));
        let solver = DefaultSolver::new(&tpl.p, &tpl.q0, &tpl.a, &tpl.b0, &cones, settings.clone())
            .map_err(|e| GovernorError::Solver(e.to_string()))?;
        debug_assert_eq!(tpl.q0.len(), nz);
        Ok(Self {
            q: tpl.q0.clone(),
            b: tpl.b0.clone(),
            tpl,
            solver,
            settings,
            dense: None,
            warm: true,
            dense_stats: DenseStats::default(),
        })
    }

    /// The variant.
    pub fn layout(&self) -> &Layout {
        &self.tpl.layout
    }

    /// The dense problem for initial state `x0` and reference θ_r (cross-checks only).
    pub fn data(
        &mut self,
        x0: &DVector<f64>,
        theta_r: &DVector<f64>,
        x_ref: &DVector<f64>,
    ) -> QpData {
        self.set_vectors(x0, theta_r, x_ref);
        let p = dense(&self.tpl.p);
        let full = &p + p.transpose() - DMatrix::from_diagonal(&p.diagonal());
        QpData {
            p: full,
            q: DVector::from_column_slice(&self.q),
            a: dense(&self.tpl.a),
            b: DVector::from_column_slice(&self.b),
            n_eq: self.tpl.n_eq,
        }
    }

    fn set_vectors(&mut self, x0: &DVector<f64>, theta_r: &DVector<f64>, x_ref: &DVector<f64>) {
        let lay = self.tpl.layout;
        self.b[..lay.n].copy_from_slice(x0.as_slice());
        if lay.theta_fixed {
            let r0 = self.tpl.theta_row;
            self.b[r0..r0 + lay.nth].copy_from_slice(theta_r.as_slice());
        } else {
            let qt = &self.tpl.q_theta * x_ref;
            let th = lay.theta();
            self.q[th..th + lay.nth].copy_from_slice(qt.as_slice());
        }
    }

    /// Solves from `x0` toward the steady state θ_r (x̄_r = M_x θ_r is `x_ref`).
    pub fn solve(
        &mut self,
        x0: &DVector<f64>,
        theta_r: &DVector<f64>,
        x_ref: &DVector<f64>,
        design: &MpcDesign,
    ) -> Result<QpSolution, GovernorError> {
        let lay = self.tpl.layout;
        if x0.len() != lay.n || x0.iter().any(|v| !v.is_finite()) {
            return Err(GovernorError::Dimension {
                what: "MPC initial state".into(),
                expected: format!("{} finite numbers", lay.n),
                found: format!("{x0}"),
            });
        }
        self.set_vectors(x0, theta_r, x_ref);
        let start = Instant::now();
        let tpl = self.tpl.clone();
        if let (Some(dt), Some(mut work)) = (tpl.dense.as_ref(), self.dense.take()) {
            self.dense_stats.solves += 1;
            let failure = match work.solve(dt, x0, x_ref, self.warm) {
                Ok(iterations) => {
                    let mut z = vec![0.0; lay.vars()];
                    dt.expand(work.w.as_slice(), x0.as_slice(), &mut z);
                    if self.violation(&z) <= CHECK_TOL {
                        let objective = self.objective(&z);
                        let time = start.elapsed();
                        self.dense_stats.iterations += u64::from(iterations);
                        self.dense = Some(work);
                        return Ok(solution(
                            &lay,
                            design,
                            QpStatus::Optimal,
                            z,
                            objective,
                            iterations,
                            time,
                        ));
                    }
                    DenseFailure::Check
                }
                Err(f) => f,
            };
            work.forget();
            self.dense = Some(work);
            let st = &mut self.dense_stats;
            st.fallbacks += 1;
            match failure {
                DenseFailure::Infeasible => st.infeasible += 1,
                DenseFailure::IterationCap => st.iteration_cap += 1,
                DenseFailure::Dependent | DenseFailure::Numerical => st.numerical += 1,
                DenseFailure::Check => st.check += 1,
            }
        }
        self.solver
            .update_b(&self.b)
            .and_then(|_| self.solver.update_q(&self.q))
            .map_err(|e| GovernorError::Solver(e.to_string()))?;
        self.solver.solve();
        let time = start.elapsed();
        let sol = &self.solver.solution;
        let status = match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => QpStatus::Optimal,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpStatus::Infeasible
            }
            _ => QpStatus::Failed,
        };
        Ok(solution(
            &lay,
            design,
            status,
            sol.x.clone(),
            sol.obj_val,
            sol.iterations,
            time,
        ))
    }

    /// Largest violation of the sparse rows at `z` (equalities in absolute value).
    fn violation(&self, z: &[f64]) -> f64 {
        // f64::max skips NaN: a non-finite z must not pass as feasible.
        if z.iter().any(|v| !v.is_finite()) {
            return f64::INFINITY;
        }
        let a = &self.tpl.a;
        let mut r: Vec<f64> = self.b.iter().map(|v| -v).collect();
        for (j, zj) in z.iter().enumerate() {
            for idx in a.colptr[j]..a.colptr[j + 1] {
                r[a.rowval[idx]] += a.nzval[idx] * zj;
            }
        }
        let n_eq = self.tpl.n_eq;
        let eq = r[..n_eq].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let ineq = r[n_eq..].iter().fold(eq, |m, v| m.max(*v));
        if ineq.is_finite() {
            ineq
        } else {
            f64::INFINITY
        }
    }

    /// 1/2 z'Pz + q'z (what Clarabel reports as its objective).
    fn objective(&self, z: &[f64]) -> f64 {
        let p = &self.tpl.p;
        let mut quad = 0.0;
        for (j, zj) in z.iter().enumerate() {
            for idx in p.colptr[j]..p.colptr[j + 1] {
                let i = p.rowval[idx];
                let v = p.nzval[idx] * z[i] * zj;
                quad += if i == j { v } else { 2.0 * v };
            }
        }
        0.5 * quad + self.q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
    }
}

/// The solution record of a raw decision vector `z` in the layout `lay`.
fn solution(
    lay: &Layout,
    design: &MpcDesign,
    status: QpStatus,
    z: Vec<f64>,
    objective: f64,
    iterations: u32,
    time: Duration,
) -> QpSolution {
    let vec_at = |c: usize, d: usize| DVector::from_column_slice(&z[c..c + d]);
    let theta = vec_at(lay.theta(), lay.nth);
    let max_slack = if lay.soft {
        z[lay.slack()..].iter().copied().fold(0.0, f64::max)
    } else {
        0.0
    };
    QpSolution {
        status,
        u: (0..lay.horizon).map(|k| vec_at(lay.u(k), lay.m)).collect(),
        x: (0..=lay.horizon).map(|k| vec_at(lay.x(k), lay.n)).collect(),
        x_bar: &design.m_x * &theta,
        u_bar: &design.m_u * &theta,
        theta,
        objective,
        iterations,
        max_slack,
        time,
        z,
    }
}
