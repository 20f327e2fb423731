//! Issue 11's leftovers as loopback runs of the three daemons: a key-less flood of the
//! controller (junk and replayed genuine downlinks at >= 14k packets/s), a mismatching hello
//! in the middle of a session and a hello without a design fingerprint, an actuator restarted
//! under a fixed session id, one plant per service (a SIGKILLed one's lock taken over) and
//! what its log keeps, and a plant whose x_0 admits no input or has another state dimension.
//! Violations are judged on the plant process's true state.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use daemon::log::{ActuatorTick, EVENTS_TOPIC, Level, LogEvent, read_log};
use wire::{Body, Packet, decode, encode};

use crate::harness::{
    Daemons, LoopSpec, bin, edit_toml, kill9, loop_key, serial, spawn, spawn_plant, terminate,
    wait_for,
};
use crate::loops::{plant_log, violations};

/// The RG on the Segway at 5 ms, direct (no proxy), `steps` steps.
fn spec(steps: u64) -> LoopSpec {
    let mut s = LoopSpec::rg_bad_trace(steps);
    s.uplink = None;
    s.downlink = None;
    s
}

fn assert_safe(dir: &std::path::Path) {
    let (v, worst) = violations(&plant_log(dir));
    assert_eq!(v, 0, "violations in the plant's true state (worst {worst})");
}

/// The events of a log at `level` or above, as text.
fn events(path: &std::path::Path, level: Level) -> Vec<String> {
    let c = read_log(path).expect("log");
    c.records::<LogEvent>(EVENTS_TOPIC)
        .expect("events")
        .into_iter()
        .filter(|(_, e)| e.level >= level)
        .map(|(_, e)| e.message)
        .collect()
}

/// A UDP relay that forwards every datagram to `to` and, once it has seen `replays` of them,
/// sends the last `replays` genuine ones again after each, and `junk` forged ones (half a
/// genuine packet with its tag broken, half bytes that are no packet): nothing a key is
/// needed for. `tap` sees each genuine datagram. Returns (injected, seconds injecting).
fn relay(
    listen: UdpSocket,
    to: String,
    (replays, junk): (usize, usize),
    stop: Arc<AtomicBool>,
    tap: impl Fn(&[u8]) + Send + 'static,
) -> std::thread::JoinHandle<(u64, f64)> {
    std::thread::spawn(move || {
        listen
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut seen: Vec<Vec<u8>> = Vec::new();
        let mut buf = vec![0u8; 65_536];
        let mut injected = 0u64;
        let (mut first, mut last) = (None, Instant::now());
        while !stop.load(Ordering::Relaxed) {
            let Ok((n, _)) = listen.recv_from(&mut buf) else {
                continue;
            };
            let pkt = buf[..n].to_vec();
            tap(&pkt);
            let _ = listen.send_to(&pkt, &to);
            if replays + junk > 0 && seen.len() >= replays.max(1) {
                first.get_or_insert_with(Instant::now);
                for old in &seen[seen.len() - replays..] {
                    injected += u64::from(listen.send_to(old, &to).is_ok());
                }
                for j in 0..junk {
                    let mut forged = pkt.clone();
                    if j % 2 == 0 {
                        let end = forged.len() - 1;
                        forged[end] ^= 0x5a;
                    } else {
                        forged.truncate(40);
                        forged[0] = b'X';
                    }
                    injected += u64::from(listen.send_to(&forged, &to).is_ok());
                }
                last = Instant::now();
            }
            seen.push(pkt);
            if seen.len() > 4 * replays.max(1) {
                seen.drain(..2 * replays.max(1));
            }
        }
        (injected, first.map_or(0.0, |f| (last - f).as_secs_f64()))
    })
}

/// What one flooded run measured.
struct Flooded {
    applied: u64,
    /// Late wake-ups of the actuator's ticks and the controller's steps together.
    missed: u64,
    downlinks_taken: u64,
    injected: u64,
    rate: f64,
}

