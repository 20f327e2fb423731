//! The ticker keeps absolute deadlines, never skips a step, and its histogram agrees with exact
//! quantiles.

use std::time::{Duration, Instant};

use daemon::ticker::{LatenessStats, Ticker, bare_sleep_baseline};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const MS: Duration = Duration::from_millis(1);

#[test]
fn steps_are_consecutive_and_deadlines_exact() {
    let _serial = crate::harness::serial();
    let start = Instant::now();
    let mut ticker = Ticker::starting_at(MS, start, 1);
    for k in 1..=20u32 {
        let tick = ticker.next();
        assert_eq!(tick.step, u64::from(k));
        assert_eq!(tick.deadline, start + MS * k, "step {k}: deadline drifted");
        assert!(
            tick.woke >= tick.deadline,
            "step {k} returned before its deadline"
        );
        assert_eq!(tick.lateness, tick.woke - tick.deadline);
    }
    assert_eq!(ticker.next_step(), 21);
    assert_eq!(ticker.deadline_of(1000), start + MS * 1000);
    // Step 0 of `new` is due at `start` itself.
    assert_eq!(Ticker::new(MS, start).next().deadline, start);
}

#[test]
fn a_stall_is_caught_up_in_order_and_counted_missed() {
    let _serial = crate::harness::serial();
    let start = Instant::now();
    let mut ticker = Ticker::starting_at(MS, start, 1);
    let mut stats = LatenessStats::for_period(MS);
    let mut ticks = Vec::new();
    for _ in 0..5 {
        let t = ticker.next();
        stats.record(t.lateness);
        ticks.push(t);
    }
    let stall_start = Instant::now();
    std::thread::sleep(30 * MS);
    let stall_end = stall_start + 30 * MS;
    for _ in 0..60 {
        let t = ticker.next();
        stats.record(t.lateness);
        ticks.push(t);
    }
    for (i, t) in ticks.iter().enumerate() {
        assert_eq!(t.step, 1 + i as u64, "a step was skipped or repeated");
        assert_eq!(t.deadline, start + MS * (1 + i as u32));
    }
    for w in ticks.windows(2) {
        assert!(w[1].woke >= w[0].woke, "wake-ups out of order");
    }
    // Every step due more than half a period before the stall ended woke after the stall
    // (sleep never returns early), so it is missed; there are at least 29 of them because step
    // 5 was due before the stall began.
    let overdue = ticks[5..]
        .iter()
        .filter(|t| t.deadline + MS / 2 < stall_end)
        .count();
    assert!(overdue >= 29, "only {overdue} steps fell in the stall");
    for t in ticks[5..].iter().take(overdue) {
        assert!(
            t.woke >= stall_end,
            "step {} returned during the stall",
            t.step
        );
    }
    assert!(
        stats.missed() >= overdue as u64,
        "{} missed, {overdue} overdue",
        stats.missed()
    );
    assert_eq!(stats.count(), 65);
}

#[test]
fn overdue_steps_return_without_sleeping() {
    let _serial = crate::harness::serial();
    // Every deadline is at least a second in the past: a ticker that slept a period per step
    // would need at least 1000 ms; one that catches up needs microseconds.
    let start = Instant::now()
        .checked_sub(Duration::from_secs(2))
        .expect("monotonic clock younger than 2 s");
    let mut ticker = Ticker::new(MS, start);
    let mut stats = LatenessStats::for_period(MS);
    let began = Instant::now();
    for _ in 0..1000 {
        stats.record(ticker.next().lateness);
    }
    let took = began.elapsed();
    assert!(
        took < Duration::from_millis(500),
        "1000 overdue steps took {took:?}: the ticker slept"
    );
    assert_eq!(stats.missed(), 1000);
    assert!(stats.max() >= Duration::from_secs(2));
}

/// Nearest-rank quantile of sorted microsecond values.
fn exact_quantile(sorted: &[f64], q: f64) -> f64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).max(1);
    sorted[rank - 1]
}

