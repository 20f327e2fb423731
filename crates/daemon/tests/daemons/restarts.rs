//! Issue 11's plant-restart row: a plant killed (SIGKILL) and started again comes back at its
//! own initial state, so the actuator starts a new session from the measured state (a new
//! session id, a fresh actuator, steps from 0) instead of holding the old session's input;
//! the controller follows the new session through its hello. Judged on the restarted plant's
//! true state (its own log).

use std::time::Duration;

use crate::harness::{Daemons, LoopSpec, kill9, serial, spawn_plant};
use crate::loops::{plant_log, violations};

#[test]
fn a_restarted_plant_starts_a_new_session_and_stays_safe() {
    let _g = serial();
    let mut spec = LoopSpec::rg_bad_trace(1600);
    spec.uplink = None;
    spec.downlink = None;
    let mut d = Daemons::prepare(spec);
    // The restarted plant runs from a copy of plant.toml in a subdirectory, so that its log
    // (relative to its configuration) is a file of its own and both runs are kept.
    let second = d.dir.join("second");
    std::fs::create_dir_all(&second).unwrap();
    std::fs::copy(d.dir.join("plant.toml"), second.join("plant.toml")).unwrap();
    d.start_controller("controller.mcap");
    d.start_actuator();
    std::thread::sleep(Duration::from_secs(2));
    let _ = kill9(d.plant.take().unwrap());
    std::thread::sleep(Duration::from_millis(700));
    d.plant = Some(spawn_plant(&second));
    let out = d.finish();
    let act = out.actuator.expect("actuator");
    let a = act.summary();
    let c = out.controller.expect("controller").summary();
    eprintln!("actuator {a}\ncontroller {c}");
    assert_eq!(a["sessions"], 2, "{}", act.stderr);
    assert!(
        act.stderr.contains("the plant restarted: new session"),
        "{}",
        act.stderr
    );
    assert_eq!(c["sessions"], 2, "the controller followed the new session");
    let states = plant_log(&second);
    assert!(
        states.len() > 200,
        "{} steps after the restart",
        states.len()
    );
    let (v, worst) = violations(&states);
    assert_eq!(
        v, 0,
        "violations after the plant restart (worst excess {worst})"
    );
    let (v, worst) = violations(&plant_log(&d.dir));
    assert_eq!(v, 0, "violations before the kill (worst excess {worst})");
}
