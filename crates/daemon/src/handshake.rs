//! What the two network daemons agree on before a session runs (protocol v2, `docs/protocol.md`):
//! the design fingerprint the actuator's hello carries, and the rate-limited warnings both
//! daemons print when packets are refused.

use sha2::{Digest, Sha256};
use wire::RejectCounters;

use crate::log::Level;
use crate::shell::ShellLog;

/// The design fingerprint of a loop: SHA-256 over the controller family and its settings, the
/// design model (every matrix, the constraints, the disturbance input, the period) and the
/// actuator law. `safeloop setup` writes it into the actuator's configuration; the controller
/// computes it from its own and refuses a hello that carries another.
pub fn fingerprint(design: &sim::config::Design, actuator: &actuator::ActuatorSpec) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(b"safeloop design v2\0");
    h.update(design.section.name.name().as_bytes());
    let m = &design.model;
    for (name, mat) in [
        ("a", &m.a),
        ("b", &m.b),
        ("c", &m.c),
        ("d", &m.d),
        ("h", &m.h),
        ("bw", &m.bw),
        ("c_out", &m.c_out),
    ] {
        h.update(name.as_bytes());
        h.update((mat.nrows() as u64).to_le_bytes());
        h.update((mat.ncols() as u64).to_le_bytes());
        for v in mat.iter() {
            h.update(v.to_bits().to_le_bytes());
        }
    }
    h.update(b"h_rhs");
    for v in m.h_rhs.iter() {
        h.update(v.to_bits().to_le_bytes());
    }
    h.update(b"period");
    h.update(design.period_s.to_bits().to_le_bytes());
    // `Debug` of f64 round-trips, so equal settings print equal and different ones differ.
    h.update(format!("{:?}", design.options).as_bytes());
    h.update(
        serde_json::to_string(actuator)
            .unwrap_or_default()
            .as_bytes(),
    );
    h.finalize().into()
}

/// Lower-case hex of a fingerprint.
pub fn to_hex(b: &[u8; 32]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// A fingerprint from its 64 hex digits.
pub fn from_hex(text: &str) -> Result<[u8; 32], String> {
    let t = text.trim();
    if t.len() != 64 || !t.bytes().all(|c| c.is_ascii_hexdigit()) {
        return Err(format!("`{t}` is not 64 hex digits"));
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// The refusals worth a warning, by name, as (name, count, why it matters).
fn loud(c: &RejectCounters) -> [(&'static str, u64, &'static str); 4] {
    [
        (
            "bad_tag",
            c.bad_tag,
            "forged, corrupted, another loop's, or the peer holds another key",
        ),
        (
            "other_session",
            c.other_session,
            "another session (a restarted or stale peer, or a replay)",
        ),
        (
            "invalid",
            c.invalid,
            "authentic, but numbers outside the design's dimensions or magnitudes",
        ),
        (
            "unverified",
            c.unverified,
            "downlinks of a session whose hello has not arrived or matched",
        ),
    ]
}

/// Compares the counters with the previous report and, for each refusal that grew, prints one
/// WARN line on stderr and logs a warning event. Called at most every half second by the tick
/// loops, which is the rate limit.
pub fn warn_refusals(who: &str, prev: &RejectCounters, now: &RejectCounters, log: &ShellLog) {
    for ((name, before, _), (_, after, why)) in loud(prev).into_iter().zip(loud(now)) {
        if after > before {
            let msg = format!(
                "{} packets refused as {name} ({after} so far): {why}",
                after - before
            );
            eprintln!("{who}: WARN {msg}");
            log.event(Level::Warning, msg);
        }
    }
}
