//! The plant side of one session as a sans-IO state machine: which authenticated uplink packet
//! is applied at a step, what the smart actuator does with it, and the downlink to send.
//!
//! The actuator daemon is a thin shell around [`ActuatorNode`]: a socket thread authenticates
//! datagrams ([`wire::Receiver::authenticate`]) and the tick thread hands the packets that
//! arrived before step t to [`ActuatorNode::tick`] together with the measured state x_t.

use wire::{Body, Downlink, Key, Packet, Receiver, Reject, RejectCounters, Role, Uplink};

use crate::{SmartActuator, StartStatus};

/// What one step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    /// The uplink packet applied at this step (theta_t = 1), if any.
    pub uplink: Option<Uplink>,
    /// The input u_t handed to the plant.
    pub u: Vec<f64>,
    /// The downlink message (t, x_t, u_t, s_t) to send.
    pub downlink: Downlink,
    /// The packets refused at this step, with the reason (duplicate, late, early).
    pub refused: Vec<Reject>,
}

/// One session of the plant side: the step filter and the smart actuator.
pub struct ActuatorNode {
    actuator: Box<dyn SmartActuator>,
    admit: Receiver,
    session: u64,
    last_t: Option<u64>,
    start: StartStatus,
}

impl ActuatorNode {
    /// A node for `session` around `actuator` (already at its initial input).
    pub fn new(actuator: Box<dyn SmartActuator>, key: Key, session: u64) -> Self {
        ActuatorNode {
            actuator,
            admit: Receiver::new(key, session, Role::Actuator),
            session,
            last_t: None,
            start: StartStatus::Unchecked,
        }
    }

    /// A copy in the current state (`None` when its actuator cannot be copied).
    pub fn fork(&self) -> Option<ActuatorNode> {
        Some(ActuatorNode {
            actuator: self.actuator.fork()?,
            admit: self.admit.clone(),
            session: self.session,
            last_t: self.last_t,
            start: self.start,
        })
    }

    /// The smart actuator.
    pub fn actuator(&self) -> &dyn SmartActuator {
        self.actuator.as_ref()
    }

    /// The session this node serves.
    pub fn session(&self) -> u64 {
        self.session
    }

    /// The input currently applied.
    pub fn current(&self) -> &[f64] {
        self.actuator.current()
    }

    /// The actuator status s that goes on the downlink (s_0 before the first step).
    pub fn status(&self) -> Vec<f64> {
        self.actuator.status()
    }

    /// Counters of the step filter (duplicates, late, early, accepted).
    pub fn counters(&self) -> RejectCounters {
        self.admit.counters()
    }

    /// Commands the smart actuator itself ignored (wrong dimension or kind).
    pub fn actuator_rejected(&self) -> u64 {
        self.actuator.rejected()
    }

    /// Commands the admissibility monitor refused (the input was held instead).
    pub fn inadmissible(&self) -> u64 {
        self.actuator.inadmissible()
    }

    /// How step 0 was decided ([`StartStatus::NoAdmissibleInput`] calls for an error event).
    pub fn start_status(&self) -> StartStatus {
        self.start
    }

    /// Step 0 of the session, the known initial condition: no packet is applied; the input is
    /// decided from the measured x_0 (with a monitor: the configured input if admissible for
    /// x_0, else an admissible one, see [`StartStatus`]), and the downlink (0, x_0, u_0, s_0)
    /// is returned to send. Both the simulator and the actuator daemon start a session here.
    pub fn start(&mut self, x0: &[f64]) -> Downlink {
        self.last_t = Some(0);
        self.start = self.actuator.start(x0);
        Downlink {
            step: 0,
            x: x0.to_vec(),
            u: self.actuator.current().to_vec(),
            s: self.actuator.status(),
        }
    }

    /// `n` ticks ran without a measured state: see [`SmartActuator::on_skipped`].
    pub fn on_skipped(&mut self, n: u64) {
        self.actuator.on_skipped(n);
    }

    /// Step `t`: the packets that arrived since the previous step (authenticated, this
    /// session), the measured state `x`. Steps must increase; a step is never applied twice.
    pub fn tick(&mut self, t: u64, arrived: Vec<Packet>, x: &[f64]) -> TickOutput {
        debug_assert!(self.last_t.is_none_or(|l| t > l), "steps must increase");
        self.last_t = Some(t);
        let mut uplink = None;
        let mut refused = Vec::new();
        for p in arrived {
            match self.admit.admit_for_step(p, t) {
                Ok(Packet {
                    body: Body::Uplink(up),
                    ..
                }) => uplink = Some(up),
                // authenticate() let only uplinks through; anything else is a shell bug, refused.
                Ok(_) => refused.push(Reject::WrongKind),
                Err(e) => refused.push(e),
            }
        }
        let u = self.actuator.apply(t, uplink.as_ref(), x);
        let downlink = Downlink {
            step: t,
            x: x.to_vec(),
            u: u.clone(),
            s: self.actuator.status(),
        };
        TickOutput {
            uplink,
            u,
            downlink,
            refused,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ZeroOrderHold;
    use wire::Command;

    fn up(step: u64, v: f64) -> Packet {
        Packet::new(
            9,
            Body::Uplink(Uplink {
                step,
                command: Command::Input(vec![v]),
            }),
        )
    }

    #[test]
    fn applies_only_the_packet_for_this_step_and_counts_the_rest() {
        let act = Box::new(ZeroOrderHold::new(vec![0.0]).unwrap());
        let mut node = ActuatorNode::new(act, Key::from_bytes([3; 32]), 9);
        let out = node.tick(1, vec![up(1, 2.0)], &[0.5]);
        assert_eq!(out.u, vec![2.0]);
        assert_eq!(out.downlink.step, 1);
        assert_eq!(out.downlink.x, vec![0.5]);
        // a replay of step 1, a late one and an early one: all refused, input held
        let out = node.tick(3, vec![up(1, 5.0), up(2, 6.0), up(4, 7.0)], &[0.0]);
        assert_eq!(out.u, vec![2.0]);
        assert_eq!(out.refused.len(), 3);
        let c = node.counters();
        assert_eq!((c.accepted, c.late, c.early), (1, 1, 1));
        // the duplicate: step 1 <= last accepted 1
        assert_eq!(c.duplicate, 1);
        let out = node.tick(4, vec![up(4, 1.0), up(4, 8.0)], &[0.0]);
        assert_eq!(
            out.u,
            vec![1.0],
            "the first copy is applied, the second is a duplicate"
        );
        assert_eq!(node.counters().duplicate, 2);
    }
}
