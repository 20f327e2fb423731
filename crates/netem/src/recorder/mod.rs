//! The pure state of the two-host trace recorder behind `safeloop trace record` / `safeloop
//! trace echo` (thesis A.3); the daemon crate's `recorder` module runs it on sockets and threads: both sides send a time-stamped probe every period and log the arrival
//! process of the other side's probes.
//!
//! Timing. The recorder is the clock: it sends its probe k at `t0 + k T` (absolute
//! deadlines, kept by the shell). The echo locks onto the recorder's schedule (a sliding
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
use std::time::Duration;

use serde::{Deserialize, Serialize};
use wire::ArrivalReport;

mod side;

pub use side::{EchoPlan, Side, trace_file};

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

/// A setting outside its domain.
#[derive(Debug, thiserror::Error)]
#[error("invalid {field}: {reason}")]
pub struct ParamError {
    /// The setting.
    pub field: &'static str,
    /// Why.
    pub reason: String,
}

/// Checks the settings both sides share: the period and the report's size.
pub fn check(period: Duration, report_bits: usize, report_delays: usize) -> Result<(), ParamError> {
    if period.is_zero() || period > Duration::from_secs(10) {
        return Err(ParamError {
            field: "period",
            reason: format!("{period:?} not in (0, 10 s]"),
        });
    }
    if !report_bits.is_multiple_of(8) || report_bits > wire::packet::MAX_REPORT_BITS {
        return Err(ParamError {
            field: "report bits",
            reason: format!(
                "{report_bits} must be a multiple of 8 and at most {}",
                wire::packet::MAX_REPORT_BITS
            ),
        });
    }
    if report_delays > wire::packet::MAX_REPORT_DELAYS {
        return Err(ParamError {
            field: "report delays",
            reason: format!("at most {}", wire::packet::MAX_REPORT_DELAYS),
        });
    }
    Ok(())
}

/// Steps of a recording of `duration` at `period`.
pub fn steps_of(period: Duration, duration: Duration) -> u64 {
    (duration.as_nanos() / period.as_nanos().max(1)) as u64
}

/// Closing probes after the recorded steps: enough for the echo to report the last recorded
/// step through a long downlink blackout, bounded so a dead peer does not hold the recorder.
pub fn closing_probes(period: Duration) -> u64 {
    (Duration::from_secs(1).as_nanos() / period.as_nanos().max(1)).max(64) as u64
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_bitmaps_carry_fates() {
        let mut log = ArrivalLog::new(100);
        for k in 0..10u64 {
            log.on_send(k, 1000 * k);
        }
        // peer step 2 in time, 3 late (after our send of 4 at t = 4000), 4 lost
        log.on_arrival(2, 0, 2500);
        log.on_arrival(3, 0, 4500);
        log.on_arrival(2, 0, 2600);
        assert_eq!(log.duplicates, 1);
        let r = log.report(5, 5000, 16, 4);
        let mut v = PeerView::new(10);
        v.apply(&r);
        assert_eq!(v.fate(2), Fate::InTime);
        assert_eq!(v.fate(3), Fate::Late);
        assert_eq!(v.fate(4), Fate::Lost);
        assert_eq!(v.fate(7), Fate::Unknown);
        // an older report does not overwrite a newer one
        let old = log.report(3, 3000, 16, 4);
        v.apply(&old);
        assert_eq!(v.fate(2), Fate::InTime);
    }

    #[test]
    fn utc_dates() {
        assert_eq!(chrono_like_utc(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(
            chrono_like_utc(1_765_539_000 * 1_000_000_000),
            "2025-12-12 11:30:00 UTC"
        );
    }

    #[test]
    fn settings_outside_their_domain_are_named() {
        let ms = Duration::from_millis(5);
        assert!(check(ms, 1024, 8).is_ok());
        assert_eq!(check(Duration::ZERO, 1024, 8).unwrap_err().field, "period");
        assert_eq!(check(ms, 1001, 8).unwrap_err().field, "report bits");
        assert_eq!(check(ms, 1024, 10_000).unwrap_err().field, "report delays");
    }
}
