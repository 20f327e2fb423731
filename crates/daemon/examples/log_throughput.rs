//! How fast a [`RunLog`] takes `ActuatorTick` records, and how long one write can stall the
//! caller (a write that closes a chunk compresses and writes it).
//!
//! `cargo run -p daemon --example log_throughput [N]`: N records (default 200000), zstd and
//! plain chunks; prints records/s, bytes/record and write-time quantiles.

use std::time::{Duration, Instant};

use daemon::log::{ActuatorTick, LogOptions, RunLog, RunMeta, read_log};
use wire::{Command, Uplink};

fn tick(k: u64) -> ActuatorTick {
    let f = k as f64 * 1e-3;
    ActuatorTick {
        step: k,
        lateness_us: 50.0 + (k % 17) as f64,
        x: vec![f.sin() * 0.1, f.cos() * 0.02, f * 0.3, 0.01 * f.sin()],
        uplink: (!k.is_multiple_of(3)).then(|| Uplink {
            step: k,
            command: Command::Input(vec![5.0 * (1.0 - (-f).exp())]),
        }),
        u: vec![f.cos() * 3.0],
        s: vec![],
        big_theta: None,
        plant_ok: true,
    }
}

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .map_or(200_000, |s| s.parse().expect("N"));
    let dir = std::env::temp_dir();
    for compress in [true, false] {
        let path = dir.join(format!("safeloop-throughput-{}.mcap", std::process::id()));
        let options = LogOptions {
            compress,
            ..LogOptions::default()
        };
        let mut log = RunLog::create_with(&path, &RunMeta::new("bench"), options).unwrap();
        let records: Vec<ActuatorTick> = (0..n).map(tick).collect();
        let mut each: Vec<Duration> = Vec::with_capacity(n as usize);
        let start = Instant::now();
        for (k, r) in records.iter().enumerate() {
            let t0 = Instant::now();
            // 5 ms steps of log time: the 0.5 s flush interval applies as in a daemon.
            log.write("/actuator/tick", k as u64 * 5_000_000, r)
                .unwrap();
            each.push(t0.elapsed());
        }
        log.finish().unwrap();
        let took = start.elapsed();
        // Every 100th write (0.5 s of log time) flushes: the chunk is compressed and written.
        let mut flushes: Vec<Duration> = each.iter().skip(100).step_by(100).copied().collect();
        flushes.sort();
        let bytes = std::fs::metadata(&path).unwrap().len();
        each.sort();
        let q = |p: f64| each[((p * each.len() as f64) as usize).min(each.len() - 1)];
        let t1 = Instant::now();
        let c = read_log(&path).unwrap();
        let read = t1.elapsed();
        assert_eq!(c.messages.len() as u64, n);
        println!(
            "{}: {:.0} records/s, {:.1} bytes/record, write p50 {:?} p99 {:?} p99.99 {:?} max {:?}; flushing write p50 {:?} max {:?}; read {:.0} records/s",
            if compress { "zstd " } else { "plain" },
            n as f64 / took.as_secs_f64(),
            bytes as f64 / n as f64,
            q(0.5),
            q(0.99),
            q(0.9999),
            each[each.len() - 1],
            flushes[flushes.len() / 2],
            flushes[flushes.len() - 1],
            n as f64 / read.as_secs_f64(),
        );
        std::fs::remove_file(&path).unwrap();
    }
}
