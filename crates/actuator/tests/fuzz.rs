//! Property test of the plant side: authenticated random packets (random bodies, dimensions,
//! NaN/inf/1e308, steps, sessions) fed to [`ActuatorNode`] for every actuator law, with the
//! admissibility monitor on and off. No panic; the applied input always has the actuator's
//! dimension and stays finite, so the downlink always encodes; with the monitor on, every change
//! of the RG laws' input is admissible for the state it was applied at.
//!
//! 20,000 packets by default; `SAFELOOP_FULL=1` feeds 1,000,000.

use actuator::monitor::{MonitorSet, PairRows, Rollout};
use actuator::node::ActuatorNode;
use actuator::{Integrator, Monitor, MpcActuator, SequenceBuffer, SmartActuator, ZeroOrderHold};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wire::{Body, Command, Downlink, Key, Packet, Probe, Uplink};

const SESSION: u64 = 0x5e55;

fn packets() -> u64 {
    if std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1") {
        1_000_000
    } else {
        20_000
    }
}

fn boxed(n: usize, m: usize, limit: f64) -> PairRows {
    let mut rows = Vec::new();
    for i in 0..n + m {
        for s in [1.0, -1.0] {
            let mut r = vec![0.0; n + m];
            r[i] = s;
            rows.push(r);
        }
    }
    let rhs = vec![limit; rows.len()];
    PairRows { rows, rhs }
}

/// |x_i| <= 1, |v| <= 1 and x_0 + v <= 1.5 (n = 2, m = 1); with `rollout`, a double integrator.
fn set(rollout: bool) -> MonitorSet {
    let mut pairs = boxed(2, 1, 1.0);
    pairs.rows.push(vec![1.0, 0.0, 1.0]);
    pairs.rhs.push(1.5);
    MonitorSet {
        n: 2,
        m: 1,
        pairs,
        rollout: rollout.then(|| Rollout {
            a: vec![vec![1.0, 0.1], vec![0.0, 1.0]],
            b: vec![vec![0.0], vec![0.1]],
            stage: boxed(2, 1, 1.0),
        }),
        tolerance: 1e-9,
        deviation: None,
    }
}

fn value(rng: &mut ChaCha8Rng) -> f64 {
    match rng.random_range(0..12) {
        0 => f64::NAN,
        1 => [f64::INFINITY, f64::NEG_INFINITY][rng.random_range(0..2)],
        2 => [1e308, -1e308, f64::MAX, f64::MIN][rng.random_range(0..4)],
        3 => [0.0, -0.0, f64::MIN_POSITIVE, 5e-324][rng.random_range(0..4)],
        4 => rng.random_range(-1e6..1e6),
        _ => rng.random_range(-2.0..2.0),
    }
}

fn vector(rng: &mut ChaCha8Rng, usual: usize) -> Vec<f64> {
    let len = if rng.random_bool(0.8) {
        usual
    } else {
        rng.random_range(0..6)
    };
    (0..len).map(|_| value(rng)).collect()
}

fn step(rng: &mut ChaCha8Rng, t: u64) -> u64 {
    match rng.random_range(0..8) {
        0 => rng.random(),
        1 => u64::MAX,
        2 => 0,
        3 => t.saturating_sub(rng.random_range(1..5)),
        4 => t.saturating_add(rng.random_range(1..5)),
        _ => t,
    }
}

fn packet(rng: &mut ChaCha8Rng, t: u64) -> Packet {
    let session = match rng.random_range(0..10) {
        0 => rng.random(),
        1 => SESSION + 1,
        _ => SESSION,
    };
    let s = step(rng, t);
    let body = match rng.random_range(0..10) {
        0 => Body::Downlink(Downlink {
            step: s,
            x: vector(rng, 2),
            u: vector(rng, 1),
            s: vector(rng, 1),
        }),
        1 => Body::Probe(Probe {
            step: s,
            sent_ns: rng.random(),
            period_us: rng.random(),
            report: Default::default(),
        }),
        2 => Body::Uplink(Uplink::empty(s)),
        3..=5 => Body::Uplink(Uplink {
            step: s,
            command: Command::Input(vector(rng, 1)),
        }),
        _ => {
            let len = match rng.random_range(0..5) {
                0 => 0,
                1 => rng.random_range(50..300),
                _ => rng.random_range(1..25),
            };
            Body::Uplink(Uplink {
                step: s,
                command: Command::Sequence {
                    q: step(rng, t),
                    inputs: (0..len).map(|_| vector(rng, 1)).collect(),
                },
            })
        }
    };
    Packet {
        session,
        flags: rng.random(),
        body,
    }
}

