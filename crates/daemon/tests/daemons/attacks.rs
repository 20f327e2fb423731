//! Issue 11's table, the rows of protocol v2 and the hardened receive path, as loopback runs
//! of the three daemons: a period mismatch (refused, exit 2, naming the field), tagged downlinks
//! of wrong dimensions or with x = 1e308 (counted `invalid`, no panic, no lost commands),
//! another loop's packets under the same key (`bad_tag`), tagged uplinks with v = 1e308
//! (`invalid`), a controller with the wrong key (a WARN within two seconds), and a key-less
//! replay burst at >= 14k packets/s (at most 1 % of the commands lost). Violations are judged on
//! the plant process's true state.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use wire::{Body, Command, Downlink, Packet, Uplink, encode};

use crate::harness::{Daemons, LoopSpec, edit_toml, loop_key, serial};
use crate::loops::{plant_log, violations};

/// The RG on the Segway at 5 ms, direct (no proxy), `steps` steps.
fn spec(steps: u64) -> LoopSpec {
    let mut s = LoopSpec::rg_bad_trace(steps);
    s.uplink = None;
    s.downlink = None;
    s
}

fn assert_safe(d: &Daemons) {
    let (v, worst) = violations(&plant_log(&d.dir));
    assert_eq!(
        v, 0,
        "violations in the plant's true state (worst excess {worst})"
    );
}

#[test]
fn a_controller_at_another_period_is_refused_naming_the_field() {
    let _g = serial();
    let mut d = Daemons::prepare(spec(400));
    edit_toml(
        &d.dir.join("controller.toml"),
        "loop",
        "period_ms",
        10.0.into(),
    );
    d.start_controller("controller.mcap");
    d.start_actuator();
    let out = d.finish();
    let c = out.controller.expect("controller");
    assert_eq!(c.code, Some(2), "{}", c.stderr);
    assert!(
        c.stderr.contains("refusing the session")
            && c.stderr
                .contains("the actuator's period is 5000000 ns, this controller's is 10000000 ns"),
        "{}",
        c.stderr
    );
    let a = out.actuator.expect("actuator").summary();
    assert_eq!(a["applied"], 0, "no command of the refused controller: {a}");
    assert_safe(&d);
}

/// Sends `make(i)` to `to` every `every` until stopped; counts what it sent.
struct Injector {
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Injector {
    fn start(
        to: String,
        every: Duration,
        make: impl Fn(u64) -> Vec<u8> + Send + 'static,
    ) -> Injector {
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let (s, n) = (stop.clone(), sent.clone());
        let handle = std::thread::spawn(move || {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut i = 0;
            while !s.load(Ordering::Relaxed) {
                if sock.send_to(&make(i), &to).is_ok() {
                    n.fetch_add(1, Ordering::Relaxed);
                }
                i += 1;
                std::thread::sleep(every);
            }
        });
        Injector {
            stop,
            sent,
            handle: Some(handle),
        }
    }

    fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join().unwrap();
        }
        self.sent.load(Ordering::Relaxed)
    }
}

