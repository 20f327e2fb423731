//! Inner-loop design: discrete LQR, pole placement, nominal tracking and pre-stabilization.
//!
//! The Reference Governor needs a stable plant, so an unstable plant is closed with
//! u = -K x + Nr v before the governor sees it (thesis sec. 3.2, A.2).

use nalgebra::{Complex, DMatrix};

use crate::PlantError;
use crate::discretize::eigenvalues;
use crate::model::{check_finite, check_shape};

/// Maximum number of doubling steps; SDA converges quadratically, so 100 means "diverged".
const SDA_MAX_ITER: usize = 100;

fn num(op: &str, reason: impl Into<String>) -> PlantError {
    PlantError::Numerical {
        operation: op.into(),
        reason: reason.into(),
    }
}

/// Spectral radius max |lambda_i(M)|.
pub fn spectral_radius(m: &DMatrix<f64>) -> Result<f64, PlantError> {
    check_shape("spectral_radius", "M", m, m.nrows(), m.nrows())?;
    check_finite("spectral_radius", "M", m)?;
    Ok(eigenvalues("spectral_radius", m)?
        .iter()
        .map(|e| e.norm())
        .fold(0.0, f64::max))
}

/// Eigenvalues of a square matrix (Schur based).
pub fn eigen(m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, PlantError> {
    check_shape("eigen", "M", m, m.nrows(), m.nrows())?;
    check_finite("eigen", "M", m)?;
    eigenvalues("eigen", m)
}

fn check_symmetric(op: &str, field: &str, m: &DMatrix<f64>) -> Result<(), PlantError> {
    let asym = (m - m.transpose()).amax();
    if asym > 1e-12 * m.amax().max(1.0) {
        return Err(PlantError::Invalid {
            model: op.into(),
            field: field.into(),
            reason: format!("not symmetric (max |M - M'| = {asym:e})"),
        });
    }
    Ok(())
}

/// Discrete LQR gain K (m x n) for x+ = A x + B u, cost sum x'Qx + u'Ru, control u = -K x.
///
/// Solves the discrete algebraic Riccati equation with the structure-preserving doubling
/// algorithm, then checks the Riccati residual and that A - B K is Schur stable; failure of
/// either means (A, B) is not stabilizable or (Q, A) has unobservable modes on the unit circle.
pub fn dlqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, PlantError> {
    Ok(dare(a, b, q, r)?.0)
}

/// Like [`dlqr`] but also returns the stabilizing Riccati solution P.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    const OP: &str = "dlqr";
    let n = a.nrows();
    if n == 0 {
        return Err(PlantError::Invalid {
            model: OP.into(),
            field: "A".into(),
            reason: "the matrix is empty".into(),
        });
    }
    let m = b.ncols();
    check_shape(OP, "A", a, n, n)?;
    check_shape(OP, "B", b, n, m)?;
    check_shape(OP, "Q", q, n, n)?;
    check_shape(OP, "R", r, m, m)?;
    for (f, mat) in [("A", a), ("B", b), ("Q", q), ("R", r)] {
        check_finite(OP, f, mat)?;
    }
    check_symmetric(OP, "Q", q)?;
    check_symmetric(OP, "R", r)?;
    let qmin = q.clone().symmetric_eigen().eigenvalues.min();
    if qmin < -1e-12 * q.amax().max(1.0) {
        return Err(PlantError::Invalid {
            model: OP.into(),
            field: "Q".into(),
            reason: format!("not positive semidefinite (smallest eigenvalue {qmin:e})"),
        });
    }
    let rmin = r.clone().symmetric_eigen().eigenvalues.min();
    if rmin <= 1e-14 * r.amax() || rmin <= 0.0 {
        return Err(PlantError::Invalid {
            model: OP.into(),
            field: "R".into(),
            reason: format!("not positive definite (smallest eigenvalue {rmin:e})"),
        });
    }
    let rchol = r
        .clone()
        .cholesky()
        .ok_or_else(|| num(OP, "R is not positive definite"))?;
    let id = DMatrix::<f64>::identity(n, n);
    // SDA (Chu, Fan, Lin 2005): A_k -> 0, G_k -> controllability Gramian-like, H_k -> P.
    let mut ak = a.clone();
    let mut gk = b * rchol.solve(&b.transpose());
    let mut hk = q.clone();
    let mut converged = false;
    for _ in 0..SDA_MAX_ITER {
        let w = (&id + &gk * &hk).lu();
        let wa = w
            .solve(&ak)
            .ok_or_else(|| num(OP, "singular matrix in the doubling iteration"))?;
        let wg = w
            .solve(&gk)
            .ok_or_else(|| num(OP, "singular matrix in the doubling iteration"))?;
        let h_next = &hk + ak.transpose() * &hk * &wa;
        let g_next = &gk + &ak * wg * ak.transpose();
        ak = &ak * wa;
        let h_next = (&h_next + h_next.transpose()) * 0.5;
        gk = (&g_next + g_next.transpose()) * 0.5;
        if !h_next.iter().all(|v| v.is_finite()) {
            return Err(num(
                OP,
                "the Riccati iteration diverged: (A, B) is not stabilizable",
            ));
        }
        let change = (&h_next - &hk).norm();
        hk = h_next;
        if change <= 1e-14 * hk.norm().max(1e-300) {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(num(
            OP,
            format!(
                "the Riccati iteration did not converge in {SDA_MAX_ITER} doubling steps: (A, B) \
                 is not stabilizable or (Q, A) has unobservable modes on the unit circle"
            ),
        ));
    }
    let p = hk;
    let s = r + b.transpose() * &p * b;
    let k = s
        .clone()
        .lu()
        .solve(&(b.transpose() * &p * a))
        .ok_or_else(|| num(OP, "R + B'PB is singular"))?;
    let resid = a.transpose() * &p * a - &p + q - a.transpose() * &p * b * &k;
    let rel = resid.norm() / p.norm().max(1.0);
    if rel > 1e-8 {
        return Err(num(
            OP,
            format!("Riccati residual {rel:e} too large: the problem is ill-posed"),
        ));
    }
    let rho = spectral_radius(&(a - b * &k))?;
    if rho >= 1.0 {
        return Err(num(
            OP,
            format!(
                "the closed loop is not Schur stable (spectral radius {rho}): (A, B) is not \
                 stabilizable or (Q, A) is not detectable"
            ),
        ));
    }
    Ok((k, p))
}

/// The pre-stabilized model of u = -K x + Nr v: returns (A_ol - B_ol K, B_ol Nr).
pub fn prestabilize(
    a_ol: &DMatrix<f64>,
    b_ol: &DMatrix<f64>,
    k: &DMatrix<f64>,
    nr: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    const OP: &str = "prestabilize";
    let n = a_ol.nrows();
    let m = b_ol.ncols();
    check_shape(OP, "A_ol", a_ol, n, n)?;
    check_shape(OP, "B_ol", b_ol, n, m)?;
    check_shape(OP, "K", k, m, n)?;
    check_shape(OP, "Nr", nr, m, nr.ncols())?;
    for (f, mat) in [("A_ol", a_ol), ("B_ol", b_ol), ("K", k), ("Nr", nr)] {
        check_finite(OP, f, mat)?;
    }
    Ok((a_ol - b_ol * k, b_ol * nr))
}

/// Feedforward Nr making the DC gain from v to C_out x of u = -K x + Nr v the identity:
/// Nr = (C_out (I - A + B K)^{-1} B)^{-1}.
pub fn nominal_tracking_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
    c_out: &DMatrix<f64>,
) -> Result<DMatrix<f64>, PlantError> {
    const OP: &str = "nominal_tracking_gain";
    let n = a.nrows();
    let m = b.ncols();
    check_shape(OP, "A", a, n, n)?;
    check_shape(OP, "B", b, n, m)?;
    check_shape(OP, "K", k, m, n)?;
    check_shape(OP, "C_out", c_out, m, n)?;
    for (f, mat) in [("A", a), ("B", b), ("K", k), ("C_out", c_out)] {
        check_finite(OP, f, mat)?;
    }
    let lhs = DMatrix::<f64>::identity(n, n) - a + b * k;
    let x = lhs
        .lu()
        .solve(b)
        .ok_or_else(|| num(OP, "the closed loop has an eigenvalue at 1"))?;
    let g = c_out * x;
    g.clone().try_inverse().ok_or_else(|| {
        num(
            OP,
            format!("the DC gain C_out (I - A + BK)^-1 B = {g} is singular"),
        )
    })
}

