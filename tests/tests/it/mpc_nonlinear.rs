//! Thesis 4.7 on the nonlinear Segway at T = 5 ms with the bundled bad Wi-Fi trace.
//!
//! The guarantees of chapter 4 are for the linear model. Driving the tilt to its limit, the
//! nominal design overshoots it on the nonlinear plant even over a perfect channel, so the
//! comparison uses a 30% constraint margin (`ControllerOptions::margin`) for both controllers.

use safeloop::sim::ControllerOptions;
use safeloop::sim::{SimConfig, run_batch};

fn config(controller: &str, channel: &str, margin: f64) -> SimConfig {
    let mut cfg = SimConfig::new(
        "segway-nonlinear",
        controller.parse().unwrap(),
        "step:1".parse().unwrap(),
        channel.parse().unwrap(),
    );
    cfg.period = Some(0.005);
    cfg.duration = 6.0;
    cfg.options = ControllerOptions {
        margin,
        ..ControllerOptions::default()
    };
    cfg
}

fn bad_trace() -> String {
    format!("trace:{}/../traces/bad.trace", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn nominal_design_overshoots_the_tilt_limit_on_the_nonlinear_plant() {
    let batch = run_batch(&config("mpc-tracking", "perfect", 0.0), 1, &|| {}).unwrap();
    println!(
        "nominal, perfect channel: {} violations, max tilt {:?}",
        batch.summary.violations, batch.summary.max_abs
    );
    assert!(batch.summary.violations > 0);
}

/// Seeds of the bad-trace comparison: the trace is fixed, the seed draws the sensor noise.
const SEEDS: usize = 8;

#[test]
fn bad_trace_networked_mpc_violates_mpc_tracking_with_margin_stays_inside() {
    // One realization is not a claim: with one seed of the noise the old controller (which sent
    // nothing while its problem was infeasible) passed, with the next it asked for 14.7 V.
    let mut ours_cfg = config("mpc-tracking", &bad_trace(), 0.3);
    ours_cfg.seed = 1;
    let mut base_cfg = config("networked-mpc", &bad_trace(), 0.3);
    base_cfg.seed = 1;
    let ours = run_batch(&ours_cfg, SEEDS, &|| {}).unwrap();
    let base = run_batch(&base_cfg, SEEDS, &|| {}).unwrap();
    let margin = |b: &safeloop::sim::Batch| {
        b.summary
            .outputs
            .iter()
            .map(|o| format!("{} max |.| {:.4} (limit {:?})", o.name, o.max_abs, o.upper))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "bad trace, margin 0.3, {SEEDS} seeds: mpc-tracking {} violations in {} runs ({}; settled {:?} s); networked-mpc tau=30 {} violations in {} runs, {} fallen ({})",
        ours.summary.violations,
        ours.summary.runs_violated,
        margin(&ours),
        ours.summary.settling_time_s,
        base.summary.violations,
        base.summary.runs_violated,
        base.summary.fallen,
        margin(&base),
    );
    assert_eq!(ours.summary.violations, 0);
    assert_eq!(ours.summary.fallen, 0);
    // The baseline fails on every seed: the blackouts of the trace outlast tau.
    for run in &base.runs {
        assert!(
            run.violations > 0 || run.fallen,
            "networked-mpc seed {} stayed inside",
            run.seed
        );
    }
}
