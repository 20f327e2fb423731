//! The iceoryx2 plant link: lock-step round trips in one process and across two, the HELLO
//! timeout, a plant that stops answering, stale messages, and vectors the link cannot carry.
//!
//! Every test uses its own service prefix (iceoryx2 keeps services in /tmp/iceoryx2 and
//! /dev/shm; a name shared between tests, or left behind by a killed run, could be opened with
//! other types) and bounds its own time with timeouts. No test asserts absolute timing: the
//! round-trip times are printed, the VM stalls up to ~100 ms.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use daemon::plant_link::{
    ActuatorLink, InputEvent, InputMsg, LinkError, MAX_INPUTS, MAX_STATES, PlantLink,
};

/// Long enough to absorb VM stalls, short enough that a broken link fails the test soon.
const WAIT: Duration = Duration::from_secs(5);
const STEPS: u64 = 2000;
const CHILD_ENV: &str = "SAFELOOP_PLANT_LINK_CHILD";

fn unique_service(test: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "safeloop-test/{test}/{}-{nanos}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A toy plant both sides can compute: x+ = 0.5 x + u_0 + step, per entry.
fn toy_step(x: &[f64], step: u64, u: &[f64]) -> Vec<f64> {
    x.iter()
        .enumerate()
        .map(|(i, v)| 0.5 * v + u[0] + step as f64 + i as f64)
        .collect()
}

fn toy_input(step: u64) -> Vec<f64> {
    vec![(step as f64 * 0.37).sin(), -(step as f64)]
}

const X0: [f64; 4] = [1.0, -2.0, 3.0, 0.25];

/// Serves the toy plant until BYE or until `budget` has passed; returns the inputs served.
fn serve_toy_plant(service: &str, budget: Duration) -> u64 {
    let mut link = PlantLink::open(service).expect("plant opens the link");
    let end = Instant::now() + budget;
    let mut x = X0.to_vec();
    let mut session = None;
    let mut served = 0;
    while Instant::now() < end {
        match link.recv(Duration::from_millis(100)).expect("recv") {
            None => {}
            Some(InputEvent::Hello { session: s }) => {
                if session != Some(s) {
                    session = Some(s);
                    x = X0.to_vec();
                }
                link.publish_state(s, 0, &x, false).expect("publish x_0");
            }
            Some(InputEvent::Input {
                session: s,
                step,
                u,
            }) => {
                assert_eq!(Some(s), session, "input of a session that never said hello");
                x = toy_step(&x, step, &u);
                served += 1;
                link.publish_state(s, step + 1, &x, false)
                    .expect("publish x_step+1");
            }
            Some(InputEvent::Bye { .. }) => return served,
        }
    }
    served
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

/// Drives `steps` lock-step round trips and checks every state; returns the round-trip times.
fn drive_toy_plant(link: &mut ActuatorLink, session: u64, steps: u64) -> Vec<Duration> {
    let x0 = link.hello(session, WAIT).expect("the plant answers HELLO");
    assert_eq!(x0, X0);
    let mut x = x0;
    let mut rtt = Vec::with_capacity(steps as usize);
    for step in 0..steps {
        let u = toy_input(step);
        let t0 = Instant::now();
        link.send_input(session, step, &u).expect("send");
        let reply = link
            .wait_state(session, step + 1, WAIT)
            .expect("wait_state")
            .unwrap_or_else(|| panic!("no state for step {} within {WAIT:?}", step + 1));
        rtt.push(t0.elapsed());
        x = toy_step(&x, step, &u);
        assert_eq!(reply.x, x, "state of step {}", step + 1);
        assert!(!reply.fallen);
    }
    rtt
}

fn report(what: &str, mut rtt: Vec<Duration>) {
    rtt.sort();
    eprintln!(
        "{what}: {} round trips, median {:?}, p99 {:?}, max {:?}",
        rtt.len(),
        percentile(&rtt, 0.5),
        percentile(&rtt, 0.99),
        rtt[rtt.len() - 1]
    );
}

#[test]
fn lock_step_round_trips_between_two_threads() {
    let _serial = crate::harness::serial();
    let service = unique_service("threads");
    let plant = {
        let service = service.clone();
        thread::spawn(move || serve_toy_plant(&service, Duration::from_secs(120)))
    };
    let mut link = ActuatorLink::open(&service).expect("actuator opens the link");
    let rtt = drive_toy_plant(&mut link, 7, STEPS);
    link.bye(7).expect("bye");
    assert_eq!(plant.join().expect("plant thread"), STEPS);
    report("two threads", rtt);
}

/// The plant side of the two-process tests; a no-op unless one of them started this
/// executable with the service in the environment.
#[test]
fn child_plant_process() {
    if let Ok(service) = std::env::var(CHILD_ENV) {
        let served = if std::env::var(SPIN_ENV).is_ok() {
            serve_spinning(&service, Duration::from_secs(120))
        } else {
            serve_toy_plant(&service, Duration::from_secs(120))
        };
        println!("served {served}");
    }
}

const SPIN_ENV: &str = "SAFELOOP_PLANT_LINK_SPIN";

/// [`serve_toy_plant`] polling without ever blocking: the baseline of the listener's cost.
fn serve_spinning(service: &str, budget: Duration) -> u64 {
    let mut link = PlantLink::open(service).expect("plant opens the link");
    let end = Instant::now() + budget;
    let mut x = X0.to_vec();
    let mut served = 0;
    while Instant::now() < end {
        match link.recv(Duration::ZERO).expect("recv") {
            None => std::hint::spin_loop(),
            Some(InputEvent::Hello { session }) => {
                link.publish_state(session, 0, &x, false).expect("x_0")
            }
            Some(InputEvent::Input { session, step, u }) => {
                x = toy_step(&x, step, &u);
                served += 1;
                link.publish_state(session, step + 1, &x, false).expect("x")
            }
            Some(InputEvent::Bye { .. }) => return served,
        }
    }
    served
}

fn spawn_child(service: &str, spin: bool) -> std::process::Child {
    let mut cmd = Command::new(std::env::current_exe().expect("test executable"));
    cmd.args([
        "--exact",
        // The test's path in this binary (the harness matches it exactly).
        "plant_link::child_plant_process",
        "--nocapture",
        "--test-threads=1",
    ])
    .env(CHILD_ENV, service)
    .stdout(Stdio::piped())
    .stderr(Stdio::inherit());
    if spin {
        cmd.env(SPIN_ENV, "1");
    }
    cmd.spawn().expect("spawn the plant process")
}

/// Round-trip times between two processes, blocking listener vs. busy polling on both sides
/// (`cargo test -p daemon --test plant_link -- --ignored --nocapture`); prints, asserts nothing
/// about time.
#[test]
#[ignore = "a measurement, not a check"]
fn round_trip_timing() {
    let _serial = crate::harness::serial();
    let steps = 5000;
    for spin in [false, true] {
        let service = unique_service("timing");
        let mut child = spawn_child(&service, spin);
        let mut link = ActuatorLink::open(&service).expect("open");
        let mut x = link.hello(1, WAIT).expect("hello");
        let mut rtt = Vec::with_capacity(steps);
        for step in 0..steps as u64 {
            let u = toy_input(step);
            let t0 = Instant::now();
            link.send_input(1, step, &u).expect("send");
            let reply = if spin {
                let end = Instant::now() + WAIT;
                loop {
                    if let Some(r) = link.wait_state(1, step + 1, Duration::ZERO).expect("poll") {
                        break r;
                    }
                    assert!(Instant::now() < end, "no state");
                    std::hint::spin_loop();
                }
            } else {
                link.wait_state(1, step + 1, WAIT)
                    .expect("wait")
                    .expect("state")
            };
            rtt.push(t0.elapsed());
            x = toy_step(&x, step, &u);
            assert_eq!(reply.x, x);
        }
        link.bye(1).expect("bye");
        let _ = child.wait();
        let what = if spin {
            "busy polling"
        } else {
            "blocking listener"
        };
        report(&format!("two processes, {what}"), rtt);
    }
}

#[test]
fn lock_step_round_trips_between_two_processes() {
    let _serial = crate::harness::serial();
    let service = unique_service("processes");
    let mut child = spawn_child(&service, false);
    // The actuator opens first here: HELLO is repeated until the child is up.
    let mut link = ActuatorLink::open(&service).expect("actuator opens the link");
    let rtt = drive_toy_plant(&mut link, 11, STEPS);
    link.bye(11).expect("bye");
    let end = Instant::now() + WAIT;
    let status = loop {
        if let Some(status) = child.try_wait().expect("child status") {
            break status;
        }
        if Instant::now() > end {
            let _ = child.kill();
            panic!("the plant process did not exit after BYE");
        }
        thread::sleep(Duration::from_millis(10));
    };
    let out = std::io::read_to_string(child.stdout.take().expect("stdout")).expect("stdout");
    assert!(status.success(), "plant process: {status}\n{out}");
    assert!(out.contains(&format!("served {STEPS}")), "{out}");
    report("two processes", rtt);
}

#[test]
fn hello_without_plant_gives_no_plant_in_bounded_time() {
    let _serial = crate::harness::serial();
    let service = unique_service("no-plant");
    let mut link = ActuatorLink::open(&service).expect("open");
    let t0 = Instant::now();
    let err = link
        .hello(1, Duration::from_millis(300))
        .expect_err("nobody answers");
    let took = t0.elapsed();
    match &err {
        LinkError::NoPlant {
            service: s, waited, ..
        } => {
            assert_eq!(s, &service);
            assert!(*waited >= Duration::from_millis(300), "{waited:?}");
        }
        other => panic!("expected NoPlant, got {other:?}"),
    }
    // Bounded, with generous room for VM stalls.
    assert!(took < Duration::from_secs(5), "{took:?}");
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("service `{service}`")) && msg.contains("safeloop-plant running"),
        "{msg}"
    );
    let five = LinkError::NoPlant {
        service: "safeloop/x".into(),
        waited: Duration::from_millis(5002),
    }
    .to_string();
    assert!(five.contains("within 5 s"), "{five}");
}

