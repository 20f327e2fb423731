//! One side of a recording as a state machine: the shell feeds it datagrams and times and
//! asks it what to send; at the end it yields the trace rows.

use std::time::Duration;

use wire::{Body, FLAG_FIN, Key, Packet, Probe};

use super::{ArrivalLog, Fate, PeerView, PhaseLock, RecordSummary, SideStats};
use crate::trace::{TraceFile, TraceRow};

/// One side's state, fed by the shell with datagrams and times: what arrived, what the peer
/// reported, the phase lock and the counters.
#[derive(Debug, Clone)]
pub struct Side {
    log: ArrivalLog,
    view: PeerView,
    /// Created from the first probe's period: the echo follows the recorder's period.
    lock: Option<PhaseLock>,
    session: Option<u64>,
    adopt_session: bool,
    fallback_period: Duration,
    stats: SideStats,
    fin_seen: bool,
    last_rx_ns: Option<u64>,
}

/// What the echo does next (see [`Side::echo_plan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EchoPlan {
    /// The session is over: the recorder closed and went quiet, or died.
    Done,
    /// Nothing to send yet (no recorder heard, or no phase yet).
    Wait,
    /// Send probe `step` of `session` at `at_ns`; the recorder's period is `period`.
    Send {
        /// The step.
        step: u64,
        /// When (the shell's clock, Unix-epoch ns).
        at_ns: u64,
        /// The period the phase lock follows.
        period: Duration,
        /// The recorder's session.
        session: u64,
    },
}

impl Side {
    /// A side logging steps `0 .. max_steps`. `session`: the recorder's own; `None` for the
    /// echo, which adopts the session of the first recorder it hears. `fallback_period`:
    /// the period assumed for probes that do not carry one.
    pub fn new(max_steps: usize, session: Option<u64>, fallback_period: Duration) -> Self {
        Side {
            log: ArrivalLog::new(max_steps),
            view: PeerView::new(max_steps),
            lock: None,
            session,
            adopt_session: session.is_none(),
            fallback_period,
            stats: SideStats::default(),
            fin_seen: false,
            last_rx_ns: None,
        }
    }

    /// What a datagram that arrived at `now_ns` means: a peer probe of this session is
    /// logged (arrival, the peer's report, the phase), anything else is counted.
    pub fn on_datagram(&mut self, bytes: &[u8], key: &Key, now_ns: u64) {
        let p = match wire::decode(bytes, key) {
            Ok(Packet {
                session,
                flags,
                body: Body::Probe(p),
            }) => {
                match self.session {
                    Some(s) if s != session => {
                        self.stats.other_session += 1;
                        return;
                    }
                    None if self.adopt_session => self.session = Some(session),
                    None => {
                        self.stats.other_session += 1;
                        return;
                    }
                    Some(_) => {}
                }
                if flags & FLAG_FIN != 0 {
                    self.fin_seen = true;
                }
                p
            }
            _ => {
                self.stats.rejected += 1;
                return;
            }
        };
        self.stats.received += 1;
        self.last_rx_ns = Some(now_ns);
        self.log.on_arrival(p.step, p.sent_ns, now_ns);
        let period = match p.period_us {
            0 => self.fallback_period,
            us => Duration::from_micros(u64::from(us)),
        };
        self.lock
            .get_or_insert_with(|| {
                let window = Duration::from_secs(1).as_nanos() / period.as_nanos().max(1);
                PhaseLock::new(period, window as u64)
            })
            .on_arrival(p.step, now_ns);
        self.view.apply(&p.report);
    }

    /// This side's probe `step` of `session`, sent now (`now_ns`), with the current report
    /// over `report_bits` steps and up to `report_delays` delays; `late` says it leaves over
    /// half a period after its due time (counted as an own stall).
    #[allow(clippy::too_many_arguments)]
    pub fn probe(
        &mut self,
        session: u64,
        step: u64,
        flags: u16,
        period: Duration,
        now_ns: u64,
        (report_bits, report_delays): (usize, usize),
        late: bool,
    ) -> Packet {
        let report = self.log.report(step, now_ns, report_bits, report_delays);
        let mut p = Packet::new(
            session,
            Body::Probe(Probe {
                step,
                sent_ns: now_ns,
                period_us: u32::try_from(period.as_micros()).unwrap_or(u32::MAX),
                report,
            }),
        );
        p.flags = flags;
        self.log.on_send(step, now_ns);
        if late {
            self.stats.sent_late += 1;
        }
        p
    }

