//! Problem 4.15 with the Õ∞ terminal set, condensed and solved by a dual active-set method.
//!
//! # Why
//!
//! The sparse interior-point solve (qp.rs) needs ~18 iterations from scratch every step, and
//! Clarabel cannot be warm started. An active-set method can: from one step to the next the
//! active rows barely change (they move one stage earlier), so the previous set, shifted, is
//! close to the new one. Goldfarb–Idnani (the dual method of quadprog) needs no feasible start
//! point, only a dual feasible one, which the previous active set gives after dropping rows
//! with negative multipliers.
//!
//! # Formulation
//!
//! The decision vector is w = (c_0, ..., c_{N-1}, θ) with the pre-stabilized prediction
//! u_k = K x_k + c_k, x_{k+1} = A x_k + B u_k (K the design's terminal gain, A + B K Schur):
//! plain condensing of the unstable Segway would make the terminal rows grow with the unstable
//! mode over the horizon. The sparse vector is the affine image z = E w + F x̂, so the cost,
//! every inequality row and the mapped-back solution are exactly those of the sparse problem,
//! and the equality rows hold by construction. Everything but x̂ and x̄_r is built once here.

use nalgebra::{DMatrix, DVector};

use super::MpcDesign;
use super::layout::{Layout, stage_row_posed};
use crate::GovernorError;

/// A row is violated when it exceeds its bound by more than this (units of the sparse row; the
/// post-solve check allows 1e-9 and the design backs every limit off by 1e-6).
const TOL_ADD: f64 = 1e-10;
/// A row whose normal lies, relative to its length, this close to the span of the active rows
/// (in the metric of the Hessian) counts as linearly dependent on them.
const DEP_TOL: f64 = 1e-10;
/// Active-set iterations per solve before giving up (the fallback then solves).
const MAX_ITER: u32 = 400;
/// Relative stationarity residual accepted at the end.
const KKT_TOL: f64 = 1e-8;

/// Why a dense solve gave up (the caller then falls back to Clarabel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DenseFailure {
    /// The dual problem is unbounded: no feasible point (Clarabel confirms).
    Infeasible,
    /// `MAX_ITER` iterations reached.
    IterationCap,
    /// A row to add was numerically dependent on the active set although its step was not.
    Dependent,
    /// Non-finite numbers, a negative multiplier or a stationarity residual at the end.
    Numerical,
    /// The mapped-back solution violates a row of the sparse problem by more than 1e-9.
    Check,
}

/// The condensed problem min 1/2 w'Hw + g'w s.t. C w <= d, built once per design.
#[derive(Debug, Clone)]
pub(super) struct DenseTemplate {
    lay: Layout,
    /// Number of condensed variables N m + n_θ.
    nv: usize,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    k: DMatrix<f64>,
    h: DMatrix<f64>,
    /// L^{-T} for H = L L': the initial factor J of Goldfarb–Idnani.
    j0: DMatrix<f64>,
    /// g = gx x̂ + gr x̄_r.
    gx: DMatrix<f64>,
    gr: DMatrix<f64>,
    /// The unconstrained minimizer -H^{-1} g = ux x̂ + ur x̄_r.
    ux: DMatrix<f64>,
    ur: DMatrix<f64>,
    /// C' (one column per inequality row of the sparse problem, in its order).
    ct: DMatrix<f64>,
    /// d = d0 - dx x̂.
    d0: DVector<f64>,
    dx: DMatrix<f64>,
    /// |C_i| (row norms), to pick the most violated row in scale-free terms.
    norm: Vec<f64>,
    /// Row i of this step is row shift[i] one step later (stage k -> k-1): the warm start.
    shift: Vec<Option<usize>>,
}

