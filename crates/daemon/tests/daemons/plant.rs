//! `safeloop-plant` as a process: driven over iceoryx2 by an `ActuatorLink`, stopped by
//! SIGTERM or `--steps`, its JSON summary and MCAP log checked; bad configs exit 2 naming
//! the key.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use daemon::log::{PlantState, read_log};
use daemon::plant_link::ActuatorLink;
use plant::builtin;
use plant::disturbance::{Disturbance, DisturbanceMode, StreamSeeds};
use plant::process::PlantProcess;

const BIN: &str = env!("CARGO_BIN_EXE_safeloop-plant");
/// Generous against VM stalls; a broken daemon fails the test within it.
const WAIT: Duration = Duration::from_secs(10);

fn unique_service(test: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("safeloop-test/plant-{test}/{}-{nanos}", std::process::id())
}

/// Kills the daemon if a test fails before it exited.
struct Daemon {
    child: Child,
    stderr: mpsc::Receiver<String>,
}

impl Daemon {
    fn start(config: &Path, extra: &[&str]) -> Daemon {
        let mut child = Command::new(BIN)
            .arg("--config")
            .arg(config)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start safeloop-plant");
        let err = child.stderr.take().expect("stderr");
        let (tx, stderr) = mpsc::channel();
        thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        Daemon { child, stderr }
    }

