//! The log drawing's content, checked on logs made in memory.

use daemon::log::{ControllerStep, PlantState};

use super::drawing::LogDrawing;
use super::records::Clock;

fn contents(
    meta: daemon::log::RunMeta,
    messages: Vec<(&str, &str, u64, serde_json::Value)>,
) -> daemon::log::LogContents {
    daemon::log::LogContents {
        path: "/tmp/run.mcap".into(),
        meta,
        messages: messages
            .into_iter()
            .map(|(topic, schema, ns, json)| daemon::log::LoggedMessage {
                topic: topic.into(),
                schema_name: schema.into(),
                log_time_ns: ns,
                json,
            })
            .collect(),
        truncated: false,
        truncation: None,
    }
}

fn state(step: u64, x0: f64, y: [f64; 2]) -> serde_json::Value {
    serde_json::to_value(PlantState {
        step,
        time: step as f64 * 0.01,
        x: vec![x0, y[0], 0.0, 0.0],
        x_meas: vec![x0, y[0], 0.0, 0.0],
        u: vec![1.0],
        y: y.to_vec(),
        violation: false,
        max_excess: -1.0,
        fallen: step == 3,
    })
    .unwrap()
}

const PS: &str = "safeloop.PlantState";
const CS: &str = "safeloop.ControllerStep";

#[test]
fn a_sim_log_gets_the_models_names_limits_and_reference() {
    use daemon::log::{Record, RunMeta};
    let meta = RunMeta::new("sim")
        .with("plant", "segway")
        .with("controller", "rg-rr")
        .with("period_s", "0.01");
    let model = plant::builtin::model("segway", plant::Loop::PreStabilized, Some(0.01)).unwrap();
    let v = model
        .reference_to_input(&nalgebra::DVector::from_column_slice(&[5.0]))
        .unwrap();
    let step = |k: u64| {
        serde_json::to_value(ControllerStep {
            step: k,
            downlink: None,
            r: v.as_slice().to_vec(),
            command: wire::Command::Empty,
            solve_us: 1.0,
            sent: true,
            feasible: false,
        })
        .unwrap()
    };
    let mut msgs = Vec::new();
    for k in 1..=5 {
        msgs.push(("/controller/step", CS, k * 10_000_000, step(k)));
        msgs.push((
            "/plant/state",
            PS,
            k * 10_000_000,
            state(k, 1.0, [0.01, 2.0]),
        ));
    }
    assert_eq!(ControllerStep::SCHEMA_NAME, CS);
    let d = LogDrawing::from_log(&contents(meta, msgs)).unwrap();
    assert_eq!(d.clock, Clock::Steps { period: 0.01 });
    assert_eq!(d.title, "sim log run.mcap: segway / rg-rr");
    let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
    assert_eq!(
        descs,
        [
            "tracked output",
            "tilt [rad]",
            "motor voltage [V]",
            "input v (inner loop)"
        ]
    );
    assert_eq!(d.panels[1].limits, (Some(-0.1), Some(0.1)));
    assert_eq!(d.panels[2].limits, (Some(-11.0), Some(11.0)));
    // The reference, handed to the RG as v, is drawn back in metres.
    let reference = &d.panels[0].lines[0];
    assert_eq!(reference.label, "reference");
    assert!(reference.points.iter().all(|p| (p.1 - 5.0).abs() < 1e-9));
    // C_out x of the true state: the wheel radius times the wheel angle.
    let tracked = &d.panels[0].lines[1];
    assert_eq!(tracked.points[0], (0.01, model.c_out[(0, 0)]));
    assert_eq!(d.panels[0].mark.as_ref().unwrap().1, "fell at 0.03 s");
    // The input is held over its step.
    assert_eq!(d.panels[3].lines[0].points.len(), 10);
    assert_eq!(
        d.panels[3].lines[0].points.last(),
        Some(&(0.060000000000000005, 1.0))
    );
    // No arrivals logged, none derived (the controller steps had no downlink at all).
    assert_eq!(d.links.len(), 1);
    assert_eq!(d.links[0].name, "downlink");
    assert!(d.links[0].arrivals.iter().all(|a| !a.1));
}

