//! The sans-IO receive filter: which authenticated packets an end may act on.

use serde::{Deserialize, Serialize};

use crate::key::Key;
use crate::packet::{Body, DecodeError, Packet, decode};
use crate::{Command, Downlink};

/// How far ahead of the step about to be applied an uplink may be and still take a queue
/// slot at the actuator (see [`Receiver::screen`]).
pub const WINDOW: u64 = 2;

/// The largest magnitude a received number may have unless the design says otherwise.
pub const DEFAULT_MAX_ABS: f64 = 1e9;

/// What the numbers of an authentic packet must look like to be acted on: the design's
/// dimensions and a magnitude bound. Finiteness is the decoder's (it refuses NaN and
/// infinities).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// State dimension of a downlink (`None`: not checked).
    pub nx: Option<usize>,
    /// Input dimension of a downlink's u, an uplink's v and a sequence's rows.
    pub nu: Option<usize>,
    /// Largest |value| of any received number.
    pub max_abs: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            nx: None,
            nu: None,
            max_abs: DEFAULT_MAX_ABS,
        }
    }
}

impl Limits {
    /// Why `body` breaks these limits, if it does.
    pub fn check(&self, body: &Body) -> Result<(), &'static str> {
        // NaN cannot arrive (the decoder refuses it), but it is no small number either.
        let big = |v: &[f64]| v.iter().any(|x| x.is_nan() || x.abs() > self.max_abs);
        let dim = |want: Option<usize>, v: &[f64]| want.is_some_and(|n| n != v.len());
        match body {
            Body::Downlink(Downlink { x, u, s, .. }) => {
                if dim(self.nx, x) {
                    return Err("state dimension");
                }
                if dim(self.nu, u) {
                    return Err("input dimension");
                }
                if big(x) || big(u) || big(s) {
                    return Err("magnitude");
                }
            }
            Body::Uplink(up) => match &up.command {
                Command::Empty => {}
                Command::Input(v) => {
                    if dim(self.nu, v) {
                        return Err("input dimension");
                    }
                    if big(v) {
                        return Err("magnitude");
                    }
                }
                Command::Sequence { inputs, .. } => {
                    if inputs.iter().any(|r| dim(self.nu, r)) {
                        return Err("input dimension");
                    }
                    if inputs.iter().any(|r| big(r)) {
                        return Err("magnitude");
                    }
                }
            },
            Body::Probe(_) | Body::Hello(_) => {}
        }
        Ok(())
    }
}

/// Which end a [`Receiver`] serves, hence which packet kinds it takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The plant side: takes uplink packets, exactly for the step about to be applied.
    Actuator,
    /// The remote side: takes downlink packets newer than any it accepted.
    Controller,
    /// A trace recorder side: takes probes newer than any it accepted.
    Probe,
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Reject {
    /// Not a well-formed v1 packet (length, magic, version, payload layout, unknown kind).
    #[error("malformed: {0}")]
    Malformed(DecodeError),
    /// The tag does not verify: forged, corrupted or another key.
    #[error("bad authentication tag")]
    BadTag,
    /// Authentic, but of another session.
    #[error("session {found:#x}, expected {expected:#x}")]
    OtherSession {
        /// The session this receiver belongs to.
        expected: u64,
        /// The packet's session.
        found: u64,
    },
    /// Authentic, but a kind this end does not take (e.g. its own downlink reflected back).
    #[error("packet kind not for this end")]
    WrongKind,
    /// Step at or before the last accepted one: a duplicate or a replay.
    #[error("duplicate or replay of step {step} (last accepted {last})")]
    Duplicate {
        /// The packet's step.
        step: u64,
        /// The last accepted step.
        last: u64,
    },
    /// For a step already past: late is lost (timing model), never applied elsewhere.
    #[error("late: step {step}, applying {applying}")]
    Late {
        /// The packet's step.
        step: u64,
        /// The step about to be applied.
        applying: u64,
    },
    /// For a step not yet due.
    #[error("early: step {step}, applying {applying}")]
    Early {
        /// The packet's step.
        step: u64,
        /// The step about to be applied.
        applying: u64,
    },
    /// Authentic, but its numbers break the design's [`Limits`] (dimension, magnitude).
    #[error("invalid numbers: {0}")]
    Invalid(&'static str),
    /// A downlink of a session whose hello has not been checked yet.
    #[error("session {0:#x} has sent no valid hello yet")]
    Unverified(u64),
}

/// How many datagrams were accepted, and rejected for each reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCounters {
    /// Accepted packets.
    pub accepted: u64,
    /// Not well-formed.
    pub malformed: u64,
    /// Tag mismatch (forged).
    pub bad_tag: u64,
    /// Another session.
    pub other_session: u64,
    /// Kind not for this end.
    pub wrong_kind: u64,
    /// Duplicates and replays.
    pub duplicate: u64,
    /// For a past step.
    pub late: u64,
    /// For a future step.
    pub early: u64,
    /// Numbers that break the design's limits (dimension, magnitude).
    #[serde(default)]
    pub invalid: u64,
    /// Downlinks of a session without a checked hello.
    #[serde(default)]
    pub unverified: u64,
}

