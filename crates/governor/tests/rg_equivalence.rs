//! The fast Reference Reset step (cheap bounds, exact dynamic program only where it decides)
//! takes exactly the decisions of brute-force enumeration over all arrival patterns.

use governor::rg::{ReferenceReset, RgDesign, RgOptions, WorstCase};
use governor::{Controller, MoasOptions};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wire::{Command, Downlink};

#[test]
fn lazy_dynamic_program_decides_like_brute_force() {
    for name in ["segway", "double-integrator"] {
        let model = builtin::model(name, Loop::PreStabilized, None).unwrap();
        let design = RgDesign::new(
            model,
            &MoasOptions {
                exact_blackouts: 12,
                ..Default::default()
            },
        )
        .unwrap();
        let m = &design.model;
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut compared = 0;
        let mut inputs_sent = 0;
        for _ in 0..60 {
            // A random admissible-looking start: near an equilibrium of a random input.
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
            let mk = |w| {
                ReferenceReset::new(
                    design.clone(),
                    &initial,
                    RgOptions {
                        max_blackout: 12,
                        worst_case: w,
                    },
                )
                .unwrap()
            };
            let (mut fast, mut slow) = (mk(WorstCase::DynamicProgram), mk(WorstCase::BruteForce));
            for t in 1..=12u64 {
                let (a, b) = (fast.compute(t, None, &r), slow.compute(t, None, &r));
                match (&a, &b) {
                    (Command::Input(x), Command::Input(y)) => {
                        assert!(
                            (x[0] - y[0]).abs() <= 1e-9 * (1.0 + y[0].abs()),
                            "{name} t={t}: {a:?} vs {b:?}"
                        );
                        inputs_sent += 1;
                    }
                    (Command::Empty, Command::Empty) => {}
                    _ => panic!("{name} t={t}: {a:?} vs {b:?}"),
                }
                compared += 1;
            }
        }
        assert_eq!(compared, 720);
        // Enough real decisions, not only empty packets.
        assert!(inputs_sent > 100, "{name}: only {inputs_sent} inputs");
    }
}

#[test]
fn lazy_evaluation_equals_every_row_exact_on_long_blackouts() {
    // Past LAZY_EXACT_STEPS the cheap bounds use norm bounds for old steps; the decisions must
    // still be those of the full dynamic program on every row.
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let design = RgDesign::new(
        model,
        &MoasOptions {
            exact_blackouts: 20,
            ..Default::default()
        },
    )
    .unwrap();
    let m = &design.model;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut inputs_sent = 0;
    for _ in 0..6 {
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
        let mk = |w| {
            ReferenceReset::new(
                design.clone(),
                &initial,
                RgOptions {
                    max_blackout: 200,
                    worst_case: w,
                },
            )
            .unwrap()
        };
        let (mut fast, mut full) = (
            mk(WorstCase::DynamicProgram),
            mk(WorstCase::FullDynamicProgram),
        );
        for t in 1..=120u64 {
            let (a, b) = (fast.compute(t, None, &r), full.compute(t, None, &r));
            match (&a, &b) {
                (Command::Input(x), Command::Input(y)) => {
                    assert!(
                        (x[0] - y[0]).abs() <= 1e-9 * (1.0 + y[0].abs()),
                        "t={t}: {a:?} vs {b:?}"
                    );
                    inputs_sent += 1;
                }
                (Command::Empty, Command::Empty) => {}
                _ => panic!("t={t}: {a:?} vs {b:?}"),
            }
        }
    }
    assert!(inputs_sent > 100, "only {inputs_sent} inputs");
}

#[test]
#[ignore]
fn print_exact_rows() {
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let design = RgDesign::new(model, &MoasOptions::default()).unwrap();
    let r = vec![5.0 / 0.034];
    let initial = Downlink {
        step: 0,
        x: vec![0.0; 4],
        u: vec![0.0],
        s: vec![],
    };
    let mut rr = ReferenceReset::new(
        design.clone(),
        &initial,
        RgOptions {
            max_blackout: 2000,
            ..Default::default()
        },
    )
    .unwrap();
    let mut last = 0;
    for t in 1..=1001u64 {
        rr.compute(t, None, &r);
        if [5u64, 17, 65, 257, 1001].contains(&t) {
            let d = rr.diagnostics();
            println!(
                "i={} exact rows this step {} of {}",
                t - 1,
                d.exact_rows - last,
                design.moas.set((t - 1) as usize).rows()
            );
        }
        last = rr.diagnostics().exact_rows;
    }
}
