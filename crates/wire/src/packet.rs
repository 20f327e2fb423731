//! The binary packet format, version 2 (specified byte by byte in `docs/protocol.md`).
//!
//! ```text
//! off  len  field
//!   0    4  magic "SLPK"
//!   4    1  version (2)
//!   5    1  kind (1 downlink, 2 uplink-empty, 3 uplink-input, 4 uplink-sequence, 5 probe,
//!           6 hello)
//!   6    2  flags (u16; bit 0 = FIN, others reserved: send 0, ignore on receipt)
//!   8    8  session id (u64)
//!  16    8  step index (u64)
//!  24    4  payload length N in bytes (u32)
//!  28    N  payload (depends on kind)
//! 28+N  16  tag: HMAC-SHA256(key, bytes 0 .. 28+N), first 16 bytes
//! ```
//!
//! Version 2 tags with the per-loop key ([`Key::for_loop`]) and adds the hello, which binds a
//! session to the actuator's period and design fingerprint.
//!
//! All integers and f64 values are little-endian. The tag is checked before the payload is
//! parsed, so unauthenticated bytes never reach the payload parser.

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use crate::key::Key;
use crate::{Command, Downlink, Uplink};

/// The four magic bytes that open every packet.
pub const MAGIC: [u8; 4] = *b"SLPK";
/// The packet format version this crate reads and writes.
pub const VERSION: u8 = 2;
/// Header length in bytes (magic .. payload length).
pub const HEADER_LEN: usize = 28;
/// Authentication tag length in bytes (HMAC-SHA256 truncated).
pub const TAG_LEN: usize = 16;
/// Largest datagram this format produces or accepts (the IPv4 UDP payload limit).
pub const MAX_PACKET: usize = 65_507;
/// Largest payload, so that header + payload + tag fit in [`MAX_PACKET`].
pub const MAX_PAYLOAD: usize = MAX_PACKET - HEADER_LEN - TAG_LEN;
/// Flag bit 0: the sender's last packet of the session (used by the trace recorder).
pub const FLAG_FIN: u16 = 1;
/// Largest probe arrival bitmap, in bits.
pub const MAX_REPORT_BITS: usize = 4096;
/// Largest number of delay samples a probe carries.
pub const MAX_REPORT_DELAYS: usize = 255;

type HmacSha256 = Hmac<Sha256>;

/// The packet kinds of version 2 (the `kind` byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kind {
    /// Plant -> controller: (t, x_t, u_t, s_t).
    Downlink = 1,
    /// Controller -> plant: an empty packet for step t.
    UplinkEmpty = 2,
    /// Controller -> plant: the input v_t.
    UplinkInput = 3,
    /// Controller -> plant: a sequence U_t with time stamp q_t.
    UplinkSequence = 4,
    /// Trace recorder probe (either direction).
    Probe = 5,
    /// Plant -> controller: the session's period and design fingerprint.
    Hello = 6,
}

impl Kind {
    /// The kind of a `kind` byte, if it names one.
    pub fn from_byte(b: u8) -> Option<Kind> {
        Some(match b {
            1 => Kind::Downlink,
            2 => Kind::UplinkEmpty,
            3 => Kind::UplinkInput,
            4 => Kind::UplinkSequence,
            5 => Kind::Probe,
            6 => Kind::Hello,
            _ => return None,
        })
    }

    /// Whether this kind travels controller -> plant.
    pub fn is_uplink(self) -> bool {
        matches!(
            self,
            Kind::UplinkEmpty | Kind::UplinkInput | Kind::UplinkSequence
        )
    }
}

/// What a trace-recorder side reports about the packets it received from its peer.
///
/// Bit `i` of a bitmap (byte `i / 8`, bit `i % 8`, least significant first) is about the
/// peer's step `next - 1 - i`; steps the bitmaps do not reach are unknown to the reader.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ArrivalReport {
    /// One past the newest peer step the reporter has decided on.
    pub next: u64,
    /// 1 = that peer packet arrived in time (before the reporter's next packet was sent).
    pub in_time: Vec<u8>,
    /// 1 = that peer packet arrived, but too late (it counts as lost).
    pub late: Vec<u8>,
    /// Recent one-way delays measured by the reporter: (peer step, delay in us).
    pub delays: Vec<(u64, u32)>,
}

