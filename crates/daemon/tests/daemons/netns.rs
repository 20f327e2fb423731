//! The trace recorder across two network namespaces joined by a veth pair, with the loss
//! proxy in between replaying a known trace: the recorder recovers the trace, and every
//! difference is a probe that arrived late (the machine's own stall), told apart by its
//! sequence number from a probe the channel dropped, which never arrives at all. A control
//! run without the proxy measures those machine-caused losses on their own.
//!
//! The namespaces (`slA<pid>`, `slB<pid>`) are created here and removed afterwards, also on
//! failure. Each side runs in its own process: this test binary re-executed under
//! `ip netns exec` in the role given by `SAFELOOP_NETNS_ROLE` (see `netns_role_helper`).
//! Nothing is sent outside the two namespaces.
//!
//! ```text
//!  ns A                          ns B
//!  recorder 10.77.0.1:40003 ---> proxy listen 10.77.0.2:40000 --> echo 127.0.0.1:40001
//!           <------------------- proxy fwd-side 127.0.0.1:40002 <--
//! ```

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use daemon::proxy::{self, ProxyConfig, ProxyCounters};
use daemon::recorder::{self, Fate, RecordSummary, RecorderConfig};
use netem::TraceFile;
use netem::channel::ChannelSpec;

const PERIOD: Duration = Duration::from_millis(5);

fn env(k: &str) -> String {
    std::env::var(k).unwrap_or_else(|_| panic!("helper needs {k}"))
}

fn addr(k: &str) -> SocketAddr {
    env(k).parse().unwrap()
}

/// Not a test on its own: the body of the child processes (ignored, so a plain
/// `cargo test` never runs it; the parent runs it with `--ignored --exact`).
#[test]
#[ignore]
fn netns_role_helper() {
    let Ok(role) = std::env::var("SAFELOOP_NETNS_ROLE") else {
        return;
    };
    let secs: u64 = env("SL_SECS").parse().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    match role.as_str() {
        "proxy" => {
            let mut c = ProxyConfig::new(addr("SL_LISTEN"), addr("SL_FORWARD"));
            c.forward_bind = addr("SL_FORWARD_BIND");
            c.uplink = env("SL_SPEC").parse().unwrap();
            c.downlink = c.uplink.clone();
            c.period = PERIOD.as_secs_f64();
            c.duration = Some(Duration::from_secs(secs));
            let counters = proxy::spawn(c).unwrap().join().unwrap();
            std::fs::write(env("SL_OUT"), serde_json::to_string(&counters).unwrap()).unwrap();
        }
        "echo" => {
            let mut c = RecorderConfig::new(addr("SL_BIND"), addr("SL_PEER"));
            c.period = PERIOD;
            c.duration = Duration::from_secs(secs);
            let s = recorder::echo(&c, stop).unwrap();
            std::fs::write(env("SL_OUT"), serde_json::to_string(&s).unwrap()).unwrap();
        }
        "record" => {
            let mut c = RecorderConfig::new(addr("SL_BIND"), addr("SL_PEER"));
            c.period = PERIOD;
            c.duration = Duration::from_secs(secs);
            // Two namespaces of one machine share its clock.
            c.same_clock = true;
            let (trace, summary) = recorder::record(&c, stop).unwrap();
            let out = env("SL_OUT");
            trace.write(format!("{out}.trace")).unwrap();
            std::fs::write(out, serde_json::to_string(&summary).unwrap()).unwrap();
        }
        other => panic!("unknown role {other}"),
    }
}

fn sh(args: &[&str]) -> Result<(), String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The two namespaces and their veth pair; dropped = deleted.
struct Netns {
    a: String,
    b: String,
}

