//! The controller's receive-thread filter and its queue: a datagram is authenticated and
//! screened before it takes a slot on the way to the control thread, so a flood of junk, or of
//! replayed genuine packets of older sessions or already queued steps (no key needed), takes
//! no slot from the downlinks that matter.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use wire::{Body, DecodeError, Key, Limits, Packet, Reject, RejectCounters, decode};

/// Sessions whose last step the screen remembers; older sessions than the newest are refused
/// anyway (while it talks), so this only matters after the newest one went silent.
const SESSIONS: usize = 16;

/// Hellos of one session and epoch closer than this are replays: the actuator sends one
/// every 100 ms at most.
const HELLO_GAP_NS: u64 = 20_000_000;

/// The newest session must be silent this long before an older one is taken again: session ids
/// are start times, so an older one is a replay, unless the actuator restarted with its clock
/// stepped back (then the newest falls silent).
const NEWEST_SILENT_NS: u64 = 1_000_000_000;

/// What the screen remembers of one session.
#[derive(Debug, Clone, Copy)]
struct Seen {
    session: u64,
    /// The newest downlink step passed on.
    last_step: Option<u64>,
    /// The newest epoch step a hello of this session carried (protocol v2: a hello's step).
    epoch: Option<u64>,
    /// When the last hello of that epoch was passed on.
    hello_at: u64,
}

/// The receive thread's filter: well-formed, authentic, a controller's kind, within the
/// design's limits, and new: a downlink at or before the newest step passed on for its
/// session is a `duplicate`, a hello of an older epoch than one passed on (or repeated within
/// 20 ms) too. Everything it refuses is counted here, by reason.
pub struct Screen {
    key: Key,
    limits: Limits,
    counters: RejectCounters,
    seen: VecDeque<Seen>,
    /// The newest session id an authentic packet carried and when it last did.
    newest: Option<(u64, u64)>,
}

impl Screen {
    /// A screen for the loop key `key` and the design's `limits`.
    pub fn new(key: Key, limits: Limits) -> Self {
        Screen {
            key,
            limits,
            counters: RejectCounters::default(),
            seen: VecDeque::with_capacity(SESSIONS),
            newest: None,
        }
    }

    /// The refusals so far (the node counts what it refuses after the screen).
    pub fn counters(&self) -> RejectCounters {
        self.counters
    }

    fn entry(&mut self, session: u64) -> &mut Seen {
        if let Some(i) = self.seen.iter().position(|s| s.session == session) {
            if let Some(s) = self.seen.remove(i) {
                self.seen.push_back(s);
            }
        } else {
            if self.seen.len() >= SESSIONS {
                self.seen.pop_front();
            }
            self.seen.push_back(Seen {
                session,
                last_step: None,
                epoch: None,
                hello_at: 0,
            });
        }
        let last = self.seen.len() - 1;
        &mut self.seen[last]
    }

    /// Screens one datagram that arrived at monotonic time `now_ns`.
    pub fn screen(&mut self, now_ns: u64, datagram: &[u8]) -> Result<Packet, Reject> {
        let r = self.check(now_ns, datagram);
        if let Err(e) = &r {
            self.counters.count_rejection(e);
        }
        r
    }

    /// Refuses (`other_session`) an authentic packet of a session older than the newest one
    /// passed on, unless the newest has been silent for more than 1 s: replays of old sessions
    /// then never take a queue slot, however many sessions were recorded. A silent newest
    /// session lets the mark move back, so a restarted actuator whose clock stepped back is
    /// not locked out.
    fn check_newest(&self, now_ns: u64, session: u64) -> Result<(), Reject> {
        match self.newest {
            Some((newest, at))
                if session < newest && now_ns.saturating_sub(at) <= NEWEST_SILENT_NS =>
            {
                Err(Reject::OtherSession {
                    expected: newest,
                    found: session,
                })
            }
            _ => Ok(()),
        }
    }

