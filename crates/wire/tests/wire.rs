//! Packet format: round trips, byte-level test vectors (those of docs/protocol.md), the
//! receiver's rejections and counters, and decoding arbitrary bytes without panicking.

use proptest::prelude::*;
use wire::*;

fn test_key() -> Key {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    Key::from_bytes(k)
}

const SESSION: u64 = 0x0123_4567_89ab_cdef;

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn vectors() -> Vec<(Packet, &'static str)> {
    vec![
        (
            Packet::new(SESSION, Body::Uplink(Uplink::empty(7))),
            "534c504b02020000efcdab896745230107000000000000000000000042dda046cdf336f15f3c98428c3f4623",
        ),
        (
            Packet::new(
                SESSION,
                Body::Uplink(Uplink {
                    step: 42,
                    command: Command::Input(vec![1.5]),
                }),
            ),
            "534c504b02030000efcdab89674523012a000000000000000a0000000100000000000000f83f7e5eb27d3ba3aca1a7f403b8a862e7c1",
        ),
        (
            Packet::new(
                SESSION,
                Body::Downlink(Downlink {
                    step: 41,
                    x: vec![1.0, -2.0],
                    u: vec![0.5],
                    s: vec![],
                }),
            ),
            "534c504b02010000efcdab896745230129000000000000001e000000020001000000000000000000f03f00000000000000c0000000000000e03f6548b9c0b285c5562efa2ab8b4bea1c6",
        ),
        (
            Packet::new(
                SESSION,
                Body::Uplink(Uplink {
                    step: 43,
                    command: Command::Sequence {
                        q: 41,
                        inputs: vec![vec![1.0], vec![2.0]],
                    },
                }),
            ),
            "534c504b02040000efcdab89674523012b000000000000001c000000290000000000000002000100000000000000f03f0000000000000040b8c199c975529f00d68efb4635286af6",
        ),
    ]
}

#[test]
fn test_vectors_encode_and_decode() {
    // Version 2 tags with the loop key of loop 1.
    let key = test_key().for_loop(1);
    for (p, hex) in vectors() {
        let bytes = unhex(hex);
        assert_eq!(encode(&p, &key), bytes, "encoding of {p:?}");
        assert_eq!(decode(&bytes, &key).unwrap(), p);
        assert_eq!(peek_step(&bytes), Some(p.step()));
    }
}

#[test]
fn probe_round_trip_and_fin_flag() {
    let key = test_key();
    let mut p = Packet::new(
        9,
        Body::Probe(Probe {
            step: 1000,
            sent_ns: 1_765_000_000_123_456_789,
            period_us: 5000,
            report: ArrivalReport {
                next: 999,
                in_time: vec![0xff, 0x0f],
                late: vec![0x00, 0x10],
                delays: vec![(998, 120), (997, 4_000_000)],
            },
        }),
    );
    p.flags = FLAG_FIN;
    let b = encode(&p, &key);
    assert_eq!(decode(&b, &key).unwrap(), p);
    assert_eq!(peek_header(&b).unwrap().flags, FLAG_FIN);
}

#[test]
fn encode_refuses_what_decode_would_refuse() {
    let key = test_key();
    let nan = Packet::new(
        1,
        Body::Uplink(Uplink {
            step: 1,
            command: Command::Input(vec![f64::NAN]),
        }),
    );
    assert_eq!(try_encode(&nan, &key), Err(EncodeError::NonFinite("v")));
    let ragged = Packet::new(
        1,
        Body::Uplink(Uplink {
            step: 1,
            command: Command::Sequence {
                q: 0,
                inputs: vec![vec![1.0], vec![]],
            },
        }),
    );
    assert_eq!(try_encode(&ragged, &key), Err(EncodeError::Ragged));
    let huge = Packet::new(
        1,
        Body::Uplink(Uplink {
            step: 1,
            command: Command::Input(vec![0.0; 9000]),
        }),
    );
    assert!(matches!(
        try_encode(&huge, &key),
        Err(EncodeError::TooLarge(_))
    ));
}

#[test]
fn tampering_and_other_keys_fail_the_tag() {
    let key = test_key();
    let bytes = unhex(vectors()[1].1);
    let other = Key::from_bytes([7u8; 32]);
    assert_eq!(decode(&bytes, &other), Err(DecodeError::BadTag));
    for i in 0..bytes.len() {
        let mut b = bytes.clone();
        b[i] ^= 0x01;
        assert!(decode(&b, &key).is_err(), "bit flip at byte {i} accepted");
    }
}

fn uplink(step: u64, session: u64, key: &Key) -> Vec<u8> {
    encode(
        &Packet::new(
            session,
            Body::Uplink(Uplink {
                step,
                command: Command::Input(vec![step as f64]),
            }),
        ),
        key,
    )
}

