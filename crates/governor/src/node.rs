//! The remote side of the loop as a sans-IO state machine: which downlink packets are taken,
//! when the command for the next step is computed, and whether it can still be sent in time.
//!
//! The controller daemon is a thin shell around [`ControllerNode`]; time is handed in as
//! nanoseconds of a monotonic clock, so tests drive it with a script.
//!
//! Timing model (docs/architecture.md): the actuator ticks step t at `epoch + t T` and sends the
//! downlink of t right after; the uplink for t+1 must arrive before tick t+1. The node estimates
//! `epoch` as the smallest `arrival - step T` over recent packets (network delay only adds), waits
//! for the downlink of t until `epoch + t T + wait T`, then computes step t+1 with whatever
//! arrived. A command is sent only if it is ready before `epoch + (t+1) T - guard T`; otherwise
//! nothing is sent, which the actuator sees as a loss and the guarantees cover. The controller
//! follows the actuator's steps: it starts or restarts from the first packet it receives.
//!
//! With a handshake ([`ControllerNode::with_handshake`], the daemons), a session starts only
//! after its hello ([`wire::Hello`]) matched this node's period and design fingerprint; a hello
//! that does not match is a [`NodeError::Mismatch`] naming the field.

use std::collections::VecDeque;

use wire::{
    Body, Command, Downlink, Hello, Key, Limits, Packet, Receiver, Reject, RejectCounters, Role,
};

use crate::Controller;

/// Timing parameters of the node, as fractions of the period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeTiming {
    /// Period T in nanoseconds.
    pub period_ns: u64,
    /// How long after its tick the downlink of a step is waited for, in periods.
    pub wait: f64,
    /// How long before the actuator's tick a command must be ready to be sent, in periods.
    pub guard: f64,
    /// A silent session is given up for another authentic one after this many nanoseconds.
    pub session_timeout_ns: u64,
}

impl NodeTiming {
    /// The defaults for period `period_ns`: wait 0.3 T for the downlink, keep 0.1 T as guard.
    pub fn new(period_ns: u64) -> Self {
        NodeTiming {
            period_ns,
            wait: 0.3,
            guard: 0.1,
            session_timeout_ns: 1_000_000_000,
        }
    }
}

/// Builds the controller of a new session from its first downlink packet.
pub type Factory = Box<dyn FnMut(&Downlink) -> Result<Box<dyn Controller>, String> + Send>;

/// What the node did with an accepted datagram.
#[derive(Debug, Clone, PartialEq)]
pub enum Accepted {
    /// A downlink of the current session.
    Downlink(u64),
    /// A hello that matched this node's period and design: its session may start.
    Hello(u64),
    /// The first packet of a new session: the controller was (re)built from it.
    NewSession {
        /// The session id.
        session: u64,
        /// The packet the controller started from.
        initial: Downlink,
    },
}

/// One computed step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    /// The step the command is for.
    pub step: u64,
    /// The downlink handed to the controller (the newest since the previous step), if any.
    pub downlink: Option<Downlink>,
    /// The reference handed to the controller (controller units).
    pub r: Vec<f64>,
    /// The command.
    pub command: Command,
    /// The latest monotonic time at which sending it is still useful.
    pub send_by_ns: u64,
    /// The session the command belongs to.
    pub session: u64,
}

/// Errors that stop the node from building a controller for a session.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NodeError {
    /// The factory refused the initial packet.
    #[error("session {session:#x}: cannot start the controller from step {step}: {reason}")]
    Start {
        /// The session.
        session: u64,
        /// The step of the initial packet.
        step: u64,
        /// Why.
        reason: String,
    },
    /// The actuator's hello does not match this controller's configuration.
    #[error(
        "session {session:#x}: the actuator's {field} is {theirs}, this controller's is {ours}"
    )]
    Mismatch {
        /// The session.
        session: u64,
        /// Which field differs (`period`, `design fingerprint`).
        field: &'static str,
        /// This controller's value.
        ours: String,
        /// The actuator's value.
        theirs: String,
    },
}

impl NodeError {
    /// The process exit code this error calls for: 2, the session's initial packet or the
    /// configured design cannot start a controller, or the two configurations disagree.
    pub fn exit_code(&self) -> u8 {
        match self {
            NodeError::Start { .. } | NodeError::Mismatch { .. } => 2,
        }
    }
}

