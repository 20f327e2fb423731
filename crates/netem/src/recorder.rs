//! The two-host trace recorder behind `safeloop trace record` / `safeloop trace echo`
//! (thesis A.3): both sides send a time-stamped probe every period and log the arrival
//! process of the other side's probes.
//!
//! Timing. The recorder is the clock: it sends its probe k at `t0 + k T` (absolute
//! deadlines on a dedicated thread). The echo locks onto the recorder's schedule (a sliding
//! minimum of `arrival_k - k T` over the last second, robust to delayed packets and to clock
//! drift) and sends its own probe k half a period after the recorder's probe k is due to
//! arrive. So probe k of each side answers the same step k, as packets do in the control
//! loop, and a step-indexed loss proxy in between governs both directions by step.
//!
//! Arrival (A.3): the peer's probe k arrived in time (flag 1) when it arrived before this
//! side sent its probe k+1. A probe that arrives after that is *late* and counts as lost,
//! but it did arrive: late arrivals are how losses caused by the machines themselves (a VM
//! stall delays a send or a receive) are told apart from packets the channel dropped, which
//! never arrive at all. The echo reports what it saw in every probe ([`wire::ArrivalReport`]:
//! bitmaps over its last `report_bits` steps and a few delays), so the recorder writes both
//! links into one trace.
//!
//! Delay. Timestamps are Unix-epoch nanoseconds taken as a wall-clock reading at start
//! plus a monotonic clock since then. On one machine (two processes, or two network
//! namespaces) both sides read the same clock and one-way delay is exact to a few us; across
//! hosts it is only as good as their clock synchronisation (PTP or NTP), so it is recorded
//! only when `same_clock` says so and `-` otherwise.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use wire::{ArrivalReport, Body, FLAG_FIN, Key, Packet, Probe};

use crate::trace::{TraceFile, TraceRow};

/// The key used when none is given: recording measures a link, it does not control
/// anything, so authentication only keeps stray traffic out of the measurement.
pub const DEFAULT_KEY: [u8; 32] = *b"safeloop-trace-recorder-key-v1!!";

/// What happened to one probe of the peer, as far as this side can tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Fate {
    /// Arrived before this side's next probe was sent.
    InTime,
    /// Arrived, but after this side's next probe was sent (lost for the loop).
    Late,
    /// Never arrived (as far as known).
    Lost,
    /// No report about it reached the recorder (uplink side of a long reporting gap).
    Unknown,
}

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

/// Send times of this side's probes and arrival times of the peer's, indexed by step.
/// Sans-IO: the shells feed it times; fates are computed from the two logs.
#[derive(Debug, Clone, Default)]
pub struct ArrivalLog {
    /// `sent[k]`: when this side sent its probe k.
    sent: Vec<Option<u64>>,
    /// `arrived[k]`: (first arrival time, peer's send timestamp) of the peer's probe k.
    arrived: Vec<Option<(u64, u64)>>,
    /// Largest step index accepted (bounds memory against bogus steps).
    max_steps: usize,
    /// Duplicate copies of a peer probe (kept out of the log).
    pub duplicates: u64,
    /// Peer probes whose step is beyond `max_steps`.
    pub out_of_range: u64,
}

impl ArrivalLog {
    /// A log for steps `0 .. max_steps`.
    pub fn new(max_steps: usize) -> Self {
        ArrivalLog {
            max_steps,
            ..Default::default()
        }
    }

    fn slot<T: Default + Clone>(v: &mut Vec<T>, k: usize) -> &mut T {
        if v.len() <= k {
            v.resize(k + 1, T::default());
        }
        &mut v[k]
    }

    /// Records that this side sent its probe `step` at `now_ns`.
    pub fn on_send(&mut self, step: u64, now_ns: u64) {
        if let Ok(k) = usize::try_from(step)
            && k < self.max_steps
        {
            *Self::slot(&mut self.sent, k) = Some(now_ns);
        }
    }

