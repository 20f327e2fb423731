//! The sockets and threads of the two-host trace recorder behind `safeloop trace record` /
//! `safeloop trace echo` (thesis A.3). What to send when, what a reply means and the trace
//! rows it produces are netem's sans-IO [`Side`]; here a receive thread feeds it datagrams
//! and the calling thread sends probes at absolute deadlines.
//!
//! Delay. Timestamps are Unix-epoch nanoseconds taken as a wall-clock reading at start
//! plus a monotonic clock since then ([`Clock`]). On one machine (two processes, or two
//! network namespaces) both sides read the same clock and one-way delay is exact to a few
//! us; across hosts it is only as good as their clock synchronisation (PTP or NTP), so it is
//! recorded only when `same_clock` says so.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub use netem::recorder::{
    ArrivalLog, DEFAULT_KEY, EchoPlan, EchoSummary, Fate, ParamError, PeerView, PhaseLock,
    RecordSummary, Side, SideStats, chrono_like_utc,
};
use netem::recorder::{check, closing_probes, steps_of, trace_file};
use netem::trace::TraceFile;
use wire::{FLAG_FIN, Key};

/// A clock giving Unix-epoch nanoseconds that never jumps: wall clock at creation plus
/// monotonic time since.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: Instant,
    start_ns: u64,
}

impl Default for Clock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock {
    /// Reads the wall clock once.
    pub fn new() -> Self {
        let start_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Clock {
            start: Instant::now(),
            start_ns,
        }
    }

    /// Now, in ns since the Unix epoch.
    pub fn now_ns(&self) -> u64 {
        self.start_ns + self.start.elapsed().as_nanos() as u64
    }

    /// The instant corresponding to a timestamp of this clock.
    pub fn instant_of(&self, ns: u64) -> Instant {
        self.start + Duration::from_nanos(ns.saturating_sub(self.start_ns))
    }
}

/// Settings of either side.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Local address.
    pub bind: SocketAddr,
    /// Where this side sends (the peer, or the proxy in between).
    pub peer: SocketAddr,
    /// Probe period T.
    pub period: Duration,
    /// Recorded duration (recorder) / longest run (echo).
    pub duration: Duration,
    /// Authentication key (see [`DEFAULT_KEY`]).
    pub key: Key,
    /// Both sides read the same clock (same machine), so one-way delays are recorded.
    pub same_clock: bool,
    /// Steps covered by each report (multiple of 8, at most 4096).
    pub report_bits: usize,
    /// Delay samples per report.
    pub report_delays: usize,
    /// The recorder plays the controller (its probes are the `uplink` column) or the plant.
    pub recorder_is_controller: bool,
}

impl RecorderConfig {
    /// Defaults: T = 5 ms, 30 s, the default key, 1024-step reports with 8 delays.
    pub fn new(bind: SocketAddr, peer: SocketAddr) -> Self {
        RecorderConfig {
            bind,
            peer,
            period: Duration::from_millis(5),
            duration: Duration::from_secs(30),
            key: Key::from_bytes(DEFAULT_KEY),
            same_clock: peer.ip().is_loopback(),
            report_bits: 1024,
            report_delays: 8,
            recorder_is_controller: true,
        }
    }
}

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// A socket could not be bound or used.
    #[error("{what}")]
    Socket {
        /// Which operation.
        what: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A setting outside its domain.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The receive thread panicked.
    #[error("the receive thread panicked")]
    Panicked,
    /// The echo never answered (or the recorder never reached it).
    #[error(
        "no probe from the peer {0} arrived: is `safeloop trace echo` running there, and the address right?"
    )]
    NoPeer(SocketAddr),
}

impl RecorderError {
    /// 2 for a setting outside its domain, 1 for sockets, threads and a silent peer.
    pub fn exit_code(&self) -> u8 {
        match self {
            RecorderError::Param(_) => 2,
            RecorderError::Socket { .. } | RecorderError::Panicked | RecorderError::NoPeer(_) => 1,
        }
    }
}

fn sock_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> RecorderError {
    let what = what.into();
    move |source| RecorderError::Socket { what, source }
}

