//! A few values of every record type, covering each optional field and command kind.

use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, Level, LogEvent, PlantState, Rejections, RunMeta,
    SessionStart, Timestamp, Timing,
};
use daemon::ticker::LatenessSummary;
use wire::{Command, Downlink, RejectCounters, Uplink};

pub(crate) fn plant_states() -> Vec<PlantState> {
    vec![
        PlantState {
            step: 0,
            time: 0.0,
            x: vec![0.0; 4],
            x_meas: vec![0.0; 4],
            u: vec![0.0],
            y: vec![0.0, 0.0],
            violation: false,
            max_excess: -0.1,
            fallen: false,
        },
        PlantState {
            step: 7,
            time: 0.035,
            x: vec![0.1, -0.2, 1e-300, 3.5e12],
            x_meas: vec![0.1, -0.2, 0.0, 3.5e12],
            u: vec![-11.0],
            y: vec![0.1025, -11.0],
            violation: true,
            max_excess: 0.0025,
            fallen: true,
        },
    ]
}

pub(crate) fn commands() -> Vec<Command> {
    vec![
        Command::Empty,
        Command::Input(vec![1.5]),
        Command::Input(vec![]),
        Command::Sequence {
            q: 41,
            inputs: vec![vec![0.5, -0.5], vec![0.25, 1.0], vec![]],
        },
        Command::Sequence {
            q: 0,
            inputs: vec![],
        },
    ]
}

pub(crate) fn actuator_ticks() -> Vec<ActuatorTick> {
    let mut v = vec![ActuatorTick {
        step: 1,
        lateness_us: 57.25,
        x: vec![0.0, 0.1],
        uplink: None,
        u: vec![0.0],
        s: vec![],
        big_theta: None,
        plant_ok: true,
    }];
    for (i, c) in commands().into_iter().enumerate() {
        v.push(ActuatorTick {
            step: 2 + i as u64,
            lateness_us: 1200.0,
            x: vec![0.5, -0.1],
            uplink: Some(Uplink {
                step: 2 + i as u64,
                command: c,
            }),
            u: vec![1.0],
            s: vec![3.0, 1.0],
            big_theta: Some(i % 3 == 0),
            plant_ok: i % 2 == 0,
        });
    }
    v
}

pub(crate) fn controller_steps() -> Vec<ControllerStep> {
    commands()
        .into_iter()
        .enumerate()
        .map(|(i, command)| ControllerStep {
            step: 10 + i as u64,
            downlink: (i % 2 == 1).then(|| Downlink {
                step: 9 + i as u64,
                x: vec![0.1, 0.2, 0.3, 0.4],
                u: vec![0.7],
                s: if i == 3 { vec![2.0, 0.0] } else { vec![] },
            }),
            r: vec![5.0],
            command,
            solve_us: 4800.5,
            sent: i != 2,
            feasible: i != 0,
        })
        .collect()
}

pub(crate) fn arrivals() -> Vec<Arrival> {
    (0..5)
        .map(|k| Arrival {
            step: k,
            arrived: k % 2 == 0,
        })
        .collect()
}

pub(crate) fn rejections() -> Vec<Rejections> {
    vec![
        Rejections::from_counters(&RejectCounters::default(), 0),
        Rejections {
            counters: RejectCounters {
                accepted: 1000,
                malformed: 1,
                bad_tag: 2,
                other_session: 3,
                wrong_kind: 4,
                duplicate: 5,
                late: 6,
                early: 7,
                invalid: 9,
                unverified: 10,
            },
            overflow: 8,
        },
    ]
}

pub(crate) fn timings() -> Vec<Timing> {
    vec![Timing {
        role: "actuator".into(),
        lateness: LatenessSummary {
            count: 12000,
            missed: 3,
            missed_fraction: 0.00025,
            threshold_us: 2500.0,
            mean_us: 80.5,
            p50_us: 60.5,
            p90_us: 110.5,
            p99_us: 400.5,
            max_us: 31000.25,
        },
    }]
}

pub(crate) fn session_starts() -> Vec<SessionStart> {
    vec![SessionStart {
        // Above 2^53: JSON must keep every bit.
        session: 0x17f3_a5c2_9e01_b347,
        initial: Downlink {
            step: 0,
            x: vec![0.0; 4],
            u: vec![0.0],
            s: vec![],
        },
    }]
}

pub(crate) fn log_events() -> Vec<LogEvent> {
    vec![
        LogEvent {
            timestamp: Timestamp::from_ns(1_700_000_000_123_456_789),
            level: Level::Info,
            message: "started".into(),
            name: "actuator".into(),
            file: "src/daemon.rs".into(),
            line: 42,
        },
        LogEvent {
            timestamp: Timestamp { sec: 0, nsec: 0 },
            level: Level::Fatal,
            message: "plant link lost: \"x\"\n\u{e9}".into(),
            name: String::new(),
            file: String::new(),
            line: 0,
        },
    ]
}

/// The metadata every round-trip and durability log is written with.
pub(crate) fn meta() -> RunMeta {
    RunMeta::new("actuator")
        .with("config", "[loop]\nperiod = \"5ms\"\n# \u{e9}t\u{e9}\n")
        .with("plant", "segway")
        .with("session", "0x17f3a5c29e01b347")
        .with("version", env!("CARGO_PKG_VERSION"))
}