impl DenseTemplate {
    /// Condenses the sparse data: `p` the full symmetric P, `a` the constraint matrix with its
    /// first `n_eq` rows the equalities x_0 = x̂ and the dynamics, `b0` the right-hand side
    /// (its inequality part does not depend on the step for this variant), `q_theta` the map
    /// x̄_r -> q on the θ columns.
    pub(super) fn new(
        design: &MpcDesign,
        lay: Layout,
        p: &DMatrix<f64>,
        a: &DMatrix<f64>,
        b0: &[f64],
        n_eq: usize,
        q_theta: &DMatrix<f64>,
    ) -> Result<Self, GovernorError> {
        let (n, m, nth, nh) = (lay.n, lay.m, lay.nth, lay.horizon);
        let nv = nh * m + nth;
        let nz = lay.vars();
        let model = &design.model;
        let mut tpl = Self {
            lay,
            nv,
            a: model.a.clone(),
            b: model.b.clone(),
            k: design.k.clone(),
            h: DMatrix::zeros(0, 0),
            j0: DMatrix::zeros(0, 0),
            gx: DMatrix::zeros(0, 0),
            gr: DMatrix::zeros(0, 0),
            ux: DMatrix::zeros(0, 0),
            ur: DMatrix::zeros(0, 0),
            ct: DMatrix::zeros(0, 0),
            d0: DVector::zeros(0),
            dx: DMatrix::zeros(0, 0),
            norm: Vec::new(),
            shift: Vec::new(),
        };
        let mut e = DMatrix::zeros(nz, nv);
        let mut f = DMatrix::zeros(nz, n);
        let mut z = vec![0.0; nz];
        for j in 0..nv {
            let mut w = vec![0.0; nv];
            w[j] = 1.0;
            tpl.expand(&w, &vec![0.0; n], &mut z);
            e.set_column(j, &DVector::from_column_slice(&z));
        }
        for i in 0..n {
            let mut x0 = vec![0.0; n];
            x0[i] = 1.0;
            tpl.expand(&vec![0.0; nv], &x0, &mut z);
            f.set_column(i, &DVector::from_column_slice(&z));
        }
        let pe = p * &e;
        let mut h = e.transpose() * &pe;
        h = (&h + h.transpose()) * 0.5;
        let gx = pe.transpose() * &f;
        let e_theta = e.rows(lay.theta(), nth);
        let gr = e_theta.transpose() * q_theta;
        let chol = h.clone().cholesky().ok_or_else(|| {
            GovernorError::Invalid(
                "the condensed MPC Hessian in (u, θ) is not positive definite: R must be positive definite and the offset weight T must make M_x' T M_x positive definite".into(),
            )
        })?;
        let l = chol.l();
        let linv = l
            .solve_lower_triangular(&DMatrix::identity(nv, nv))
            .ok_or_else(|| GovernorError::Internal("singular Cholesky factor".into()))?;
        tpl.j0 = linv.transpose();
        tpl.ux = -chol.solve(&gx);
        tpl.ur = -chol.solve(&gr);
        tpl.h = h;
        tpl.gx = gx;
        tpl.gr = gr;
        let ain = a.rows(n_eq, a.nrows() - n_eq);
        let c = ain * &e;
        tpl.dx = ain * &f;
        tpl.d0 = DVector::from_column_slice(&b0[n_eq..]);
        tpl.norm = (0..c.nrows()).map(|i| c.row(i).norm()).collect();
        tpl.ct = c.transpose();

        // Stage rows in the template's order (k = 0 rows on x(0) alone are not there), then
        // the terminal rows.
        let hd = &model.h * &model.d;
        let nq = lay.q;
        let mut stage: Vec<Vec<Option<usize>>> = vec![vec![None; nq]; nh];
        let mut idx = 0;
        for (k, row) in stage.iter_mut().enumerate() {
            for (l, slot) in row.iter_mut().enumerate() {
                if !stage_row_posed(k, &hd, l) {
                    continue;
                }
                *slot = Some(idx);
                idx += 1;
            }
        }
        let rows = c.nrows();
        let mut shift = vec![None; rows];
        for k in 1..nh {
            for (now, earlier) in stage[k].iter().zip(&stage[k - 1]) {
                if let Some(i) = *now {
                    shift[i] = *earlier;
                }
            }
        }
        for (i, s) in shift.iter_mut().enumerate().skip(idx) {
            *s = Some(i);
        }
        tpl.shift = shift;
        if tpl
            .ct
            .iter()
            .chain(tpl.j0.iter())
            .chain(tpl.dx.iter())
            .any(|v| !v.is_finite())
        {
            return Err(GovernorError::Invalid(
                "the condensed MPC data are not finite".into(),
            ));
        }
        Ok(tpl)
    }

    /// Number of inequality rows.
    fn rows(&self) -> usize {
        self.d0.len()
    }

