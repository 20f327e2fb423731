//! Protocol version 2: HKDF-SHA256 against RFC 5869, the per-loop key, the test vectors of
//! docs/protocol.md (against `wire::encode` and, independently, a Python implementation), the
//! hello, the receive limits and the socket thread's step window, and key-file hygiene.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use wire::*;

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn shared() -> Key {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    Key::from_bytes(k)
}

const SESSION: u64 = 0x0123_4567_89ab_cdef;

fn protocol_md() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/protocol.md")
}

#[test]
fn hkdf_matches_rfc_5869() {
    // RFC 5869 appendix A, test cases 1 and 3 (3: no salt, no info).
    let mut okm = [0u8; 42];
    hkdf_sha256(
        &unhex("000102030405060708090a0b0c"),
        &[0x0b; 22],
        &unhex("f0f1f2f3f4f5f6f7f8f9"),
        &mut okm,
    );
    assert_eq!(
        okm.to_vec(),
        unhex(
            "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865"
        )
    );
    hkdf_sha256(&[], &[0x0b; 22], &[], &mut okm);
    assert_eq!(
        okm.to_vec(),
        unhex(
            "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8"
        )
    );
    // Test case 2: long inputs, three blocks of output.
    let ikm: Vec<u8> = (0x00..0x50).collect();
    let salt: Vec<u8> = (0x60..0xb0).collect();
    let info: Vec<u8> = (0xb0..=0xff).collect();
    let mut okm = [0u8; 82];
    hkdf_sha256(&salt, &ikm, &info, &mut okm);
    assert_eq!(
        okm.to_vec(),
        unhex(
            "b11e398dc80327a1c8e7f78c596a49344f012eda2d4efad8a050cc4c19afa97c59045a99cac7827271cb41c65e590e09da3275600c2f09b8367793a9aca3db71cc30c58179ec3e87c14c01d5c1f3434f1d87"
        )
    );
}

/// The `name: hex` lines of the page's vector block.
fn doc_vectors() -> Vec<(String, Vec<u8>)> {
    let text = std::fs::read_to_string(protocol_md()).unwrap();
    let start = text.find("## Test vectors").expect("vector section");
    let block = &text[start..];
    let open = block.find("```text\n").expect("vector block") + 8;
    let close = open + block[open..].find("```").unwrap();
    block[open..close]
        .lines()
        .map(|l| {
            let (name, hex) = l.rsplit_once(": ").unwrap();
            (name.to_string(), unhex(hex.trim()))
        })
        .collect()
}

#[test]
fn the_pages_vectors_are_what_encode_writes() {
    let key = shared().for_loop(1);
    let packets = [
        Packet::new(SESSION, Body::Uplink(Uplink::empty(7))),
        Packet::new(
            SESSION,
            Body::Uplink(Uplink {
                step: 42,
                command: Command::Input(vec![1.5]),
            }),
        ),
        Packet::new(
            SESSION,
            Body::Downlink(Downlink {
                step: 41,
                x: vec![1.0, -2.0],
                u: vec![0.5],
                s: vec![],
            }),
        ),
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
        Packet::new(
            SESSION,
            Body::Hello(Hello {
                step: 0,
                period_ns: 5_000_000,
                design: [0xaa; 32],
            }),
        ),
    ];
    let doc = doc_vectors();
    assert_eq!(doc.len(), 1 + packets.len());
    assert_eq!(doc[0].0, "loop-key");
    assert_eq!(doc[0].1, key.as_bytes().to_vec());
    for (p, (name, bytes)) in packets.iter().zip(&doc[1..]) {
        assert_eq!(&encode(p, &key), bytes, "{name}");
        assert_eq!(&decode(bytes, &key).unwrap(), p, "{name}");
        // Tagged with the shared key itself, or another loop's, the same bytes are forged.
        assert_eq!(decode(bytes, &shared()), Err(DecodeError::BadTag), "{name}");
        assert_eq!(
            decode(bytes, &shared().for_loop(2)),
            Err(DecodeError::BadTag)
        );
    }
}

#[test]
fn an_independent_python_implementation_agrees_with_the_page() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/vectors.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(protocol_md())
        .output()
        .expect("python3 runs (CI has it)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("6 vectors and 3 RFC 5869 cases: ok"),
        "{stdout}"
    );
}

#[test]
fn loop_keys_differ_per_loop_and_from_the_shared_key() {
    let k = shared();
    let (a, b) = (k.for_loop(1), k.for_loop(2));
    assert_ne!(a, b);
    assert_ne!(a, k);
    assert_eq!(a, shared().for_loop(1), "derivation is deterministic");
    let up = encode(&Packet::new(5, Body::Uplink(Uplink::empty(3))), &a);
    let mut rx = Receiver::new(b, 5, Role::Actuator);
    assert_eq!(rx.screen(&up, 3), Err(Reject::BadTag));
    assert_eq!(rx.counters().bad_tag, 1);
}

fn input(step: u64, v: Vec<f64>, key: &Key) -> Vec<u8> {
    encode(
        &Packet::new(
            5,
            Body::Uplink(Uplink {
                step,
                command: Command::Input(v),
            }),
        ),
        key,
    )
}

