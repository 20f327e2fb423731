//! The actuator daemon's run: its sockets, the plant link, the tick loop and the summary
//! printed at exit.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actuator::node::ActuatorNode;
use serde::Serialize;
use wire::{
    Body, Downlink, Hello, Key, Limits, Packet, Receiver, RejectCounters, Role, try_encode,
};

use super::jump::JumpWatch;
use super::plant_side::Plant;
use super::{META_SPEC, Resolved};
use crate::log::{ActuatorTick, Arrival, Level, Rejections, RunMeta, SessionStart, Timing, now_ns};
use crate::plant_link::ActuatorLink;
use crate::shell::{ShellError, ShellLog, field};
use crate::ticker::{LatenessStats, LatenessSummary, Tick, Ticker};

/// What a run did, printed as JSON at exit.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The session id (the last one, when the plant restarted), as a decimal string: a u64
    /// does not survive JSON readers that parse numbers as doubles (jq, JavaScript).
    #[serde(serialize_with = "crate::shell::as_decimal_string")]
    pub session: u64,
    /// Sessions started: 1 + plant restarts.
    pub sessions: u64,
    /// Steps ticked after step 0.
    pub steps: u64,
    /// Tick lateness and missed deadlines.
    pub lateness: LatenessSummary,
    /// Uplink packets applied.
    pub applied: u64,
    /// Receive counters (socket thread and step filter together).
    pub rejections: RejectCounters,
    /// Packets dropped (the oldest first) because the queue to the tick thread was full.
    pub overflow: u64,
    /// Commands the smart actuator ignored (wrong dimension or kind).
    pub actuator_rejected: u64,
    /// Commands the admissibility monitor refused (the input was held).
    pub inadmissible: u64,
    /// Steps at which the plant did not answer (input held, no downlink).
    pub plant_timeouts: u64,
    /// Sessions started because the plant's state jumped (see `docs/protocol.md`).
    pub state_jumps: u64,
}

const QUEUE: usize = 64;

/// The socket thread (it authenticates and drops what is outside the step window, so junk
/// and replays never cost the tick thread anything nor take a queue slot) and the socket the
/// downlinks leave from.
struct Sockets {
    counters: Arc<Mutex<RejectCounters>>,
    overflow: Arc<AtomicU64>,
    handle: std::thread::JoinHandle<()>,
    stop: Arc<AtomicBool>,
    queue: Arc<Mutex<VecDeque<Packet>>>,
    /// The step about to be applied: the socket thread's window starts here.
    applying: Arc<AtomicU64>,
    send: UdpSocket,
    controller: SocketAddr,
    key: Key,
    /// The network session; the socket thread follows it when it changes (a plant restart).
    session: Arc<AtomicU64>,
    period_ns: u64,
    design: [u8; 32],
    /// A hello goes out every this many steps (about 100 ms), so a controller that starts
    /// late, or lost the first, learns the session soon.
    hello_every: u64,
    /// The session's first step (its epoch), which every hello carries: 0, or with a fixed
    /// `network.session` the wall clock in periods, so steps never repeat across restarts.
    epoch: Arc<AtomicU64>,
}

impl Sockets {
    /// Sends a hello (the session's epoch step, period and design fingerprint; protocol v2).
    fn send_hello(&self) {
        let pkt = Packet::new(
            self.session(),
            Body::Hello(Hello {
                step: self.epoch(),
                period_ns: self.period_ns,
                design: self.design,
            }),
        );
        if let Ok(datagram) = try_encode(&pkt, &self.key) {
            let _ = self.send.send_to(&datagram, self.controller);
        }
    }

    fn session(&self) -> u64 {
        self.session.load(Ordering::Relaxed)
    }

    fn epoch(&self) -> u64 {
        self.epoch.load(Ordering::Relaxed)
    }

    /// A new session starting at step `epoch`: the socket thread takes only its packets from
    /// now on, and what is queued (of the old one) is dropped.
    fn new_session(&self, session: u64, epoch: u64) {
        self.session.store(session, Ordering::Relaxed);
        self.epoch.store(epoch, Ordering::Relaxed);
        self.applying(epoch);
        let _ = self.drain();
    }

    /// The socket thread's window moves on: packets for steps before `t` are dropped there.
    fn applying(&self, t: u64) {
        self.applying.store(t, Ordering::Relaxed);
    }