    /// Records the arrival of the peer's probe `step` (sent at `sent_ns` on its clock).
    pub fn on_arrival(&mut self, step: u64, sent_ns: u64, now_ns: u64) {
        let Some(k) = usize::try_from(step).ok().filter(|k| *k < self.max_steps) else {
            self.out_of_range += 1;
            return;
        };
        let s = Self::slot(&mut self.arrived, k);
        if s.is_some() {
            self.duplicates += 1;
        } else {
            *s = Some((now_ns, sent_ns));
        }
    }

    /// When this side sent probe `step`.
    pub fn sent_at(&self, step: u64) -> Option<u64> {
        self.sent.get(step as usize).copied().flatten()
    }

    /// The fate of the peer's probe `step`, judged at time `now_ns` (used when this side's
    /// probe `step + 1` has not been sent yet: it is about to be).
    pub fn fate(&self, step: u64, now_ns: u64) -> Fate {
        let deadline = self.sent_at(step + 1).unwrap_or(now_ns);
        match self.arrived.get(step as usize).copied().flatten() {
            Some((a, _)) if a < deadline => Fate::InTime,
            Some(_) => Fate::Late,
            None => Fate::Lost,
        }
    }

    /// One-way delay of the peer's probe `step` in us (meaningful with a shared clock).
    pub fn delay_us(&self, step: u64) -> Option<u64> {
        let (a, s) = self.arrived.get(step as usize).copied().flatten()?;
        Some(a.saturating_sub(s) / 1000)
    }

    /// The first peer step that arrived at all.
    pub fn first_arrival(&self) -> Option<u64> {
        self.arrived
            .iter()
            .position(Option::is_some)
            .map(|k| k as u64)
    }

    /// The report this side puts into its probe `next_step` (about the peer's steps
    /// `next_step - 1` and earlier, `bits` of them, plus up to `n_delays` recent delays).
    pub fn report(
        &self,
        next_step: u64,
        now_ns: u64,
        bits: usize,
        n_delays: usize,
    ) -> ArrivalReport {
        let bytes = bits / 8;
        let mut in_time = vec![0u8; bytes];
        let mut late = vec![0u8; bytes];
        let mut delays = Vec::new();
        for i in 0..bytes * 8 {
            let Some(step) = next_step.checked_sub(1 + i as u64) else {
                break;
            };
            match self.fate(step, now_ns) {
                Fate::InTime => in_time[i / 8] |= 1 << (i % 8),
                Fate::Late => late[i / 8] |= 1 << (i % 8),
                Fate::Lost | Fate::Unknown => {}
            }
            if delays.len() < n_delays
                && let Some(d) = self.delay_us(step)
            {
                delays.push((step, u32::try_from(d).unwrap_or(u32::MAX)));
            }
        }
        ArrivalReport {
            next: next_step,
            in_time,
            late,
            delays,
        }
    }
}

/// What the recorder learned from the echo's reports about its own probes.
#[derive(Debug, Clone, Default)]
pub struct PeerView {
    fates: Vec<Fate>,
    delays: Vec<Option<u64>>,
    newest_next: u64,
}

impl PeerView {
    /// A view of steps `0 .. steps`, all unknown.
    pub fn new(steps: usize) -> Self {
        PeerView {
            fates: vec![Fate::Unknown; steps],
            delays: vec![None; steps],
            newest_next: 0,
        }
    }

    /// Applies a report; reports older than one already applied are ignored (they know less).
    pub fn apply(&mut self, r: &ArrivalReport) {
        if r.next < self.newest_next || r.in_time.len() != r.late.len() {
            return;
        }
        self.newest_next = r.next;
        for i in 0..r.in_time.len() * 8 {
            let Some(step) = r.next.checked_sub(1 + i as u64) else {
                break;
            };
            let Some(f) = self.fates.get_mut(step as usize) else {
                continue;
            };
            let bit = |v: &[u8]| v[i / 8] & (1 << (i % 8)) != 0;
            *f = if bit(&r.in_time) {
                Fate::InTime
            } else if bit(&r.late) {
                Fate::Late
            } else {
                Fate::Lost
            };
        }
        for (step, d) in &r.delays {
            if let Some(slot) = self.delays.get_mut(*step as usize) {
                *slot = Some(u64::from(*d));
            }
        }
    }