impl Netns {
    fn create() -> Result<Self, String> {
        let pid = std::process::id();
        let n = Netns {
            a: format!("slA{pid}"),
            b: format!("slB{pid}"),
        };
        let (va, vb) = (format!("slva{pid}"), format!("slvb{pid}"));
        sh(&["ip", "netns", "add", &n.a])?;
        sh(&["ip", "netns", "add", &n.b])?;
        sh(&[
            "ip", "link", "add", &va, "netns", &n.a, "type", "veth", "peer", "name", &vb, "netns",
            &n.b,
        ])?;
        for (ns, dev, ip) in [(&n.a, &va, "10.77.0.1/24"), (&n.b, &vb, "10.77.0.2/24")] {
            sh(&["ip", "-n", ns, "addr", "add", ip, "dev", dev])?;
            sh(&["ip", "-n", ns, "link", "set", dev, "up"])?;
            sh(&["ip", "-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(n)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Deleting a namespace deletes its end of the veth, and with it the pair.
        let _ = sh(&["ip", "netns", "del", &self.a]);
        let _ = sh(&["ip", "netns", "del", &self.b]);
    }
}

fn skip_reason() -> Option<String> {
    let uid = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(1).map(str::to_string))
        })
        .unwrap_or_default();
    if uid != "0" {
        return Some(format!(
            "not root (uid {uid}): cannot create network namespaces"
        ));
    }
    if Command::new("ip").arg("-V").output().is_err() {
        return Some("`ip` (iproute2) not found".into());
    }
    None
}

/// Starts this test binary in namespace `ns` in the given role.
fn spawn_role(ns: &str, role: &str, vars: &[(&str, String)]) -> Child {
    let exe = std::env::current_exe().unwrap();
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns])
        .arg(exe)
        .args([
            "--ignored",
            "--exact",
            // The test's path in this binary (a module of `main.rs`).
            "netns::netns_role_helper",
            "--test-threads=1",
        ])
        .env("SAFELOOP_NETNS_ROLE", role)
        .stdout(Stdio::null());
    for (k, v) in vars {
        c.env(k, v);
    }
    c.spawn().unwrap()
}

/// Waits for a child for at most `limit`; kills it (by its own handle) if it overstays.
fn wait(mut child: Child, limit: Duration, what: &str) {
    let t = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success(), "{what} failed: {st}");
            return;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn out_path(dir: &Path, name: &str) -> String {
    dir.join(name).to_string_lossy().into_owned()
}

/// One recording from ns A to ns B; `spec` = Some(trace) puts the proxy in between.
fn recording(
    n: &Netns,
    dir: &Path,
    secs: u64,
    spec: Option<&ChannelSpec>,
    tag: &str,
) -> (TraceFile, RecordSummary, Option<ProxyCounters>) {
    let echo_secs = (secs + 15).to_string();
    let mut proxy_child = None;
    let (echo_bind, echo_peer, rec_peer) = match spec {
        Some(s) => {
            proxy_child = Some(spawn_role(
                &n.b,
                "proxy",
                &[
                    ("SL_LISTEN", "10.77.0.2:40000".into()),
                    ("SL_FORWARD", "127.0.0.1:40001".into()),
                    ("SL_FORWARD_BIND", "127.0.0.1:40002".into()),
                    ("SL_SPEC", s.to_string()),
                    ("SL_SECS", (secs + 6).to_string()),
                    ("SL_OUT", out_path(dir, &format!("{tag}-proxy.json"))),
                ],
            ));
            ("127.0.0.1:40001", "127.0.0.1:40002", "10.77.0.2:40000")
        }
        None => ("10.77.0.2:40011", "10.77.0.1:40013", "10.77.0.2:40011"),
    };
    let echo = spawn_role(
        &n.b,
        "echo",
        &[
            ("SL_BIND", echo_bind.into()),
            ("SL_PEER", echo_peer.into()),
            ("SL_SECS", echo_secs),
            ("SL_OUT", out_path(dir, &format!("{tag}-echo.json"))),
        ],
    );
    // Let the echo and the proxy bind before the first probe.
    std::thread::sleep(Duration::from_millis(500));
    let rec_out = out_path(dir, &format!("{tag}-record.json"));
    let rec = spawn_role(
        &n.a,
        "record",
        &[
            (
                "SL_BIND",
                if spec.is_some() {
                    "10.77.0.1:40003"
                } else {
                    "10.77.0.1:40013"
                }
                .into(),
            ),
            ("SL_PEER", rec_peer.into()),
            ("SL_SECS", secs.to_string()),
            ("SL_OUT", rec_out.clone()),
        ],
    );
    wait(rec, Duration::from_secs(secs + 20), "recorder");
    wait(echo, Duration::from_secs(secs + 20), "echo");
    let counters = proxy_child.map(|p| {
        wait(p, Duration::from_secs(secs + 20), "proxy");
        serde_json::from_str(
            &std::fs::read_to_string(out_path(dir, &format!("{tag}-proxy.json"))).unwrap(),
        )
        .unwrap()
    });
    let summary: RecordSummary =
        serde_json::from_str(&std::fs::read_to_string(&rec_out).unwrap()).unwrap();
    let trace = TraceFile::read(format!("{rec_out}.trace")).unwrap();
    (trace, summary, counters)
}