    /// Sends a downlink; a send error (no route, buffer full) or a state that cannot be encoded
    /// (not finite) is a lost downlink, the loop goes on.
    fn send_downlink(&self, d: Downlink) {
        let step = d.step;
        let pkt = Packet::new(self.session(), Body::Downlink(d));
        match try_encode(&pkt, &self.key) {
            Ok(datagram) => {
                let _ = self.send.send_to(&datagram, self.controller);
            }
            Err(e) => eprintln!("safeloop-actuator: step {step}: downlink not sent: {e}"),
        }
    }

    /// The packets that arrived since the last call.
    fn drain(&self) -> Vec<Packet> {
        self.queue
            .lock()
            .map(|mut q| q.drain(..).collect())
            .unwrap_or_default()
    }

    /// Authentication and step-filter counters together.
    fn counters(&self, node: &ActuatorNode) -> RejectCounters {
        let auth = self.counters.lock().map(|g| *g).unwrap_or_default();
        auth.merged(&node.counters())
    }

    fn overflow(&self) -> u64 {
        self.overflow.load(Ordering::Relaxed)
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.handle.join();
    }
}

/// Binds `network.listen`.
fn bind(r: &Resolved) -> Result<(UdpSocket, UdpSocket), ShellError> {
    let listen = r.config.network.listen;
    let err = |source| ShellError::Socket {
        what: "network.listen",
        addr: listen,
        source,
    };
    let sock = UdpSocket::bind(listen).map_err(err)?;
    let send = sock.try_clone().map_err(err)?;
    Ok((sock, send))
}

fn spawn_receiver(
    r: &Resolved,
    (sock, send): (UdpSocket, UdpSocket),
    session: u64,
    epoch: u64,
) -> Result<Sockets, ShellError> {
    let limits = Limits {
        nx: None,
        nu: Some(r.config.timing.u0.len()),
        ..Limits::default()
    };
    let mut auth = Receiver::new(r.key.clone(), session, Role::Actuator).with_limits(limits);
    let queue = Arc::new(Mutex::new(VecDeque::with_capacity(QUEUE)));
    let shared_session = Arc::new(AtomicU64::new(session));
    let ss = shared_session.clone();
    let applying = Arc::new(AtomicU64::new(epoch));
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Mutex::new(RejectCounters::default()));
    let overflow = Arc::new(AtomicU64::new(0));
    let (c, o, s, q, a) = (
        counters.clone(),
        overflow.clone(),
        stop.clone(),
        queue.clone(),
        applying.clone(),
    );
    let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
    let handle = std::thread::Builder::new()
        .name("actuator-rx".into())
        .spawn(move || {
            crate::realtime::promote_or_note("safeloop-actuator", crate::realtime::Role::Receive);
            let mut buf = vec![0u8; 65_536];
            let mut duty = crate::realtime::DutyLimit::default();
            while !s.load(Ordering::Relaxed) {
                let Some(n) = duty.recv(&sock, &mut buf) else {
                    continue;
                };
                let current = ss.load(Ordering::Relaxed);
                if current != auth.session() {
                    auth.reset(current);
                }
                let r = auth.screen(&buf[..n], a.load(Ordering::Relaxed));
                if let Ok(mut g) = c.lock() {
                    *g = auth.counters();
                }
                let Ok(p) = r else { continue };
                if let Ok(mut q) = q.lock() {
                    // The newest packet is the one for the step about to come: drop the oldest.
                    if q.len() >= QUEUE {
                        q.pop_front();
                        o.fetch_add(1, Ordering::Relaxed);
                    }
                    q.push_back(p);
                }
            }
        })
        .map_err(|source| ShellError::Thread {
            what: "receive",
            source,
        })?;
    Ok(Sockets {
        counters,
        overflow,
        handle,
        stop,
        queue,
        applying,
        send,
        controller: r.config.network.controller,
        key: r.key.clone(),
        session: shared_session,
        period_ns: r.period.as_nanos() as u64,
        design: r.design,
        hello_every: (0.1 / r.period.as_secs_f64()).ceil().max(1.0) as u64,
        epoch: Arc::new(AtomicU64::new(epoch)),
    })
}

/// Opens the plant link and waits for the plant's HELLO answer: x_0. Refuses to start
/// without a plant (the error says which service was asked).
fn connect_plant(r: &Resolved, session: u64) -> Result<(ActuatorLink, Vec<f64>), ShellError> {
    let mut link = ActuatorLink::open(&r.config.plant.service)?;
    let hello_timeout = Duration::from_millis(r.config.plant.hello_timeout_ms.unwrap_or(5000));
    let x0 = link.hello(session, hello_timeout)?;
    Ok((link, x0))
}

