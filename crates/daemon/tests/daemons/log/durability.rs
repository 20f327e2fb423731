//! A log cut at any byte, or by SIGKILL, yields a prefix of what was written, with every
//! flushed record.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command as Process, Stdio};
use std::time::{Duration, Instant};

use daemon::log::{
    ActuatorTick, Arrival, EVENTS_TOPIC, Level, LogEvent, LogOptions, LoggedMessage, PlantState,
    RunLog, RunMeta, read_log,
};

use super::samples::*;

/// A log of a few hundred mixed messages in many small chunks.
fn write_mixed(path: &Path, options: LogOptions) -> usize {
    let mut log = RunLog::create_with(path, &meta(), options).unwrap();
    let mut n = 0;
    for k in 0..30u64 {
        let t = k * 5_000_000;
        for s in plant_states() {
            log.write("/plant/state", t, &PlantState { step: k, ..s })
                .unwrap();
            n += 1;
        }
        for a in actuator_ticks() {
            log.write("/actuator/tick", t, &ActuatorTick { step: k, ..a })
                .unwrap();
            n += 1;
        }
        log.write(
            "/link/uplink",
            t,
            &Arrival {
                step: k,
                arrived: k % 3 != 0,
            },
        )
        .unwrap();
        n += 1;
        if k % 10 == 0 {
            log.event(t, Level::Info, &format!("step {k}")).unwrap();
            n += 1;
        }
    }
    log.finish().unwrap();
    n
}

#[test]
fn a_log_cut_at_any_byte_yields_a_prefix() {
    let _serial = crate::harness::serial();
    let dir = tempfile::tempdir().unwrap();
    for (name, compress) in [("zstd", true), ("plain", false)] {
        let path = dir.path().join(format!("full-{name}.mcap"));
        let n = write_mixed(
            &path,
            LogOptions {
                chunk_size: 2048,
                compress,
                ..LogOptions::default()
            },
        );
        let full = read_log(&path).unwrap();
        assert!(!full.truncated, "{name}: {:?}", full.truncation);
        assert_eq!(full.messages.len(), n);
        let bytes = std::fs::read(&path).unwrap();
        let cut_path = dir.path().join(format!("cut-{name}.mcap"));
        let mut last_count = 0;
        let mut partial = 0;
        for cut in (0..bytes.len()).step_by(97) {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let c = read_log(&cut_path).unwrap_or_else(|e| panic!("{name}: cut at {cut}: {e}"));
            assert!(
                c.truncated,
                "{name}: cut at {cut} of {} not flagged",
                bytes.len()
            );
            assert!(c.truncation.is_some());
            let got = c.messages.len();
            assert!(got <= n, "{name}: cut at {cut}: {got} messages of {n}");
            assert_eq!(
                c.messages[..],
                full.messages[..got],
                "{name}: cut at {cut}: not a prefix"
            );
            assert!(
                got >= last_count,
                "{name}: cut at {cut}: fewer messages than a shorter cut"
            );
            last_count = got;
            if got > 0 {
                assert_eq!(c.meta, meta(), "{name}: cut at {cut}: metadata lost");
            }
            if got > 0 && got < n {
                partial += 1;
            }
        }
        // Small chunks: most cuts fall after some complete chunk and before the last.
        assert!(
            partial > 10,
            "{name}: only {partial} cuts gave a partial log"
        );
        assert!(
            last_count >= n * 9 / 10,
            "{name}: the last cut kept {last_count} of {n}"
        );
    }
}

