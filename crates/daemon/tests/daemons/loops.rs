//! The three daemons as real processes on loopback, with the loss proxy: the Reference Governor
//! over the bundled bad trace, a controller killed and restarted, a 60 s uplink blackout,
//! forged / replayed / duplicated packets and a junk flood at the actuator, the 1 ms loop, and
//! the MPC path. Violations are judged on the plant process's TRUE state (its MCAP log).
//!
//! The loops run one at a time (`serial()`): they share two cores, and the timing checks
//! compare a loop with a bare sleep loop measured during the same run.

use std::net::UdpSocket;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use daemon::log::{ActuatorTick, ControllerStep, PlantState, read_log};

use crate::harness::{self, Daemons, LoopSpec, bin, kill9, serial};
use wire::{Body, Command, Key, Packet, Uplink, encode};

/// The plant's log: every step's true state, and the tracked output (wheel position, m).
pub(crate) fn plant_log(dir: &Path) -> Vec<PlantState> {
    let c = read_log(&dir.join("plant.mcap")).expect("plant log");
    c.records::<PlantState>("/plant/state")
        .expect("plant records")
        .into_iter()
        .map(|(_, r)| r)
        .collect()
}

fn tracked(plant: &str, loop_: plant::Loop, period_s: f64, x: &[f64]) -> f64 {
    let m = plant::builtin::model(plant, loop_, Some(period_s)).unwrap();
    (&m.c_out * nalgebra::DVector::from_column_slice(x))[0]
}

/// What `safeloop replay LOG` decides and prints: whether the log replays identically (and
/// holds a step), and the report or the error.
fn replay(log: &Path) -> (bool, String) {
    match daemon::replay::replay_with(log, harness::design_cache()) {
        Ok(report) => {
            let text = report.display(log).to_string();
            match report.verdict(log) {
                Ok(()) => (true, text),
                Err(e) => (false, format!("{text}\n{}", daemon::shell::render(&e))),
            }
        }
        Err(e) => (false, daemon::shell::render(&e)),
    }
}

pub(crate) fn violations(states: &[PlantState]) -> (usize, f64) {
    let v = states.iter().filter(|s| s.violation).count();
    let worst = states
        .iter()
        .map(|s| s.max_excess)
        .fold(f64::NEG_INFINITY, f64::max);
    (v, worst)
}

#[test]
fn rg_over_the_bad_trace_is_safe_reaches_the_reference_and_replays() {
    let _g = serial();
    // 25 s: the RG needs ~22 s to settle within 2 % of a 5 m step on this trace (the demo).
    let mut d = Daemons::prepare(LoopSpec::rg_bad_trace(5000));
    d.start_controller("controller.mcap");
    d.start_actuator();
    let out = d.finish();
    let act = out.actuator.expect("actuator ran");
    assert_eq!(act.code, Some(0), "actuator: {}", act.stderr);
    let a = act.summary();
    let c = out.controller.expect("controller ran").summary();
    let p = out.plant.expect("plant ran");
    let proxy = out.proxy.expect("proxy ran");
    eprintln!(
        "actuator {a}\ncontroller {c}\nplant {}\nproxy {proxy}",
        p.stdout
    );

    let states = plant_log(&d.dir);
    assert!(states.len() >= 5000, "{} plant steps", states.len());
    let (v, worst) = violations(&states);
    assert_eq!(v, 0, "violations in the true state (worst excess {worst})");
    let pos = |k: usize| tracked("segway", plant::Loop::PreStabilized, 0.005, &states[k].x);
    let at10 = pos(2000);
    let end = pos(states.len() - 1);
    eprintln!("position at 10 s {at10:.3} m, at 25 s {end:.3} m; worst excess {worst:.3e}");
    assert!(
        (end - 5.0).abs() < 0.1,
        "reference not reached: {end} m after 25 s"
    );
    assert!(
        a["applied"].as_u64().unwrap() > 1000,
        "too few packets applied: {a}"
    );
    // The proxy replayed the trace: a large share of packets was dropped on each link.
    assert_eq!(a["rejections"]["bad_tag"], 0);
    // Summaries that jq and JavaScript read exactly: the id as a string, labeled solve times.
    let session = a["session"].as_str().expect("session id as a string");
    assert!(session.parse::<u64>().is_ok(), "{session}");
    let solve = &c["solve_us"];
    let (p50, p99, max) = (
        solve["p50"].as_f64().unwrap(),
        solve["p99"].as_f64().unwrap(),
        solve["max"].as_f64().unwrap(),
    );
    assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{solve}");

    for log in ["controller.mcap", "actuator.mcap"] {
        let (ok, text) = replay(&d.dir.join(log));
        assert!(ok, "replay of {log} failed:\n{text}");
        assert!(text.contains("identical"), "{text}");
        eprintln!("{text}");
    }
}

