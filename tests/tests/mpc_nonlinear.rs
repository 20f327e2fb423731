//! Thesis 4.7 on the nonlinear Segway at T = 5 ms with the bundled bad Wi-Fi trace.
//!
//! The guarantees of chapter 4 are for the linear model. Driving the tilt to its limit, the
//! nominal design overshoots it on the nonlinear plant even over a perfect channel, so the
//! comparison uses a 30% constraint margin (`ControllerOptions::margin`) for both controllers.

use safeloop::controllers::ControllerOptions;
use safeloop::sim::{SimConfig, run_batch};

fn config(controller: &str, channel: &str, margin: f64) -> SimConfig {
    let mut cfg = SimConfig::new(
        "segway-nonlinear",
        controller,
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

#[test]
fn bad_trace_networked_mpc_violates_mpc_tracking_with_margin_stays_inside() {
    let ours = run_batch(&config("mpc-tracking", &bad_trace(), 0.3), 1, &|| {}).unwrap();
    let base = run_batch(&config("networked-mpc", &bad_trace(), 0.3), 1, &|| {}).unwrap();
    println!(
        "bad trace, margin 0.3: mpc-tracking {} violations (max {:?}, settled {:?} s); networked-mpc tau=30 {} violations (max {:?}, fallen {})",
        ours.summary.violations,
        ours.summary.max_abs,
        ours.summary.settling_time_s,
        base.summary.violations,
        base.summary.max_abs,
        base.summary.fallen
    );
    assert_eq!(ours.summary.violations, 0);
    assert_eq!(ours.summary.fallen, 0);
    assert!(base.summary.violations > 0 || base.summary.fallen > 0);
}
