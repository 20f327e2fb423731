//! The controller daemon's run: its sockets, the loop that waits for downlinks and computes
//! steps, and the summary printed at exit.

use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use governor::node::NodeError;
use governor::node::{Accepted, ControllerNode, NodeTiming, StepOutput};
use serde::Serialize;
use sim::DesignCache;
use wire::{Body, Command, Key, Limits, Packet, RejectCounters, Uplink, try_encode};

use super::screen::{Queue, Screen};
use super::{META_PERIOD, META_SECTION, Resolved};
use crate::log::{ControllerStep, Level, Rejections, RunMeta, SessionStart, Timing};
use crate::shell::{ShellError, ShellLog};
use crate::ticker::{LatenessStats, LatenessSummary};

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
    pub lateness: Option<LatenessSummary>,
    /// Solve time of the computed steps, microseconds, labeled (`{"p50", "p99", "max"}`) and
    /// rounded to 0.01 µs (the clock's own resolution is coarser); absent before any step.
    pub solve_us: Option<sim::Quantiles>,
    /// Receive counters.
    pub rejections: RejectCounters,
    /// Datagrams dropped because the queue to the control thread was full.
    pub overflow: u64,
    /// Steps whose controller found no admissible input (an empty packet was sent).
    pub infeasible: u64,
    /// Hellos that did not match this controller while a session ran (replayed or from a
    /// misconfigured actuator): counted and warned about, the session goes on.
    pub mismatch: u64,
}

/// A screened packet and the monotonic time it arrived at.
type Arrived = (u64, Packet);

/// Entries of the queue to the control thread: about 1.3 s of a 5 ms loop's downlinks and
/// hellos, which the screen lets through at most once each.
const QUEUE: usize = 256;

/// The nanoseconds since the daemon started: the node's clock.
type Mono = Arc<dyn Fn() -> u64 + Send + Sync>;

/// The receive thread and what it shares with the control loop.
struct Sockets {
    queue: Arc<Queue<Arrived>>,
    /// The receive thread's refusals.
    screened: Arc<Mutex<RejectCounters>>,
    thread: std::thread::JoinHandle<()>,
    send: UdpSocket,
    actuator: SocketAddr,
}

/// Binds `network.listen`.
fn bind(r: &Resolved) -> Result<UdpSocket, ShellError> {
    let listen = r.config.network.listen;
    UdpSocket::bind(listen).map_err(|source| ShellError::Socket {
        what: "network.listen",
        addr: listen,
        source,
    })
}

impl Sockets {
    /// The receive thread's refusals so far.
    fn screened(&self) -> RejectCounters {
        self.screened.lock().map(|g| *g).unwrap_or_default()
    }
}

/// Starts the receive thread on `sock`: blocking reads, each datagram stamped with its
/// arrival time, authenticated and screened ([`Screen`]) before it is queued, so that junk
/// and replays of older sessions and of already queued steps never take a slot.
fn spawn_receiver(
    r: &Resolved,
    sock: UdpSocket,
    mono: Mono,
    stop: Arc<AtomicBool>,
) -> Result<Sockets, ShellError> {
    let send = sock.try_clone().map_err(|source| ShellError::Socket {
        what: "network.listen",
        addr: r.config.network.listen,
        source,
    })?;
    let queue = Arc::new(Queue::new(QUEUE));
    let screened = Arc::new(Mutex::new(RejectCounters::default()));
    let (q, c) = (queue.clone(), screened.clone());
    let mut screen = Screen::new(r.key.clone(), limits(r));
    // Only for noticing `stop`: the kernel's coarse timeout does not matter here.
    let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
    let thread = std::thread::Builder::new()
        .name("controller-rx".into())
        .spawn(move || {
            crate::realtime::promote_or_note("safeloop-controller", crate::realtime::Role::Receive);
            let mut buf = vec![0u8; 65_536];
            let mut duty = crate::realtime::DutyLimit::default();
            while !stop.load(Ordering::Relaxed) {
                // Errors (timeouts, ICMP feedback of an earlier send) are transient.
                let Some(n) = duty.recv(&sock, &mut buf) else {
                    continue;
                };
                let at = mono();
                let r = screen.screen(at, &buf[..n]);
                match r {
                    Ok(p) => q.push((at, p)),
                    Err(_) => {
                        if let Ok(mut g) = c.lock() {
                            *g = screen.counters();
                        }
                    }
                }
            }
        })
        .map_err(|source| ShellError::Thread {
            what: "receive",
            source,
        })?;
    Ok(Sockets {
        queue,
        screened,
        thread,
        send,
        actuator: r.config.network.actuator,
    })
}

