//! One agent's link as the multi-agent controller sees it, sans-IO: the receive rules of
//! protocol v2 for its loop key, its session (a newer id is a restart), its clock (the epoch
//! estimate of the single-loop node: the smallest `arrival - step T`) and the downlinks of its
//! recent steps.

use std::collections::BTreeMap;

use governor::node::EpochEstimate;
use wire::{Body, Downlink, Key, Limits, Receiver, Reject, RejectCounters, Role};

/// Downlinks kept, by step: enough for the wait of a few steps, bounded against a flood.
const KEPT: usize = 64;

/// What an accepted datagram was.
#[derive(Debug, Clone, PartialEq)]
pub enum AgentEvent {
    /// A downlink of the current session.
    Downlink(u64),
    /// A matching hello.
    Hello,
    /// The first downlink of a new session (the first one, or a restarted actuator).
    NewSession {
        /// Its id.
        session: u64,
        /// The packet.
        initial: Downlink,
    },
}

/// A hello whose period differs from the controller's: the two configurations disagree.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("session {session:#x}: the actuator's {field} is {theirs}, this controller's is {ours}")]
pub struct Mismatch {
    /// The session.
    pub session: u64,
    /// `period` or `design fingerprint`.
    pub field: &'static str,
    /// This controller's value.
    pub ours: String,
    /// The actuator's.
    pub theirs: String,
}

/// One agent's receive side.
pub struct AgentLink {
    rx: Receiver,
    period_ns: u64,
    design: [u8; 32],
    session_timeout_ns: u64,
    /// The current session.
    pub session: Option<u64>,
    verified: Option<u64>,
    epochs: EpochEstimate,
    last_arrival_ns: u64,
    downlinks: BTreeMap<u64, Downlink>,
}

impl AgentLink {
    /// A link with loop key `key`, refusing downlinks of other dimensions than the block's.
    pub fn new(key: Key, period_ns: u64, design: [u8; 32], nx: usize, nu: usize) -> Self {
        let mut rx = Receiver::new(key, 0, Role::Controller);
        rx.set_limits(Limits {
            nx: Some(nx),
            nu: Some(nu),
            ..Limits::default()
        });
        AgentLink {
            rx,
            period_ns,
            design,
            session_timeout_ns: 1_000_000_000,
            session: None,
            verified: None,
            epochs: EpochEstimate::default(),
            last_arrival_ns: 0,
            downlinks: BTreeMap::new(),
        }
    }

    /// The receive counters.
    pub fn counters(&self) -> RejectCounters {
        self.rx.counters()
    }

    /// The monotonic time of the actuator's tick `step` in the current session.
    pub fn tick_ns(&self, step: i128) -> Option<i128> {
        self.epochs
            .get()
            .map(|e| e + step * i128::from(self.period_ns))
    }

    /// The downlink of `step` of the current session, if it arrived.
    pub fn downlink(&self, step: u64) -> Option<&Downlink> {
        self.downlinks.get(&step)
    }

    /// The newest downlink of the current session.
    pub fn newest(&self) -> Option<&Downlink> {
        self.downlinks.values().next_back()
    }

    /// A datagram arrived at monotonic time `now_ns`. Never panics on what arrives: every
    /// refusal is counted and returned.
    pub fn on_datagram(
        &mut self,
        now_ns: u64,
        datagram: &[u8],
    ) -> Result<Result<AgentEvent, Reject>, Mismatch> {
        let packet = match self.rx.decode(datagram) {
            Ok(p) => p,
            Err(e) => return Ok(Err(e)),
        };
        if let Body::Hello(h) = &packet.body {
            if h.period_ns != self.period_ns {
                return Err(Mismatch {
                    session: packet.session,
                    field: "period",
                    ours: format!("{} ns", self.period_ns),
                    theirs: format!("{} ns", h.period_ns),
                });
            }
            if self.design != [0; 32] && h.design != [0; 32] && h.design != self.design {
                return Err(Mismatch {
                    session: packet.session,
                    field: "design fingerprint",
                    ours: crate::handshake::to_hex(&self.design),
                    theirs: crate::handshake::to_hex(&h.design),
                });
            }
            self.verified = Some(packet.session);
            return Ok(Ok(AgentEvent::Hello));
        }
        let early = if !matches!(packet.body, Body::Downlink(_)) {
            Some(Reject::WrongKind)
        } else {
            self.rx
                .limits()
                .check(&packet.body)
                .err()
                .map(Reject::Invalid)
        };
        if let Some(reject) = early {
            self.rx.count_rejection(&reject);
            return Ok(Err(reject));
        }
        if self.verified != Some(packet.session) && self.session != Some(packet.session) {
            let reject = Reject::Unverified(packet.session);
            self.rx.count_rejection(&reject);
            return Ok(Err(reject));
        }
        let mut new_session = self.session.is_none();
        match self.session {
            None => self.rx.reset(packet.session),
            Some(cur) if packet.session != cur => {
                let found = packet.session;
                let reject = Reject::OtherSession {
                    expected: cur,
                    found,
                };
                self.rx.count_rejection(&reject);
                let silent = now_ns.saturating_sub(self.last_arrival_ns) > self.session_timeout_ns;
                // A newer id is a restart; an older one (a replay) only after silence.
                if !(found > cur || silent) {
                    return Ok(Err(reject));
                }
                self.rx.reset(found);
                new_session = true;
            }
            Some(_) => {}
        }
        let period = i128::from(self.period_ns);
        let offset = i128::from(now_ns) - i128::from(packet.step()) * period;
        // A step this far ahead of the clock would move the epoch and make every later
        // downlink a duplicate (as in the single-loop node).
        if !new_session
            && let Some(epoch) = self.epochs.get()
            && offset < epoch - i128::from(self.session_timeout_ns)
        {
            let reject = Reject::Early {
                step: packet.step(),
                applying: u64::try_from((i128::from(now_ns) - epoch).div_euclid(period.max(1)))
                    .unwrap_or(0),
            };
            self.rx.count_rejection(&reject);
            return Ok(Err(reject));
        }
        let packet = match self.rx.accept_newest_packet(packet) {
            Ok(p) => p,
            Err(e) => return Ok(Err(e)),
        };
        let Body::Downlink(d) = packet.body else {
            return Ok(Err(Reject::WrongKind));
        };
        self.last_arrival_ns = now_ns;
        if new_session {
            self.session = Some(packet.session);
            self.epochs.clear();
            self.downlinks.clear();
        }
        self.epochs.push(offset);
        self.downlinks.insert(d.step, d.clone());
        while self.downlinks.len() > KEPT {
            self.downlinks.pop_first();
        }
        Ok(Ok(if new_session {
            AgentEvent::NewSession {
                session: packet.session,
                initial: d,
            }
        } else {
            AgentEvent::Downlink(d.step)
        }))
    }
}