    fn check(&mut self, now_ns: u64, datagram: &[u8]) -> Result<Packet, Reject> {
        let p = decode(datagram, &self.key).map_err(|e| match e {
            DecodeError::BadTag => Reject::BadTag,
            other => Reject::Malformed(other),
        })?;
        if !matches!(p.body, Body::Downlink(_) | Body::Hello(_)) {
            return Err(Reject::WrongKind);
        }
        self.limits.check(&p.body).map_err(Reject::Invalid)?;
        self.check_newest(now_ns, p.session)?;
        let seen = self.entry(p.session);
        match &p.body {
            Body::Downlink(d) => {
                if let Some(last) = seen.last_step
                    && d.step <= last
                {
                    return Err(Reject::Duplicate { step: d.step, last });
                }
                seen.last_step = Some(d.step);
            }
            Body::Hello(h) => {
                let repeat = now_ns.saturating_sub(seen.hello_at) < HELLO_GAP_NS;
                match seen.epoch {
                    Some(e) if h.step < e || (h.step == e && repeat) => {
                        return Err(Reject::Duplicate {
                            step: h.step,
                            last: e,
                        });
                    }
                    _ => {}
                }
                seen.epoch = Some(h.step);
                seen.hello_at = now_ns;
            }
            Body::Uplink(_) | Body::Probe(_) => return Err(Reject::WrongKind),
        }
        // Passed: its session is the newest (or the newest one went silent).
        self.newest = Some((p.session, now_ns));
        Ok(p)
    }
}

/// The bounded queue from the receive thread to the control thread; when it is full the
/// oldest entry goes (counted as `overflow`): the newest downlink is the one worth having.
pub struct Queue<T> {
    items: Mutex<VecDeque<T>>,
    ready: Condvar,
    capacity: usize,
    overflow: AtomicU64,
}

impl<T> Queue<T> {
    /// An empty queue of `capacity` entries.
    pub fn new(capacity: usize) -> Self {
        Queue {
            items: Mutex::new(VecDeque::with_capacity(capacity)),
            ready: Condvar::new(),
            capacity: capacity.max(1),
            overflow: AtomicU64::new(0),
        }
    }

    /// Appends `item`, dropping the oldest entry when full.
    pub fn push(&self, item: T) {
        if let Ok(mut q) = self.items.lock() {
            if q.len() >= self.capacity {
                q.pop_front();
                self.overflow.fetch_add(1, Ordering::Relaxed);
            }
            q.push_back(item);
        }
        self.ready.notify_one();
    }

