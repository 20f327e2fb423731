//! `safeloop-controller`: the remote controller daemon, a thin shell around
//! [`crate::node::ControllerNode`] — one UDP socket, a monotonic clock, an MCAP log.
//!
//! The configuration file (TOML, every table `deny_unknown_fields`):
//!
//! ```toml
//! [network]
//! listen = "0.0.0.0:47002"          # downlink packets arrive here
//! actuator = "192.168.1.20:47001"   # uplink packets go there
//! key_file = "safeloop.key"         # 32 raw bytes or 64 hex digits, relative to this file
//!
//! [loop]
//! period_ms = 5.0
//! wait = 0.3      # periods to wait for a step's downlink before computing without it
//! guard = 0.1     # periods before the actuator's tick after which nothing is sent
//!
//! [controller]
//! name = "rg-rr"              # rg-rr | rg-au | rg-event | mpc-tracking | networked-mpc | none
//! plant = "segway"            # a builtin model or a model file
//! reference = "step:5@1"      # tracked-output units, time from the actuator's step 0
//! # max_blackout, epsilon, exact_blackouts, horizon, terminal, tau, margin: as `safeloop sim`
//!
//! [log]
//! path = "controller.mcap"
//! ```

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use daemon::background::Background;
use daemon::log::{
    ControllerStep, Level, Rejections, RunLog, RunMeta, SessionStart, Timing, now_ns,
};
use daemon::ticker::LatenessStats;
use serde::{Deserialize, Serialize};
use wire::{Body, Command, Key, Packet, Uplink, encode};

use crate::mpc::Terminal;
use crate::node::{Accepted, ControllerNode, NodeTiming};
use crate::reference::{Reference, ReferenceMap};
use crate::registry::{self, ControllerOptions};

/// Everything that stops the controller daemon; each names the field or resource at fault.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration file could not be read or parsed.
    #[error(transparent)]
    Config(#[from] daemon::config::ConfigError),
    /// A field parsed but its value is unusable.
    #[error("{path}: `{field}`: {reason}")]
    Field {
        /// The configuration file.
        path: String,
        /// The key, dotted (`controller.reference`).
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The key file.
    #[error("network.key_file `{path}`: {error}")]
    Key {
        /// The key file.
        path: String,
        /// Why.
        error: wire::KeyError,
    },
    /// A socket could not be opened or used.
    #[error("{what} {addr}: {error}")]
    Socket {
        /// Which socket.
        what: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// The OS error.
        error: std::io::Error,
    },
    /// The run log could not be written.
    #[error("log: {0}")]
    Log(#[from] daemon::log::LogError),
}

impl DaemonError {
    /// Whether the error is the user's input (exit code 2) rather than the environment.
    pub fn is_user_error(&self) -> bool {
        matches!(
            self,
            DaemonError::Config(_) | DaemonError::Field { .. } | DaemonError::Key { .. }
        )
    }
}

/// The log metadata key holding the `[controller]` section (plant resolved) as JSON: replay
/// rebuilds the controller from it.
pub const META_SECTION: &str = "controller_section";

/// The log metadata key holding the period in seconds, printed to round-trip exactly.
pub const META_PERIOD: &str = "period_s";

/// `[network]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Where downlink packets arrive.
    pub listen: SocketAddr,
    /// Where uplink packets go (the actuator, or a netem proxy in front of it).
    pub actuator: SocketAddr,
    /// The pre-shared key file.
    pub key_file: PathBuf,
}

/// `[loop]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Period T in milliseconds; must equal the actuator's.
    pub period_ms: f64,
    /// Periods to wait for a step's downlink.
    #[serde(default)]
    pub wait: Option<f64>,
    /// Periods of guard before the actuator's tick.
    #[serde(default)]
    pub guard: Option<f64>,
}

/// `[controller]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// Registry name.
    pub name: String,
    /// Builtin plant name or model file.
    pub plant: String,
    /// Reference spec (`step:5`, `step:5@1`, `const:0`).
    pub reference: String,
    /// Longest downlink blackout handled (RG).
    #[serde(default)]
    pub max_blackout: Option<usize>,
    /// Steady-state margin epsilon.
    #[serde(default)]
    pub epsilon: Option<f64>,
    /// Exactly computed blackout lengths of Õ∞(i).
    #[serde(default)]
    pub exact_blackouts: Option<usize>,
    /// MPC horizon N.
    #[serde(default)]
    pub horizon: Option<usize>,
    /// MPC terminal condition: moas | steady-state.
    #[serde(default)]
    pub terminal: Option<String>,
    /// Networked MPC fictitious delay τ.
    #[serde(default)]
    pub tau: Option<usize>,
    /// MPC relative constraint margin in [0, 1).
    #[serde(default)]
    pub margin: Option<f64>,
}

