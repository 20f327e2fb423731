//! Decoding arbitrary bytes must never panic; whatever decodes must re-encode to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let key = wire::Key::from_bytes([0x42; 32]);
    let _ = wire::peek_header(data);
    if let Ok(p) = wire::decode(data, &key) {
        assert_eq!(wire::encode(&p, &key), data);
    }
    // Also drive the payload parsers: re-tag the input so that it passes authentication.
    if data.len() >= 44 {
        let mut b = data[..data.len() - 16].to_vec();
        b[0..4].copy_from_slice(b"SLPK");
        b[4] = wire::packet::VERSION;
        let n = (b.len() - 28) as u32;
        b[24..28].copy_from_slice(&n.to_le_bytes());
        let tag = wire::tag(&b, &key);
        b.extend_from_slice(&tag);
        if let Ok(p) = wire::decode(&b, &key) {
            assert_eq!(wire::encode(&p, &key), b);
        }
    }
});