    /// The oldest entry, waiting at most `timeout` for one.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        let deadline = Instant::now() + timeout;
        let mut q = self.items.lock().ok()?;
        loop {
            if let Some(item) = q.pop_front() {
                return Some(item);
            }
            let left = deadline.checked_duration_since(Instant::now())?;
            if left.is_zero() {
                return None;
            }
            q = self.ready.wait_timeout(q, left).ok()?.0;
        }
    }

    /// Entries dropped because the queue was full.
    pub fn overflow(&self) -> u64 {
        self.overflow.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::{Downlink, Hello, encode};

    fn down(session: u64, step: u64) -> Packet {
        Packet::new(
            session,
            Body::Downlink(Downlink {
                step,
                x: vec![0.0],
                u: vec![0.0],
                s: vec![],
            }),
        )
    }

    fn hello(session: u64, epoch: u64) -> Packet {
        Packet::new(
            session,
            Body::Hello(Hello {
                step: epoch,
                period_ns: 5_000_000,
                design: [0; 32],
            }),
        )
    }

    #[test]
    fn replays_junk_and_stale_hellos_are_refused_by_reason_and_new_packets_pass() {
        let key = Key::from_bytes([7; 32]).for_loop(1);
        let mut s = Screen::new(key.clone(), Limits::default());
        assert!(s.screen(0, &encode(&down(1, 5), &key)).is_ok());
        assert!(matches!(
            s.screen(1, &encode(&down(1, 5), &key)),
            Err(Reject::Duplicate { step: 5, last: 5 })
        ));
        assert!(matches!(
            s.screen(1, &encode(&down(1, 3), &key)),
            Err(Reject::Duplicate { .. })
        ));
        assert!(s.screen(2, &encode(&down(1, 6), &key)).is_ok());
        let other = Key::from_bytes([8; 32]).for_loop(1);
        assert_eq!(
            s.screen(3, &encode(&down(1, 9), &other)),
            Err(Reject::BadTag)
        );
        assert!(matches!(s.screen(3, b"junk"), Err(Reject::Malformed(_))));
        // Hellos: one per 20 ms and epoch; an older epoch is stale, a newer one passes at once.
        assert!(s.screen(10, &encode(&hello(1, 100), &key)).is_ok());
        assert!(s.screen(11, &encode(&hello(1, 100), &key)).is_err());
        assert!(s.screen(11, &encode(&hello(1, 99), &key)).is_err());
        assert!(s.screen(12, &encode(&hello(1, 200), &key)).is_ok());
        assert!(
            s.screen(12 + HELLO_GAP_NS, &encode(&hello(1, 200), &key))
                .is_ok()
        );
        // Another (newer) session has its own steps.
        assert!(s.screen(13, &encode(&down(2, 1), &key)).is_ok());
        let c = s.counters();
        assert_eq!((c.duplicate, c.bad_tag, c.malformed), (4, 1, 1), "{c:?}");
    }

    #[test]
    fn an_older_session_is_refused_until_the_newest_has_been_silent_for_a_second() {
        let key = Key::from_bytes([7; 32]).for_loop(1);
        let mut s = Screen::new(key.clone(), Limits::default());
        let ms = 1_000_000;
        assert!(s.screen(0, &encode(&hello(5, 0), &key)).is_ok());
        assert!(s.screen(ms, &encode(&down(5, 1), &key)).is_ok());
        // Replays of older sessions (a hello, a downlink) take no slot while session 5 talks,
        // however many old sessions there are (more than the screen's per-session memory).
        for old in 0..(SESSIONS as u64 + 4) {
            let t = 2 * ms + old;
            assert_eq!(
                s.screen(t, &encode(&hello(old % 5, 0), &key)),
                Err(Reject::OtherSession {
                    expected: 5,
                    found: old % 5
                })
            );
        }
        assert!(s.screen(600 * ms, &encode(&down(5, 2), &key)).is_ok());
        assert!(s.screen(1500 * ms, &encode(&down(4, 1), &key)).is_err());
        // A newer session passes at once and becomes the mark.
        assert!(s.screen(1501 * ms, &encode(&hello(9, 0), &key)).is_ok());
        assert!(s.screen(1502 * ms, &encode(&down(5, 3), &key)).is_err());
        // Session 9 silent for more than 1 s: an older session (an actuator restarted with its
        // clock stepped back) is taken, and from then on the mark is that session; a newer
        // one still passes.
        assert!(s.screen(2400 * ms, &encode(&down(3, 1), &key)).is_err());
        assert!(s.screen(2502 * ms, &encode(&hello(3, 0), &key)).is_ok());
        assert!(s.screen(2503 * ms, &encode(&down(3, 1), &key)).is_ok());
        assert!(s.screen(2504 * ms, &encode(&down(4, 9), &key)).is_ok());
        assert!(s.screen(2505 * ms, &encode(&down(3, 2), &key)).is_err());
        let c = s.counters();
        assert_eq!(c.other_session, SESSIONS as u64 + 4 + 4, "{c:?}");
    }

    #[test]
    fn a_full_queue_drops_its_oldest_entry_and_counts_it() {
        let q = Queue::new(2);
        for i in 0..5 {
            q.push(i);
        }
        assert_eq!(q.overflow(), 3);
        assert_eq!(q.pop_timeout(Duration::ZERO), Some(3));
        assert_eq!(q.pop_timeout(Duration::ZERO), Some(4));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), None);
    }
}