#[test]
fn the_socket_threads_window_drops_stale_future_duplicate_and_invalid_packets() {
    let key = shared().for_loop(9);
    let limits = Limits {
        nx: None,
        nu: Some(1),
        ..Limits::default()
    };
    let mut rx = Receiver::new(key.clone(), 5, Role::Actuator).with_limits(limits);
    assert!(rx.screen(&input(10, vec![1.0], &key), 10).is_ok());
    assert!(matches!(
        rx.screen(&input(10, vec![1.0], &key), 10),
        Err(Reject::Duplicate { .. })
    ));
    assert!(matches!(
        rx.screen(&input(9, vec![1.0], &key), 10),
        Err(Reject::Late { .. })
    ));
    assert!(matches!(
        rx.screen(&input(10 + WINDOW + 1, vec![1.0], &key), 10),
        Err(Reject::Early { .. })
    ));
    assert!(rx.screen(&input(10 + WINDOW, vec![1.0], &key), 10).is_ok());
    assert_eq!(
        rx.screen(&input(13, vec![1.0, 2.0], &key), 11),
        Err(Reject::Invalid("input dimension"))
    );
    assert_eq!(
        rx.screen(&input(13, vec![1e308], &key), 11),
        Err(Reject::Invalid("magnitude"))
    );
    let c = rx.counters();
    assert_eq!(
        (c.duplicate, c.late, c.early, c.invalid),
        (1, 1, 1, 2),
        "{c:?}"
    );
    // The window follows the tick counter: step 13 is fine once 11 is being applied.
    assert!(rx.screen(&input(13, vec![-1.0], &key), 11).is_ok());
}

#[test]
fn downlinks_of_other_dimensions_or_huge_numbers_are_invalid_for_the_controller() {
    let key = shared();
    let limits = Limits {
        nx: Some(2),
        nu: Some(1),
        ..Limits::default()
    };
    let mut rx = Receiver::new(key.clone(), 5, Role::Controller).with_limits(limits);
    let dl = |step, x: Vec<f64>, u: Vec<f64>| {
        encode(
            &Packet::new(
                5,
                Body::Downlink(Downlink {
                    step,
                    x,
                    u,
                    s: vec![],
                }),
            ),
            &key,
        )
    };
    assert_eq!(
        rx.accept_newest(&dl(1, vec![0.0; 3], vec![0.0])),
        Err(Reject::Invalid("state dimension"))
    );
    assert_eq!(
        rx.accept_newest(&dl(1, vec![0.0; 2], vec![0.0; 2])),
        Err(Reject::Invalid("input dimension"))
    );
    assert_eq!(
        rx.accept_newest(&dl(1, vec![1e308, 0.0], vec![0.0])),
        Err(Reject::Invalid("magnitude"))
    );
    assert!(rx.accept_newest(&dl(1, vec![1.0, 0.0], vec![0.0])).is_ok());
    assert_eq!(rx.counters().invalid, 3);
    assert_eq!(
        rx.last_accepted(),
        Some(1),
        "invalid packets do not move the step"
    );
}

fn key_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wire-keys-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_mode(path: &Path, bytes: &[u8], mode: u32) {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::write(path, bytes).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[test]
fn key_files_must_be_private_bounded_and_not_all_zero() {
    let dir = key_dir("hygiene");
    let good = "ab".repeat(32);
    let k = dir.join("k");
    for mode in [0o644, 0o640, 0o604, 0o777, 0o660] {
        write_mode(&k, good.as_bytes(), mode);
        let e = Key::from_file(&k).unwrap_err();
        assert!(
            matches!(e, KeyError::Mode { mode: m, .. } if m == mode),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("{mode:04o}")) && msg.contains(&*k.to_string_lossy()),
            "{msg}"
        );
        assert_eq!(e.exit_code(), 2);
    }
    for mode in [0o600, 0o400] {
        write_mode(&k, good.as_bytes(), mode);
        assert_eq!(Key::from_file(&k).unwrap(), Key::from_bytes([0xab; 32]));
    }
    write_mode(&k, &[0u8; 32], 0o600);
    assert!(matches!(Key::from_file(&k), Err(KeyError::AllZero { .. })));
    write_mode(&k, "00".repeat(32).as_bytes(), 0o600);
    assert!(matches!(Key::from_file(&k), Err(KeyError::AllZero { .. })));
    // Long padding around a valid key is still more than a key can be.
    write_mode(&k, format!("{good}{}", " ".repeat(2000)).as_bytes(), 0o600);
    let e = Key::from_file(&k).unwrap_err().to_string();
    assert!(e.contains("more than 1024 bytes"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_symlink_to_dev_zero_fails_at_once() {
    let dir = key_dir("zero");
    let link = dir.join("k");
    std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
    let t0 = Instant::now();
    let e = Key::from_file(&link).unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
    assert!(matches!(e, KeyError::NotAFile { .. }), "{e}");
    assert!(e.to_string().contains("not a regular file"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
