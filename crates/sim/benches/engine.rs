//! The one loop's cost: a closed-loop run of the linear Segway with `rg-rr` through the engine
//! (the daemons' nodes on a virtual clock) against the same run with the controller, actuator and
//! plant called directly (what the simulator did before it ran the nodes), in the same run. The
//! ratio is the price of running the real state machines. Also in the same run: the engine with
//! the screened MOAS sets the governor used before the redundancy removal (the old RG path), and
//! with `--controller none` (the loop without a governor), and eight runs in parallel (the batch
//! mode's shape, per core: divide by the pool's workers).
//!
//! Throughput by controller (`throughput/*`, 1,000 steps at Bernoulli 0.5 on both links):
//! `rg-rr`, `rg-au`, `rg-event` and `none` as `safeloop sim` builds them, and `rg-rr` / `rg-au`
//! with the governor step as it was before the dense step of short blackouts
//! (`WorstCase::Baseline`, swapped into the same parts): the before/after ratio in one run.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use governor::rg::{AdditiveUpdate, ReferenceReset, RgOptions, WorstCase};
use nalgebra::DVector;
use netem::channel::{ArrivalProcess, ChannelSpec};
use sim::{ControllerKind, DesignCache, Engine, SimConfig};
use wire::{Downlink, Uplink};

const STEPS: u64 = 1000;
/// Runs of the parallel batch bench.
const BATCH: u64 = 8;

fn config() -> SimConfig {
    let mut cfg = SimConfig::new(
        "segway",
        ControllerKind::RgRr,
        "step:1".parse().expect("reference"),
        "bernoulli:0.5".parse::<ChannelSpec>().expect("channel"),
    );
    cfg.duration = STEPS as f64 * 0.01;
    cfg
}

/// The same loop by hand: compute, arrival, apply, check, step (no nodes, no packets).
fn by_hand(cfg: &SimConfig, cache: &DesignCache) -> f64 {
    let (mut parts, _) = cfg.parts(1, cache).expect("parts");
    let model = parts.plant.model().clone();
    let map = sim::ReferenceMap::for_family(cfg.controller.family(), &model).expect("map");
    let r = map.apply(&parts.reference.at_step(1, model.period));
    let mut up: Box<dyn ArrivalProcess> = parts.uplink;
    let mut down: Box<dyn ArrivalProcess> = parts.downlink;
    let (_, _) = (up.next(), down.next());
    let mut last = Downlink {
        step: 0,
        x: parts.x0.clone(),
        u: parts.u0.clone(),
        s: vec![],
    };
    let mut gamma = true;
    let mut worst = f64::MIN;
    let zero = DVector::zeros(model.n());
    for t in 1..=STEPS {
        let cmd = parts.controller.compute(t, gamma.then_some(&last), &r);
        let theta = up.next();
        let x = parts.plant.measure();
        let uplink = Uplink {
            step: t,
            command: cmd,
        };
        let u = parts
            .actuator
            .apply(t, theta.then_some(&uplink), x.as_slice());
        let u = DVector::from_vec(u);
        let y = parts.plant.constrained_output(&u);
        worst = worst.max(model.excess(&y).max());
        last = Downlink {
            step: t,
            x: x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s: vec![],
        };
        gamma = down.next();
        parts.plant.step(&u, &zero);
    }
    worst
}

fn engine(cfg: &SimConfig, cache: &DesignCache) -> u64 {
    engine_seed(cfg, cache, 1)
}

fn engine_seed(cfg: &SimConfig, cache: &DesignCache, seed: u64) -> u64 {
    let (parts, _) = cfg.parts(seed, cache).expect("parts");
    let (stats, _) = Engine::new(parts).expect("engine").run(false).expect("run");
    stats.violations
}

