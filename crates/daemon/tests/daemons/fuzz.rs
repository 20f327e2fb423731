//! Authenticated random packets into the controller daemon's node (`daemon::controller::build_node`,
//! the Reference Governor on the Segway at 5 ms): hellos, downlinks of every dimension with
//! zeros, small, huge (1e308), subnormal and limit-sized numbers, steps near the current one,
//! far ahead, 0 and u64::MAX, sessions old and new, uplinks (the wrong kind) and re-tagged
//! garbage, on a random clock; the node is polled as the daemon does. It must not panic, and
//! every command it computes must be finite. Also run with the receive limits off (as the
//! simulator runs it), so that the controller itself meets the huge numbers.
//!
//! CI runs 20,000 packets per node; `SAFELOOP_FULL=1` runs 1,000,000.

use governor::node::ControllerNode;
use rand::rngs::StdRng;
use rand::{Rng, RngCore, SeedableRng};
use wire::{Body, Command, Downlink, Hello, Key, Limits, Packet, Uplink, encode, tag};

use crate::harness::temp_path;

/// The controller's resolved configuration and the actuator's design fingerprint.
fn resolved() -> (daemon::controller::Resolved, [u8; 32]) {
    let dir = temp_path("fuzz-node");
    let _ = std::fs::remove_dir_all(&dir);
    daemon::setup::write_with(
        &daemon::setup::SetupOptions::default(),
        &dir,
        false,
        crate::harness::design_cache(),
    )
    .expect("setup");
    let a = daemon::actuator::load(&dir.join("actuator.toml")).expect("actuator config");
    let c = daemon::controller::load(&dir.join("controller.toml")).expect("controller config");
    (c, a.design)
}

fn number(rng: &mut StdRng) -> f64 {
    match rng.random_range(0..40) {
        0 => 0.0,
        1 => rng.random_range(-1.0..1.0),
        2 => rng.random_range(-100.0..100.0),
        3 => 1e308 * if rng.random() { 1.0 } else { -1.0 },
        4 => 1e9 * if rng.random() { 1.0 } else { -1.0 },
        5 => f64::MIN_POSITIVE / 3.0,
        6 => f64::MAX,
        7 => rng.random_range(-1e12..1e12),
        _ => rng.random_range(-0.1..0.1),
    }
}

fn vec(rng: &mut StdRng, n: usize) -> Vec<f64> {
    (0..n).map(|_| number(rng)).collect()
}

/// One random datagram, tagged with `key`.
/// `exact`: downlinks always of the design's dimensions.
fn datagram(
    rng: &mut StdRng,
    key: &Key,
    (session, near): (u64, u64),
    design: [u8; 32],
    (exact, nx, nu): (bool, usize, usize),
) -> Vec<u8> {
    // Mostly the current session; now and then a newer one (a restart: the controller is
    // rebuilt), an older one or any.
    let session = match rng.random_range(0..100) {
        0 => session.wrapping_add(1),
        1..=4 => session.saturating_sub(1),
        5..=9 => rng.next_u64(),
        _ => session,
    };
    let step = match rng.random_range(0..10) {
        0 => 0,
        1 => u64::MAX,
        2 => rng.next_u64(),
        3 => near.saturating_add(rng.random_range(0..10_000)),
        _ => near
            .saturating_sub(3)
            .saturating_add(rng.random_range(0..6)),
    };
    let dim = |rng: &mut StdRng, n: usize| {
        if !exact && rng.random_range(0..4) == 0 {
            rng.random_range(0..8)
        } else {
            n
        }
    };
    let body = match rng.random_range(0..20) {
        0 | 1 => Body::Hello(Hello {
            step,
            period_ns: if rng.random_range(0..20) == 0 {
                rng.next_u64()
            } else {
                5_000_000
            },
            design: if rng.random_range(0..20) == 0 {
                [7; 32]
            } else {
                design
            },
        }),
        2 => Body::Uplink(Uplink {
            step,
            command: Command::Input(vec(rng, 1)),
        }),
        3 => {
            // Garbage payload under a valid tag: the payload parsers must refuse it.
            let mut b = encode(
                &Packet::new(session, Body::Uplink(Uplink::empty(step))),
                key,
            );
            b.truncate(b.len() - 16);
            b[5] = rng.random_range(0..9);
            let extra = rng.random_range(0..64);
            b.extend((0..extra).map(|_| rng.random::<u8>()));
            let n = (b.len() - 28) as u32;
            b[24..28].copy_from_slice(&n.to_le_bytes());
            let t = tag(&b, key);
            b.extend_from_slice(&t);
            return b;
        }
        _ => {
            let (nx, nu) = (dim(rng, nx), dim(rng, nu));
            let ns = dim(rng, 0);
            Body::Downlink(Downlink {
                step,
                x: vec(rng, nx),
                u: vec(rng, nu),
                s: vec(rng, ns),
            })
        }
    };
    encode(&Packet::new(session, body), key)
}

/// Feeds `n` packets; returns (computed steps, node errors).
fn feed(
    node: &mut ControllerNode,
    key: &Key,
    design: [u8; 32],
    shape: (bool, usize, usize),
    seed: u64,
) -> (u64, u64) {
    let n = count();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut now = 1_000_000u64;
    let (mut computed, mut errors) = (0, 0);
    let session = 1_000_000_007u64;
    for _ in 0..n {
        now += rng.random_range(0..2_000_000);
        // The step a real actuator would be at, so that sessions run on.
        let near = node.next_step().max(now / 5_000_000);
        let at = (node.session().unwrap_or(session), near);
        let d = datagram(&mut rng, key, at, design, shape);
        if node.on_datagram(now, &d).is_err() {
            errors += 1;
        }
        while let Some(out) = node.poll(now) {
            computed += 1;
            match &out.command {
                Command::Input(v) => assert!(v.iter().all(|v| v.is_finite()), "{out:?}"),
                Command::Sequence { inputs, .. } => {
                    assert!(inputs.iter().flatten().all(|v| v.is_finite()), "{out:?}")
                }
                Command::Empty => {}
            }
            // A long poll loop means the clock jumped: the node skips to the next step itself.
            if computed % 1_000_000 == 0 {
                break;
            }
        }
    }
    (computed, errors)
}

fn count() -> u64 {
    if std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1") {
        1_000_000
    } else {
        20_000
    }
}

#[test]
fn random_authenticated_packets_never_panic_the_controller_node() {
    let (r, design) = resolved();
    let mut node = daemon::controller::build_node(&r);
    let t0 = std::time::Instant::now();
    let (nx, nu) = (r.design.model.n(), r.design.model.m());
    let (computed, errors) = feed(&mut node, &r.key, design, (false, nx, nu), 1);
    let c = node.counters();
    eprintln!(
        "{} packets in {:?}: {computed} steps computed, {errors} refused hellos, {c:?}",
        count(),
        t0.elapsed()
    );
    // The packets reach every stage: sessions run, steps are computed, each refusal occurs.
    assert!(computed > count() / 10, "{computed} steps computed");
    assert!(c.accepted > count() / 10, "{c:?}");
    assert!(
        c.invalid > 0 && c.malformed > 0 && c.duplicate > 0 && c.early > 0,
        "{c:?}"
    );
    // Without the receive limits, the controller itself meets the huge numbers (of the
    // design's dimensions: that check is the node's, not the controller's).
    let mut bare = daemon::controller::build_node(&r).with_limits(Limits {
        nx: None,
        nu: None,
        max_abs: f64::INFINITY,
    });
    let (computed, _) = feed(&mut bare, &r.key, design, (true, nx, nu), 2);
    assert!(computed > 0);
}