    /// z = E w + F x̂ by simulation, in the layout of the sparse problem.
    pub(super) fn expand(&self, w: &[f64], x0: &[f64], z: &mut [f64]) {
        let lay = &self.lay;
        let (n, m) = (lay.n, lay.m);
        let mut x = x0.to_vec();
        let mut next = vec![0.0; n];
        for k in 0..lay.horizon {
            let (cx, cu) = (lay.x(k), lay.u(k));
            z[cx..cx + n].copy_from_slice(&x);
            for i in 0..m {
                let u = w[k * m + i]
                    + x.iter()
                        .enumerate()
                        .map(|(j, xj)| self.k[(i, j)] * xj)
                        .sum::<f64>();
                z[cu + i] = u;
            }
            for (i, v) in next.iter_mut().enumerate() {
                let mut s: f64 = x
                    .iter()
                    .enumerate()
                    .map(|(j, xj)| self.a[(i, j)] * xj)
                    .sum();
                for j in 0..m {
                    s += self.b[(i, j)] * z[cu + j];
                }
                *v = s;
            }
            std::mem::swap(&mut x, &mut next);
        }
        let cx = lay.x(lay.horizon);
        z[cx..cx + n].copy_from_slice(&x);
        let th = lay.theta();
        z[th..th + lay.nth].copy_from_slice(&w[lay.horizon * m..]);
    }
}

/// The per-controller state of the dual active-set method.
#[derive(Debug, Clone)]
pub(super) struct DenseWork {
    /// J = L^{-T} Q (Goldfarb–Idnani): its first |A| columns span the active normals.
    j: DMatrix<f64>,
    /// Upper triangular R with Q' L^{-1} N_A = [R; 0].
    r: DMatrix<f64>,
    r_norm: f64,
    active: Vec<usize>,
    is_active: Vec<bool>,
    /// Multipliers of the active rows (>= 0).
    mult: Vec<f64>,
    /// The active set of the last accepted solve, for the warm start.
    prev: Vec<usize>,
    /// The solution w.
    pub(super) w: DVector<f64>,
    w_unc: DVector<f64>,
    g: DVector<f64>,
    d: DVector<f64>,
    s: DVector<f64>,
    dd: DVector<f64>,
    dir: DVector<f64>,
    rdir: Vec<f64>,
    scratch: Vec<usize>,
}

fn rotate_cols(j: &mut DMatrix<f64>, p: usize, q: usize, c: f64, s: f64) {
    let n = j.nrows();
    let (lo, hi) = j.as_mut_slice().split_at_mut(q * n);
    let cp = &mut lo[p * n..p * n + n];
    let cq = &mut hi[..n];
    for (x, y) in cp.iter_mut().zip(cq.iter_mut()) {
        let (a, b) = (*x, *y);
        *x = c * a + s * b;
        *y = -s * a + c * b;
    }
}

impl DenseWork {
    pub(super) fn new(tpl: &DenseTemplate) -> Self {
        let nv = tpl.nv;
        let rows = tpl.rows();
        Self {
            j: tpl.j0.clone(),
            r: DMatrix::zeros(nv, nv),
            r_norm: 1.0,
            active: Vec::with_capacity(nv),
            is_active: vec![false; rows],
            mult: Vec::with_capacity(nv),
            prev: Vec::new(),
            w: DVector::zeros(nv),
            w_unc: DVector::zeros(nv),
            g: DVector::zeros(nv),
            d: DVector::zeros(rows),
            s: DVector::zeros(rows),
            dd: DVector::zeros(nv),
            dir: DVector::zeros(nv),
            rdir: Vec::with_capacity(nv),
            scratch: Vec::new(),
        }
    }

    /// Forgets the warm start.
    pub(super) fn forget(&mut self) {
        self.prev.clear();
    }

    fn reset(&mut self, tpl: &DenseTemplate) {
        self.j.copy_from(&tpl.j0);
        self.r.fill(0.0);
        self.r_norm = 1.0;
        for &i in &self.active {
            self.is_active[i] = false;
        }
        self.active.clear();
        self.mult.clear();
    }

    /// dd = J' n_p with n_p = -C_p (the normal of the row in the >= form).
    fn load_normal(&mut self, tpl: &DenseTemplate, p: usize) {
        self.dd.gemv_tr(-1.0, &self.j, &tpl.ct.column(p), 0.0);
    }