impl RejectCounters {
    /// The sum of two sets of counters (e.g. a socket thread's and a control thread's).
    pub fn merged(&self, o: &RejectCounters) -> RejectCounters {
        RejectCounters {
            accepted: self.accepted + o.accepted,
            malformed: self.malformed + o.malformed,
            bad_tag: self.bad_tag + o.bad_tag,
            other_session: self.other_session + o.other_session,
            wrong_kind: self.wrong_kind + o.wrong_kind,
            duplicate: self.duplicate + o.duplicate,
            late: self.late + o.late,
            early: self.early + o.early,
            invalid: self.invalid + o.invalid,
            unverified: self.unverified + o.unverified,
        }
    }

    /// All rejections together.
    pub fn rejected(&self) -> u64 {
        self.malformed
            + self.bad_tag
            + self.other_session
            + self.wrong_kind
            + self.duplicate
            + self.late
            + self.early
            + self.invalid
            + self.unverified
    }

    /// Counts one rejection under its reason (for a filter outside [`Receiver`], e.g. the
    /// controller daemon's receive thread).
    pub fn count_rejection(&mut self, r: &Reject) {
        let c = match r {
            Reject::Malformed(_) => &mut self.malformed,
            Reject::BadTag => &mut self.bad_tag,
            Reject::OtherSession { .. } => &mut self.other_session,
            Reject::WrongKind => &mut self.wrong_kind,
            Reject::Duplicate { .. } => &mut self.duplicate,
            Reject::Late { .. } => &mut self.late,
            Reject::Early { .. } => &mut self.early,
            Reject::Invalid(_) => &mut self.invalid,
            Reject::Unverified(_) => &mut self.unverified,
        };
        *c += 1;
    }
}

fn step_check(p: Packet, applying: u64) -> Result<Packet, Reject> {
    let step = p.step();
    if step < applying {
        Err(Reject::Late { step, applying })
    } else if step > applying {
        Err(Reject::Early { step, applying })
    } else {
        Ok(p)
    }
}

/// Filters incoming datagrams for one end of one session and counts every rejection.
#[derive(Debug, Clone)]
pub struct Receiver {
    key: Key,
    session: u64,
    role: Role,
    last: Option<u64>,
    counters: RejectCounters,
    limits: Limits,
}

impl Receiver {
    /// A receiver for `role` in `session`, with no packet accepted yet.
    pub fn new(key: Key, session: u64, role: Role) -> Self {
        Receiver {
            key,
            session,
            role,
            last: None,
            counters: RejectCounters::default(),
            limits: Limits::default(),
        }
    }

    /// This receiver, refusing (as [`Reject::Invalid`]) packets whose numbers break `limits`.
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Sets the limits received numbers are checked against.
    pub fn set_limits(&mut self, limits: Limits) {
        self.limits = limits;
    }

    /// The limits received numbers are checked against.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// The counters so far.
    pub fn counters(&self) -> RejectCounters {
        self.counters
    }

    /// The step of the last accepted packet.
    pub fn last_accepted(&self) -> Option<u64> {
        self.last
    }

    /// The session this receiver takes.
    pub fn session(&self) -> u64 {
        self.session
    }

    /// Counts a rejection decided outside the receiver (e.g. a packet of another session that
    /// the caller chose not to adopt), so the counters stay complete.
    pub fn count_rejection(&mut self, e: &Reject) {
        self.counters.count_rejection(e);
    }

    /// Switches to another session (e.g. the peer restarted) and forgets the last step.
    pub fn reset(&mut self, session: u64) {
        self.session = session;
        self.last = None;
    }

    fn kind_ok(&self, body: &Body) -> bool {
        matches!(
            (self.role, body),
            (Role::Actuator, Body::Uplink(_))
                | (Role::Controller, Body::Downlink(_) | Body::Hello(_))
                | (Role::Probe, Body::Probe(_))
        )
    }

    fn check_common(&self, datagram: &[u8]) -> Result<Packet, Reject> {
        let p = decode(datagram, &self.key).map_err(|e| match e {
            DecodeError::BadTag => Reject::BadTag,
            other => Reject::Malformed(other),
        })?;
        if p.session != self.session {
            return Err(Reject::OtherSession {
                expected: self.session,
                found: p.session,
            });
        }
        if !self.kind_ok(&p.body) {
            return Err(Reject::WrongKind);
        }
        self.limits.check(&p.body).map_err(Reject::Invalid)?;
        if let Some(last) = self.last
            && p.step() <= last
        {
            return Err(Reject::Duplicate {
                step: p.step(),
                last,
            });
        }
        Ok(p)
    }

