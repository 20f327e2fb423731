//! Solve time per step of the tube-based MPC for Tracking (`mpc-tracking-robust`) next to the
//! nominal MPC for Tracking, same run: Segway at T = 5 ms, N = 50, Õ∞, a closed loop on a
//! perfect channel with steps of ±1 m and 2 m (the constraints stay active); the tube loop
//! with disturbances at the vertices of W. Criterion measures a step of each; the run also
//! prints the median and p99 of the solve times over 1,600 closed-loop steps of each and their
//! ratio (the machine is shared and noisy: compare the ratio, not one absolute number).

use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use governor::Controller;
use governor::mpc::robust::{RobustDesign, RobustMpc};
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use wire::{Command, Downlink};

fn opts() -> MpcOptions {
    MpcOptions {
        horizon: 50,
        ..MpcOptions::segway()
    }
}

fn reference(t: u64) -> [f64; 1] {
    [[1.0], [-1.0], [2.0], [0.0]][(t / 400) as usize % 4]
}

/// The nominal loop: the controller sees (x, u) of the previous step, the actuator plays u(0).
struct Nominal {
    design: Arc<MpcDesign>,
    ctrl: MpcTracking,
    x: DVector<f64>,
    last: Downlink,
    t: u64,
}

/// The tube loop: the actuator plays v = u(0) on z, u = v + K (x - z), w at a vertex of W.
struct Tube {
    design: Arc<RobustDesign>,
    ctrl: RobustMpc,
    x: DVector<f64>,
    z: DVector<f64>,
    last: Downlink,
    t: u64,
}

fn rest() -> Downlink {
    Downlink {
        step: 0,
        x: vec![0.0; 4],
        u: vec![0.0],
        s: vec![],
    }
}

fn first_input(cmd: &Command, held: &[f64]) -> DVector<f64> {
    match cmd {
        Command::Sequence { inputs, .. } => DVector::from_column_slice(&inputs[0]),
        _ => DVector::from_column_slice(held),
    }
}

impl Nominal {
    fn new(design: Arc<MpcDesign>) -> Self {
        Self {
            ctrl: MpcTracking::new(design.clone(), &rest()).expect("feasible at rest"),
            design,
            x: DVector::zeros(4),
            last: rest(),
            t: 0,
        }
    }

    fn step(&mut self) {
        self.t += 1;
        let cmd = self
            .ctrl
            .compute(self.t, Some(&self.last), &reference(self.t));
        let u = first_input(&cmd, &self.last.u);
        let m = &self.design.model;
        self.last = Downlink {
            step: self.t,
            x: self.x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s: vec![self.t as f64],
        };
        self.x = &m.a * &self.x + &m.b * &u;
    }
}

impl Tube {
    fn new(design: Arc<RobustDesign>) -> Self {
        Self {
            ctrl: RobustMpc::new(design.clone(), &rest()).expect("feasible at rest"),
            design,
            x: DVector::zeros(4),
            z: DVector::zeros(4),
            last: rest(),
            t: 0,
        }
    }

    fn step(&mut self) {
        self.t += 1;
        let cmd = self
            .ctrl
            .compute(self.t, Some(&self.last), &reference(self.t));
        let held = self.last.s.get(5..).map_or(vec![0.0], <[f64]>::to_vec);
        let v = first_input(&cmd, &held);
        let m = &self.design.model;
        let u = &v + &self.design.ancillary * (&self.x - &self.z);
        let mut s = vec![self.t as f64];
        s.extend(self.z.iter());
        s.extend(v.iter());
        self.last = Downlink {
            step: self.t,
            x: self.x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s,
        };
        // A vertex of W = Bw [-1, 1]: the sign alternates in bursts of 7 steps.
        let sign = if (self.t / 7).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        };
        self.x = &m.a * &self.x + &m.b * &u + m.bw.column(0) * sign;
        self.z = &m.a * &self.z + &m.b * &v;
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn summary(mut times: Vec<f64>) -> (f64, f64) {
    times.sort_by(f64::total_cmp);
    (percentile(&times, 0.5), percentile(&times, 0.99))
}

fn bench(c: &mut Criterion) {
    let model = builtin::model("segway", Loop::OpenLoop, Some(0.005)).expect("builtin");
    let nominal = MpcDesign::new(&model, &opts()).expect("nominal design");
    let robust = RobustDesign::new(&model, &opts()).expect("robust design");
    let (mut a, mut b) = (Nominal::new(nominal.clone()), Tube::new(robust.clone()));
    for _ in 0..1600 {
        a.step();
        b.step();
    }
    let (na, pa) = summary(a.ctrl.stats().solve_times.clone());
    let (nb, pb) = summary(b.ctrl.stats().solve_times.clone());
    let infeasible = b.ctrl.diagnostics().infeasible;
    println!(
        "solve time over 1600 steps (T = 5 ms, N = 50): nominal median {:.1} us p99 {:.1} us; robust median {:.1} us p99 {:.1} us; p99 ratio robust/nominal {:.2}; robust infeasible steps {infeasible}",
        na * 1e6,
        pa * 1e6,
        nb * 1e6,
        pb * 1e6,
        pb / pa
    );
    // Which steps are slow: the reference changes (every 400 steps) or anything (preemption).
    for (name, times) in [
        ("nominal", &a.ctrl.stats().solve_times),
        ("robust", &b.ctrl.stats().solve_times),
    ] {
        let slow: Vec<usize> = (0..times.len()).filter(|&i| times[i] > 1e-3).collect();
        let near_change = slow.iter().filter(|&&i| (i + 1) % 400 < 40).count();
        println!(
            "{name}: {} of {} solves above 1 ms, {near_change} of them within 40 steps after a reference change",
            slow.len(),
            times.len()
        );
    }
    let mut group = c.benchmark_group("mpc_step_5ms_n50");
    let mut a = Nominal::new(nominal);
    group.bench_function("nominal", |bch| bch.iter(|| a.step()));
    let mut b = Tube::new(robust);
    group.bench_function("robust", |bch| bch.iter(|| b.step()));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
