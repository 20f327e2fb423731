//! Thesis 6.2: the closed-form arrival probabilities against Monte Carlo (1e6 draws, 4 sigma)
//! for both receivers, alpha below and above 1; the numerical integration against both.

use estimation::arrivals::{self, closed_form, monte_carlo, printed_sic_p11, z_score};
use estimation::channel::{Channel, Receiver, outcome_label};

const DRAWS: u64 = 1_000_000;

/// (alpha, noise, gains, powers): alpha below and above 1, unequal means, one silent sensor.
fn cases() -> Vec<(f64, f64, Vec<f64>, Vec<f64>)> {
    vec![
        (0.75, 0.1, vec![1.0, 1.0], vec![1.0, 1.0]),
        (0.4, 0.5, vec![1.0, 2.0], vec![0.7, 1.0]),
        (1.5, 0.1, vec![1.0, 1.0], vec![1.0, 0.5]),
        (3.0, 0.05, vec![2.0, 1.0], vec![1.0, 1.0]),
        (0.75, 0.1, vec![1.0, 1.0], vec![1.0, 0.0]),
    ]
}

fn channel(alpha: f64, noise: f64, gains: &[f64], receiver: Receiver) -> Channel {
    Channel {
        alpha,
        noise,
        gains: gains.to_vec(),
        receiver,
    }
}

#[test]
fn closed_forms_match_monte_carlo() {
    for receiver in [Receiver::Simple, Receiver::Sic] {
        for (seed, (alpha, noise, gains, powers)) in cases().into_iter().enumerate() {
            let ch = channel(alpha, noise, &gains, receiver);
            let cf = closed_form(&ch, &powers).unwrap();
            assert!((cf.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{cf:?}");
            assert!(cf.iter().all(|&p| (0.0..=1.0).contains(&p)), "{cf:?}");
            let counts = monte_carlo(&ch, &powers, DRAWS, seed as u64).unwrap();
            for mask in 0..4 {
                let z = z_score(cf[mask], counts[mask], DRAWS);
                println!(
                    "{receiver} alpha {alpha} noise {noise} gains {gains:?} powers {powers:?} {}: closed {:.6} mc {:.6} z {z:+.2}",
                    outcome_label(mask as u32, 2),
                    cf[mask],
                    counts[mask] as f64 / DRAWS as f64
                );
                assert!(
                    z.abs() < 4.0,
                    "{receiver} case {seed} outcome {mask}: z = {z}"
                );
            }
        }
    }
}

#[test]
fn printed_sic_p11_is_rejected_by_monte_carlo() {
    // alpha = 0.75, sigma^2 = 0.1, unit means: the thesis' own example (6.3, 6.6).
    let ch = channel(0.75, 0.1, &[1.0, 1.0], Receiver::Sic);
    let counts = monte_carlo(&ch, &[1.0, 1.0], DRAWS, 11).unwrap();
    let printed = printed_sic_p11(0.75, 0.1, 1.0, 1.0);
    let derived = closed_form(&ch, &[1.0, 1.0]).unwrap()[3];
    let (zp, zd) = (
        z_score(printed, counts[3], DRAWS),
        z_score(derived, counts[3], DRAWS),
    );
    println!("p11 SIC: printed {printed:.6} (z {zp:+.1}), derived {derived:.6} (z {zd:+.2})");
    assert!(zp.abs() > 10.0);
    assert!(zd.abs() < 4.0);
    // The printed set does not even sum to one.
    let cf = closed_form(&ch, &[1.0, 1.0]).unwrap();
    assert!((printed + cf[1] + cf[2] + cf[0] - 1.0).abs() > 1e-3);
}

#[test]
fn integration_matches_the_closed_forms() {
    for receiver in [Receiver::Simple, Receiver::Sic] {
        for (alpha, noise, gains, powers) in cases() {
            let ch = channel(alpha, noise, &gains, receiver);
            let cf = closed_form(&ch, &powers).unwrap();
            let num = arrivals::integrate(&ch, &powers, 4000).unwrap();
            for mask in 0..4 {
                assert!(
                    (cf[mask] - num[mask]).abs() < 2e-4,
                    "{receiver} {alpha}: {cf:?} vs {num:?}"
                );
            }
        }
    }
}

#[test]
fn integration_matches_monte_carlo_for_three_sensors() {
    for receiver in [Receiver::Simple, Receiver::Sic] {
        for (alpha, powers) in [(0.4, [1.0, 0.6, 0.3]), (1.2, [1.0, 1.0, 0.5])] {
            let ch = channel(alpha, 0.1, &[1.0, 1.0, 1.5], receiver);
            let num = arrivals::integrate(&ch, &powers, 1000).unwrap();
            assert!((num.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            let counts = monte_carlo(&ch, &powers, DRAWS, 5).unwrap();
            for mask in 0..8 {
                let z = z_score(num[mask], counts[mask], DRAWS);
                // The outer midpoint rule errs by O(1/nodes) where an outcome region jumps with the outer powers; at 1000 nodes that is below 1 sigma of 1e6 draws.
                assert!(
                    z.abs() < 4.5,
                    "{receiver} {alpha} {}: {} vs {} (z {z})",
                    outcome_label(mask as u32, 3),
                    num[mask],
                    counts[mask]
                );
            }
        }
    }
}

#[test]
fn sic_dominates_and_shares_p00() {
    for (alpha, noise, gains, powers) in cases() {
        let simple =
            closed_form(&channel(alpha, noise, &gains, Receiver::Simple), &powers).unwrap();
        let sic = closed_form(&channel(alpha, noise, &gains, Receiver::Sic), &powers).unwrap();
        // (6.29): nothing decoded is the same event; SIC only adds receptions.
        assert!((simple[0] - sic[0]).abs() < 1e-12);
        assert!(sic[3] >= simple[3] - 1e-12);
        if alpha >= 1.0 {
            assert_eq!(simple[3], 0.0);
        }
    }
}
