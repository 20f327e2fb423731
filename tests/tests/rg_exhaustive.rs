//! Reference Governor safety under EVERY uplink arrival pattern of short downlink blackouts.
//!
//! From several states along a constrained transient, the downlink goes dark for i = 1..=10
//! steps while the uplink follows each of its 2^i arrival patterns; the disturbance sits on a
//! vertex of W at every step. No pattern may produce a constraint violation, and when the
//! blackout ends Prop. 3.1's certificate must hold: (A x + B u, u) ∈ Õ∞(0) for the reported
//! (x, u), which by the MOAS (checked against its definition in governor's tests) covers the
//! whole infinite future under a held input.
//!
//! The loop below is the timing model of docs/architecture.md, written out so that arrival
//! patterns can be imposed step by step and the state machines cloned at a branch point.

use std::sync::Arc;

use actuator::{Integrator, SmartActuator, ZeroOrderHold};
use governor::rg::{AdditiveUpdate, ReferenceReset, RgDesign, RgOptions};
use governor::{Controller, MoasOptions};
use nalgebra::DVector;
use plant::LinearModel;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wire::{Downlink, Uplink};

#[derive(Clone)]
struct ClosedLoop<C: Controller + Clone, A: SmartActuator + Clone> {
    model: Arc<LinearModel>,
    ctrl: C,
    act: A,
    x: DVector<f64>,
    t: u64,
    last: Downlink,
    r: Vec<f64>,
    rng: ChaCha8Rng,
    worst_excess: f64,
}

impl<C: Controller + Clone, A: SmartActuator + Clone> ClosedLoop<C, A> {
    /// One step: the controller computes step t from the downlink of t-1 if `gamma_prev`, the
    /// uplink packet arrives if `theta`, the actuator applies, the true output is checked.
    fn step(&mut self, gamma_prev: bool, theta: bool) {
        self.t += 1;
        let t = self.t;
        let cmd = self
            .ctrl
            .compute(t, gamma_prev.then_some(&self.last), &self.r);
        let up = Uplink {
            step: t,
            command: cmd,
        };
        let u = DVector::from_vec(self.act.apply(t, theta.then_some(&up), self.x.as_slice()));
        let y = self.model.output(&self.x, &u);
        let excess = (&self.model.h * y - &self.model.h_rhs).max();
        self.worst_excess = self.worst_excess.max(excess);
        self.last = Downlink {
            step: t,
            x: self.x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s: vec![],
        };
        // A vertex of W = Bw[-1,1]^d at every step.
        let w = DVector::from_fn(self.model.bw.ncols(), |_, _| {
            if self.rng.random_bool(0.5) { 1.0 } else { -1.0 }
        });
        self.x = &self.model.a * &self.x + &self.model.b * &u + &self.model.bw * w;
    }
}

fn certificate_holds(design: &RgDesign, last: &Downlink) -> bool {
    let m = &design.model;
    let x = DVector::from_column_slice(&last.x);
    let u = DVector::from_column_slice(&last.u);
    let x_hat = &m.a * x + &m.b * &u;
    let z = DVector::from_iterator(m.n() + m.m(), x_hat.iter().chain(u.iter()).copied());
    design.moas.set(0).poly.contains(&z, 1e-9)
}

fn exhaust<C, A>(design: &Arc<RgDesign>, start: ClosedLoop<C, A>, label: &str) -> (usize, f64)
where
    C: Controller + Clone,
    A: SmartActuator + Clone,
{
    let mut runs = 0;
    let mut worst = f64::NEG_INFINITY;
    for i in 1..=10usize {
        for pattern in 0u32..(1 << i) {
            let mut lp = start.clone();
            lp.rng = ChaCha8Rng::seed_from_u64(pattern as u64 ^ ((i as u64) << 32));
            // The packet of step t0 reaches the controller; those of t0+1..t0+i-1 and t0 are
            // lost after it: computations t0+2..=t0+i+1 see nothing.
            lp.step(true, true);
            for j in 0..i {
                lp.step(false, pattern & (1 << j) != 0);
            }
            // The blackout ends: the next computation receives the packet of the last step.
            assert!(
                certificate_holds(design, &lp.last),
                "{label}: i = {i}, pattern {pattern:0i$b}: Prop. 3.1 certificate fails"
            );
            for _ in 0..25 {
                lp.step(true, true);
            }
            assert!(
                lp.worst_excess <= 1e-9,
                "{label}: i = {i}, pattern {pattern:0i$b}: violation {}",
                lp.worst_excess
            );
            worst = worst.max(lp.worst_excess);
            runs += 1;
        }
    }
    (runs, worst)
}

fn design(name: &str) -> Arc<RgDesign> {
    let model = builtin::model(name, Loop::PreStabilized, None).unwrap();
    RgDesign::new(
        model,
        &MoasOptions {
            exact_blackouts: 12,
            ..Default::default()
        },
    )
    .unwrap()
}

/// States along a transient: the loop runs on a perfect channel for `pre` steps first.
fn starts<C, A>(base: ClosedLoop<C, A>, pre: &[usize]) -> Vec<ClosedLoop<C, A>>
where
    C: Controller + Clone,
    A: SmartActuator + Clone,
{
    let mut out = Vec::new();
    let mut lp = base;
    let mut done = 0;
    for &p in pre {
        while done < p {
            lp.step(true, true);
            done += 1;
        }
        out.push(lp.clone());
    }
    out
}

fn run_plant(name: &str, reference: f64, pre: &[usize]) {
    let d = design(name);
    let model = Arc::new(d.model.clone());
    let r = model
        .reference_to_input(&DVector::from_element(1, reference))
        .unwrap()
        .as_slice()
        .to_vec();
    let initial = Downlink {
        step: 0,
        x: vec![0.0; model.n()],
        u: vec![0.0; model.m()],
        s: vec![],
    };
    let opts = RgOptions {
        max_blackout: 20,
        ..Default::default()
    };
    let mk = |ctrl_seed: u64| ChaCha8Rng::seed_from_u64(ctrl_seed);

    let rr = ClosedLoop {
        model: model.clone(),
        ctrl: ReferenceReset::new(d.clone(), &initial, opts.clone()).unwrap(),
        act: ZeroOrderHold::new(initial.u.clone()).unwrap(),
        x: DVector::zeros(model.n()),
        t: 0,
        last: initial.clone(),
        r: r.clone(),
        rng: mk(1),
        worst_excess: f64::NEG_INFINITY,
    };
    let mut total = 0;
    for (k, s) in starts(rr, pre).into_iter().enumerate() {
        let (runs, worst) = exhaust(&d, s, &format!("{name} rg-rr start {k}"));
        total += runs;
        println!("{name} rg-rr start {k}: {runs} patterns, worst excess {worst:.3e}");
    }
    let au = ClosedLoop {
        model: model.clone(),
        ctrl: AdditiveUpdate::new(d.clone(), &initial, opts).unwrap(),
        act: Integrator::new(initial.u.clone()).unwrap(),
        x: DVector::zeros(model.n()),
        t: 0,
        last: initial,
        r,
        rng: mk(2),
        worst_excess: f64::NEG_INFINITY,
    };
    for (k, s) in starts(au, pre).into_iter().enumerate() {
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