#[test]
fn tagged_junk_and_another_loops_packets_are_refused_counted_and_harmless() {
    let _g = serial();
    const SESSION: u64 = 0x5e55_1011;
    let steps = 1200;
    let mut d = Daemons::prepare(spec(steps));
    // A fixed session (tests only) so that the injectors can tag packets of this very session.
    edit_toml(
        &d.dir.join("actuator.toml"),
        "network",
        "session",
        (SESSION as i64).into(),
    );
    let (key, _) = loop_key(&d.dir);
    let other = {
        // The same key file, another loop id: what a second loop set up with this key uses.
        let text = std::fs::read_to_string(d.dir.join("actuator.toml")).unwrap();
        let cfg: toml::Table = text.parse().unwrap();
        let id = cfg["network"]["loop_id"].as_integer().unwrap() as u64;
        let shared = wire::Key::from_file(d.dir.join("safeloop.key")).unwrap();
        shared.for_loop(id.wrapping_add(1))
    };
    d.start_controller("controller.mcap");
    d.start_actuator();
    // Let the session start (hello, first downlinks) before the junk arrives.
    std::thread::sleep(Duration::from_millis(800));
    let ctrl = format!("127.0.0.1:{}", d.ports.controller);
    let act = format!("127.0.0.1:{}", d.ports.actuator);
    let downlink = |session, step, x: Vec<f64>, u: Vec<f64>| {
        Packet::new(
            session,
            Body::Downlink(Downlink {
                step,
                x,
                u,
                s: vec![],
            }),
        )
    };
    let k = key.clone();
    // Tagged downlinks far in the future (they would skew the epoch estimate if taken) with
    // nx = 3, nx = 2000, nu = 2, or x = 1e308.
    let bad_down = Injector::start(ctrl.clone(), Duration::from_millis(5), move |i| {
        let p = match i % 4 {
            0 => downlink(SESSION, 100_000 + i, vec![0.0; 3], vec![0.0]),
            1 => downlink(SESSION, 100_000 + i, vec![0.0; 2000], vec![0.0]),
            2 => downlink(SESSION, 100_000 + i, vec![0.0; 4], vec![0.0; 2]),
            _ => downlink(SESSION, 100_000 + i, vec![1e308; 4], vec![0.0]),
        };
        encode(&p, &k)
    });
    // Another loop's newer session, with a valid hello of its own loop key.
    let o = other.clone();
    let foreign_down = Injector::start(ctrl, Duration::from_millis(50), move |i| {
        let p = if i % 2 == 0 {
            Packet::new(
                SESSION + 1,
                Body::Hello(wire::Hello {
                    step: i,
                    period_ns: 5_000_000,
                    design: [0; 32],
                }),
            )
        } else {
            downlink(SESSION + 1, i, vec![0.0; 4], vec![0.0])
        };
        encode(&p, &o)
    });
    // Uplinks for every step around now: another loop's (any value), and this loop's with
    // v = 1e308 (finite, so only the magnitude check stops it).
    let k = key.clone();
    let start = Instant::now();
    let uplinks = Injector::start(act, Duration::from_millis(5), move |i| {
        let step = (start.elapsed().as_secs_f64() / 0.005) as u64 + 160 + (i % 3);
        let p = |v| {
            Packet::new(
                SESSION,
                Body::Uplink(Uplink {
                    step,
                    command: Command::Input(vec![v]),
                }),
            )
        };
        if i % 2 == 0 {
            encode(&p(1e308), &k)
        } else {
            encode(&p(1e3), &other)
        }
    });
    std::thread::sleep(Duration::from_secs(3));
    let (bad, foreign, up) = (bad_down.stop(), foreign_down.stop(), uplinks.stop());
    let out = d.finish();
    let c = out.controller.expect("controller");
    assert_eq!(
        c.code,
        Some(0),
        "the controller did not panic: {}",
        c.stderr
    );
    let cs = c.summary();
    let a = out.actuator.expect("actuator").summary();
    eprintln!(
        "controller {cs}\nactuator {a}\ninjected: {bad} bad, {foreign} foreign, {up} uplinks"
    );
    let cr = &cs["rejections"];
    assert_eq!(cr["invalid"].as_u64().unwrap(), bad, "{cr}");
    assert_eq!(cr["bad_tag"].as_u64().unwrap(), foreign, "{cr}");
    assert_eq!(cs["sessions"], 1, "the controller stayed with its loop");
    let ar = &a["rejections"];
    // Half of the uplinks are another loop's, half this loop's with v = 1e308.
    assert_eq!(ar["bad_tag"].as_u64().unwrap(), up / 2, "{ar}");
    assert_eq!(ar["invalid"].as_u64().unwrap(), up - up / 2, "{ar}");
    assert!(
        c.stderr.contains("WARN"),
        "the refusals are noisy: {}",
        c.stderr
    );
    // The junk never reached the epoch estimate (counted `invalid` above, every one); what the
    // loop loses here is the loaded machine's lateness, the same with or without junk (before,
    // the wrong-dimension downlinks alone skewed the estimate into ~260 early rejections).
    let applied = a["applied"].as_u64().unwrap();
    assert!(
        applied as f64 >= 0.8 * steps as f64,
        "{applied} of {steps} applied"
    );
    assert_safe(&d);
}

