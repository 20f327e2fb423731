//! Prints the test vectors of docs/protocol.md: the loop key, then one packet per line.
use wire::*;
fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}
fn main() {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    let key = Key::from_bytes(k).for_loop(1);
    println!("{}", hex(key.as_bytes()));
    let s = 0x0123_4567_89ab_cdef;
    let pk = [
        Packet::new(s, Body::Uplink(Uplink::empty(7))),
        Packet::new(
            s,
            Body::Uplink(Uplink {
                step: 42,
                command: Command::Input(vec![1.5]),
            }),
        ),
        Packet::new(
            s,
            Body::Downlink(Downlink {
                step: 41,
                x: vec![1.0, -2.0],
                u: vec![0.5],
                s: vec![],
            }),
        ),
        Packet::new(
            s,
            Body::Uplink(Uplink {
                step: 43,
                command: Command::Sequence {
                    q: 41,
                    inputs: vec![vec![1.0], vec![2.0]],
                },
            }),
        ),
        Packet::new(
            s,
            Body::Hello(Hello {
                step: 0,
                period_ns: 5_000_000,
                design: [0xaa; 32],
            }),
        ),
    ];
    for p in &pk {
        println!("{}", hex(&encode(p, &key)));
    }
}