/// One loop with the actuator's downlinks through [`relay`] to the controller.
fn run_flooded(steps: u64, replays: usize, junk: usize) -> Flooded {
    let mut d = Daemons::prepare(spec(steps));
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let ctrl = format!("127.0.0.1:{}", d.ports.controller);
    let h = relay(sock, ctrl, (replays, junk), stop.clone(), |_| {});
    d.start_controller("controller.mcap");
    d.start_actuator_to(&addr);
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    let (injected, secs) = h.join().unwrap();
    let a = out.actuator.expect("actuator").summary();
    let c = out.controller.expect("controller").summary();
    eprintln!("{replays} replays + {junk} junk per downlink: actuator {a}\ncontroller {c}");
    assert_safe(&d.dir);
    // Junk and replays are dropped in the receive thread: none takes a queue slot.
    assert_eq!(c["overflow"], 0, "the controller's queue overflowed: {c}");
    if injected > 0 {
        let r = &c["rejections"];
        let refused = r["duplicate"].as_u64().unwrap()
            + r["bad_tag"].as_u64().unwrap()
            + r["malformed"].as_u64().unwrap();
        assert!(refused >= injected * 9 / 10, "{injected} injected: {r}");
    }
    Flooded {
        applied: a["applied"].as_u64().unwrap(),
        missed: a["lateness"]["missed"].as_u64().unwrap()
            + c["lateness"]["missed"].as_u64().unwrap(),
        downlinks_taken: c["rejections"]["accepted"].as_u64().unwrap(),
        injected,
        rate: if secs > 0.0 {
            injected as f64 / secs
        } else {
            0.0
        },
    }
}

#[test]
fn a_keyless_flood_of_the_controller_at_14k_packets_per_second_costs_at_most_1_percent() {
    let _g = serial();
    let steps = 700;
    let base = run_flooded(steps, 0, 0);
    // 40 stale genuine downlinks and 36 forged packets after each of ~210 downlinks and
    // hellos a second: 16k packets/s.
    let flood = run_flooded(steps, 40, 36);
    eprintln!(
        "without: {} applied, {} downlinks taken, {} wake-ups late; with {} injected at {:.0}/s: \
         {} applied, {} downlinks taken, {} wake-ups late",
        base.applied,
        base.downlinks_taken,
        base.missed,
        flood.injected,
        flood.rate,
        flood.applied,
        flood.downlinks_taken,
        flood.missed
    );
    assert!(
        flood.rate >= 14_000.0,
        "the flood ran at {:.0}/s",
        flood.rate
    );
    // Every genuine downlink still reaches the controller's node.
    assert!(
        flood.downlinks_taken as f64 >= 0.99 * base.downlinks_taken as f64,
        "{} downlinks taken under the flood, {} without",
        flood.downlinks_taken,
        base.downlinks_taken
    );
    // A tick or a controller step that woke late (the flood's sender, the loop and the other
    // jobs of the machine share two cores) loses its command to the scheduler, not to the
    // filter: those wake-ups are set aside, as in the actuator's burst test.
    let cpu = flood.missed.saturating_sub(base.missed);
    assert!(
        (flood.applied + cpu) as f64 >= 0.99 * base.applied as f64,
        "{} commands applied under the flood ({cpu} more wake-ups late), {} without",
        flood.applied,
        base.applied
    );
}

