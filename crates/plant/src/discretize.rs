//! Matrix exponential and logarithm, exact zero-order-hold discretization and its inverse.
//!
//! The thesis models are printed as discrete matrices at T = 10 ms while the loop runs at 5 ms
//! or 1 ms; [`resample`] moves a model between periods through its continuous-time
//! counterpart, which is exact for a zero-order-hold input.

use nalgebra::{Complex, DMatrix, Schur};

use crate::PlantError;
use crate::model::{check_finite, check_shape};

/// Padé-13 numerator/denominator coefficients (Higham 2005, "The scaling and squaring method
/// for the matrix exponential revisited").
const PADE13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// Largest 1-norm for which Padé 13 is accurate to unit roundoff without scaling (Higham 2005).
const THETA13: f64 = 5.371920351148152;

/// Gauss–Legendre points used for the Padé approximant of log(I + X): 12 points give an
/// error far below 1e-16 once ||X||_1 <= 0.25.
const LOG_QUADRATURE_POINTS: usize = 12;

/// ||X - I||_1 below which the logarithm switches from square roots to the Padé approximant.
const LOG_SQRT_THRESHOLD: f64 = 0.25;

fn norm1(m: &DMatrix<f64>) -> f64 {
    m.column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

fn check_square(op: &str, field: &str, m: &DMatrix<f64>) -> Result<usize, PlantError> {
    let n = m.nrows();
    check_shape(op, field, m, n, n)?;
    if n == 0 {
        return Err(PlantError::Invalid {
            model: op.into(),
            field: field.into(),
            reason: "the matrix is empty".into(),
        });
    }
    check_finite(op, field, m)?;
    Ok(n)
}

fn check_period(op: &str, field: &str, t: f64) -> Result<(), PlantError> {
    if t.is_finite() && t > 0.0 {
        Ok(())
    } else {
        Err(PlantError::Invalid {
            model: op.into(),
            field: field.into(),
            reason: format!("{t} is not a positive finite number of seconds"),
        })
    }
}

/// Matrix exponential e^M by scaling and squaring with a Padé-13 approximant.
pub fn expm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, PlantError> {
    let n = check_square("expm", "M", m)?;
    let nrm = norm1(m);
    // Scale so that the Padé approximant is used inside its accuracy region.
    let s = if nrm > THETA13 {
        (nrm / THETA13).log2().ceil() as i32
    } else {
        0
    };
    let a = m / 2f64.powi(s);
    let id = DMatrix::<f64>::identity(n, n);
    let b = &PADE13;
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let u_inner = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9])
        + &a6 * b[7]
        + &a4 * b[5]
        + &a2 * b[3]
        + &id * b[1];
    let u = &a * u_inner;
    let v = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8])
        + &a6 * b[6]
        + &a4 * b[4]
        + &a2 * b[2]
        + &id * b[0];
    let mut r = (&v - &u)
        .lu()
        .solve(&(&v + &u))
        .ok_or_else(|| PlantError::Numerical {
            operation: "expm".into(),
            reason: "the Padé denominator is singular".into(),
        })?;
    for _ in 0..s {
        r = &r * &r;
    }
    Ok(r)
}

/// Principal square root by the product form of the Denman–Beavers iteration.
fn sqrtm_db(a: &DMatrix<f64>) -> Result<DMatrix<f64>, PlantError> {
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut y = a.clone();
    let mut mm = a.clone();
    let fail = |reason: &str| PlantError::Numerical {
        operation: "logm".into(),
        reason: format!("square root iteration failed: {reason}"),
    };
    let mut prev_err = f64::INFINITY;
    for _ in 0..100 {
        let minv = mm
            .clone()
            .try_inverse()
            .ok_or_else(|| fail("singular iterate"))?;
        y = &y * (&id + &minv) * 0.5;
        mm = (&id * 2.0 + &mm + &minv) * 0.25;
        let err = norm1(&(&mm - &id));
        if !err.is_finite() {
            return Err(fail("non-finite iterate"));
        }
        // Quadratic convergence: once the error stops shrinking we are at roundoff level.
        if err <= 1e-15 * n as f64 || (err < 1e-10 && err >= prev_err) {
            return Ok(y);
        }
        prev_err = err;
    }
    Err(fail("no convergence in 100 iterations"))
}