/// A command with a value that is not finite (a controller fed numbers no arithmetic survives)
/// becomes an empty packet: the actuator holds its input, which the guarantees cover.
fn finite_or_empty(c: Command) -> Command {
    let finite = match &c {
        Command::Empty => true,
        Command::Input(v) => v.iter().all(|x| x.is_finite()),
        Command::Sequence { inputs, .. } => inputs.iter().flatten().all(|x| x.is_finite()),
    };
    if finite { c } else { Command::Empty }
}

/// Lower-case hex of a fingerprint.
fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

const EPOCH_WINDOW: usize = 256;

/// A session's clock estimate, the epoch: the smallest `arrival - step T` over the last 256
/// packets (the least delayed one), kept up to date because it is read several times per step.
#[derive(Debug, Clone, Default)]
pub struct EpochEstimate {
    offsets: VecDeque<i128>,
    epoch: Option<i128>,
}

impl EpochEstimate {
    /// The epoch (ns), once a packet was counted.
    pub fn get(&self) -> Option<i128> {
        self.epoch
    }

    /// Counts one packet's `arrival - step T`.
    pub fn push(&mut self, offset: i128) {
        if self.offsets.len() == EPOCH_WINDOW
            && let Some(old) = self.offsets.pop_front()
            && Some(old) == self.epoch
        {
            self.epoch = self.offsets.iter().copied().min();
        }
        self.offsets.push_back(offset);
        self.epoch = Some(self.epoch.map_or(offset, |e| e.min(offset)));
    }

    /// Forgets every packet (a new session).
    pub fn clear(&mut self) {
        self.offsets.clear();
        self.epoch = None;
    }
}

/// The remote side of one loop, across actuator sessions.
pub struct ControllerNode {
    timing: NodeTiming,
    factory: Factory,
    reference: Box<dyn FnMut(u64) -> Vec<f64> + Send>,
    rx: Receiver,
    /// The current session, once a packet arrived.
    session: Option<u64>,
    controller: Option<Box<dyn Controller>>,
    /// The step whose command is computed next.
    next: u64,
    /// Newest downlink not yet handed to the controller.
    pending: Option<Downlink>,
    /// The session's clock.
    epochs: EpochEstimate,
    last_arrival_ns: u64,
    /// A session just started: its first step is computed at once.
    started: bool,
    /// `Some(design)`: sessions start only after a matching hello (all-zero design: the
    /// fingerprint is not checked, the period is).
    handshake: Option<[u8; 32]>,
    /// The newest session whose hello matched, and when its last matching hello arrived.
    verified: Option<u64>,
    verified_at_ns: u64,
}

impl ControllerNode {
    /// A node with no session yet. `reference(t)` gives r_t in controller units.
    pub fn new(
        key: Key,
        timing: NodeTiming,
        factory: Factory,
        reference: Box<dyn FnMut(u64) -> Vec<f64> + Send>,
    ) -> Self {
        ControllerNode {
            timing,
            factory,
            reference,
            rx: Receiver::new(key, 0, Role::Controller),
            session: None,
            controller: None,
            next: 0,
            pending: None,
            epochs: EpochEstimate::default(),
            last_arrival_ns: 0,
            started: false,
            handshake: None,
            verified: None,
            verified_at_ns: 0,
        }
    }

    /// This node, starting a session only after its hello matched `design` (this controller's
    /// design fingerprint; all zero: not checked) and this node's period.
    pub fn with_handshake(mut self, design: [u8; 32]) -> Self {
        self.handshake = Some(design);
        self
    }