    /// The fate of this side's probe `step` at the peer.
    pub fn fate(&self, step: u64) -> Fate {
        self.fates
            .get(step as usize)
            .copied()
            .unwrap_or(Fate::Unknown)
    }

    /// The delay the peer measured for probe `step`.
    pub fn delay_us(&self, step: u64) -> Option<u64> {
        self.delays.get(step as usize).copied().flatten()
    }
}

/// Sliding-window minimum of `arrival_k - k T`: the echo's estimate of when the recorder's
/// probe k arrives at the earliest, so delayed packets never shift its schedule late.
#[derive(Debug, Clone)]
pub struct PhaseLock {
    period_ns: u64,
    window: u64,
    /// Monotonic deque of (step, arrival - step * T), increasing offsets.
    q: VecDeque<(u64, i128)>,
}

impl PhaseLock {
    /// A lock over the last `window` steps.
    pub fn new(period: Duration, window: u64) -> Self {
        PhaseLock {
            period_ns: period.as_nanos() as u64,
            window: window.max(1),
            q: VecDeque::new(),
        }
    }

    /// Adds an arrival of the recorder's probe `step` at `arrival_ns`.
    pub fn on_arrival(&mut self, step: u64, arrival_ns: u64) {
        let off = i128::from(arrival_ns) - i128::from(step) * i128::from(self.period_ns);
        while self.q.back().is_some_and(|&(_, o)| o >= off) {
            self.q.pop_back();
        }
        self.q.push_back((step, off));
        while self
            .q
            .front()
            .is_some_and(|&(s, _)| s + self.window <= step)
        {
            self.q.pop_front();
        }
    }

    /// The period this lock assumes.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }

    /// When the echo should send its probe `step`, half a period after the recorder's
    /// probe `step` arrives at the earliest; `None` before any arrival.
    pub fn send_time_ns(&self, step: u64) -> Option<u64> {
        let &(_, off) = self.q.front()?;
        let t =
            off + i128::from(step) * i128::from(self.period_ns) + i128::from(self.period_ns / 2);
        u64::try_from(t.max(0)).ok()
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
        error: std::io::Error,
    },
    /// A setting outside its domain.
    #[error("invalid {field}: {reason}")]
    Param {
        /// The setting.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The echo never answered (or the recorder never reached it).
    #[error(
        "no probe from the peer {0} arrived: is `safeloop trace echo` running there, and the address right?"
    )]
    NoPeer(SocketAddr),
}

impl RecorderError {
    /// The process exit code this error calls for: 2 for a setting out of its domain, 1 when
    /// the network failed (a socket, a peer that never answered).
    pub fn exit_code(&self) -> u8 {
        match self {
            RecorderError::Param { .. } => 2,
            RecorderError::Socket { .. } | RecorderError::NoPeer(_) => 1,
        }
    }
}

/// Counts of one side's run.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SideStats {
    /// Probes this side sent (including the closing ones).
    pub sent: u64,
    /// Probes this side sent more than half a period after their due time (own stalls).
    pub sent_late: u64,
    /// Valid peer probes received.
    pub received: u64,
    /// Datagrams that did not decode (garbage, other key, other version).
    pub rejected: u64,
    /// Valid probes of another session.
    pub other_session: u64,
    /// Duplicate peer probes.
    pub duplicates: u64,
}

/// What `record` produced besides the trace.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecordSummary {
    /// Steps in the trace.
    pub steps: u64,
    /// Per link, in trace column order (`uplink`, `downlink`): arrived in time.
    pub in_time: [u64; 2],
    /// Per link: arrived late (lost for the loop, but caused by timing, not the channel).
    pub late: [u64; 2],
    /// Per link: never arrived.
    pub lost: [u64; 2],
    /// Per link: nothing known (recorder probes in a reporting gap longer than the reports).
    pub unknown: [u64; 2],
    /// The first step of the echo that arrived.
    pub echo_first_step: Option<u64>,
    /// The recorder's own counters.
    pub side: SideStats,
    /// Per step, per link (trace column order): what happened to the probe.
    pub fates: Vec<[Fate; 2]>,
}