/// A run of `kind`; with `baseline`, its governor is the step before the dense one.
fn engine_kind(cfg: &SimConfig, cache: &DesignCache, baseline: bool) -> u64 {
    let (mut parts, _) = cfg.parts(1, cache).expect("parts");
    if baseline {
        let model = parts.plant.model().clone();
        let opts = cfg.effective_options();
        let design =
            sim::catalogue::rg_design(cfg.controller, &model, &opts, cache).expect("design");
        let initial = Downlink {
            step: 0,
            x: parts.x0.clone(),
            u: parts.u0.clone(),
            s: vec![],
        };
        let rg = RgOptions {
            max_blackout: opts.max_blackout,
            worst_case: WorstCase::Baseline,
        };
        parts.controller = match cfg.controller {
            ControllerKind::RgRr => {
                Box::new(ReferenceReset::new(design, &initial, rg).expect("rr"))
            }
            ControllerKind::RgAu => {
                Box::new(AdditiveUpdate::new(design, &initial, rg).expect("au"))
            }
            other => panic!("no baseline for {other:?}"),
        };
    }
    let (stats, _) = Engine::new(parts).expect("engine").run(false).expect("run");
    stats.violations
}

fn throughput(c: &mut Criterion) {
    let cache = DesignCache::new();
    let kinds = [
        ControllerKind::RgRr,
        ControllerKind::RgAu,
        ControllerKind::RgEvent,
        ControllerKind::None,
    ];
    let configs: Vec<SimConfig> = kinds
        .iter()
        .map(|&k| {
            let mut cfg = config();
            cfg.controller = k;
            // Build the designs once, outside the measurement.
            let _ = engine_kind(&cfg, &cache, false);
            cfg
        })
        .collect();
    let mut group = c.benchmark_group("throughput");
    group.sample_size(20);
    for cfg in &configs {
        let name = cfg.controller.name();
        group.bench_function(name, |b| {
            b.iter(|| black_box(engine_kind(cfg, &cache, false)))
        });
        if matches!(cfg.controller, ControllerKind::RgRr | ControllerKind::RgAu) {
            group.bench_function(format!("{name}_baseline"), |b| {
                b.iter(|| black_box(engine_kind(cfg, &cache, true)))
            });
        }
    }
    group.finish();
}

fn one_loop(c: &mut Criterion) {
    let cfg = config();
    let cache = DesignCache::new();
    // Build the design once, outside the measurement.
    let _ = engine(&cfg, &cache);
    let screened = DesignCache::new();
    let model = plant::builtin::model("segway", plant::Loop::PreStabilized, None).expect("model");
    let opts = sim::ControllerOptions::default();
    let old = governor::RgDesign::new(
        model.clone(),
        &governor::MoasOptions {
            epsilon: opts.epsilon,
            exact_blackouts: opts.exact_blackouts,
            minimal: false,
            ..Default::default()
        },
    )
    .expect("screened design");
    screened.preload_rg(&model, &opts, old);
    let mut none = config();
    none.controller = ControllerKind::None;
    let mut group = c.benchmark_group("rg_rr_segway_1000_steps");
    group.sample_size(20);
    group.bench_function("by_hand", |b| b.iter(|| black_box(by_hand(&cfg, &cache))));
    group.bench_function("engine", |b| b.iter(|| black_box(engine(&cfg, &cache))));
    group.bench_function("engine_screened_sets", |b| {
        b.iter(|| black_box(engine(&cfg, &screened)))
    });
    group.bench_function("engine_no_controller", |b| {
        b.iter(|| black_box(engine(&none, &cache)))
    });
    // The batch mode's shape: BATCH runs of STEPS steps on rayon's pool (one worker per core).
    group.bench_function("engine_batch_parallel_x8", |b| {
        b.iter(|| {
            use rayon::prelude::*;
            let v: u64 = (0..BATCH)
                .into_par_iter()
                .map(|k| engine_seed(&cfg, &cache, 1 + k))
                .sum();
            black_box(v)
        })
    });
    group.finish();
}

criterion_group!(benches, throughput, one_loop);
criterion_main!(benches);
