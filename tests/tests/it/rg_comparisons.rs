//! The thesis' comparisons of its governors (sec. 3.7-3.8), as regression tests on seeded
//! Monte Carlo batches of the closed-loop engine: which design reaches the reference sooner on
//! which plant, and that only the naive design violates.

use netem::channel::ChannelSpec;
use safeloop::sim::{DisturbanceMode, Reference, SimConfig, Summary, run_batch};

fn batch(
    plant: &str,
    controller: &str,
    reference: Reference,
    channel: ChannelSpec,
    duration: f64,
    runs: usize,
    disturbance: DisturbanceMode,
) -> Summary {
    let mut cfg = SimConfig::new(plant, controller.parse().unwrap(), reference, channel);
    cfg.duration = duration;
    cfg.disturbance = disturbance;
    run_batch(&cfg, runs, &|| {}).expect("batch").summary
}

fn settle(s: &Summary) -> f64 {
    s.settling_time_s.expect("every run settles")
}

#[test]
fn double_integrator_additive_update_beats_reference_reset_at_high_loss() {
    // Thesis 3.7, Fig. 3.4: piecewise 1.0 / 0.6 / 0.2 arrivals, r = 1; the step comes in the
    // bad third period, where AU takes about half the time of RR.
    let channel: ChannelSpec = "piecewise:1.0@0,0.6@2,0.2@4".parse().unwrap();
    let step = Reference::Step {
        value: vec![1.0],
        at: 4.0,
    };
    let rr = batch(
        "double-integrator",
        "rg-rr",
        step.clone(),
        channel.clone(),
        20.0,
        20,
        DisturbanceMode::None,
    );
    let au = batch(
        "double-integrator",
        "rg-au",
        step,
        channel,
        20.0,
        20,
        DisturbanceMode::None,
    );
    println!(
        "double integrator, step in the 0.2 period: RR {:.3} s, AU {:.3} s",
        settle(&rr),
        settle(&au)
    );
    assert_eq!(rr.violations + au.violations, 0);
    assert!(settle(&au) < 0.8 * settle(&rr));
}

#[test]
fn segway_reference_reset_beats_additive_update_at_high_loss() {
    // Thesis 3.7, Fig. 3.6: on the Segway RR outperforms AU when the loss probability is high.
    let step = Reference::Step {
        value: vec![1.0],
        at: 0.0,
    };
    let channel = ChannelSpec::Bernoulli { p: 0.2 };
    let rr = batch(
        "segway",
        "rg-rr",
        step.clone(),
        channel.clone(),
        15.0,
        10,
        DisturbanceMode::Uniform,
    );
    let au = batch(
        "segway",
        "rg-au",
        step,
        channel,
        15.0,
        10,
        DisturbanceMode::Uniform,
    );
    println!(
        "segway, arrivals 0.2: RR {:.3} s, AU {:.3} s",
        settle(&rr),
        settle(&au)
    );
    assert_eq!(rr.violations + au.violations, 0);
    assert!(settle(&rr) <= settle(&au));
}

#[test]
fn segway_five_metre_step_rr_sooner_than_event_rg_and_only_naive_violates() {
    // Thesis 3.8 (Fig. 3.8): the proposed RG reaches the target sooner than the event-based RG
    // and never violates; without a governor the constraints are violated.
    let step = Reference::Step {
        value: vec![5.0],
        at: 0.0,
    };
    let channel = ChannelSpec::Bernoulli { p: 0.3 };
    let rr = batch(
        "segway",
        "rg-rr",
        step.clone(),
        channel.clone(),
        20.0,
        8,
        DisturbanceMode::Vertices,
    );
    let ev = batch(
        "segway",
        "rg-event",
        step.clone(),
        channel.clone(),
        20.0,
        8,
        DisturbanceMode::Vertices,
    );
    let none = batch(
        "segway",
        "none",
        step,
        channel,
        20.0,
        8,
        DisturbanceMode::Vertices,
    );
    println!(
        "segway 5 m, arrivals 0.3: RR {:.3} s, event {:.3} s; none violates {} steps",
        settle(&rr),
        settle(&ev),
        none.violations
    );
    assert_eq!(rr.violations, 0);
    assert!(none.violations > 0);
    assert!(settle(&rr) < settle(&ev));
}
