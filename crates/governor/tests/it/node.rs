//! The controller node's timing and session logic, driven by a scripted clock.

use std::sync::{Arc, Mutex};

use governor::Controller;
use governor::node::{Accepted, ControllerNode, NodeTiming};
use wire::{Body, Command, Downlink, Key, Packet, Reject, encode};

const T: u64 = 1_000_000;
const LAT: u64 = 50_000;

type Calls = Arc<Mutex<Vec<(u64, Option<u64>)>>>;

/// Records every call; sends the step number as the input.
struct Probe {
    calls: Calls,
}

impl Controller for Probe {
    fn name(&self) -> &'static str {
        "probe"
    }
    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, _r: &[f64]) -> Command {
        self.calls
            .lock()
            .unwrap()
            .push((t, downlink.map(|d| d.step)));
        Command::Input(vec![t as f64])
    }
}

fn key() -> Key {
    Key::from_bytes([5; 32])
}

fn down(session: u64, step: u64, k: &Key) -> Vec<u8> {
    encode(
        &Packet::new(
            session,
            Body::Downlink(Downlink {
                step,
                x: vec![0.0],
                u: vec![0.0],
                s: vec![],
            }),
        ),
        k,
    )
}

fn node() -> (ControllerNode, Calls, Arc<Mutex<u32>>) {
    let calls: Calls = Arc::default();
    let starts = Arc::new(Mutex::new(0u32));
    let (c2, s2) = (calls.clone(), starts.clone());
    let node = ControllerNode::new(
        key(),
        NodeTiming::new(T),
        Box::new(move |_d| {
            *s2.lock().unwrap() += 1;
            Ok(Box::new(Probe { calls: c2.clone() }) as Box<dyn Controller>)
        }),
        Box::new(|t| vec![t as f64]),
    );
    (node, calls, starts)
}

/// Runs the node on a clock sampled every 10 µs from `from` to `to`, delivering `packets`
/// (arrival time, datagram); returns the steps computed with their send deadlines.
fn drive(
    n: &mut ControllerNode,
    from: u64,
    to: u64,
    mut packets: Vec<(u64, Vec<u8>)>,
) -> Vec<(u64, u64, u64)> {
    packets.sort_by_key(|p| p.0);
    let mut out = Vec::new();
    let mut i = 0;
    let mut now = from;
    while now < to {
        while i < packets.len() && packets[i].0 <= now {
            n.on_datagram(now, &packets[i].1).unwrap().ok();
            i += 1;
        }
        while let Some(s) = n.poll(now) {
            out.push((s.step, now, s.send_by_ns));
        }
        now += 10_000;
    }
    out
}

#[test]
fn follows_the_actuator_one_command_per_step_in_time() {
    let (mut n, calls, _) = node();
    let k = key();
    let session = 1000;
    let packets: Vec<_> = (0..50)
        .map(|s| (s * T + LAT, down(session, s, &k)))
        .collect();
    let out = drive(&mut n, 0, 50 * T, packets);
    assert_eq!(out.len(), 50, "{out:?}");
    for (j, (step, at, send_by)) in out.iter().enumerate() {
        assert_eq!(*step, j as u64 + 1);
        // computed as soon as the downlink of step-1 arrived, sent before the actuator's tick
        assert_eq!(*at, (step - 1) * T + LAT, "step {step}");
        assert!(at < send_by && *send_by <= step * T + LAT);
    }
    let calls = calls.lock().unwrap();
    // The first packet is the initial condition and it arrived (gamma_0 = 1): the controller
    // built from it is handed it for step 1 too, as the simulator's timing model has it.
    assert_eq!(
        calls[0],
        (1, Some(0)),
        "the first packet is handed at step 1"
    );
    assert!(calls.iter().all(|(t, d)| *d == Some(t - 1)));
}

#[test]
fn a_lost_downlink_is_computed_without_at_the_wait_deadline() {
    let (mut n, calls, _) = node();
    let k = key();
    let packets: Vec<_> = (0..20)
        .filter(|s| !(5..8).contains(s))
        .map(|s| (s * T + LAT, down(7, s, &k)))
        .collect();
    let out = drive(&mut n, 0, 20 * T, packets);
    let steps: Vec<u64> = out.iter().map(|o| o.0).collect();
    assert_eq!(steps, (1..=20).collect::<Vec<_>>());
    let calls = calls.lock().unwrap();
    for t in 6..=8 {
        assert_eq!(calls[t as usize - 1], (t, None));
        let (_, at, _) = out[t as usize - 1];
        // epoch estimate = LAT (min offset); wait 0.3 T after the tick of t-1
        assert_eq!(at, (t - 1) * T + LAT + 3 * T / 10, "step {t}");
    }
    assert_eq!(calls[8], (9, Some(8)));
}

