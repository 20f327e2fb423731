//! Arrival probabilities P(gamma | P_tx = u) (thesis 6.2): closed forms for two sensors with
//! and without SIC, Monte Carlo, and a numerical integration of (6.17) for any number of
//! sensors.
//!
//! Outcomes are bitmasks (bit i: sensor i's packet decoded); for two sensors index 1 is "10"
//! (sensor 1 only), 2 is "01", 3 is "11".
//!
//! Eq. (6.26), p11 with SIC, is misprinted: its first two terms carry exp(-(l1 + l2) alpha
//! sigma^2) where the integral gives exp(-(l2 + alpha l1) alpha sigma^2) and
//! exp(-(l1 + alpha l2) alpha sigma^2); [`printed_sic_p11`] keeps the printed form so that the
//! tests can show Monte Carlo rejecting it. The printed forms also assume alpha < 1; for
//! alpha >= 1 the simple receiver never decodes both packets and the third SIC term vanishes.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::channel::{Channel, Receiver};
use crate::error::EstimationError;

/// The four outcome probabilities for two sensors, indexed by outcome mask, in closed form.
pub fn closed_form(channel: &Channel, powers: &[f64]) -> Result<[f64; 4], EstimationError> {
    channel.validate()?;
    channel.validate_powers(powers)?;
    if channel.sensors() != 2 {
        return Err(EstimationError::parameter(
            "gains",
            format!(
                "closed forms exist for 2 sensors, not {}",
                channel.sensors()
            ),
        ));
    }
    let (alpha, s2) = (channel.alpha, channel.noise);
    let m = channel.means(powers);
    let p = match (m[0] > 0.0, m[1] > 0.0) {
        (false, false) => [1.0, 0.0, 0.0, 0.0],
        // (6.24)-(6.25): a lone transmitter only fights the noise.
        (true, false) => {
            let q = (-alpha * s2 / m[0]).exp();
            [1.0 - q, q, 0.0, 0.0]
        }
        (false, true) => {
            let q = (-alpha * s2 / m[1]).exp();
            [1.0 - q, 0.0, q, 0.0]
        }
        (true, true) => {
            let (l1, l2) = (1.0 / m[0], 1.0 / m[1]);
            let f1 = l2 / (l2 + alpha * l1);
            let f2 = l1 / (l1 + alpha * l2);
            // P(X1 > alpha (X2 + sigma^2)) and the same for sensor 2.
            let q1 = f1 * (-alpha * l1 * s2).exp();
            let q2 = f2 * (-alpha * l2 * s2).exp();
            let both = if alpha < 1.0 {
                (f1 + f2 - 1.0) * (-(l1 + l2) * alpha * s2 / (1.0 - alpha)).exp()
            } else {
                0.0
            };
            let p00 = 1.0 - q1 - q2 + both;
            match channel.receiver {
                Receiver::Simple => [p00, q1 - both, q2 - both, both],
                Receiver::Sic => {
                    let p10 = q1 * (1.0 - (-alpha * s2 * (l2 + alpha * l1)).exp());
                    let p01 = q2 * (1.0 - (-alpha * s2 * (l1 + alpha * l2)).exp());
                    let mut p11 = q1 * (-alpha * s2 * (l2 + alpha * l1)).exp()
                        + q2 * (-alpha * s2 * (l1 + alpha * l2)).exp();
                    if alpha < 1.0 {
                        p11 += (1.0 - f1 - f2) * (-(l1 + l2) * alpha * s2 / (1.0 - alpha)).exp();
                    }
                    [p00, p10, p01, p11]
                }
            }
        }
    };
    Ok(p)
}

/// Eq. (6.26) exactly as printed (both powers positive, alpha < 1); not the true probability.
pub fn printed_sic_p11(alpha: f64, noise: f64, l1: f64, l2: f64) -> f64 {
    let f1 = l2 / (l2 + alpha * l1);
    let f2 = l1 / (l1 + alpha * l2);
    (f1 * (-l1 * alpha * noise).exp() + f2 * (-l2 * alpha * noise).exp())
        * (-(l1 + l2) * alpha * noise).exp()
        + (1.0 - f1 - f2) * (-(l1 + l2) * alpha * noise / (1.0 - alpha)).exp()
}

/// Outcome counts of `draws` independent fading draws, indexed by outcome mask.
pub fn monte_carlo(
    channel: &Channel,
    powers: &[f64],
    draws: u64,
    seed: u64,
) -> Result<Vec<u64>, EstimationError> {
    channel.validate()?;
    channel.validate_powers(powers)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut counts = vec![0u64; 1 << channel.sensors()];
    for _ in 0..draws {
        counts[channel.sample(powers, &mut rng) as usize] += 1;
    }
    Ok(counts)
}