fn actuator(law: usize, monitor: bool, x0: &[f64]) -> Box<dyn SmartActuator> {
    let mon = |rollout| monitor.then(|| Monitor::new(&set(rollout)).unwrap());
    match law {
        0 => Box::new(ZeroOrderHold::monitored(vec![0.0], mon(false)).unwrap()),
        1 => Box::new(Integrator::monitored(vec![0.0], mon(false)).unwrap()),
        2 => Box::new(
            MpcActuator::monitored(vec![vec![-1.0, -1.5]], x0, vec![0.0], mon(true)).unwrap(),
        ),
        _ => Box::new(SequenceBuffer::new(vec![0.0]).unwrap()),
    }
}

#[test]
fn random_authenticated_packets_never_panic_and_keep_the_input_finite() {
    let total = packets();
    let started = std::time::Instant::now();
    let key = Key::from_bytes([7; 32]);
    let check = Monitor::new(&set(false)).unwrap();
    let mut fed = 0u64;
    let mut refused = 0u64;
    let mut round = 0u64;
    while fed < total {
        let law = (round % 4) as usize;
        let monitor = (round / 4).is_multiple_of(2);
        let mut rng = ChaCha8Rng::seed_from_u64(round);
        round += 1;
        let x0 = [0.0, 0.0];
        let mut node = ActuatorNode::new(actuator(law, monitor, &x0), key.clone(), SESSION);
        let first = node.start(&x0);
        assert_eq!(first.u, vec![0.0]);
        let mut t = 0u64;
        let mut x = vec![0.0, 0.0];
        let mut prev_u = first.u.clone();
        for _ in 0..500 {
            if fed >= total {
                break;
            }
            t = match rng.random_range(0..50) {
                0 => t.saturating_add(rng.random_range(2..1_000_000)),
                _ => t.saturating_add(1),
            };
            if t == u64::MAX {
                break;
            }
            let k = rng.random_range(0..4);
            let arrived: Vec<Packet> = (0..k).map(|_| packet(&mut rng, t)).collect();
            fed += k as u64;
            // The measured state: mostly a small finite one, sometimes broken.
            x = match rng.random_range(0..20) {
                0 => vec![f64::NAN, 0.0],
                1 => vec![1e308, -1e308],
                2 => vec![0.0],
                _ => x
                    .iter()
                    .map(|v| (v + rng.random_range(-0.1..0.1)).clamp(-1.2, 1.2))
                    .collect(),
            };
            let out = node.tick(t, arrived, &x);
            assert_eq!(
                out.u.len(),
                1,
                "law {law}: input of dimension {}",
                out.u.len()
            );
            assert!(out.u[0].is_finite(), "law {law}: u = {:?}", out.u);
            // A changed input of the RG laws was admitted by the monitor at this x.
            if monitor && law < 2 && out.u != prev_u {
                assert!(
                    check.admits(&x, &out.u),
                    "law {law}: applied {:?} at {x:?}",
                    out.u
                );
            }
            prev_u.clone_from(&out.u);
            if out.downlink.x.iter().all(|v| v.is_finite()) {
                let bytes = wire::encode(&Packet::new(SESSION, Body::Downlink(out.downlink)), &key);
                assert!(!bytes.is_empty());
            }
        }
        refused += node.inadmissible();
    }
    println!(
        "{fed} random authenticated packets in {round} sessions, {refused} refused by the monitor, no panic ({:.1} s)",
        started.elapsed().as_secs_f64()
    );
    assert!(fed >= total);
    assert!(refused > 0);
}