#[test]
fn after_a_stall_steps_past_their_deadline_are_skipped_not_sent_late() {
    let (mut n, calls, _) = node();
    let k = key();
    let mut packets: Vec<_> = (0..10).map(|s| (s * T + LAT, down(3, s, &k))).collect();
    let mut out = drive(&mut n, 0, 10 * T, packets.clone());
    // the controller stalls for 5 periods: packets 10..15 queue up and are read at once
    let wake = 15 * T + 2 * LAT;
    packets = (10..25).map(|s| (s * T + LAT, down(3, s, &k))).collect();
    let queued: Vec<_> = packets
        .iter()
        .filter(|p| p.0 < wake)
        .map(|p| (wake, p.1.clone()))
        .collect();
    let later: Vec<_> = packets.into_iter().filter(|p| p.0 >= wake).collect();
    out.extend(drive(&mut n, wake, 25 * T, [queued, later].concat()));
    for (step, at, send_by) in &out {
        assert!(
            at < send_by,
            "step {step} computed at {at} after its deadline {send_by}"
        );
    }
    let steps: Vec<u64> = out.iter().map(|o| o.0).collect();
    assert!(!steps.contains(&12), "{steps:?}");
    assert!(steps.contains(&16) && steps.contains(&25));
    assert!(steps.windows(2).all(|w| w[0] < w[1]));
    let calls = calls.lock().unwrap();
    // the step right after the stall gets the newest queued packet
    let (t, d) = calls.iter().find(|c| c.0 > 10).unwrap();
    assert_eq!(d.unwrap(), t - 1);
}

#[test]
fn sessions_restart_forward_and_replays_of_old_ones_are_refused() {
    let (mut n, _calls, starts) = node();
    let k = key();
    assert!(matches!(
        n.on_datagram(LAT, &down(100, 0, &k)).unwrap(),
        Ok(Accepted::NewSession { session: 100, .. })
    ));
    assert!(n.on_datagram(T + LAT, &down(100, 1, &k)).unwrap().is_ok());
    // an older session replayed while the current one is alive: refused
    assert!(matches!(
        n.on_datagram(T + 2 * LAT, &down(50, 9, &k)).unwrap(),
        Err(Reject::OtherSession { .. })
    ));
    // forged
    assert_eq!(
        n.on_datagram(T + 3 * LAT, &down(100, 2, &Key::from_bytes([9; 32])))
            .unwrap(),
        Err(Reject::BadTag)
    );
    // duplicate
    assert!(matches!(
        n.on_datagram(T + 4 * LAT, &down(100, 1, &k)).unwrap(),
        Err(Reject::Duplicate { .. })
    ));
    assert_eq!(*starts.lock().unwrap(), 1);
    // the actuator restarts: a newer session is adopted at once, from its first packet
    assert!(matches!(
        n.on_datagram(2 * T, &down(200, 0, &k)).unwrap(),
        Ok(Accepted::NewSession { session: 200, .. })
    ));
    assert_eq!(n.next_step(), 1);
    assert_eq!(*starts.lock().unwrap(), 2);
    // an older session after the current one went silent for more than the timeout: adopted
    let late = 2 * T + 2_000_000_000;
    assert!(matches!(
        n.on_datagram(late, &down(100, 5, &k)).unwrap(),
        Ok(Accepted::NewSession { session: 100, .. })
    ));
    assert_eq!(n.next_step(), 6);
    let c = n.counters();
    assert_eq!((c.bad_tag, c.duplicate), (1, 1));
}

#[test]
fn junk_never_panics_and_is_counted() {
    let (mut n, _, _) = node();
    let mut state = 1u64;
    for len in 0..400usize {
        let d: Vec<u8> = (0..len)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 56) as u8
            })
            .collect();
        assert!(n.on_datagram(len as u64, &d).unwrap().is_err());
    }
    assert_eq!(n.counters().malformed + n.counters().bad_tag, 400);
    assert!(
        n.poll(1_000_000_000).is_none(),
        "no session, nothing to compute"
    );
}
