//! The decisions of the userspace loss-injection UDP proxy behind `safeloop netem`.
//!
//! Kernel netem is not available on the target machines, so loss is injected here: the
//! controller sends to `listen`, the proxy forwards to the actuator at `forward`, and the
//! actuator's replies (to the proxy's forward-side socket) go back to the last controller
//! address seen. Each direction has its own arrival process and the fate of a packet is
//! decided by the step index it carries ([`wire::peek_step`], no key needed), not by its
//! arrival order: step k of a trace governs the packet of step k, whatever was lost or
//! reordered before it. This is the decision logic, sans IO ([`ProxyCore`]); the daemon
//! crate's `proxy` module wraps it in sockets.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::channel::{ArrivalProcess, ChannelSpec, Link};
use crate::error::NetemError;
use crate::trace::TraceFile;

/// Decisions kept for steps behind the newest one, so that duplicates and mildly
/// reordered packets get the same verdict as the first copy.
const WINDOW: usize = 1 << 20;
/// Farthest ahead of the newest decided step a packet may be (about 18 h at 1 kHz):
/// a bogus step index must not make the proxy draw billions of decisions.
pub const MAX_AHEAD: u64 = 1 << 26;

/// The arrival process of one link, indexed by step: decisions are drawn in step order
/// and remembered, so each step has exactly one fate.
pub struct StepGate {
    process: Box<dyn ArrivalProcess>,
    decided: VecDeque<bool>,
    first: u64,
}

impl StepGate {
    /// A gate drawing from `process`, starting at step 0.
    pub fn new(process: Box<dyn ArrivalProcess>) -> Self {
        StepGate {
            process,
            decided: VecDeque::new(),
            first: 0,
        }
    }

    /// Whether the packet of `step` gets through; `None` when the step is too far ahead.
    /// Steps older than the remembered window are dropped (they are long late anyway).
    pub fn decide(&mut self, step: u64) -> Option<bool> {
        if step < self.first {
            return Some(false);
        }
        let next = self.first + self.decided.len() as u64;
        if step >= next && step - next >= MAX_AHEAD {
            return None;
        }
        while self.first + (self.decided.len() as u64) <= step {
            self.decided.push_back(self.process.next());
            if self.decided.len() > WINDOW {
                self.decided.pop_front();
                self.first += 1;
            }
        }
        usize::try_from(step - self.first)
            .ok()
            .and_then(|i| self.decided.get(i).copied())
    }
}

/// Per-direction packet counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DirCounters {
    /// Passed on (possibly after the configured delay).
    pub forwarded: u64,
    /// Dropped by the channel model.
    pub dropped: u64,
    /// Dropped because no step index could be read (not a safeloop v1 packet).
    pub unparseable: u64,
    /// Dropped because the step index is more than [`MAX_AHEAD`] beyond the newest.
    pub out_of_range: u64,
    /// Downlink packets dropped because no controller had sent anything yet (uplink: 0).
    pub no_peer: u64,
    /// Datagrams from an address other than the actuator on the forward side (downlink only).
    pub stranger: u64,
    /// Forwarding attempts the OS refused.
    pub send_errors: u64,
}

/// Counts of both directions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProxyCounters {
    /// Controller -> actuator.
    pub uplink: DirCounters,
    /// Actuator -> controller.
    pub downlink: DirCounters,
}

impl ProxyCounters {
    fn dir(&mut self, link: Link) -> &mut DirCounters {
        match link {
            Link::Uplink => &mut self.uplink,
            Link::Downlink => &mut self.downlink,
        }
    }
}

impl std::fmt::Display for ProxyCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "link      forwarded   dropped  unparseable  out_of_range  no_peer  stranger  send_errors"
        )?;
        for (name, c) in [("uplink", &self.uplink), ("downlink", &self.downlink)] {
            writeln!(
                f,
                "{name:<8} {:>10} {:>9} {:>12} {:>13} {:>8} {:>9} {:>12}",
                c.forwarded,
                c.dropped,
                c.unparseable,
                c.out_of_range,
                c.no_peer,
                c.stranger,
                c.send_errors
            )?;
        }
        Ok(())
    }
}

/// What to do with one datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Pass it on.
    Forward,
    /// The channel model loses it.
    Drop,
    /// No step index could be read.
    Unparseable,
    /// Step index implausibly far ahead.
    OutOfRange,
}

/// The sans-IO proxy: one [`StepGate`] per direction and the counters.
pub struct ProxyCore {
    uplink: StepGate,
    downlink: StepGate,
    counters: ProxyCounters,
}

impl ProxyCore {
    /// Builds both gates from their specs (seeded per link, see [`ChannelSpec::build`]).
    pub fn new(
        uplink: &ChannelSpec,
        downlink: &ChannelSpec,
        seed: u64,
        period: f64,
    ) -> Result<Self, NetemError> {
        Ok(ProxyCore {
            uplink: StepGate::new(uplink.build(Link::Uplink, seed, period)?),
            downlink: StepGate::new(downlink.build(Link::Downlink, seed, period)?),
            counters: ProxyCounters::default(),
        })
    }

    /// Decides and counts one datagram travelling on `link`.
    pub fn on_datagram(&mut self, link: Link, datagram: &[u8]) -> Verdict {
        let verdict = match wire::peek_step(datagram) {
            None => Verdict::Unparseable,
            Some(step) => {
                let gate = match link {
                    Link::Uplink => &mut self.uplink,
                    Link::Downlink => &mut self.downlink,
                };
                match gate.decide(step) {
                    Some(true) => Verdict::Forward,
                    Some(false) => Verdict::Drop,
                    None => Verdict::OutOfRange,
                }
            }
        };
        let c = self.counters.dir(link);
        match verdict {
            Verdict::Forward => c.forwarded += 1,
            Verdict::Drop => c.dropped += 1,
            Verdict::Unparseable => c.unparseable += 1,
            Verdict::OutOfRange => c.out_of_range += 1,
        }
        verdict
    }

    /// Adjusts the counters of `link` for what the shell saw (a send error, a stranger, no
    /// peer yet): outside the channel model.
    pub fn count(&mut self, link: Link, f: impl FnOnce(&mut DirCounters)) {
        f(self.counters.dir(link));
    }

    /// The counters so far.
    pub fn counters(&self) -> ProxyCounters {
        self.counters
    }
}

/// The period of the first trace spec among `specs`, so that `--period` may be left out.
pub fn trace_period(specs: &[&ChannelSpec]) -> Result<Option<f64>, NetemError> {
    for s in specs {
        if let ChannelSpec::Trace { path } = s {
            return Ok(Some(TraceFile::read(path)?.period));
        }
    }
    Ok(None)
}