fn open_log(r: &Resolved, session: u64) -> Result<ShellLog, ShellError> {
    let cfg = &r.config;
    let meta = RunMeta::new("actuator")
        .with("config", &r.text)
        .with("session", session.to_string())
        .with("actuator", cfg.actuator.kind())
        .with(
            META_SPEC,
            serde_json::to_string(&cfg.actuator).unwrap_or_default(),
        )
        .with("period_ms", cfg.timing.period_ms.to_string())
        .with("version", env!("CARGO_PKG_VERSION"));
    ShellLog::open(r.log.as_deref(), &meta)
}

/// Counters of the tick loop.
#[derive(Default)]
struct Counts {
    steps: u64,
    applied: u64,
    plant_timeouts: u64,
    sessions: u64,
    /// The step filter's counters of the sessions before the current one.
    earlier: RejectCounters,
    /// Commands the smart actuators of earlier sessions ignored.
    earlier_rejected: u64,
    /// Commands the monitors of earlier sessions refused.
    earlier_inadmissible: u64,
    /// Watches the measured states for a jump.
    jump: JumpWatch,
    /// Sessions started because the state jumped.
    jumps: u64,
}

/// One tick at step `t >= 1`: apply what arrived, hand u_t to the plant, send the downlink.
/// Returns the plant's state, and why, when the plant restarted or its state jumped
/// ([`JumpWatch`]) instead: a new session starts from it.
fn tick(
    tick: &Tick,
    node: &mut ActuatorNode,
    plant: &mut Plant,
    sockets: &Sockets,
    log: &ShellLog,
    counts: &mut Counts,
) -> Result<Option<(Vec<f64>, &'static str)>, ShellError> {
    // The ticker counts from the session's start; the wire's steps from its epoch.
    let t = tick.step + sockets.epoch();
    let arrived = sockets.drain();
    let Some(x) = plant.state(t, node, log)? else {
        // No state: the input stays held, nothing is sent; the packets for t are lost.
        counts.plant_timeouts += 1;
        counts.jump.forget();
        // The plan's entries for this tick were never checked at a measured state: the MPC
        // and tube actuators re-check what is left of it from the next state.
        node.on_skipped(1);
        sockets.applying(t + 1);
        log.write(
            "/link/uplink",
            Arrival {
                step: t,
                arrived: false,
            },
        );
        return Ok(None);
    };
    if std::mem::take(&mut plant.restarted) {
        return Ok(Some((x, "the plant restarted")));
    }
    if counts.jump.jumped(&x, node.current()) {
        counts.jumps += 1;
        return Ok(Some((
            x,
            "a state jump (the measured state with the held input left the monitor's set, which no disturbance in W can do)",
        )));
    }
    let held = node.current().to_vec();
    let out = node.tick(t, arrived, &x);
    counts.jump.applied(out.u != held);
    plant.send_input(&out.u)?;
    counts.applied += u64::from(out.uplink.is_some());
    if log.is_open() {
        log.write(
            "/link/uplink",
            Arrival {
                step: t,
                arrived: out.uplink.is_some(),
            },
        );
        log.write(
            "/actuator/tick",
            ActuatorTick {
                step: t,
                lateness_us: tick.lateness.as_secs_f64() * 1e6,
                x: x.clone(),
                uplink: out.uplink.clone(),
                u: out.u.clone(),
                s: out.downlink.s.clone(),
                big_theta: ActuatorTick::theta_of(t, &out.downlink.s),
                plant_ok: true,
            },
        );
    }
    sockets.applying(t + 1);
    if (t - sockets.epoch()).is_multiple_of(sockets.hello_every) {
        sockets.send_hello();
    }
    sockets.send_downlink(out.downlink);
    Ok(None)
}

/// A node for `session` around a fresh smart actuator for the plant's state `x0`.
fn new_node(r: &Resolved, x0: &[f64], session: u64) -> Result<ActuatorNode, ShellError> {
    // A set for another plant would check the wrong coordinates: refused before step 0.
    if let Some(actuator::MonitorSpec::Set(set)) = r.config.actuator.monitor()
        && set.n != x0.len()
    {
        return Err(field(
            &r.origin,
            "actuator.monitor",
            format!(
                "the set is for n = {} states, the plant on service `{}` reports {} states",
                set.n,
                r.config.plant.service,
                x0.len()
            ),
        ));
    }
    let actuator = r
        .config
        .actuator
        .build(x0, r.config.timing.u0.clone())
        .map_err(|e| {
            field(
                &r.origin,
                "actuator",
                format!("{e} (the plant reports {} states)", x0.len()),
            )
        })?;
    Ok(ActuatorNode::new(actuator, r.key.clone(), session))
}

