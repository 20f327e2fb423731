//! The iceoryx2 link between the actuator daemon and the plant process on the same board.
//!
//! The protocol is lock-step: the plant advances exactly one step per input, so the
//! discrete-time model stays exact even when the actuator thread stalls and catches up.
//!
//! ```text
//!  actuator                                   plant
//!  HELLO(session, step 0)  ─────────────────▶  (repeated every 50 ms until answered)
//!                          ◀─────────────────  STATE(session, 0, x_0)
//!  INPUT(session, 0, u_0)  ─────────────────▶  applies u_0 for one period
//!                          ◀─────────────────  STATE(session, 1, x_1)
//!  INPUT(session, 1, u_1)  ─────────────────▶  ...
//!  BYE(session)            ─────────────────▶
//! ```
//!
//! Four iceoryx2 services carry it: publish/subscribe `{service}/input` ([`InputMsg`]) and
//! `{service}/state` ([`StateMsg`]), plus an event service of the same name for each, so that
//! the waiting side blocks in a listener with a timeout instead of busy-polling the two shared
//! cores. A sender publishes first and notifies second, so a notification can never overtake
//! its message; a notification that arrives between draining the subscriber and blocking stays
//! pending in the listener, so no wake-up is lost.
//!
//! The ports use iceoryx2's thread-safe IPC flavour so that a link can be moved into the
//! thread that drives it. The nodes are built from an explicit default configuration (no
//! config-file lookup, hence no warning about a missing file) with iceoryx2's own signal
//! handling disabled: the daemons own SIGINT/SIGTERM.

use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// The most inputs a link message carries (u).
pub const MAX_INPUTS: usize = 8;
/// The most states a link message carries (x).
pub const MAX_STATES: usize = 32;
/// How often [`ActuatorLink::hello`] repeats its HELLO while no plant answers.
pub const HELLO_INTERVAL: Duration = Duration::from_millis(50);

/// Messages a subscriber can hold before the oldest is overwritten: the plant may stall for
/// ~100 ms (VM stalls) while the actuator keeps sending at 1 ms, and nothing must be lost then.
const BUFFER: usize = 1024;

type Svc = ipc_threadsafe::Service;

/// Actuator -> plant: a HELLO, an input or a BYE (fixed size, shared memory).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("safeloop.plant_link.InputMsg.v1")]
pub struct InputMsg {
    /// The actuator's session (one per actuator start).
    pub session: u64,
    /// The step this input is applied at; 0 for HELLO and BYE.
    pub step: u64,
    /// [`InputMsg::HELLO`], [`InputMsg::INPUT`] or [`InputMsg::BYE`].
    pub kind: u32,
    /// How many entries of `u` are used.
    pub m: u32,
    /// The input, `u[..m]`.
    pub u: [f64; MAX_INPUTS],
}

impl InputMsg {
    /// Asks for x_0 of a new session.
    pub const HELLO: u32 = 0;
    /// Carries u_step.
    pub const INPUT: u32 = 1;
    /// Ends the session.
    pub const BYE: u32 = 2;
}

/// Plant -> actuator: the measured state x_step of a session (fixed size, shared memory).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("safeloop.plant_link.StateMsg.v1")]
pub struct StateMsg {
    /// The session this state answers.
    pub session: u64,
    /// The step of the state: 0 answers HELLO, k+1 answers the input of step k.
    pub step: u64,
    /// How many entries of `x` are used.
    pub n: u32,
    /// 1 when the plant has fallen (it no longer moves), else 0.
    pub fallen: u32,
    /// The measured state, `x[..n]`.
    pub x: [f64; MAX_STATES],
}

/// What can go wrong on the link; each names the service.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// No plant answered the HELLOs.
    #[error(
        "no plant answered on service `{service}` within {} s: is safeloop-plant running with the same [link] service?",
        secs(*.waited)
    )]
    NoPlant {
        /// The service prefix.
        service: String,
        /// How long HELLO was repeated.
        waited: Duration,
    },
    /// A vector longer than the fixed-size message holds.
    #[error("service `{service}`: {what} has {len} entries, the link carries at most {max}")]
    TooLong {
        /// The service prefix.
        service: String,
        /// Which vector (`u` or `x`).
        what: &'static str,
        /// Its length.
        len: usize,
        /// The most the message holds.
        max: usize,
    },
    /// A received message that cannot be decoded; it was dropped and the link stays usable.
    #[error("service `{service}`: dropped a malformed message: {reason}")]
    BadMessage {
        /// The service prefix.
        service: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The service name is not one iceoryx2 accepts.
    #[error("invalid [link] service `{service}`: {reason}")]
    ServiceName {
        /// The service prefix.
        service: String,
        /// Why iceoryx2 refused it.
        reason: String,
    },
    /// An iceoryx2 operation failed.
    #[error("iceoryx2 service `{service}`: cannot {op}: {reason}{}", hint(.reason))]
    Ipc {
        /// The full iceoryx2 service name.
        service: String,
        /// What was attempted.
        op: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
}

fn secs(d: Duration) -> String {
    let s = format!("{:.1}", d.as_secs_f64());
    s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
}

fn hint(reason: &str) -> &'static str {
    if reason.contains("Incompatible") || reason.contains("Corrupted") {
        " (a service of that name exists with other settings or message types, e.g. left \
         behind by an older build or a killed process: use another [link] service, or remove \
         /tmp/iceoryx2 and /dev/shm/iox2_* while no safeloop process runs)"
    } else {
        ""
    }
}