#[test]
fn a_hello_without_design_is_warned_about_and_a_mismatching_one_mid_session_is_not_fatal() {
    let _g = serial();
    let steps = 600;
    let mut d = Daemons::prepare(spec(steps));
    // An actuator configuration without `loop.design`: its hellos carry no fingerprint.
    let path = d.dir.join("actuator.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut doc: toml::Table = text.parse().unwrap();
    doc["loop"].as_table_mut().unwrap().remove("design");
    std::fs::write(&path, toml::to_string(&doc).unwrap()).unwrap();
    let (key, _) = loop_key(&d.dir);
    // The relay keeps the genuine hello; an injector replays it as a hello recorded before
    // someone changed `period_ms` to 10 would look (re-tagged here: the test holds the key).
    let hello: Arc<Mutex<Option<Packet>>> = Arc::new(Mutex::new(None));
    let (hk, hs) = (key.clone(), hello.clone());
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let ctrl = format!("127.0.0.1:{}", d.ports.controller);
    let h = relay(sock, ctrl.clone(), (0, 0), stop.clone(), move |b| {
        if let Ok(
            p @ Packet {
                body: Body::Hello(_),
                ..
            },
        ) = decode(b, &hk)
            && let Ok(mut g) = hs.lock()
        {
            g.get_or_insert(p);
        }
    });
    d.start_controller("controller.mcap");
    d.start_actuator_to(&addr);
    std::thread::sleep(Duration::from_millis(1200));
    let mut forged = hello.lock().unwrap().clone().expect("a hello went by");
    if let Body::Hello(h) = &mut forged.body {
        h.period_ns = 10_000_000;
    }
    let datagram = encode(&forged, &key);
    let injector = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sent = AtomicU64::new(0);
    let until = Instant::now() + Duration::from_millis(1000);
    while Instant::now() < until {
        if injector.send_to(&datagram, &ctrl).is_ok() {
            sent.fetch_add(1, Ordering::Relaxed);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    let _ = h.join();
    let act = out.actuator.expect("actuator");
    let ctl = out.controller.expect("controller");
    assert_eq!(ctl.code, Some(0), "the controller went on: {}", ctl.stderr);
    let (a, c) = (act.summary(), ctl.summary());
    eprintln!(
        "actuator {a}\ncontroller {c}\n{} forged hellos sent",
        sent.load(Ordering::Relaxed)
    );
    let mismatch = c["mismatch"].as_u64().unwrap();
    assert!(mismatch > 0, "{c}");
    assert_eq!(c["sessions"], 1, "{c}");
    assert!(
        ctl.stderr
            .contains("hellos that do not match this controller refused while session"),
        "{}",
        ctl.stderr
    );
    assert!(
        ctl.stderr.contains("sends no design fingerprint"),
        "{}",
        ctl.stderr
    );
    assert!(
        act.stderr.contains("WARN no `loop.design`"),
        "{}",
        act.stderr
    );
    let warned = events(&d.dir.join("controller.mcap"), Level::Warning);
    assert!(
        warned.iter().any(|m| m.contains("do not match")),
        "{warned:?}"
    );
    let applied = a["applied"].as_u64().unwrap();
    assert!(applied as f64 >= 0.8 * steps as f64, "{applied} of {steps}");
    assert_safe(&d.dir);
}

#[test]
fn an_actuator_restarted_under_a_fixed_session_counts_on_and_its_old_uplinks_are_late() {
    let _g = serial();
    let mut d = Daemons::prepare(spec(300));
    edit_toml(
        &d.dir.join("actuator.toml"),
        "network",
        "session",
        0x5e55_1011i64.into(),
    );
    // Uplinks go through a relay that, in the second run, replays the first run's.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    let recorded: Arc<Mutex<Vec<Vec<u8>>>> = Arc::new(Mutex::new(Vec::new()));
    let replaying = Arc::new(AtomicBool::new(false));
    let replayed = Arc::new(AtomicU64::new(0));
    let act = format!("127.0.0.1:{}", d.ports.actuator);
    let stop = Arc::new(AtomicBool::new(false));
    let (rec, rp, n, s, to) = (
        recorded.clone(),
        replaying.clone(),
        replayed.clone(),
        stop.clone(),
        act.clone(),
    );
    let h = std::thread::spawn(move || {
        // The relay stands in for the network path: scheduled like the daemons' receive
        // threads, or a loaded machine delays the genuine packets it forwards.
        let _ = daemon::realtime::promote(daemon::realtime::Role::Receive);
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut i = 0usize;
        while !s.load(Ordering::Relaxed) {
            let Ok((len, _)) = sock.recv_from(&mut buf) else {
                continue;
            };
            let _ = sock.send_to(&buf[..len], &to);
            let mut r = rec.lock().unwrap();
            if rp.load(Ordering::Relaxed) {
                for _ in 0..3 {
                    if !r.is_empty() {
                        let _ = sock.send_to(&r[i % r.len()], &to);
                        n.fetch_add(1, Ordering::Relaxed);
                        i += 1;
                    }
                }
            } else {
                r.push(buf[..len].to_vec());
            }
        }
    });
    d.start_controller_to(&addr, "controller.mcap");
    d.start_actuator();
    let first = wait_for(d.actuator.take().unwrap(), Duration::from_secs(20));
    assert_eq!(first.code, Some(0), "{}", first.stderr);
    replaying.store(true, Ordering::Relaxed);
    d.spec.steps = 400;
    d.start_actuator();
    let second = wait_for(d.actuator.take().unwrap(), Duration::from_secs(20));
    // Replays sent after the second run ended reach no one: count only those before.
    replaying.store(false, Ordering::Relaxed);
    let n = replayed.load(Ordering::Relaxed);
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    h.join().unwrap();
    let (a1, a2) = (first.summary(), second.summary());
    let ctl = out.controller.expect("controller");
    let c = ctl.summary();
    eprintln!("first {a1}\nsecond {a2}\ncontroller {c}\n{n} uplinks of the first run replayed");
    assert_eq!(a1["session"], a2["session"], "the same fixed session id");
    assert!(
        ctl.stderr
            .contains("the actuator restarted under the same session id"),
        "{}",
        ctl.stderr
    );
    assert_eq!(c["sessions"], 2, "{c}");
    // Not locked out: the second run gets its commands.
    let applied = a2["applied"].as_u64().unwrap();
    assert!(applied >= 320, "{applied} of 400 applied after the restart");
    // Every replayed uplink of the first run is for a step the second run is past (the few
    // the relay sent between the second run's end and the moment this test saw it end reach
    // no one).
    assert!(n > 300, "{n} replayed");
    let late = a2["rejections"]["late"].as_u64().unwrap();
    assert!(
        late as f64 >= 0.98 * n as f64,
        "{late} late, {n} replayed: {a2}"
    );
    assert_safe(&d.dir);
}

#[test]
fn one_plant_per_service_a_killed_ones_lock_is_taken_over_and_its_log_loses_at_most_30_steps() {
    let _g = serial();
    let mut d = Daemons::prepare(spec(800));
    // Two more plants from copies of plant.toml (same service, logs of their own).
    let dirs: Vec<_> = ["second", "third"]
        .iter()
        .map(|n| {
            let p = d.dir.join(n);
            std::fs::create_dir_all(&p).unwrap();
            std::fs::copy(d.dir.join("plant.toml"), p.join("plant.toml")).unwrap();
            p
        })
        .collect();
    let plant = d.plant.as_mut().unwrap();
    assert!(plant.wait_for_line("ready on service", Duration::from_secs(10)));
    let refused = wait_for(spawn_plant(&dirs[0]), Duration::from_secs(10));
    assert_eq!(refused.code, Some(2), "{}", refused.stderr);
    assert!(
        refused
            .stderr
            .contains("is already served by another safeloop-plant")
            && refused.stderr.contains("safeloop-test/"),
        "{}",
        refused.stderr
    );
    d.start_controller("controller.mcap");
    d.start_actuator();
    std::thread::sleep(Duration::from_secs(2));
    let _ = kill9(d.plant.take().unwrap());
    std::thread::sleep(Duration::from_millis(400));
    let mut third = spawn_plant(&dirs[1]);
    assert!(
        third.wait_for_line("ready on service", Duration::from_secs(10)),
        "the killed plant's lock was not taken over"
    );
    d.plant = Some(third);
    let out = d.finish();
    let a = out.actuator.expect("actuator").summary();
    eprintln!("actuator {a}");
    // The first plant applied step 0's input and one per tick of the first session; the
    // actuator logged a tick for every state it answered with.
    let log = read_log(&d.dir.join("actuator.mcap")).expect("actuator log");
    let ticks: Vec<u64> = log
        .records::<ActuatorTick>("/actuator/tick")
        .expect("ticks")
        .into_iter()
        .map(|(_, t)| t.step)
        .collect();
    let first_session = ticks
        .windows(2)
        .position(|w| w[1] < w[0])
        .map_or(ticks.len(), |i| i + 1);
    let applied = first_session as u64 + 1;
    let kept = plant_log(&d.dir).len() as u64;
    eprintln!("the killed plant applied about {applied} inputs, its log kept {kept}");
    assert!(applied > 300, "{applied}");
    assert!(
        kept + 30 >= applied,
        "the killed plant's log lost {} steps",
        applied - kept
    );
    assert_safe(&dirs[1]);
}

#[test]
fn no_admissible_input_at_step_0_is_an_error_held_and_another_state_dimension_is_refused() {
    let _g = serial();
    let mut d = Daemons::prepare(spec(100));
    // A plant that starts tilted by 0.5 rad (the limit is 0.1): no input is admissible.
    let _ = terminate(d.plant.take().unwrap(), Duration::from_secs(10));
    edit_toml(
        &d.dir.join("plant.toml"),
        "plant",
        "x0",
        toml::Value::Array(vec![0.0.into(), 0.5.into(), 0.0.into(), 0.0.into()]),
    );
    d.plant = Some(spawn_plant(&d.dir));
    d.start_actuator();
    let out = d.finish();
    let act = out.actuator.expect("actuator");
    assert_eq!(act.code, Some(0), "{}", act.stderr);
    assert!(
        act.stderr.contains("step 0: no admissible input"),
        "{}",
        act.stderr
    );
    let errors = events(&d.dir.join("actuator.mcap"), Level::Error);
    assert!(
        errors.iter().any(|m| m.contains("no admissible input")),
        "{errors:?}"
    );
    // The Segway's actuator against a double integrator's plant (2 states, not 4).
    let mut other = spec(100);
    other.plant = "double-integrator".into();
    other.reference = "step:1".into();
    let o = Daemons::prepare(other);
    let cfg: toml::Table = std::fs::read_to_string(o.dir.join("plant.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let service = cfg["link"]["service"].as_str().unwrap().to_string();
    let wrong = wait_for(
        spawn(
            std::process::Command::new(bin("safeloop-actuator"))
                .arg("--config")
                .arg(d.dir.join("actuator.toml"))
                .args(["--service", &service, "--steps", "10"]),
        ),
        Duration::from_secs(20),
    );
    assert_eq!(wrong.code, Some(2), "{}", wrong.stderr);
    assert!(
        wrong.stderr.contains("actuator.monitor")
            && wrong.stderr.contains("n = 4 states")
            && wrong.stderr.contains("reports 2 states"),
        "{}",
        wrong.stderr
    );
}

#[test]
fn a_state_jump_the_plant_reports_starts_a_new_session_from_the_measured_state() {
    use daemon::plant_link::{InputEvent, PlantLink};
    let _g = serial();
    let mut d = Daemons::prepare(spec(400));
    // This test serves the plant's service itself: at rest, until after 200 inputs the
    // robot is found tilted by 0.09 rad and falling at 3 rad/s (pushed, say).
    let _ = terminate(d.plant.take().unwrap(), Duration::from_secs(10));
    let cfg: toml::Table = std::fs::read_to_string(d.dir.join("plant.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let service = cfg["link"]["service"].as_str().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let fake = std::thread::spawn(move || {
        let mut link = PlantLink::open(&service).unwrap();
        let (rest, pushed) = ([0.0; 4], [0.0, 0.09, 0.0, 3.0]);
        let mut inputs = 0u64;
        while !s.load(Ordering::Relaxed) {
            match link.recv(Duration::from_millis(20)) {
                Ok(Some(InputEvent::Hello { session })) => {
                    let x = if inputs >= 200 { pushed } else { rest };
                    link.publish_state(session, 0, &x, false).unwrap();
                }
                Ok(Some(InputEvent::Input { session, step, .. })) => {
                    inputs += 1;
                    let x = if inputs >= 200 { pushed } else { rest };
                    link.publish_state(session, step + 1, &x, false).unwrap();
                }
                _ => {}
            }
        }
        inputs
    });
    d.start_actuator();
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    let inputs = fake.join().unwrap();
    let act = out.actuator.expect("actuator");
    let a = act.summary();
    eprintln!("actuator {a}\n{inputs} inputs");
    assert_eq!(a["state_jumps"], 1, "{}", act.stderr);
    assert_eq!(a["sessions"], 2, "{}", act.stderr);
    assert!(
        act.stderr.contains("a state jump") && act.stderr.contains("new session"),
        "{}",
        act.stderr
    );
}
