//! The tail of the stationary error (thesis 2.2 and 2.4): the Kesten/Goldie equation (2.15)
//! solved numerically, the Hill estimator and a log-log CCDF fit on a simulated run (each with
//! a batch confidence interval), and the comparison against a Gaussian of the same variance.

use serde::Serialize;

use crate::error::EstimationError;
use crate::stats::{Interval, batch_interval, normal_quantile, sorted_quantile};

/// The tail exponent alpha > 0 solving E|F|^alpha = 1 for F = A w.p. 1 - gamma and F = A - KC
/// w.p. gamma, i.e. (1 - gamma)|A|^alpha + gamma|A - KC|^alpha = 1 (2.15), by bisection on
/// the convex function log E|F|^alpha.
///
/// It exists iff the Lyapunov exponent E log|F| is negative and |F| > 1 with positive
/// probability; with A - KC = 0 it is log(1/(1 - gamma)) / log|A|, the r̄ of Proposition 2.1.
pub fn kesten_exponent(a: f64, a_kc: f64, gamma: f64) -> Result<f64, EstimationError> {
    crate::error::check_probability("arrival", gamma)?;
    let lyap = crate::lyapunov::scalar_exponent(a, a_kc, gamma);
    if lyap >= 0.0 {
        return Err(EstimationError::Undefined(format!(
            "no stationary error: the Lyapunov exponent {lyap:.4} is not negative"
        )));
    }
    let big = |x: f64| x.abs() > 1.0;
    let p_big = (if big(a) { 1.0 - gamma } else { 0.0 }) + (if big(a_kc) { gamma } else { 0.0 });
    if p_big <= 0.0 {
        return Err(EstimationError::Undefined(
            "no power-law tail: |F| <= 1 with probability 1 (the error has all moments)".into(),
        ));
    }
    let h = |alpha: f64| log_moment(a, a_kc, gamma, alpha);
    let mut hi = 1.0;
    while h(hi) <= 0.0 {
        hi *= 2.0;
        if hi > 1e6 {
            return Err(EstimationError::Numerical("tail exponent above 1e6".into()));
        }
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        // h < 0 just right of 0 (h'(0) = E log|F| < 0), h convex: one sign change at alpha.
        if h(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// log((1 - gamma)|A|^alpha + gamma|A - KC|^alpha), stable for large alpha.
pub fn log_moment(a: f64, a_kc: f64, gamma: f64, alpha: f64) -> f64 {
    let mut terms = Vec::with_capacity(2);
    if gamma < 1.0 && a != 0.0 {
        terms.push((1.0 - gamma).ln() + alpha * a.abs().ln());
    }
    if gamma > 0.0 && a_kc != 0.0 {
        terms.push(gamma.ln() + alpha * a_kc.abs().ln());
    }
    let m = terms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + terms.iter().map(|t| (t - m).exp()).sum::<f64>().ln()
}

/// The Hill estimate 1 / mean(log x_i - log x_(k+1)) of the tail exponent from the `k` largest
/// of `desc` (sorted descending, at least k + 1 values).
pub fn hill(desc: &[f64], k: usize) -> f64 {
    let base = desc[k].ln();
    let mean = desc[..k].iter().map(|x| x.ln() - base).sum::<f64>() / k as f64;
    1.0 / mean
}

/// The power-law exponent of a least-squares line through the log-log CCDF of the `k` largest
/// of `desc` (sorted descending), the empirical CCDF at the i-th largest being i / n. The line
/// is fitted as log x against log CCDF (exponent = -1 / slope): the CCDF level of an order
/// statistic is known, its value x is the noisy coordinate.
pub fn loglog_slope(desc: &[f64], k: usize) -> f64 {
    let n = desc.len() as f64;
    let pts: Vec<(f64, f64)> = (0..k)
        .map(|i| (desc[i].ln(), ((i + 1) as f64 / n).ln()))
        .collect();
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / k as f64;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / k as f64;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = pts.iter().map(|p| (p.1 - my).powi(2)).sum();
    -syy / sxy
}

/// Tail-exponent estimates from one long run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TailEstimates {
    /// Hill estimate 1 / mean(H_b) over the blocks' mean log-excesses H_b, with the 95 %
    /// interval of mean(H_b) mapped through 1/x (averaging the H_b, not their inverses, keeps
    /// the small-sample bias of 1/H_b out).
    pub hill: Interval,
    /// Log-log CCDF fit, same blocks and order statistics.
    pub loglog: Interval,
    /// Number of blocks the run was cut into.
    pub blocks: usize,
    /// Order statistics used per block.
    pub k_per_block: usize,
}

/// Cuts `errors` into `blocks` consecutive blocks and estimates the exponent of P(|e| > x) on
/// each from its `tail_fraction` largest |e|; the interval is the blocks' Student-t interval,
/// which unlike the i.i.d. formula alpha/sqrt(k) accounts for clustered extremes (a large error
/// decays over several steps).
pub fn estimate(
    errors: &[f64],
    blocks: usize,
    tail_fraction: f64,
) -> Result<TailEstimates, EstimationError> {
    if blocks < 2 {
        return Err(EstimationError::parameter("blocks", "need at least 2"));
    }
    if !(tail_fraction > 0.0 && tail_fraction < 0.5) {
        return Err(EstimationError::parameter(
            "tail_fraction",
            "must lie in (0, 0.5)",
        ));
    }
    let len = errors.len() / blocks;
    let k = (tail_fraction * len as f64).floor() as usize;
    if k < 10 {
        return Err(EstimationError::parameter(
            "steps",
            format!(
                "{} steps leave {k} order statistics per block; need 10",
                errors.len()
            ),
        ));
    }
    let mut hills = Vec::with_capacity(blocks);
    let mut fits = Vec::with_capacity(blocks);
    for b in 0..blocks {
        let mut abs: Vec<f64> = errors[b * len..(b + 1) * len]
            .iter()
            .map(|e| e.abs())
            .collect();
        // Only the k + 1 largest matter: partition, then sort those.
        abs.select_nth_unstable_by(k, |x, y| y.total_cmp(x));
        let top = &mut abs[..=k];
        top.sort_unstable_by(|x, y| y.total_cmp(x));
        if top[k] <= 0.0 {
            return Err(EstimationError::Undefined(
                "the error is zero in the tail".into(),
            ));
        }
        hills.push(1.0 / hill(top, k));
        fits.push(loglog_slope(top, k));
    }
    let h = batch_interval(&hills);
    Ok(TailEstimates {
        hill: Interval {
            estimate: 1.0 / h.estimate,
            lo: if h.hi > 0.0 { 1.0 / h.hi } else { 0.0 },
            hi: if h.lo > 0.0 {
                1.0 / h.lo
            } else {
                f64::INFINITY
            },
        },
        loglog: batch_interval(&fits),
        blocks,
        k_per_block: k,
    })
}

/// The |e| quantile of a run against a Gaussian of the same variance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GaussianComparison {
    /// Exceedance probability p: the quantiles compared are P(|e| > q) = p.
    pub level: f64,
    /// The run's empirical quantile.
    pub empirical: f64,
    /// sigma * Phi^-1(1 - p/2) with sigma^2 the run's mean square.
    pub gaussian: f64,
    /// empirical / gaussian: above 1 the run's tail is heavier at this level.
    pub ratio: f64,
    /// The run's standard deviation (root mean square; the error has zero mean).
    pub sigma: f64,
}

/// Compares the run's P(|e| > q) = `level` quantile with the Gaussian of the same variance.
pub fn gaussian_comparison(
    errors: &[f64],
    level: f64,
) -> Result<GaussianComparison, EstimationError> {
    if !(level > 0.0 && level < 1.0) || errors.len() < (2.0 / level) as usize {
        return Err(EstimationError::parameter(
            "level",
            format!("{level} needs at least {} samples", (2.0 / level).ceil()),
        ));
    }
    let sigma = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_unstable_by(f64::total_cmp);
    let empirical = sorted_quantile(&abs, 1.0 - level);
    let gaussian = sigma * normal_quantile(1.0 - level / 2.0);
    Ok(GaussianComparison {
        level,
        empirical,
        gaussian,
        ratio: empirical / gaussian,
        sigma,
    })
}
