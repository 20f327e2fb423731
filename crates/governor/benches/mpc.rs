//! MPC for Tracking solve time per step: Segway at T = 5 ms, N = 50, terminal set Õ∞, over a
//! closed-loop run (steps of ±1 m and 2 m so the constraints stay active). The target is a p99
//! under half the period (2.5 ms). Besides criterion's mean per step, the run prints the median
//! and p99 of the solve times (timed around the solve) over >= 1,000 closed-loop steps, and the
//! same-run comparison, step by step from the same states, of the warm-started dense active-set
//! solver with Clarabel (tuned and previous settings): times, their ratio, the fallbacks and
//! iterations of the dense solver, and how well each plan holds when re-simulated from the
//! true state (the machine is shared and noisy: compare the ratio, not one absolute number).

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

/// The dense active-set solver (what the controller uses) against Clarabel with its tuned and
/// its previous settings, from the same states of a closed loop driven by the dense one.
fn compare(design: &Arc<MpcDesign>, h_true: &DVector<f64>) {
    let tpl = design.template(Variant::Tracking).expect("template");
    let mut dense = design.qp(Variant::Tracking).expect("qp");
    let mut tuned = TrackingQp::clarabel(tpl.clone()).expect("qp");
    let mut old = TrackingQp::with_settings(tpl, refined_settings(Terminal::Moas)).expect("qp");
    let m = &design.model;
    let mut x = DVector::zeros(design.n());
    let (mut t_dense, mut t_new, mut t_old) = (Vec::new(), Vec::new(), Vec::new());
    let mut iters = Vec::new();
    let mut ex = [(f64::NEG_INFINITY, f64::NEG_INFINITY); 3];
    let (mut du, mut du_old, mut not_opt) = (0.0f64, 0.0f64, 0);
    let steps = 1600u64;
    for t in 1..=steps {
        let r = [[1.0], [-1.0], [2.0], [0.0]][(t / 400) as usize % 4];
        let th = design.theta_for(&r).expect("reference");
        let xr = &design.m_x * &th;
        let a = dense.solve(&x, &th, &xr, design).expect("solve");
        let b = tuned.solve(&x, &th, &xr, design).expect("solve");
        let c = old.solve(&x, &th, &xr, design).expect("solve");
        for s in [&a, &b, &c] {
            not_opt += usize::from(s.status != QpStatus::Optimal);
        }
        t_dense.push(a.time.as_secs_f64());
        t_new.push(b.time.as_secs_f64());
        t_old.push(c.time.as_secs_f64());
        iters.push(f64::from(a.iterations));
        for (e, s) in ex.iter_mut().zip([&a, &b, &c]) {
            let (st, te) = plan_excess(design, h_true, &x, s);
            *e = (e.0.max(st), e.1.max(te));
        }
        let gap = |p: &QpSolution, q: &QpSolution| {
            p.u.iter()
                .zip(&q.u)
                .fold(0.0f64, |d, (p, q)| d.max((p - q).amax()))
        };
        du = du.max(gap(&a, &b));
        du_old = du_old.max(gap(&b, &c));
        x = &m.a * &x + &m.b * &a.u[0];
    }
    for v in [&mut t_dense, &mut t_new, &mut t_old, &mut iters] {
        v.sort_by(f64::total_cmp);
    }
    let (med, p99) = (
        |v: &[f64]| percentile(v, 0.5),
        |v: &[f64]| percentile(v, 0.99),
    );
    let st = dense.dense_stats();
    println!(
        "same run, same states ({steps} solves each): dense active-set median {:.3} ms p99 {:.3} ms max {:.3} ms | Clarabel median {:.3} ms p99 {:.3} ms | ratio dense/Clarabel median {:.2} p99 {:.2}; fallbacks to Clarabel {} of {} ({st:?}); active-set iterations median {} p99 {} max {}; not optimal {not_opt}",
        med(&t_dense) * 1e3,
        p99(&t_dense) * 1e3,
        t_dense.last().expect("solves") * 1e3,
        med(&t_new) * 1e3,
        p99(&t_new) * 1e3,
        med(&t_dense) / med(&t_new),
        p99(&t_dense) / p99(&t_new),
        st.fallbacks,
        st.solves,
        med(&iters),
        p99(&iters),
        iters.last().expect("solves"),
    );
    println!(
        "same states: Clarabel previous settings (iterative refinement) median {:.3} ms p99 {:.3} ms | tuned/previous ratio median {:.2} p99 {:.2}",
        med(&t_old) * 1e3,
        p99(&t_old) * 1e3,
        med(&t_new) / med(&t_old),
        p99(&t_new) / p99(&t_old),
    );
    println!(
        "plans re-simulated from the true state: largest excess over the real limits dense {:.2e} / Clarabel {:.2e} / previous {:.2e} (the back-off is 1e-6 |h|); over the terminal rows dense {:.2e} / Clarabel {:.2e} / previous {:.2e}; max |u_dense - u_Clarabel| {du:.1e}, max |u_Clarabel - u_previous| {du_old:.1e}",
        ex[0].0, ex[1].0, ex[2].0, ex[0].1, ex[1].1, ex[2].1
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
        "mpc-tracking Segway T=5ms N=50 Õ∞ ({} terminal rows): {} closed-loop solves, median {:.3} ms, p99 {:.3} ms, max {:.3} ms (target p99 < 2.5 ms); infeasible {}; fallbacks to Clarabel {}",
        design.terminal_rows.as_ref().map_or(0, |t| t.b.len()),
        times.len(),
        ms(percentile(&times, 0.5)),
        ms(percentile(&times, 0.99)),
        ms(*times.last().expect("solves")),
        lp.ctrl.diagnostics().infeasible,
        lp.ctrl.stats().fallbacks,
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
