//! What a run and a batch of runs amount to: violations from the true state, peaks, settling,
//! blackouts. Per-run statistics are accumulated while stepping so a batch keeps no trajectories.

use std::collections::BTreeMap;
use std::fmt;

use serde::Serialize;

pub use crate::settling::SettlingAgainst;

use plant::violation::ViolationRule;

use crate::record::StepRecord;

/// Fixed facts about a loop that reports need: names, limits, what was simulated.
#[derive(Debug, Clone, Serialize)]
pub struct LoopInfo {
    /// Plant name as given (`segway`).
    pub plant: String,
    /// Controller name as given (`none`).
    pub controller: String,
    /// Uplink channel spec.
    pub uplink: String,
    /// Downlink channel spec.
    pub downlink: String,
    /// Reference spec.
    pub reference: String,
    /// Disturbance mode.
    pub disturbance: String,
    /// Sampling period T in seconds.
    pub period_s: f64,
    /// Steps after the initial condition (t = 1..=steps).
    pub steps: u64,
    /// Names of the constrained outputs y.
    pub output_names: Vec<String>,
    /// Per constrained output, the interval implied by axis-aligned rows of H y <= h.
    pub output_limits: Vec<(Option<f64>, Option<f64>)>,
    /// A readable form of each row of H y <= h.
    pub constraints: Vec<String>,
    /// Number of tracked outputs C_out x.
    pub tracked_dim: usize,
    /// The tracked-output value settling is measured against.
    pub settling_target: Vec<f64>,
    /// What that value is: [`SettlingAgainst`].
    pub settling_against: SettlingAgainst,
}

/// Labeled order statistics of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// Median (nearest rank).
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest value.
    pub max: f64,
}

impl Quantiles {
    /// The nearest-rank quantiles of `values` (`None` when empty or any value is NaN).
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() || values.iter().any(|v| v.is_nan()) {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Quantiles {
            p50: rank(0.5),
            p99: rank(0.99),
            max: v[v.len() - 1],
        })
    }
}

/// Statistics of one run, all from the plant's true state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunStats {
    /// The run's seed.
    pub seed: u64,
    /// Steps with at least one violated constraint row (t = 0..=steps).
    pub violations: u64,
    /// Largest excess H y - h over all rows and steps (0 when none).
    pub max_violation: f64,
    /// Per constraint row: steps on which that row was violated.
    pub row_violations: Vec<u64>,
    /// Per constraint row: largest excess.
    pub row_max_excess: Vec<f64>,
    /// Per constrained output: max |y_i|.
    pub max_abs: Vec<f64>,
    /// Time from the last reference change until C_out x enters the 2% band for good.
    pub settling_time_s: Option<f64>,
    /// Longest uplink blackout in steps.
    pub longest_blackout_up: u64,
    /// Longest downlink blackout in steps.
    pub longest_blackout_down: u64,
    /// Uplink packets that arrived (t = 1..=steps).
    pub arrivals_up: u64,
    /// Downlink packets that arrived (t = 1..=steps).
    pub arrivals_down: u64,
    /// Whether the plant fell.
    pub fallen: bool,
    /// Uplink packets the actuator refused (wrong step, dimension, non-finite).
    pub rejected: u64,
    /// Commands the actuator's admissibility monitor refused (0 for a correct controller).
    pub inadmissible: u64,
}

pub use plant::violation::VIOLATION_TOLERANCE;

/// Builds [`RunStats`] one step at a time.
#[derive(Debug, Clone)]
pub(crate) struct StatsAccumulator {
    stats: RunStats,
    rule: ViolationRule,
    r_final: Vec<f64>,
    band: Option<Vec<f64>>,
    settle_from: u64,
    last_out_of_band: Option<u64>,
    last_step: u64,
    period: f64,
    first_tracked: Option<Vec<f64>>,
}

/// The 2% band around `r_final` of the step the tracked output has to make from `tracked`.
fn band_for(r_final: &[f64], tracked: &[f64]) -> Vec<f64> {
    r_final
        .iter()
        .zip(tracked)
        .map(|(r, y)| {
            let size = (r - y).abs();
            let size = if size > 0.0 { size } else { r.abs().max(1.0) };
            0.02 * size
        })
        .collect()
}