/// `[log]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LogSection {
    /// The MCAP file to write.
    pub path: PathBuf,
}

/// The whole controller configuration file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Sockets and key.
    pub network: Network,
    /// Timing.
    #[serde(rename = "loop")]
    pub timing: LoopSection,
    /// The controller.
    pub controller: ControllerSection,
    /// Where to log.
    #[serde(default)]
    pub log: Option<LogSection>,
}

/// A configuration checked and resolved: what [`run`] and replay need.
pub struct Resolved {
    /// The configuration as written.
    pub config: ControllerConfig,
    /// Its text (goes into the log metadata).
    pub text: String,
    /// What the controller is built from.
    pub design: Design,
    /// The key.
    pub key: Key,
    /// The log path, resolved against the configuration file's directory.
    pub log: Option<PathBuf>,
}

fn field(path: &str, field: &'static str, reason: impl Into<String>) -> DaemonError {
    DaemonError::Field {
        path: path.to_string(),
        field,
        reason: reason.into(),
    }
}

/// What a controller is built from, once the configuration is checked: also what a replay
/// rebuilds from the log's metadata.
pub struct Design {
    /// The controller section with `plant` resolved (a model file's path made absolute).
    pub section: ControllerSection,
    /// The period in seconds (exactly the value the model was built with).
    pub period_s: f64,
    /// The design model at that period.
    pub model: plant::LinearModel,
    /// Tuning.
    pub options: ControllerOptions,
    /// The reference.
    pub reference: Reference,
    /// Output units to controller units.
    pub map: ReferenceMap,
}

/// Checks `[controller]` for a loop of period `period_s` seconds; `origin` names the file in
/// messages and anchors a relative model path.
pub fn design(
    section: &ControllerSection,
    period_s: f64,
    origin: &Path,
) -> Result<Design, DaemonError> {
    let p = origin.display().to_string();
    let c = section;
    if !(period_s.is_finite() && period_s > 0.0 && period_s <= 10.0) {
        return Err(field(
            &p,
            "loop.period_ms",
            format!("{} ms is not in (0, 10000]", period_s * 1e3),
        ));
    }
    let family =
        registry::family(&c.name).map_err(|e| field(&p, "controller.name", e.to_string()))?;
    let lp = match family {
        registry::Family::ReferenceGovernor => plant::Loop::PreStabilized,
        registry::Family::Mpc => plant::Loop::OpenLoop,
    };
    let plant_name = if plant::file::is_model_file(&c.plant) {
        let path = daemon::config::resolve_relative(origin, Path::new(&c.plant));
        std::path::absolute(&path)
            .unwrap_or(path)
            .display()
            .to_string()
    } else {
        c.plant.clone()
    };
    let model = plant::builtin::model(&plant_name, lp, Some(period_s))
        .map_err(|e| field(&p, "controller.plant", e.to_string()))?;
    let reference: Reference = c
        .reference
        .parse()
        .map_err(|e: crate::reference::ParseError| {
            field(&p, "controller.reference", e.to_string())
        })?;
    if reference.dim() != model.c_out.nrows() {
        return Err(field(
            &p,
            "controller.reference",
            format!(
                "{} value(s), plant `{}` tracks {} output(s)",
                reference.dim(),
                model.name,
                model.c_out.nrows()
            ),
        ));
    }
    let map = ReferenceMap::for_family(family, &model)
        .map_err(|reason| field(&p, "controller.reference", reason))?;
    let d = ControllerOptions::default();
    let terminal = match &c.terminal {
        None => d.terminal,
        Some(t) => t
            .parse::<Terminal>()
            .map_err(|e| field(&p, "controller.terminal", e.to_string()))?,
    };
    let epsilon = c.epsilon.unwrap_or(d.epsilon);
    if !(epsilon.is_finite() && epsilon >= 0.0) {
        return Err(field(
            &p,
            "controller.epsilon",
            format!("{epsilon} is not >= 0"),
        ));
    }
    let margin = c.margin.unwrap_or(d.margin);
    if !(margin.is_finite() && (0.0..1.0).contains(&margin)) {
        return Err(field(
            &p,
            "controller.margin",
            format!("{margin} is not in [0, 1)"),
        ));
    }
    let horizon = c.horizon.unwrap_or(d.horizon);
    if horizon == 0 {
        return Err(field(&p, "controller.horizon", "must be at least 1"));
    }
    let options = ControllerOptions {
        max_blackout: c.max_blackout.unwrap_or(d.max_blackout),
        epsilon,
        exact_blackouts: c.exact_blackouts.unwrap_or(d.exact_blackouts),
        horizon,
        terminal,
        tau: c.tau.unwrap_or(d.tau),
        margin,
        ..d
    };
    let section = ControllerSection {
        plant: plant_name,
        ..c.clone()
    };
    Ok(Design {
        section,
        period_s,
        model,
        options,
        reference,
        map,
    })
}