    /// Appends the row whose dd is loaded to the factorization; false if it is dependent.
    fn add(&mut self, nv: usize) -> bool {
        let iq = self.active.len();
        for jj in (iq + 1..nv).rev() {
            let (a, b) = (self.dd[jj - 1], self.dd[jj]);
            if b == 0.0 {
                continue;
            }
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            self.dd[jj - 1] = h;
            self.dd[jj] = 0.0;
            rotate_cols(&mut self.j, jj - 1, jj, c, s);
        }
        let diag = self.dd[iq].abs();
        // NaN counts as dependent.
        if diag.is_nan() || diag <= f64::EPSILON * self.r_norm {
            return false;
        }
        for i in 0..=iq {
            self.r[(i, iq)] = self.dd[i];
        }
        self.r_norm = self.r_norm.max(diag);
        true
    }

    /// Removes the active row at position `l` and restores the triangular R.
    fn delete(&mut self, l: usize) {
        let iq = self.active.len();
        let row = self.active.remove(l);
        self.is_active[row] = false;
        self.mult.remove(l);
        for col in l..iq - 1 {
            for i in 0..=col + 1 {
                self.r[(i, col)] = self.r[(i, col + 1)];
            }
        }
        for i in 0..iq {
            self.r[(i, iq - 1)] = 0.0;
        }
        for jj in l..iq - 1 {
            let (a, b) = (self.r[(jj, jj)], self.r[(jj + 1, jj)]);
            if b == 0.0 {
                continue;
            }
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            for col in jj..iq - 1 {
                let (x, y) = (self.r[(jj, col)], self.r[(jj + 1, col)]);
                self.r[(jj, col)] = c * x + s * y;
                self.r[(jj + 1, col)] = -s * x + c * y;
            }
            self.r[(jj + 1, jj)] = 0.0;
            rotate_cols(&mut self.j, jj, jj + 1, c, s);
        }
    }

    /// The minimizer with the active rows as equalities: w = w_unc + J_1 y, R' y = -(d_A +
    /// N_A' w_unc), and its multipliers R^{-1} y (into `rdir`).
    fn equality_solve(&mut self, tpl: &DenseTemplate) {
        let iq = self.active.len();
        let y = &mut self.rdir;
        y.clear();
        for k in 0..iq {
            let i = self.active[k];
            // n_i' w_unc + d_i with n_i = -C_i.
            let mut v = -(self.d[i] - tpl.ct.column(i).dot(&self.w_unc));
            for (jj, yj) in y.iter().enumerate() {
                v -= self.r[(jj, k)] * yj;
            }
            y.push(v / self.r[(k, k)]);
        }
        self.w.copy_from(&self.w_unc);
        for (k, yk) in y.iter().enumerate() {
            self.w.axpy(*yk, &self.j.column(k), 1.0);
        }
        for k in (0..iq).rev() {
            let v = y[k] - (k + 1..iq).map(|jj| self.r[(k, jj)] * y[jj]).sum::<f64>();
            y[k] = v / self.r[(k, k)];
        }
    }