impl StatsAccumulator {
    pub(crate) fn new(
        seed: u64,
        h_rhs: &[f64],
        p: usize,
        r_final: Vec<f64>,
        settle_from: u64,
        period: f64,
    ) -> Self {
        let q = h_rhs.len();
        StatsAccumulator {
            stats: RunStats {
                seed,
                violations: 0,
                max_violation: 0.0,
                row_violations: vec![0; q],
                row_max_excess: vec![0.0; q],
                max_abs: vec![0.0; p],
                settling_time_s: None,
                longest_blackout_up: 0,
                longest_blackout_down: 0,
                arrivals_up: 0,
                arrivals_down: 0,
                fallen: false,
                rejected: 0,
                inadmissible: 0,
            },
            rule: ViolationRule::from_rhs(h_rhs),
            r_final,
            band: None,
            settle_from,
            last_out_of_band: None,
            last_step: 0,
            period,
            first_tracked: None,
        }
    }

    /// Measures settling against `target` instead of the reference's final value (call before
    /// step 1: the band is taken again from step 0).
    pub(crate) fn retarget(&mut self, target: Vec<f64>) {
        self.r_final = target;
        if let Some(first) = &self.first_tracked {
            let band = band_for(&self.r_final, first);
            let inside = first
                .iter()
                .zip(&self.r_final)
                .zip(&band)
                .all(|((y, r), b)| (y - r).abs() <= *b);
            self.last_out_of_band = (!inside || self.settle_from > 0).then_some(0);
            self.band = Some(band);
        }
    }

    /// Records one step; `excess` is max(0, H y - h) of that step. Returns whether it violated.
    pub(crate) fn observe(&mut self, rec: &StepRecord, excess: &[f64]) -> bool {
        let s = &mut self.stats;
        let mut violated = false;
        for (i, e) in excess.iter().enumerate() {
            if self.rule.row_violated(i, *e) {
                s.row_violations[i] += 1;
                violated = true;
            }
            s.row_max_excess[i] = s.row_max_excess[i].max(*e);
            s.max_violation = s.max_violation.max(*e);
        }
        if violated {
            s.violations += 1;
        }
        for (m, y) in s.max_abs.iter_mut().zip(&rec.y) {
            *m = m.max(y.abs());
        }
        if rec.t > 0 {
            s.arrivals_up += u64::from(rec.theta);
            s.arrivals_down += u64::from(rec.gamma);
        }
        s.longest_blackout_up = s.longest_blackout_up.max(rec.blackout_up);
        s.longest_blackout_down = s.longest_blackout_down.max(rec.blackout_down);
        s.fallen |= rec.fallen;

        // The band is 2% of the step the tracked output has to make, taken from the first step.
        if self.first_tracked.is_none() {
            self.first_tracked = Some(rec.tracked.clone());
        }
        let band = self
            .band
            .get_or_insert_with(|| band_for(&self.r_final, &rec.tracked));
        let inside = rec
            .tracked
            .iter()
            .zip(&self.r_final)
            .zip(band.iter())
            .all(|((y, r), b)| (y - r).abs() <= *b);
        if !inside || rec.t < self.settle_from {
            self.last_out_of_band = Some(rec.t);
        }
        self.last_step = rec.t;
        violated
    }

    pub(crate) fn finish(mut self, rejected: u64) -> RunStats {
        self.stats.rejected = rejected;
        self.stats.settling_time_s = match self.last_out_of_band {
            Some(k) if k == self.last_step => None,
            Some(k) => Some(((k + 1).saturating_sub(self.settle_from)) as f64 * self.period),
            None => Some(0.0),
        };
        if self.stats.fallen {
            self.stats.settling_time_s = None;
        }
        self.stats
    }
}

/// Peak of one constrained output over all runs, with its limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutputSummary {
    /// Output name.
    pub name: String,
    /// max |y| over all steps and runs.
    pub max_abs: f64,
    /// Lower limit from H y <= h, when the polytope bounds this output alone.
    pub lower: Option<f64>,
    /// Upper limit from H y <= h, when the polytope bounds this output alone.
    pub upper: Option<f64>,
}

