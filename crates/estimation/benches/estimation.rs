//! Costs of the chapter-6 tools: one closed-form evaluation of the two-sensor arrival
//! probabilities against the numerical integration of the same quantity (the baseline, same
//! run), and one value-iteration solve on a 100-point covariance grid against the tabulation
//! of its transitions.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use estimation::arrivals;
use estimation::channel::{Channel, Receiver};
use estimation::policy::dp::{self, Transitions};
use estimation::policy::grid::CovarianceGrid;
use estimation::policy::systems::Example;
use estimation::policy::{Hardware, PowerProblem};

fn channel(receiver: Receiver) -> Channel {
    Channel {
        alpha: 0.75,
        noise: 0.1,
        gains: vec![1.0, 1.0],
        receiver,
    }
}

fn bench_arrivals(c: &mut Criterion) {
    let ch = channel(Receiver::Sic);
    let mut g = c.benchmark_group("arrivals_sic");
    g.bench_function("closed_form", |b| {
        b.iter(|| arrivals::closed_form(black_box(&ch), black_box(&[1.0, 0.5])))
    });
    g.bench_function("integrate_1000_nodes", |b| {
        b.iter(|| arrivals::integrate(black_box(&ch), black_box(&[1.0, 0.5]), 1000))
    });
    g.finish();
}

fn bench_value_iteration(c: &mut Criterion) {
    let system = Example::TwoSegways.system(0.1).expect("system");
    let problem = PowerProblem::new(
        system,
        channel(Receiver::Sic),
        vec![1.0, 1.0],
        Hardware::Levels(4),
        0.1,
        0.9,
    )
    .expect("problem");
    let grid = CovarianceGrid::learn(&problem, 100, 20, 100, 3).expect("grid");
    let tr = Transitions::new(&problem, &grid).expect("transitions");
    let mut g = c.benchmark_group("value_iteration_100_points");
    g.bench_function("transitions", |b| {
        b.iter(|| Transitions::new(black_box(&problem), black_box(&grid)))
    });
    g.bench_function("solve", |b| {
        b.iter(|| dp::value_iteration(black_box(&problem), black_box(&tr), 1e-6, 10_000))
    });
    g.finish();
}

criterion_group!(benches, bench_arrivals, bench_value_iteration);
criterion_main!(benches);
