//! `mpc-tracking` and `networked-mpc` through the registry and the `safeloop sim` engine.

use governor::Family;
use safeloop::sim::{ControllerKind, ControllerOptions, SimConfig, run_batch};

fn config(controller: &str, channel: &str, seconds: f64) -> SimConfig {
    let mut cfg = SimConfig::new(
        "segway",
        controller.parse().unwrap(),
        "step:1".parse().unwrap(),
        channel.parse().unwrap(),
    );
    cfg.duration = seconds;
    cfg.options = ControllerOptions {
        horizon: 20,
        ..ControllerOptions::default()
    };
    cfg
}

#[test]
fn registry_knows_the_mpc_family() {
    for name in ["mpc-tracking", "networked-mpc"] {
        let kind: ControllerKind = name.parse().unwrap();
        assert_eq!(kind.family(), Family::Mpc);
    }
}

#[test]
fn mpc_tracking_in_the_engine_is_safe_at_025_arrivals() {
    let cfg = config("mpc-tracking", "bernoulli:0.25", 2.0);
    let batch = run_batch(&cfg, 4, &|| {}).unwrap();
    assert_eq!(batch.summary.violations, 0, "{:?}", batch.summary);
    assert_eq!(batch.summary.fallen, 0);
    // The actuator's admissibility monitor (on by default) refused none of the sequences.
    let refused: u64 = batch.runs.iter().map(|r| r.inadmissible).sum();
    assert_eq!(refused, 0);
    // It moved toward the 1 m target.
    let last = batch.first.last().unwrap();
    assert!(last.tracked[0] > 0.2, "{:?}", last.tracked);
}

#[test]
fn networked_mpc_in_the_engine_tracks_on_a_perfect_channel() {
    let mut cfg = config("networked-mpc", "perfect", 5.0);
    cfg.options.tau = 5;
    let batch = run_batch(&cfg, 1, &|| {}).unwrap();
    assert_eq!(batch.summary.violations, 0);
    let last = batch.first.last().unwrap();
    assert!((last.tracked[0] - 1.0).abs() < 0.05, "{:?}", last.tracked);
}

/// The message and its causes, as a chain printer shows them.
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    std::iter::successors(Some(e), |e| e.source())
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(": ")
}

#[test]
fn an_infeasible_start_is_a_design_error_naming_the_controller() {
    let mut cfg = config("mpc-tracking", "perfect", 1.0);
    cfg.x0 = Some(vec![0.0, 0.5, 0.0, 0.0]);
    let err = chain(&cfg.run_one(1, false).unwrap_err());
    assert!(
        err.contains("mpc-tracking") && err.contains("infeasible initial state"),
        "{err}"
    );
    let mut cfg = config("mpc-tracking", "perfect", 1.0);
    cfg.options.horizon = 0;
    let err = chain(&cfg.run_one(1, false).unwrap_err());
    assert!(err.contains("horizon"), "{err}");
}

/// The demo's row "mpc-tracking, w at vertices of W" has 0 violations but barely moves: with
/// disturbances the controller plans from its nominal prediction x̂_t, the true x_t differs by
/// the disturbance, and the plan rides its terminal and stage constraints, so its rollout from
/// x_t leaves them and the monitor refuses it. The accepted sequences are the ones with room to
/// spare, which do not move the Segway far. Without the monitor it moves and violates; the
/// tube-based design moves and does not.
#[test]
fn the_nominal_mpc_under_w_is_stalled_by_its_monitor_and_the_tube_is_not() {
    let run = |controller: &str, monitor: bool| {
        let mut cfg = config(controller, "perfect", 4.0);
        cfg.reference = "step:5".parse().unwrap();
        cfg.disturbance = safeloop::sim::DisturbanceMode::Vertices;
        cfg.options.monitor = monitor;
        let batch = run_batch(&cfg, 1, &|| {}).unwrap();
        let stats = &batch.runs[0];
        let position = batch.first.last().unwrap().tracked[0];
        println!(
            "{controller}, monitor {monitor}: {} sequences arrived, {} refused, {} violating steps, wheel at {position:.3} m after 4 s",
            stats.arrivals_up, stats.inadmissible, stats.violations
        );
        (
            stats.arrivals_up,
            stats.inadmissible,
            stats.violations,
            position,
        )
    };
    let (arrived, refused, violations, stalled) = run("mpc-tracking", true);
    assert_eq!(violations, 0);
    assert!(refused * 2 > arrived, "{refused} of {arrived} refused");
    let (_, _, violations_off, moved) = run("mpc-tracking", false);
    assert!(violations_off > 0 && moved > 4.0 * stalled.abs().max(0.05));
    let (_, refused_tube, violations_tube, tube) = run("mpc-tracking-robust", true);
    assert_eq!((violations_tube, refused_tube), (0, 0));
    assert!(
        tube > 4.0 * stalled.abs().max(0.05),
        "the tube moved {tube} m"
    );
}