/// Violations of one row of H y <= h over all runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstraintSummary {
    /// Row index in H.
    pub row: usize,
    /// The row in words (`tilt <= 0.1`).
    pub constraint: String,
    /// Steps on which this row was violated, summed over runs.
    pub violations: u64,
    /// Largest excess of this row.
    pub max_excess: f64,
}

/// A pair of per-link values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PerLink<T> {
    /// Controller -> plant.
    pub uplink: T,
    /// Plant -> controller.
    pub downlink: T,
}

/// The summary of a batch of runs; `--json` prints exactly this.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Plant name.
    pub plant: String,
    /// Controller name.
    pub controller: String,
    /// Uplink channel spec.
    pub uplink: String,
    /// Downlink channel spec.
    pub downlink: String,
    /// Reference spec.
    pub reference: String,
    /// Disturbance mode.
    pub disturbance: String,
    /// Sampling period in seconds.
    pub period_s: f64,
    /// Simulated time per run in seconds.
    pub duration_s: f64,
    /// Seed of the first run; run k uses seed + k.
    pub seed: u64,
    /// Number of runs.
    pub runs: usize,
    /// Steps per run after the initial condition.
    pub steps: u64,
    /// Steps with any violation, summed over runs (steps 0..=steps of each run).
    pub violations: u64,
    /// Runs with at least one violation.
    pub runs_violated: usize,
    /// Largest excess over all constraints and runs.
    pub max_violation: f64,
    /// max |y| per constrained output, by name.
    pub max_abs: BTreeMap<String, f64>,
    /// Peaks and limits per constrained output, in model order.
    pub outputs: Vec<OutputSummary>,
    /// Per row of H y <= h.
    pub constraints: Vec<ConstraintSummary>,
    /// Mean settling time over the runs that settled; null when none did.
    pub settling_time_s: Option<f64>,
    /// What settling is measured against.
    pub settling_against: SettlingAgainst,
    /// The tracked-output value settling is measured against.
    pub settling_target: Vec<f64>,
    /// Runs whose tracked output settled into the 2% band.
    pub settled_runs: usize,
    /// Longest blackout per link over all runs, in steps.
    pub longest_blackout: PerLink<u64>,
    /// Empirical arrival rate per link over all runs.
    pub arrival_rate: PerLink<f64>,
    /// Runs in which the plant fell.
    pub fallen: usize,
    /// Uplink packets refused by the actuator, summed over runs.
    pub rejected_packets: u64,
}

