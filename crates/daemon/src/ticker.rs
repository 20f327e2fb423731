//! The clock of the actuator daemon: sleeping to absolute deadlines, and how late it woke.
//!
//! Deadlines are absolute (`start + step * period`), never "period after the last wake-up":
//! relative sleeps accumulate every wake-up delay into drift, and the plant side is the clock
//! master of the whole loop. The ticker sleeps with [`std::thread::sleep`] rather than spinning
//! because the two cores of the target boards are shared with the plant process and the
//! controller. Steps are never skipped: after a stall every overdue step is returned at once, in
//! order, because the plant simulator is lock-stepped on the inputs and each step must be
//! processed (a late step is counted as missed, not dropped).
//!
//! [`LatenessStats`] keeps constant memory for hour-long runs (a fixed histogram plus the exact
//! maximum), and [`bare_sleep_baseline`] measures the same loop with no work: the yardstick a
//! daemon's lateness is judged against on the machine it runs on.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// One step of the ticker: which step is due, when it was due and when the thread woke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The step index; consecutive across calls, never skipped.
    pub step: u64,
    /// The absolute deadline `start + step * period`.
    pub deadline: Instant,
    /// When [`Ticker::next`] returned control (at or after `deadline`).
    pub woke: Instant,
    /// `woke - deadline`.
    pub lateness: Duration,
}

/// Sleeps to the absolute deadline of each successive step.
#[derive(Debug, Clone)]
pub struct Ticker {
    period: Duration,
    start: Instant,
    next_step: u64,
}

impl Ticker {
    /// A ticker whose first step is step 0, due at `start`.
    ///
    /// # Panics
    /// If `period` is zero (the loop would never sleep).
    pub fn new(period: Duration, start: Instant) -> Self {
        Self::starting_at(period, start, 0)
    }

