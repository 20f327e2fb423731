//! The first run of each stored scenario, step by step: a digest of every step's true state,
//! measured state, input, output and arrival flags, against the digest the simulator produced
//! before it ran the daemons' state machines (commit f5b8687, `crates/cli/tests/golden`).

use netem::channel::ChannelSpec;
use sim::{ControllerKind, DisturbanceMode, SimConfig, StepRecord, run_batch};

/// FNV-1a over the little-endian bytes of each step's t, x, x_meas, u, y (as f64 bits), theta
/// and gamma: the digest the pre-redesign engine printed.
fn digest(records: &[StepRecord]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        for b in v.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for r in records {
        eat(r.t);
        for v in r.x.iter().chain(&r.x_meas).chain(&r.u).chain(&r.y) {
            eat(v.to_bits());
        }
        eat(u64::from(r.theta));
        eat(u64::from(r.gamma));
    }
    h
}

struct Scenario {
    name: &'static str,
    plant: &'static str,
    controller: ControllerKind,
    reference: &'static str,
    uplink: &'static str,
    downlink: &'static str,
    duration: f64,
    period: Option<f64>,
    seed: u64,
    disturbance: DisturbanceMode,
    digest: u64,
}

fn repo_path(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

fn scenarios() -> Vec<Scenario> {
    let bad = format!("trace:{}", repo_path("traces/bad.trace"));
    let bad: &'static str = Box::leak(bad.into_boxed_str());
    vec![
        Scenario {
            name: "rg_rr_bernoulli_vertices",
            plant: "segway",
            controller: ControllerKind::RgRr,
            reference: "step:1",
            uplink: "bernoulli:0.5",
            downlink: "bernoulli:0.5",
            duration: 3.0,
            period: None,
            seed: 1,
            disturbance: DisturbanceMode::Vertices,
            digest: 0x09eb_aee4_6346_0bb9,
        },
        Scenario {
            name: "rg_au_gilbert_uniform",
            plant: "segway",
            controller: ControllerKind::RgAu,
            reference: "step:1",
            uplink: "gilbert-elliott:0.01,0.05,0.1,0.99",
            downlink: "gilbert-elliott:0.01,0.05,0.1,0.99",
            duration: 3.0,
            period: None,
            seed: 7,
            disturbance: DisturbanceMode::Uniform,
            digest: 0xed02_2bdd_8e11_b408,
        },
        Scenario {
            name: "rg_event_trace_5ms",
            plant: "segway",
            controller: ControllerKind::RgEvent,
            reference: "step:1",
            uplink: bad,
            downlink: bad,
            duration: 3.0,
            period: Some(0.005),
            seed: 3,
            disturbance: DisturbanceMode::Vertices,
            digest: 0x7018_476c_c1ba_31a6,
        },
        Scenario {
            name: "none_double_integrator",
            plant: "double-integrator",
            controller: ControllerKind::None,
            reference: "step:3@0.5",
            uplink: "bernoulli:0.6",
            downlink: "piecewise:1@0,0.6@1,0.2@2",
            duration: 3.0,
            period: None,
            seed: 11,
            disturbance: DisturbanceMode::None,
            digest: 0x0f10_4762_f905_fc28,
        },
        Scenario {
            name: "mpc_tracking_bernoulli",
            plant: "segway",
            controller: ControllerKind::MpcTracking,
            reference: "step:1",
            uplink: "bernoulli:0.5",
            downlink: "bernoulli:0.5",
            duration: 2.0,
            period: None,
            seed: 5,
            disturbance: DisturbanceMode::None,
            digest: 0x3af5_5b4b_e6a0_d130,
        },
        Scenario {
            name: "networked_mpc_bernoulli",
            plant: "segway",
            controller: ControllerKind::NetworkedMpc,
            reference: "step:1",
            uplink: "bernoulli:0.7",
            downlink: "bernoulli:0.7",
            duration: 2.0,
            period: None,
            seed: 2,
            disturbance: DisturbanceMode::None,
            digest: 0xe2f6_97ce_63f3_93b1,
        },
        Scenario {
            name: "rg_rr_nonlinear",
            plant: "segway-nonlinear",
            controller: ControllerKind::RgRr,
            reference: "step:1",
            uplink: "bernoulli:0.7",
            downlink: "bernoulli:0.7",
            duration: 2.0,
            period: Some(0.005),
            seed: 4,
            disturbance: DisturbanceMode::None,
            // Changed by the RR discard exception at i = 0 (governor::rg::ReferenceReset: the
            // applied input was inadmissible at the measured state and the thesis rule kept it).
            digest: 0x42fd_e001_c544_d061,
        },
    ]
}

#[test]
fn first_runs_are_step_for_step_those_of_the_engine_before_the_redesign() {
    let mut wrong = Vec::new();
    for s in scenarios() {
        let mut cfg = SimConfig::new(
            s.plant,
            s.controller,
            s.reference.parse().unwrap(),
            ChannelSpec::Perfect,
        );
        cfg.uplink = s.uplink.parse::<ChannelSpec>().unwrap();
        cfg.downlink = s.downlink.parse::<ChannelSpec>().unwrap();
        cfg.duration = s.duration;
        cfg.period = s.period;
        cfg.seed = s.seed;
        cfg.disturbance = s.disturbance;
        // The engine before the redesign had no admissibility monitor. On the nonlinear
        // Segway the monitor (a set of the linear model) refuses some of a correct governor's
        // commands at the measured state, so the comparison runs without it.
        cfg.options.monitor = false;
        let batch = run_batch(&cfg, 1, &|| {}).unwrap();
        let got = digest(&batch.first);
        if got != s.digest {
            wrong.push(format!(
                "{}: digest {got:016x}, stored {:016x}",
                s.name, s.digest
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