/// Gauss–Legendre nodes and weights on [0, 1].
fn gauss_legendre_01(m: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(m);
    for i in 0..m {
        // Chebyshev-like initial guess, then Newton on P_m.
        let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (m as f64 + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=m {
                let kf = k as f64;
                let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
                p0 = p1;
                p1 = p2;
            }
            dp = m as f64 * (x * p1 - p0) / (x * x - 1.0);
            let dx = p1 / dp;
            x -= dx;
            if dx.abs() < 1e-16 {
                break;
            }
        }
        let w = 2.0 / ((1.0 - x * x) * dp * dp);
        out.push(((x + 1.0) * 0.5, w * 0.5));
    }
    out
}

/// Eigenvalues of a square finite matrix, or an error naming the operation.
pub(crate) fn eigenvalues(op: &str, m: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, PlantError> {
    let schur = Schur::try_new(m.clone(), 1e-15, 10_000).ok_or_else(|| PlantError::Numerical {
        operation: op.into(),
        reason: "the Schur decomposition did not converge".into(),
    })?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// Real principal matrix logarithm by inverse scaling and squaring (Denman–Beavers square
/// roots, then a Gauss–Legendre Padé approximant of log(I + X)). Fails when an eigenvalue lies
/// on the closed negative real axis, where no real principal logarithm exists.
pub fn logm(m: &DMatrix<f64>) -> Result<DMatrix<f64>, PlantError> {
    let n = check_square("logm", "M", m)?;
    let scale = norm1(m).max(f64::MIN_POSITIVE);
    for ev in eigenvalues("logm", m)? {
        let on_axis = ev.im.abs() <= 1e-12 * scale;
        if on_axis && ev.re <= 1e-14 * scale {
            return Err(PlantError::Numerical {
                operation: "logm".into(),
                reason: format!(
                    "eigenvalue {:.6e}{:+.6e}i lies on the closed negative real axis: the \
                     matrix has no real principal logarithm (a sampled ZOH model never does)",
                    ev.re, ev.im
                ),
            });
        }
    }
    let id = DMatrix::<f64>::identity(n, n);
    let mut x = m.clone();
    let mut k = 0;
    while norm1(&(&x - &id)) > LOG_SQRT_THRESHOLD {
        if k >= 60 {
            return Err(PlantError::Numerical {
                operation: "logm".into(),
                reason: "too many square roots: an eigenvalue is too close to the negative real \
                         axis or to zero"
                    .into(),
            });
        }
        x = sqrtm_db(&x)?;
        k += 1;
    }
    let e = &x - &id;
    let mut l = DMatrix::<f64>::zeros(n, n);
    for (t, w) in gauss_legendre_01(LOG_QUADRATURE_POINTS) {
        let den = &id + &e * t;
        let term = den.lu().solve(&e).ok_or_else(|| PlantError::Numerical {
            operation: "logm".into(),
            reason: "singular matrix in the Padé approximant".into(),
        })?;
        l += term * w;
    }
    Ok(l * 2f64.powi(k))
}

fn check_pair(
    op: &str,
    a_name: &str,
    a: &DMatrix<f64>,
    b_name: &str,
    b: &DMatrix<f64>,
) -> Result<(usize, usize), PlantError> {
    let n = check_square(op, a_name, a)?;
    let m = b.ncols();
    check_shape(op, b_name, b, n, m)?;
    check_finite(op, b_name, b)?;
    Ok((n, m))
}

/// Exact zero-order-hold discretization of x' = Ac x + Bc u at `period`: returns (A, B).
pub fn c2d(
    ac: &DMatrix<f64>,
    bc: &DMatrix<f64>,
    period: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    let (n, m) = check_pair("c2d", "Ac", ac, "Bc", bc)?;
    check_period("c2d", "period", period)?;
    // The exponential of [[Ac, Bc], [0, 0]] T holds e^{Ac T} and the ZOH input integral.
    let mut aug = DMatrix::<f64>::zeros(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(&(ac * period));
    aug.view_mut((0, n), (n, m)).copy_from(&(bc * period));
    let e = expm(&aug)?;
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    ))
}

/// Inverse of [`c2d`]: the continuous (Ac, Bc) whose ZOH sampling at `period` is (A, B).
///
/// Uses the principal logarithm, so it recovers Ac only when every continuous pole has
/// |Im s| T < pi (no aliasing), which holds for any sensibly sampled plant.
pub fn d2c(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    period: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    let (n, m) = check_pair("d2c", "A", a, "B", b)?;
    check_period("d2c", "period", period)?;
    let mut aug = DMatrix::<f64>::identity(n + m, n + m);
    aug.view_mut((0, 0), (n, n)).copy_from(a);
    aug.view_mut((0, n), (n, m)).copy_from(b);
    let l = logm(&aug).map_err(|e| match e {
        PlantError::Numerical { reason, .. } => PlantError::Numerical {
            operation: "d2c".into(),
            reason: format!("A has no continuous-time ZOH counterpart: {reason}"),
        },
        other => other,
    })? / period;
    Ok((
        l.view((0, 0), (n, n)).into_owned(),
        l.view((0, n), (n, m)).into_owned(),
    ))
}

/// Re-samples a ZOH model from `from_period` to `to_period` through continuous time.
pub fn resample(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    from_period: f64,
    to_period: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    check_period("resample", "to_period", to_period)?;
    let (ac, bc) = d2c(a, b, from_period)?;
    c2d(&ac, &bc, to_period)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rel_err(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).norm() / b.norm().max(1e-300)
    }

    /// Taylor series summed term by term, independent of the Padé code.
    fn expm_series(m: &DMatrix<f64>) -> DMatrix<f64> {
        let n = m.nrows();
        let mut sum = DMatrix::<f64>::identity(n, n);
        let mut term = DMatrix::<f64>::identity(n, n);
        for k in 1..60 {
            term = &term * m / k as f64;
            sum += &term;
        }
        sum
    }

    fn random_matrix(rng: &mut ChaCha8Rng, n: usize, m: usize, scale: f64) -> DMatrix<f64> {
        DMatrix::from_fn(n, m, |_, _| rng.random_range(-scale..scale))
    }

    #[test]
    fn expm_matches_series_on_small_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in 1..=6 {
            for _ in 0..20 {
                let m = random_matrix(&mut rng, n, n, 0.6);
                let e = expm(&m).unwrap();
                let s = expm_series(&m);
                assert!(rel_err(&e, &s) < 1e-14, "n={n}: {}", rel_err(&e, &s));
            }
        }
    }

    #[test]
    fn expm_rotation_closed_form() {
        // Large angle exercises the squaring phase.
        for &th in &[0.1f64, 1.0, 3.0, 25.0] {
            let m = DMatrix::from_row_slice(2, 2, &[0.0, -th, th, 0.0]);
            let e = expm(&m).unwrap();
            let want = DMatrix::from_row_slice(2, 2, &[th.cos(), -th.sin(), th.sin(), th.cos()]);
            assert!((&e - &want).amax() < 1e-14 * th.max(1.0), "theta={th}: {e}");
        }
    }

    #[test]
    fn expm_nilpotent_closed_form() {
        // N^3 = 0, so e^N = I + N + N^2/2 exactly.
        let nmat = DMatrix::from_row_slice(3, 3, &[0.0, 2.0, -3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0]);
        let want = DMatrix::<f64>::identity(3, 3) + &nmat + &nmat * &nmat * 0.5;
        let e = expm(&(&nmat * 10.0)).unwrap();
        let want10 = DMatrix::<f64>::identity(3, 3) + &nmat * 10.0 + &nmat * &nmat * 50.0;
        assert!((expm(&nmat).unwrap() - want).amax() < 1e-14);
        assert!(rel_err(&e, &want10) < 1e-14);
    }

    #[test]
    fn expm_diagonal_and_rejects_bad_input() {
        let m = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![-30.0, 0.0, 2.5]));
        let e = expm(&m).unwrap();
        for (i, v) in [-30.0f64, 0.0, 2.5].iter().enumerate() {
            // Elementwise, e^-30 loses ~e^{30/8} ulps to the cancellation in V + U, amplified
            // by the 3 squarings: 1e-13 is the algorithm's accuracy there, not slack.
            let rel = (e[(i, i)] - v.exp()).abs() / v.exp();
            assert!(rel <= 1e-13, "exp({v}): relative error {rel:e}");
        }
        let err = expm(&DMatrix::zeros(2, 3)).unwrap_err().to_string();
        assert!(err.contains("expm") && err.contains("2x3"), "{err}");
        let mut bad = DMatrix::<f64>::zeros(2, 2);
        bad[(1, 0)] = f64::NAN;
        let err = expm(&bad).unwrap_err().to_string();
        assert!(err.contains("(1, 0)") && err.contains("NaN"), "{err}");
    }

    #[test]
    fn c2d_double_integrator_closed_form() {
        let t = 0.01;
        let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let bc = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (a, b) = c2d(&ac, &bc, t).unwrap();
        assert!((&a - DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0])).amax() < 1e-16);
        assert!((&b - DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t])).amax() < 1e-17);
        // The augmented matrix is one Jordan block at 1: the logarithm must still be exact.
        let (ac2, bc2) = d2c(&a, &b, t).unwrap();
        assert!((ac2 - ac).amax() < 1e-12 && (bc2 - bc).amax() < 1e-12);
    }

    #[test]
    fn c2d_scalar_closed_form() {
        // x' = a x + b u: A = e^{aT}, B = (e^{aT} - 1) b / a.
        for &ac in &[-50.0f64, -1.0, 0.3, 7.0] {
            let (a, b) = c2d(
                &DMatrix::from_element(1, 1, ac),
                &DMatrix::from_element(1, 1, 2.0),
                0.1,
            )
            .unwrap();
            let ea = (ac * 0.1).exp();
            assert!((a[(0, 0)] - ea).abs() < 1e-14 * ea);
            assert!((b[(0, 0)] - (ea - 1.0) * 2.0 / ac).abs() < 1e-13 * b[(0, 0)].abs());
        }
    }

    #[test]
    fn c2d_d2c_round_trip_random() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..60 {
            let n = 1 + trial % 5;
            let m = 1 + trial % 2;
            // Shift the spectrum so that both stable and unstable systems appear.
            let shift = if trial % 2 == 0 { -3.0 } else { 1.5 };
            let ac = random_matrix(&mut rng, n, n, 4.0) + DMatrix::<f64>::identity(n, n) * shift;
            let bc = random_matrix(&mut rng, n, m, 2.0);
            let t = [0.001, 0.01, 0.05][trial % 3];
            let (a, b) = c2d(&ac, &bc, t).unwrap();
            let (ac2, bc2) = d2c(&a, &b, t).unwrap();
            assert!(
                rel_err(&ac2, &ac) < 1e-10,
                "trial {trial}: Ac {}",
                rel_err(&ac2, &ac)
            );
            assert!(
                rel_err(&bc2, &bc) < 1e-10,
                "trial {trial}: Bc {}",
                rel_err(&bc2, &bc)
            );
            // And the other direction, from a discrete model.
            let (a3, b3) = c2d(&ac2, &bc2, t).unwrap();
            assert!(rel_err(&a3, &a) < 1e-10 && rel_err(&b3, &b) < 1e-10);
        }
    }

    #[test]
    fn logm_inverts_expm_on_rotations() {
        // Angle below pi: the principal logarithm is the generator itself.
        let th: f64 = 3.0;
        let r = DMatrix::from_row_slice(2, 2, &[th.cos(), -th.sin(), th.sin(), th.cos()]);
        let l = logm(&r).unwrap();
        let want = DMatrix::from_row_slice(2, 2, &[0.0, -th, th, 0.0]);
        assert!((l - want).amax() < 1e-12);
    }

    #[test]
    fn d2c_rejects_negative_real_eigenvalue() {
        let a = DMatrix::from_row_slice(2, 2, &[-0.5, 0.0, 0.0, 0.9]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 1.0]);
        let err = d2c(&a, &b, 0.01).unwrap_err().to_string();
        assert!(
            err.contains("d2c") && err.contains("negative real axis"),
            "{err}"
        );
        let sing = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 0.9]);
        assert!(d2c(&sing, &b, 0.01).is_err());
    }

    #[test]
    fn resample_matches_direct_discretization() {
        let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 20.0, -0.7]);
        let bc = DMatrix::from_row_slice(2, 1, &[0.0, 3.0]);
        let (a10, b10) = c2d(&ac, &bc, 0.01).unwrap();
        let (a5, b5) = c2d(&ac, &bc, 0.005).unwrap();
        let (ar, br) = resample(&a10, &b10, 0.01, 0.005).unwrap();
        assert!(rel_err(&ar, &a5) < 1e-12 && rel_err(&br, &b5) < 1e-12);
        let err = resample(&a10, &b10, 0.01, -1.0).unwrap_err().to_string();
        assert!(err.contains("to_period"), "{err}");
    }
}