/// The state the plant reported for one step.
#[derive(Debug, Clone, PartialEq)]
pub struct StateReply {
    /// The measured state x_step.
    pub x: Vec<f64>,
    /// Whether the plant has fallen.
    pub fallen: bool,
}

/// What the plant received.
#[derive(Debug, Clone, PartialEq)]
pub enum InputEvent {
    /// An actuator (re)started `session` and asks for x_0.
    Hello {
        /// The new session.
        session: u64,
    },
    /// The input of `step`.
    Input {
        /// Its session.
        session: u64,
        /// The step it is applied at.
        step: u64,
        /// The input u_step.
        u: Vec<f64>,
    },
    /// The actuator ends `session`.
    Bye {
        /// The session that ends.
        session: u64,
    },
}

/// One side of the link: publishes `Tx` on one service, receives `Rx` on the other.
struct Ports<Tx, Rx>
where
    Tx: std::fmt::Debug + ZeroCopySend + Copy + 'static,
    Rx: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    // Ports before the node: fields drop in order and the ports belong to the node.
    tx: Publisher<Svc, Tx, ()>,
    tx_notifier: Notifier<Svc>,
    rx: Subscriber<Svc, Rx, ()>,
    rx_listener: Listener<Svc>,
    prefix: String,
    tx_name: String,
    rx_name: String,
    _node: Node<Svc>,
}

impl<Tx, Rx> Ports<Tx, Rx>
where
    Tx: std::fmt::Debug + ZeroCopySend + Copy + 'static,
    Rx: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    fn open(
        prefix: &str,
        node_name: &str,
        tx_suffix: &str,
        rx_suffix: &str,
    ) -> Result<Self, LinkError> {
        let tx_name = format!("{prefix}/{tx_suffix}");
        let rx_name = format!("{prefix}/{rx_suffix}");
        let name_err = |e: &dyn std::fmt::Debug| LinkError::ServiceName {
            service: prefix.to_string(),
            reason: format!("{e:?}"),
        };
        if prefix.trim().is_empty() {
            return Err(name_err(&"it is empty"));
        }
        let tx_service: ServiceName = tx_name.as_str().try_into().map_err(|e| name_err(&e))?;
        let rx_service: ServiceName = rx_name.as_str().try_into().map_err(|e| name_err(&e))?;
        let ipc = |service: &str, op: &'static str| {
            let service = service.to_string();
            move |e: &dyn std::fmt::Debug| LinkError::Ipc {
                service,
                op,
                reason: format!("{e:?}"),
            }
        };

        let node_name: NodeName = node_name
            .try_into()
            .map_err(|e| ipc(prefix, "name the node")(&e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&Config::default())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ipc(prefix, "create the node")(&e))?;

        // Both sides open with the same settings; whichever comes first creates the service.
        let tx_pubsub = node
            .service_builder(&tx_service)
            .publish_subscribe::<Tx>()
            .enable_safe_overflow(true)
            .history_size(0)
            .subscriber_max_buffer_size(BUFFER)
            .subscriber_max_borrowed_samples(2)
            .max_publishers(4)
            .max_subscribers(4)
            .open_or_create()
            .map_err(|e| ipc(&tx_name, "open the publish/subscribe service")(&e))?;
        let rx_pubsub = node
            .service_builder(&rx_service)
            .publish_subscribe::<Rx>()
            .enable_safe_overflow(true)
            .history_size(0)
            .subscriber_max_buffer_size(BUFFER)
            .subscriber_max_borrowed_samples(2)
            .max_publishers(4)
            .max_subscribers(4)
            .open_or_create()
            .map_err(|e| ipc(&rx_name, "open the publish/subscribe service")(&e))?;
        let tx_event = node
            .service_builder(&tx_service)
            .event()
            .max_notifiers(4)
            .max_listeners(4)
            .open_or_create()
            .map_err(|e| ipc(&tx_name, "open the event service")(&e))?;
        let rx_event = node
            .service_builder(&rx_service)
            .event()
            .max_notifiers(4)
            .max_listeners(4)
            .open_or_create()
            .map_err(|e| ipc(&rx_name, "open the event service")(&e))?;

        let tx = tx_pubsub
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc(&tx_name, "create the publisher")(&e))?;
        let tx_notifier = tx_event
            .notifier_builder()
            .create()
            .map_err(|e| ipc(&tx_name, "create the notifier")(&e))?;
        // The subscriber's buffer defaults to the service's maximum.
        let rx = rx_pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| ipc(&rx_name, "create the subscriber")(&e))?;
        let rx_listener = rx_event
            .listener_builder()
            .create()
            .map_err(|e| ipc(&rx_name, "create the listener")(&e))?;
        Ok(Ports {
            tx,
            tx_notifier,
            rx,
            rx_listener,
            prefix: prefix.to_string(),
            tx_name,
            rx_name,
            _node: node,
        })
    }

    fn send(&self, msg: Tx) -> Result<(), LinkError> {
        let err = |op: &'static str| {
            let service = self.tx_name.clone();
            move |e: &dyn std::fmt::Debug| LinkError::Ipc {
                service,
                op,
                reason: format!("{e:?}"),
            }
        };
        self.tx.send_copy(msg).map_err(|e| err("send")(&e))?;
        self.tx_notifier.notify().map_err(|e| err("notify")(&e))?;
        Ok(())
    }

    /// The next received message, waiting until `deadline` at most.
    fn recv_until(&self, deadline: Instant) -> Result<Option<Rx>, LinkError> {
        loop {
            if let Some(msg) = self.try_recv()? {
                return Ok(Some(msg));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            match self.rx_listener.timed_wait(|_| {}, deadline - now) {
                // A signal (the daemon's stop request) is not the plant's silence: the caller's
                // timeout bounds the wait anyway, so wait on until it.
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => {
                    return Err(LinkError::Ipc {
                        service: self.rx_name.clone(),
                        op: "wait on the listener",
                        reason: format!("{e:?}"),
                    });
                }
            }
        }
    }

    fn try_recv(&self) -> Result<Option<Rx>, LinkError> {
        match self.rx.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(LinkError::Ipc {
                service: self.rx_name.clone(),
                op: "receive",
                reason: format!("{e:?}"),
            }),
        }
    }
}

fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    // A huge timeout (Duration::MAX) means "wait forever", not an overflow panic.
    now.checked_add(timeout)
        .unwrap_or_else(|| now + Duration::from_secs(86_400 * 365))
}

/// The actuator's end of the link.
pub struct ActuatorLink {
    ports: Ports<InputMsg, StateMsg>,
    // A state newer than the one asked for: kept for the next wait_state.
    pending: Option<StateMsg>,
}

impl std::fmt::Debug for ActuatorLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActuatorLink")
            .field("service", &self.ports.prefix)
            .finish_non_exhaustive()
    }
}

impl ActuatorLink {
    /// Opens (or creates) the services `{service}/input` and `{service}/state`.
    pub fn open(service: &str) -> Result<Self, LinkError> {
        Ok(ActuatorLink {
            ports: Ports::open(service, "safeloop-actuator", "input", "state")?,
            pending: None,
        })
    }

    /// The service prefix.
    pub fn service(&self) -> &str {
        &self.ports.prefix
    }

    /// Starts `session`: sends HELLO every [`HELLO_INTERVAL`] until the plant answers with its
    /// state for step 0 of that session, and returns x_0.
    pub fn hello(&mut self, session: u64, timeout: Duration) -> Result<Vec<f64>, LinkError> {
        let start = Instant::now();
        let deadline = deadline_after(timeout);
        self.pending = None;
        loop {
            self.ports.send(InputMsg {
                session,
                step: 0,
                kind: InputMsg::HELLO,
                m: 0,
                u: [0.0; MAX_INPUTS],
            })?;
            let next = (Instant::now() + HELLO_INTERVAL).min(deadline);
            while let Some(msg) = self.ports.recv_until(next)? {
                if msg.session == session && msg.step == 0 {
                    return Ok(self.decode(&msg)?.x);
                }
            }
            if Instant::now() >= deadline {
                return Err(LinkError::NoPlant {
                    service: self.ports.prefix.clone(),
                    waited: start.elapsed(),
                });
            }
        }
    }

    /// Sends the input of `step` (applied by the plant for one period).
    pub fn send_input(&mut self, session: u64, step: u64, u: &[f64]) -> Result<(), LinkError> {
        if u.len() > MAX_INPUTS {
            return Err(LinkError::TooLong {
                service: self.ports.prefix.clone(),
                what: "u",
                len: u.len(),
                max: MAX_INPUTS,
            });
        }
        let mut buf = [0.0; MAX_INPUTS];
        buf[..u.len()].copy_from_slice(u);
        self.ports.send(InputMsg {
            session,
            step,
            kind: InputMsg::INPUT,
            m: u.len() as u32,
            u: buf,
        })
    }

