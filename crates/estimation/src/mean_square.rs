//! Mean-square stability (thesis 2.3): condition (2.10) for scalar constant-gain estimators,
//! its vector form through the second-moment recursion, and the critical arrival rate gamma_c
//! of the optimal estimator.

use nalgebra::DMatrix;

use crate::error::EstimationError;
use crate::intermittent::{VectorSystem, mare_step};

/// (1 - gamma) A^2 + gamma (A - KC)^2: the scalar estimator is mean-square stable iff < 1 (2.10).
pub fn scalar_factor(a: f64, a_kc: f64, gamma: f64) -> f64 {
    (1.0 - gamma) * a * a + gamma * a_kc * a_kc
}

/// The arrival rate where (2.10) becomes an equality, (A^2 - 1) / (A^2 - (A-KC)^2); `None` when
/// no rate in (0, 1) separates stable from unstable (|A| <= 1 or |A - KC| >= 1).
pub fn scalar_threshold(a: f64, a_kc: f64) -> Option<f64> {
    if a.abs() > 1.0 && a_kc.abs() < 1.0 {
        Some((a * a - 1.0) / (a * a - a_kc * a_kc))
    } else {
        None
    }
}

/// The spectral radius of (1 - gamma) A (x) A + gamma F (x) F, F = A - KC: the second moment
/// E[e e'] of the constant-gain error stays bounded iff it is < 1.
pub fn vector_radius(a: &DMatrix<f64>, f: &DMatrix<f64>, gamma: f64) -> f64 {
    let m = a.kronecker(a) * (1.0 - gamma) + f.kronecker(f) * gamma;
    m.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// The critical arrival rate of the optimal estimator.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CriticalRate {
    /// 1 - 1/max|lambda(A)|^2: below it no estimator is mean-square stable.
    pub lower_bound: f64,
    /// The smallest rate where the expected (modified) Riccati recursion converges, found by
    /// bisection: above it the optimal estimator is mean-square stable. For scalar systems it
    /// equals the lower bound.
    pub riccati: f64,
}

/// gamma_c of the optimal (Kalman) estimator with intermittent observations.
pub fn critical_rate(sys: &VectorSystem) -> Result<CriticalRate, EstimationError> {
    sys.validate()?;
    let rho = sys
        .a
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    let lower_bound = if rho > 1.0 {
        1.0 - 1.0 / (rho * rho)
    } else {
        0.0
    };
    if rho <= 1.0 {
        return Ok(CriticalRate {
            lower_bound,
            riccati: 0.0,
        });
    }
    let (mut lo, mut hi) = (lower_bound, 1.0);
    if !riccati_converges(sys, hi)? {
        return Err(EstimationError::Numerical(
            "the Riccati recursion diverges with every arrival: is (A, C) detectable?".into(),
        ));
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if riccati_converges(sys, mid)? {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Ok(CriticalRate {
        lower_bound,
        riccati: hi,
    })
}

/// Whether the expected recursion P+ = APA' + Q - g APC'(CPC'+R)^-1 CPA' converges from Q.
fn riccati_converges(sys: &VectorSystem, g: f64) -> Result<bool, EstimationError> {
    let mut p = sys.q.clone();
    let scale = 1.0 + sys.q.trace().abs();
    for _ in 0..20_000 {
        let next = mare_step(sys, &p, g)?;
        let tr = next.trace();
        if !tr.is_finite() || tr > 1e12 * scale {
            return Ok(false);
        }
        let diff = (&next - &p).abs().max();
        p = next;
        if diff <= 1e-11 * (1.0 + p.abs().max()) {
            return Ok(true);
        }
    }
    Ok(false)
}
