//! `safeloop sim --log` then `safeloop replay`: a recorded run replays identically, and a log
//! whose outputs were altered is caught at the altered step.

use std::path::{Path, PathBuf};
use std::process::Command;

use daemon::log::{ActuatorTick, ControllerStep, RunLog, RunMeta, SessionStart, read_log};
use wire::Command as Cmd;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("safeloop-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn safeloop(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_safeloop"))
        .args(args)
        .output()
        .expect("run safeloop");
    (
        out.status.code().unwrap_or(-1),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

fn record(controller: &str, log: &Path) {
    let (code, text) = safeloop(&[
        "sim",
        "--plant",
        "segway",
        "--controller",
        controller,
        "--reference",
        "step:1",
        "--channel",
        "bernoulli:0.6",
        "--period",
        "5ms",
        "--duration",
        "3",
        "--disturbance",
        "uniform",
        "--log",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{text}");
}

#[test]
fn recorded_simulations_replay_identically() {
    for controller in ["rg-rr", "rg-au", "mpc-tracking"] {
        let log = tmp(&format!("{controller}.mcap"));
        record(controller, &log);
        let (code, text) = safeloop(&["replay", log.to_str().unwrap(), "--json"]);
        assert_eq!(code, 0, "{controller}: {text}");
        let report: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(report["controller_steps"], 600, "{report}");
        assert_eq!(report["actuator_steps"], 600, "{report}");
        assert_eq!(report["mismatch_count"], 0, "{report}");
    }
}

/// Copies a log, changing the command of controller step `bad_step` and the input of actuator
/// step `bad_step`: replay must name both.
fn tampered(src: &Path, dst: &Path, bad_step: u64) {
    let c = read_log(src).unwrap();
    let mut out = RunLog::create(dst, &c.meta).unwrap();
    for m in &c.messages {
        match m.topic.as_str() {
            "/controller/session" | "/actuator/session" => {
                let r: SessionStart = serde_json::from_value(m.json.clone()).unwrap();
                out.write(&m.topic, m.log_time_ns, &r).unwrap();
            }
            "/controller/step" => {
                let mut r: ControllerStep = serde_json::from_value(m.json.clone()).unwrap();
                if r.step == bad_step {
                    r.command = match r.command {
                        Cmd::Input(v) => Cmd::Input(v.iter().map(|x| x + 1e-12).collect()),
                        _ => Cmd::Input(vec![0.123]),
                    };
                }
                out.write(&m.topic, m.log_time_ns, &r).unwrap();
            }
            "/actuator/tick" => {
                let mut r: ActuatorTick = serde_json::from_value(m.json.clone()).unwrap();
                if r.step == bad_step {
                    r.u[0] = f64::from_bits(r.u[0].to_bits() ^ 1);
                }
                out.write(&m.topic, m.log_time_ns, &r).unwrap();
            }
            _ => {}
        }
    }
    out.finish().unwrap();
}

#[test]
fn an_altered_output_is_caught_at_its_step() {
    let log = tmp("good.mcap");
    record("rg-rr", &log);
    let bad = tmp("bad.mcap");
    tampered(&log, &bad, 300);
    let (code, text) = safeloop(&["replay", bad.to_str().unwrap(), "--json"]);
    assert_ne!(code, 0, "a tampered log must fail: {text}");
    let json = text
        .lines()
        .take_while(|l| !l.starts_with("error"))
        .collect::<Vec<_>>()
        .join("\n");
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(report["mismatch_count"], 2, "{report}");
    let steps: Vec<u64> = report["mismatches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, vec![300, 300]);
}

#[test]
fn replay_refuses_what_it_cannot_replay() {
    let (code, text) = safeloop(&["replay", "/nonexistent/run.mcap"]);
    assert_ne!(code, 0);
    assert!(text.contains("/nonexistent/run.mcap"), "{text}");
    let empty = tmp("plant-only.mcap");
    let mut l = RunLog::create(&empty, &RunMeta::new("plant")).unwrap();
    l.event(0, daemon::log::Level::Info, "nothing else")
        .unwrap();
    l.finish().unwrap();
    let (code, text) = safeloop(&["replay", empty.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(
        text.contains("no controller or actuator to replay"),
        "{text}"
    );
}