    /// Waits for x_step of `session` (the state produced after the input of step-1).
    ///
    /// States of other sessions and of older steps are skipped. `Ok(None)` after `timeout`
    /// (the plant went away or stalls), or at once when a newer step than `step` has already
    /// arrived (x_step can no longer come: the plant answers in order); that newer state is
    /// kept for the next call.
    pub fn wait_state(
        &mut self,
        session: u64,
        step: u64,
        timeout: Duration,
    ) -> Result<Option<StateReply>, LinkError> {
        let deadline = deadline_after(timeout);
        if let Some(p) = self.pending {
            if p.session == session && p.step > step {
                return Ok(None);
            }
            self.pending = None;
            if p.session == session && p.step == step {
                return self.decode(&p).map(Some);
            }
        }
        while let Some(msg) = self.ports.recv_until(deadline)? {
            if msg.session != session || msg.step < step {
                continue;
            }
            if msg.step > step {
                self.pending = Some(msg);
                return Ok(None);
            }
            return self.decode(&msg).map(Some);
        }
        Ok(None)
    }

    /// Ends `session`; the plant keeps its state and waits for the next HELLO.
    pub fn bye(&mut self, session: u64) -> Result<(), LinkError> {
        self.pending = None;
        self.ports.send(InputMsg {
            session,
            step: 0,
            kind: InputMsg::BYE,
            m: 0,
            u: [0.0; MAX_INPUTS],
        })
    }

    fn decode(&self, msg: &StateMsg) -> Result<StateReply, LinkError> {
        let n = msg.n as usize;
        if n > MAX_STATES {
            return Err(LinkError::BadMessage {
                service: self.ports.prefix.clone(),
                reason: format!("state of step {} has n = {n} > {MAX_STATES}", msg.step),
            });
        }
        Ok(StateReply {
            x: msg.x[..n].to_vec(),
            fallen: msg.fallen != 0,
        })
    }
}

/// The plant's end of the link.
pub struct PlantLink {
    ports: Ports<StateMsg, InputMsg>,
}

impl std::fmt::Debug for PlantLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantLink")
            .field("service", &self.ports.prefix)
            .finish_non_exhaustive()
    }
}

impl PlantLink {
    /// Opens (or creates) the services `{service}/input` and `{service}/state`.
    pub fn open(service: &str) -> Result<Self, LinkError> {
        Ok(PlantLink {
            ports: Ports::open(service, "safeloop-plant", "state", "input")?,
        })
    }

    /// The service prefix.
    pub fn service(&self) -> &str {
        &self.ports.prefix
    }

    /// The next message from the actuator, waiting `timeout` at most (`Ok(None)` then; keep
    /// it short to look at a stop flag between waits). A malformed message gives
    /// [`LinkError::BadMessage`]; it is dropped and the link stays usable.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<InputEvent>, LinkError> {
        let Some(msg) = self.ports.recv_until(deadline_after(timeout))? else {
            return Ok(None);
        };
        let bad = |reason: String| LinkError::BadMessage {
            service: self.ports.prefix.clone(),
            reason,
        };
        match msg.kind {
            InputMsg::HELLO => Ok(Some(InputEvent::Hello {
                session: msg.session,
            })),
            InputMsg::BYE => Ok(Some(InputEvent::Bye {
                session: msg.session,
            })),
            InputMsg::INPUT => {
                let m = msg.m as usize;
                if m > MAX_INPUTS {
                    return Err(bad(format!(
                        "input of step {} has m = {m} > {MAX_INPUTS}",
                        msg.step
                    )));
                }
                Ok(Some(InputEvent::Input {
                    session: msg.session,
                    step: msg.step,
                    u: msg.u[..m].to_vec(),
                }))
            }
            k => Err(bad(format!("unknown message kind {k}"))),
        }
    }

    /// Publishes x_step of `session`.
    pub fn publish_state(
        &mut self,
        session: u64,
        step: u64,
        x: &[f64],
        fallen: bool,
    ) -> Result<(), LinkError> {
        if x.len() > MAX_STATES {
            return Err(LinkError::TooLong {
                service: self.ports.prefix.clone(),
                what: "x",
                len: x.len(),
                max: MAX_STATES,
            });
        }
        let mut buf = [0.0; MAX_STATES];
        buf[..x.len()].copy_from_slice(x);
        self.ports.send(StateMsg {
            session,
            step,
            n: x.len() as u32,
            fallen: u32::from(fallen),
            x: buf,
        })
    }
}