#[test]
fn flushes_happen_every_half_second_of_log_time() {
    let _serial = crate::harness::serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flush.mcap");
    let mut log = RunLog::create(&path, &meta()).unwrap();
    let len = || std::fs::metadata(&path).unwrap().len();
    let after_create = len();
    let copy_and_read = || -> Vec<LoggedMessage> {
        let copy = dir.path().join("copy.mcap");
        std::fs::copy(&path, &copy).unwrap();
        let c = read_log(&copy).unwrap();
        assert!(c.truncated);
        assert_eq!(c.meta, meta(), "metadata is on disk from the start");
        c.messages
    };
    // 0.4 s of log time in small records: still in the open chunk.
    for k in 0..5u64 {
        log.write(
            "/link/uplink",
            k * 100_000_000,
            &Arrival {
                step: k,
                arrived: true,
            },
        )
        .unwrap();
    }
    assert_eq!(
        len(),
        after_create,
        "a chunk was written before the flush interval"
    );
    assert!(copy_and_read().is_empty());
    // The record at 0.5 s triggers the flush, and everything so far is on disk.
    log.write(
        "/link/uplink",
        500_000_000,
        &Arrival {
            step: 5,
            arrived: true,
        },
    )
    .unwrap();
    assert!(len() > after_create);
    assert_eq!(copy_and_read().len(), 6);
    // An explicit flush writes the rest.
    log.write(
        "/link/uplink",
        500_000_001,
        &Arrival {
            step: 6,
            arrived: false,
        },
    )
    .unwrap();
    log.flush().unwrap();
    assert_eq!(copy_and_read().len(), 7);
    // A warning is flushed at once.
    log.event(500_000_002, Level::Warning, "look").unwrap();
    assert_eq!(copy_and_read().len(), 8);
    log.finish().unwrap();
}

const CHILD_ENV: &str = "SAFELOOP_TEST_KILLED_LOG";
const FLUSHED: u64 = 300;
const FLUSHED_MARKER: &str = "SAFELOOP-CHILD-FLUSHED";

/// Not a test of its own: the body of the child process that
/// `a_sigkilled_writer_keeps_what_it_flushed` spawns and kills. Without the variable it does
/// nothing.
#[test]
fn sigkilled_writer_child() {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut log = RunLog::create(Path::new(&path), &RunMeta::new("killed-child")).unwrap();
    // 1 us of log time apart: only the explicit flush below writes them.
    for k in 0..FLUSHED {
        log.write(
            "/link/uplink",
            k * 1_000,
            &Arrival {
                step: k,
                arrived: k % 3 != 0,
            },
        )
        .unwrap();
    }
    log.event(FLUSHED * 1_000, Level::Warning, "about to be killed")
        .unwrap();
    // libtest prints "test name ... " without a newline first: the marker ends that line.
    println!("{FLUSHED_MARKER}");
    // Keep writing (unflushed) until killed; give up after a minute.
    let give_up = Instant::now() + Duration::from_secs(60);
    let mut k = FLUSHED;
    while Instant::now() < give_up {
        log.write(
            "/link/uplink",
            k * 1_000,
            &Arrival {
                step: k,
                arrived: true,
            },
        )
        .unwrap();
        k += 1;
        std::thread::sleep(Duration::from_micros(200));
    }
    std::process::abort();
}

#[test]
fn a_sigkilled_writer_keeps_what_it_flushed() {
    let _serial = crate::harness::serial();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = Process::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            // The test's path in this binary (the harness matches it exactly).
            "log::durability::sigkilled_writer_child",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.ends_with(FLUSHED_MARKER) {
                let _ = tx.send(());
            }
        }
    });
    let flushed = rx.recv_timeout(Duration::from_secs(60));
    // Let it write some unflushed records first, so the kill lands mid-chunk.
    std::thread::sleep(Duration::from_millis(50));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    flushed.expect("the child never reported its flush");

    let c = read_log(&path).unwrap();
    assert!(
        c.truncated,
        "a killed writer cannot have written the footer"
    );
    assert_eq!(c.meta, RunMeta::new("killed-child"));
    let arrivals = c.records::<Arrival>("/link/uplink").unwrap();
    assert!(
        arrivals.len() as u64 >= FLUSHED,
        "only {} arrivals survived",
        arrivals.len()
    );
    for (i, (t, a)) in arrivals.iter().enumerate() {
        assert_eq!(a.step, i as u64, "not a prefix");
        assert_eq!(*t, i as u64 * 1_000);
    }
    let events = c.records::<LogEvent>(EVENTS_TOPIC).unwrap();
    assert_eq!(events.len(), 1);
    assert_eq!(events[0].1.message, "about to be killed");
    assert_eq!(events[0].1.name, "killed-child");
}
