//! MPC for Tracking solve time per step: Segway at T = 5 ms, N = 50, terminal set Õ∞, over a
//! closed-loop run (steps of ±1 m and 2 m so the constraints stay active). The target is a p99
//! under half the period (2.5 ms). Besides criterion's mean per step, the run prints the median
//! and p99 of the solve times (timed around Clarabel) over >= 1,000 closed-loop steps, and the
//! same-run comparison with the previous solver settings (iterative refinement on), step by step
//! from the same states: times, their ratio, and how well each plan holds when re-simulated from
//! the true state (the machine is shared and noisy: compare the ratio, not one absolute number).

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use governor::Controller;
use governor::mpc::qp::{TrackingQp, refined_settings};
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, QpSolution, QpStatus, Terminal, Variant};
use nalgebra::DVector;
use plant::LinearModel;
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

/// How far a plan re-simulated from `x` exceeds the true limits `h_true` over the horizon (the
/// step-0 rows on x alone are data) and the terminal rows with the plan's wrap.
fn plan_excess(
    design: &MpcDesign,
    h_true: &DVector<f64>,
    x: &DVector<f64>,
    sol: &QpSolution,
) -> (f64, f64) {
    let m: &LinearModel = &design.model;
    let hd = &m.h * &m.d;
    let mut xs = x.clone();
    let mut stage = f64::NEG_INFINITY;
    for (k, u) in sol.u.iter().enumerate() {
        let hy = &m.h * m.output(&xs, u);
        for l in 0..hy.len() {
            if k > 0 || hd.row(l).iter().any(|v| *v != 0.0) {
                stage = stage.max(hy[l] - h_true[l]);
            }
        }
        xs = &m.a * &xs + &m.b * u;
    }
    let t = design.terminal_rows.as_ref().expect("Õ∞ design");
    let v = design.wrap(&sol.x_bar, &sol.u_bar);
    (stage, (&t.g_x * &xs + &t.g_v * &v - &t.b).max())
}

/// The tuned solver against the previous settings, from the same states of a closed loop driven
/// by the tuned one.
fn compare(design: &Arc<MpcDesign>, h_true: &DVector<f64>) {
    let mut new = design.qp(Variant::Tracking).expect("qp");
    let mut old = TrackingQp::with_settings(
        design.template(Variant::Tracking).expect("template"),
        refined_settings(Terminal::Moas),
    )
    .expect("qp");
    let m = &design.model;
    let mut x = DVector::zeros(design.n());
    let (mut t_new, mut t_old) = (Vec::new(), Vec::new());
    let (mut ex_new, mut ex_old) = (
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    let (mut du, mut not_opt) = (0.0f64, 0);
    for t in 1..=1600u64 {
        let r = [[1.0], [-1.0], [2.0], [0.0]][(t / 400) as usize % 4];
        let th = design.theta_for(&r).expect("reference");
        let xr = &design.m_x * &th;
        let a = new.solve(&x, &th, &xr, design).expect("solve");
        let b = old.solve(&x, &th, &xr, design).expect("solve");
        not_opt +=
            usize::from(a.status != QpStatus::Optimal) + usize::from(b.status != QpStatus::Optimal);
        t_new.push(a.time.as_secs_f64());
        t_old.push(b.time.as_secs_f64());
        for (e, s) in [(&mut ex_new, &a), (&mut ex_old, &b)] {
            let (st, te) = plan_excess(design, h_true, &x, s);
            *e = (e.0.max(st), e.1.max(te));
        }
        du =
            a.u.iter()
                .zip(&b.u)
                .fold(du, |d, (p, q)| d.max((p - q).amax()));
        x = &m.a * &x + &m.b * &a.u[0];
    }
    t_new.sort_by(f64::total_cmp);
    t_old.sort_by(f64::total_cmp);
    let (med, p99) = (
        |v: &[f64]| percentile(v, 0.5),
        |v: &[f64]| percentile(v, 0.99),
    );
    println!(
        "same run, same states (1600 solves each): tuned median {:.3} ms p99 {:.3} ms | previous (iterative refinement) median {:.3} ms p99 {:.3} ms | ratio median {:.2} p99 {:.2}; not optimal {not_opt}",
        med(&t_new) * 1e3,
        p99(&t_new) * 1e3,
        med(&t_old) * 1e3,
        p99(&t_old) * 1e3,
        med(&t_new) / med(&t_old),
        p99(&t_new) / p99(&t_old),
    );
    println!(
        "plans re-simulated from the true state: largest excess over the real limits tuned {:.2e} / previous {:.2e} (the back-off is 1e-6 |h|); over the terminal rows tuned {:.2e} / previous {:.2e}; max |u_tuned - u_previous| {du:.1e}",
        ex_new.0, ex_old.0, ex_new.1, ex_old.1
    );
}

fn bench(c: &mut Criterion) {
    let design = design();
    let h_true = builtin::model("segway", Loop::OpenLoop, Some(0.005))
        .expect("builtin")
        .h_rhs;
    compare(&design, &h_true);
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
