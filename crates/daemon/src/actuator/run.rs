//! The actuator daemon's run: its sockets, the plant link, the tick loop and the summary
//! printed at exit.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver as Rx, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actuator::node::ActuatorNode;
use serde::Serialize;
use wire::{Body, Downlink, Key, Packet, Receiver, RejectCounters, Role, try_encode};

use super::{META_SPEC, Resolved};
use crate::log::{ActuatorTick, Arrival, Level, Rejections, RunMeta, SessionStart, Timing, now_ns};
use crate::plant_link::{ActuatorLink, LinkError};
use crate::shell::{ShellError, ShellLog, field};
use crate::ticker::{LatenessStats, LatenessSummary, Tick, Ticker};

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
    /// Commands the admissibility monitor refused (the input was held).
    pub inadmissible: u64,
    /// Steps at which the plant did not answer (input held, no downlink).
    pub plant_timeouts: u64,
}

const QUEUE: usize = 64;

/// The socket thread (it authenticates, so junk never costs the tick thread anything) and
/// the socket the downlinks leave from.
struct Sockets {
    counters: Arc<Mutex<RejectCounters>>,
    overflow: Arc<AtomicU64>,
    handle: std::thread::JoinHandle<()>,
    stop: Arc<AtomicBool>,
    rx: Rx<Packet>,
    send: UdpSocket,
    controller: SocketAddr,
    key: Key,
    session: u64,
}

impl Sockets {
    /// Sends a downlink; a send error (no route, buffer full) or a state that cannot be encoded
    /// (not finite) is a lost downlink, the loop goes on.
    fn send_downlink(&self, d: Downlink) {
        let step = d.step;
        let pkt = Packet::new(self.session, Body::Downlink(d));
        match try_encode(&pkt, &self.key) {
            Ok(datagram) => {
                let _ = self.send.send_to(&datagram, self.controller);
            }
            Err(e) => eprintln!("safeloop-actuator: step {step}: downlink not sent: {e}"),
        }
    }