/// The plant restarted at state `x`: a new session (a new id, never an old one; a fresh
/// actuator started from the measured state; steps from 0 again), announced like the first.
/// The held input of the old session is not applied to a plant that no longer is where it was.
fn restart_session(
    r: &Resolved,
    (x, why): (&[f64], &str),
    lp: &mut LoopState<'_>,
    counts: &mut Counts,
) -> Result<(), ShellError> {
    let session = now_ns().max(lp.sockets.session().saturating_add(1));
    let epoch = epoch_step(r);
    counts.earlier = counts.earlier.merged(&lp.node.counters());
    counts.earlier_rejected += lp.node.actuator_rejected();
    counts.earlier_inadmissible += lp.node.inadmissible();
    *lp.node = new_node(r, x, session)?;
    lp.sockets.new_session(session, epoch);
    lp.ticks.ticker = Ticker::starting_at(r.period, Instant::now(), 0);
    lp.ticks.next();
    let s0 = start_at(lp.node, x, epoch);
    super::check_start(r, x, lp.node.start_status())?;
    // The restarted plant's x_0 is checked like the first session's: its u_0 is admissible
    // for it, or the notes say why not.
    for (level, note) in super::start_notes(&r.config.actuator, lp.node.start_status()) {
        eprintln!("safeloop-actuator: {note}");
        lp.log.event(level, note);
    }
    lp.plant.send_input(&s0.u)?;
    lp.sockets.applying(epoch + 1);
    lp.sockets.send_hello();
    counts.jump.started(x, &s0.u);
    let msg = format!("{why}: new session {session:#x} from x = {x:?}");
    eprintln!("safeloop-actuator: WARN {msg}");
    lp.log.event(Level::Warning, msg);
    lp.log.write(
        "/actuator/session",
        SessionStart {
            session,
            initial: s0.clone(),
        },
    );
    lp.sockets.send_downlink(s0);
    counts.sessions += 1;
    Ok(())
}

/// The first step of a new session: 0, or with a fixed `network.session` (tests) the wall
/// clock in periods. A tick never runs ahead of real time, so an actuator restarted under the
/// same fixed id counts on from past every step its earlier run used: its old uplinks are
/// `late`, and the controller sees the newer epoch in the hello and starts a new session.
fn epoch_step(r: &Resolved) -> u64 {
    if r.config.network.session.is_some() {
        now_ns() / (r.period.as_nanos() as u64).max(1)
    } else {
        0
    }
}

/// Step `epoch` of a session, its known initial condition (the node counts from 0 inside).
fn start_at(node: &mut ActuatorNode, x0: &[f64], epoch: u64) -> Downlink {
    let mut s0 = node.start(x0);
    s0.step = epoch;
    s0
}

/// What the tick loop drives.
struct LoopState<'a> {
    ticks: &'a mut Ticks,
    node: &'a mut ActuatorNode,
    plant: &'a mut Plant,
    sockets: &'a Sockets,
    log: &'a ShellLog,
}

/// Runs the daemon until `stop` is set or `loop.steps` have been ticked.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<RunSummary, ShellError> {
    let cfg = &r.config;
    let session = cfg.network.session.unwrap_or_else(now_ns);
    let epoch = epoch_step(&r);
    let bound = bind(&r)?;
    let (link, x0) = connect_plant(&r, session)?;
    let mut node = new_node(&r, &x0, session)?;
    let log = open_log(&r, session)?;
    let sockets = spawn_receiver(&r, bound, session, epoch)?;
    eprintln!(
        "safeloop-actuator: session {session:#x}, {} at {} ms, plant `{}` ({} states), listening on {}, downlink to {}",
        cfg.actuator.kind(),
        cfg.timing.period_ms,
        cfg.plant.service,
        x0.len(),
        cfg.network.listen,
        cfg.network.controller
    );
    log.event(
        Level::Info,
        format!("session {session:#x} started, x0 = {x0:?}"),
    );
    if r.design == [0; 32] {
        // Then the controller can check only the period: a controller built for another
        // design would be taken. Loud, not refused: hand-written test configurations omit it.
        let msg = "no `loop.design` in the configuration: the hello carries no design fingerprint, so the controller checks only the period (`safeloop setup` writes it)";
        eprintln!("safeloop-actuator: WARN {msg}");
        log.event(Level::Warning, msg);
    }

    let period = r.period;
    let state_timeout = period.mul_f64(cfg.plant.state_timeout.unwrap_or(0.5));
    let miss = period.mul_f64(cfg.timing.miss_threshold.unwrap_or(0.5));
    let mut ticks = Ticks {
        ticker: Ticker::starting_at(period, Instant::now(), 0),
        lateness: LatenessStats::new(miss),
    };
    let mut plant = Plant {
        link,
        session,
        next: 0,
        missing: 0,
        gone_after: (1.0 / period.as_secs_f64()).ceil().max(1.0) as u64,
        state_timeout,
        last_rehello: Instant::now(),
        restarted: false,
    };

    // Step 0: the known initial condition (x_0, u_0); no packet is applied. The node decides
    // it, as in the simulator.
    ticks.next();
    let s0 = start_at(&mut node, &x0, epoch);
    super::check_start(&r, &x0, node.start_status())?;
    for (level, note) in super::start_notes(&cfg.actuator, node.start_status()) {
        eprintln!("safeloop-actuator: {note}");
        log.event(level, note);
    }
    plant.send_input(&s0.u)?;
    sockets.applying(epoch + 1);
    sockets.send_hello();
    log.write(
        "/actuator/session",
        SessionStart {
            session,
            initial: s0.clone(),
        },
    );
    sockets.send_downlink(s0);

    let mut lp = LoopState {
        ticks: &mut ticks,
        node: &mut node,
        plant: &mut plant,
        sockets: &sockets,
        log: &log,
    };
    // After the log and socket threads started: the log thread keeps the ordinary priority.
    crate::realtime::promote_or_note("safeloop-actuator", crate::realtime::Role::Step);
    let counts = tick_loop(&r, &mut lp, &stop)?;
    let _ = plant.link.bye(session);
    summarize(node, sockets, ticks.lateness, counts, log)
}