#[test]
fn plant_that_stops_answering_makes_wait_state_return_none() {
    let _serial = crate::harness::serial();
    let service = unique_service("silent");
    let plant = {
        let service = service.clone();
        thread::spawn(move || {
            let mut link = PlantLink::open(&service).expect("open");
            let end = Instant::now() + Duration::from_secs(60);
            let mut answered = 0;
            // Answers HELLO and three inputs, then only listens until BYE.
            while Instant::now() < end {
                match link.recv(Duration::from_millis(100)).expect("recv") {
                    Some(InputEvent::Hello { session }) => {
                        link.publish_state(session, 0, &[0.0], false).expect("x0")
                    }
                    Some(InputEvent::Input { session, step, .. }) if answered < 3 => {
                        answered += 1;
                        link.publish_state(session, step + 1, &[step as f64 + 1.0], false)
                            .expect("x");
                    }
                    Some(InputEvent::Bye { .. }) => return,
                    _ => {}
                }
            }
        })
    };
    let mut link = ActuatorLink::open(&service).expect("open");
    assert_eq!(link.hello(3, WAIT).expect("hello"), vec![0.0]);
    for step in 0..3 {
        link.send_input(3, step, &[0.0]).expect("send");
        let r = link.wait_state(3, step + 1, WAIT).expect("wait");
        assert_eq!(r.map(|r| r.x), Some(vec![step as f64 + 1.0]));
    }
    link.send_input(3, 3, &[0.0]).expect("send");
    let t0 = Instant::now();
    let r = link
        .wait_state(3, 4, Duration::from_millis(200))
        .expect("wait");
    assert_eq!(r, None);
    assert!(t0.elapsed() >= Duration::from_millis(200));
    link.bye(3).expect("bye");
    plant.join().expect("plant thread");
}