    /// Solves the condensed problem for `x0`, `x_ref`; the solution is in `self.w`.
    pub(super) fn solve(
        &mut self,
        tpl: &DenseTemplate,
        x0: &DVector<f64>,
        x_ref: &DVector<f64>,
        warm: bool,
    ) -> Result<u32, DenseFailure> {
        let nv = tpl.nv;
        self.g.gemv(1.0, &tpl.gx, x0, 0.0);
        self.g.gemv(1.0, &tpl.gr, x_ref, 1.0);
        self.w_unc.gemv(1.0, &tpl.ux, x0, 0.0);
        self.w_unc.gemv(1.0, &tpl.ur, x_ref, 1.0);
        self.d.copy_from(&tpl.d0);
        self.d.gemv(-1.0, &tpl.dx, x0, 1.0);
        self.reset(tpl);
        self.w.copy_from(&self.w_unc);
        let mut iters = 0u32;

        if warm && !self.prev.is_empty() {
            let mut guess = std::mem::take(&mut self.scratch);
            guess.clear();
            guess.extend(self.prev.iter().filter_map(|&i| tpl.shift[i]));
            for &i in &guess {
                if self.is_active[i] {
                    continue;
                }
                self.load_normal(tpl, i);
                if self.add(nv) {
                    self.active.push(i);
                    self.is_active[i] = true;
                    self.mult.push(0.0);
                }
            }
            self.scratch = guess;
            // Dual feasibility: drop the most negative multiplier until none is left.
            loop {
                iters += 1;
                self.equality_solve(tpl);
                let worst = self
                    .rdir
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| **v < 0.0)
                    .min_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(k, _)| k);
                match worst {
                    Some(k) => self.delete(k),
                    None => break,
                }
            }
            self.mult.clear();
            self.mult.extend_from_slice(&self.rdir);
        }

        loop {
            // Step 1: the most violated row (scale-free), or done.
            self.s.copy_from(&self.d);
            self.s.gemv_tr(-1.0, &tpl.ct, &self.w, 1.0);
            let mut p = None;
            let mut best = 0.0;
            for i in 0..self.s.len() {
                let si = self.s[i];
                if si < -TOL_ADD && !self.is_active[i] {
                    let v = si / tpl.norm[i];
                    if v < best {
                        best = v;
                        p = Some(i);
                    }
                }
            }
            let Some(p) = p else { break };
            let mut s_p = self.s[p];
            let mut u_plus = 0.0;
            loop {
                iters += 1;
                if iters > MAX_ITER {
                    return Err(DenseFailure::IterationCap);
                }
                // Step 2a: primal direction z = J_2 d_2, dual direction r = R^{-1} d_1.
                self.load_normal(tpl, p);
                let iq = self.active.len();
                self.dir.fill(0.0);
                let mut d2sq = 0.0;
                for jj in iq..nv {
                    let v = self.dd[jj];
                    d2sq += v * v;
                    self.dir.axpy(v, &self.j.column(jj), 1.0);
                }
                let dsq = self.dd.norm_squared();
                self.rdir.clear();
                self.rdir.resize(iq, 0.0);
                for k in (0..iq).rev() {
                    let mut v = self.dd[k];
                    for jj in k + 1..iq {
                        v -= self.r[(k, jj)] * self.rdir[jj];
                    }
                    self.rdir[k] = v / self.r[(k, k)];
                }
                // Step 2b: partial (dual) step length t1 and full step length t2.
                let mut t1 = f64::INFINITY;
                let mut l = None;
                for k in 0..iq {
                    if self.rdir[k] > 0.0 {
                        let v = self.mult[k] / self.rdir[k];
                        if v < t1 {
                            t1 = v;
                            l = Some(k);
                        }
                    }
                }
                let t2 = if d2sq > DEP_TOL * DEP_TOL * dsq {
                    -s_p / d2sq
                } else {
                    f64::INFINITY
                };
                if t1.is_nan() || t2.is_nan() {
                    return Err(DenseFailure::Numerical);
                }
                if t1 == f64::INFINITY && t2 == f64::INFINITY {
                    // No row to drop and no primal step: the dual is unbounded.
                    return Err(DenseFailure::Infeasible);
                }
                let t = t1.min(t2);
                for k in 0..iq {
                    self.mult[k] -= t * self.rdir[k];
                }
                u_plus += t;
                if t2.is_finite() {
                    self.w.axpy(t, &self.dir, 1.0);
                }
                if t2 <= t1 {
                    if !self.add(nv) {
                        return Err(DenseFailure::Dependent);
                    }
                    self.active.push(p);
                    self.is_active[p] = true;
                    self.mult.push(u_plus);
                    break;
                }
                let l = l.expect("t1 finite");
                self.delete(l);
                s_p = self.d[p] - tpl.ct.column(p).dot(&self.w);
            }
        }

        // Exactness against drift of the incremental updates, then the optimality check.
        self.equality_solve(tpl);
        let iq = self.active.len();
        let mut scale = 0.0f64;
        let mut res = &tpl.h * &self.w + &self.g;
        scale = scale.max(res.amax()).max(self.g.amax());
        for k in 0..iq {
            let mu = self.rdir[k];
            if mu.is_nan() || mu < -1e-9 * (1.0 + self.mult[k].abs()) {
                return Err(DenseFailure::Numerical);
            }
            let i = self.active[k];
            res.axpy(mu, &tpl.ct.column(i), 1.0);
            scale = scale.max(mu.abs() * tpl.norm[i]);
        }
        if !res.iter().all(|v| v.is_finite()) || res.amax() > KKT_TOL * scale.max(1.0) {
            return Err(DenseFailure::Numerical);
        }
        self.prev.clear();
        self.prev.extend_from_slice(&self.active);
        Ok(iters)
    }
}
