//! Runs the real daemons (`safeloop-plant`, `safeloop-actuator`, `safeloop-controller`) as
//! processes on loopback, with the loss proxy ([`daemon::proxy`]) in this process, for the
//! loopback tests.
//!
//! The binaries are the ones Cargo builds for this package's integration tests
//! (`CARGO_BIN_EXE_*`); the configuration is written by [`daemon::setup`]. Each loop gets its
//! own directory, ports, key and iceoryx2 service, so loops never see each other; every wait is
//! bounded, and every child is killed and the proxy stopped when the [`Daemons`] value is
//! dropped.

#![allow(dead_code)]

use std::io::Read as _;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use daemon::proxy::{self, ProxyConfig, ProxyCounters, ProxyHandle};
use daemon::setup::SetupOptions;
use netem::channel::ChannelSpec;

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .expect("crates/daemon has a grandparent")
        .to_path_buf()
}

/// The path of one of this package's binaries.
pub fn bin(name: &str) -> &'static str {
    match name {
        "safeloop-plant" => env!("CARGO_BIN_EXE_safeloop-plant"),
        "safeloop-actuator" => env!("CARGO_BIN_EXE_safeloop-actuator"),
        "safeloop-controller" => env!("CARGO_BIN_EXE_safeloop-controller"),
        other => panic!("no binary {other}"),
    }
}

/// A fresh file path under the system temp dir, unique per process and name.
pub fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("daemon-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir.join(name)
}

/// The design cache of this test process: `safeloop setup` and every controller started here
/// share it (on disk, so the controller processes read what setup built), so each design is
/// built once per test run, not twice per loop.
pub fn design_cache_dir() -> PathBuf {
    std::env::temp_dir().join(format!("safeloop-designs-{}", std::process::id()))
}

/// The design cache of this test process (see [`design_cache_dir`]).
pub fn design_cache() -> &'static sim::DesignCache {
    static CACHE: std::sync::OnceLock<sim::DesignCache> = std::sync::OnceLock::new();
    CACHE.get_or_init(|| sim::DesignCache::with_disk(design_cache_dir()))
}

/// One daemon loop at a time: they share two cores, and timing is judged per run.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A free UDP port on loopback (bound and released: a small race, acceptable in tests).
pub fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

/// What a loop runs.
#[derive(Debug, Clone)]
pub struct LoopSpec {
    /// Plant name.
    pub plant: String,
    /// Controller name.
    pub controller: String,
    /// Period, ms.
    pub period_ms: f64,
    /// Reference spec.
    pub reference: String,
    /// Steps the actuator runs.
    pub steps: u64,
    /// Uplink channel spec of the proxy (`None`: no proxy, direct).
    pub uplink: Option<String>,
    /// Downlink channel spec of the proxy.
    pub downlink: Option<String>,
    /// MPC relative constraint margin (`safeloop setup --margin`).
    pub margin: f64,
}

impl LoopSpec {
    /// The RG on the pre-stabilized Segway at 5 ms, 5 m step, through the bundled bad trace.
    pub fn rg_bad_trace(steps: u64) -> Self {
        let trace = format!("trace:{}", repo().join("traces/bad.trace").display());
        LoopSpec {
            plant: "segway".into(),
            controller: "rg-rr".into(),
            period_ms: 5.0,
            reference: "step:5".into(),
            steps,
            uplink: Some(trace.clone()),
            downlink: Some(trace),
            margin: 0.0,
        }
    }
}

/// The addresses of one loop.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    /// The actuator listens here.
    pub actuator: u16,
    /// The controller listens here.
    pub controller: u16,
    /// The proxy listens here (the controller sends to it).
    pub proxy_listen: u16,
    /// The proxy's actuator-side socket (the actuator sends downlinks to it).
    pub proxy_forward: u16,
}

/// Starts `safeloop-plant` with the loop directory's `plant.toml`.
pub fn spawn_plant(dir: &Path) -> Watched {
    spawn(
        Command::new(bin("safeloop-plant"))
            .arg("--config")
            .arg(dir.join("plant.toml")),
    )
}

/// The running processes of one loop.
pub struct Daemons {
    /// The loop's directory (configs, key, logs).
    pub dir: PathBuf,
    /// Its ports.
    pub ports: Ports,
    /// The spec.
    pub spec: LoopSpec,
    /// Plant process.
    pub plant: Option<Watched>,
    /// Actuator process.
    pub actuator: Option<Watched>,
    /// Controller process.
    pub controller: Option<Watched>,
    /// The proxy, in this process.
    pub proxy: Option<ProxyHandle>,
}

static SEQ: AtomicU32 = AtomicU32::new(0);