impl Summary {
    /// Aggregates per-run statistics (in seed order) of loops described by `info`.
    pub fn new(info: &LoopInfo, seed: u64, runs: &[RunStats]) -> Self {
        let p = info.output_names.len();
        let q = info.constraints.len();
        let mut max_abs = vec![0.0f64; p];
        let mut row_v = vec![0u64; q];
        let mut row_e = vec![0.0f64; q];
        let mut settled = Vec::new();
        let (mut bo_up, mut bo_down, mut arr_up, mut arr_down) = (0, 0, 0u64, 0u64);
        for r in runs {
            for (m, v) in max_abs.iter_mut().zip(&r.max_abs) {
                *m = m.max(*v);
            }
            for i in 0..q {
                row_v[i] += r.row_violations[i];
                row_e[i] = row_e[i].max(r.row_max_excess[i]);
            }
            settled.extend(r.settling_time_s);
            bo_up = bo_up.max(r.longest_blackout_up);
            bo_down = bo_down.max(r.longest_blackout_down);
            arr_up += r.arrivals_up;
            arr_down += r.arrivals_down;
        }
        let total = (runs.len() as u64 * info.steps).max(1) as f64;
        Summary {
            plant: info.plant.clone(),
            controller: info.controller.clone(),
            uplink: info.uplink.clone(),
            downlink: info.downlink.clone(),
            reference: info.reference.clone(),
            disturbance: info.disturbance.clone(),
            period_s: info.period_s,
            duration_s: info.steps as f64 * info.period_s,
            seed,
            runs: runs.len(),
            steps: info.steps,
            violations: runs.iter().map(|r| r.violations).sum(),
            runs_violated: runs.iter().filter(|r| r.violations > 0).count(),
            max_violation: runs.iter().map(|r| r.max_violation).fold(0.0, f64::max),
            max_abs: info
                .output_names
                .iter()
                .cloned()
                .zip(max_abs.iter().copied())
                .collect(),
            outputs: (0..p)
                .map(|i| OutputSummary {
                    name: info.output_names[i].clone(),
                    max_abs: max_abs[i],
                    lower: info.output_limits[i].0,
                    upper: info.output_limits[i].1,
                })
                .collect(),
            constraints: (0..q)
                .map(|i| ConstraintSummary {
                    row: i,
                    constraint: info.constraints[i].clone(),
                    violations: row_v[i],
                    max_excess: row_e[i],
                })
                .collect(),
            settling_time_s: (!settled.is_empty())
                .then(|| settled.iter().sum::<f64>() / settled.len() as f64),
            settling_against: info.settling_against,
            settling_target: info.settling_target.clone(),
            settled_runs: settled.len(),
            longest_blackout: PerLink {
                uplink: bo_up,
                downlink: bo_down,
            },
            arrival_rate: PerLink {
                uplink: arr_up as f64 / total,
                downlink: arr_down as f64 / total,
            },
            fallen: runs.iter().filter(|r| r.fallen).count(),
            rejected_packets: runs.iter().map(|r| r.rejected).sum(),
        }
    }
}

