//! The multi-agent loop across real daemons on loopback: one `safeloop-controller` with a
//! `[multi]` section serving the two agents of `segway-pair`, one `safeloop-actuator` and one
//! `safeloop-plant` per agent, the loss proxy replaying a bundled trace on every link; one
//! actuator killed and restarted mid-run. Safety is judged on each plant's true state and on
//! the distance computed from both.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use daemon::log::{PlantState, read_log};
use daemon::multi::{MultiSession, MultiSetupOptions, MultiStart};
use daemon::proxy::{self, ProxyConfig};

use crate::harness::{bin, free_port, repo, serial};

/// A child process with its output in files, killed when dropped.
struct Proc {
    child: Child,
    err: PathBuf,
}

impl Proc {
    fn start(dir: &Path, name: &str, exe: &str, args: &[&str]) -> Proc {
        let out = std::fs::File::create(dir.join(format!("{name}.out"))).expect("out file");
        let err_path = dir.join(format!("{name}.err"));
        let err = std::fs::File::create(&err_path).expect("err file");
        let child = Command::new(bin(exe))
            .current_dir(dir)
            .env("SAFELOOP_CACHE_DIR", dir.join("design-cache"))
            .args(args)
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .expect("spawn a daemon");
        Proc {
            child,
            err: err_path,
        }
    }