/// (p_hat - p) / sqrt(p (1 - p) / n) for `count` successes in `n` draws; 0 when p is 0 or 1
/// and the count agrees, infinite when it does not.
pub fn z_score(p: f64, count: u64, n: u64) -> f64 {
    let p_hat = count as f64 / n as f64;
    let var = p * (1.0 - p) / n as f64;
    if var <= 0.0 {
        return if (p_hat - p).abs() < 1e-15 {
            0.0
        } else {
            f64::INFINITY
        };
    }
    (p_hat - p) / var.sqrt()
}

/// Outcome probabilities by numerical integration of (6.17): a midpoint rule with `points`
/// nodes per axis over the fading CDFs of all transmitting sensors but the last, whose
/// integral is exact (the outcome is piecewise constant in its received power, with
/// breakpoints where an SINR crosses alpha or two received powers swap order).
pub fn integrate(
    channel: &Channel,
    powers: &[f64],
    points: usize,
) -> Result<Vec<f64>, EstimationError> {
    channel.validate()?;
    channel.validate_powers(powers)?;
    if points == 0 {
        return Err(EstimationError::parameter("points", "need at least 1"));
    }
    let n = channel.sensors();
    let means = channel.means(powers);
    let active: Vec<usize> = (0..n).filter(|&i| means[i] > 0.0).collect();
    let mut probs = vec![0.0; 1 << n];
    let Some((&last, outer)) = active.split_last() else {
        probs[0] = 1.0;
        return Ok(probs);
    };
    let d = outer.len();
    let cells = points
        .checked_pow(d as u32)
        .filter(|&c| c <= 50_000_000)
        .ok_or_else(|| {
            EstimationError::parameter("points", "too many nodes for this many sensors")
        })?;
    let weight = 1.0 / cells as f64;
    let mut received = vec![0.0; n];
    let mut idx = vec![0usize; d];
    for _ in 0..cells {
        for (j, &i) in outer.iter().enumerate() {
            let u = (idx[j] as f64 + 0.5) / points as f64;
            received[i] = -means[i] * (-u).ln_1p();
        }
        inner(
            channel,
            &mut received,
            last,
            means[last],
            weight,
            &mut probs,
        );
        // Next multi-index.
        for v in idx.iter_mut() {
            *v += 1;
            if *v < points {
                break;
            }
            *v = 0;
        }
    }
    Ok(probs)
}

/// Adds `weight` times the exact distribution of the outcome over sensor `last`'s received
/// power x ~ Exp(mean), the others fixed in `received`.
fn inner(
    channel: &Channel,
    received: &mut [f64],
    last: usize,
    mean: f64,
    weight: f64,
    probs: &mut [f64],
) {
    let n = received.len();
    let (alpha, s2) = (channel.alpha, channel.noise);
    let mut cuts = vec![0.0];
    let others: Vec<usize> = (0..n).filter(|&i| i != last && received[i] > 0.0).collect();
    for &i in &others {
        cuts.push(received[i]);
    }
    // Every threshold x_i = alpha (sum over S + sigma^2) with x_last in the equation, for every
    // subset S of interferers: a superset of the true breakpoints.
    let m = others.len();
    for subset in 0u32..(1 << m) {
        let sum: f64 = (0..m)
            .filter(|b| subset & (1 << b) != 0)
            .map(|b| received[others[b]])
            .sum();
        // x_last decodable against S.
        cuts.push(alpha * (sum + s2));
        // Sensor i decodable against S plus x_last (i not in S).
        for (b, &i) in others.iter().enumerate() {
            if subset & (1 << b) == 0 {
                cuts.push(received[i] / alpha - s2 - sum);
            }
        }
    }
    cuts.retain(|c| *c >= 0.0 && c.is_finite());
    cuts.sort_by(f64::total_cmp);
    cuts.dedup();
    let cdf_tail = |x: f64| (-x / mean).exp();
    for (k, &lo) in cuts.iter().enumerate() {
        let (hi, mid) = match cuts.get(k + 1) {
            Some(&hi) => (hi, 0.5 * (lo + hi)),
            None => (f64::INFINITY, 2.0 * lo + mean),
        };
        let mass = cdf_tail(lo) - if hi.is_finite() { cdf_tail(hi) } else { 0.0 };
        if mass <= 0.0 {
            continue;
        }
        received[last] = mid;
        probs[channel.decode(received) as usize] += weight * mass;
    }
}

/// The marginal arrival probabilities p_i(u) (6.19) from an outcome distribution.
pub fn marginals(probs: &[f64], sensors: usize) -> Vec<f64> {
    (0..sensors)
        .map(|i| {
            probs
                .iter()
                .enumerate()
                .filter(|(mask, _)| mask & (1 << i) != 0)
                .map(|(_, p)| p)
                .sum()
        })
        .collect()
}
