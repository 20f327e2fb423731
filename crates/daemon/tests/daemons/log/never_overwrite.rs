//! Nothing a user recorded is overwritten: an existing log is refused (the CLI), kept under its
//! name while the new run takes a stamped one (a restarted daemon), or truncated only when asked;
//! `/events` name the real caller; `info` summarises a whole log and a cut one.

use std::path::Path;

use daemon::background::Background;
use daemon::log::{
    Existing, Level, LogError, LogEvent, LogOptions, PlantState, RunLog, RunMeta, read_log,
    stamped_path, summarize, utc_iso, utc_stamp,
};
use daemon::shell::ShellLog;

fn options(existing: Existing) -> LogOptions {
    LogOptions {
        existing,
        ..LogOptions::default()
    }
}

fn write_run(path: &Path, role: &str, existing: Existing) -> std::path::PathBuf {
    let mut log = RunLog::create_with(path, &RunMeta::new(role), options(existing)).unwrap();
    let actual = log.path().to_owned();
    log.event(1, Level::Info, role).unwrap();
    log.finish().unwrap();
    actual
}

fn role_of(path: &Path) -> String {
    read_log(path).unwrap().meta.role().unwrap().to_owned()
}

#[test]
fn an_existing_log_is_refused_by_default_and_left_intact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_run(&path, "first", Existing::Refuse);
    let before = std::fs::read(&path).unwrap();
    let e = RunLog::create(&path, &RunMeta::new("second")).unwrap_err();
    assert!(matches!(e, LogError::Exists { .. }), "{e:?}");
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("--force"), "{e}");
    assert_eq!(
        std::fs::read(&path).unwrap(),
        before,
        "the refused create touched the file"
    );
}

#[test]
fn rename_keeps_both_logs_and_overwrite_only_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("controller.mcap");
    assert_eq!(write_run(&path, "first", Existing::Rename), path);
    let second = write_run(&path, "second", Existing::Rename);
    let third = write_run(&path, "third", Existing::Rename);
    assert_ne!(second, path);
    assert_ne!(
        third, second,
        "two restarts within one second still get two files"
    );
    for p in [&second, &third] {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            name.starts_with("controller-") && name.ends_with(".mcap"),
            "{name}"
        );
    }
    assert_eq!(role_of(&path), "first");
    assert_eq!(role_of(&second), "second");
    assert_eq!(role_of(&third), "third");
    write_run(&path, "forced", Existing::Overwrite);
    assert_eq!(role_of(&path), "forced");
}

#[test]
fn a_restarted_daemon_log_names_where_it_went() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("actuator.mcap");
    drop(ShellLog::open(Some(&path), &RunMeta::new("actuator")).unwrap());
    drop(ShellLog::open(Some(&path), &RunMeta::new("actuator")).unwrap());
    let mut files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 2, "{files:?}");
    let renamed = files.iter().find(|p| **p != path).unwrap();
    let c = read_log(renamed).unwrap();
    let warned = c
        .records::<LogEvent>("/events")
        .unwrap()
        .into_iter()
        .any(|(_, e)| e.level == Level::Warning && e.message.contains("actuator.mcap"));
    assert!(warned, "the new log does not say which log it kept");
}

#[test]
fn stamped_names_and_utc_times_match_the_calendar() {
    // Reference values from Python's datetime (UTC), an independent implementation.
    let cases = [
        (0u64, "1970-01-01T00:00:00"),
        (951_782_400, "2000-02-29T00:00:00"),
        (1_000_000_000, "2001-09-09T01:46:40"),
        (4_107_542_400, "2100-03-01T00:00:00"),
        (1_781_567_999, "2026-06-15T23:59:59"),
    ];
    for (secs, iso) in cases {
        let ns = secs * 1_000_000_000 + 123_456_789;
        assert_eq!(utc_iso(ns), format!("{iso}.123Z"));
        assert_eq!(utc_stamp(ns), format!("{}Z", iso.replace(['-', ':'], "")));
    }
    assert_eq!(
        stamped_path(Path::new("/d/run.mcap"), "S", 0),
        Path::new("/d/run-S.mcap")
    );
    assert_eq!(stamped_path(Path::new("run"), "S", 2), Path::new("run-S-2"));
}

#[test]
fn events_queued_through_the_log_thread_name_their_caller() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("events.mcap");
    let bg = Background::spawn(RunLog::create(&path, &RunMeta::new("t")).unwrap()).unwrap();
    let line = line!() + 1;
    bg.event(5, Level::Error, "from the test".into());
    bg.finish().unwrap();
    let events = read_log(&path)
        .unwrap()
        .records::<LogEvent>("/events")
        .unwrap();
    let (_, e) = &events[0];
    assert!(e.file.ends_with("never_overwrite.rs"), "source {}", e.file);
    assert_eq!(e.line, line);
}

fn plant_state(step: u64, max_excess: f64, violation: bool) -> PlantState {
    PlantState {
        step,
        time: step as f64 * 0.01,
        x: vec![0.0],
        x_meas: vec![0.0],
        u: vec![0.0],
        y: vec![0.0],
        violation,
        max_excess,
        fallen: false,
    }
}

#[test]
fn info_counts_topics_and_violations_including_non_finite_ones() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plant.mcap");
    let mut log = RunLog::create(&path, &RunMeta::new("plant").with("session", "42")).unwrap();
    let t0 = 1_781_567_999_000_000_000u64;
    let excess = [-0.5, 0.25, f64::NAN, -0.1];
    for (k, e) in excess.iter().enumerate() {
        let s = plant_state(k as u64, *e, *e > 0.0);
        log.write("/plant/state", t0 + k as u64 * 10_000_000, &s)
            .unwrap();
    }
    log.event(t0, Level::Warning, "w").unwrap();
    log.finish().unwrap();
    let bytes = std::fs::metadata(&path).unwrap().len();
    let info = summarize(&read_log(&path).unwrap(), bytes);
    assert!(!info.truncated);
    assert_eq!(info.metadata.get("session").map(String::as_str), Some("42"));
    assert_eq!(info.messages, 5);
    let plant = info
        .topics
        .iter()
        .find(|t| t.topic == "/plant/state")
        .unwrap();
    assert_eq!(
        (plant.messages, plant.schema.as_str()),
        (4, "safeloop.PlantState")
    );
    let s = info.safety.as_ref().unwrap();
    // The NaN step is a violation although its `violation` flag says false.
    assert_eq!((s.steps, s.violating_steps), (4, 2));
    assert_eq!(s.max_excess, Some(0.25));
    assert!((info.duration_s - 0.03).abs() < 1e-9, "{}", info.duration_s);
    assert_eq!(info.start.as_deref(), Some("2026-06-15T23:59:59.000Z"));
    assert_eq!(info.events.get("warning"), Some(&1));

    // Cut in the middle: everything before the cut is still summarised.
    let full = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &full[..full.len() * 2 / 3]).unwrap();
    let info = summarize(&read_log(&cut).unwrap(), 0);
    assert!(info.truncated);
    assert_eq!(info.metadata.get("role").map(String::as_str), Some("plant"));
}
