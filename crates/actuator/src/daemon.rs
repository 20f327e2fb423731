//! `safeloop-actuator`: the plant-side daemon and clock master, a thin shell around
//! [`crate::node::ActuatorNode`].
//!
//! Threads: the tick thread sleeps to absolute deadlines (`daemon::ticker`), and at each step
//! t takes x_t from the plant (iceoryx2, lock-step), applies the uplink packet that arrived for
//! t, hands u_t to the plant and sends the downlink (t, x_t, u_t, s_t). A socket thread
//! authenticates datagrams, so junk never costs the tick thread anything; a log thread writes
//! the MCAP file, so compression never delays a tick.
//!
//! ```toml
//! [network]
//! listen = "0.0.0.0:47001"             # uplink packets arrive here
//! controller = "192.168.1.10:47002"    # downlink packets go there
//! key_file = "safeloop.key"            # relative to this file
//! # session = 1                        # default: the start time in ns (grows across restarts)
//!
//! [loop]
//! period_ms = 5.0
//! u0 = [0.0]                           # input applied at step 0, one entry per plant input
//! # steps = 2000                       # stop after this many steps (default: until SIGTERM)
//! # miss_threshold = 0.5               # a tick later than this many periods is a missed deadline
//!
//! [actuator]
//! kind = "zero-order-hold"             # zero-order-hold | integrator | mpc (with gain) | sequence-buffer
//!
//! [plant]
//! service = "safeloop/segway"          # the iceoryx2 service of safeloop-plant
//! # hello_timeout_ms = 5000            # refuse to start when no plant answers within this
//! # state_timeout = 0.5                # periods to wait for x_t before holding
//!
//! [log]
//! path = "actuator.mcap"
//! ```

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver as Rx, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use daemon::background::Background;
use daemon::log::{
    ActuatorTick, Arrival, Level, Rejections, RunLog, RunMeta, SessionStart, Timing, now_ns,
};
use daemon::plant_link::{ActuatorLink, LinkError};
use daemon::ticker::{LatenessStats, LatenessSummary, Ticker};
use serde::{Deserialize, Serialize};
use wire::{Body, Downlink, Key, Packet, Receiver, RejectCounters, Role, encode};

use crate::node::ActuatorNode;
use crate::spec::ActuatorSpec;

/// The log metadata key holding the `[actuator]` section as JSON: replay rebuilds the smart
/// actuator from it.
pub const META_SPEC: &str = "actuator_spec";

/// Everything that stops the actuator daemon; each names the field or resource at fault.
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
        /// The dotted key.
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
    /// A socket could not be opened.
    #[error("{what} {addr}: {error}")]
    Socket {
        /// Which socket.
        what: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// The OS error.
        error: std::io::Error,
    },
    /// The plant link failed (including: no plant answers at start).
    #[error("plant: {0}")]
    Plant(#[from] LinkError),
    /// The run log.
    #[error("log: {0}")]
    Log(#[from] daemon::log::LogError),
    /// A thread could not be started.
    #[error("thread: {0}")]
    Thread(std::io::Error),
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

/// `[network]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Where uplink packets arrive.
    pub listen: SocketAddr,
    /// Where downlink packets go (the controller, or a netem proxy in front of it).
    pub controller: SocketAddr,
    /// The pre-shared key file.
    pub key_file: PathBuf,
    /// Session id; default: the start time in nanoseconds.
    #[serde(default)]
    pub session: Option<u64>,
}

/// `[loop]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Period T in milliseconds.
    pub period_ms: f64,
    /// The input applied at step 0.
    pub u0: Vec<f64>,
    /// Stop after this many steps.
    #[serde(default)]
    pub steps: Option<u64>,
    /// Lateness, in periods, beyond which a tick counts as a missed deadline.
    #[serde(default)]
    pub miss_threshold: Option<f64>,
}

/// `[plant]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// The iceoryx2 service prefix of the plant process.
    pub service: String,
    /// How long to wait for the plant at start, ms.
    #[serde(default)]
    pub hello_timeout_ms: Option<u64>,
    /// Periods to wait for x_t at each step.
    #[serde(default)]
    pub state_timeout: Option<f64>,
}

/// `[log]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LogSection {
    /// The MCAP file to write.
    pub path: PathBuf,
}

/// The whole actuator configuration file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Sockets, key, session.
    pub network: Network,
    /// Timing and initial input.
    #[serde(rename = "loop")]
    pub timing: LoopSection,
    /// The smart actuator.
    pub actuator: ActuatorSpec,
    /// The plant link.
    pub plant: PlantSection,
    /// Where to log.
    #[serde(default)]
    pub log: Option<LogSection>,
}