#[test]
fn a_plant_that_went_away_gives_none_not_an_error() {
    let _serial = crate::harness::serial();
    let service = unique_service("gone");
    let mut link = ActuatorLink::open(&service).expect("open");
    {
        let mut plant = PlantLink::open(&service).expect("open");
        plant.publish_state(9, 0, &[1.0], false).expect("x0");
        assert_eq!(link.hello(9, WAIT).expect("hello"), vec![1.0]);
        // The plant's link is dropped here.
    }
    link.send_input(9, 0, &[0.5])
        .expect("sending to nobody is fine");
    let r = link
        .wait_state(9, 1, Duration::from_millis(100))
        .expect("wait");
    assert_eq!(r, None);
}

#[test]
fn stale_states_are_skipped_and_a_newer_one_is_kept() {
    let _serial = crate::harness::serial();
    let service = unique_service("stale");
    let mut plant = PlantLink::open(&service).expect("open");
    let mut link = ActuatorLink::open(&service).expect("open");
    // Queued before the actuator asks: another session, an older step, then the right one.
    plant
        .publish_state(1, 5, &[1.0], false)
        .expect("other session");
    plant
        .publish_state(2, 3, &[3.0], false)
        .expect("older step");
    plant.publish_state(2, 4, &[4.0], true).expect("the one");
    let r = link.wait_state(2, 4, WAIT).expect("wait").expect("state");
    assert_eq!(r.x, vec![4.0]);
    assert!(r.fallen);

    // A newer step than asked: x_5 can no longer come, None at once, x_6 kept for later.
    plant.publish_state(2, 6, &[6.0], false).expect("newer");
    let t0 = Instant::now();
    assert_eq!(link.wait_state(2, 5, WAIT).expect("wait"), None);
    assert!(t0.elapsed() < WAIT);
    let r = link.wait_state(2, 6, WAIT).expect("wait").expect("kept");
    assert_eq!(r.x, vec![6.0]);

    // Sessions restart at step 0.
    plant
        .publish_state(3, 0, &[0.5], false)
        .expect("x0 of session 3");
    assert_eq!(link.hello(3, WAIT).expect("hello"), vec![0.5]);
    match plant.recv(WAIT).expect("recv") {
        Some(InputEvent::Hello { session: 3 }) => {}
        other => panic!("expected HELLO of session 3, got {other:?}"),
    }
}