    /// Counts a probe that left the socket.
    pub fn on_sent(&mut self) {
        self.stats.sent += 1;
    }

    /// Whether the echo has reported on every probe before `steps` (the recorder may stop
    /// its closing probes).
    pub fn reported_beyond(&self, steps: u64) -> bool {
        self.view.newest_next > steps
    }

    /// Valid peer probes received so far.
    pub fn received(&self) -> u64 {
        self.stats.received
    }

    /// The counters, with the duplicates the log kept out.
    pub fn side_stats(&self) -> SideStats {
        SideStats {
            duplicates: self.log.duplicates,
            ..self.stats.clone()
        }
    }

    /// The echo's next move at `now_ns`, `next` being the step after its last probe. After
    /// the recorder's closing probes a short silence (0.5 s) ends the session; a recorder
    /// that died without closing is given up on after 10 s.
    pub fn echo_plan(&self, next: Option<u64>, now_ns: u64) -> EchoPlan {
        let silent = |d: Duration| {
            self.last_rx_ns
                .is_some_and(|t| u128::from(now_ns.saturating_sub(t)) > d.as_nanos())
        };
        if (self.fin_seen && silent(Duration::from_millis(500))) || silent(Duration::from_secs(10))
        {
            return EchoPlan::Done;
        }
        let Some(step) = next.or(self.log.first_arrival()) else {
            return EchoPlan::Wait;
        };
        let (Some(lock), Some(session)) = (&self.lock, self.session) else {
            return EchoPlan::Wait;
        };
        match lock.send_time_ns(step) {
            Some(at_ns) => EchoPlan::Send {
                step,
                at_ns,
                period: lock.period(),
                session,
            },
            None => EchoPlan::Wait,
        }
    }

    /// The recorder's result over its first `recorded` steps at `now_ns`: one trace row per
    /// step (column 0 = uplink, 1 = downlink; the recorder's probes are the uplink when
    /// `recorder_is_controller`) and the counts. Delays only with `same_clock`.
    pub fn recording(
        &self,
        recorded: u64,
        now_ns: u64,
        same_clock: bool,
        recorder_is_controller: bool,
    ) -> (Vec<TraceRow>, RecordSummary) {
        // "mine" = the recorder's probes (seen by the echo).
        let (mine, theirs) = if recorder_is_controller {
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
            echo_first_step: self.log.first_arrival(),
            side: self.side_stats(),
            fates: Vec::with_capacity(recorded as usize),
        };
        let mut rows = Vec::with_capacity(recorded as usize);
        for step in 0..recorded {
            let mut fates = [Fate::Unknown; 2];
            let mut delays = [None; 2];
            fates[mine] = self.view.fate(step);
            fates[theirs] = self.log.fate(step, now_ns);
            if same_clock {
                delays[mine] = self.view.delay_us(step);
                delays[theirs] = self.log.delay_us(step);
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
                delays_us: if same_clock {
                    delays.to_vec()
                } else {
                    Vec::new()
                },
            });
        }
        (rows, summary)
    }
}

