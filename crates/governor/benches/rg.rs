//! Reference Governor costs: one Reference Reset step by blackout length (the lazy dynamic
//! program vs brute-force enumeration and vs the exact program on every row, the
//! redundancy-free sets against the screened ones they replace, 10 ms and 5 ms, measured in the
//! same run) and building Õ∞(0..=20) for the Segway (both ways).

use std::hint::black_box;
use std::sync::Arc;

use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};
use governor::rg::{ReferenceReset, RgDesign, RgOptions, WorstCase};
use governor::{Controller, Moas, MoasOptions};
use nalgebra::DVector;
use plant::builtin::{self, Loop};
use wire::Downlink;

fn segway(minimal: bool) -> Arc<RgDesign> {
    segway_at(minimal, None)
}

fn segway_at(minimal: bool, period: Option<f64>) -> Arc<RgDesign> {
    let model = builtin::model("segway", Loop::PreStabilized, period).expect("builtin");
    let opts = MoasOptions {
        minimal,
        ..MoasOptions::default()
    };
    RgDesign::new(model, &opts).expect("design")
}

/// A governor that has been computing for `i` steps without any downlink report.
fn in_blackout(design: &Arc<RgDesign>, i: usize, method: WorstCase) -> (ReferenceReset, Vec<f64>) {
    let model = &design.model;
    let r = model
        .reference_to_input(&DVector::from_element(1, 5.0))
        .expect("gain")
        .as_slice()
        .to_vec();
    let initial = Downlink {
        step: 0,
        x: vec![0.0; model.n()],
        u: vec![0.0; model.m()],
        s: vec![],
    };
    let opts = RgOptions {
        max_blackout: i + 1,
        worst_case: method,
    };
    let mut rr = ReferenceReset::new(design.clone(), &initial, opts).expect("rr");
    rr.compute(1, Some(&initial), &r);
    for t in 2..=(i as u64) {
        rr.compute(t, None, &r);
    }
    (rr, r)
}

fn rr_step(c: &mut Criterion) {
    let design = segway(true);
    let screened = segway(false);
    let mut group = c.benchmark_group("rr_step");
    group.sample_size(20);
    for i in [0usize, 16, 1000] {
        let (rr, r) = in_blackout(&screened, i, WorstCase::DynamicProgram);
        group.bench_with_input(BenchmarkId::new("dp_screened_sets", i), &i, |b, &i| {
            b.iter_batched(
                || rr.clone(),
                |mut rr| black_box(rr.compute(i as u64 + 1, None, &r)),
                BatchSize::SmallInput,
            )
        });
    }
    for i in [0usize, 4, 16, 64, 256, 1000] {
        let (rr, r) = in_blackout(&design, i, WorstCase::DynamicProgram);
        group.bench_with_input(BenchmarkId::new("dp", i), &i, |b, &i| {
            b.iter_batched(
                || rr.clone(),
                |mut rr| black_box(rr.compute(i as u64 + 1, None, &r)),
                BatchSize::SmallInput,
            )
        });
    }
    // The same step at 5 ms (about twice the rows), and every row through the exact program
    // (the reference the lazy evaluation must equal) at the longest blackout.
    let fast = segway_at(true, Some(0.005));
    for i in [0usize, 20, 1000] {
        let (rr, r) = in_blackout(&fast, i, WorstCase::DynamicProgram);
        group.bench_with_input(BenchmarkId::new("dp_5ms", i), &i, |b, &i| {
            b.iter_batched(
                || rr.clone(),
                |mut rr| black_box(rr.compute(i as u64 + 1, None, &r)),
                BatchSize::SmallInput,
            )
        });
    }
    group.sample_size(10);
    let (rr, r) = in_blackout(&design, 1000, WorstCase::FullDynamicProgram);
    group.bench_function(BenchmarkId::new("every_row_exact", 1000), |b| {
        b.iter_batched(
            || rr.clone(),
            |mut rr| black_box(rr.compute(1001, None, &r)),
            BatchSize::SmallInput,
        )
    });
    for i in [4usize, 8, 12, 16] {
        let (rr, r) = in_blackout(&design, i, WorstCase::BruteForce);
        group.bench_with_input(BenchmarkId::new("brute_force", i), &i, |b, &i| {
            b.iter_batched(
                || rr.clone(),
                |mut rr| black_box(rr.compute(i as u64 + 1, None, &r)),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

fn moas_build(c: &mut Criterion) {
    let model = builtin::model("segway", Loop::PreStabilized, None).expect("builtin");
    let mut group = c.benchmark_group("moas");
    group.sample_size(10);
    for (name, minimal) in [("segway_0_to_20", true), ("segway_0_to_20_screened", false)] {
        group.bench_function(name, |b| {
            b.iter(|| {
                black_box(
                    Moas::build(
                        &model,
                        &MoasOptions {
                            exact_blackouts: 20,
                            minimal,
                            ..Default::default()
                        },
                    )
                    .expect("moas"),
                )
            })
        });
    }
    group.finish();
}

/// The MPC for Tracking design for the Segway with its terminal set Õ∞ for tracking, against the
/// same design with the steady-state terminal condition (no set) in the same run.
fn mpc_terminal(c: &mut Criterion) {
    use governor::mpc::{MpcDesign, MpcOptions, Terminal};
    let mut group = c.benchmark_group("mpc_design");
    group.sample_size(10);
    for (name, period, terminal) in [
        ("terminal_set_10ms", 0.01, Terminal::Moas),
        ("terminal_set_5ms", 0.005, Terminal::Moas),
        ("steady_state_5ms", 0.005, Terminal::SteadyState),
    ] {
        let model = builtin::model("segway", Loop::OpenLoop, Some(period)).expect("builtin");
        let opts = MpcOptions {
            horizon: 50,
            terminal,
            ..MpcOptions::segway()
        };
        group.bench_function(name, |b| {
            b.iter(|| black_box(MpcDesign::new(&model, &opts).expect("design")))
        });
    }
    group.finish();
}

criterion_group!(benches, rr_step, moas_build, mpc_terminal);
criterion_main!(benches);