#[test]
fn actuator_receiver_rejects_and_counts_each_reason() {
    let key = test_key();
    let mut rx = Receiver::new(key.clone(), SESSION, Role::Actuator);
    assert!(rx.accept_for_step(&uplink(5, SESSION, &key), 5).is_ok());
    // duplicate of the accepted step, and a replay of an older one
    assert!(matches!(
        rx.accept_for_step(&uplink(5, SESSION, &key), 6),
        Err(Reject::Duplicate { .. })
    ));
    assert!(matches!(
        rx.accept_for_step(&uplink(3, SESSION, &key), 6),
        Err(Reject::Duplicate { .. })
    ));
    // forged: right layout, wrong key
    let forged = uplink(6, SESSION, &Key::from_bytes([1u8; 32]));
    assert_eq!(rx.accept_for_step(&forged, 6), Err(Reject::BadTag));
    // other session
    assert!(matches!(
        rx.accept_for_step(&uplink(6, 99, &key), 6),
        Err(Reject::OtherSession { .. })
    ));
    // a downlink reflected back at the actuator
    let dl = encode(
        &Packet::new(
            SESSION,
            Body::Downlink(Downlink {
                step: 6,
                x: vec![],
                u: vec![],
                s: vec![],
            }),
        ),
        &key,
    );
    assert_eq!(rx.accept_for_step(&dl, 6), Err(Reject::WrongKind));
    // late: meant for step 7, arrives when step 8 is about to be applied
    assert!(matches!(
        rx.accept_for_step(&uplink(7, SESSION, &key), 8),
        Err(Reject::Late { .. })
    ));
    // early
    assert!(matches!(
        rx.accept_for_step(&uplink(10, SESSION, &key), 8),
        Err(Reject::Early { .. })
    ));
    // garbage
    assert!(matches!(
        rx.accept_for_step(b"hello", 8),
        Err(Reject::Malformed(_))
    ));
    assert!(rx.accept_for_step(&uplink(8, SESSION, &key), 8).is_ok());
    let c = rx.counters();
    assert_eq!(
        c,
        RejectCounters {
            accepted: 2,
            malformed: 1,
            bad_tag: 1,
            other_session: 1,
            wrong_kind: 1,
            duplicate: 2,
            late: 1,
            early: 1,
            invalid: 0,
            unverified: 0,
        }
    );
    assert_eq!(c.rejected(), 8);
}

/// The two-thread split (socket thread authenticates, control thread admits) must decide and
/// count exactly as the one-call filter, on every mix of good, forged, foreign, junk, duplicate,
/// late and early datagrams.
#[test]
fn split_receiver_matches_the_one_call_filter() {
    let key = test_key();
    let other_key = Key::from_bytes([7u8; 32]);
    let mut state = 0x1234_5678_u64;
    let mut rnd = |n: u64| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) % n
    };
    for _trial in 0..200 {
        let mut one = Receiver::new(key.clone(), SESSION, Role::Actuator);
        let mut auth = Receiver::new(key.clone(), SESSION, Role::Actuator);
        let mut admit = Receiver::new(key.clone(), SESSION, Role::Actuator);
        let mut applying = 1u64;
        for _ in 0..60 {
            let step = (applying as i64 + rnd(5) as i64 - 2).max(0) as u64;
            let d = match rnd(6) {
                0 => uplink(step, SESSION, &other_key),
                1 => uplink(step, SESSION + 1, &key),
                2 => vec![0u8; rnd(40) as usize],
                _ => uplink(step, SESSION, &key),
            };
            let a = one.accept_for_step(&d, applying);
            let b = auth
                .authenticate(&d)
                .and_then(|p| admit.admit_for_step(p, applying));
            assert_eq!(a, b);
            if rnd(3) == 0 {
                applying += 1;
            }
        }
        assert_eq!(one.counters(), auth.counters().merged(&admit.counters()));
    }
}

#[test]
fn controller_receiver_takes_only_newer_downlinks() {
    let key = test_key();
    let mut rx = Receiver::new(key.clone(), SESSION, Role::Controller);
    let dl = |step| {
        encode(
            &Packet::new(
                SESSION,
                Body::Downlink(Downlink {
                    step,
                    x: vec![0.0],
                    u: vec![],
                    s: vec![],
                }),
            ),
            &key,
        )
    };
    assert!(rx.accept_newest(&dl(10)).is_ok());
    assert!(rx.accept_newest(&dl(12)).is_ok());
    assert!(matches!(
        rx.accept_newest(&dl(11)),
        Err(Reject::Duplicate { .. })
    ));
    assert!(matches!(
        rx.accept_newest(&dl(12)),
        Err(Reject::Duplicate { .. })
    ));
    assert_eq!(
        rx.accept_newest(&uplink(13, SESSION, &key)),
        Err(Reject::WrongKind)
    );
    assert_eq!(rx.last_accepted(), Some(12));
    assert_eq!(rx.counters().duplicate, 2);
}