/// Single-input pole placement by Ackermann's formula: K (1 x n) such that the eigenvalues of
/// A - B K are `poles` (complex poles must come in conjugate pairs).
pub fn place(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    poles: &[Complex<f64>],
) -> Result<DMatrix<f64>, PlantError> {
    const OP: &str = "place";
    let n = a.nrows();
    check_shape(OP, "A", a, n, n)?;
    check_shape(OP, "B", b, n, 1)?;
    check_finite(OP, "A", a)?;
    check_finite(OP, "B", b)?;
    if poles.len() != n {
        return Err(PlantError::Dimension {
            model: OP.into(),
            field: "poles".into(),
            expected: format!("{n}"),
            found: format!("{}", poles.len()),
        });
    }
    // Desired characteristic polynomial, highest power first.
    let mut coef = vec![Complex::new(1.0, 0.0)];
    for p in poles {
        let mut next = vec![Complex::new(0.0, 0.0); coef.len() + 1];
        for (i, c) in coef.iter().enumerate() {
            next[i] += c;
            next[i + 1] -= c * p;
        }
        coef = next;
    }
    let scale = coef.iter().map(|c| c.norm()).fold(1.0, f64::max);
    if coef.iter().any(|c| c.im.abs() > 1e-12 * scale) {
        return Err(PlantError::Invalid {
            model: OP.into(),
            field: "poles".into(),
            reason: "complex poles must come in conjugate pairs".into(),
        });
    }
    let id = DMatrix::<f64>::identity(n, n);
    let mut phi = DMatrix::<f64>::zeros(n, n);
    for c in &coef {
        phi = &phi * a + &id * c.re;
    }
    let mut ctrb = DMatrix::<f64>::zeros(n, n);
    let mut col = b.clone();
    for j in 0..n {
        ctrb.set_column(j, &col.column(0));
        col = a * col;
    }
    let mut e_n = DMatrix::<f64>::zeros(n, 1);
    e_n[(n - 1, 0)] = 1.0;
    let y = ctrb
        .transpose()
        .lu()
        .solve(&e_n)
        .ok_or_else(|| num(OP, "(A, B) is not controllable"))?;
    Ok(y.transpose() * phi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn riccati_residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p: &DMatrix<f64>,
    ) -> f64 {
        // Written with an explicit inverse, independently of the gain computation.
        let s = (r + b.transpose() * p * b).try_inverse().unwrap();
        let res = a.transpose() * p * a - p - a.transpose() * p * b * s * b.transpose() * p * a + q;
        res.norm() / p.norm()
    }

    #[test]
    fn dlqr_scalar_closed_form() {
        // x+ = a x + b u: p solves b^2 p^2 + (r - a^2 r - q b^2) p - q r = 0.
        let (a, b, q, r) = (1.2f64, 0.5f64, 2.0f64, 3.0f64);
        let qa = b * b;
        let qb = r - a * a * r - q * b * b;
        let qc = -q * r;
        let p = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
        let k_want = b * p * a / (r + b * b * p);
        let m = |v: f64| DMatrix::from_element(1, 1, v);
        let k = dlqr(&m(a), &m(b), &m(q), &m(r)).unwrap();
        assert!(
            (k[(0, 0)] - k_want).abs() < 1e-12 * k_want,
            "{k} vs {k_want}"
        );
    }

    #[test]
    fn dlqr_random_is_stabilizing_with_small_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for trial in 0..30 {
            let n = 2 + trial % 4;
            let m = 1 + trial % 2;
            let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0))
                + DMatrix::identity(n, n) * 0.5;
            let b = DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0));
            let l = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
            let q = &l * l.transpose() + DMatrix::identity(n, n) * 0.1;
            let r = DMatrix::identity(m, m) * rng.random_range(0.1..10.0);
            let (k, p) = dare(&a, &b, &q, &r).unwrap();
            assert!(spectral_radius(&(&a - &b * &k)).unwrap() < 1.0);
            assert!(
                riccati_residual(&a, &b, &q, &r, &p) < 1e-10,
                "trial {trial}"
            );
        }
    }

    #[test]
    fn dlqr_rejects_unstabilizable_and_bad_weights() {
        // The second state is unstable and not reachable from u.
        let a = DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, 1.5]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        let err = dlqr(&a, &b, &q, &r).unwrap_err().to_string();
        assert!(
            err.contains("dlqr") && err.contains("stabilizable"),
            "{err}"
        );

        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.005, 0.1]);
        let qneg = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let err = dlqr(&a, &b, &qneg, &r).unwrap_err().to_string();
        assert!(err.contains("Q") && err.contains("semidefinite"), "{err}");
        let err = dlqr(&a, &b, &q, &DMatrix::zeros(1, 1))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("R") && err.contains("positive definite"),
            "{err}"
        );
        let err = dlqr(&a, &b, &q, &DMatrix::identity(2, 2))
            .unwrap_err()
            .to_string();
        assert!(err.contains("R") && err.contains("2x2"), "{err}");
    }

    #[test]
    fn place_double_integrator_closed_form() {
        let t = 0.01;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t]);
        let poles = [Complex::new(0.0, 0.5), Complex::new(0.0, -0.5)];
        let k = place(&a, &b, &poles).unwrap();
        // trace(A - BK) = 0 and det(A - BK) = 1/4 solved by hand.
        assert!((k[(0, 0)] - 1.25 / (t * t)).abs() < 1e-8);
        assert!((k[(0, 1)] - 1.375 / t).abs() < 1e-10);
        let err = place(&a, &b, &[Complex::new(0.0, 0.5), Complex::new(0.1, 0.0)])
            .unwrap_err()
            .to_string();
        assert!(err.contains("conjugate"), "{err}");
    }

    #[test]
    fn nominal_tracking_gives_unit_dc_gain() {
        let t = 0.01;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t]);
        let k = DMatrix::from_row_slice(1, 2, &[30.0, 8.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let nr = nominal_tracking_gain(&a, &b, &k, &c).unwrap();
        // Position is a pure integrator, so only Nr = K_1 cancels the feedback at rest.
        assert!((nr[(0, 0)] - 30.0).abs() < 1e-9, "{nr}");
        let (acl, bcl) = prestabilize(&a, &b, &k, &nr).unwrap();
        let x = (DMatrix::identity(2, 2) - acl).lu().solve(&bcl).unwrap();
        assert!(((&c * x)[(0, 0)] - 1.0).abs() < 1e-9);
    }
}