#[test]
fn recorder_across_namespaces_recovers_the_proxied_trace() {
    let _g = crate::harness::serial();
    if let Some(why) = skip_reason() {
        eprintln!("SKIPPED recorder_across_namespaces_recovers_the_proxied_trace: {why}");
        return;
    }
    let n = Netns::create().expect("create namespaces and veth");
    let dir = std::env::temp_dir().join(format!("safeloop-netns-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bundled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../traces/bad.trace");
    let known = TraceFile::read(&bundled).unwrap();

    // Control run: no proxy, so every loss here is the machines' own.
    let (ctl, cs, _) = recording(&n, &dir, 4, None, "control");
    let ctl_steps = ctl.steps() as f64;
    eprintln!(
        "control run ({} steps, no proxy): late {:?}, never arrived {:?}, unreported {:?}",
        ctl.steps(),
        cs.late,
        cs.lost,
        cs.unknown
    );
    assert_eq!(cs.lost, [0, 0], "the veth itself must not lose packets");

    // Proxy run: 10 s (2000 steps) of bad.trace, into its bad segment (from 5 s).
    let spec = ChannelSpec::Trace {
        path: bundled.clone(),
    };
    let (got, s, counters) = recording(&n, &dir, 10, Some(&spec), "proxy");
    let counters = counters.unwrap();
    eprintln!("proxy counters:\n{counters}");
    let mut exact = 0usize;
    let mut machine = [0usize; 2];
    for (l, name) in ["uplink", "downlink"].iter().enumerate() {
        let want = known.column(known.link_index(name).unwrap());
        for r in &got.rows {
            let k = r.step as usize;
            if r.arrivals[l] == want[k] {
                exact += 1;
                continue;
            }
            // A trace 0 that was recorded as 1 would be a packet the proxy let through
            // wrongly; a trace 1 recorded as 0 must have arrived (late) to be the machine's.
            assert!(
                want[k],
                "{name} step {k}: the trace drops it, yet it arrived in time"
            );
            assert_eq!(
                s.fates[k][l],
                Fate::Late,
                "{name} step {k}: passed by the trace, never arrived"
            );
            machine[l] += 1;
        }
        let zeros = want[..got.steps()].iter().filter(|a| !**a).count();
        eprintln!(
            "{name}: trace drops {zeros} of {} steps; recorded lost-or-late {} = {} channel + {} machine-caused (late)",
            got.steps(),
            got.steps() - got.column(l).iter().filter(|a| **a).count(),
            zeros,
            machine[l]
        );
    }
    eprintln!(
        "recovered {exact} of {} (step, link) flags exactly; machine-caused {:?}; control run machine-caused rate {:.4}",
        2 * got.steps(),
        machine,
        (cs.late[0] + cs.late[1]) as f64 / (2.0 * ctl_steps)
    );
    assert_eq!(got.steps(), 2000);
    assert_eq!(s.unknown, [0, 0]);
    // Machine-caused losses are rare, as in the control run (VM stalls: a few per 10 s).
    assert!(machine[0] + machine[1] <= 80, "{machine:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
