//! The per-agent monitor (`multi::monitor`): it accepts every input a correct controller makes
//! its agent apply, an input it accepts keeps the block's own constraints under a held input
//! (checked on the builtin Segway model, independently of the block extraction), and a restart
//! far from the configured u0 is refused.

use actuator::Monitor;
use multi::closed_loop::run;
use multi::monitor::agent_set;
use multi::{LinkSpecs, RunConfig, Strategy};
use nalgebra::DVector;
use netem::channel::ChannelSpec;
use plant::disturbance::DisturbanceMode;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common;

fn monitors(design: &multi::MultiDesign) -> Vec<Monitor> {
    (0..design.system.n_actuators())
        .map(|i| {
            Monitor::new(&agent_set(&design.system, i, design.options.epsilon).unwrap()).unwrap()
        })
        .collect()
}

#[test]
fn agent_monitors_accept_every_input_of_lossy_runs() {
    let t0 = std::time::Instant::now();
    // segway-pair only: the line's design alone costs most of a test's time budget.
    let runs: [(_, bool, &[(u64, f64)]); 1] =
        [(common::pair(), false, &[(1, 0.5), (2, 0.2), (3, 0.9)])];
    for (design, colouring, seeds) in runs {
        let sys = &design.system;
        let mons = monitors(&design);
        for &(seed, p) in seeds {
            let cfg = RunConfig {
                steps: 400,
                seed,
                reference: "step:1".parse().unwrap(),
                disturbance: DisturbanceMode::None,
                links: LinkSpecs::uniform(&ChannelSpec::Bernoulli { p }, sys.n_actuators()),
                record: true,
            };
            let r = run(&design, Strategy::RgMulti { colouring }, &cfg).unwrap();
            assert_eq!(r.stats.violations, 0);
            let mut moved = 0;
            for rec in &r.records {
                for (i, mon) in mons.iter().enumerate() {
                    let (rows, cols) = (sys.sensors[i].clone(), sys.actuators[i].clone());
                    let (x, u) = (&rec.x[rows], &rec.u[cols]);
                    assert!(
                        mon.admits(x, u),
                        "{} seed {seed}: agent {i} at step {} refuses its own input {u:?} at {x:?}",
                        sys.name,
                        rec.t
                    );
                    moved += usize::from(u[0].abs() > 1.0);
                }
            }
            // The run went somewhere: the inputs checked are not all at rest.
            assert!(moved > 100, "{}: only {moved} inputs away from 0", sys.name);
        }
    }
    assert!(t0.elapsed().as_secs() < 20);
}

#[test]
fn an_accepted_input_keeps_the_block_constraints_while_held() {
    let design = common::pair();
    let mon = &monitors(&design)[0];
    // The A.2 pre-stabilized Segway as the plant crate builds it, not the block extraction.
    let model = plant::builtin::model("segway", plant::Loop::PreStabilized, Some(0.01)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut accepted, mut refused) = (0, 0);
    for _ in 0..400 {
        let x: Vec<f64> = [30.0, 0.05, 0.5, 0.3]
            .iter()
            .map(|s| rng.random_range(-1.0..=1.0) * s)
            .collect();
        let v = [x[0] + rng.random_range(-4.0..=4.0)];
        if !mon.admits(&x, &v) {
            refused += 1;
            continue;
        }
        accepted += 1;
        let (mut xs, u) = (
            DVector::from_column_slice(&x),
            DVector::from_column_slice(&v),
        );
        for k in 0..3000 {
            let y = &model.c * &xs + &model.d * &u;
            let hy = &model.h * y;
            for (q, (l, h)) in hy.iter().zip(model.h_rhs.iter()).enumerate() {
                assert!(
                    *l <= h + 1e-7,
                    "x {x:?} v {v:?}: row {q} at step {k}: {l} > {h}"
                );
            }
            xs = &model.a * &xs + &model.b * &u;
        }
    }
    // The sample straddles the boundary of M_1.
    assert!(
        accepted >= 20 && refused >= 20,
        "{accepted} accepted, {refused} refused"
    );
}

#[test]
fn a_restart_with_the_setup_u0_far_from_the_plant_is_refused() {
    let design = common::pair();
    let sys = &design.system;
    let mon = &monitors(&design)[0];
    // Agent 1 at rest at 1 m: its steady state under the input of 1 m.
    let r = sys.reference_to_input(&[1.0]).unwrap();
    let model = &sys.model;
    let (mut x, u) = (DVector::zeros(model.n()), r.clone());
    for _ in 0..5000 {
        x = &model.a * &x + &model.b * &u;
    }
    let x1 = &x.as_slice()[0..4];
    assert!(mon.admits(x1, &[r[0]]), "holding 1 m at 1 m is refused");
    assert!(!mon.admits(x1, &[0.0]), "u0 = 0 at 1 m is accepted");
    assert!(!mon.admits(x1, &[f64::NAN]));
}