/// A time-stamped probe of the trace recorder (`safeloop trace record` / `echo`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Probe {
    /// The sender's step index.
    pub step: u64,
    /// Send time, nanoseconds since the Unix epoch on the sender's clock.
    pub sent_ns: u64,
    /// The sender's probe period in us (the echo adopts the recorder's).
    pub period_us: u32,
    /// The sender's view of the packets its peer sent.
    pub report: ArrivalReport,
}

/// The actuator's half of the handshake (plant -> controller): what the session runs at and
/// for which design; sent at step 0 and then periodically, so that a controller that starts
/// late learns it too. A controller refuses a session whose hello does not match its own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hello {
    /// The actuator's step when it sent this hello.
    pub step: u64,
    /// The actuator's period in nanoseconds.
    pub period_ns: u64,
    /// The design fingerprint the actuator was configured with (all zero: none configured).
    pub design: [u8; 32],
}

/// The payload of a packet, one variant per direction of use.
#[derive(Debug, Clone, PartialEq)]
pub enum Body {
    /// Plant -> controller.
    Downlink(Downlink),
    /// Controller -> plant.
    Uplink(Uplink),
    /// Trace recorder probe.
    Probe(Probe),
    /// The actuator's handshake.
    Hello(Hello),
}

/// A decoded, authenticated packet.
#[derive(Debug, Clone, PartialEq)]
pub struct Packet {
    /// Session id: packets of other sessions are rejected by the [`crate::Receiver`].
    pub session: u64,
    /// Flag bits (see [`FLAG_FIN`]); reserved bits are carried verbatim.
    pub flags: u16,
    /// Kind-specific content, which also holds the step index.
    pub body: Body,
}

impl Packet {
    /// A packet with no flags set.
    pub fn new(session: u64, body: Body) -> Self {
        Packet {
            session,
            flags: 0,
            body,
        }
    }

    /// The step index the packet belongs to.
    pub fn step(&self) -> u64 {
        match &self.body {
            Body::Downlink(d) => d.step,
            Body::Uplink(u) => u.step,
            Body::Probe(p) => p.step,
            Body::Hello(h) => h.step,
        }
    }

    /// The kind byte this packet is encoded with.
    pub fn kind(&self) -> Kind {
        match &self.body {
            Body::Downlink(_) => Kind::Downlink,
            Body::Uplink(u) => match u.command {
                Command::Empty => Kind::UplinkEmpty,
                Command::Input(_) => Kind::UplinkInput,
                Command::Sequence { .. } => Kind::UplinkSequence,
            },
            Body::Probe(_) => Kind::Probe,
            Body::Hello(_) => Kind::Hello,
        }
    }
}

/// The fixed header fields, readable without the key (see [`peek_header`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Format version byte.
    pub version: u8,
    /// Raw kind byte (may name no known kind).
    pub kind: u8,
    /// Flag bits.
    pub flags: u16,
    /// Session id.
    pub session: u64,
    /// Step index.
    pub step: u64,
    /// Payload length in bytes.
    pub payload_len: u32,
}