/// A configuration checked and resolved.
pub struct Resolved {
    /// As written.
    pub config: ActuatorConfig,
    /// The file's text, for the log metadata.
    pub text: String,
    /// The key.
    pub key: Key,
    /// Period.
    pub period: Duration,
    /// Log path resolved against the configuration file's directory.
    pub log: Option<PathBuf>,
    /// The configuration file.
    pub origin: PathBuf,
}

fn field(path: &str, field: &'static str, reason: impl Into<String>) -> DaemonError {
    DaemonError::Field {
        path: path.to_string(),
        field,
        reason: reason.into(),
    }
}

/// Checks a parsed configuration (`origin`: the file, for messages and relative paths).
pub fn resolve(
    config: ActuatorConfig,
    text: String,
    origin: &Path,
) -> Result<Resolved, DaemonError> {
    let p = origin.display().to_string();
    let t = &config.timing;
    if !(t.period_ms.is_finite() && t.period_ms > 0.0 && t.period_ms <= 10_000.0) {
        return Err(field(
            &p,
            "loop.period_ms",
            format!("{} is not in (0, 10000]", t.period_ms),
        ));
    }
    if t.u0.is_empty() || t.u0.iter().any(|v| !v.is_finite()) {
        return Err(field(
            &p,
            "loop.u0",
            format!("{:?}: expected one finite number per plant input", t.u0),
        ));
    }
    if t.u0.len() > daemon::plant_link::MAX_INPUTS {
        return Err(field(
            &p,
            "loop.u0",
            format!(
                "{} inputs, the plant link carries at most {}",
                t.u0.len(),
                daemon::plant_link::MAX_INPUTS
            ),
        ));
    }
    if let Some(m) = t.miss_threshold
        && !(m.is_finite() && m > 0.0)
    {
        return Err(field(
            &p,
            "loop.miss_threshold",
            format!("{m} is not a positive number of periods"),
        ));
    }
    if let Some(s) = config.plant.state_timeout
        && !(s.is_finite() && s > 0.0 && s < 1.0)
    {
        return Err(field(
            &p,
            "plant.state_timeout",
            format!("{s} is not a fraction of the period in (0, 1)"),
        ));
    }
    if config.plant.service.trim().is_empty() {
        return Err(field(&p, "plant.service", "empty"));
    }
    if let ActuatorSpec::Mpc { gain } = &config.actuator
        && gain.len() != t.u0.len()
    {
        return Err(field(
            &p,
            "actuator.gain",
            format!("{} rows, loop.u0 has {} inputs", gain.len(), t.u0.len()),
        ));
    }
    let key_path = daemon::config::resolve_relative(origin, &config.network.key_file);
    let key = Key::from_file(&key_path).map_err(|error| DaemonError::Key {
        path: key_path.display().to_string(),
        error,
    })?;
    let log = config
        .log
        .as_ref()
        .map(|l| daemon::config::resolve_relative(origin, &l.path));
    let period = Duration::from_secs_f64(t.period_ms / 1000.0);
    Ok(Resolved {
        config,
        text,
        key,
        period,
        log,
        origin: origin.to_path_buf(),
    })
}

/// Reads and checks a configuration file.
pub fn load(path: &Path) -> Result<Resolved, DaemonError> {
    let (config, text) = daemon::config::load::<ActuatorConfig>(path)?;
    resolve(config, text, path)
}

/// What a run did, printed as JSON at exit.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The session id.
    pub session: u64,
    /// Steps ticked after step 0.
    pub steps: u64,
    /// Tick lateness and missed deadlines.
    pub lateness: LatenessSummary,
    /// Uplink packets applied.
    pub applied: u64,
    /// Receive counters (socket thread and step filter together).
    pub rejections: RejectCounters,
    /// Datagrams dropped because the queue to the tick thread was full.
    pub overflow: u64,
    /// Commands the smart actuator ignored (wrong dimension or kind).
    pub actuator_rejected: u64,
    /// Steps at which the plant did not answer (input held, no downlink).
    pub plant_timeouts: u64,
}

const QUEUE: usize = 64;

struct SocketThread {
    counters: Arc<Mutex<RejectCounters>>,
    overflow: Arc<AtomicU64>,
    handle: std::thread::JoinHandle<()>,
}

