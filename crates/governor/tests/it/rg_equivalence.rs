//! The fast Reference Reset step (cheap bounds, exact dynamic program only where it decides)
//! takes exactly the decisions of the reference evaluations: brute-force enumeration over all
//! arrival patterns for short blackouts, the dynamic program on every row for long ones.

use std::sync::Arc;

use governor::rg::{ReferenceReset, RgDesign, RgOptions, WorstCase};
use governor::{Controller, MoasOptions};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wire::{Command, Downlink};

fn design(name: &str) -> Arc<RgDesign> {
    let model = builtin::model(name, Loop::PreStabilized, None).unwrap();
    RgDesign::new(
        model,
        &MoasOptions {
            exact_blackouts: 20,
            ..Default::default()
        },
    )
    .unwrap()
}

/// Runs `starts` random starts (near an equilibrium of a random input, with a random
/// reference) through a blackout of `steps` steps with the lazy evaluation and with
/// `reference`; asserts equal decisions and returns how many were real inputs.
fn compare(
    design: &Arc<RgDesign>,
    seed: u64,
    starts: usize,
    steps: u64,
    reference: WorstCase,
) -> usize {
    let m = &design.model;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut inputs_sent = 0;
    for _ in 0..starts {
        let u0 = rng.random_range(-30.0..30.0);
        let xs = m.equilibrium(&DVector::from_element(1, u0)).unwrap();
        let x0: Vec<f64> = xs
            .iter()
            .map(|v| v + rng.random_range(-0.01..0.01) * (1.0 + v.abs()))
            .collect();
        let initial = Downlink {
            step: 0,
            x: x0,
            u: vec![u0],
            s: vec![],
        };
        let r = vec![u0 + rng.random_range(-200.0..200.0)];
        let opts = |w| RgOptions {
            max_blackout: steps as usize,
            worst_case: w,
        };
        let mut fast =
            ReferenceReset::new(design.clone(), &initial, opts(WorstCase::DynamicProgram)).unwrap();
        let mut slow = ReferenceReset::new(design.clone(), &initial, opts(reference)).unwrap();
        for t in 1..=steps {
            let (a, b) = (fast.compute(t, None, &r), slow.compute(t, None, &r));
            match (&a, &b) {
                (Command::Input(x), Command::Input(y)) => {
                    assert!(
                        (x[0] - y[0]).abs() <= 1e-9 * (1.0 + y[0].abs()),
                        "{}: t={t}: {a:?} vs {b:?}",
                        m.name
                    );
                    inputs_sent += 1;
                }
                (Command::Empty, Command::Empty) => {}
                _ => panic!("{}: t={t}: {a:?} vs {b:?}", m.name),
            }
        }
    }
    inputs_sent
}

#[test]
fn lazy_dynamic_program_decides_like_brute_force() {
    for name in ["segway", "double-integrator"] {
        let sent = compare(&design(name), 42, 60, 12, WorstCase::BruteForce);
        // Enough real decisions, not only empty packets.
        assert!(sent > 100, "{name}: only {sent} inputs");
    }
}

#[test]
fn lazy_evaluation_equals_every_row_exact_on_long_blackouts() {
    // Past the recent steps the cheap bounds use block norm bounds for old steps.
    let sent = compare(&design("segway"), 7, 6, 120, WorstCase::FullDynamicProgram);
    assert!(sent > 100, "only {sent} inputs");
}