/// A child process whose stderr is read as it comes (so a test can wait for a line).
pub struct Watched {
    /// The process.
    pub child: Child,
    stderr: Arc<Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Watched {
    /// Waits until stderr contains `needle` (true) or `timeout` passes or the process exits.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if self
                .stderr
                .lock()
                .map(|s| s.contains(needle))
                .unwrap_or(false)
            {
                return true;
            }
            if let Ok(Some(_)) = self.child.try_wait() {
                return self
                    .stderr
                    .lock()
                    .map(|s| s.contains(needle))
                    .unwrap_or(false);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

/// Starts `cmd` with its stdout and stderr captured.
pub fn spawn(cmd: &mut Command) -> Watched {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}"));
    let stderr = Arc::new(Mutex::new(String::new()));
    let reader = child.stderr.take().map(|mut e| {
        let buf = stderr.clone();
        std::thread::spawn(move || {
            let mut chunk = [0u8; 4096];
            while let Ok(n) = e.read(&mut chunk) {
                if n == 0 {
                    break;
                }
                if let Ok(mut b) = buf.lock() {
                    b.push_str(&String::from_utf8_lossy(&chunk[..n]));
                }
            }
        })
    });
    Watched {
        child,
        stderr,
        reader,
    }
}

/// Output of a finished child.
#[derive(Debug)]
pub struct Finished {
    /// Exit code (None: killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Finished {
    /// The last stdout line parsed as JSON (the daemons' summary).
    pub fn summary(&self) -> serde_json::Value {
        let line = self
            .stdout
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or_else(|| {
                panic!(
                    "no JSON summary on stdout:\n{}\nstderr:\n{}",
                    self.stdout, self.stderr
                )
            });
        serde_json::from_str(line).expect("summary is JSON")
    }
}

/// Waits for `child` to exit within `timeout`, else kills it; returns its output.
pub fn wait_for(mut w: Watched, timeout: Duration) -> Finished {
    let start = Instant::now();
    let status = loop {
        match w.child.try_wait() {
            Ok(Some(s)) => break Some(s),
            Ok(None) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = w.child.kill();
                break w.child.wait().ok();
            }
        }
    };
    let mut stdout = String::new();
    if let Some(mut o) = w.child.stdout.take() {
        let _ = o.read_to_string(&mut stdout);
    }
    if let Some(r) = w.reader.take() {
        let _ = r.join();
    }
    let stderr = w.stderr.lock().map(|s| s.clone()).unwrap_or_default();
    Finished {
        code: status.and_then(|s| s.code()),
        stdout,
        stderr,
    }
}

/// Sends SIGTERM (the daemons finish their logs and print a summary) and waits.
pub fn terminate(child: Watched, timeout: Duration) -> Finished {
    // `kill` from the command line keeps this crate free of unsafe libc calls.
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status();
    wait_for(child, timeout)
}

/// SIGKILL, no chance to clean up.
pub fn kill9(mut child: Watched) -> Finished {
    let _ = child.child.kill();
    wait_for(child, Duration::from_secs(5))
}

impl Daemons {
    /// Writes the loop's configuration with [`daemon::setup`] and starts the plant and the
    /// proxy (not yet the actuator or the controller).
    pub fn prepare(spec: LoopSpec) -> Daemons {
        let n = SEQ.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("safeloop-loop-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("loop dir");
        let ports = Ports {
            actuator: free_port(),
            controller: free_port(),
            proxy_listen: free_port(),
            proxy_forward: free_port(),
        };
        let service = format!("safeloop-test/{}-{n}", std::process::id());
        let options = SetupOptions {
            plant: spec.plant.clone(),
            controller: spec.controller.clone(),
            period_ms: spec.period_ms,
            reference: spec.reference.clone(),
            actuator_port: ports.actuator,
            controller_port: ports.controller,
            service: Some(service),
            margin: spec.margin,
            ..SetupOptions::default()
        };
        if let Err(e) = daemon::setup::write_with(&options, &dir, false, design_cache()) {
            panic!("setup: {}", daemon::shell::render(&e));
        }
        let mut d = Daemons {
            dir,
            ports,
            spec,
            plant: None,
            actuator: None,
            controller: None,
            proxy: None,
        };
        d.plant = Some(spawn(
            Command::new(bin("safeloop-plant"))
                .arg("--config")
                .arg(d.dir.join("plant.toml")),
        ));
        if d.spec.uplink.is_some() || d.spec.downlink.is_some() {
            let p = &d.ports;
            let local = |port: u16| SocketAddr::from(([127, 0, 0, 1], port));
            let channel = |s: &Option<String>| -> ChannelSpec {
                s.as_deref()
                    .unwrap_or("perfect")
                    .parse()
                    .expect("channel spec")
            };
            let mut cfg = ProxyConfig::new(local(p.proxy_listen), local(p.actuator));
            cfg.forward_bind = local(p.proxy_forward);
            cfg.controller = Some(local(p.controller));
            cfg.uplink = channel(&d.spec.uplink);
            cfg.downlink = channel(&d.spec.downlink);
            cfg.period = d.spec.period_ms / 1000.0;
            d.proxy = Some(proxy::spawn(cfg).expect("start the proxy"));
        }
        d
    }

    /// Where the controller sends (the proxy, if any).
    pub fn controller_target(&self) -> String {
        let port = if self.proxy.is_some() {
            self.ports.proxy_listen
        } else {
            self.ports.actuator
        };
        format!("127.0.0.1:{port}")
    }

    /// Where the actuator sends its downlinks (the proxy, if any).
    pub fn actuator_target(&self) -> String {
        let port = if self.proxy.is_some() {
            self.ports.proxy_forward
        } else {
            self.ports.controller
        };
        format!("127.0.0.1:{port}")
    }

    /// Starts the actuator (it refuses to start without the plant, which is already up).
    pub fn start_actuator(&mut self) {
        let target = self.actuator_target();
        self.start_actuator_to(&target);
    }

    /// Starts the actuator, sending its downlinks to `target`.
    pub fn start_actuator_to(&mut self, target: &str) {
        self.actuator = Some(spawn(
            Command::new(bin("safeloop-actuator"))
                .arg("--config")
                .arg(self.dir.join("actuator.toml"))
                .args(["--controller", target])
                .args(["--steps", &self.spec.steps.to_string()]),
        ));
    }

    /// Starts (or restarts) the controller, sending to `target`; `log` names its MCAP file in
    /// the loop directory. Returns once it has built its design and listens (bounded).
    pub fn start_controller_to(&mut self, target: &str, log: &str) {
        let mut c = spawn(
            Command::new(bin("safeloop-controller"))
                .env("SAFELOOP_CACHE_DIR", design_cache_dir())
                .arg("--config")
                .arg(self.dir.join("controller.toml"))
                .args(["--actuator", target])
                .arg("--log")
                .arg(self.dir.join(log)),
        );
        // An MPC design (terminal set) takes seconds: the loop starts when it is ready.
        assert!(
            c.wait_for_line("listening on", Duration::from_secs(120)),
            "the controller did not start"
        );
        self.controller = Some(c);
    }

    /// [`Daemons::start_controller_to`] the actuator (through the proxy, if any).
    pub fn start_controller(&mut self, log: &str) {
        let target = self.controller_target();
        self.start_controller_to(&target, log);
    }

    /// Waits for the actuator to finish its steps (bounded), then stops the others and returns
    /// (actuator, controller, plant) outputs and the proxy's counters.
    pub fn finish(&mut self) -> LoopOutput {
        let budget = Duration::from_secs_f64(
            self.spec.steps as f64 * self.spec.period_ms / 1000.0 * 2.0 + 20.0,
        );
        let actuator = self.actuator.take().map(|c| wait_for(c, budget));
        let controller = self
            .controller
            .take()
            .map(|c| terminate(c, Duration::from_secs(10)));
        let plant = self
            .plant
            .take()
            .map(|c| terminate(c, Duration::from_secs(10)));
        let proxy = self.proxy.take().map(|h| h.stop().expect("the proxy ran"));
        LoopOutput {
            actuator,
            controller,
            plant,
            proxy,
        }
    }
}

impl Drop for Daemons {
    fn drop(&mut self) {
        // The proxy, if still here, stops when its handle drops.
        for c in [&mut self.actuator, &mut self.controller, &mut self.plant]
            .into_iter()
            .flatten()
        {
            let _ = c.child.kill();
            let _ = c.child.wait();
        }
    }
}

/// The outputs of a finished loop.
#[derive(Debug)]
pub struct LoopOutput {
    /// The actuator.
    pub actuator: Option<Finished>,
    /// The controller.
    pub controller: Option<Finished>,
    /// The plant.
    pub plant: Option<Finished>,
    /// The proxy's counters.
    pub proxy: Option<ProxyCounters>,
}

/// Sets `table.key = value` in the TOML file `path` (e.g. a period or a key file the test
/// wants different from what `safeloop setup` wrote).
pub fn edit_toml(path: &Path, table: &str, key: &str, value: toml::Value) {
    let text = std::fs::read_to_string(path).expect("read config");
    let mut doc: toml::Table = text.parse().expect("config is TOML");
    doc.get_mut(table)
        .and_then(toml::Value::as_table_mut)
        .unwrap_or_else(|| panic!("no [{table}] in {}", path.display()))
        .insert(key.to_string(), value);
    std::fs::write(path, toml::to_string(&doc).expect("serialize")).expect("write config");
}

/// The loop's key and the design fingerprint, as the actuator derives them from its config.
pub fn loop_key(dir: &Path) -> (wire::Key, [u8; 32]) {
    let r = daemon::actuator::load(&dir.join("actuator.toml")).expect("actuator config");
    (r.key, r.design)
}
