//! Every record type and the metadata survive a write and a read; wrong types and bad files
//! are errors naming the topic, the message or the path.

use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, EVENTS_TOPIC, Level, LogContents, LogError, LogEvent,
    Record, RunLog, RunMeta, SessionStart, Timestamp, Timing, read_log,
};
use serde_json::Value;

use super::samples::*;

fn write_all<T: Record>(log: &mut RunLog, topic: &str, t0: u64, samples: &[T]) {
    for (i, s) in samples.iter().enumerate() {
        log.write(topic, t0 + i as u64 * 5_000_000, s).unwrap();
    }
}

fn assert_round_trip<T: Record + PartialEq + std::fmt::Debug>(
    c: &LogContents,
    topic: &str,
    t0: u64,
    samples: &[T],
) {
    let got = c.records::<T>(topic).unwrap();
    let want: Vec<(u64, T)> = samples
        .iter()
        .enumerate()
        .map(|(i, s)| (t0 + i as u64 * 5_000_000, s.clone_via_json()))
        .collect();
    assert_eq!(got, want, "topic {topic}");
}

/// Clone through serde, because the record types need not be Clone for the trait.
trait CloneViaJson {
    fn clone_via_json(&self) -> Self;
}

impl<T: Record> CloneViaJson for T {
    fn clone_via_json(&self) -> Self {
        serde_json::from_value(serde_json::to_value(self).unwrap()).unwrap()
    }
}

#[test]
fn every_record_type_and_the_metadata_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let mut log = RunLog::create(&path, &meta()).unwrap();
    write_all(&mut log, "/plant/state", 1_000, &plant_states());
    write_all(&mut log, "/actuator/tick", 2_000, &actuator_ticks());
    write_all(&mut log, "/controller/step", 3_000, &controller_steps());
    write_all(&mut log, "/link/uplink", 4_000, &arrivals());
    write_all(&mut log, "/link/downlink", 4_001, &arrivals());
    write_all(&mut log, "/actuator/rejections", 5_000, &rejections());
    write_all(&mut log, "/controller/timing", 6_000, &timings());
    write_all(&mut log, "/controller/session", 7_000, &session_starts());
    write_all(&mut log, EVENTS_TOPIC, 8_000, &log_events());
    log.finish().unwrap();

    let c = read_log(&path).unwrap();
    assert!(!c.truncated, "{:?}", c.truncation);
    assert_eq!(c.meta, meta());
    assert_round_trip(&c, "/plant/state", 1_000, &plant_states());
    assert_round_trip(&c, "/actuator/tick", 2_000, &actuator_ticks());
    assert_round_trip(&c, "/controller/step", 3_000, &controller_steps());
    assert_round_trip(&c, "/link/uplink", 4_000, &arrivals());
    assert_round_trip(&c, "/link/downlink", 4_001, &arrivals());
    assert_round_trip(&c, "/actuator/rejections", 5_000, &rejections());
    assert_round_trip(&c, "/controller/timing", 6_000, &timings());
    assert_round_trip(&c, "/controller/session", 7_000, &session_starts());
    assert_round_trip(&c, EVENTS_TOPIC, 8_000, &log_events());
    // The samples themselves, not only their JSON images, survive.
    let ticks = c.records::<ActuatorTick>("/actuator/tick").unwrap();
    assert_eq!(
        ticks.into_iter().map(|(_, t)| t).collect::<Vec<_>>(),
        actuator_ticks()
    );
    let steps = c.records::<ControllerStep>("/controller/step").unwrap();
    assert_eq!(
        steps.into_iter().map(|(_, t)| t).collect::<Vec<_>>(),
        controller_steps()
    );
    assert_eq!(
        c.records::<SessionStart>("/controller/session").unwrap()[0]
            .1
            .session,
        0x17f3_a5c2_9e01_b347
    );
    let schema_names: Vec<&str> = c
        .topic("/link/uplink")
        .map(|m| m.schema_name.as_str())
        .collect();
    assert_eq!(schema_names, vec!["safeloop.Arrival"; 5]);
}