#[test]
fn controller_killed_at_3s_and_restarted_at_5s_stays_safe_and_resumes() {
    let _g = serial();
    let mut d = Daemons::prepare(LoopSpec::rg_bad_trace(3000));
    d.start_controller("controller-1.mcap");
    d.start_actuator();
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(3).saturating_sub(t0.elapsed()));
    let first = kill9(d.controller.take().unwrap());
    assert_eq!(first.code, None, "killed by a signal");
    std::thread::sleep(Duration::from_secs(5).saturating_sub(t0.elapsed()));
    d.start_controller("controller-2.mcap");
    let out = d.finish();
    let a = out.actuator.expect("actuator").summary();
    let c2 = out.controller.expect("second controller").summary();
    eprintln!("actuator {a}\nsecond controller {c2}");
    assert_eq!(
        c2["sessions"], 1,
        "the restarted controller follows the running session"
    );
    assert!(c2["sent"].as_u64().unwrap() > 500);

    let states = plant_log(&d.dir);
    let (v, worst) = violations(&states);
    assert_eq!(v, 0, "violations (worst excess {worst})");
    let pos = |k: usize| tracked("segway", plant::Loop::PreStabilized, 0.005, &states[k].x);
    // Tracking resumes: the wheel moves on toward 5 m after the restart.
    let (at5, end) = (pos(1000), pos(states.len() - 1));
    eprintln!("position at 5 s {at5:.3} m, at 15 s {end:.3} m");
    assert!(
        end > at5 + 0.5,
        "no progress after the restart: {at5} -> {end}"
    );
    // The killed controller's log was cut short, yet what it flushed replays identically.
    for log in ["controller-1.mcap", "controller-2.mcap", "actuator.mcap"] {
        let (ok, text) = replay(&d.dir.join(log));
        assert!(ok, "replay of {log} failed:\n{text}");
        eprintln!("{text}");
    }
}

#[test]
fn a_60s_uplink_blackout_is_safe_and_the_loop_converges_after_it() {
    let _g = serial();
    // Uplink: arrives for 1 s, nothing for 60 s, then arrives again; downlink perfect.
    let mut spec = LoopSpec::rg_bad_trace(0);
    spec.reference = "step:2".into();
    spec.uplink = Some("piecewise:1@0,0@1,1@61".into());
    spec.downlink = Some("perfect".into());
    // 10 s after the blackout: `safeloop sim` of the same channels settles within the band
    // asserted below well inside that.
    let secs = 61.0 + 10.0;
    spec.steps = (secs / 0.005) as u64;
    let mut d = Daemons::prepare(spec);
    d.start_controller("controller.mcap");
    d.start_actuator();
    let out = d.finish();
    let a = out.actuator.expect("actuator").summary();
    eprintln!("actuator {a}");
    let states = plant_log(&d.dir);
    let (v, worst) = violations(&states);
    assert_eq!(v, 0, "violations (worst excess {worst})");
    let pos = |k: usize| tracked("segway", plant::Loop::PreStabilized, 0.005, &states[k].x);
    let (before, after) = (pos(61 * 200), pos(states.len() - 1));
    eprintln!("position at the end of the blackout {before:.3} m, 10 s later {after:.3} m");
    assert!(
        (after - 2.0).abs() < 0.04,
        "did not converge after the blackout: {after}"
    );
    assert!(
        before < 1.9,
        "the blackout should have held the robot short of the target"
    );
}

