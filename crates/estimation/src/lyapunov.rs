//! The Lyapunov exponent of the error recursion e(t+1) = F_t e(t) + Z_t with
//! F_t = A - gamma_t K C (thesis 2.3): exact for scalar systems (Theorem 2.2), the bound mu of
//! condition (2.9), and a product-of-random-matrices estimate with a confidence interval for
//! vector systems.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::EstimationError;
use crate::intermittent::Arrivals;
use crate::stats::{Interval, batch_interval};

/// The exact Lyapunov exponent of a scalar system, (1 - gamma) log|A| + gamma log|A - KC|
/// (Theorem 2.2: lambda = mu when n = 1); minus infinity when A - KC = 0 and gamma > 0.
pub fn scalar_exponent(a: f64, a_kc: f64, gamma: f64) -> f64 {
    let open = if gamma < 1.0 {
        (1.0 - gamma) * a.abs().ln()
    } else {
        0.0
    };
    let closed = if gamma > 0.0 {
        gamma * a_kc.abs().ln()
    } else {
        0.0
    };
    open + closed
}

/// The arrival rate where the scalar exponent crosses zero, gamma = log|A| / (log|A| -
/// log|A-KC|); `None` when no rate in (0, 1) separates the signs (|A| <= 1 or |A - KC| >= 1).
pub fn scalar_threshold(a: f64, a_kc: f64) -> Option<f64> {
    let (la, lf) = (a.abs().ln(), a_kc.abs().ln());
    if la > 0.0 && lf < 0.0 {
        Some(la / (la - lf))
    } else {
        None
    }
}

/// The upper bound mu = (1 - gamma) log||A|| + gamma log||A - KC|| of condition (2.9)
/// (spectral norms).
pub fn norm_bound(a: &DMatrix<f64>, f: &DMatrix<f64>, gamma: f64) -> f64 {
    let na = a.clone().svd(false, false).singular_values.max();
    let nf = f.clone().svd(false, false).singular_values.max();
    scalar_exponent(na, nf, gamma)
}

/// Estimates lim (1/t) log ||F_t ... F_1 v|| over `blocks` consecutive blocks of `steps_per_block`
/// steps each (the vector renormalized every step), with the 95 % interval of the block means.
pub fn vector_exponent(
    a: &DMatrix<f64>,
    f: &DMatrix<f64>,
    arrivals: Arrivals<'_>,
    blocks: usize,
    steps_per_block: usize,
    seed: u64,
) -> Result<Interval, EstimationError> {
    arrivals.validate()?;
    let n = a.nrows();
    if !a.is_square() || f.shape() != a.shape() || n == 0 {
        return Err(EstimationError::Dimension(format!(
            "A {:?} and A - KC {:?}",
            a.shape(),
            f.shape()
        )));
    }
    if blocks < 2 || steps_per_block == 0 {
        return Err(EstimationError::parameter(
            "blocks",
            "need at least 2 blocks of 1 step",
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A generic start: the all-ones direction is not an eigenvector of a typical pair.
    let mut v = DVector::<f64>::from_fn(n, |i, _| 1.0 + 0.1 * i as f64).normalize();
    let mut means = Vec::with_capacity(blocks);
    let mut t = 0usize;
    for _ in 0..blocks {
        let mut sum = 0.0;
        for _ in 0..steps_per_block {
            let m = if arrivals_at(&arrivals, t, &mut rng) {
                f
            } else {
                a
            };
            v = m * &v;
            let norm = v.norm();
            if norm == 0.0 || !norm.is_finite() {
                // A nilpotent product (e.g. A - KC = 0 in the scalar case): exponent -inf.
                return Ok(Interval {
                    estimate: f64::NEG_INFINITY,
                    lo: f64::NEG_INFINITY,
                    hi: f64::NEG_INFINITY,
                });
            }
            sum += norm.ln();
            v /= norm;
            t += 1;
        }
        means.push(sum / steps_per_block as f64);
    }
    Ok(batch_interval(&means))
}

fn arrivals_at(arrivals: &Arrivals<'_>, t: usize, rng: &mut ChaCha8Rng) -> bool {
    use rand::Rng;
    match arrivals {
        Arrivals::Bernoulli(g) => rng.random::<f64>() < *g,
        Arrivals::Sequence(s) => s[t % s.len()],
    }
}