    /// The packets that arrived since the last call.
    fn drain(&self) -> Vec<Packet> {
        let mut v = Vec::new();
        while let Ok(p) = self.rx.try_recv() {
            v.push(p);
        }
        v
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
) -> Result<Sockets, ShellError> {
    let mut auth = Receiver::new(r.key.clone(), session, Role::Actuator);
    let (tx, rx): (SyncSender<Packet>, _) = sync_channel(QUEUE);
    let stop = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(Mutex::new(RejectCounters::default()));
    let overflow = Arc::new(AtomicU64::new(0));
    let (c, o, s) = (counters.clone(), overflow.clone(), stop.clone());
    let _ = sock.set_read_timeout(Some(Duration::from_millis(100)));
    let handle = std::thread::Builder::new()
        .name("actuator-rx".into())
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            while !s.load(Ordering::Relaxed) {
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
        .map_err(|source| ShellError::Thread {
            what: "receive",
            source,
        })?;
    Ok(Sockets {
        counters,
        overflow,
        handle,
        stop,
        rx,
        send,
        controller: r.config.network.controller,
        key: r.key.clone(),
        session,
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

/// The plant link as the tick loop sees it: lock-step, with a plant that may go away and
/// come back.
struct Plant {
    link: ActuatorLink,
    session: u64,
    /// The plant counts its own steps (it only advances on inputs): input k -> state k + 1.
    next: u64,
    /// Consecutive steps without a state.
    missing: u64,
    /// About a second of silence before the plant counts as gone.
    gone_after: u64,
    state_timeout: Duration,
    last_rehello: Instant,
}

impl Plant {
    /// x_t, or `None` when the plant did not answer in time (the input stays held).
    fn state(
        &mut self,
        t: u64,
        node: &ActuatorNode,
        log: &ShellLog,
    ) -> Result<Option<Vec<f64>>, ShellError> {
        // Once the plant counts as gone, only a HELLO now and then probes it: waiting on the
        // link at every tick would spend each period on a dead peer.
        let polled = if self.missing >= self.gone_after {
            None
        } else {
            // After a miss, only look for the late answer: a dead peer must not cost a period.
            let wait = if self.missing == 0 {
                self.state_timeout
            } else {
                Duration::ZERO
            };
            self.link.wait_state(self.session, self.next, wait)?
        };
        if let Some(s) = polled {
            if self.missing >= self.gone_after {
                answers_again(t, log);
            }
            self.missing = 0;
            return Ok(Some(s.x));
        }
        self.missing += 1;
        if self.missing == 1 {
            log.event(
                Level::Warning,
                format!(
                    "step {t}: no state from the plant within {:?}: holding {:?}",
                    self.state_timeout,
                    node.current()
                ),
            );
        }
        if self.missing == self.gone_after {
            log.event(
                Level::Error,
                format!(
                    "step {t}: the plant has not answered for {} steps",
                    self.gone_after
                ),
            );
            eprintln!("safeloop-actuator: step {t}: the plant does not answer; holding the input");
        }
        // A plant that restarted waits for a HELLO: ask again now and then.
        if self.missing < self.gone_after || self.last_rehello.elapsed() < Duration::from_secs(1) {
            return Ok(None);
        }
        self.last_rehello = Instant::now();
        match self.link.hello(self.session, self.state_timeout) {
            Ok(x) => {
                self.next = 0;
                self.missing = 0;
                answers_again(t, log);
                Ok(Some(x))
            }
            Err(LinkError::NoPlant { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    fn send_input(&mut self, u: &[f64]) -> Result<(), ShellError> {
        self.link.send_input(self.session, self.next, u)?;
        self.next += 1;
        Ok(())
    }
}

fn answers_again(t: u64, log: &ShellLog) {
    log.event(Level::Warning, format!("step {t}: the plant answers again"));
    eprintln!("safeloop-actuator: step {t}: the plant answers again");
}

/// Counters of the tick loop.
#[derive(Default)]
struct Counts {
    steps: u64,
    applied: u64,
    plant_timeouts: u64,
}

/// One tick at step `t >= 1`: apply what arrived, hand u_t to the plant, send the downlink.
fn tick(
    tick: &Tick,
    node: &mut ActuatorNode,
    plant: &mut Plant,
    sockets: &Sockets,
    log: &ShellLog,
    counts: &mut Counts,
) -> Result<(), ShellError> {
    let t = tick.step;
    let arrived = sockets.drain();
    let Some(x) = plant.state(t, node, log)? else {
        // No state: the input stays held, nothing is sent; the packets for t are lost.
        counts.plant_timeouts += 1;
        log.write(
            "/link/uplink",
            Arrival {
                step: t,
                arrived: false,
            },
        );
        return Ok(());
    };
    let out = node.tick(t, arrived, &x);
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
                plant_ok: true,
            },
        );
    }
    sockets.send_downlink(out.downlink);
    Ok(())
}

/// Runs the daemon until `stop` is set or `loop.steps` have been ticked.
pub fn run(r: Resolved, stop: Arc<AtomicBool>) -> Result<RunSummary, ShellError> {
    let cfg = &r.config;
    let session = cfg.network.session.unwrap_or_else(now_ns);
    let bound = bind(&r)?;
    let (link, x0) = connect_plant(&r, session)?;
    let u0 = cfg.timing.u0.clone();
    let actuator = cfg.actuator.build(&x0, u0.clone()).map_err(|e| {
        field(
            &r.origin,
            "actuator",
            format!("{e} (the plant reports {} states)", x0.len()),
        )
    })?;
    let mut node = ActuatorNode::new(actuator, r.key.clone(), session);
    let log = open_log(&r, session)?;
    let sockets = spawn_receiver(&r, bound, session)?;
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
    };

    // Step 0: the known initial condition (x_0, u_0); no packet is applied. The node decides
    // it, as in the simulator.
    ticks.next();
    let s0 = node.start(&x0);
    for (level, note) in super::start_notes(&cfg.actuator, node.start_status()) {
        eprintln!("safeloop-actuator: {note}");
        log.event(level, note);
    }
    plant.send_input(&s0.u)?;
    log.write(
        "/actuator/session",
        SessionStart {
            session,
            initial: s0.clone(),
        },
    );
    sockets.send_downlink(s0);

    let limit = cfg.timing.steps;
    let counts = tick_loop(
        &mut ticks, &mut node, &mut plant, &sockets, &log, limit, &stop,
    )?;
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
    ticks: &mut Ticks,
    node: &mut ActuatorNode,
    plant: &mut Plant,
    sockets: &Sockets,
    log: &ShellLog,
    limit: Option<u64>,
    stop: &AtomicBool,
) -> Result<Counts, ShellError> {
    let mut counts = Counts::default();
    let mut last_counters = RejectCounters::default();
    let mut last_periodic = Instant::now();
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|l| counts.steps < l) {
        let next = ticks.next();
        counts.steps += 1;
        tick(&next, node, plant, sockets, log, &mut counts)?;
        if last_periodic.elapsed() >= Duration::from_millis(500) {
            last_periodic = Instant::now();
            let c = sockets.counters(node);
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
    let rejections = sockets.counters(&node);
    let overflow = sockets.overflow();
    let session = sockets.session;
    sockets.stop();
    let summary = RunSummary {
        session,
        steps: counts.steps,
        lateness: lateness.summary(),
        applied: counts.applied,
        rejections,
        overflow,
        actuator_rejected: node.actuator_rejected(),
        inadmissible: node.inadmissible(),
        plant_timeouts: counts.plant_timeouts,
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
