//! Reference Governor safety over random channels, in the real closed-loop engine
//! (`safeloop::sim`, the code behind `safeloop sim`): >= 10,000 runs with Bernoulli arrival
//! rates in 0.2..0.9 per link and Gilbert-Elliott bursts, disturbances uniform in W or at its
//! vertices, references that drive the constraints active. Zero violations is the bar, and the
//! actuators' admissibility monitor refuses none of the commands.

use netem::channel::ChannelSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safeloop::sim::{ControllerOptions, DesignCache};
use safeloop::sim::{DisturbanceMode, Reference, SimConfig};

fn random_channel(rng: &mut ChaCha8Rng) -> ChannelSpec {
    if rng.random_bool(0.6) {
        ChannelSpec::Bernoulli {
            p: rng.random_range(0.2..0.9),
        }
    } else {
        // Long bad bursts (mean 1/r steps) with loss in both states.
        ChannelSpec::GilbertElliott {
            p: rng.random_range(0.01..0.2),
            r: rng.random_range(0.02..0.3),
            h: rng.random_range(0.0..0.4),
            k: rng.random_range(0.7..1.0),
        }
    }
}

struct Case {
    cfg: SimConfig,
}

fn case(k: u64) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5afe_0000 + k);
    let (plant, amplitude) = if k.is_multiple_of(2) {
        ("segway", rng.random_range(1.0..6.0))
    } else {
        ("double-integrator", rng.random_range(5.0..60.0))
    };
    let controller = if (k / 2).is_multiple_of(2) {
        "rg-rr"
    } else {
        "rg-au"
    };
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let at = if rng.random_bool(0.5) { 0.0 } else { 0.3 };
    let mut cfg = SimConfig::new(
        plant,
        controller.parse().unwrap(),
        Reference::Step {
            value: vec![sign * amplitude],
            at,
        },
        random_channel(&mut rng),
    );
    cfg.uplink = random_channel(&mut rng);
    cfg.downlink = random_channel(&mut rng);
    cfg.duration = 1.5;
    cfg.seed = k;
    cfg.disturbance = if rng.random_bool(0.5) {
        DisturbanceMode::Vertices
    } else {
        DisturbanceMode::Uniform
    };
    cfg.options = ControllerOptions {
        max_blackout: 60,
        ..ControllerOptions::default()
    };
    Case { cfg }
}

#[test]
fn ten_thousand_random_channel_runs_never_violate() {
    let runs = 10_000u64;
    // Four designs in all (two plants, RR and AU, one option set): built once, not per run.
    let cache = DesignCache::new();
    let results: Vec<(u64, u64, f64, u64, u64)> = (0..runs)
        .into_par_iter()
        .map(|k| {
            let c = case(k);
            let (_, stats, _) = c
                .cfg
                .run_one_with(c.cfg.seed, false, &cache, None)
                .expect("run");
            (
                k,
                stats.violations,
                stats.max_violation,
                stats.longest_blackout_down.max(stats.longest_blackout_up),
                stats.inadmissible,
            )
        })
        .collect();
    let violating: Vec<_> = results.iter().filter(|r| r.1 > 0).collect();
    let longest = results.iter().map(|r| r.3).max().unwrap();
    println!(
        "{runs} runs, longest blackout {longest} steps, violating runs {}",
        violating.len()
    );
    assert!(
        violating.is_empty(),
        "violations in runs (seed, steps, excess): {:?}",
        violating.iter().take(10).collect::<Vec<_>>()
    );
    assert_eq!(results.len() as u64, runs);
    // The actuators run their admissibility monitor (on by default): a correct governor's
    // command is never refused.
    let refused: Vec<_> = results.iter().filter(|r| r.4 > 0).collect();
    assert!(
        refused.is_empty(),
        "the monitor refused commands in runs: {:?}",
        refused.iter().take(10).collect::<Vec<_>>()
    );
    // The sweep must reach long blackouts, or it proves little.
    assert!(longest >= 30, "longest blackout only {longest}");
}