/// The limits received numbers are checked against: the design's dimensions.
fn limits(r: &Resolved) -> Limits {
    Limits {
        nx: Some(r.design.model.n()),
        nu: Some(r.design.model.m()),
        ..Limits::default()
    }
}

/// The node of a resolved configuration: its timing, the per-session controller factory, the
/// mapped reference, the handshake (period, design fingerprint) and the receive limits.
pub fn build_node(r: &Resolved) -> ControllerNode {
    build_node_from(r, Arc::new(AtomicU64::new(0)))
}

/// [`build_node`] with the reference's time measured from the step in `epoch` (the current
/// session's first step, which its hello carries: 0 unless the session id is fixed).
fn build_node_from(r: &Resolved, epoch: Arc<AtomicU64>) -> ControllerNode {
    let cfg = &r.config;
    let period_ns = (cfg.timing.period_ms * 1e6).round() as u64;
    let mut timing = NodeTiming::new(period_ns);
    if let Some(w) = cfg.timing.wait {
        timing.wait = w;
    }
    if let Some(g) = cfg.timing.guard {
        timing.guard = g;
    }
    let kind = cfg.controller.name;
    let (model, opts) = (r.design.model.clone(), r.design.options.clone());
    // The daemon owns its designs: every session after the first reuses them, and the disk
    // layer (SAFELOOP_CACHE_DIR, else the user's cache directory) spares a restart the build.
    let designs = std::sync::Arc::new(
        DesignCache::default_dir().map_or_else(DesignCache::new, DesignCache::with_disk),
    );
    let session_designs = designs.clone();
    let factory = Box::new(move |d: &wire::Downlink| {
        sim::catalogue::controller(kind, &model, d, &opts, &session_designs)
            .map_err(|e| crate::shell::chain(&e))
    });
    let (reference, map, period_s) = (
        r.design.reference.clone(),
        r.design.map.clone(),
        cfg.timing.period_ms / 1000.0,
    );
    let mut cache: Option<(Vec<f64>, Vec<f64>)> = None;
    let reference_fn = Box::new(move |t: u64| {
        let out = reference.at_step(t.saturating_sub(epoch.load(Ordering::Relaxed)), period_s);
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
    if let Err(e) = sim::catalogue::controller(
        cfg.controller.name,
        &r.design.model,
        &rest,
        &r.design.options,
        &designs,
    ) {
        eprintln!(
            "safeloop-controller: note: no controller from rest ({e}); it is built per session"
        );
    }
    // The fingerprint of this design and the actuator law it is built for; a spec that cannot
    // be built leaves only the period checked (the session would fail to start anyway).
    let design = sim::catalogue::actuator_spec(kind, &r.design.model, &r.design.options, &designs)
        .map(|spec| crate::handshake::fingerprint(&r.design, &spec))
        .unwrap_or([0; 32]);
    if design == [0; 32] {
        eprintln!(
            "safeloop-controller: WARN no design fingerprint for `{kind}` (its actuator law cannot be built): only the period is checked"
        );
    }
    ControllerNode::new(r.key.clone(), timing, factory, reference_fn)
        .with_handshake(design)
        .with_limits(limits(r))
}

fn open_log(r: &Resolved) -> Result<ShellLog, ShellError> {
    let cfg = &r.config;
    let meta = RunMeta::new("controller")
        .with("config", &r.text)
        .with("controller", cfg.controller.name.name())
        .with("plant", &r.design.section.plant)
        .with(
            META_SECTION,
            serde_json::to_string(&r.design.section).unwrap_or_default(),
        )
        .with("period_ms", cfg.timing.period_ms.to_string())
        .with(META_PERIOD, format!("{:?}", r.design.period_s))
        .with("version", env!("CARGO_PKG_VERSION"));
    ShellLog::open(r.log.as_deref(), &meta)
}

/// The control loop's state between wake-ups.
struct Loop<'a> {
    node: ControllerNode,
    log: &'a ShellLog,
    mono: Mono,
    key: Key,
    summary: RunSummary,
    lateness: LatenessStats,
    solve_us: Vec<f64>,
    last_arrival: u64,
    /// The epoch step of each session a hello announced (the screen drops older epochs).
    epochs: HashMap<u64, u64>,
    /// The current session's epoch step, read by the reference.
    epoch: Arc<AtomicU64>,
    /// A hello matched or a session ran in this process: from then on a mismatching hello is
    /// counted, never fatal.
    ever_verified: bool,
    /// The last mismatching hello's error, for the rate-limited report.
    last_mismatch: Option<String>,
    /// Hellos without a design fingerprint of the running or starting session, and when
    /// (monotonic ns) they were last warned about: at most one warning per 500 ms.
    unchecked: (u64, u64),
}

impl Loop<'_> {
    /// A hello's epoch step: an actuator restarted under the same (fixed) session id counts
    /// its steps on from a newer epoch, so the running session ends and the next downlink
    /// starts a new one.
    fn on_hello(&mut self, session: u64, h: &wire::Hello) {
        let known = self.epochs.get(&session).copied();
        if known.is_some_and(|e| h.step <= e) {
            return;
        }
        if self.epochs.len() >= 64 {
            // Forget the others, never the running session's epoch (its restart must still be
            // seen).
            let running = self.node.session();
            self.epochs.retain(|s, _| Some(*s) == running);
        }
        self.epochs.insert(session, h.step);
        if known.is_some() && self.node.session() == Some(session) {
            let msg = format!(
                "session {session:#x}: the actuator restarted under the same session id (epoch step {} after {}): a new session",
                h.step,
                known.unwrap_or(0)
            );
            eprintln!("safeloop-controller: WARN {msg}");
            self.log.event(Level::Warning, msg);
            self.node.end_session();
        }
    }

    /// Warns about a hello without a design fingerprint of the running (or, with none running,
    /// the starting) session, at most once per 500 ms with a count: replayed hellos of other
    /// sessions cannot flood the log.
    fn warn_unchecked(&mut self, at: u64, session: u64, h: &wire::Hello) {
        if h.design != [0; 32] || self.node.session().is_some_and(|s| s != session) {
            return;
        }
        let (count, last) = &mut self.unchecked;
        *count += 1;
        if *last != 0 && at.saturating_sub(*last) < 500_000_000 {
            return;
        }
        *last = at.max(1);
        let msg = format!(
            "session {session:#x}: the actuator sends no design fingerprint (no `loop.design` in its configuration): the design check is off, only the period is checked ({count} such hellos so far)"
        );
        eprintln!("safeloop-controller: WARN {msg}");
        self.log.event(Level::Warning, msg);
    }

    /// Hands a screened packet to the node; a new session is logged, a controller that cannot
    /// start from its packet (e.g. an infeasible initial state for the MPC) too.
    fn on_packet(&mut self, at: u64, packet: Packet) -> Result<(), NodeError> {
        self.last_arrival = at;
        let hello = match &packet.body {
            Body::Hello(h) => Some((packet.session, h.clone())),
            _ => None,
        };
        if let Some((session, h)) = &hello {
            self.on_hello(*session, h);
        }
        let r = self.node.on_packet(at, packet);
        if let (Some((session, h)), Ok(Ok(Accepted::Hello(_)))) = (&hello, &r) {
            self.ever_verified = true;
            self.warn_unchecked(at, *session, h);
        }
        match r {
            Ok(Ok(Accepted::NewSession { session, initial })) => {
                self.ever_verified = true;
                self.epoch.store(
                    self.epochs.get(&session).copied().unwrap_or(0),
                    Ordering::Relaxed,
                );
                self.summary.sessions += 1;
                self.log.event(
                    Level::Info,
                    format!("session {session:#x} started at step {}", initial.step),
                );
                self.log
                    .write("/controller/session", SessionStart { session, initial });
            }
            Ok(Ok(_)) | Ok(Err(_)) => {}
            Err(e @ NodeError::Mismatch { .. }) if self.ever_verified => {
                // A hello matched before in this process: a mismatching one is a replay (of a
                // hello recorded before a configuration changed) or another actuator, and never
                // stops the controller; it is counted and reported (rate-limited). If it is the
                // actuator's own, no session of it starts and the actuator holds its input.
                self.summary.mismatch += 1;
                self.last_mismatch = Some(e.to_string());
            }
            Err(e @ NodeError::Mismatch { .. }) => {
                // Two configurations that disagree before any session: a misconfiguration at
                // start; no command of this controller is safe for that actuator, so it stops
                // (exit 2) and the actuator holds its input. (A replayed mismatching hello can
                // do this too, before the first session: availability, not safety.)
                eprintln!("safeloop-controller: ERROR refusing the session: {e}");
                self.log
                    .event(Level::Error, format!("refusing the session: {e}"));
                return Err(e);
            }
            Err(e) => {
                // Waits for the next session.
                eprintln!("safeloop-controller: {e}");
                self.log.event(Level::Error, e.to_string());
            }
        }
        Ok(())
    }

    /// Computes every step that is due and sends what is still in time.
    fn compute_due(&mut self, sockets: &Sockets) {
        // Lateness: from the moment the step became computable (its downlink arrived, or its
        // wait deadline passed) to the start of its computation.
        let mut became_due = match self.node.compute_at_ns() {
            Some(0) => Some(self.last_arrival),
            other => other,
        };
        loop {
            let before = self.node.next_step();
            let t0 = Instant::now();
            let Some(out) = self.node.poll((self.mono)()) else {
                break;
            };
            let solve = t0.elapsed();
            if let Some(due) = became_due.take() {
                self.lateness
                    .record(Duration::from_nanos((self.mono)().saturating_sub(due)));
            }
            self.summary.computed += 1;
            self.summary.skipped += out.step.saturating_sub(before);
            let sent = (self.mono)() < out.send_by_ns;
            if sent {
                self.send(sockets, &out);
                self.summary.sent += 1;
            } else {
                self.summary.too_late += 1;
            }
            let us = solve.as_secs_f64() * 1e6;
            self.solve_us.push(us);
            let feasible = !matches!(out.command, Command::Empty);
            self.log.write(
                "/controller/step",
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

    fn send(&self, sockets: &Sockets, out: &StepOutput) {
        let pkt = Packet::new(
            out.session,
            Body::Uplink(Uplink {
                step: out.step,
                command: out.command.clone(),
            }),
        );
        // A command that cannot be encoded is not sent: to the plant that is a loss, which the
        // guarantees cover (the catalogue refuses designs whose sequences cannot fit a packet).
        match try_encode(&pkt, &self.key) {
            Ok(datagram) => {
                let _ = sockets.send.send_to(&datagram, sockets.actuator);
            }
            Err(e) => eprintln!(
                "safeloop-controller: step {}: command not sent: {e}",
                out.step
            ),
        }
    }
}

/// Waits for downlinks and computes steps until `stop` is set, or a hello refused the session.
fn tick_loop(lp: &mut Loop<'_>, sockets: &Sockets, stop: &AtomicBool) -> Result<(), NodeError> {
    let mut last_periodic = (lp.mono)();
    let mut last_rejections = RejectCounters::default();
    let mut last_mismatch = 0;
    let mut last_overflow = 0;
    while !stop.load(Ordering::Relaxed) {
        let now = (lp.mono)();
        let wait_ns = match lp.node.compute_at_ns() {
            Some(at) if at <= now => 0,
            Some(at) => (at - now).min(100_000_000),
            None => 100_000_000,
        };
        if wait_ns > 0 {
            // A channel, not SO_RCVTIMEO: the kernel rounds socket timeouts up to whole jiffies
            // (4 ms at HZ = 250), which would miss most wait deadlines of a 5 ms loop.
            if let Some((at, packet)) = sockets.queue.pop_timeout(Duration::from_nanos(wait_ns)) {
                lp.on_packet(at, packet)?;
            }
        }
        lp.compute_due(sockets);
        let now = (lp.mono)();
        if now - last_periodic > 500_000_000 {
            last_periodic = now;
            let c = lp.node.counters().merged(&sockets.screened());
            crate::handshake::warn_refusals("safeloop-controller", &last_rejections, &c, lp.log);
            let overflow = sockets.queue.overflow();
            if c != last_rejections || overflow != last_overflow {
                lp.log.write(
                    "/controller/rejections",
                    Rejections::from_counters(&c, overflow),
                );
                last_rejections = c;
                last_overflow = overflow;
            }
            let m = lp.summary.mismatch;
            if m > last_mismatch {
                let msg = format!(
                    "{} hellos that do not match this controller refused while session {:#x} runs ({m} so far; the last: {}): replayed, or another actuator's, whose loop is held (it holds its input)",
                    m - last_mismatch,
                    lp.node.session().unwrap_or(0),
                    lp.last_mismatch.as_deref().unwrap_or("")
                );
                eprintln!("safeloop-controller: ERROR {msg}");
                lp.log.event(Level::Error, msg);
                last_mismatch = m;
            }
        }
    }
    Ok(())
}

/// The summary of a finished loop, also logged with the final counters and timing.
fn finish(lp: Loop<'_>, overflow: u64, screened: RejectCounters) -> RunSummary {
    let mut summary = lp.summary;
    let round = |v: f64| (v * 100.0).round() / 100.0;
    summary.solve_us = sim::Quantiles::of(&lp.solve_us).map(|q| sim::Quantiles {
        p50: round(q.p50),
        p99: round(q.p99),
        max: round(q.max),
    });
    summary.rejections = lp.node.counters().merged(&screened);
    summary.overflow = overflow;
    summary.infeasible = lp
        .node
        .controller()
        .map_or(0, |c| c.diagnostics().infeasible);
    summary.lateness = Some(lp.lateness.summary());
    lp.log.write(
        "/controller/rejections",
        Rejections::from_counters(&summary.rejections, summary.overflow),
    );
    lp.log.write(
        "/controller/timing",
        Timing {
            role: "controller".into(),
            lateness: lp.lateness.summary(),
        },
    );
    lp.log.event(
        Level::Info,
        format!(
            "stopped: {}",
            serde_json::to_string(&summary).unwrap_or_default()
        ),
    );
    summary
}

/// Runs the daemon until `stop` is set.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<RunSummary, ShellError> {
    let cfg = &r.config;
    let period_ns = (cfg.timing.period_ms * 1e6).round() as u64;
    let sock = bind(&r)?;
    let epoch = Arc::new(AtomicU64::new(0));
    let node = build_node_from(&r, epoch.clone());
    let log = open_log(&r)?;
    let actuator = cfg.network.actuator;
    log.event(
        Level::Info,
        format!("listening on {}, sending to {actuator}", cfg.network.listen),
    );
    eprintln!(
        "safeloop-controller: {} on `{}`, listening on {}, uplink to {actuator}",
        cfg.controller.name, cfg.controller.plant, cfg.network.listen
    );
    let start = Instant::now();
    let mono: Mono = Arc::new(move || start.elapsed().as_nanos() as u64);
    let sockets = spawn_receiver(&r, sock, mono.clone(), stop.clone())?;
    let mut lp = Loop {
        node,
        log: &log,
        mono,
        key: r.key.clone(),
        summary: RunSummary::default(),
        lateness: LatenessStats::new(Duration::from_nanos(period_ns / 2)),
        solve_us: Vec::new(),
        last_arrival: 0,
        epochs: HashMap::new(),
        epoch,
        ever_verified: false,
        last_mismatch: None,
        unchecked: (0, 0),
    };
    // After the log and socket threads started: the log thread keeps the ordinary priority.
    crate::realtime::promote_or_note("safeloop-controller", crate::realtime::Role::Step);
    let refused = tick_loop(&mut lp, &sockets, &stop);
    stop.store(true, Ordering::Relaxed);
    // After the join: the receive thread's refusals of its last read timeout count too.
    let Sockets {
        queue,
        screened,
        thread,
        ..
    } = sockets;
    let _ = thread.join();
    let screened = screened.lock().map(|g| *g).unwrap_or_default();
    let summary = finish(lp, queue.overflow(), screened);
    log.finish()?;
    refused.map_err(ShellError::Refused)?;
    Ok(summary)
}