/// The trace file of a recording: `rows` at `period` under the `provenance` line, with the
/// comments that explain the arrival rule and the counts of `summary`.
pub fn trace_file(
    period: Duration,
    provenance: String,
    same_clock: bool,
    rows: Vec<TraceRow>,
    summary: &RecordSummary,
) -> TraceFile {
    let mut trace = TraceFile::new(
        period.as_secs_f64(),
        vec!["uplink".into(), "downlink".into()],
        provenance,
    );
    trace.has_delays = same_clock;
    trace.comments = vec![
        format!(
            "arrival = probe t arrived before the receiver sent probe t+1 (thesis A.3); delays {}",
            if same_clock {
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
    trace
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::ArrivalReport;

    const KEY: [u8; 32] = [7; 32];

    fn probe_bytes(session: u64, step: u64, flags: u16, report: ArrivalReport) -> Vec<u8> {
        let mut p = Packet::new(
            session,
            Body::Probe(Probe {
                step,
                sent_ns: 1_000 * step,
                period_us: 1_000,
                report,
            }),
        );
        p.flags = flags;
        wire::try_encode(&p, &Key::from_bytes(KEY)).unwrap()
    }

    fn empty_report(next: u64) -> ArrivalReport {
        ArrivalReport {
            next,
            in_time: vec![0; 2],
            late: vec![0; 2],
            delays: Vec::new(),
        }
    }

    #[test]
    fn the_echo_adopts_the_first_session_and_counts_the_others() {
        let key = Key::from_bytes(KEY);
        let mut echo = Side::new(100, None, Duration::from_millis(1));
        assert_eq!(echo.echo_plan(None, 0), EchoPlan::Wait);
        echo.on_datagram(&probe_bytes(9, 0, 0, empty_report(0)), &key, 500);
        echo.on_datagram(&probe_bytes(8, 1, 0, empty_report(0)), &key, 1_500);
        echo.on_datagram(b"junk", &key, 1_600);
        let s = echo.side_stats();
        assert_eq!((s.received, s.other_session, s.rejected), (1, 1, 1));
        // Half a period after the recorder's probe 0 arrived (at 500 ns, period 1 ms).
        assert_eq!(
            echo.echo_plan(None, 1_000),
            EchoPlan::Send {
                step: 0,
                at_ns: 500_500,
                period: Duration::from_millis(1),
                session: 9,
            }
        );
        // Closed by the recorder, then quiet for over 0.5 s: done.
        echo.on_datagram(&probe_bytes(9, 1, FLAG_FIN, empty_report(0)), &key, 2_000);
        assert!(matches!(
            echo.echo_plan(Some(1), 2_000 + 400_000_000),
            EchoPlan::Send { step: 1, .. }
        ));
        assert_eq!(echo.echo_plan(Some(1), 2_000 + 600_000_000), EchoPlan::Done);
    }

    #[test]
    fn the_recording_joins_both_links_into_trace_rows() {
        let key = Key::from_bytes(KEY);
        let mut rec = Side::new(100, Some(9), Duration::from_millis(1));
        for k in 0..4u64 {
            let p = rec.probe(
                9,
                k,
                0,
                Duration::from_millis(1),
                1_000 * k,
                (16, 4),
                k == 3,
            );
            assert_eq!(p.session, 9);
            rec.on_sent();
        }
        // The echo's probes 0 and 2 arrive in time; its report says our 0 and 1 arrived.
        let mut report = empty_report(2);
        report.in_time[0] = 0b11;
        rec.on_datagram(&probe_bytes(9, 0, 0, report.clone()), &key, 500);
        // A report as new as the last one replaces it: the echo repeats what it knows.
        rec.on_datagram(&probe_bytes(9, 2, 0, report), &key, 2_500);
        assert!(rec.reported_beyond(1) && !rec.reported_beyond(2));
        let (rows, sum) = rec.recording(3, 4_000, false, true);
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0].arrivals, vec![true, true]);
        assert_eq!(rows[1].arrivals, vec![true, false]);
        assert_eq!(sum.fates[2], [Fate::Unknown, Fate::InTime]);
        assert_eq!(sum.in_time, [2, 2]);
        assert_eq!(sum.lost, [0, 1]);
        assert_eq!(sum.unknown, [1, 0]);
        assert_eq!((sum.side.sent, sum.side.sent_late), (4, 1));
        assert!(rows.iter().all(|r| r.delays_us.is_empty()));
        // The recorder as the plant: its probes are the downlink column.
        let (rows, _) = rec.recording(3, 4_000, false, false);
        assert_eq!(rows[1].arrivals, vec![false, true]);
    }
}