fn random_latenesses(seed: u64, n: usize) -> Vec<Duration> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let r: f64 = rng.random();
            let ns: u64 = if r < 0.7 {
                rng.random_range(0..1_000_000)
            } else if r < 0.95 {
                rng.random_range(0..10_000_000)
            } else {
                // Log-uniform stalls from 10 ms to 60 s.
                (1e7 * (6000f64).powf(rng.random::<f64>())) as u64
            };
            Duration::from_nanos(ns)
        })
        .collect()
}

#[test]
fn histogram_quantiles_match_exact_quantiles() {
    let _serial = crate::harness::serial();
    for seed in 0..4 {
        let samples = random_latenesses(seed, 50_000);
        let threshold = Duration::from_micros(2500);
        let mut stats = LatenessStats::new(threshold);
        for &s in &samples {
            stats.record(s);
        }
        let mut us: Vec<f64> = samples.iter().map(|d| d.as_nanos() as f64 / 1e3).collect();
        us.sort_by(f64::total_cmp);
        for q in [
            0.0, 0.001, 0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.97, 0.99, 0.995, 0.999, 1.0,
        ] {
            let exact = exact_quantile(&us, q);
            let got = stats.quantile_us(q);
            // Half a 1 us bucket below 10 ms, half a 1 % bucket above.
            let tol = if exact < 10_000.0 { 0.5 } else { exact * 0.005 } + 1e-9;
            assert!(
                (got - exact).abs() <= tol,
                "seed {seed} q {q}: histogram {got} us, exact {exact} us"
            );
        }
        let s = stats.summary();
        assert_eq!(s.count, samples.len() as u64);
        let missed = samples.iter().filter(|&&d| d > threshold).count() as u64;
        assert_eq!(s.missed, missed);
        assert!((s.missed_fraction - missed as f64 / samples.len() as f64).abs() < 1e-12);
        assert_eq!(s.max_us, us[us.len() - 1]);
        let mean = us.iter().sum::<f64>() / us.len() as f64;
        assert!(
            (s.mean_us - mean).abs() <= 1e-6 * mean,
            "{} vs {mean}",
            s.mean_us
        );
        assert_eq!(s.p50_us, stats.quantile_us(0.5));
        assert_eq!(s.p90_us, stats.quantile_us(0.9));
        assert_eq!(s.p99_us, stats.quantile_us(0.99));
        assert_eq!(s.threshold_us, 2500.0);
    }
}

#[test]
fn merge_equals_recording_everything_in_one() {
    let _serial = crate::harness::serial();
    let samples = random_latenesses(7, 20_000);
    let (a, b) = samples.split_at(7_000);
    let mut all = LatenessStats::for_period(MS);
    let mut left = LatenessStats::for_period(MS);
    let mut right = LatenessStats::for_period(MS);
    for &s in &samples {
        all.record(s);
    }
    for &s in a {
        left.record(s);
    }
    for &s in b {
        right.record(s);
    }
    left.merge(&right);
    assert_eq!(left, all);
    assert_eq!(left.summary(), all.summary());
}

#[test]
fn empty_stats_summarize_to_numbers() {
    let _serial = crate::harness::serial();
    let s = LatenessStats::for_period(MS).summary();
    assert_eq!(s.count, 0);
    for v in [
        s.missed_fraction,
        s.mean_us,
        s.p50_us,
        s.p90_us,
        s.p99_us,
        s.max_us,
    ] {
        assert_eq!(v, 0.0);
    }
    assert_eq!(s.threshold_us, 500.0);
    // NaN would be written as JSON null and break the Timing schema.
    let json = serde_json::to_value(&s).unwrap();
    assert!(json.as_object().unwrap().values().all(|v| v.is_number()));
}

#[test]
fn bare_sleep_baseline_runs_the_requested_ticks() {
    let _serial = crate::harness::serial();
    let s = bare_sleep_baseline(MS, 40 * MS);
    assert_eq!(s.count, 40);
    assert!(s.p50_us <= s.p90_us && s.p90_us <= s.p99_us && s.p99_us <= s.max_us);
    assert!(s.p50_us > 0.0, "waking is never free: {s:?}");
}