/// Sleeps until `deadline` or until `stop` is set (checked every 50 ms).
fn sleep_until(deadline: Instant, stop: &AtomicBool) {
    loop {
        let now = Instant::now();
        if now >= deadline || stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep((deadline - now).min(Duration::from_millis(50)));
    }
}

/// Receives peer probes until `stop`, handing them to the side.
fn receive_loop(
    sock: UdpSocket,
    key: Key,
    clock: Clock,
    side: Arc<Mutex<Side>>,
    stop: Arc<AtomicBool>,
) {
    let mut buf = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, _src)) = sock.recv_from(&mut buf) else {
            continue; // timeout (to check `stop`) or a transient error
        };
        let now = clock.now_ns();
        let Ok(mut s) = side.lock() else { return };
        s.on_datagram(&buf[..n], &key, now);
    }
}

/// One running side: its socket, the shared state and the receiver thread.
struct SideRt {
    sock: UdpSocket,
    side: Arc<Mutex<Side>>,
    rx_stop: Arc<AtomicBool>,
    rx: std::thread::JoinHandle<()>,
    clock: Clock,
}

impl SideRt {
    fn stop(self) -> Arc<Mutex<Side>> {
        self.rx_stop.store(true, Ordering::Relaxed);
        let _ = self.rx.join();
        self.side
    }
}

fn start_side(
    cfg: &RecorderConfig,
    clock: Clock,
    session: Option<u64>,
    max_steps: usize,
) -> Result<SideRt, RecorderError> {
    check(cfg.period, cfg.report_bits, cfg.report_delays)?;
    let sock = UdpSocket::bind(cfg.bind).map_err(sock_err(format!("bind {}", cfg.bind)))?;
    let rx = sock.try_clone().map_err(sock_err("clone socket"))?;
    rx.set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(sock_err("set read timeout"))?;
    let side = Arc::new(Mutex::new(Side::new(max_steps, session, cfg.period)));
    let stop = Arc::new(AtomicBool::new(false));
    let (k, sh, st) = (cfg.key.clone(), side.clone(), stop.clone());
    let handle = std::thread::Builder::new()
        .name("trace-rx".into())
        .spawn(move || receive_loop(rx, k, clock, sh, st))
        .map_err(sock_err("spawn receiver thread"))?;
    Ok(SideRt {
        sock,
        side,
        rx_stop: stop,
        rx: handle,
        clock,
    })
}

/// Sends probe `step` (due at `due`) with the current report.
fn send_probe(
    rt: &SideRt,
    cfg: &RecorderConfig,
    period: Duration,
    session: u64,
    step: u64,
    flags: u16,
    due: Instant,
) {
    let Ok(mut side) = rt.side.lock() else { return };
    let now = rt.clock.now_ns();
    let late = Instant::now() > due + period / 2;
    let p = side.probe(
        session,
        step,
        flags,
        period,
        now,
        (cfg.report_bits, cfg.report_delays),
        late,
    );
    drop(side);
    if let Ok(bytes) = wire::try_encode(&p, &cfg.key)
        && rt.sock.send_to(&bytes, cfg.peer).is_ok()
        && let Ok(mut side) = rt.side.lock()
    {
        side.on_sent();
    }
}

fn session_id() -> u64 {
    let t = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    t ^ (u64::from(std::process::id()) << 32) ^ 0x9e37_79b9_7f4a_7c15
}