#[test]
fn oversize_vectors_are_errors() {
    let _serial = crate::harness::serial();
    let service = unique_service("oversize");
    let mut plant = PlantLink::open(&service).expect("open");
    let mut link = ActuatorLink::open(&service).expect("open");
    let err = link
        .send_input(1, 0, &[0.0; MAX_INPUTS + 1])
        .expect_err("too many inputs");
    assert!(
        matches!(err, LinkError::TooLong { what: "u", len, max, .. } if len == MAX_INPUTS + 1 && max == MAX_INPUTS),
        "{err:?}"
    );
    assert!(err.to_string().contains("at most 8"), "{err}");
    let err = plant
        .publish_state(1, 0, &[0.0; MAX_STATES + 1], false)
        .expect_err("too many states");
    assert!(
        matches!(err, LinkError::TooLong { what: "x", len, max, .. } if len == MAX_STATES + 1 && max == MAX_STATES),
        "{err:?}"
    );
    // The limits themselves are fine, and nothing of the refused messages was sent.
    link.send_input(1, 0, &[1.5; MAX_INPUTS]).expect("8 inputs");
    match plant.recv(WAIT).expect("recv") {
        Some(InputEvent::Input {
            session: 1,
            step: 0,
            u,
        }) => assert_eq!(u, vec![1.5; MAX_INPUTS]),
        other => panic!("expected the 8-input message, got {other:?}"),
    }
    plant
        .publish_state(1, 1, &[2.5; MAX_STATES], false)
        .expect("32 states");
    let r = link.wait_state(1, 1, WAIT).expect("wait").expect("state");
    assert_eq!(r.x, vec![2.5; MAX_STATES]);
}

#[test]
fn malformed_messages_are_reported_and_dropped() {
    let _serial = crate::harness::serial();
    use iceoryx2::prelude::*;
    let service = unique_service("malformed");
    let mut plant = PlantLink::open(&service).expect("open");
    // A raw publisher on the link's input service, with the link's settings.
    let node = NodeBuilder::new()
        .config(&Config::default())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc_threadsafe::Service>()
        .expect("node");
    let name: ServiceName = format!("{service}/input")
        .as_str()
        .try_into()
        .expect("name");
    let pubsub = node
        .service_builder(&name)
        .publish_subscribe::<InputMsg>()
        .max_publishers(4)
        .max_subscribers(4)
        .open()
        .expect("open the link's input service");
    let publisher = pubsub.publisher_builder().create().expect("publisher");
    let mut msg = InputMsg {
        session: 1,
        step: 0,
        kind: InputMsg::INPUT,
        m: (MAX_INPUTS + 1) as u32,
        u: [0.0; MAX_INPUTS],
    };
    publisher.send_copy(msg).expect("send");
    msg.kind = 7;
    msg.m = 0;
    publisher.send_copy(msg).expect("send");
    msg.kind = InputMsg::BYE;
    publisher.send_copy(msg).expect("send");
    let e = plant.recv(WAIT).expect_err("m > MAX_INPUTS");
    assert!(matches!(e, LinkError::BadMessage { .. }), "{e:?}");
    assert!(e.to_string().contains("m = 9"), "{e}");
    let e = plant.recv(WAIT).expect_err("unknown kind");
    assert!(e.to_string().contains("kind 7"), "{e}");
    assert_eq!(
        plant.recv(WAIT).expect("the link is still usable"),
        Some(InputEvent::Bye { session: 1 })
    );
}

#[test]
fn bad_service_names_are_errors() {
    let _serial = crate::harness::serial();
    let err = ActuatorLink::open("").expect_err("empty");
    assert!(matches!(err, LinkError::ServiceName { .. }), "{err:?}");
    let long = "x".repeat(300);
    let err = PlantLink::open(&long).expect_err("too long");
    assert!(matches!(err, LinkError::ServiceName { .. }), "{err:?}");
}

#[test]
fn links_are_send() {
    let _serial = crate::harness::serial();
    fn is_send<T: Send>() {}
    is_send::<ActuatorLink>();
    is_send::<PlantLink>();
}