    /// This node, refusing (as `invalid`) downlinks whose numbers break `limits` (the design's
    /// dimensions, a magnitude bound): they never reach the controller or the epoch estimate.
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.rx.set_limits(limits);
        self
    }

    /// A copy in the current state with reference `reference` (`None` when the controller
    /// cannot be copied). The copy serves the current session only: its factory refuses a new
    /// one.
    pub fn fork(&self, reference: Box<dyn FnMut(u64) -> Vec<f64> + Send>) -> Option<Self> {
        let controller = match &self.controller {
            Some(c) => Some(c.fork()?),
            None => None,
        };
        Some(ControllerNode {
            timing: self.timing,
            factory: Box::new(|_| Err("a forked node serves one session".to_string())),
            reference,
            rx: self.rx.clone(),
            session: self.session,
            controller,
            next: self.next,
            pending: self.pending.clone(),
            epochs: self.epochs.clone(),
            last_arrival_ns: self.last_arrival_ns,
            started: self.started,
            handshake: self.handshake,
            verified: self.verified,
            verified_at_ns: self.verified_at_ns,
        })
    }

    /// The current session.
    pub fn session(&self) -> Option<u64> {
        self.session
    }

    /// Forgets the current session (controller, epoch estimate, pending downlink), so that the
    /// next verified downlink starts a new one even under the same id: the daemon calls it
    /// when an actuator restarted under a fixed session id (its hello carries a newer epoch).
    pub fn end_session(&mut self) {
        self.session = None;
        self.controller = None;
        self.pending = None;
        self.epochs.clear();
        self.started = false;
    }

    /// The step computed next.
    pub fn next_step(&self) -> u64 {
        self.next
    }

    /// Receive counters of the current and earlier sessions.
    pub fn counters(&self) -> RejectCounters {
        self.rx.counters()
    }

    /// The controller of the current session.
    pub fn controller(&self) -> Option<&dyn Controller> {
        self.controller.as_deref()
    }

    fn epoch(&self) -> Option<i128> {
        self.epochs.get()
    }

    /// A datagram arrived at monotonic time `now_ns`: decoded and authenticated, then
    /// [`ControllerNode::on_packet`].
    pub fn on_datagram(
        &mut self,
        now_ns: u64,
        datagram: &[u8],
    ) -> Result<Result<Accepted, Reject>, NodeError> {
        match self.rx.decode(datagram) {
            Ok(packet) => self.on_packet(now_ns, packet),
            Err(e) => Ok(Err(e)),
        }
    }

    /// An authenticated packet arrived at monotonic time `now_ns` (the in-process loop hands
    /// packets here directly: they never leave memory, so there is nothing to authenticate).
    pub fn on_packet(
        &mut self,
        now_ns: u64,
        packet: Packet,
    ) -> Result<Result<Accepted, Reject>, NodeError> {
        if let Body::Hello(h) = &packet.body {
            return self.on_hello(now_ns, packet.session, h);
        }
        // Refused before the session logic below, which may switch the receiver to the packet's
        // session: a packet that is refused anyway must not move it.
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
        // A session starts only after its hello.
        if self.handshake.is_some()
            && self.verified != Some(packet.session)
            && self.session != Some(packet.session)
            && matches!(packet.body, Body::Downlink(_))
        {
            let reject = Reject::Unverified(packet.session);
            self.rx.count_rejection(&reject);
            return Ok(Err(reject));
        }
        let mut new_session = self.session.is_none();
        match self.session {
            // Nothing to compare with yet: take the claimed session.
            None => {
                if packet.session != self.rx.session() {
                    self.rx.reset(packet.session);
                }
            }
            Some(cur) if packet.session != cur => {
                let found = packet.session;
                let reject = Reject::OtherSession {
                    expected: cur,
                    found,
                };
                self.rx.count_rejection(&reject);
                let silent =
                    now_ns.saturating_sub(self.last_arrival_ns) > self.timing.session_timeout_ns;
                // Session ids grow with the actuator's start time: a newer one is a restart; an
                // older one (a replay) is taken only if the current session went silent.
                if !(found > cur || silent) {
                    return Ok(Err(reject));
                }
                self.rx.reset(found);
                new_session = true;
            }
            Some(_) => {}
        }
        // Out of the window: a step this far ahead of the clock would have arrived before it
        // was measured (by more than the session timeout); taken, it would move the epoch
        // estimate and make every later downlink a duplicate.
        if !new_session && let Some(epoch) = self.epochs.get() {
            let period = i128::from(self.timing.period_ns);
            let offset = i128::from(now_ns) - i128::from(packet.step()) * period;
            if offset < epoch - i128::from(self.timing.session_timeout_ns) {
                let expected = (i128::from(now_ns) - epoch).div_euclid(period.max(1));
                let reject = Reject::Early {
                    step: packet.step(),
                    applying: u64::try_from(expected).unwrap_or(0),
                };
                self.rx.count_rejection(&reject);
                return Ok(Err(reject));
            }
        }
        let packet = match self.rx.accept_newest_packet(packet) {
            Ok(p) => p,
            Err(e) => return Ok(Err(e)),
        };
        let Body::Downlink(d) = packet.body else {
            return Ok(Err(Reject::WrongKind));
        };
        let period = i128::from(self.timing.period_ns);
        let offset = i128::from(now_ns) - i128::from(d.step) * period;
        if new_session {
            let session = packet.session;
            self.epochs.clear();
            self.session = Some(session);
            self.pending = None;
            self.controller = None;
            let c = (self.factory)(&d).map_err(|reason| NodeError::Start {
                session,
                step: d.step,
                reason,
            })?;
            self.controller = Some(c);
            self.next = d.step.saturating_add(1);
            // The packet arrived (gamma = 1): the first step is computed from it too.
            self.pending = Some(d.clone());
            self.epochs.push(offset);
            self.last_arrival_ns = now_ns;
            self.started = true;
            return Ok(Ok(Accepted::NewSession {
                session,
                initial: d,
            }));
        }
        self.epochs.push(offset);
        self.last_arrival_ns = now_ns;
        let step = d.step;
        self.pending = Some(d);
        Ok(Ok(Accepted::Downlink(step)))
    }

    /// A hello: checked against this node's period and design; a match lets its session start.
    fn on_hello(
        &mut self,
        now_ns: u64,
        session: u64,
        h: &Hello,
    ) -> Result<Result<Accepted, Reject>, NodeError> {
        if h.period_ns != self.timing.period_ns {
            return Err(NodeError::Mismatch {
                session,
                field: "period",
                ours: format!("{} ns", self.timing.period_ns),
                theirs: format!("{} ns", h.period_ns),
            });
        }
        if let Some(design) = self.handshake
            && design != [0; 32]
            && h.design != [0; 32]
            && h.design != design
        {
            return Err(NodeError::Mismatch {
                session,
                field: "design fingerprint",
                ours: hex(&design),
                theirs: hex(&h.design),
            });
        }
        // Session ids are start times: a replayed hello of an older session must not take the
        // slot from the newest one (its next downlink would be `unverified`), unless the newest
        // and the running session went silent (an actuator restarted with its clock stepped back).
        let newest_talks = now_ns.saturating_sub(self.verified_at_ns)
            <= self.timing.session_timeout_ns
            || (self.session.is_some()
                && now_ns.saturating_sub(self.last_arrival_ns) <= self.timing.session_timeout_ns);
        if let Some(v) = self.verified
            && session < v
            && newest_talks
        {
            let reject = Reject::OtherSession {
                expected: v,
                found: session,
            };
            self.rx.count_rejection(&reject);
            return Ok(Err(reject));
        }
        self.verified = Some(session);
        self.verified_at_ns = now_ns;
        Ok(Ok(Accepted::Hello(session)))
    }

    fn tick_ns(&self, step: u64) -> Option<i128> {
        self.epoch()
            .map(|e| e + i128::from(step) * i128::from(self.timing.period_ns))
    }

    fn frac_ns(&self, f: f64) -> i128 {
        (f * self.timing.period_ns as f64) as i128
    }

    /// When the next step must be computed even if its downlink has not arrived (`None`: no
    /// session yet, wait for a packet).
    pub fn compute_at_ns(&self) -> Option<u64> {
        self.controller.as_ref()?;
        if self.started
            || self
                .pending
                .as_ref()
                .is_some_and(|d| d.step.saturating_add(1) >= self.next)
        {
            return Some(0);
        }
        let at = self.tick_ns(self.next.saturating_sub(1))? + self.frac_ns(self.timing.wait);
        Some(at.max(0) as u64)
    }

    /// Computes the next step if it is due at `now_ns`. Steps whose send deadline already passed
    /// are not computed: for the controller they are steps nothing was sent for.
    pub fn poll(&mut self, now_ns: u64) -> Option<StepOutput> {
        let due = self.compute_at_ns()?;
        if now_ns < due {
            return None;
        }
        let guard = self.frac_ns(self.timing.guard);
        // The actuator is already past `next`: follow its step index.
        if let Some(d) = &self.pending
            && d.step >= self.next
        {
            self.next = d.step.saturating_add(1);
        }
        // Skip to the first step whose command can still arrive in time, in closed form: after
        // a stall (or an authentic but absurd step index) the gap may be any number of steps.
        let period = i128::from(self.timing.period_ns.max(1));
        if i128::from(now_ns) >= self.tick_ns(self.next)? - guard {
            let first = (i128::from(now_ns) + guard - self.epoch()?).div_euclid(period) + 1;
            self.next = u64::try_from(first).ok()?;
        }
        // The end of the step counter: nothing more can be computed in this session.
        if self.next == u64::MAX {
            return None;
        }
        let step = self.next;
        let send_by_ns = (self.tick_ns(step)? - guard).max(0) as u64;
        let downlink = self.pending.take();
        self.started = false;
        let r = (self.reference)(step);
        let controller = self.controller.as_mut()?;
        let command = finite_or_empty(controller.compute(step, downlink.as_ref(), &r));
        self.next = step + 1;
        Some(StepOutput {
            step,
            downlink,
            r,
            command,
            send_by_ns,
            session: self.session?,
        })
    }
}