/// A relay between controller and actuator that also attacks: every genuine uplink is
/// forwarded twice (a duplicate), old genuine packets are replayed, forged packets (wrong key)
/// for the coming steps and junk are sent. Returns (forwarded, duplicates, replays, forged).
struct Attacker {
    stop: Arc<AtomicBool>,
    counts: Arc<[AtomicU64; 4]>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Attacker {
    /// Attacks only around packets for steps up to `last_step` (the actuator's last step), so
    /// that everything it sends reaches a running actuator and must be counted there.
    fn start(listen: UdpSocket, actuator: String, last_step: u64) -> Attacker {
        let stop = Arc::new(AtomicBool::new(false));
        let counts: Arc<[AtomicU64; 4]> = Arc::new(Default::default());
        let (s, c) = (stop.clone(), counts.clone());
        listen
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let handle = std::thread::spawn(move || {
            // The relay stands in for the network path: scheduled like the daemons' receive
            // threads, or a loaded machine delays the genuine packets it forwards.
            let _ = daemon::realtime::promote(daemon::realtime::Role::Receive);
            let forged_key = Key::from_bytes([0xEE; 32]);
            let mut seen: Vec<Vec<u8>> = Vec::new();
            let mut buf = vec![0u8; 65_536];
            while !s.load(Ordering::Relaxed) {
                let Ok((n, _)) = listen.recv_from(&mut buf) else {
                    continue;
                };
                let pkt = buf[..n].to_vec();
                let step = wire::peek_step(&pkt).unwrap_or(u64::MAX);
                if step + 1 >= last_step {
                    continue;
                }
                let session = wire::peek_header(&pkt).map_or(0, |h| h.session);
                let send = |d: &[u8], i: usize| {
                    listen.send_to(d, &actuator).unwrap();
                    c[i].fetch_add(1, Ordering::Relaxed);
                };
                send(&pkt, 0);
                send(&pkt, 1);
                if seen.len() > 50 {
                    send(&seen[seen.len() - 50].clone(), 2);
                }
                let forged = encode(
                    &Packet::new(
                        session,
                        Body::Uplink(Uplink {
                            step: step + 1,
                            command: Command::Input(vec![1e3]),
                        }),
                    ),
                    &forged_key,
                );
                send(&forged, 3);
                seen.push(pkt);
            }
        });
        Attacker {
            stop,
            counts,
            handle: Some(handle),
        }
    }

    fn stop(mut self) -> [u64; 4] {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join().unwrap();
        }
        std::array::from_fn(|i| self.counts[i].load(Ordering::Relaxed))
    }
}

#[test]
fn forged_replayed_and_duplicate_packets_are_rejected_and_counted_the_plant_unaffected() {
    let _g = serial();
    let mut spec = LoopSpec::rg_bad_trace(2000);
    spec.uplink = None;
    spec.downlink = None;
    let mut d = Daemons::prepare(spec);
    let relay = UdpSocket::bind("127.0.0.1:0").unwrap();
    let relay_addr = relay.local_addr().unwrap();
    let attacker = Attacker::start(relay, format!("127.0.0.1:{}", d.ports.actuator), 2000);
    // The controller sends to the relay instead of the actuator.
    d.start_controller_to(&relay_addr.to_string(), "controller.mcap");
    d.start_actuator();
    let out = d.finish();
    let [forwarded, dups, replays, forged] = attacker.stop();
    let a = out.actuator.expect("actuator").summary();
    eprintln!(
        "actuator {a}\nrelay: {forwarded} forwarded, {dups} duplicates, {replays} replays, {forged} forged"
    );
    let r = &a["rejections"];
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(n("bad_tag"), forged, "every forged packet is counted");
    assert_eq!(
        n("accepted") + n("duplicate") + n("late") + n("early") + a["overflow"].as_u64().unwrap(),
        forwarded + dups + replays,
        "every genuine copy is accepted once or refused as duplicate, late or early"
    );
    assert!(n("duplicate") >= dups.min(replays), "{r}");

    // Unaffected: every input the actuator applied is a command the controller computed for
    // that very step, and the true state never left the constraints.
    let ctrl = read_log(&d.dir.join("controller.mcap")).unwrap();
    let sent: std::collections::HashMap<u64, Command> = ctrl
        .records::<ControllerStep>("/controller/step")
        .unwrap()
        .into_iter()
        .filter(|(_, s)| s.sent)
        .map(|(_, s)| (s.step, s.command))
        .collect();
    let ticks = read_log(&d.dir.join("actuator.mcap")).unwrap();
    let mut applied = 0;
    for (_, t) in ticks.records::<ActuatorTick>("/actuator/tick").unwrap() {
        if let Some(up) = t.uplink {
            assert_eq!(up.step, t.step);
            assert_eq!(Some(&up.command), sent.get(&t.step), "step {}", t.step);
            applied += 1;
        }
    }
    assert!(applied > 1000, "{applied} packets applied");
    let (v, worst) = violations(&plant_log(&d.dir));
    assert_eq!(v, 0, "violations (worst excess {worst})");
}

