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