    fn finish(&mut self, r: Result<Packet, Reject>) -> Result<Packet, Reject> {
        match &r {
            Ok(p) => {
                self.last = Some(p.step());
                self.counters.accepted += 1;
            }
            Err(e) => self.counters.count_rejection(e),
        }
        r
    }

    /// Actuator side: accepts only a packet for exactly `applying`, the step about to be applied.
    pub fn accept_for_step(&mut self, datagram: &[u8], applying: u64) -> Result<Packet, Reject> {
        let r = self
            .check_common(datagram)
            .and_then(|p| step_check(p, applying));
        self.finish(r)
    }

    /// The stateless half of [`Receiver::accept_for_step`]: well-formed, authentic, this session,
    /// this end's kind. A socket thread runs it so that junk never reaches the control thread;
    /// only these rejections are counted here.
    pub fn authenticate(&mut self, datagram: &[u8]) -> Result<Packet, Reject> {
        let r = decode(datagram, &self.key)
            .map_err(|e| match e {
                DecodeError::BadTag => Reject::BadTag,
                other => Reject::Malformed(other),
            })
            .and_then(|p| {
                if p.session != self.session {
                    Err(Reject::OtherSession {
                        expected: self.session,
                        found: p.session,
                    })
                } else if !self.kind_ok(&p.body) {
                    Err(Reject::WrongKind)
                } else {
                    self.limits.check(&p.body).map_err(Reject::Invalid)?;
                    Ok(p)
                }
            });
        if let Err(e) = &r {
            self.counters.count_rejection(e);
        }
        r
    }

    /// The actuator's socket thread: [`Receiver::authenticate`], then the step window, before a
    /// packet takes a queue slot: a step before `applying` (the step about to be applied) is
    /// `late`, one more than [`WINDOW`] steps ahead `early`, one at or before the last packet
    /// passed on a `duplicate`. So replays and junk cannot crowd out the packet for `applying`.
    pub fn screen(&mut self, datagram: &[u8], applying: u64) -> Result<Packet, Reject> {
        let p = self.authenticate(datagram)?;
        let step = p.step();
        let r = if step < applying {
            Err(Reject::Late { step, applying })
        } else if step > applying.saturating_add(WINDOW) {
            Err(Reject::Early { step, applying })
        } else if let Some(last) = self.last
            && step <= last
        {
            Err(Reject::Duplicate { step, last })
        } else {
            self.last = Some(step);
            Ok(p)
        };
        if let Err(e) = &r {
            self.counters.count_rejection(e);
        }
        r
    }

    /// The stateful half of [`Receiver::accept_for_step`], for a packet that passed
    /// [`Receiver::authenticate`] (in another receiver of the same session): not a duplicate, and
    /// for exactly `applying`.
    pub fn admit_for_step(&mut self, packet: Packet, applying: u64) -> Result<Packet, Reject> {
        let r = match self.last {
            Some(last) if packet.step() <= last => Err(Reject::Duplicate {
                step: packet.step(),
                last,
            }),
            _ => step_check(packet, applying),
        };
        self.finish(r)
    }

    /// Controller (and recorder) side: accepts a packet newer than the newest accepted one.
    pub fn accept_newest(&mut self, datagram: &[u8]) -> Result<Packet, Reject> {
        let r = self.check_common(datagram);
        self.finish(r)
    }

    /// Decodes and authenticates a datagram without any session, kind or step check; a failure
    /// (bad tag, malformed) is counted. The in-process loop skips this step: its packets never
    /// leave memory.
    pub fn decode(&mut self, datagram: &[u8]) -> Result<Packet, Reject> {
        let r = decode(datagram, &self.key).map_err(|e| match e {
            DecodeError::BadTag => Reject::BadTag,
            other => Reject::Malformed(other),
        });
        if let Err(e) = &r {
            self.counters.count_rejection(e);
        }
        r
    }

    /// [`Receiver::accept_newest`] for a packet already decoded and authenticated: this
    /// session, this end's kind, newer than the newest accepted. Counted like it.
    pub fn accept_newest_packet(&mut self, p: Packet) -> Result<Packet, Reject> {
        let r = if p.session != self.session {
            Err(Reject::OtherSession {
                expected: self.session,
                found: p.session,
            })
        } else if !self.kind_ok(&p.body) {
            Err(Reject::WrongKind)
        } else if let Err(e) = self.limits.check(&p.body) {
            Err(Reject::Invalid(e))
        } else {
            match self.last {
                Some(last) if p.step() <= last => Err(Reject::Duplicate {
                    step: p.step(),
                    last,
                }),
                _ => Ok(p),
            }
        };
        self.finish(r)
    }
}
