//! Small LPs and QPs solved with Clarabel: the only solver in safeloop.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
};
use nalgebra::{DMatrix, DVector};

/// Outcome of an LP `max c'z s.t. A z <= b`.
#[derive(Debug, Clone, PartialEq)]
pub enum LpOutcome {
    /// Optimal value and a maximizer.
    Optimal(f64, DVector<f64>),
    /// The objective is unbounded above on the feasible set.
    Unbounded,
    /// The feasible set is empty.
    Infeasible,
    /// The solver stopped without a reliable answer (numerical trouble).
    Failed(String),
}

fn settings(tight: bool) -> DefaultSettings<f64> {
    let tol = if tight { 1e-10 } else { 1e-8 };
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .max_iter(200)
        .build()
        .expect("static Clarabel settings are valid")
}

/// Column-compressed copy of a dense matrix, dropping exact zeros.
pub(crate) fn csc(a: &DMatrix<f64>) -> CscMatrix<f64> {
    let (m, n) = a.shape();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..n {
        for i in 0..m {
            let v = a[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

/// Solves `max c'z s.t. A z <= b`, first at tight tolerances, then (if Clarabel stalls on an
/// ill-conditioned set of nearly parallel rows) at its default ones.
pub fn maximize(c: &DVector<f64>, a: &DMatrix<f64>, b: &DVector<f64>) -> LpOutcome {
    match maximize_with(c, a, b, true) {
        LpOutcome::Failed(_) => maximize_with(c, a, b, false),
        done => done,
    }
}

fn maximize_with(c: &DVector<f64>, a: &DMatrix<f64>, b: &DVector<f64>, tight: bool) -> LpOutcome {
    let n = c.len();
    let p = CscMatrix::<f64>::zeros((n, n));
    let q: Vec<f64> = c.iter().map(|v| -v).collect();
    let cones = [NonnegativeConeT(a.nrows())];
    let mut solver =
        match DefaultSolver::new(&p, &q, &csc(a), b.as_slice(), &cones, settings(tight)) {
            Ok(s) => s,
            Err(e) => return LpOutcome::Failed(e.to_string()),
        };
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            LpOutcome::Optimal(-sol.obj_val, DVector::from_column_slice(&sol.x))
        }
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => LpOutcome::Unbounded,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            LpOutcome::Infeasible
        }
        other => LpOutcome::Failed(format!("{other:?}")),
    }
}

/// Rows of a dense LP `max c'z s.t. a_j'z <= b_j`, row-major (`a[j * dim..(j + 1) * dim]`).
#[derive(Debug, Clone, Copy)]
pub struct DenseRows<'a> {
    /// Row normals, row-major.
    pub a: &'a [f64],
    /// Right-hand sides.
    pub b: &'a [f64],
    /// Ambient dimension.
    pub dim: usize,
}

impl DenseRows<'_> {
    fn len(&self) -> usize {
        self.b.len()
    }

    fn row(&self, j: usize) -> &[f64] {
        &self.a[j * self.dim..(j + 1) * self.dim]
    }
}

/// a'b.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `max c'z` over the rows of `sets` (all of them at once, e.g. the kept rows plus one
/// probe) by a primal active-set (simplex) method started at the origin, which must be feasible
/// (every b >= 0). Small dense problems (a few hundred rows in <= 10 dimensions) take
/// microseconds here where an interior-point setup takes far longer; the redundancy removal of
/// the MOAS runs thousands of them. Returns `Failed` when the origin is infeasible or the
/// iteration stalls (the caller then asks Clarabel).
pub fn maximize_active_set(c: &[f64], sets: &[DenseRows]) -> LpOutcome {
    match active_set(c, sets, None) {
        ActiveSet::Optimal { value, z, .. } => LpOutcome::Optimal(value, DVector::from_vec(z)),
        ActiveSet::Unbounded => LpOutcome::Unbounded,
        ActiveSet::Failed(e) => LpOutcome::Failed(e),
    }
}

/// Outcome of [`active_set`].
pub(crate) enum ActiveSet {
    /// Optimal value (never below the primal value), the vertex and its active rows.
    Optimal {
        value: f64,
        z: Vec<f64>,
        active: Vec<usize>,
    },
    Unbounded,
    Failed(String),
}