fn sock_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> RecorderError {
    let what = what.into();
    move |error| RecorderError::Socket { what, error }
}

fn check(cfg: &RecorderConfig) -> Result<(), RecorderError> {
    if cfg.period.is_zero() || cfg.period > Duration::from_secs(10) {
        return Err(RecorderError::Param {
            field: "period",
            reason: format!("{:?} not in (0, 10 s]", cfg.period),
        });
    }
    if !cfg.report_bits.is_multiple_of(8) || cfg.report_bits > wire::packet::MAX_REPORT_BITS {
        return Err(RecorderError::Param {
            field: "report bits",
            reason: format!(
                "{} must be a multiple of 8 and at most {}",
                cfg.report_bits,
                wire::packet::MAX_REPORT_BITS
            ),
        });
    }
    if cfg.report_delays > wire::packet::MAX_REPORT_DELAYS {
        return Err(RecorderError::Param {
            field: "report delays",
            reason: format!("at most {}", wire::packet::MAX_REPORT_DELAYS),
        });
    }
    Ok(())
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

/// The state both threads of one side share.
struct Shared {
    log: ArrivalLog,
    view: PeerView,
    /// Created from the first probe's period: the echo follows the recorder's period.
    lock: Option<PhaseLock>,
    session: Option<u64>,
    stats: SideStats,
    fin_seen: bool,
    last_rx: Option<Instant>,
}

fn steps_of(cfg: &RecorderConfig) -> u64 {
    (cfg.duration.as_nanos() / cfg.period.as_nanos().max(1)) as u64
}

/// Receives peer probes until `stop`, logging them into `shared`.
fn receive_loop(
    sock: UdpSocket,
    key: Key,
    clock: Clock,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    adopt_session: bool,
    fallback_period: Duration,
) {
    let mut buf = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, _src)) = sock.recv_from(&mut buf) else {
            continue; // timeout (to check `stop`) or a transient error
        };
        let now = clock.now_ns();
        let decoded = wire::decode(&buf[..n], &key);
        let Ok(mut sh) = shared.lock() else { return };
        let p = match decoded {
            Ok(Packet {
                session,
                flags,
                body: Body::Probe(p),
            }) => {
                match sh.session {
                    Some(s) if s != session => {
                        sh.stats.other_session += 1;
                        continue;
                    }
                    None if adopt_session => sh.session = Some(session),
                    None => {
                        sh.stats.other_session += 1;
                        continue;
                    }
                    Some(_) => {}
                }
                if flags & FLAG_FIN != 0 {
                    sh.fin_seen = true;
                }
                p
            }
            _ => {
                sh.stats.rejected += 1;
                continue;
            }
        };
        sh.stats.received += 1;
        sh.last_rx = Some(Instant::now());
        sh.log.on_arrival(p.step, p.sent_ns, now);
        let period = match p.period_us {
            0 => fallback_period,
            us => Duration::from_micros(u64::from(us)),
        };
        sh.lock
            .get_or_insert_with(|| {
                let window = Duration::from_secs(1).as_nanos() / period.as_nanos().max(1);
                PhaseLock::new(period, window as u64)
            })
            .on_arrival(p.step, now);
        sh.view.apply(&p.report);
    }
}

/// One running side: its socket, the shared state and the receiver thread.
struct SideRt {
    sock: UdpSocket,
    shared: Arc<Mutex<Shared>>,
    rx_stop: Arc<AtomicBool>,
    rx: std::thread::JoinHandle<()>,
    clock: Clock,
}

impl SideRt {
    fn stop(self) -> Arc<Mutex<Shared>> {
        self.rx_stop.store(true, Ordering::Relaxed);
        let _ = self.rx.join();
        self.shared
    }
}

