//! Safety in the closed loop: every pattern of short blackouts on all 3 N links, and random
//! channels with disturbances at the vertices of W.
//!
//! Why short blackouts suffice to exercise every case: between acknowledgments the controller's
//! information is, per actuator, "known" or "one pending hypothesis", and per sensor the age
//! of its last measurement. A blackout of length 1 on ν already drives an actuator through
//! pending -> acknowledged; length 2 makes another actuator selected while the first is still
//! pending (two hypotheses at once); length 3 lets a sensor blackout overlap both. Longer
//! blackouts repeat those configurations from other states, and safety is proved for every
//! length (Prop. 5.2); the full run (`SAFELOOP_FULL=1`) goes to length 4 and two start times.

use multi::closed_loop::run;
use multi::{LinkSpecs, RunConfig, Strategy};
use netem::channel::ChannelSpec;
use plant::disturbance::DisturbanceMode;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common;

fn blackout(t0: u64, len: u64, period: f64) -> ChannelSpec {
    if len == 0 {
        return ChannelSpec::Perfect;
    }
    ChannelSpec::Piecewise {
        segments: vec![
            (1.0, 0.0),
            (0.0, t0 as f64 * period),
            (1.0, (t0 + len) as f64 * period),
        ],
    }
}

/// Every combination of blackout lengths 0..=max_len on every link, starting at t0.
fn exhaustive(name: &str, colouring: bool, lens: &[u64], starts: &[u64]) -> usize {
    let design = if name == "segway-pair" {
        common::pair()
    } else {
        common::line3()
    };
    let na = design.system.n_actuators();
    let links = 3 * na;
    let period = design.system.model.period;
    let mut count = 0;
    for &t0 in starts {
        let total = lens.len().pow(links as u32);
        for code in 0..total {
            let mut c = code;
            let mut pick = || {
                let l = lens[c % lens.len()];
                c /= lens.len();
                blackout(t0, l, period)
            };
            let theta: Vec<_> = (0..na).map(|_| pick()).collect();
            let gamma: Vec<_> = (0..na).map(|_| pick()).collect();
            let nu: Vec<_> = (0..na).map(|_| pick()).collect();
            let cfg = RunConfig {
                steps: t0 + lens.iter().max().unwrap() + 60,
                seed: code as u64,
                reference: "step:1".parse().unwrap(),
                disturbance: DisturbanceMode::None,
                links: LinkSpecs { theta, gamma, nu },
                record: false,
            };
            let r = run(&design, Strategy::RgMulti { colouring }, &cfg).unwrap();
            assert_eq!(
                r.stats.violations, 0,
                "{name} t0 {t0} pattern {code}: {:?}",
                r.stats
            );
            count += 1;
        }
    }
    count
}

#[test]
fn pair_every_short_blackout_pattern() {
    let (lens, starts): (&[u64], &[u64]) = if common::full() {
        (&[0, 1, 2, 3, 4], &[30, 120])
    } else {
        (&[0, 1, 3], &[30])
    };
    let n = exhaustive("segway-pair", false, lens, starts);
    eprintln!("segway-pair: {n} blackout patterns, 0 violations");
}

#[test]
fn line3_coloured_every_short_blackout_pattern() {
    let (lens, starts): (&[u64], &[u64]) = if common::full() {
        (&[0, 1, 3], &[30, 120])
    } else {
        (&[0, 2], &[30])
    };
    let n = exhaustive("segway-line:3", true, lens, starts);
    eprintln!("segway-line:3 with colouring: {n} blackout patterns, 0 violations");
}

fn random_spec(rng: &mut ChaCha8Rng) -> ChannelSpec {
    if rng.random::<bool>() {
        ChannelSpec::Bernoulli {
            p: rng.random_range(0.1..=0.9),
        }
    } else {
        ChannelSpec::GilbertElliott {
            p: rng.random_range(0.01..=0.2),
            r: rng.random_range(0.05..=0.5),
            h: rng.random_range(0.0..=0.5),
            k: rng.random_range(0.7..=1.0),
        }
    }
}

/// The 10,000 random runs with `SAFELOOP_FULL=1` (40 by default; `SAFELOOP_RUNS=N`
/// picks another count, `SAFELOOP_RUNS_FROM=K` skips the first K, to run the sweep in chunks),
/// in parallel across runs (rayon; `RAYON_NUM_THREADS` bounds it). The channels are drawn in
/// run order from one seeded stream, so run k is the same whatever the chunk and the threads.
#[test]
fn pair_random_channels_with_disturbances() {
    use rayon::prelude::*;
    let runs: u64 = std::env::var("SAFELOOP_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if common::full() { 10_000 } else { 40 });
    let design = common::pair_w();
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let configs: Vec<RunConfig> = (0..runs)
        .map(|k| {
            let mut specs = || (0..2).map(|_| random_spec(&mut rng)).collect::<Vec<_>>();
            let links = LinkSpecs {
                theta: specs(),
                gamma: specs(),
                nu: specs(),
            };
            RunConfig {
                steps: 600,
                seed: k,
                reference: "step:1".parse().unwrap(),
                disturbance: DisturbanceMode::Vertices,
                links,
                record: false,
            }
        })
        .collect();
    let from: usize = std::env::var("SAFELOOP_RUNS_FROM")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let configs = &configs[from.min(configs.len())..];
    let runs = configs.len();
    let t0 = std::time::Instant::now();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<_> = configs
        .par_iter()
        .map(|cfg| {
            let r = run(&design, Strategy::RgMulti { colouring: false }, cfg).unwrap();
            assert_eq!(
                r.stats.violations, 0,
                "run {}: {:?} {:?}",
                cfg.seed, cfg.links, r.stats
            );
            let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if k.is_multiple_of(500) {
                eprintln!(
                    "{k} runs, 0 violations, {:.0} s",
                    t0.elapsed().as_secs_f64()
                );
            }
            (cfg, r.stats)
        })
        .collect();
    let mut settled = Vec::new();
    let (mut dmin, mut dmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut bernoulli, mut longest) = (0, [0u64; 3]);
    let distance = design.system.model.c.nrows() - 1;
    for (cfg, stats) in &results {
        if let Some(s) = stats.settling_time_s {
            settled.push(s);
        }
        let (lo, hi) = stats.range[distance];
        dmin = dmin.min(lo);
        dmax = dmax.max(hi);
        bernoulli += cfg
            .links
            .theta
            .iter()
            .chain(&cfg.links.gamma)
            .chain(&cfg.links.nu)
            .filter(|s| matches!(s, ChannelSpec::Bernoulli { .. }))
            .count();
        for (l, s) in longest.iter_mut().zip(stats.longest_blackout) {
            *l = (*l).max(s);
        }
    }
    settled.sort_by(f64::total_cmp);
    let median = settled.get(settled.len() / 2).copied().unwrap_or(f64::NAN);
    eprintln!(
        "segway-pair, W at its vertices: {runs} random runs from run {from} ({bernoulli} Bernoulli and {} \
         Gilbert-Elliott links), 0 violations, distance in [{dmin:.4}, {dmax:.4}] m, longest \
         blackouts (θ, γ, ν) {longest:?} steps, {} settled in 6 s (median {median:.2} s), \
         {:.1} s wall",
        6 * runs - bernoulli,
        settled.len(),
        t0.elapsed().as_secs_f64()
    );
    assert!(!settled.is_empty());
    assert!(dmin >= 0.4 - 1e-9 && dmax <= 0.6 + 1e-9);
}