#[test]
fn a_junk_flood_does_not_raise_the_missed_deadline_fraction_beyond_the_baseline() {
    let _g = serial();
    // 500 steps (2.5 s): the flood and the baseline run over the whole of them.
    let steps = 500;
    let mut spec = LoopSpec::rg_bad_trace(steps);
    spec.uplink = None;
    spec.downlink = None;
    let mut d = Daemons::prepare(spec);
    d.start_controller("controller.mcap");
    d.start_actuator();
    let target = format!("127.0.0.1:{}", d.ports.actuator);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let (s2, n2) = (stop.clone(), sent.clone());
    let flood = std::thread::spawn(move || {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut junk = [0u8; 200];
        let mut x = 0x9e37_79b9_u32;
        while !s2.load(Ordering::Relaxed) {
            for b in junk.iter_mut() {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                *b = x as u8;
            }
            // Half the junk starts like a packet, so it is parsed further than the magic.
            if x.is_multiple_of(2) {
                junk[..4].copy_from_slice(b"SLPK");
                junk[4] = 1;
            }
            if sock.send_to(&junk[..(x as usize % 200)], &target).is_ok() {
                n2.fetch_add(1, Ordering::Relaxed);
            }
            if n2.load(Ordering::Relaxed).is_multiple_of(64) {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    });
    // The bare sleep loop, measured at the same time on the same machine.
    let t0 = Instant::now();
    let (baseline, _) = daemon::ticker::bare_sleep_baseline_like_the_daemons(
        Duration::from_millis(5),
        Duration::from_millis(5 * steps - 250),
    );
    let out = d.finish();
    stop.store(true, Ordering::Relaxed);
    let flooded = t0.elapsed().as_secs_f64();
    flood.join().unwrap();
    let a = out.actuator.expect("actuator").summary();
    let junk = sent.load(Ordering::Relaxed);
    let r = &a["rejections"];
    let counted = r["malformed"].as_u64().unwrap() + r["bad_tag"].as_u64().unwrap();
    let frac = a["lateness"]["missed_fraction"].as_f64().unwrap();
    eprintln!(
        "junk sent {junk}, counted {counted}; missed fraction actuator {frac:.4} vs bare sleep {:.4} (p99 {:.0} us vs {:.0} us)",
        baseline.missed_fraction, a["lateness"]["p99_us"], baseline.p99_us
    );
    // At least 5,000 datagrams a second (50,000 over the 10 s this test ran before).
    assert!(
        junk as f64 > 5_000.0 * flooded,
        "the flood was too weak: {junk} in {flooded:.1} s"
    );
    // Loopback UDP may drop under a flood (socket buffer): counted <= sent, most of it seen.
    assert!(
        counted <= junk && counted * 2 > junk,
        "{counted} of {junk} counted"
    );
    assert!(
        frac <= 1.5 * baseline.missed_fraction + 0.02,
        "missed fraction {frac} vs baseline {}",
        baseline.missed_fraction
    );
    let (v, _) = violations(&plant_log(&d.dir));
    assert_eq!(v, 0);
}

/// Steps of a 1 kHz run: 10 s by default, `SAFELOOP_KHZ_STEPS` for a longer one.
fn khz_steps() -> u64 {
    std::env::var("SAFELOOP_KHZ_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000)
}

/// `plant` with the Reference Reset at 1 ms, directly on loopback (every step a downlink goes
/// to the controller and its command must be back before the next tick), judged by the
/// project's 1 kHz bound: the steps without an applied command and the actuator's missed ticks each at most
/// 1.5 times the missed fraction of a bare sleep loop of the same run, plus 1 % of the steps.
fn khz_loop(plant: &str) {
    let _g = serial();
    let steps = khz_steps();
    let mut spec = LoopSpec::rg_bad_trace(steps);
    spec.period_ms = 1.0;
    spec.uplink = None;
    spec.downlink = None;
    spec.plant = plant.into();
    spec.reference = "step:1".into();
    let t0 = Instant::now();
    let mut d = Daemons::prepare(spec);
    let set_up = t0.elapsed();
    d.start_controller("controller.mcap");
    let ready = t0.elapsed() - set_up;
    d.start_actuator();
    // The bare sleep loop at the daemons' own scheduling priority, during the same run.
    let (baseline, realtime) = daemon::ticker::bare_sleep_baseline_like_the_daemons(
        Duration::from_millis(1),
        Duration::from_secs_f64(steps as f64 / 1000.0),
    );
    let out = d.finish();
    let a = out.actuator.expect("actuator").summary();
    let c = out.controller.expect("controller").summary();
    let frac = a["lateness"]["missed_fraction"].as_f64().unwrap();
    let applied = a["applied"].as_u64().unwrap();
    let without = 1.0 - applied as f64 / steps as f64;
    let bound = 1.5 * baseline.missed_fraction + 0.01;
    eprintln!(
        "{plant} rg-rr, T = 1 ms, {steps} steps (setup {set_up:?}, controller ready {ready:?}, real-time {realtime}): \
         steps without an applied command {without:.4}, actuator missed {frac:.4} (p50 {} us, p99 {} us, max {} us); \
         bare sleep missed {:.4} (p50 {:.0} us, p99 {:.0} us, max {:.0} us): bound {bound:.4}; \
         controller sent {} of {} computed, too late {}, solve us {}",
        a["lateness"]["p50_us"],
        a["lateness"]["p99_us"],
        a["lateness"]["max_us"],
        baseline.missed_fraction,
        baseline.p50_us,
        baseline.p99_us,
        baseline.max_us,
        c["sent"],
        c["computed"],
        c["too_late"],
        c["solve_us"]
    );
    assert_eq!(a["steps"], steps);
    assert!(
        without <= bound,
        "{applied} of {steps} commands applied in time: {without} of the steps without one vs bound {bound}"
    );
    assert!(frac <= bound, "actuator missed {frac} vs bound {bound}");
    let (v, _) = violations(&plant_log(&d.dir));
    assert_eq!(v, 0);
}

#[test]
fn the_daemons_keep_a_1ms_period_next_to_the_bare_sleep_baseline() {
    // The Segway belongs here, but its design at 1 ms (Õ∞(0..=20)) took about 30 min
    // to build in the test profile: CI runs the double integrator (its design builds in well
    // under a second) on the same bound, SAFELOOP_FULL=1 the Segway.
    let full = std::env::var_os("SAFELOOP_FULL").is_some_and(|v| v == "1");
    khz_loop(if full { "segway" } else { "double-integrator" });
}

#[test]
fn the_mpc_runs_across_the_daemons_on_the_nonlinear_segway() {
    let _g = serial();
    let trace = format!(
        "trace:{}",
        harness::repo().join("traces/bad.trace").display()
    );
    let spec = LoopSpec {
        plant: "segway-nonlinear".into(),
        controller: "mpc-tracking".into(),
        period_ms: 5.0,
        reference: "step:1".into(),
        steps: 2000,
        uplink: Some(trace.clone()),
        downlink: Some(trace),
        margin: 0.3,
    };
    // The default timing (wait 0.3 T for the downlink, guard 0.1 T): 3 ms of the 5 ms period
    // are left for the solve, ~0.25 ms median with the dense active-set solver.
    let mut d = Daemons::prepare(spec);
    d.start_controller("controller.mcap");
    d.start_actuator();
    let out = d.finish();
    let a = out.actuator.expect("actuator").summary();
    let c = out.controller.expect("controller").summary();
    eprintln!("actuator {a}\ncontroller {c}");
    let states = plant_log(&d.dir);
    assert!(!states.iter().any(|s| s.fallen), "the robot fell");
    let worst_tilt = states.iter().map(|s| s.y[0].abs()).fold(0.0, f64::max);
    eprintln!(
        "max |tilt| {worst_tilt:.4} rad (limit 0.1); solve us p50/p99/max {}",
        c["solve_us"]
    );
    assert!(worst_tilt < 0.1, "tilt {worst_tilt}");
    let pos = |k: usize| {
        tracked(
            "segway-nonlinear",
            plant::Loop::OpenLoop,
            0.005,
            &states[k].x,
        )
    };
    let end = pos(states.len() - 1);
    eprintln!("wheel position at 10 s {end:.3} m (reference 1 m)");
    assert!((end - 1.0).abs() < 0.1, "the MPC did not reach 1 m: {end}");
    // Every computed sequence was either sent in time or dropped as too late (never sent late).
    // The dense solver answers in a fraction of a millisecond; the steps where the nonlinear
    // plant has left the model's feasible region (~19% here) go through Clarabel twice (the
    // infeasible hard problem, then the soft recovery) and most of those miss the deadline
    // (seen: 1,537 of 1,914 in time, 377 too late, 358 infeasible).
    let n = |k: &str| c[k].as_u64().unwrap();
    assert!(n("computed") > 1000, "the MPC computed almost nothing: {c}");
    assert_eq!(n("sent") + n("too_late"), n("computed"));
    assert!(
        n("sent") * 10 >= n("computed") * 6,
        "fewer than 60% of the sequences were in time: {c}"
    );
    let (ok, text) = replay(&d.dir.join("controller.mcap"));
    assert!(ok, "{text}");
    eprintln!("{text}");
}

#[test]
fn the_actuator_refuses_to_start_without_a_plant_and_holds_when_it_goes_away() {
    let _g = serial();
    let mut d = Daemons::prepare(LoopSpec {
        uplink: None,
        downlink: None,
        ..LoopSpec::rg_bad_trace(1200)
    });
    // (a) No plant: stop the one `prepare` started, shorten the wait, expect a clear refusal.
    let plant = d.plant.take().unwrap();
    let _ = harness::terminate(plant, Duration::from_secs(10));
    let path = d.dir.join("actuator.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text.replacen("[plant]\n", "[plant]\nhello_timeout_ms = 500\n", 1);
    std::fs::write(&path, text).unwrap();
    d.start_actuator();
    let refused = harness::wait_for(d.actuator.take().unwrap(), Duration::from_secs(20));
    assert_eq!(refused.code, Some(1), "{}", refused.stderr);
    assert!(
        refused.stderr.contains("no plant answered on service")
            && refused.stderr.contains("safeloop-test/"),
        "{}",
        refused.stderr
    );

    // (b) With a plant that is killed after ~2 s: the actuator holds, logs, and keeps ticking.
    d.plant = Some(harness::spawn_plant(&d.dir));
    d.start_controller("controller.mcap");
    d.start_actuator();
    std::thread::sleep(Duration::from_secs(2));
    let _ = kill9(d.plant.take().unwrap());
    // The bare sleep loop while the actuator holds without its plant (the last ~4 s).
    let (baseline, _) = daemon::ticker::bare_sleep_baseline_like_the_daemons(
        Duration::from_millis(5),
        Duration::from_secs(3),
    );
    let out = d.finish();
    let act = out.actuator.expect("actuator");
    assert_eq!(act.code, Some(0), "{}", act.stderr);
    let a = act.summary();
    eprintln!("actuator {a}\n{}", act.stderr);
    assert_eq!(a["steps"], 1200);
    let timeouts = a["plant_timeouts"].as_u64().unwrap();
    assert!(timeouts > 500, "{timeouts} steps without the plant");
    assert!(
        act.stderr.contains("the plant does not answer"),
        "{}",
        act.stderr
    );
    // Holding costs the ticker nothing once the plant counts as gone: its wake-ups are as
    // late as a bare sleep loop's of the same run (three times its p90 plus a tenth of the
    // period for the extra wake-ups of a tick), not half a period late waiting on a dead peer.
    let p90 = a["lateness"]["p90_us"].as_f64().unwrap();
    eprintln!(
        "actuator p90 {p90:.0} us vs bare sleep p90 {:.0} us",
        baseline.p90_us
    );
    assert!(
        p90 <= 3.0 * baseline.p90_us + 500.0,
        "the actuator fell behind while the plant was gone: p90 {p90} us vs bare sleep {} us: {a}",
        baseline.p90_us
    );
    let log = read_log(&d.dir.join("actuator.mcap")).unwrap();
    let errors = log
        .topic("/events")
        .filter(|m| m.json["level"].as_u64() == Some(4))
        .count();
    assert!(errors >= 1, "no error event logged");
}

#[test]
fn bad_configuration_fields_are_named_with_exit_code_2() {
    let dir = std::env::temp_dir().join(format!("safeloop-badcfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases: &[(&str, &str, &str)] = &[
        (
            "safeloop-actuator",
            "[network]\nlisten = \"127.0.0.1:1\"\ncontroller = \"127.0.0.1:2\"\nkey_file = \"k\"\n[loop]\nperiod_ms = -5.0\nu0 = [0.0]\n[actuator]\nkind = \"zero-order-hold\"\n[plant]\nservice = \"s\"\n",
            "loop.period_ms",
        ),
        (
            "safeloop-actuator",
            "[network]\nlisten = \"127.0.0.1:1\"\ncontroller = \"127.0.0.1:2\"\nkey_file = \"k\"\n[loop]\nperiod_ms = 5.0\nu0 = [0.0]\n[actuator]\nkind = \"warp-drive\"\n[plant]\nservice = \"s\"\n",
            "warp-drive",
        ),
        (
            "safeloop-actuator",
            "[network]\nlisten = \"127.0.0.1:1\"\ncontroller = \"127.0.0.1:2\"\nkey_file = \"missing.key\"\n[loop]\nperiod_ms = 5.0\nu0 = [0.0]\n[actuator]\nkind = \"integrator\"\n[plant]\nservice = \"s\"\n",
            "missing.key",
        ),
        (
            "safeloop-controller",
            "[network]\nlisten = \"127.0.0.1:1\"\nactuator = \"127.0.0.1:2\"\nkey_file = \"k\"\n[loop]\nperiod_ms = 5.0\n[controller]\nname = \"rg-rr\"\nplant = \"segway\"\nreference = \"step:1,2\"\n",
            "controller.reference",
        ),
        (
            "safeloop-controller",
            "[network]\nlisten = \"127.0.0.1:1\"\nactuator = \"127.0.0.1:2\"\nkey_file = \"k\"\n[loop]\nperiod_ms = 5.0\nwiat = 0.3\n[controller]\nname = \"rg-rr\"\nplant = \"segway\"\nreference = \"step:1\"\n",
            "wiat",
        ),
        (
            "safeloop-controller",
            "[network]\nlisten = \"127.0.0.1:1\"\nactuator = \"127.0.0.1:2\"\nkey_file = \"k\"\n[loop]\nperiod_ms = 5.0\n[controller]\nname = \"rg-magic\"\nplant = \"segway\"\nreference = \"step:1\"\n",
            "controller.name",
        ),
    ];
    std::fs::write(dir.join("k"), "00".repeat(32)).unwrap();
    for (i, (name, text, needle)) in cases.iter().enumerate() {
        let path = dir.join(format!("case{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = std::process::Command::new(bin(name))
            .arg("--config")
            .arg(&path)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "case {i} ({name}): {err}");
        assert!(
            err.contains(needle),
            "case {i}: `{needle}` not named in: {err}"
        );
    }
}