    /// A ticker whose first step is `first_step`, due at `start + first_step * period`; the
    /// daemons start at 1 because step 0 is the initial condition both sides already know.
    ///
    /// # Panics
    /// If `period` is zero (the loop would never sleep).
    pub fn starting_at(period: Duration, start: Instant, first_step: u64) -> Self {
        assert!(!period.is_zero(), "ticker period must be positive");
        Self {
            period,
            start,
            next_step: first_step,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The instant of step 0.
    pub fn start(&self) -> Instant {
        self.start
    }

    /// The step the next call to [`Ticker::next`] returns.
    pub fn next_step(&self) -> u64 {
        self.next_step
    }

    /// The absolute deadline of `step`.
    pub fn deadline_of(&self, step: u64) -> Instant {
        self.start + offset(self.period, step)
    }

    /// Sleeps until the deadline of the next step (not at all if it is already past) and
    /// returns it.
    // Not an Iterator: a tick is not an item of a collection, and `next` blocks.
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> Tick {
        let step = self.next_step;
        let deadline = self.deadline_of(step);
        let mut now = Instant::now();
        // A loop because nothing guarantees a sleep ends at or after its deadline on every
        // platform (and a sleep interrupted by a signal may end early on some).
        while now < deadline {
            std::thread::sleep(deadline - now);
            now = Instant::now();
        }
        self.next_step += 1;
        Tick {
            step,
            deadline,
            woke: now,
            lateness: now - deadline,
        }
    }
}

/// `period * step` without the u32 limit of `Duration * u32` (u64 steps at 1 ms last 584
/// million years; the u128 product cannot overflow for any u64 step).
fn offset(period: Duration, step: u64) -> Duration {
    let ns = period.as_nanos() * u128::from(step);
    let secs = u64::try_from(ns / 1_000_000_000).expect("deadline beyond u64 seconds");
    Duration::new(secs, (ns % 1_000_000_000) as u32)
}

/// `d` in microseconds, rounded once (from integer nanoseconds).
fn micros(d: Duration) -> f64 {
    d.as_nanos() as f64 / 1e3
}

/// Summary of the lateness of a run of ticks, as logged (all times in microseconds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatenessSummary {
    /// Ticks recorded.
    pub count: u64,
    /// Ticks later than `threshold_us`.
    pub missed: u64,
    /// `missed / count` (0 when nothing was recorded, so the JSON stays a number).
    pub missed_fraction: f64,
    /// The lateness above which a tick counts as missed.
    pub threshold_us: f64,
    /// Mean lateness.
    pub mean_us: f64,
    /// Median lateness (histogram: within 0.5 us below 10 ms, within 0.5 % above).
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Exact maximum.
    pub max_us: f64,
}

/// 1 us buckets below this many microseconds: the period range that matters (1 to 10 ms).
const LINEAR_US: u64 = 10_000;
/// Buckets per decade above [`LINEAR_US`]: 1 % resolution in the stall range.
const PER_DECADE: u64 = 900;
/// Decades above [`LINEAR_US`] before the overflow bucket: 10 ms to 100 s.
const DECADES: u64 = 4;
/// Total buckets, the last being the overflow bucket (>= 100 s, where the exact max answers).
const BUCKETS: usize = (LINEAR_US + PER_DECADE * DECADES + 1) as usize;

/// The bucket of a lateness of `us` microseconds.
fn bucket_of(us: u64) -> usize {
    if us < LINEAR_US {
        return us as usize;
    }
    let (mut lo, mut width, mut index) = (LINEAR_US, LINEAR_US / 100, LINEAR_US);
    for _ in 0..DECADES {
        let hi = lo * 10;
        if us < hi {
            return (index + (us - lo) / width) as usize;
        }
        lo = hi;
        width *= 10;
        index += PER_DECADE;
    }
    BUCKETS - 1
}

/// The range `[lo, hi)` in microseconds of bucket `b` (the overflow bucket ends at infinity).
fn bucket_range(b: usize) -> (f64, f64) {
    let b = b as u64;
    if b < LINEAR_US {
        return (b as f64, (b + 1) as f64);
    }
    let (mut lo, mut width, mut index) = (LINEAR_US, LINEAR_US / 100, LINEAR_US);
    for _ in 0..DECADES {
        if b < index + PER_DECADE {
            let start = lo + (b - index) * width;
            return (start as f64, (start + width) as f64);
        }
        lo *= 10;
        width *= 10;
        index += PER_DECADE;
    }
    (lo as f64, f64::INFINITY)
}

/// Lateness of each tick in a fixed histogram: constant memory however long the run.
#[derive(Debug, Clone, PartialEq)]
pub struct LatenessStats {
    threshold: Duration,
    count: u64,
    missed: u64,
    sum_ns: u128,
    max: Duration,
    buckets: Box<[u64]>,
}

impl LatenessStats {
    /// Empty statistics that count a tick later than `threshold` as missed.
    pub fn new(threshold: Duration) -> Self {
        Self {
            threshold,
            count: 0,
            missed: 0,
            sum_ns: 0,
            max: Duration::ZERO,
            buckets: vec![0; BUCKETS].into_boxed_slice(),
        }
    }

    /// Empty statistics with the default threshold, half a period: a tick that late has
    /// eaten the half of the step the actuator needs to receive and apply.
    pub fn for_period(period: Duration) -> Self {
        Self::new(period / 2)
    }

    /// The missed-deadline threshold.
    pub fn threshold(&self) -> Duration {
        self.threshold
    }

    /// Records one tick's lateness.
    pub fn record(&mut self, lateness: Duration) {
        self.count += 1;
        if lateness > self.threshold {
            self.missed += 1;
        }
        self.sum_ns += lateness.as_nanos();
        self.max = self.max.max(lateness);
        let us = u64::try_from(lateness.as_micros()).unwrap_or(u64::MAX);
        self.buckets[bucket_of(us)] += 1;
    }

    /// Ticks recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Ticks later than the threshold.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The exact maximum lateness.
    pub fn max(&self) -> Duration {
        self.max
    }

    /// The `q`-quantile (nearest rank: the smallest recorded value with at least `q * count`
    /// values at or below it) in microseconds, as the midpoint of its histogram bucket capped
    /// at the exact maximum; 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let max_us = micros(self.max);
        let mut seen = 0;
        for (b, &n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= rank {
                let (lo, hi) = bucket_range(b);
                let mid = if hi.is_finite() {
                    (lo + hi) / 2.0
                } else {
                    max_us
                };
                return mid.min(max_us);
            }
        }
        max_us
    }