#[test]
fn a_controller_with_the_wrong_key_says_so_within_two_seconds() {
    let _g = serial();
    let mut d = Daemons::prepare(spec(800));
    let wrong = d.dir.join("wrong.key");
    std::fs::write(&wrong, format!("{}\n", "5a".repeat(32))).unwrap();
    {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&wrong, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    edit_toml(
        &d.dir.join("controller.toml"),
        "network",
        "key_file",
        "wrong.key".into(),
    );
    d.start_controller("controller.mcap");
    d.start_actuator();
    let t0 = Instant::now();
    let said = d
        .controller
        .as_mut()
        .unwrap()
        .wait_for_line("refused as bad_tag", Duration::from_secs(2));
    let took = t0.elapsed();
    let out = d.finish();
    let c = out.controller.expect("controller");
    assert!(said, "no WARN within 2 s ({took:?}): {}", c.stderr);
    assert!(c.stderr.contains("WARN"), "{}", c.stderr);
    let a = out.actuator.expect("actuator").summary();
    assert_eq!(a["applied"], 0, "{a}");
    assert_safe(&d);
}

/// Forwards the controller's uplinks to the actuator and after each sends `replays` earlier
/// genuine packets again (no key needed). Returns (forwarded, replayed, seconds replaying).
fn relay(
    listen: UdpSocket,
    actuator: String,
    replays: usize,
    stop: Arc<AtomicBool>,
) -> (u64, u64, f64) {
    // The relay stands in for the network path: scheduled like the daemons' receive threads,
    // or a loaded machine delays the genuine packets it forwards.
    let _ = daemon::realtime::promote(daemon::realtime::Role::Receive);
    listen
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut seen: Vec<Vec<u8>> = Vec::new();
    let mut buf = vec![0u8; 65_536];
    let (mut forwarded, mut replayed) = (0u64, 0u64);
    let (mut first, mut last) = (None, Instant::now());
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, _)) = listen.recv_from(&mut buf) else {
            continue;
        };
        let pkt = buf[..n].to_vec();
        if listen.send_to(&pkt, &actuator).is_ok() {
            forwarded += 1;
        }
        if seen.len() >= replays {
            first.get_or_insert_with(Instant::now);
            for old in &seen[seen.len() - replays..] {
                if listen.send_to(old, &actuator).is_ok() {
                    replayed += 1;
                }
            }
            last = Instant::now();
        }
        seen.push(pkt);
        if seen.len() > 4 * replays.max(1) {
            seen.drain(..2 * replays.max(1));
        }
    }
    let secs = first.map_or(0.0, |f| (last - f).as_secs_f64());
    (forwarded, replayed, secs)
}

/// One loop through the relay; returns (commands applied, ticks that missed their deadline,
/// replayed, replay rate per second).
fn run_with_replays(steps: u64, replays: usize) -> (u64, u64, u64, f64) {
    let mut d = Daemons::prepare(spec(steps));
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let act = format!("127.0.0.1:{}", d.ports.actuator);
    let h = std::thread::spawn(move || relay(sock, act, replays, s));
    d.start_controller_to(&addr.to_string(), "controller.mcap");
    d.start_actuator();
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    let (_, replayed, secs) = h.join().unwrap();
    let a = out.actuator.expect("actuator").summary();
    eprintln!("{replays} replays per packet: actuator {a}");
    assert_safe(&d);
    // The stale packets are dropped in the socket thread: none takes a queue slot.
    assert_eq!(a["overflow"], 0, "the queue overflowed: {a}");
    let rate = if secs > 0.0 {
        replayed as f64 / secs
    } else {
        0.0
    };
    (
        a["applied"].as_u64().unwrap(),
        a["lateness"]["missed"].as_u64().unwrap(),
        replayed,
        rate,
    )
}

#[test]
fn a_keyless_replay_burst_of_14k_packets_per_second_costs_at_most_1_percent() {
    let _g = serial();
    let steps = 1000;
    let (base, base_missed, _, _) = run_with_replays(steps, 0);
    // 80 stale genuine packets after each uplink of a 5 ms loop: 16k packets/s.
    let (burst, burst_missed, replayed, rate) = run_with_replays(steps, 80);
    eprintln!(
        "applied: {base} without ({base_missed} ticks late), {burst} with {replayed} replays at \
         {rate:.0}/s ({burst_missed} ticks late)"
    );
    assert!(rate >= 14_000.0, "the burst ran at {rate:.0} packets/s");
    // What the receive path must not lose: a command that arrived in time but found its queue
    // slot taken by stale packets. A tick that woke late (the burst's sender and this loop
    // share two cores) loses its command to the CPU, not to the filter; the missed-deadline
    // fraction is judged against a bare sleep loop elsewhere, so those ticks are set aside.
    let cpu = burst_missed.saturating_sub(base_missed);
    assert!(
        (burst + cpu) as f64 >= 0.99 * base as f64,
        "{burst} commands applied under the burst ({cpu} more ticks late), {base} without"
    );
}