fn spawn_socket_thread(
    sock: UdpSocket,
    mut auth: Receiver,
    tx: SyncSender<Packet>,
    stop: Arc<AtomicBool>,
) -> Result<SocketThread, DaemonError> {
    let counters = Arc::new(Mutex::new(RejectCounters::default()));
    let overflow = Arc::new(AtomicU64::new(0));
    let (c, o) = (counters.clone(), overflow.clone());
    let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
    let handle = std::thread::Builder::new()
        .name("actuator-rx".into())
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            while !stop.load(Ordering::Relaxed) {
                let Ok((n, _src)) = sock.recv_from(&mut buf) else {
                    continue;
                };
                let r = auth.authenticate(&buf[..n]);
                if let Ok(mut g) = c.lock() {
                    *g = auth.counters();
                }
                if let Ok(p) = r
                    && let Err(TrySendError::Full(_)) = tx.try_send(p)
                {
                    o.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .map_err(DaemonError::Thread)?;
    Ok(SocketThread {
        counters,
        overflow,
        handle,
    })
}

fn drain(rx: &Rx<Packet>) -> Vec<Packet> {
    let mut v = Vec::new();
    while let Ok(p) = rx.try_recv() {
        v.push(p);
    }
    v
}

/// Runs the daemon until `stop` is set or `loop.steps` have been ticked.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<RunSummary, DaemonError> {
    let cfg = &r.config;
    let session = cfg.network.session.unwrap_or_else(now_ns);
    let sock = UdpSocket::bind(cfg.network.listen).map_err(|error| DaemonError::Socket {
        what: "network.listen",
        addr: cfg.network.listen,
        error,
    })?;
    let send_sock = sock.try_clone().map_err(|error| DaemonError::Socket {
        what: "network.listen",
        addr: cfg.network.listen,
        error,
    })?;
    let controller = cfg.network.controller;
    let mut link = ActuatorLink::open(&cfg.plant.service)?;
    let hello_timeout = Duration::from_millis(cfg.plant.hello_timeout_ms.unwrap_or(5000));
    // Refuse to start without a plant: the error says which service was asked.
    let x0 = link.hello(session, hello_timeout)?;
    let u0 = cfg.timing.u0.clone();
    let actuator = cfg.actuator.build(&x0, u0.clone()).map_err(|e| {
        field(
            &r.origin.display().to_string(),
            "actuator",
            format!("{e} (the plant reports {} states)", x0.len()),
        )
    })?;
    let mut node = ActuatorNode::new(actuator, r.key.clone(), session);

    let log = match &r.log {
        Some(path) => Some(Background::spawn(RunLog::create(
            path,
            &RunMeta::new("actuator")
                .with("config", &r.text)
                .with("session", session.to_string())
                .with("actuator", cfg.actuator.kind())
                .with(
                    META_SPEC,
                    serde_json::to_string(&cfg.actuator).unwrap_or_default(),
                )
                .with("period_ms", cfg.timing.period_ms.to_string())
                .with("version", env!("CARGO_PKG_VERSION")),
        )?)?),
        None => None,
    };
    let event = |level: Level, msg: String| {
        if let Some(l) = &log {
            l.event(now_ns(), level, msg);
        }
    };

    let (tx, rx) = sync_channel::<Packet>(QUEUE);
    let sock_stop = Arc::new(AtomicBool::new(false));
    let socket = spawn_socket_thread(
        sock,
        Receiver::new(r.key.clone(), session, Role::Actuator),
        tx,
        sock_stop.clone(),
    )?;

    eprintln!(
        "safeloop-actuator: session {session:#x}, {} at {} ms, plant `{}` ({} states), listening on {}, downlink to {controller}",
        cfg.actuator.kind(),
        cfg.timing.period_ms,
        cfg.plant.service,
        x0.len(),
        cfg.network.listen
    );
    event(
        Level::Info,
        format!("session {session:#x} started, x0 = {x0:?}"),
    );

    let period = r.period;
    let key = r.key.clone();
    let send_downlink = |d: Downlink| {
        let pkt = Packet::new(session, Body::Downlink(d));
        // A send error (no route, buffer full) is a lost downlink: the loop goes on.
        let _ = send_sock.send_to(&encode(&pkt, &key), controller);
    };
    let state_timeout = period.mul_f64(cfg.plant.state_timeout.unwrap_or(0.5));
    let miss = period.mul_f64(cfg.timing.miss_threshold.unwrap_or(0.5));
    let mut lateness = LatenessStats::new(miss);
    let mut ticker = Ticker::starting_at(period, Instant::now(), 0);

    // Step 0: the known initial condition (x_0, u_0); no packet is applied.
    let t0 = ticker.next();
    // The plant counts its own steps (it only advances on inputs): input k -> state k + 1.
    link.send_input(session, 0, &u0)?;
    let mut link_next = 1u64;
    let mut missing = 0u64;
    // About a second of silence before the plant counts as gone.
    let gone_after = (1.0 / period.as_secs_f64()).ceil().max(1.0) as u64;
    let s0 = Downlink {
        step: 0,
        x: x0.clone(),
        u: u0.clone(),
        s: node.status(),
    };
    if let Some(l) = &log {
        l.write(
            "/actuator/session",
            now_ns(),
            SessionStart {
                session,
                initial: s0.clone(),
            },
        );
    }
    send_downlink(s0);
    lateness.record(t0.lateness);

    let mut steps = 0u64;
    let mut applied = 0u64;
    let mut plant_timeouts = 0u64;
    let mut last_rehello = Instant::now();
    let mut last_counters = RejectCounters::default();
    let mut last_periodic = Instant::now();
    let limit = cfg.timing.steps;
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|l| steps < l) {
        let tick = ticker.next();
        let t = tick.step;
        steps += 1;
        lateness.record(tick.lateness);
        let arrived = drain(&rx);
        // Once the plant counts as gone, only a HELLO now and then probes it: waiting on the
        // link at every tick would spend each period on a dead peer.
        let polled = if missing >= gone_after {
            None
        } else {
            // After a miss, only look for the late answer: a dead peer must not cost a period.
            let wait = if missing == 0 {
                state_timeout
            } else {
                Duration::ZERO
            };
            link.wait_state(session, link_next, wait)?
        };
        let x = match polled {
            Some(s) => {
                if missing >= gone_after {
                    event(Level::Warning, format!("step {t}: the plant answers again"));
                    eprintln!("safeloop-actuator: step {t}: the plant answers again");
                }
                missing = 0;
                Some(s.x)
            }
            None => {
                missing += 1;
                if missing == 1 {
                    event(
                        Level::Warning,
                        format!(
                            "step {t}: no state from the plant within {state_timeout:?}: holding {:?}",
                            node.current()
                        ),
                    );
                }
                if missing == gone_after {
                    event(
                        Level::Error,
                        format!("step {t}: the plant has not answered for {gone_after} steps"),
                    );
                    eprintln!(
                        "safeloop-actuator: step {t}: the plant does not answer; holding the input"
                    );
                }
                // A plant that restarted waits for a HELLO: ask again now and then.
                if missing >= gone_after && last_rehello.elapsed() >= Duration::from_secs(1) {
                    last_rehello = Instant::now();
                    match link.hello(session, state_timeout) {
                        Ok(x) => {
                            link_next = 0;
                            missing = 0;
                            event(Level::Warning, format!("step {t}: the plant answers again"));
                            eprintln!("safeloop-actuator: step {t}: the plant answers again");
                            Some(x)
                        }
                        Err(LinkError::NoPlant { .. }) => None,
                        Err(e) => return Err(e.into()),
                    }
                } else {
                    None
                }
            }
        };
        let Some(x) = x else {
            // No state: the input stays held, nothing is sent; the packets for t are lost.
            plant_timeouts += 1;
            if let Some(l) = &log {
                l.write(
                    "/link/uplink",
                    now_ns(),
                    Arrival {
                        step: t,
                        arrived: false,
                    },
                );
            }
            continue;
        };
        let out = node.tick(t, arrived, &x);
        link.send_input(session, link_next, &out.u)?;
        link_next += 1;
        applied += u64::from(out.uplink.is_some());
        if let Some(l) = &log {
            l.write(
                "/link/uplink",
                now_ns(),
                Arrival {
                    step: t,
                    arrived: out.uplink.is_some(),
                },
            );
            l.write(
                "/actuator/tick",
                now_ns(),
                ActuatorTick {
                    step: t,
                    lateness_us: tick.lateness.as_secs_f64() * 1e6,
                    x: x.clone(),
                    uplink: out.uplink.clone(),
                    u: out.u.clone(),
                    s: out.downlink.s.clone(),
                    plant_ok: true,
                },
            );
        }
        send_downlink(out.downlink);
        if last_periodic.elapsed() >= Duration::from_millis(500) {
            last_periodic = Instant::now();
            let c = counters(&node, &socket);
            if c != last_counters {
                if let Some(l) = &log {
                    l.write(
                        "/actuator/rejections",
                        now_ns(),
                        Rejections::from_counters(&c, socket.overflow.load(Ordering::Relaxed)),
                    );
                }
                last_counters = c;
            }
        }
    }
    let _ = link.bye(session);
    sock_stop.store(true, Ordering::Relaxed);
    let rejections = counters(&node, &socket);
    let overflow = socket.overflow.load(Ordering::Relaxed);
    let _ = socket.handle.join();
    let summary = RunSummary {
        session,
        steps,
        lateness: lateness.summary(),
        applied,
        rejections,
        overflow,
        actuator_rejected: node.actuator_rejected(),
        plant_timeouts,
    };
    if let Some(l) = log {
        l.write(
            "/actuator/rejections",
            now_ns(),
            Rejections::from_counters(&summary.rejections, summary.overflow),
        );
        l.write(
            "/actuator/timing",
            now_ns(),
            Timing {
                role: "actuator".into(),
                lateness: summary.lateness.clone(),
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

fn counters(node: &ActuatorNode, socket: &SocketThread) -> RejectCounters {
    let auth = socket.counters.lock().map(|g| *g).unwrap_or_default();
    auth.merged(&node.counters())
}