fn start_side(
    cfg: &RecorderConfig,
    clock: Clock,
    session: Option<u64>,
    max_steps: usize,
) -> Result<SideRt, RecorderError> {
    check(cfg)?;
    let sock = UdpSocket::bind(cfg.bind).map_err(sock_err(format!("bind {}", cfg.bind)))?;
    let rx = sock.try_clone().map_err(sock_err("clone socket"))?;
    rx.set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(sock_err("set read timeout"))?;
    let shared = Arc::new(Mutex::new(Shared {
        log: ArrivalLog::new(max_steps),
        view: PeerView::new(max_steps),
        lock: None,
        session,
        stats: SideStats::default(),
        fin_seen: false,
        last_rx: None,
    }));
    let stop = Arc::new(AtomicBool::new(false));
    let (k, sh, st) = (cfg.key.clone(), shared.clone(), stop.clone());
    let adopt = session.is_none();
    let period = cfg.period;
    let handle = std::thread::Builder::new()
        .name("trace-rx".into())
        .spawn(move || receive_loop(rx, k, clock, sh, st, adopt, period))
        .map_err(sock_err("spawn receiver thread"))?;
    Ok(SideRt {
        sock,
        shared,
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
    let (sock, clock, shared) = (&rt.sock, &rt.clock, &*rt.shared);
    let Ok(mut sh) = shared.lock() else { return };
    let now = clock.now_ns();
    let report = sh.log.report(step, now, cfg.report_bits, cfg.report_delays);
    let mut p = Packet::new(
        session,
        Body::Probe(Probe {
            step,
            sent_ns: now,
            period_us: u32::try_from(period.as_micros()).unwrap_or(u32::MAX),
            report,
        }),
    );
    p.flags = flags;
    sh.log.on_send(step, now);
    if Instant::now() > due + period / 2 {
        sh.stats.sent_late += 1;
    }
    drop(sh);
    if let Ok(bytes) = wire::try_encode(&p, &cfg.key)
        && sock.send_to(&bytes, cfg.peer).is_ok()
        && let Ok(mut sh) = shared.lock()
    {
        sh.stats.sent += 1;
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
    let steps = steps_of(cfg);
    if steps == 0 {
        return Err(RecorderError::Param {
            field: "duration",
            reason: "shorter than one period".into(),
        });
    }
    // Closing probes: enough for the echo to report the last recorded step through a
    // long downlink blackout, bounded so a dead peer does not hold the recorder.
    let tail = (Duration::from_secs(1).as_nanos() / cfg.period.as_nanos()).max(64) as u64;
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
                .shared
                .lock()
                .map(|s| s.view.newest_next > steps)
                .unwrap_or(true)
        {
            break;
        }
    }
    // A last period for the reply to the final probe.
    std::thread::sleep(cfg.period * 2);
    let shared = rt.stop();
    let sh = shared.lock().map_err(|_| RecorderError::Param {
        field: "state",
        reason: "receiver thread panicked".into(),
    })?;
    if sh.stats.received == 0 {
        return Err(RecorderError::NoPeer(cfg.peer));
    }
    let recorded = steps.min(k);
    let now = clock.now_ns();
    // Column 0 = uplink, 1 = downlink; "mine" = the recorder's probes (seen by the echo).
    let (mine, theirs) = if cfg.recorder_is_controller {
        (0, 1)
    } else {
        (1, 0)
    };
    let mut summary = RecordSummary {
        steps: recorded,
        in_time: [0; 2],
        late: [0; 2],
        lost: [0; 2],
        unknown: [0; 2],
        echo_first_step: sh.log.first_arrival(),
        side: SideStats {
            duplicates: sh.log.duplicates,
            ..sh.stats.clone()
        },
        fates: Vec::with_capacity(recorded as usize),
    };
    let mut rows = Vec::with_capacity(recorded as usize);
    for step in 0..recorded {
        let mut fates = [Fate::Unknown; 2];
        let mut delays = [None; 2];
        fates[mine] = sh.view.fate(step);
        fates[theirs] = sh.log.fate(step, now);
        if cfg.same_clock {
            delays[mine] = sh.view.delay_us(step);
            delays[theirs] = sh.log.delay_us(step);
        }
        summary.fates.push(fates);
        for (l, f) in fates.iter().enumerate() {
            match f {
                Fate::InTime => summary.in_time[l] += 1,
                Fate::Late => summary.late[l] += 1,
                Fate::Lost => summary.lost[l] += 1,
                Fate::Unknown => summary.unknown[l] += 1,
            }
        }
        rows.push(TraceRow {
            step,
            arrivals: fates.iter().map(|f| *f == Fate::InTime).collect(),
            delays_us: if cfg.same_clock {
                delays.to_vec()
            } else {
                Vec::new()
            },
        });
    }
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown host".into());
    let mut trace = TraceFile::new(
        cfg.period.as_secs_f64(),
        vec!["uplink".into(), "downlink".into()],
        format!(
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
        ),
    );
    trace.has_delays = cfg.same_clock;
    trace.comments = vec![
        format!(
            "arrival = probe t arrived before the receiver sent probe t+1 (thesis A.3); delays {}",
            if cfg.same_clock {
                "in us on a clock both sides share (same machine)"
            } else {
                "not recorded: the two clocks are not known to agree"
            }
        ),
        format!(
            "late (arrived after the deadline, counted as lost) uplink {} downlink {}; never arrived uplink {} downlink {}; unreported uplink {} downlink {}",
            summary.late[0],
            summary.late[1],
            summary.lost[0],
            summary.lost[1],
            summary.unknown[0],
            summary.unknown[1]
        ),
        format!(
            "recorder sent {} probes, {} of them over T/2 late (own stalls); first echo probe step {}",
            summary.side.sent,
            summary.side.sent_late,
            summary
                .echo_first_step
                .map_or("none".to_string(), |s| s.to_string())
        ),
    ];
    trace.rows = rows;
    Ok((trace, summary))
}

/// What the echo side did.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct EchoSummary {
    /// Counters.
    pub side: SideStats,
    /// Its probes were steps `first_step ..= last_step`.
    pub first_step: Option<u64>,
    /// See `first_step`.
    pub last_step: Option<u64>,
}

/// Runs the echo side: locks onto the first recorder it hears, answers every step until
/// the recorder closes (then goes quiet for 0.5 s), `cfg.duration` passes or `stop` is set.
pub fn echo(cfg: &RecorderConfig, stop: Arc<AtomicBool>) -> Result<EchoSummary, RecorderError> {
    let clock = Clock::new();
    // Enough room for a long recording at 1 kHz; steps beyond it are counted, not stored.
    let max_steps = (steps_of(cfg) as usize)
        .saturating_add(1 << 16)
        .min(1 << 26);
    let rt = start_side(cfg, clock, None, max_steps)?;
    let end = Instant::now() + cfg.duration;
    let mut summary = EchoSummary::default();
    let mut next: Option<u64> = None;
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        let (plan, session, done) = {
            let Ok(sh) = rt.shared.lock() else { break };
            let silent = |d| sh.last_rx.is_some_and(|t| t.elapsed() > d);
            // After the recorder's closing probes a short silence ends the session; a
            // recorder that died without closing is given up on after 10 s.
            let quiet = (sh.fin_seen && silent(Duration::from_millis(500)))
                || silent(Duration::from_secs(10));
            let first = sh.log.first_arrival();
            let step = next.or(first);
            let plan = step.and_then(|s| {
                let lock = sh.lock.as_ref()?;
                Some((s, lock.send_time_ns(s)?, lock.period()))
            });
            (plan, sh.session, quiet)
        };
        if done {
            break;
        }
        let (Some((step, t_ns, period)), Some(session)) = (plan, session) else {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        };
        let due = rt.clock.instant_of(t_ns);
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
    let shared = rt.stop();
    if let Ok(sh) = shared.lock() {
        summary.side = SideStats {
            duplicates: sh.log.duplicates,
            ..sh.stats.clone()
        };
    }
    Ok(summary)
}

/// A flag that SIGINT (Ctrl-C) sets, for [`record`] and [`echo`] run from a command line:
/// the recorder then stops early and still returns what it recorded.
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
            if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
                s.store(true, Ordering::Relaxed);
            }
        });
    // Without the handler Ctrl-C still ends the process, only less gracefully.
    drop(spawned);
    stop
}

/// `YYYY-MM-DD HH:MM:SS UTC` of a Unix-epoch ns timestamp (civil-from-days, no time crate).
pub fn chrono_like_utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's days-to-civil algorithm.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}