    /// Adds `other`'s ticks. Each side's `missed` was counted against its own threshold; the
    /// merged statistics keep `self`'s.
    pub fn merge(&mut self, other: &LatenessStats) {
        self.count += other.count;
        self.missed += other.missed;
        self.sum_ns += other.sum_ns;
        self.max = self.max.max(other.max);
        for (a, b) in self.buckets.iter_mut().zip(other.buckets.iter()) {
            *a += b;
        }
    }

    /// The summary that goes into the run log.
    pub fn summary(&self) -> LatenessSummary {
        let (missed_fraction, mean_us) = if self.count == 0 {
            (0.0, 0.0)
        } else {
            let n = self.count as f64;
            (self.missed as f64 / n, self.sum_ns as f64 / 1e3 / n)
        };
        LatenessSummary {
            count: self.count,
            missed: self.missed,
            missed_fraction,
            threshold_us: micros(self.threshold),
            mean_us,
            p50_us: self.quantile_us(0.50),
            p90_us: self.quantile_us(0.90),
            p99_us: self.quantile_us(0.99),
            max_us: micros(self.max),
        }
    }
}

/// Runs a [`Ticker`] with no work for `duration` (at least one tick) and summarizes its
/// lateness: what sleeping alone costs on this machine under its current load.
pub fn bare_sleep_baseline(period: Duration, duration: Duration) -> LatenessSummary {
    let steps = (duration.as_nanos() / period.as_nanos().max(1)).max(1) as u64;
    // Step 0 would be due at the instant of construction: measuring it measures nothing.
    let mut ticker = Ticker::starting_at(period, Instant::now(), 1);
    let mut stats = LatenessStats::for_period(period);
    for _ in 0..steps {
        stats.record(ticker.next().lateness);
    }
    stats.summary()
}

/// [`bare_sleep_baseline`] on a thread scheduled like the daemons' step threads (real-time
/// where [`crate::realtime`] is allowed, else the ordinary priority), so that a daemon is
/// judged against sleeping at its own priority, not against the priority itself. Returns the
/// summary and whether the baseline ran real-time.
pub fn bare_sleep_baseline_like_the_daemons(
    period: Duration,
    duration: Duration,
) -> (LatenessSummary, bool) {
    let run = move || {
        let realtime = crate::realtime::wanted()
            && crate::realtime::promote(crate::realtime::Role::Step).is_ok();
        (bare_sleep_baseline(period, duration), realtime)
    };
    match std::thread::Builder::new()
        .name("bare-sleep".into())
        .spawn(run)
        .map(|h| h.join())
    {
        Ok(Ok(r)) => r,
        // No thread to spare (or it panicked, which the baseline cannot): measure here, at this
        // thread's priority.
        _ => (
            bare_sleep_baseline(period, duration),
            crate::realtime::is_realtime(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_tile_the_line() {
        // Every microsecond value lands in the bucket whose range contains it, and bucket
        // ranges are contiguous: the quantile error bound rests on both.
        let mut prev_hi = 0.0;
        for b in 0..BUCKETS {
            let (lo, hi) = bucket_range(b);
            assert_eq!(
                lo,
                prev_hi,
                "bucket {b} does not start where {} ended",
                b - 1
            );
            assert!(hi > lo);
            prev_hi = hi;
        }
        assert!(prev_hi.is_infinite());
        for us in (0..200_000_000u64)
            .step_by(997)
            .chain([9_999, 10_000, 99_999, 100_000])
        {
            let (lo, hi) = bucket_range(bucket_of(us));
            assert!(
                lo <= us as f64 && (us as f64) < hi,
                "{us} not in [{lo}, {hi})"
            );
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn offset_is_exact_beyond_u32_steps() {
        let p = Duration::from_micros(1500);
        assert_eq!(offset(p, 3), Duration::from_micros(4500));
        let big = u64::from(u32::MAX) + 10;
        assert_eq!(offset(p, big).as_nanos(), 1_500_000u128 * u128::from(big));
    }
}