/// Runs the recording side: sends probes for `cfg.duration`, then closing probes until the
/// echo has reported on all of them (or 1 s), and returns the two-link trace.
pub fn record(
    cfg: &RecorderConfig,
    stop: Arc<AtomicBool>,
) -> Result<(TraceFile, RecordSummary), RecorderError> {
    let steps = steps_of(cfg.period, cfg.duration);
    if steps == 0 {
        return Err(ParamError {
            field: "duration",
            reason: "shorter than one period".into(),
        }
        .into());
    }
    let tail = closing_probes(cfg.period);
    let clock = Clock::new();
    let session = session_id();
    let max_steps = (steps + tail + 1) as usize;
    let rt = start_side(cfg, clock, Some(session), max_steps)?;
    let started = chrono_like_utc(clock.now_ns());
    let t0 = Instant::now() + Duration::from_millis(20);
    let mut k = 0u64;
    while k < steps + tail && !stop.load(Ordering::Relaxed) {
        let due = t0 + Duration::from_nanos((cfg.period.as_nanos() as u64).saturating_mul(k));
        sleep_until(due, &stop);
        let flags = if k >= steps { FLAG_FIN } else { 0 };
        send_probe(&rt, cfg, cfg.period, session, k, flags, due);
        k += 1;
        if k > steps
            && rt
                .side
                .lock()
                .map(|s| s.reported_beyond(steps))
                .unwrap_or(true)
        {
            break;
        }
    }
    // A last period for the reply to the final probe.
    std::thread::sleep(cfg.period * 2);
    let side = rt.stop();
    let side = side.lock().map_err(|_| RecorderError::Panicked)?;
    if side.received() == 0 {
        return Err(RecorderError::NoPeer(cfg.peer));
    }
    let recorded = steps.min(k);
    let (rows, summary) = side.recording(
        recorded,
        clock.now_ns(),
        cfg.same_clock,
        cfg.recorder_is_controller,
    );
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown host".into());
    let provenance = format!(
        "recorded {started} on {host} ({}) <-> echo at {}, safeloop trace record {}, UDP probes every {} s, {} side is the controller",
        cfg.bind,
        cfg.peer,
        env!("CARGO_PKG_VERSION"),
        cfg.period.as_secs_f64(),
        if cfg.recorder_is_controller {
            "recorder"
        } else {
            "echo"
        },
    );
    let trace = trace_file(cfg.period, provenance, cfg.same_clock, rows, &summary);
    Ok((trace, summary))
}

/// Runs the echo side: locks onto the first recorder it hears, answers every step until
/// the recorder closes (then goes quiet for 0.5 s), `cfg.duration` passes or `stop` is set.
pub fn echo(cfg: &RecorderConfig, stop: Arc<AtomicBool>) -> Result<EchoSummary, RecorderError> {
    let clock = Clock::new();
    // Enough room for a long recording at 1 kHz; steps beyond it are counted, not stored.
    let max_steps = (steps_of(cfg.period, cfg.duration) as usize)
        .saturating_add(1 << 16)
        .min(1 << 26);
    let rt = start_side(cfg, clock, None, max_steps)?;
    let end = Instant::now() + cfg.duration;
    let mut summary = EchoSummary::default();
    let mut next: Option<u64> = None;
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        let plan = match rt.side.lock() {
            Ok(side) => side.echo_plan(next, rt.clock.now_ns()),
            Err(_) => break,
        };
        let (step, at_ns, period, session) = match plan {
            EchoPlan::Done => break,
            EchoPlan::Wait => {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
            EchoPlan::Send {
                step,
                at_ns,
                period,
                session,
            } => (step, at_ns, period, session),
        };
        let due = rt.clock.instant_of(at_ns);
        // Re-plan at least every period: an early arrival can move the schedule forward.
        if due > Instant::now() + period {
            std::thread::sleep(period);
            continue;
        }
        sleep_until(due, &stop);
        send_probe(&rt, cfg, period, session, step, 0, due);
        summary.first_step.get_or_insert(step);
        summary.last_step = Some(step);
        next = Some(step + 1);
    }
    let side = rt.stop();
    if let Ok(side) = side.lock() {
        summary.side = side.side_stats();
    }
    Ok(summary)
}

/// A flag that SIGINT (Ctrl-C) or SIGTERM sets, for [`record`] and [`echo`] run from a command
/// line: the recorder then stops early and still returns what it recorded.
pub fn stop_on_sigint() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let spawned = std::thread::Builder::new()
        .name("sigint".into())
        .spawn(move || {
            let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            else {
                return;
            };
            rt.block_on(crate::proxy::interrupted());
            s.store(true, Ordering::Relaxed);
        });
    // Without the handler Ctrl-C still ends the process, only less gracefully.
    drop(spawned);
    stop
}