#[test]
fn key_files() {
    let dir = std::env::temp_dir().join(format!("wire-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let raw = dir.join("raw");
    let private = |p: &std::path::Path| {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o600)).unwrap();
    };
    std::fs::write(&raw, [0x20u8; 32]).unwrap();
    private(&raw);
    assert_eq!(Key::from_file(&raw).unwrap(), Key::from_bytes([0x20; 32]));
    let hex = dir.join("hex");
    std::fs::write(&hex, format!("{}\n", "ab".repeat(32))).unwrap();
    private(&hex);
    assert_eq!(Key::from_file(&hex).unwrap(), Key::from_bytes([0xab; 32]));
    let short = dir.join("short");
    std::fs::write(&short, "abcd\n").unwrap();
    private(&short);
    let e = Key::from_file(&short).unwrap_err().to_string();
    assert!(
        e.contains("4 hex digits") && e.contains("expected 32 raw bytes"),
        "{e}"
    );
    let e = Key::from_file(dir.join("missing")).unwrap_err();
    // The OS error is the source of the message, not part of it: read the whole chain.
    let e = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(": ");
    assert!(e.contains("missing") && e.contains("No such file"), "{e}");
    assert_eq!(format!("{:?}", Key::from_bytes([1; 32])), "Key(<redacted>)");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn arb_vec() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-1e6f64..1e6, 0..6)
}

fn arb_packet() -> impl Strategy<Value = Packet> {
    let body = prop_oneof![
        (any::<u64>(), arb_vec(), arb_vec(), arb_vec())
            .prop_map(|(step, x, u, s)| Body::Downlink(Downlink { step, x, u, s })),
        any::<u64>().prop_map(|s| Body::Uplink(Uplink::empty(s))),
        (any::<u64>(), arb_vec()).prop_map(|(step, v)| Body::Uplink(Uplink {
            step,
            command: Command::Input(v)
        })),
        (any::<u64>(), any::<u64>(), 0usize..5, 0usize..4).prop_map(|(step, q, len, dim)| {
            Body::Uplink(Uplink {
                step,
                command: Command::Sequence {
                    q,
                    inputs: (0..len).map(|i| vec![i as f64; dim]).collect(),
                },
            })
        }),
        (
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
            0usize..4,
            prop::collection::vec((any::<u64>(), any::<u32>()), 0..4)
        )
            .prop_map(|(step, sent_ns, next, nb, delays)| Body::Probe(Probe {
                period_us: (step % 10_000) as u32,
                step,
                sent_ns,
                report: ArrivalReport {
                    next,
                    in_time: vec![0xa5; nb],
                    late: vec![0x5a; nb],
                    delays
                },
            })),
        (any::<u64>(), any::<u64>(), any::<[u8; 32]>()).prop_map(|(step, period_ns, design)| {
            Body::Hello(Hello {
                step,
                period_ns,
                design,
            })
        }),
    ];
    (any::<u64>(), any::<u16>(), body).prop_map(|(session, flags, body)| Packet {
        session,
        flags,
        body,
    })
}

proptest! {
    #[test]
    fn round_trip(p in arb_packet()) {
        let key = test_key();
        let b = encode(&p, &key);
        prop_assert_eq!(peek_step(&b), Some(p.step()));
        prop_assert_eq!(decode(&b, &key).unwrap(), p);
    }

    #[test]
    fn truncations_are_errors(p in arb_packet(), cut in 0usize..400) {
        let key = test_key();
        let b = encode(&p, &key);
        let cut = cut.min(b.len().saturating_sub(1));
        prop_assert!(decode(&b[..cut], &key).is_err());
    }

    #[test]
    fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let key = test_key();
        let _ = decode(&bytes, &key);
        let _ = peek_header(&bytes);
    }

    // Garbage behind a valid header reaches the tag check (and beyond, for the MAC'd case).
    #[test]
    fn authenticated_garbage_payload_never_panics(kind in 0u8..8, payload in prop::collection::vec(any::<u8>(), 0..200)) {
        let key = test_key();
        let mut b = Vec::new();
        b.extend_from_slice(b"SLPK");
        b.push(wire::packet::VERSION);
        b.push(kind);
        b.extend_from_slice(&[0, 0]);
        b.extend_from_slice(&SESSION.to_le_bytes());
        b.extend_from_slice(&3u64.to_le_bytes());
        b.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        b.extend_from_slice(&payload);
        use hmac::{Hmac, KeyInit, Mac};
        let mut m = Hmac::<sha2::Sha256>::new_from_slice(key.as_bytes()).unwrap();
        m.update(&b);
        let tag = m.finalize().into_bytes();
        b.extend_from_slice(&tag[..16]);
        let _ = decode(&b, &key);
    }
}

/// Found by the fuzzer: an empty sequence declaring a nonzero input dimension decoded to the
/// same packet as the canonical one. Every packet has exactly one encoding.
#[test]
fn non_canonical_empty_sequence_is_rejected() {
    let key = test_key();
    let p = Packet::new(
        1,
        Body::Uplink(Uplink {
            step: 2,
            command: Command::Sequence {
                q: 1,
                inputs: vec![],
            },
        }),
    );
    let mut b = encode(&p, &key);
    b.truncate(b.len() - 16);
    b[28 + 10] = 5; // dim = 5 with len = 0
    let t = tag(&b, &key);
    b.extend_from_slice(&t);
    assert!(matches!(decode(&b, &key), Err(DecodeError::Payload(_))));
}
