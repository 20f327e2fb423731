//! Reference Governor safety under EVERY uplink arrival pattern of short downlink blackouts.
//!
//! From several states along a constrained transient, the downlink goes dark for i = 1..=10
//! steps while the uplink follows each of its 2^i arrival patterns; the disturbance sits on a
//! vertex of W at every step. No pattern may produce a constraint violation, and when the
//! blackout ends Prop. 3.1's certificate must hold: (A x + B u, u) ∈ Õ∞(0) for the reported
//! (x, u), which by the MOAS (checked against its definition in governor's tests) covers the
//! whole infinite future under a held input. The actuators carry their admissibility monitor,
//! which must refuse none of the governors' commands.

use std::sync::Arc;

use actuator::{Integrator, Monitor, SmartActuator, ZeroOrderHold};
use governor::rg::{AdditiveUpdate, ReferenceReset, RgDesign, RgOptions};
use governor::{Controller, MoasOptions};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safeloop_tests::{ClosedLoop, certificate_holds};

/// A vertex of W = Bw[-1,1]^d.
fn vertex(rng: &mut ChaCha8Rng, d: usize) -> DVector<f64> {
    DVector::from_fn(d, |_, _| if rng.random_bool(0.5) { 1.0 } else { -1.0 })
}

fn exhaust<C, A>(design: &Arc<RgDesign>, start: &ClosedLoop<C, A>, label: &str) -> (usize, f64)
where
    C: Controller + Clone,
    A: SmartActuator + Clone,
{
    let mut runs = 0;
    let mut worst = f64::NEG_INFINITY;
    let d = start.model.bw.ncols();
    for i in 1..=10usize {
        for pattern in 0u32..(1 << i) {
            let mut lp = start.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(pattern as u64 ^ ((i as u64) << 32));
            // The next computation receives a packet; then the downlink is dark for i steps
            // while the uplink follows `pattern`.
            lp.step(true, true, &vertex(&mut rng, d));
            for j in 0..i {
                lp.step(false, pattern & (1 << j) != 0, &vertex(&mut rng, d));
            }
            // The blackout ends: the next computation receives the packet of the last step.
            assert!(
                certificate_holds(design, &lp.last),
                "{label}: i = {i}, pattern {pattern:0i$b}: Prop. 3.1 certificate fails"
            );
            for _ in 0..25 {
                lp.step(true, true, &vertex(&mut rng, d));
            }
            assert!(
                lp.worst_excess <= 1e-9,
                "{label}: i = {i}, pattern {pattern:0i$b}: violation {}",
                lp.worst_excess
            );
            // The actuator's monitor never refuses a correct governor's command.
            assert_eq!(
                lp.inadmissible(),
                0,
                "{label}: i = {i}, pattern {pattern:0i$b}: the monitor refused a command"
            );
            worst = worst.max(lp.worst_excess);
            runs += 1;
        }
    }
    (runs, worst)
}

/// The actuator-side admissibility monitor of the design.
fn monitor(design: &RgDesign) -> Monitor {
    Monitor::new(&governor::monitor::rg_set(design)).unwrap()
}

/// States along a transient: the loop runs on a perfect channel for `pre[k]` steps first.
fn starts<C, A>(mut lp: ClosedLoop<C, A>, pre: &[usize]) -> Vec<ClosedLoop<C, A>>
where
    C: Controller + Clone,
    A: SmartActuator + Clone,
{
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let d = lp.model.bw.ncols();
    let mut out = Vec::new();
    for &p in pre {
        while (lp.t as usize) < p {
            lp.step(true, true, &vertex(&mut rng, d));
        }
        out.push(lp.clone());
    }
    out
}

fn run_plant(name: &str, reference: f64, pre: &[usize]) {
    let model = builtin::model(name, Loop::PreStabilized, None).unwrap();
    let d = RgDesign::new(
        model,
        &MoasOptions {
            exact_blackouts: 12,
            ..Default::default()
        },
    )
    .unwrap();
    let model = Arc::new(d.model.clone());
    let r = model
        .reference_to_input(&DVector::from_element(1, reference))
        .unwrap()
        .as_slice()
        .to_vec();
    let opts = RgOptions {
        max_blackout: 20,
        ..Default::default()
    };
    let initial = wire::Downlink {
        step: 0,
        x: vec![0.0; model.n()],
        u: vec![0.0; model.m()],
        s: vec![],
    };
    let mut total = 0;
    let rr = ClosedLoop::at_rest(
        model.clone(),
        ReferenceReset::new(d.clone(), &initial, opts.clone()).unwrap(),
        ZeroOrderHold::monitored(initial.u.clone(), Some(monitor(&d))).unwrap(),
        r.clone(),
    );
    for (k, s) in starts(rr, pre).iter().enumerate() {
        let (runs, worst) = exhaust(&d, s, &format!("{name} rg-rr start {k}"));
        total += runs;
        println!("{name} rg-rr start {k}: {runs} patterns, worst excess {worst:.3e}");
    }
    let au = ClosedLoop::at_rest(
        model.clone(),
        AdditiveUpdate::new(d.clone(), &initial, opts).unwrap(),
        Integrator::monitored(initial.u.clone(), Some(monitor(&d))).unwrap(),
        r,
    );
    for (k, s) in starts(au, pre).iter().enumerate() {
        let (runs, worst) = exhaust(&d, s, &format!("{name} rg-au start {k}"));
        total += runs;
        println!("{name} rg-au start {k}: {runs} patterns, worst excess {worst:.3e}");
    }
    assert_eq!(total, 2 * pre.len() * 2046);
}

#[test]
fn segway_survives_every_uplink_pattern_of_blackouts_up_to_10() {
    // 5 m step: tilt and voltage limits are active from the first steps.
    run_plant("segway", 5.0, &[0, 3, 40, 300]);
}

#[test]
fn double_integrator_survives_every_uplink_pattern_of_blackouts_up_to_10() {
    // A far target makes the velocity limit bind.
    run_plant("double-integrator", 40.0, &[0, 5, 60, 250]);
}