#[test]
fn without_a_period_or_with_restarting_steps_the_log_time_is_the_clock() {
    use daemon::log::RunMeta;
    let msgs = |steps: &[u64]| {
        steps
            .iter()
            .enumerate()
            .map(|(i, k)| {
                let ns = 5_000_000_000 + i as u64 * 20_000_000;
                ("/plant/state", PS, ns, state(*k, 0.0, [0.0, 0.0]))
            })
            .collect::<Vec<_>>()
    };
    let d = LogDrawing::from_log(&contents(RunMeta::new("plant"), msgs(&[1, 2, 3]))).unwrap();
    assert_eq!(
        d.clock,
        Clock::LogTime {
            t0_ns: 5_000_000_000
        }
    );
    // No model: the state components and y[j], without limits.
    let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
    assert_eq!(descs, ["state x (true)", "y[0]", "y[1]", "input u"]);
    assert_eq!(d.panels[0].lines.len(), 4);
    assert_eq!(d.panels[1].limits, (None, None));
    assert_eq!(d.panels[1].lines[0].points[2], (0.04, 0.0));

    let meta = RunMeta::new("plant").with("period_ms", "10");
    let d = LogDrawing::from_log(&contents(meta.clone(), msgs(&[1, 2, 3]))).unwrap();
    assert_eq!(d.clock, Clock::Steps { period: 0.01 });
    // A second session restarts the steps: the log time keeps them apart.
    let d = LogDrawing::from_log(&contents(meta, msgs(&[1, 2, 1, 2]))).unwrap();
    assert!(matches!(d.clock, Clock::LogTime { .. }));
}

#[test]
fn a_controller_log_derives_the_downlink_from_fresh_measurements() {
    use daemon::log::RunMeta;
    let meta = RunMeta::new("controller")
        .with("plant", "segway")
        .with("controller", "mpc-tracking")
        .with("period_s", "0.01");
    let msgs = (1..=4u64)
        .map(|k| {
            // Step 3 got a stale measurement (of step 1), step 4 none.
            let downlink = match k {
                3 => Some(1),
                4 => None,
                _ => Some(k - 1),
            }
            .map(|s| wire::Downlink {
                step: s,
                x: vec![s as f64, 0.0, 0.0, 0.0],
                u: vec![0.5],
                s: Vec::new(),
            });
            let json = serde_json::to_value(ControllerStep {
                step: k,
                downlink,
                r: vec![2.0],
                command: wire::Command::Sequence {
                    q: k,
                    inputs: vec![vec![k as f64], vec![0.0]],
                },
                solve_us: 1.0,
                sent: true,
                feasible: true,
            })
            .unwrap();
            ("/controller/step", CS, k * 10_000_000, json)
        })
        .collect();
    let d = LogDrawing::from_log(&contents(meta, msgs)).unwrap();
    let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
    assert_eq!(descs, ["tracked output", "input u"]);
    // MPC is handed the reference in output units.
    assert!(d.panels[0].lines[0].points.iter().all(|p| p.1 == 2.0));
    assert_eq!(d.panels[0].lines[1].label, "as received");
    let labels: Vec<&str> = d.panels[1].lines.iter().map(|l| l.label.as_str()).collect();
    assert_eq!(labels, ["as received", "command"]);
    assert_eq!(d.links.len(), 1);
    assert_eq!(
        d.links[0].arrivals,
        [(0.0, true), (0.01, true), (0.02, false), (0.03, false)]
    );
    assert_eq!(d.links[0].stats(), (0.5, 2));
    assert_eq!(d.links[0].lost_runs(Some(0.01)), [(0.02, 0.04)]);
}