/// Why a datagram was not decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than header + tag, or the length field disagrees with the datagram length.
    #[error("bad length: {0}")]
    Length(&'static str),
    /// Does not start with `SLPK`.
    #[error("bad magic (not a safeloop packet)")]
    Magic,
    /// A format version this decoder does not know.
    #[error("unsupported version {0} (this decoder knows {VERSION})")]
    Version(u8),
    /// The authentication tag does not match: forged, corrupted or another key.
    #[error("authentication tag mismatch (forged, corrupted, or another key)")]
    BadTag,
    /// An authenticated packet of a kind this decoder does not know.
    #[error("unknown packet kind {0}")]
    Kind(u8),
    /// An authenticated payload that does not match its kind's layout.
    #[error("malformed payload: {0}")]
    Payload(&'static str),
}

/// Why a packet could not be encoded (all are caller bugs, never network input).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// A vector has more than 65535 elements, or the packet exceeds [`MAX_PACKET`].
    #[error("too large: {0}")]
    TooLarge(&'static str),
    /// The rows of a `Command::Sequence` have different lengths.
    #[error("sequence rows have different lengths")]
    Ragged,
    /// A NaN or infinite value (the decoder refuses them, so they are not sent).
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// Probe bitmaps of different lengths, or longer than [`MAX_REPORT_BITS`], or too many delays.
    #[error("bad probe report: {0}")]
    Report(&'static str),
}

impl DecodeError {
    /// The process exit code this error calls for: 2, the bytes handed in are at fault (a
    /// datagram or a logged packet), never the decoder.
    pub fn exit_code(&self) -> u8 {
        match self {
            DecodeError::Length(_)
            | DecodeError::Magic
            | DecodeError::Version(_)
            | DecodeError::BadTag
            | DecodeError::Kind(_)
            | DecodeError::Payload(_) => 2,
        }
    }
}

impl EncodeError {
    /// The process exit code this error calls for: 1, every variant is a caller bug.
    pub fn exit_code(&self) -> u8 {
        match self {
            EncodeError::TooLarge(_)
            | EncodeError::Ragged
            | EncodeError::NonFinite(_)
            | EncodeError::Report(_) => 1,
        }
    }
}

fn mac(key: &Key) -> HmacSha256 {
    match HmacSha256::new_from_slice(key.as_bytes()) {
        Ok(m) => m,
        // HMAC takes keys of any length; a 32-byte key cannot be refused.
        Err(_) => unreachable!("HMAC accepts keys of any length"),
    }
}

/// The tag of `authenticated` (header + payload): HMAC-SHA256 with `key`, first 16 bytes.
pub fn tag(authenticated: &[u8], key: &Key) -> [u8; TAG_LEN] {
    let mut m = mac(key);
    m.update(authenticated);
    let full = m.finalize().into_bytes();
    let mut tag = [0u8; TAG_LEN];
    tag.copy_from_slice(&full[..TAG_LEN]);
    tag
}

fn len_u16(n: usize, what: &'static str) -> Result<u16, EncodeError> {
    u16::try_from(n).map_err(|_| EncodeError::TooLarge(what))
}

fn put_f64s(out: &mut Vec<u8>, v: &[f64], what: &'static str) -> Result<(), EncodeError> {
    for x in v {
        if !x.is_finite() {
            return Err(EncodeError::NonFinite(what));
        }
        out.extend_from_slice(&x.to_le_bytes());
    }
    Ok(())
}

fn payload(packet: &Packet) -> Result<Vec<u8>, EncodeError> {
    let mut p = Vec::new();
    match &packet.body {
        Body::Downlink(d) => {
            p.extend_from_slice(&len_u16(d.x.len(), "x")?.to_le_bytes());
            p.extend_from_slice(&len_u16(d.u.len(), "u")?.to_le_bytes());
            p.extend_from_slice(&len_u16(d.s.len(), "s")?.to_le_bytes());
            put_f64s(&mut p, &d.x, "x")?;
            put_f64s(&mut p, &d.u, "u")?;
            put_f64s(&mut p, &d.s, "s")?;
        }
        Body::Uplink(u) => match &u.command {
            Command::Empty => {}
            Command::Input(v) => {
                p.extend_from_slice(&len_u16(v.len(), "v")?.to_le_bytes());
                put_f64s(&mut p, v, "v")?;
            }
            Command::Sequence { q, inputs } => {
                let dim = inputs.first().map_or(0, Vec::len);
                if inputs.iter().any(|r| r.len() != dim) {
                    return Err(EncodeError::Ragged);
                }
                p.extend_from_slice(&q.to_le_bytes());
                p.extend_from_slice(&len_u16(inputs.len(), "sequence length")?.to_le_bytes());
                p.extend_from_slice(&len_u16(dim, "input dimension")?.to_le_bytes());
                for r in inputs {
                    put_f64s(&mut p, r, "sequence")?;
                }
            }
        },
        Body::Probe(pr) => {
            let r = &pr.report;
            if r.in_time.len() != r.late.len() || r.in_time.len() * 8 > MAX_REPORT_BITS {
                return Err(EncodeError::Report("bitmap lengths"));
            }
            if r.delays.len() > MAX_REPORT_DELAYS {
                return Err(EncodeError::Report("too many delays"));
            }
            p.extend_from_slice(&pr.sent_ns.to_le_bytes());
            p.extend_from_slice(&pr.period_us.to_le_bytes());
            p.extend_from_slice(&r.next.to_le_bytes());
            p.extend_from_slice(&((r.in_time.len() * 8) as u16).to_le_bytes());
            p.extend_from_slice(&r.in_time);
            p.extend_from_slice(&r.late);
            p.push(r.delays.len() as u8);
            for (s, d) in &r.delays {
                p.extend_from_slice(&s.to_le_bytes());
                p.extend_from_slice(&d.to_le_bytes());
            }
        }
        Body::Hello(h) => {
            p.extend_from_slice(&h.period_ns.to_le_bytes());
            p.extend_from_slice(&h.design);
        }
    }
    if p.len() > MAX_PAYLOAD {
        return Err(EncodeError::TooLarge("packet"));
    }
    Ok(p)
}

/// Encodes and authenticates a packet, or says why it cannot be sent.
pub fn try_encode(packet: &Packet, key: &Key) -> Result<Vec<u8>, EncodeError> {
    let body = payload(packet)?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len() + TAG_LEN);
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(packet.kind() as u8);
    out.extend_from_slice(&packet.flags.to_le_bytes());
    out.extend_from_slice(&packet.session.to_le_bytes());
    out.extend_from_slice(&packet.step().to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    let t = tag(&out, key);
    out.extend_from_slice(&t);
    Ok(out)
}

/// Encodes and authenticates a packet.
///
/// # Panics
/// When [`try_encode`] fails: a vector longer than 65535, a packet over [`MAX_PACKET`],
/// a ragged sequence or a non-finite value. These come from the sender's own code, never
/// from the network; use [`try_encode`] to handle them.
pub fn encode(packet: &Packet, key: &Key) -> Vec<u8> {
    match try_encode(packet, key) {
        Ok(b) => b,
        Err(e) => panic!("wire::encode: {e}"),
    }
}

fn u16_at(b: &[u8], off: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(off..off + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], off: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(off..off + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], off: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(off..off + 8)?.try_into().ok()?))
}