    fn wait_ready(&self) -> String {
        let end = Instant::now() + WAIT;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.stderr.recv_timeout(left) {
                Ok(line) if line.contains("ready on service") => return line,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        panic!("safeloop-plant did not print its ready line");
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill -{sig}");
    }

    /// Waits for the exit; returns the status, stdout and stderr.
    fn wait(mut self) -> (ExitStatus, String, String) {
        let end = Instant::now() + WAIT;
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("status") {
                break s;
            }
            assert!(Instant::now() < end, "safeloop-plant did not exit");
            thread::sleep(Duration::from_millis(10));
        };
        let mut out = String::new();
        self.child
            .stdout
            .take()
            .expect("stdout")
            .read_to_string(&mut out)
            .expect("read stdout");
        // The reader thread ends at EOF; wait for it so no line is lost.
        let mut err = Vec::new();
        while let Ok(line) = self.stderr.recv_timeout(WAIT) {
            err.push(line);
        }
        (status, out, err.join("\n"))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

const SEGWAY: &str = r#"
[plant]
model = "segway"
loop = "pre-stabilized"
x0 = [0.0, 0.02, 0.0, 0.0]
disturbance = "uniform"
seed = 3

[link]
service = "SERVICE"

[log]
path = "plant.mcap"
"#;

fn input(k: u64) -> Vec<f64> {
    vec![0.5 * ((k as f64) * 0.02).sin()]
}

/// The same plant in this process, to compare the daemon's answers with.
fn reference_process() -> PlantProcess {
    let seeds = StreamSeeds::from_seed(3);
    let p = builtin::plant("segway", plant::Loop::PreStabilized, None, seeds.sensors).unwrap();
    let d = Disturbance::new(
        DisturbanceMode::Uniform,
        p.model().bw.clone(),
        seeds.disturbance,
    );
    PlantProcess::new(p, d, &[0.0, 0.02, 0.0, 0.0]).unwrap()
}

#[test]
fn serves_500_lock_step_inputs_then_stops_on_sigterm_with_summary_and_log() {
    let _g = crate::harness::serial();
    let dir = tempfile::tempdir().expect("tempdir");
    let service = unique_service("sigterm");
    let config = dir.path().join("plant.toml");
    std::fs::write(&config, SEGWAY.replace("SERVICE", &service)).expect("config");
    let daemon = Daemon::start(&config, &[]);
    let ready = daemon.wait_ready();
    assert!(ready.contains(&service), "{ready}");

    let mut reference = reference_process();
    let mut link = ActuatorLink::open(&service).expect("link");
    let session = 0x5afe;
    let x0 = link.hello(session, WAIT).expect("the plant answers");
    assert_eq!(x0, reference.on_hello(session).x);
    for k in 0..500 {
        let u = input(k);
        link.send_input(session, k, &u).expect("send");
        let got = link
            .wait_state(session, k + 1, WAIT)
            .expect("wait")
            .unwrap_or_else(|| panic!("no state for step {}", k + 1));
        let want = reference.on_input(session, k, &u).expect("reference");
        assert_eq!(got.x, want.state.x, "x_{} bit for bit", k + 1);
        assert!(!got.fallen);
    }
    link.bye(session).expect("bye");
    daemon.signal("TERM");
    let (status, out, err) = daemon.wait();
    assert!(status.success(), "{status}\n{err}");

    let line = out.lines().last().expect("a summary line");
    let summary: serde_json::Value = serde_json::from_str(line).expect("JSON summary");
    assert_eq!(summary["steps"], 500, "{summary}");
    let want = reference.stats();
    assert_eq!(summary["violations"], want.violations);
    assert_eq!(summary["max_excess"].as_f64(), Some(want.max_excess));
    let max_abs: Vec<f64> = serde_json::from_value(summary["max_abs_y"].clone()).expect("array");
    assert_eq!(max_abs, want.max_abs_y);
    assert_eq!(summary["fallen"], false);

    let log = read_log(&dir.path().join("plant.mcap")).expect("the log");
    assert!(!log.truncated, "{:?}", log.truncation);
    assert_eq!(log.meta.role(), Some("plant"));
    let recs = log
        .records::<PlantState>("/plant/state")
        .expect("PlantState records");
    assert_eq!(recs.len(), 500);
    for (k, (_, r)) in recs.iter().enumerate() {
        assert_eq!(r.step, k as u64);
        // Within an ulp, not bit for bit: the log is JSON, and serde_json parses floats
        // exactly only with its `float_roundtrip` feature.
        let u = input(k as u64);
        assert!(
            (r.u[0] - u[0]).abs() <= 1e-15,
            "u of step {k}: {:?} vs {u:?}",
            r.u
        );
    }
}

#[test]
fn steps_flag_stops_after_n_inputs() {
    let _g = crate::harness::serial();
    let dir = tempfile::tempdir().expect("tempdir");
    let service = unique_service("steps");
    let config = dir.path().join("plant.toml");
    std::fs::write(
        &config,
        "[plant]\nmodel = \"double-integrator\"\nloop = \"open-loop\"\n",
    )
    .expect("config");
    let daemon = Daemon::start(&config, &["--service", &service, "--steps", "20"]);
    let mut link = ActuatorLink::open(&service).expect("link");
    assert_eq!(link.hello(1, WAIT).expect("hello"), vec![0.0, 0.0]);
    for k in 0..20 {
        link.send_input(1, k, &[1.0]).expect("send");
        assert!(
            link.wait_state(1, k + 1, WAIT).expect("wait").is_some(),
            "state {}",
            k + 1
        );
    }
    let (status, out, err) = daemon.wait();
    assert!(status.success(), "{status}\n{err}");
    assert!(out.contains("\"steps\":20"), "{out}");
}

#[test]
fn sigint_before_any_actuator_exits_0_with_an_empty_summary() {
    let _g = crate::harness::serial();
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("plant.toml");
    std::fs::write(
        &config,
        "[plant]\nmodel = \"segway-nonlinear\"\nloop = \"open-loop\"\n",
    )
    .expect("config");
    let service = unique_service("sigint");
    let daemon = Daemon::start(&config, &["--service", &service]);
    daemon.wait_ready();
    daemon.signal("INT");
    let (status, out, err) = daemon.wait();
    assert!(status.success(), "{status}\n{err}");
    assert!(out.contains("\"steps\":0"), "{out}");
}

fn bad_config(text: &str, key: &str) {
    // A unique service, in case a bad config were accepted and the daemon opened the link.
    let text = if text.contains("[link]") {
        text.to_string()
    } else {
        format!("{text}\n[link]\nservice = \"{}\"\n", unique_service("bad"))
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("plant.toml");
    std::fs::write(&config, &text).expect("config");
    let daemon = Daemon::start(&config, &[]);
    let (status, out, err) = daemon.wait();
    assert_eq!(
        status.code(),
        Some(2),
        "{text}\nstdout: {out}\nstderr: {err}"
    );
    assert!(err.contains(key), "{key} not named in: {err}");
    assert!(!err.contains("ready on service"), "{err}");
}

#[test]
fn bad_configs_exit_2_naming_the_key() {
    let _g = crate::harness::serial();
    let ok = "[plant]\nmodel = \"segway\"\nloop = \"pre-stabilized\"\n";
    bad_config(&ok.replace("model", "modle"), "modle");
    bad_config(&format!("{ok}speed = 3\n"), "speed");
    bad_config(&format!("{ok}[link]\nservce = \"x\"\n"), "servce");
    bad_config(&format!("{ok}[link]\nservice = \"\"\n"), "link.service");
    bad_config(&format!("{ok}[logs]\npath = \"x\"\n"), "logs");
    bad_config("[plant]\nmodel = \"segway\"\n", "loop");
    bad_config(&ok.replace("\"segway\"", "\"segwya\""), "plant.model");
    bad_config(&ok.replace("\"segway\"", "\"missing.toml\""), "plant.model");
    bad_config(&ok.replace("pre-stabilized", "closed"), "plant.loop");
    bad_config(
        &format!("{ok}disturbance = \"gauss\"\n"),
        "plant.disturbance",
    );
    bad_config(&format!("{ok}x0 = [0.0, 1.0]\n"), "plant.x0");
    bad_config(&format!("{ok}x0 = [0.0, \"a\", 0, 0]\n"), "plant.x0");
    bad_config(&format!("{ok}period_ms = -5\n"), "plant.period_ms");
    bad_config(&format!("{ok}seed = -1\n"), "plant.seed");
    bad_config("[plant\n", "plant.toml");
    let long = "x".repeat(300);
    bad_config(
        &format!("{ok}[link]\nservice = \"{long}\"\n"),
        "[link] service",
    );
}

#[test]
fn a_missing_config_file_exits_2() {
    let _g = crate::harness::serial();
    let daemon = Daemon::start(Path::new("/nonexistent/plant.toml"), &[]);
    let (status, _, err) = daemon.wait();
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("/nonexistent/plant.toml"), "{err}");
}

#[test]
fn a_user_model_file_is_read_relative_to_the_config() {
    let _g = crate::harness::serial();
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(
        dir.path().join("cart.toml"),
        "period = 0.01\nA = [[1.0, 0.01], [0.0, 1.0]]\nB = [[0.0], [0.01]]\n\
         C = [[0.0, 1.0]]\nD = [[0.0]]\nH = [[1.0], [-1.0]]\nh = [1.0, 1.0]\n",
    )
    .expect("model");
    let config = dir.path().join("plant.toml");
    std::fs::write(
        &config,
        "[plant]\nmodel = \"cart.toml\"\nloop = \"open-loop\"\nx0 = [1.0, 0.5]\n",
    )
    .expect("config");
    let service = unique_service("file");
    // Started from another directory: the model path is the config's, not the cwd's.
    let daemon = Daemon::start(&config, &["--service", &service, "--steps", "3"]);
    let mut link = ActuatorLink::open(&service).expect("link");
    assert_eq!(link.hello(2, WAIT).expect("hello"), vec![1.0, 0.5]);
    let mut x = vec![1.0, 0.5];
    for k in 0..3 {
        link.send_input(2, k, &[2.0]).expect("send");
        let r = link
            .wait_state(2, k + 1, WAIT)
            .expect("wait")
            .expect("state");
        x = vec![x[0] + 0.01 * x[1], x[1] + 0.01 * 2.0];
        assert_eq!(r.x, x);
    }
    let (status, out, err) = daemon.wait();
    assert!(status.success(), "{status}\n{err}");
    // Velocity 0.5 -> 0.56 stays within |v| <= 1.
    assert!(out.contains("\"violations\":0"), "{out}");
}