    fn wait_for(&self, needle: &str, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if std::fs::read_to_string(&self.err).is_ok_and(|t| t.contains(needle)) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// Waits (bounded) for the process to exit on its own; its exit code, `None` on timeout.
    fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// SIGTERM, then waits (bounded); SIGKILL if it does not stop.
    fn terminate(mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn local(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

/// The bundled trace with its rows read as 10 ms steps (the bundled traces are sampled at
/// 5 ms; the loss pattern row k = step k is replayed unchanged).
fn trace_at_10ms(dir: &Path) -> String {
    let text = std::fs::read_to_string(repo().join("traces/good-with-outage.trace"))
        .expect("bundled trace");
    let text = text.replacen("# period: 0.005 s", "# period: 0.01 s", 1);
    let path = dir.join("trace-10ms.trace");
    std::fs::write(&path, text).expect("write trace");
    format!("trace:{}", path.display())
}

/// Sets `multi.agents[k].actuator` in the controller configuration.
fn point_controller_at(path: &Path, k: usize, to: SocketAddr) {
    let mut doc: toml::Table = std::fs::read_to_string(path)
        .expect("read")
        .parse()
        .expect("TOML");
    let agents = doc["multi"]["agents"].as_array().expect("agents").clone();
    let mut agents = agents;
    agents[k]
        .as_table_mut()
        .expect("agent table")
        .insert("actuator".into(), toml::Value::String(to.to_string()));
    doc.get_mut("multi")
        .and_then(toml::Value::as_table_mut)
        .expect("multi")
        .insert("agents".into(), toml::Value::Array(agents));
    std::fs::write(path, toml::to_string(&doc).expect("ser")).expect("write");
}

/// Per joint step, each agent's true state, from the plant logs aligned by the controller's
/// session records; an agent without a record at a step (its actuator dead, so its lock-step
/// plant did not move) keeps its last state.
fn joint_states(dir: &Path, ctrl: &daemon::log::LogContents) -> Vec<Vec<Option<Vec<f64>>>> {
    let start = ctrl.records::<MultiStart>("/multi/start").expect("start")[0]
        .1
        .clone();
    let sessions: Vec<MultiSession> = ctrl
        .records::<MultiSession>("/multi/session")
        .expect("sessions")
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    let mut per_agent = Vec::new();
    for k in 0..2 {
        let plant = read_log(&dir.join(format!("agent{}-plant.mcap", k + 1))).expect("plant log");
        let recs = plant.records::<PlantState>("/plant/state").expect("states");
        // Plant sessions: the step index starts again at a new actuator session.
        let offsets: Vec<i64> = sessions
            .iter()
            .filter(|s| s.agent == k)
            .map(|s| s.offset)
            .collect();
        assert_eq!(offsets[0], start.offsets[k]);
        let (mut session, mut prev) = (0usize, None::<u64>);
        let mut by_t = std::collections::BTreeMap::new();
        for (_, r) in recs {
            if prev.is_some_and(|p| r.step < p) {
                session += 1;
            }
            prev = Some(r.step);
            for v in [&r.x, &r.u] {
                assert!(v.iter().all(|x| x.is_finite()));
            }
            assert!(
                !r.violation,
                "agent {} violates at its step {}",
                k + 1,
                r.step
            );
            let Some(o) = offsets.get(session) else {
                continue;
            };
            let t = r.step as i64 - o;
            if t >= 0 {
                by_t.insert(t as u64, r.x.clone());
            }
        }
        per_agent.push(by_t);
    }
    let last = per_agent.iter().filter_map(|m| m.keys().next_back()).min();
    let mut out = Vec::new();
    let mut held: Vec<Option<Vec<f64>>> = vec![None, None];
    for t in 0..=last.copied().unwrap_or(0) {
        for k in 0..2 {
            if let Some(x) = per_agent[k].get(&t) {
                held[k] = Some(x.clone());
            }
        }
        out.push(held.clone());
    }
    out
}

#[test]
fn segway_pair_over_netem_with_an_actuator_restart() {
    let _serial = serial();
    let t_begin = Instant::now();
    let dir = std::env::temp_dir().join(format!("safeloop-multi-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let opts = MultiSetupOptions {
        reference: "piecewise:1@0.2;2@5.5".into(),
        base_port: free_port().clamp(20_000, 60_000),
        service: Some(format!("safeloop-test/multi-{}", std::process::id())),
        ..MultiSetupOptions::default()
    };
    daemon::multi::setup_write(&opts, &dir, false)
        .unwrap_or_else(|e| panic!("setup: {}", daemon::shell::render(&e)));
    let trace = trace_at_10ms(&dir);
    let cfg: daemon::multi::MultiConfig = daemon::config::load(&dir.join("controller.toml"))
        .expect("controller config")
        .0;
    // One proxy per agent: its uplink and its downlink replay the trace.
    let mut proxies = Vec::new();
    let mut downlink_to = Vec::new();
    for (k, a) in cfg.multi.agents.iter().enumerate() {
        let (listen, fwd) = (free_port(), free_port());
        let mut p = ProxyConfig::new(local(listen), a.actuator);
        p.forward_bind = local(fwd);
        p.controller = Some(a.listen);
        p.uplink = trace.parse().expect("trace spec");
        p.downlink = trace.parse().expect("trace spec");
        p.period = 0.01;
        proxies.push(proxy::spawn(p).expect("proxy"));
        point_controller_at(&dir.join("controller.toml"), k, local(listen));
        downlink_to.push(local(fwd).to_string());
    }
    let d = |p: &str| dir.join(p).display().to_string();
    let plants: Vec<Proc> = (0..2)
        .map(|k| {
            let c = d(&format!("agent{}-plant.toml", k + 1));
            Proc::start(
                &dir,
                &format!("plant{k}"),
                "safeloop-plant",
                &["--config", &c],
            )
        })
        .collect();
    let controller = Proc::start(
        &dir,
        "controller",
        "safeloop-controller",
        &["--config", &d("controller.toml")],
    );
    assert!(
        controller.wait_for("listening on", Duration::from_secs(60)),
        "the controller did not start: {}",
        std::fs::read_to_string(&controller.err).unwrap_or_default()
    );
    let start_actuator = |k: usize, name: &str| {
        let c = d(&format!("agent{}-actuator.toml", k + 1));
        Proc::start(
            &dir,
            name,
            "safeloop-actuator",
            &["--config", &c, "--controller", &downlink_to[k]],
        )
    };
    let a1 = start_actuator(0, "actuator0");
    let a2 = start_actuator(1, "actuator1");
    assert!(
        controller.wait_for("joint loop started", Duration::from_secs(20)),
        "no joint loop: {}",
        std::fs::read_to_string(&controller.err).unwrap_or_default()
    );
    let t0 = Instant::now();
    // The pair moves 1 m and rests; agent 1's actuator dies (SIGKILL) at 5.2 s, before the
    // reference moves on to 2 m at 5.5 s. At 6.0 s it is restarted with the configuration
    // `safeloop setup` wrote, u0 = 0: 1 m away from where its plant stands, refused by its
    // monitor (exit 2 naming loop.u0, nothing applied); at 6.8 s it comes back holding the
    // input its plant held.
    std::thread::sleep(Duration::from_millis(5200).saturating_sub(t0.elapsed()));
    drop(a1);
    std::thread::sleep(Duration::from_millis(6000).saturating_sub(t0.elapsed()));
    let mut bad = start_actuator(0, "actuator0-bad-u0");
    let code = bad.wait_exit(Duration::from_secs(10));
    let bad_err = std::fs::read_to_string(&bad.err).unwrap_or_default();
    assert_eq!(code, Some(2), "the bad u0 was not refused: {bad_err}");
    assert!(
        bad_err.contains("loop.u0") && bad_err.contains("not admissible"),
        "{bad_err}"
    );
    drop(bad);
    std::thread::sleep(Duration::from_millis(6800).saturating_sub(t0.elapsed()));
    let sys = multi::system::builtin("segway-pair", Some(0.01)).expect("pair");
    let held = sys.reference_to_input(&[1.0]).expect("input")[0];
    let a1_cfg = dir.join("agent1-actuator.toml");
    let mut doc: toml::Table = std::fs::read_to_string(&a1_cfg).unwrap().parse().unwrap();
    doc["loop"].as_table_mut().unwrap().insert(
        "u0".into(),
        toml::Value::Array(vec![toml::Value::Float(held)]),
    );
    std::fs::write(&a1_cfg, toml::to_string(&doc).unwrap()).unwrap();
    let a1 = start_actuator(0, "actuator0-restart");
    std::thread::sleep(Duration::from_millis(12300).saturating_sub(t0.elapsed()));
    controller.terminate();
    for p in [a1, a2] {
        p.terminate();
    }
    for p in plants {
        p.terminate();
    }
    let mut dropped = 0;
    for p in proxies {
        let c = p.stop().expect("proxy ran");
        dropped += c.uplink.dropped + c.downlink.dropped;
    }
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("controller.out")).expect("summary"),
    )
    .expect("summary JSON");
    let ctrl = read_log(&dir.join("controller.mcap")).expect("controller log");
    let states = joint_states(&dir, &ctrl);
    // The distance row of the joint model, judged on the two true states.
    let n = sys.model.n();
    let row = sys.model.c.nrows() - 1;
    let pos = |x: &[f64]| sys.model.c_out[(0, 0)] * x[0];
    let (mut dmin, mut dmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut before_kill = None;
    for (t, s) in states.iter().enumerate() {
        let (Some(x1), Some(x2)) = (&s[0], &s[1]) else {
            continue;
        };
        let mut x = nalgebra::DVector::zeros(n);
        x.rows_mut(0, 4).copy_from_slice(x1);
        x.rows_mut(4, 4).copy_from_slice(x2);
        let y = (sys.model.c.row(row) * &x)[0];
        dmin = dmin.min(y);
        dmax = dmax.max(y);
        if t == 500 {
            before_kill = Some((pos(x1), pos(x2)));
        }
    }
    let last = states.last().expect("steps");
    let (x1, x2) = (last[0].clone().unwrap(), last[1].clone().unwrap());
    eprintln!(
        "multi: {} joint steps, distance - 0.5 in [{dmin:.4}, {dmax:.4}] m, at 5 s {before_kill:?}, \
         end ({:.4}, {:.4}) m, {dropped} packets dropped, summary {summary}, {:.1} s",
        states.len(),
        pos(&x1),
        pos(&x2),
        t_begin.elapsed().as_secs_f64()
    );
    assert!(
        dmin >= -0.1 - 1e-9 && dmax <= 0.1 + 1e-9,
        "distance left its band"
    );
    let (p1, p2) = before_kill.expect("a state at 5 s");
    assert!(
        (p1 - 1.0).abs() < 0.02 && (p2 - 1.0).abs() < 0.02,
        "1 m not reached"
    );
    assert!(
        (pos(&x1) - 2.0).abs() < 0.02 && (pos(&x2) - 2.0).abs() < 0.02,
        "the pair did not resume to 2 m"
    );
    assert!(dropped > 0, "the proxies dropped nothing");
    assert_eq!(summary["sessions"][0], 2, "agent 1's restart was not seen");
    assert_eq!(summary["restarts_inadmissible"], 0);
    // Replay: the same commands from the log.
    let rep = daemon::multi::replay(&dir.join("controller.mcap")).expect("replay");
    assert!(rep.steps > 1000, "replayed {} steps", rep.steps);
    assert_eq!(
        rep.mismatch_count, 0,
        "replay differs at {:?}",
        rep.mismatches
    );
    assert!(t_begin.elapsed() < Duration::from_secs(30));
}

/// With `[multi]`, the single-agent flags would be ignored: each is refused with exit 2
/// naming it, before anything is bound.
#[test]
fn a_multi_configuration_refuses_the_single_agent_flags() {
    let dir = std::env::temp_dir().join(format!("safeloop-multi-flags-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = MultiSetupOptions {
        base_port: free_port().clamp(20_000, 60_000),
        ..MultiSetupOptions::default()
    };
    daemon::multi::setup_write(&opts, &dir, false)
        .unwrap_or_else(|e| panic!("setup: {}", daemon::shell::render(&e)));
    let cfg = dir.join("controller.toml").display().to_string();
    for (flag, value) in [
        ("--listen", "127.0.0.1:9"),
        ("--actuator", "127.0.0.1:9"),
        ("--controller", "rg-rr"),
    ] {
        let out = Command::new(bin("safeloop-controller"))
            .args(["--config", &cfg, flag, value])
            .stdin(Stdio::null())
            .output()
            .expect("run the controller");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {err}");
        assert!(
            err.contains(flag) && err.contains("[multi]"),
            "{flag}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
