//! Helpers shared by the MPC test files.

use nalgebra::{DMatrix, DVector};

/// Solves min 1/2 z'Pz + q'z s.t. the equality rows and the `active` rows as equalities by
/// the dense KKT system (LU, refined once): no Clarabel and no active-set code involved.
pub fn kkt(data: &governor::mpc::QpData, active: &[usize]) -> Option<(DVector<f64>, DVector<f64>)> {
    let nz = data.p.nrows();
    let rows: Vec<usize> = (0..data.n_eq).chain(active.iter().copied()).collect();
    let k = rows.len();
    let mut m = DMatrix::zeros(nz + k, nz + k);
    m.view_mut((0, 0), (nz, nz)).copy_from(&data.p);
    let mut rhs = DVector::zeros(nz + k);
    rhs.rows_mut(0, nz).copy_from(&(-&data.q));
    for (i, &r) in rows.iter().enumerate() {
        let row = data.a.row(r);
        m.view_mut((nz + i, 0), (1, nz)).copy_from(&row);
        m.view_mut((0, nz + i), (nz, 1)).copy_from(&row.transpose());
        rhs[nz + i] = data.b[r];
    }
    // One step of iterative refinement: with ~50 active rows the KKT matrix is badly enough
    // conditioned that a plain LU solve leaves ~1e-9 in the equalities and ~1e-7 in z.
    let lu = m.clone().full_piv_lu();
    let mut sol = lu.solve(&rhs)?;
    let res = &rhs - &m * &sol;
    sol += lu.solve(&res)?;
    Some((sol.rows(0, nz).into_owned(), sol.rows(nz, k).into_owned()))
}

/// The inequality rows within `tol` * max(1, |b_i|) of binding at `z`: the active-set guess a
/// KKT certificate is built from.
pub fn active_rows(data: &governor::mpc::QpData, z: &DVector<f64>, tol: f64) -> Vec<usize> {
    let slack = &data.b - &data.a * z;
    (data.n_eq..data.b.len())
        .filter(|&i| slack[i] < tol * data.b[i].abs().max(1.0))
        .collect()
}

/// What makes a KKT point of [`kkt`] a certified optimum of the strictly convex problem: its
/// largest inequality excess (feasible when <= 0 up to tolerance) and the smallest multiplier
/// of its active inequality rows (dual feasible when >= 0 up to tolerance).
pub fn kkt_residuals(
    data: &governor::mpc::QpData,
    zk: &DVector<f64>,
    lam: &DVector<f64>,
    active: &[usize],
) -> (f64, f64) {
    let feas = (&data.a * zk - &data.b)
        .rows(data.n_eq, data.b.len() - data.n_eq)
        .max();
    let lam_min = lam
        .rows(data.n_eq, active.len())
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    (feas, lam_min)
}