/// The active-set iteration of [`maximize_active_set`], optionally warm-started from a feasible
/// point with linearly independent rows tight at it (a previous vertex over the same rows).
pub(crate) fn active_set(
    c: &[f64],
    sets: &[DenseRows],
    start: Option<(Vec<f64>, Vec<usize>)>,
) -> ActiveSet {
    let dim = c.len();
    let total: usize = sets.iter().map(|s| s.len()).sum();
    let row = |j: usize| -> (&[f64], f64) {
        let mut j = j;
        for s in sets {
            if j < s.len() {
                return (s.row(j), s.b[j]);
            }
            j -= s.len();
        }
        unreachable!("row index below the total")
    };
    let cnorm = c.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (mut z, mut active) = match start {
        Some((z, active)) if z.len() == dim && active.iter().all(|j| *j < total) => (z, active),
        _ => {
            if sets
                .iter()
                .any(|s| s.b.iter().any(|b| b.is_nan() || *b < 0.0))
            {
                return ActiveSet::Failed("origin infeasible".into());
            }
            (vec![0.0; dim], Vec::with_capacity(dim))
        }
    };
    let mut slack: Vec<f64> = (0..total)
        .map(|j| {
            let (a, b) = row(j);
            b - dot(a, &z)
        })
        .collect();
    if slack.iter().any(|s| *s < -1e-9) {
        return ActiveSet::Failed("start infeasible".into());
    }
    if cnorm == 0.0 {
        return ActiveSet::Optimal {
            value: 0.0,
            z,
            active,
        };
    }
    let mut p = vec![0.0; dim];
    let mut ap = vec![0.0; total];
    let cvec = DVector::from_column_slice(c);
    for _ in 0..(20 * dim + 200) {
        // Projection of c onto the null space of the active rows, and the multipliers.
        let lambda = if active.is_empty() {
            p.copy_from_slice(c);
            DVector::zeros(0)
        } else {
            let m = DMatrix::from_fn(dim, active.len(), |d, k| row(active[k]).0[d]);
            let qr = m.qr();
            let q = qr.q();
            let r = qr.r();
            let qc = q.transpose() * &cvec;
            let proj = &q * &qc;
            for d in 0..dim {
                p[d] = c[d] - proj[d];
            }
            match r.solve_upper_triangular(&qc) {
                Some(l) => l,
                None => return ActiveSet::Failed("singular active set".into()),
            }
        };
        let pnorm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
        if pnorm > 1e-11 * cnorm {
            // Ratio test: the first row the ray z + t p meets (ties: lowest index).
            let mut best: Option<(f64, usize)> = None;
            for (j, apj) in ap.iter_mut().enumerate() {
                *apj = dot(row(j).0, &p);
                if *apj > 1e-13 * pnorm && !active.contains(&j) {
                    let t = slack[j].max(0.0) / *apj;
                    if best.is_none_or(|(bt, _)| t < bt) {
                        best = Some((t, j));
                    }
                }
            }
            let Some((t, j)) = best else {
                return ActiveSet::Unbounded;
            };
            for d in 0..dim {
                z[d] += t * p[d];
            }
            for (s, apk) in slack.iter_mut().zip(&ap) {
                *s -= t * apk;
            }
            slack[j] = 0.0;
            active.push(j);
            continue;
        }
        // c lies in the span of the active rows: optimal unless a multiplier is negative.
        let (k_min, l_min) = lambda
            .iter()
            .enumerate()
            .fold(
                (0, f64::INFINITY),
                |acc, (k, l)| {
                    if *l < acc.1 { (k, *l) } else { acc }
                },
            );
        if l_min >= -1e-12 * (1.0 + lambda.amax()) {
            // Weak duality with λ >= 0 on the active rows bounds the value from above; the
            // larger of the two (primal value, dual bound) is reported: never optimistic.
            let primal = dot(c, &z);
            let dual: f64 = active
                .iter()
                .zip(lambda.iter())
                .map(|(j, l)| l.max(0.0) * row(*j).1)
                .sum();
            return ActiveSet::Optimal {
                value: primal.max(dual),
                z,
                active,
            };
        }
        active.remove(k_min);
    }
    ActiveSet::Failed("active-set iteration limit".into())
}

/// Outcome of a projection QP.
#[derive(Debug, Clone, PartialEq)]
pub enum QpOutcome {
    /// The minimizer.
    Optimal(DVector<f64>),
    /// No point satisfies the constraints.
    Infeasible,
    /// Numerical trouble.
    Failed(String),
}

/// Solves `min ||z - target||^2 s.t. A z <= b` (the Command Governor step for vector inputs).
pub fn project(target: &DVector<f64>, a: &DMatrix<f64>, b: &DVector<f64>) -> QpOutcome {
    let n = target.len();
    // 1/2 z' P z + q' z with P = 2I, q = -2 target.
    let p = csc(&(DMatrix::<f64>::identity(n, n) * 2.0));
    let q: Vec<f64> = target.iter().map(|v| -2.0 * v).collect();
    let cones = [NonnegativeConeT(a.nrows())];
    let mut solver = match DefaultSolver::new(&p, &q, &csc(a), b.as_slice(), &cones, settings(true))
    {
        Ok(s) => s,
        Err(e) => return QpOutcome::Failed(e.to_string()),
    };
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            QpOutcome::Optimal(DVector::from_column_slice(&sol.x))
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            QpOutcome::Infeasible
        }
        other => QpOutcome::Failed(format!("{other:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_lp() {
        let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]);
        let b = DVector::from_vec(vec![1.0, 2.0, 3.0, 4.0]);
        let c = DVector::from_vec(vec![1.0, -1.0]);
        match maximize(&c, &a, &b) {
            LpOutcome::Optimal(v, z) => {
                assert!((v - 5.0).abs() < 1e-8, "{v}");
                assert!((z[0] - 1.0).abs() < 1e-7 && (z[1] + 4.0).abs() < 1e-7);
            }
            o => panic!("{o:?}"),
        }
    }

    #[test]
    fn unbounded_and_infeasible() {
        let a = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let b = DVector::from_vec(vec![1.0]);
        assert_eq!(
            maximize(&DVector::from_vec(vec![0.0, 1.0]), &a, &b),
            LpOutcome::Unbounded
        );
        let a = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
        let b = DVector::from_vec(vec![-1.0, -1.0]);
        assert_eq!(
            maximize(&DVector::from_vec(vec![1.0]), &a, &b),
            LpOutcome::Infeasible
        );
    }

    #[test]
    fn projection_onto_halfplane() {
        let a = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let b = DVector::from_vec(vec![1.0]);
        match project(&DVector::from_vec(vec![2.0, 2.0]), &a, &b) {
            QpOutcome::Optimal(z) => assert!(
                (z[0] - 0.5).abs() < 1e-6 && (z[1] - 0.5).abs() < 1e-6,
                "{z}"
            ),
            o => panic!("{o:?}"),
        }
    }
}
