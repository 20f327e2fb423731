//! Empirical arrival rates against theory over 1e6 steps.

use crate::common::{mean, take};
use netem::{ChannelSpec, Link};

const N: usize = 1_000_000;
const T: f64 = 0.005;

fn run(spec: &str, seed: u64, link: Link, n: usize) -> Vec<bool> {
    let spec: ChannelSpec = spec.parse().expect("spec parses");
    let mut p = spec.build(link, seed, T).expect("spec builds");
    take(p.as_mut(), n)
}

#[test]
fn bernoulli_rate_within_4_sigma() {
    for (p, seed) in [(0.2, 1), (0.6, 2), (0.95, 3)] {
        for link in Link::ALL {
            let m = mean(&run(&format!("bernoulli:{p}"), seed, link, N));
            let sigma = (p * (1.0 - p) / N as f64).sqrt();
            assert!(
                (m - p).abs() < 4.0 * sigma,
                "p={p} {link}: empirical {m}, 4 sigma = {}",
                4.0 * sigma
            );
        }
    }
}

#[test]
fn bernoulli_extremes_are_exact() {
    assert!(
        run("bernoulli:1", 5, Link::Uplink, 10_000)
            .iter()
            .all(|&a| a)
    );
    assert!(
        run("bernoulli:0", 5, Link::Uplink, 10_000)
            .iter()
            .all(|&a| !a)
    );
    assert!(run("perfect", 5, Link::Downlink, 10_000).iter().all(|&a| a));
}

#[test]
fn piecewise_rate_per_segment_within_4_sigma() {
    // Two segments of N/2 steps each at T = 5 ms: the switch is at 2500 s.
    let v = run("piecewise:0.9@0,0.3@2500", 11, Link::Downlink, N);
    for (p, part) in [(0.9, &v[..N / 2]), (0.3, &v[N / 2..])] {
        let m = mean(part);
        let sigma = (p * (1.0 - p) / part.len() as f64).sqrt();
        assert!((m - p).abs() < 4.0 * sigma, "segment p={p}: empirical {m}");
    }
}

#[test]
fn piecewise_switches_at_the_right_step() {
    // 0.1 s = step 20 and 0.2 s = step 40 at T = 5 ms, despite 0.1 / 0.005 rounding.
    let v = run("piecewise:1@0,0@0.1,1@0.2", 0, Link::Uplink, 60);
    assert!(v[..20].iter().all(|&a| a));
    assert!(v[20..40].iter().all(|&a| !a));
    assert!(v[40..].iter().all(|&a| a));
}

/// The Gilbert-Elliott draws are correlated, so the i.i.d. sigma would be too small.
/// The bound used is the exact asymptotic variance of the mean of a stationary
/// two-state chain: with pi_g = r/(p+r), pi_b = p/(p+r), mu the steady-state arrival
/// rate and lambda = 1 - p - r the chain's second eigenvalue,
///   Cov(Y_t, Y_{t+j}) = (k-h)^2 pi_g pi_b lambda^j  (j >= 1),
///   n Var(mean) -> mu (1 - mu) + 2 (k-h)^2 pi_g pi_b lambda / (1 - lambda).
/// The process starts in its stationary law, so the mean is unbiased from step 0.
/// A batch-means estimate (100 batches of 1e4 steps, each >> the 1/(p+r) ~ 5-step
/// correlation time) is checked to agree with that variance within a factor of 2.
#[test]
fn gilbert_elliott_steady_state_within_4_sigma() {
    for (p, r, h, k, seed) in [
        (0.02, 0.2, 0.1, 0.97, 21u64),
        (0.1, 0.3, 0.0, 1.0, 22),
        (0.3, 0.1, 0.4, 0.9, 23),
    ] {
        let spec = ChannelSpec::GilbertElliott { p, r, h, k };
        let mu = spec.mean_arrival().expect("GE has a mean");
        assert!((mu - (r * k + p * h) / (p + r)).abs() < 1e-15);
        let (pg, pb, lambda) = (r / (p + r), p / (p + r), 1.0 - p - r);
        let asym = mu * (1.0 - mu) + 2.0 * (k - h).powi(2) * pg * pb * lambda / (1.0 - lambda);
        let sigma = (asym / N as f64).sqrt();

        for link in Link::ALL {
            let v = run(&spec.to_string(), seed, link, N);
            let m = mean(&v);
            assert!(
                (m - mu).abs() < 4.0 * sigma,
                "GE {spec} {link}: empirical {m}, theory {mu}, 4 sigma {}",
                4.0 * sigma
            );

            let batches: Vec<f64> = v.chunks(N / 100).map(mean).collect();
            let bm = batches.iter().sum::<f64>() / batches.len() as f64;
            let s2 =
                batches.iter().map(|b| (b - bm).powi(2)).sum::<f64>() / (batches.len() - 1) as f64;
            let bm_asym = s2 * (N / 100) as f64;
            assert!(
                bm_asym > asym / 2.0 && bm_asym < asym * 2.0,
                "batch-means variance {bm_asym} vs theory {asym}"
            );
        }
    }
}

#[test]
fn links_are_independent_streams() {
    // Correlation of the two links' Bernoulli(0.5) flags over 1e5 steps ~ N(0, 1/n).
    let n = 100_000;
    let up = run("bernoulli:0.5", 9, Link::Uplink, n);
    let dn = run("bernoulli:0.5", 9, Link::Downlink, n);
    let both = up.iter().zip(&dn).filter(|(a, b)| **a && **b).count() as f64 / n as f64;
    let cov = both - mean(&up) * mean(&dn);
    let corr = cov / 0.25;
    assert!(corr.abs() < 4.0 / (n as f64).sqrt(), "correlation {corr}");
}