/// The ticker and the lateness of its ticks.
struct Ticks {
    ticker: Ticker,
    lateness: LatenessStats,
}

impl Ticks {
    fn next(&mut self) -> Tick {
        let t = self.ticker.next();
        self.lateness.record(t.lateness);
        t
    }
}

/// Ticks steps 1, 2, ... until `stop` is set or `limit` steps have been ticked; logs the
/// reject counters when they change (at most every 500 ms).
fn tick_loop(
    r: &Resolved,
    lp: &mut LoopState<'_>,
    stop: &AtomicBool,
) -> Result<Counts, ShellError> {
    let limit = r.config.timing.steps;
    let mut counts = Counts {
        sessions: 1,
        jump: JumpWatch::new(&r.config.actuator),
        ..Counts::default()
    };
    let mut last_counters = RejectCounters::default();
    let mut last_periodic = Instant::now();
    let (sockets, log) = (lp.sockets, lp.log);
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|l| counts.steps < l) {
        let next = lp.ticks.next();
        counts.steps += 1;
        if let Some((x, why)) = tick(&next, lp.node, lp.plant, sockets, log, &mut counts)? {
            restart_session(r, (&x, why), lp, &mut counts)?;
        }
        if last_periodic.elapsed() >= Duration::from_millis(500) {
            last_periodic = Instant::now();
            let c = sockets.counters(lp.node).merged(&counts.earlier);
            crate::handshake::warn_refusals("safeloop-actuator", &last_counters, &c, log);
            if c != last_counters {
                log.write(
                    "/actuator/rejections",
                    Rejections::from_counters(&c, sockets.overflow()),
                );
                last_counters = c;
            }
        }
    }
    Ok(counts)
}

/// Stops the socket thread, logs the final counters and timing, and returns the summary.
fn summarize(
    node: ActuatorNode,
    sockets: Sockets,
    lateness: LatenessStats,
    counts: Counts,
    log: ShellLog,
) -> Result<RunSummary, ShellError> {
    sockets.stop.store(true, Ordering::Relaxed);
    let rejections = sockets.counters(&node).merged(&counts.earlier);
    let overflow = sockets.overflow();
    let session = sockets.session();
    sockets.stop();
    let summary = RunSummary {
        session,
        sessions: counts.sessions,
        steps: counts.steps,
        lateness: lateness.summary(),
        applied: counts.applied,
        rejections,
        overflow,
        actuator_rejected: node.actuator_rejected() + counts.earlier_rejected,
        inadmissible: node.inadmissible() + counts.earlier_inadmissible,
        plant_timeouts: counts.plant_timeouts,
        state_jumps: counts.jumps,
    };
    log.write(
        "/actuator/rejections",
        Rejections::from_counters(&summary.rejections, summary.overflow),
    );
    log.write(
        "/actuator/timing",
        Timing {
            role: "actuator".into(),
            lateness: summary.lateness.clone(),
        },
    );
    log.event(
        Level::Info,
        format!(
            "stopped: {}",
            serde_json::to_string(&summary).unwrap_or_default()
        ),
    );
    log.finish()?;
    Ok(summary)
}
