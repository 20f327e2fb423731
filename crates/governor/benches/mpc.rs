//! MPC for Tracking solve time per step: Segway at T = 5 ms, N = 50, terminal set Õ∞, over a
//! closed-loop run (steps of ±1 m and 2 m so the constraints stay active). The target is a p99
//! under half the period (2.5 ms). Besides criterion's mean per step, the run prints the median
//! and p99 of the solve times (timed around Clarabel) over >= 1,000 closed-loop steps.

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use governor::Controller;
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, Terminal};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use wire::{Command, Downlink};

fn design() -> Arc<MpcDesign> {
    let model = builtin::model("segway", Loop::OpenLoop, Some(0.005)).expect("builtin");
    let opts = MpcOptions {
        horizon: 50,
        terminal: Terminal::Moas,
        ..MpcOptions::segway()
    };
    MpcDesign::new(&model, &opts).expect("design")
}

/// A closed loop on a perfect channel: every step the controller sees x_{t-1} and the actuator
/// applies u(0) (Θ_t = 1 always, so the smart actuator reduces to that).
struct Loop1 {
    design: Arc<MpcDesign>,
    ctrl: MpcTracking,
    x: DVector<f64>,
    last: Downlink,
    t: u64,
}

impl Loop1 {
    fn new(design: Arc<MpcDesign>) -> Self {
        let last = Downlink {
            step: 0,
            x: vec![0.0; 4],
            u: vec![0.0],
            s: vec![0.0],
        };
        Self {
            ctrl: MpcTracking::new(design.clone(), &last).expect("feasible at rest"),
            design,
            x: DVector::zeros(4),
            last,
            t: 0,
        }
    }

    fn step(&mut self) {
        self.t += 1;
        let r = [[1.0], [-1.0], [2.0], [0.0]][(self.t / 400) as usize % 4];
        let cmd = self.ctrl.compute(self.t, Some(&self.last), &r);
        let u = match &cmd {
            Command::Sequence { inputs, .. } => DVector::from_column_slice(&inputs[0]),
            _ => DVector::from_column_slice(&self.last.u),
        };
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

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn bench(c: &mut Criterion) {
    let design = design();
    // The closed-loop distribution first: 1,600 steps through four reference changes.
    let mut lp = Loop1::new(design.clone());
    for _ in 0..1600 {
        lp.step();
    }
    let mut times = lp.ctrl.stats().solve_times.clone();
    times.sort_by(f64::total_cmp);
    let ms = |v: f64| v * 1e3;
    println!(
        "mpc-tracking Segway T=5ms N=50 Õ∞ ({} terminal rows): {} closed-loop solves, median {:.3} ms, p99 {:.3} ms, max {:.3} ms (target p99 < 2.5 ms); infeasible {}",
        design.terminal_rows.as_ref().map_or(0, |t| t.b.len()),
        times.len(),
        ms(percentile(&times, 0.5)),
        ms(percentile(&times, 0.99)),
        ms(*times.last().expect("solves")),
        lp.ctrl.diagnostics().infeasible,
    );

    let mut g = c.benchmark_group("mpc");
    g.sample_size(20).measurement_time(Duration::from_secs(10));
    g.bench_function("mpc_tracking_step_segway_n50_moas", |b| {
        b.iter_custom(|iters| {
            let mut lp = Loop1::new(design.clone());
            let start = Instant::now();
            for _ in 0..iters {
                lp.step();
            }
            black_box(&lp.x);
            start.elapsed()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