/// Checks a parsed configuration; `origin` is the file path (for messages and relative paths),
/// `text` the file's text.
pub fn resolve(
    config: ControllerConfig,
    text: String,
    origin: &Path,
) -> Result<Resolved, DaemonError> {
    let p = origin.display().to_string();
    for (name, v) in [
        ("loop.wait", config.timing.wait),
        ("loop.guard", config.timing.guard),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && (0.0..1.0).contains(&v))
        {
            return Err(field(
                &p,
                name,
                format!("{v} is not a fraction of the period in [0, 1)"),
            ));
        }
    }
    let design = design(&config.controller, config.timing.period_ms / 1000.0, origin)?;
    let key_path = daemon::config::resolve_relative(origin, &config.network.key_file);
    let key = Key::from_file(&key_path).map_err(|error| DaemonError::Key {
        path: key_path.display().to_string(),
        error,
    })?;
    let log = config
        .log
        .as_ref()
        .map(|l| daemon::config::resolve_relative(origin, &l.path));
    Ok(Resolved {
        config,
        text,
        design,
        key,
        log,
    })
}

/// Reads and checks a configuration file.
pub fn load(path: &Path) -> Result<Resolved, DaemonError> {
    let (config, text) = daemon::config::load::<ControllerConfig>(path)?;
    resolve(config, text, path)
}

/// What a run did, printed as JSON at exit.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunSummary {
    /// Steps computed.
    pub computed: u64,
    /// Commands sent in time.
    pub sent: u64,
    /// Commands computed too late to be useful (not sent).
    pub too_late: u64,
    /// Steps skipped because the controller fell behind.
    pub skipped: u64,
    /// Sessions started (1 + actuator restarts followed).
    pub sessions: u64,
    /// Lateness of the wake-ups against the node's compute times.
    pub lateness: Option<daemon::ticker::LatenessSummary>,
    /// Solve time of the computed steps, microseconds: median, p99, max.
    pub solve_us: [f64; 3],
    /// Receive counters.
    pub rejections: wire::RejectCounters,
    /// Datagrams dropped because the queue to the control thread was full.
    pub overflow: u64,
    /// Steps whose controller found no admissible input (an empty packet was sent).
    pub infeasible: u64,
}

type Arrived = (u64, Vec<u8>);

/// The receive thread: blocking reads, each datagram stamped with its arrival time and queued.
#[allow(clippy::type_complexity)]
fn spawn_socket_thread(
    sock: UdpSocket,
    mono: impl Fn() -> u64 + Send + 'static,
    stop: Arc<AtomicBool>,
) -> Result<
    (
        std::sync::mpsc::Receiver<Arrived>,
        Arc<std::sync::atomic::AtomicU64>,
        std::thread::JoinHandle<()>,
    ),
    DaemonError,
> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Arrived>(1024);
    let overflow = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let o = overflow.clone();
    // Only for noticing `stop`: the kernel's coarse timeout does not matter here.
    let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
    let handle = std::thread::Builder::new()
        .name("controller-rx".into())
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            while !stop.load(Ordering::Relaxed) {
                // Errors (timeouts, ICMP feedback of an earlier send) are transient.
                let Ok((n, _src)) = sock.recv_from(&mut buf) else {
                    continue;
                };
                match tx.try_send((mono(), buf[..n].to_vec())) {
                    Ok(()) => {}
                    Err(std::sync::mpsc::TrySendError::Full(_)) => {
                        o.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(std::sync::mpsc::TrySendError::Disconnected(_)) => break,
                }
            }
        })
        .map_err(|e| DaemonError::Socket {
            what: "receive thread",
            addr: SocketAddr::from(([0, 0, 0, 0], 0)),
            error: e,
        })?;
    Ok((rx, overflow, handle))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Runs the daemon until `stop` is set.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<RunSummary, DaemonError> {
    let cfg = &r.config;
    let period_ns = (cfg.timing.period_ms * 1e6).round() as u64;
    let mut timing = NodeTiming::new(period_ns);
    if let Some(w) = cfg.timing.wait {
        timing.wait = w;
    }
    if let Some(g) = cfg.timing.guard {
        timing.guard = g;
    }
    let sock = UdpSocket::bind(cfg.network.listen).map_err(|error| DaemonError::Socket {
        what: "network.listen",
        addr: cfg.network.listen,
        error,
    })?;
    let actuator = cfg.network.actuator;
    let name = cfg.controller.name.clone();
    let (model, opts) = (r.design.model.clone(), r.design.options.clone());
    let factory = Box::new(move |d: &wire::Downlink| {
        registry::controller(&name, &model, d, &opts).map_err(|e| e.to_string())
    });
    let (reference, map, period_s) = (
        r.design.reference.clone(),
        r.design.map.clone(),
        cfg.timing.period_ms / 1000.0,
    );
    let mut cache: Option<(Vec<f64>, Vec<f64>)> = None;
    let reference_fn = Box::new(move |t: u64| {
        let out = reference.at_step(t, period_s);
        if let Some((raw, mapped)) = &cache
            && *raw == out
        {
            return mapped.clone();
        }
        let mapped = map.apply(&out);
        cache = Some((out, mapped.clone()));
        mapped
    });
    // Build the design now (MOAS family, MPC terminal set: up to seconds), not when the first
    // packet arrives and the steps are already running; a rest state stands in for it.
    let rest = wire::Downlink {
        step: 0,
        x: vec![0.0; r.design.model.n()],
        u: vec![0.0; r.design.model.m()],
        s: Vec::new(),
    };
    if let Err(e) = registry::controller(
        &cfg.controller.name,
        &r.design.model,
        &rest,
        &r.design.options,
    ) {
        eprintln!(
            "safeloop-controller: note: no controller from rest ({e}); it is built per session"
        );
    }
    let mut node = ControllerNode::new(r.key.clone(), timing, factory, reference_fn);
    let log = match &r.log {
        Some(path) => Some(Background::spawn(RunLog::create(
            path,
            &RunMeta::new("controller")
                .with("config", &r.text)
                .with("controller", &cfg.controller.name)
                .with("plant", &r.design.section.plant)
                .with(
                    META_SECTION,
                    serde_json::to_string(&r.design.section).unwrap_or_default(),
                )
                .with("period_ms", cfg.timing.period_ms.to_string())
                .with(META_PERIOD, format!("{:?}", r.design.period_s))
                .with("version", env!("CARGO_PKG_VERSION")),
        )?)?),
        None => None,
    };
    if let Some(l) = &log {
        l.event(
            now_ns(),
            Level::Info,
            format!("listening on {}, sending to {actuator}", cfg.network.listen),
        );
    }
    eprintln!(
        "safeloop-controller: {} on `{}`, listening on {}, uplink to {actuator}",
        cfg.controller.name, cfg.controller.plant, cfg.network.listen
    );
    let start = Instant::now();
    let mono = move || start.elapsed().as_nanos() as u64;
    let send_sock = sock.try_clone().map_err(|error| DaemonError::Socket {
        what: "network.listen",
        addr: cfg.network.listen,
        error,
    })?;
    let (rx, overflow, rx_thread) = spawn_socket_thread(sock, mono, stop.clone())?;
    let mut summary = RunSummary::default();
    let mut lateness = LatenessStats::new(Duration::from_nanos(period_ns / 2));
    let mut solve_us: Vec<f64> = Vec::new();
    let mut last_periodic = mono();
    let mut last_arrival = 0u64;
    let mut last_rejections = wire::RejectCounters::default();
    let key = r.key.clone();
    while !stop.load(Ordering::Relaxed) {
        let now = mono();
        let wait_ns = match node.compute_at_ns() {
            Some(at) if at <= now => 0,
            Some(at) => (at - now).min(100_000_000),
            None => 100_000_000,
        };
        if wait_ns > 0 {
            // A channel, not SO_RCVTIMEO: the kernel rounds socket timeouts up to whole jiffies
            // (4 ms at HZ = 250), which would miss most wait deadlines of a 5 ms loop.
            match rx.recv_timeout(Duration::from_nanos(wait_ns)) {
                Ok((at, datagram)) => {
                    last_arrival = at;
                    match node.on_datagram(at, &datagram) {
                        Ok(Ok(Accepted::NewSession { session, initial })) => {
                            summary.sessions += 1;
                            if let Some(l) = &log {
                                l.event(
                                    now_ns(),
                                    Level::Info,
                                    format!(
                                        "session {session:#x} started at step {}",
                                        initial.step
                                    ),
                                );
                                l.write(
                                    "/controller/session",
                                    now_ns(),
                                    SessionStart { session, initial },
                                );
                            }
                        }
                        Ok(Ok(Accepted::Downlink(_))) | Ok(Err(_)) => {}
                        Err(e) => {
                            // The controller cannot start from this packet (e.g. an infeasible
                            // initial state for the MPC): log it, wait for the next session.
                            eprintln!("safeloop-controller: {e}");
                            if let Some(l) = &log {
                                l.event(now_ns(), Level::Error, e.to_string());
                            }
                        }
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        // Lateness: from the moment the step became computable (its downlink arrived, or its
        // wait deadline passed) to the start of its computation.
        let mut became_due = match node.compute_at_ns() {
            Some(0) => Some(last_arrival),
            other => other,
        };
        loop {
            let before = node.next_step();
            let t0 = Instant::now();
            let Some(out) = node.poll(mono()) else { break };
            let solve = t0.elapsed();
            if let Some(due) = became_due.take() {
                lateness.record(Duration::from_nanos(mono().saturating_sub(due)));
            }
            summary.computed += 1;
            summary.skipped += out.step.saturating_sub(before);
            let done = mono();
            let sent = done < out.send_by_ns;
            if sent {
                let pkt = Packet::new(
                    out.session,
                    Body::Uplink(Uplink {
                        step: out.step,
                        command: out.command.clone(),
                    }),
                );
                let _ = send_sock.send_to(&encode(&pkt, &key), actuator);
                summary.sent += 1;
            } else {
                summary.too_late += 1;
            }
            let us = solve.as_secs_f64() * 1e6;
            solve_us.push(us);
            let feasible = !matches!(out.command, Command::Empty);
            if let Some(l) = &log {
                l.write(
                    "/controller/step",
                    now_ns(),
                    ControllerStep {
                        step: out.step,
                        downlink: out.downlink,
                        r: out.r,
                        command: out.command,
                        solve_us: us,
                        sent,
                        feasible,
                    },
                );
            }
        }
        let now = mono();
        if now - last_periodic > 500_000_000 {
            last_periodic = now;
            let c = node.counters();
            if let Some(l) = &log
                && c != last_rejections
            {
                l.write(
                    "/controller/rejections",
                    now_ns(),
                    Rejections::from_counters(&c, overflow.load(Ordering::Relaxed)),
                );
                last_rejections = c;
            }
        }
    }
    let _ = rx_thread.join();
    solve_us.sort_by(f64::total_cmp);
    summary.solve_us = [
        quantile(&solve_us, 0.5),
        quantile(&solve_us, 0.99),
        solve_us.last().copied().unwrap_or(0.0),
    ];
    summary.rejections = node.counters();
    summary.overflow = overflow.load(Ordering::Relaxed);
    summary.infeasible = node.controller().map_or(0, |c| c.diagnostics().infeasible);
    summary.lateness = Some(lateness.summary());
    if let Some(l) = log {
        l.write(
            "/controller/rejections",
            now_ns(),
            Rejections::from_counters(&summary.rejections, summary.overflow),
        );
        l.write(
            "/controller/timing",
            now_ns(),
            Timing {
                role: "controller".into(),
                lateness: lateness.summary(),
            },
        );
        l.event(
            now_ns(),
            Level::Info,
            format!(
                "stopped: {}",
                serde_json::to_string(&summary).unwrap_or_default()
            ),
        );
        l.finish()?;
    }
    Ok(summary)
}