/// Formats a limit pair as `[-0.1, 0.1]`, with `-inf` / `inf` for a missing side.
pub fn format_limits(lower: Option<f64>, upper: Option<f64>) -> String {
    let lo = lower.map_or("-inf".to_string(), |v| format!("{v}"));
    let hi = upper.map_or("inf".to_string(), |v| format!("{v}"));
    format!("[{lo}, {hi}]")
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let bo = |steps: u64| format!("{steps} steps ({:.3} s)", steps as f64 * self.period_s);
        writeln!(
            f,
            "plant {}  controller {}  reference {}  disturbance {}",
            self.plant, self.controller, self.reference, self.disturbance
        )?;
        writeln!(
            f,
            "uplink {}  downlink {}  period {} s  duration {} s  seed {}  runs {}",
            self.uplink, self.downlink, self.period_s, self.duration_s, self.seed, self.runs
        )?;
        let mut rows: Vec<(String, String)> = vec![
            (
                "violations".into(),
                format!(
                    "{} steps, in {} of {} runs of {} steps (and the initial state)",
                    self.violations, self.runs_violated, self.runs, self.steps
                ),
            ),
            ("max violation".into(), format!("{:.6}", self.max_violation)),
        ];
        for c in &self.constraints {
            rows.push((
                format!("  {}", c.constraint),
                format!("{} steps, max excess {:.6}", c.violations, c.max_excess),
            ));
        }
        for o in &self.outputs {
            rows.push((
                format!("max |{}|", o.name),
                format!(
                    "{:.6}, limits {}",
                    o.max_abs,
                    format_limits(o.lower, o.upper)
                ),
            ));
        }
        rows.push((
            "settling time".into(),
            match self.settling_time_s {
                Some(t) => format!(
                    "{t:.3} s (mean over {} of {} runs), against {} {:?}",
                    self.settled_runs, self.runs, self.settling_against, self.settling_target
                ),
                None => format!(
                    "never (no run settled), against {} {:?}",
                    self.settling_against, self.settling_target
                ),
            },
        ));
        rows.push((
            "longest blackout".into(),
            format!(
                "uplink {}, downlink {}",
                bo(self.longest_blackout.uplink),
                bo(self.longest_blackout.downlink)
            ),
        ));
        rows.push((
            "arrival rate".into(),
            format!(
                "uplink {:.3}, downlink {:.3}",
                self.arrival_rate.uplink, self.arrival_rate.downlink
            ),
        ));
        rows.push(("fallen".into(), format!("{} runs", self.fallen)));
        rows.push(("rejected packets".into(), self.rejected_packets.to_string()));
        let width = rows
            .iter()
            .map(|(k, _)| k.chars().count())
            .max()
            .unwrap_or(0);
        for (k, v) in rows {
            write!(f, "\n{k:<width$}  {v}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::Sent;

    fn rec(t: u64, tracked: f64, y: f64) -> StepRecord {
        StepRecord {
            t,
            time: t as f64 * 0.1,
            r: vec![1.0],
            x: vec![],
            x_meas: vec![],
            u: vec![],
            y: vec![y],
            tracked: vec![tracked],
            sent: Sent::Nothing,
            theta: t.is_multiple_of(2),
            gamma: true,
            blackout_up: t % 2,
            blackout_down: 0,
            consistent: true,
            s: vec![],
            violation: false,
            fallen: false,
        }
    }

    fn run(track: &[f64], settle_from: u64) -> RunStats {
        let mut acc = StatsAccumulator::new(0, &[1.0], 1, vec![1.0], settle_from, 0.1);
        for (t, y) in track.iter().enumerate() {
            acc.observe(&rec(t as u64, *y, 0.0), &[0.0]);
        }
        acc.finish(0)
    }

    #[test]
    fn settling_is_the_entry_into_the_band_for_good() {
        // Band: 2% of the step from 0 to 1.
        let s = run(&[0.0, 0.5, 0.99, 1.05, 0.985, 1.0, 1.01], 0);
        assert!((s.settling_time_s.unwrap() - 0.4).abs() < 1e-12);
        assert_eq!(run(&[0.0, 1.0, 1.0, 0.9], 0).settling_time_s, None);
        // Inside the band before the reference steps does not count; time runs from the step.
        let s = run(&[0.0, 1.0, 1.0, 1.0, 1.0], 2);
        assert!((s.settling_time_s.unwrap() - 0.0).abs() < 1e-12);
        let s = run(&[0.0, 1.0, 0.0, 1.0, 1.0], 2);
        assert!((s.settling_time_s.unwrap() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn settling_against_a_target_retakes_the_band() {
        // Toward 0.5 instead of 1: inside 0.5's band from step 2 on.
        let mut acc = StatsAccumulator::new(0, &[1.0], 1, vec![1.0], 0, 0.1);
        acc.observe(&rec(0, 0.0, 0.0), &[0.0]);
        acc.retarget(vec![0.5]);
        for (t, y) in [(1, 0.3), (2, 0.5), (3, 0.505)] {
            acc.observe(&rec(t, y, 0.0), &[0.0]);
        }
        assert!((acc.finish(0).settling_time_s.unwrap() - 0.2).abs() < 1e-12);
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        let q = Quantiles::of(&v).unwrap();
        assert_eq!((q.p50, q.p99, q.max), (100.0, 198.0, 200.0));
        assert_eq!(Quantiles::of(&[]), None);
        let json = serde_json::to_string(&Quantiles::of(&[2.0]).unwrap()).unwrap();
        assert_eq!(json, r#"{"p50":2.0,"p99":2.0,"max":2.0}"#);
    }

    #[test]
    fn violations_need_more_than_round_off() {
        let mut acc = StatsAccumulator::new(0, &[10.0, 10.0], 1, vec![1.0], 0, 0.1);
        assert!(!acc.observe(&rec(0, 0.0, 10.0), &[1e-12, 0.0]));
        assert!(acc.observe(&rec(1, 0.0, 10.5), &[0.5, 0.0]));
        assert!(acc.observe(&rec(2, 0.0, -12.0), &[0.0, 2.0]));
        let s = acc.finish(3);
        assert_eq!(s.violations, 2);
        assert_eq!(s.row_violations, vec![1, 1]);
        assert_eq!(s.row_max_excess, vec![0.5, 2.0]);
        assert_eq!(s.max_violation, 2.0);
        assert_eq!(s.max_abs, vec![12.0]);
        assert_eq!(s.rejected, 3);
        assert_eq!(s.longest_blackout_up, 1);
        assert_eq!(s.arrivals_up, 1);
    }
}
