//! The messages exchanged between the remote controller and the smart actuator.
//!
//! These are the decoded forms that the sans-IO state machines consume and produce. The
//! in-process simulator hands them over directly; the daemons encode them on the wire.
//! Vectors are plain `Vec<f64>` so that this crate stays light enough for a plant-side board.
//!
//! On the wire ([`packet`], specified in `docs/protocol.md`): a fixed little-endian header,
//! a kind-specific payload and an HMAC-SHA256 tag with the loop's key ([`Key::for_loop`],
//! HKDF-SHA256 from the pre-shared [`Key`]). A sans-IO
//! [`Receiver`] decides which authentic packets an end may act on and counts the rest.

#![warn(missing_docs)]

pub mod key;
pub mod packet;
pub mod receiver;

pub use key::{Key, KeyError, hkdf_sha256};
pub use packet::{
    ArrivalReport, Body, DecodeError, EncodeError, FLAG_FIN, Header, Hello, Kind, Packet, Probe,
    decode, encode, peek_header, peek_step, tag, try_encode,
};
pub use receiver::{DEFAULT_MAX_ABS, Limits, Receiver, Reject, RejectCounters, Role, WINDOW};

use serde::{Deserialize, Serialize};

/// Downlink message, sent by the plant side at step `step`: (t, x_t, u_t, s_t).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Downlink {
    /// Step index t at which the state was measured and the input applied.
    pub step: u64,
    /// Measured state x_t.
    pub x: Vec<f64>,
    /// Input u_t applied at step t (for the RG family: the reference fed to the inner loop).
    pub u: Vec<f64>,
    /// Actuator status s_t (MPC family, eq. 4.21); empty for the RG family.
    pub s: Vec<f64>,
}

/// What the controller asks the actuator to do at one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// An empty packet: even if received it changes nothing at the actuator (thesis 3.5).
    Empty,
    /// A reference / input update v_t (RG family: the new value for a zero-order hold, or the
    /// increment for an integrator).
    Input(Vec<f64>),
    /// An input sequence U_t with the time stamp q_t of the information it was computed from
    /// (MPC family, eq. 4.4): `inputs[k]` is meant for step `Uplink::step + k`.
    Sequence {
        /// Time stamp q_t: the step of the last downlink packet the estimate started from.
        q: u64,
        /// The sequence, one input vector per step.
        inputs: Vec<Vec<f64>>,
    },
}

/// Uplink message, computed during (t-1, t) for step `step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Uplink {
    /// The step this command must be applied at; at any other step it is a lost packet.
    pub step: u64,
    /// The command itself.
    pub command: Command,
}

impl Uplink {
    /// An empty packet for `step`.
    pub fn empty(step: u64) -> Self {
        Self {
            step,
            command: Command::Empty,
        }
    }

    /// The carried input, if any.
    pub fn input(&self) -> Option<&[f64]> {
        match &self.command {
            Command::Input(v) => Some(v),
            Command::Empty | Command::Sequence { .. } => None,
        }
    }
}