#[test]
fn events_name_the_caller_and_the_role() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("events.mcap");
    let mut log = RunLog::create(&path, &RunMeta::new("controller")).unwrap();
    let line = line!() + 1;
    log.event(
        1_500_000_000_000_000_001,
        Level::Warning,
        "blackout of 40 steps",
    )
    .unwrap();
    // What a wrapper that queues events to a thread passes on.
    let elsewhere = std::panic::Location::caller();
    log.event_at(2, Level::Debug, "queued", elsewhere).unwrap();
    log.finish().unwrap();
    let events = read_log(&path)
        .unwrap()
        .records::<LogEvent>(EVENTS_TOPIC)
        .unwrap();
    assert_eq!(events.len(), 2);
    assert_eq!(events[1].1.line, elsewhere.line());
    assert_eq!(events[1].1.level, Level::Debug);
    let (t, e) = &events[0];
    assert_eq!(*t, 1_500_000_000_000_000_001);
    assert_eq!(
        e.timestamp,
        Timestamp {
            sec: 1_500_000_000,
            nsec: 1
        }
    );
    assert_eq!(e.timestamp.as_ns(), *t);
    assert_eq!(e.level, Level::Warning);
    assert_eq!(e.name, "controller");
    // The caller's file: this module of the test binary.
    assert!(e.file.ends_with("round_trip.rs"), "{}", e.file);
    assert_eq!(e.line, line);
    let raw = &read_log(&path).unwrap().messages[0].json;
    assert_eq!(raw["level"], Value::from(3));
}

#[test]
fn wrong_types_are_errors_naming_the_topic_and_index() {
    /// Claims to be an Arrival but is not: its second message cannot decode as one.
    #[derive(serde::Serialize, serde::Deserialize)]
    struct FakeArrival {
        step: String,
    }
    impl Record for FakeArrival {
        const SCHEMA_NAME: &'static str = "safeloop.Arrival";
        fn json_schema() -> &'static str {
            r#"{"type":"object","properties":{"step":{"type":"string"}}}"#
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("types.mcap");
    let mut log = RunLog::create(&path, &RunMeta::new("test")).unwrap();
    log.write("/link/uplink", 1, &arrivals()[0]).unwrap();
    log.write("/link/uplink", 2, &FakeArrival { step: "two".into() })
        .unwrap();
    let e = log.write("/link/uplink", 3, &timings()[0]).unwrap_err();
    assert!(matches!(e, LogError::TopicType { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("/link/uplink") && msg.contains("safeloop.Timing"),
        "{msg}"
    );
    log.finish().unwrap();

    let c = read_log(&path).unwrap();
    let e = c.records::<Arrival>("/link/uplink").unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, LogError::Decode { index: 1, .. }), "{msg}");
    assert!(
        msg.contains("/link/uplink") && msg.contains("message 1"),
        "{msg}"
    );
    assert!(msg.contains("types.mcap"), "{msg}");
    let e = c.records::<Timing>("/link/uplink").unwrap_err();
    assert!(
        matches!(e, LogError::SchemaMismatch { index: 0, .. }),
        "{e}"
    );
    // A topic that was never written is simply empty.
    assert!(c.records::<Arrival>("/nope").unwrap().is_empty());
}

#[test]
fn bad_files_are_errors_naming_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let e = read_log(&missing).unwrap_err();
    // A log to read that is missing is the user's input at fault: exit code 2.
    assert!(matches!(e, LogError::Open { .. }), "{e:?}");
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("missing.mcap"), "{e}");

    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "this is a text file, not a log\n").unwrap();
    let e = read_log(&text).unwrap_err();
    assert!(matches!(e, LogError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("notes.mcap"), "{e}");

    let unwritable = dir.path().join("no-such-dir").join("run.mcap");
    let e = RunLog::create(&unwritable, &RunMeta::new("x")).unwrap_err();
    assert!(e.to_string().contains("no-such-dir"), "{e}");
    assert_eq!(
        e.exit_code(),
        1,
        "a log that cannot be written is a runtime failure"
    );

    // MCAP magic followed by garbage: nothing readable, reported as cut short, no panic.
    let garbage = dir.path().join("garbage.mcap");
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.extend((0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    std::fs::write(&garbage, &bytes).unwrap();
    let c = read_log(&garbage).unwrap();
    assert!(c.truncated && c.messages.is_empty());
}

#[test]
fn dropping_a_log_finishes_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.mcap");
    {
        let mut log = RunLog::create(&path, &meta()).unwrap();
        write_all(&mut log, "/link/uplink", 0, &arrivals());
    }
    let c = read_log(&path).unwrap();
    assert!(!c.truncated, "{:?}", c.truncation);
    assert_eq!(c.records::<Arrival>("/link/uplink").unwrap().len(), 5);
}