/// Reads the fixed header without the key; `None` if the bytes cannot be a v2 packet
/// (too short, bad magic, other version, or a length field that disagrees with the length).
///
/// Nothing here is authenticated: use it only where forging costs nothing (the loss proxy).
pub fn peek_header(datagram: &[u8]) -> Option<Header> {
    if datagram.len() < HEADER_LEN + TAG_LEN || datagram.len() > MAX_PACKET {
        return None;
    }
    if datagram[0..4] != MAGIC || datagram[4] != VERSION {
        return None;
    }
    let payload_len = u32_at(datagram, 24)?;
    if payload_len as usize != datagram.len() - HEADER_LEN - TAG_LEN {
        return None;
    }
    Some(Header {
        version: datagram[4],
        kind: datagram[5],
        flags: u16_at(datagram, 6)?,
        session: u64_at(datagram, 8)?,
        step: u64_at(datagram, 16)?,
        payload_len,
    })
}

/// The step index of a datagram that looks like a v2 packet, without checking its tag.
pub fn peek_step(datagram: &[u8]) -> Option<u64> {
    peek_header(datagram).map(|h| h.step)
}

/// A bounds-checked reader over an authenticated payload.
struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .ok_or(DecodeError::Payload("length overflow"))?;
        let s = self
            .b
            .get(self.pos..end)
            .ok_or(DecodeError::Payload("shorter than its counts say"))?;
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, DecodeError> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }

    fn u64(&mut self) -> Result<u64, DecodeError> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }

    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, DecodeError> {
        // Check the whole length first, so that a bogus count never drives an allocation.
        let bytes = self.take(n.checked_mul(8).ok_or(DecodeError::Payload("count"))?)?;
        let mut v = Vec::with_capacity(n);
        for c in bytes.chunks_exact(8) {
            let mut a = [0u8; 8];
            a.copy_from_slice(c);
            let x = f64::from_le_bytes(a);
            if !x.is_finite() {
                return Err(DecodeError::Payload("non-finite value"));
            }
            v.push(x);
        }
        Ok(v)
    }

    fn finish(&self) -> Result<(), DecodeError> {
        if self.pos == self.b.len() {
            Ok(())
        } else {
            Err(DecodeError::Payload("trailing bytes"))
        }
    }
}

