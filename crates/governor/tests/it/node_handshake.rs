//! Protocol v2 at the controller node: a session starts only after a hello that matches the
//! node's period and design, a mismatch is an error naming the field, and downlinks whose
//! numbers break the design's limits are counted as `invalid` and never reach the controller
//! or the epoch estimate. Also: no panic on a huge state in the Reference Reset.

use std::sync::Arc;

use governor::Controller;
use governor::node::{Accepted, ControllerNode, NodeError, NodeTiming};
use governor::rg::{ReferenceReset, RgDesign, RgOptions};
use plant::builtin::{self, Loop};
use wire::{Body, Command, Downlink, Hello, Key, Limits, Packet, Reject, encode};

const T: u64 = 5_000_000;

struct Echo;

impl Controller for Echo {
    fn name(&self) -> &'static str {
        "echo"
    }
    fn compute(&mut self, t: u64, _d: Option<&Downlink>, _r: &[f64]) -> Command {
        Command::Input(vec![t as f64])
    }
}

fn key() -> Key {
    Key::from_bytes([7; 32]).for_loop(3)
}

fn node(design: [u8; 32]) -> ControllerNode {
    ControllerNode::new(
        key(),
        NodeTiming::new(T),
        Box::new(|_d| Ok(Box::new(Echo) as Box<dyn Controller>)),
        Box::new(|_t| vec![0.0]),
    )
    .with_handshake(design)
    .with_limits(Limits {
        nx: Some(2),
        nu: Some(1),
        ..Limits::default()
    })
}

fn hello(session: u64, period_ns: u64, design: [u8; 32]) -> Vec<u8> {
    encode(
        &Packet::new(
            session,
            Body::Hello(Hello {
                step: 0,
                period_ns,
                design,
            }),
        ),
        &key(),
    )
}

fn down(session: u64, step: u64, x: Vec<f64>) -> Vec<u8> {
    encode(
        &Packet::new(
            session,
            Body::Downlink(Downlink {
                step,
                x,
                u: vec![0.0],
                s: vec![],
            }),
        ),
        &key(),
    )
}

#[test]
fn a_session_starts_only_after_its_matching_hello() {
    let mut n = node([1; 32]);
    assert_eq!(
        n.on_datagram(0, &down(9, 0, vec![0.0, 0.0])).unwrap(),
        Err(Reject::Unverified(9))
    );
    assert!(n.session().is_none() && n.poll(T).is_none());
    assert_eq!(
        n.on_datagram(1, &hello(9, T, [1; 32])).unwrap(),
        Ok(Accepted::Hello(9))
    );
    assert!(matches!(
        n.on_datagram(2, &down(9, 1, vec![0.0, 0.0])).unwrap(),
        Ok(Accepted::NewSession { session: 9, .. })
    ));
    // A newer session (an actuator restart) waits for its own hello too.
    assert_eq!(
        n.on_datagram(3, &down(10, 0, vec![0.0, 0.0])).unwrap(),
        Err(Reject::Unverified(10))
    );
    assert_eq!(n.session(), Some(9));
    n.on_datagram(4, &hello(10, T, [0; 32])).unwrap().unwrap();
    assert!(matches!(
        n.on_datagram(5, &down(10, 0, vec![0.0, 0.0])).unwrap(),
        Ok(Accepted::NewSession { session: 10, .. })
    ));
    assert_eq!(n.counters().unverified, 2);
}

#[test]
fn a_hello_of_another_period_or_design_is_refused_naming_the_field() {
    let mut n = node([1; 32]);
    let e = n.on_datagram(0, &hello(9, 2 * T, [1; 32])).unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Mismatch {
                field: "period",
                ..
            }
        ),
        "{e}"
    );
    assert!(
        e.to_string()
            .contains("period is 10000000 ns, this controller's is 5000000 ns"),
        "{e}"
    );
    assert_eq!(e.exit_code(), 2);
    let e = n.on_datagram(0, &hello(9, T, [2; 32])).unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Mismatch {
                field: "design fingerprint",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains(&"02".repeat(32)), "{e}");
    assert!(n.session().is_none());
    // An actuator configured without a fingerprint (all zero) is checked on its period only.
    assert!(n.on_datagram(0, &hello(9, T, [0; 32])).unwrap().is_ok());
}

#[test]
fn downlinks_breaking_the_limits_are_invalid_and_do_not_skew_the_epoch() {
    let mut n = node([0; 32]);
    n.on_datagram(0, &hello(9, T, [0; 32])).unwrap().unwrap();
    n.on_datagram(100, &down(9, 0, vec![0.0, 0.0]))
        .unwrap()
        .unwrap();
    let first = n.poll(100).expect("the first step is computed at once");
    assert_eq!(first.step, 1);
    let at = n.compute_at_ns();
    // Wrong dimensions and a huge state, with a far-future step and an early arrival: were they
    // taken, the epoch estimate would move by 1000 periods.
    for bad in [
        down(9, 1000, vec![0.0; 3]),
        down(9, 1000, vec![0.0; 2000]),
        down(9, 1000, vec![1e308, 0.0]),
    ] {
        assert!(matches!(
            n.on_datagram(200, &bad).unwrap(),
            Err(Reject::Invalid(_))
        ));
    }
    assert_eq!(n.counters().invalid, 3);
    assert_eq!(n.compute_at_ns(), at, "the epoch estimate is unchanged");
    assert_eq!(n.next_step(), 2);
}

#[test]
fn the_reference_reset_survives_a_huge_state() {
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let design = RgDesign::new(model, &Default::default()).unwrap();
    let n = design.model.n();
    let initial = Downlink {
        step: 0,
        x: vec![0.0; n],
        u: vec![0.0],
        s: vec![],
    };
    let mut rr = ReferenceReset::new(Arc::clone(&design), &initial, RgOptions::default()).unwrap();
    for x0 in [1e308, -1e308, 1e200] {
        let d = Downlink {
            step: 1,
            x: vec![x0; n],
            u: vec![0.0],
            s: vec![],
        };
        let c = rr.compute(2, Some(&d), &[5.0]);
        if let Command::Input(v) = &c {
            assert!(v.iter().all(|v| v.is_finite()), "{c:?}");
        }
    }
}