/// Checks, authenticates and parses a datagram. Never panics, whatever the bytes.
pub fn decode(datagram: &[u8], key: &Key) -> Result<Packet, DecodeError> {
    if datagram.len() < HEADER_LEN + TAG_LEN {
        return Err(DecodeError::Length("shorter than header + tag"));
    }
    if datagram.len() > MAX_PACKET {
        return Err(DecodeError::Length("longer than the largest packet"));
    }
    if datagram[0..4] != MAGIC {
        return Err(DecodeError::Magic);
    }
    if datagram[4] != VERSION {
        return Err(DecodeError::Version(datagram[4]));
    }
    let h = peek_header(datagram).ok_or(DecodeError::Length(
        "length field disagrees with the datagram",
    ))?;
    let split = datagram.len() - TAG_LEN;
    let (authenticated, tag) = datagram.split_at(split);
    let mut m = mac(key);
    m.update(authenticated);
    m.verify_truncated_left(tag)
        .map_err(|_| DecodeError::BadTag)?;

    let kind = Kind::from_byte(h.kind).ok_or(DecodeError::Kind(h.kind))?;
    let mut c = Cursor {
        b: &authenticated[HEADER_LEN..],
        pos: 0,
    };
    let step = h.step;
    let body = match kind {
        Kind::Downlink => {
            let nx = c.u16()? as usize;
            let nu = c.u16()? as usize;
            let ns = c.u16()? as usize;
            let x = c.f64s(nx)?;
            let u = c.f64s(nu)?;
            let s = c.f64s(ns)?;
            Body::Downlink(Downlink { step, x, u, s })
        }
        Kind::UplinkEmpty => Body::Uplink(Uplink::empty(step)),
        Kind::UplinkInput => {
            let n = c.u16()? as usize;
            Body::Uplink(Uplink {
                step,
                command: Command::Input(c.f64s(n)?),
            })
        }
        Kind::UplinkSequence => {
            let q = c.u64()?;
            let len = c.u16()? as usize;
            let dim = c.u16()? as usize;
            // One encoding per packet: an empty sequence says dimension 0.
            if len == 0 && dim != 0 {
                return Err(DecodeError::Payload(
                    "empty sequence with a nonzero dimension",
                ));
            }
            // len * dim <= 65535^2 fits in usize; the take() inside f64s bounds it by the payload.
            let flat = c.f64s(len * dim)?;
            let inputs = if dim == 0 {
                vec![Vec::new(); len]
            } else {
                flat.chunks_exact(dim).map(<[f64]>::to_vec).collect()
            };
            Body::Uplink(Uplink {
                step,
                command: Command::Sequence { q, inputs },
            })
        }
        Kind::Probe => {
            let sent_ns = c.u64()?;
            let period_us = c.u32()?;
            let next = c.u64()?;
            let bits = c.u16()? as usize;
            if !bits.is_multiple_of(8) || bits > MAX_REPORT_BITS {
                return Err(DecodeError::Payload("probe bitmap length"));
            }
            let in_time = c.take(bits / 8)?.to_vec();
            let late = c.take(bits / 8)?.to_vec();
            let nd = c.u8()? as usize;
            let mut delays = Vec::with_capacity(nd);
            for _ in 0..nd {
                delays.push((c.u64()?, c.u32()?));
            }
            Body::Probe(Probe {
                step,
                sent_ns,
                period_us,
                report: ArrivalReport {
                    next,
                    in_time,
                    late,
                    delays,
                },
            })
        }
        Kind::Hello => {
            let period_ns = c.u64()?;
            let mut design = [0u8; 32];
            design.copy_from_slice(c.take(32)?);
            Body::Hello(Hello {
                step,
                period_ns,
                design,
            })
        }
    };
    // A sequence with dim == 0 consumes no bytes per row; nothing is left over either way.
    c.finish()?;
    Ok(Packet {
        session: h.session,
        flags: h.flags,
        body,
    })
}

#[cfg(test)]
mod exit_code_tests {
    use super::*;

    #[test]
    fn decode_errors_blame_the_bytes_encode_errors_the_caller() {
        for e in [
            DecodeError::Length("short"),
            DecodeError::Magic,
            DecodeError::Version(9),
            DecodeError::BadTag,
            DecodeError::Kind(7),
            DecodeError::Payload("m"),
        ] {
            assert_eq!(e.exit_code(), 2, "{e}");
        }
        for e in [
            EncodeError::TooLarge("x"),
            EncodeError::Ragged,
            EncodeError::NonFinite("u"),
            EncodeError::Report("bits"),
        ] {
            assert_eq!(e.exit_code(), 1, "{e}");
        }
    }
}
