//! Blackout statistics: runs of consecutive losses, their tail, and the i.i.d. reference.
//!
//! A blackout is a maximal run of consecutive lost packets (thesis A.3: bo_t counts
//! the losses since the last arrival; a blackout of length L is bo reaching L before
//! an arrival resets it). Runs cut by the start or the end of the sequence are
//! counted with the length observed.
//!
//! [`JointStats`] looks at both links together: a loop with a Reference Reset
//! actuator (thesis 3.4) gains only on the steps where the downlink is lost while the
//! uplink still delivers, so their fraction, and the runs where both links are down,
//! say more about a trace than the two per-link tails.

use serde::{Deserialize, Serialize};

use crate::trace::TraceFile;

/// Lengths of the maximal runs of `false` in `arrivals`, in order of occurrence.
pub fn blackout_lengths(arrivals: &[bool]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut run = 0usize;
    for &a in arrivals {
        if a {
            if run > 0 {
                out.push(run);
            }
            run = 0;
        } else {
            run += 1;
        }
    }
    if run > 0 {
        out.push(run);
    }
    out
}

/// The blackout-length tail of an i.i.d. channel with loss probability `loss`:
/// P(len >= L) = loss^(L-1) (geometric), 1 for L <= 1.
pub fn iid_ccdf(loss: f64, length: usize) -> f64 {
    if length <= 1 {
        return 1.0;
    }
    let exp = i32::try_from(length - 1).unwrap_or(i32::MAX);
    loss.clamp(0.0, 1.0).powi(exp)
}

/// One point of the blackout-length tail.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CcdfPoint {
    /// Blackout length L, in steps.
    pub length: usize,
    /// Empirical P(blackout length >= L) over the blackouts of the sequence.
    pub empirical: f64,
    /// The same for an i.i.d. channel with the same loss rate.
    pub iid: f64,
}

/// One histogram bin of blackout lengths.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HistogramBin {
    /// Shortest length in the bin.
    pub from: usize,
    /// Longest length in the bin.
    pub to: usize,
    /// Number of blackouts with a length in `from..=to`.
    pub count: usize,
}

/// Blackout statistics of one arrival sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlackoutStats {
    /// Number of steps.
    pub steps: usize,
    /// Number of lost packets.
    pub losses: usize,
    /// losses / steps (0 for an empty sequence).
    pub loss_rate: f64,
    /// Number of blackouts (maximal runs of losses).
    pub blackouts: usize,
    /// Longest blackout, in steps (0 if none).
    pub longest: usize,
    /// Blackouts longer than 2 steps (the count of thesis Fig. 1.1).
    pub longer_than_2: usize,
    /// Blackouts longer than 10 steps.
    pub longer_than_10: usize,
    /// Blackouts longer than 100 steps.
    pub longer_than_100: usize,
    /// Exact histogram: `(length, count)` for every length that occurs, increasing.
    pub histogram: Vec<(usize, usize)>,
    /// Histogram in power-of-two bins 1, 2, 3-4, 5-8, ... up to the longest blackout.
    pub log2_histogram: Vec<HistogramBin>,
    /// P(len >= L) at every length that occurs, next to the i.i.d. reference.
    pub ccdf: Vec<CcdfPoint>,
}

impl BlackoutStats {
    /// Statistics of `arrivals` (`true` = arrived).
    pub fn from_arrivals(arrivals: &[bool]) -> Self {
        let lengths = blackout_lengths(arrivals);
        let steps = arrivals.len();
        let losses: usize = lengths.iter().sum();
        let loss_rate = if steps == 0 {
            0.0
        } else {
            losses as f64 / steps as f64
        };
        let mut sorted = lengths.clone();
        sorted.sort_unstable();
        let mut histogram: Vec<(usize, usize)> = Vec::new();
        for &l in &sorted {
            match histogram.last_mut() {
                Some((len, count)) if *len == l => *count += 1,
                _ => histogram.push((l, 1)),
            }
        }
        let longest = sorted.last().copied().unwrap_or(0);
        let longer = |n: usize| lengths.iter().filter(|&&l| l > n).count();

        let mut log2_histogram = Vec::new();
        let mut from = 1usize;
        while from <= longest {
            let to = if from == 1 { 1 } else { (from - 1) * 2 };
            let count = lengths.iter().filter(|&&l| l >= from && l <= to).count();
            log2_histogram.push(HistogramBin { from, to, count });
            from = to + 1;
        }

        let total = lengths.len();
        let mut ccdf = Vec::with_capacity(histogram.len());
        let mut at_least = total;
        for &(length, count) in &histogram {
            ccdf.push(CcdfPoint {
                length,
                empirical: at_least as f64 / total as f64,
                iid: iid_ccdf(loss_rate, length),
            });
            at_least -= count;
        }

        BlackoutStats {
            steps,
            losses,
            loss_rate,
            blackouts: total,
            longest,
            longer_than_2: longer(2),
            longer_than_10: longer(10),
            longer_than_100: longer(100),
            histogram,
            log2_histogram,
            ccdf,
        }
    }

    /// Empirical P(len >= `length`) over the blackouts (0 when there are none).
    pub fn ccdf_at(&self, length: usize) -> f64 {
        if self.blackouts == 0 {
            return 0.0;
        }
        let at_least: usize = self
            .histogram
            .iter()
            .filter(|(l, _)| *l >= length)
            .map(|(_, c)| c)
            .sum();
        at_least as f64 / self.blackouts as f64
    }
}

/// Statistics of one link of a trace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    /// Column name.
    pub link: String,
    /// Its blackout statistics.
    pub stats: BlackoutStats,
}

/// Statistics of every link of a trace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceStats {
    /// Sampling period in seconds.
    pub period: f64,
    /// Number of steps.
    pub steps: usize,
    /// The trace's provenance line.
    pub provenance: String,
    /// One entry per link, in file order.
    pub links: Vec<LinkStats>,
    /// Both links together, when the trace has an `uplink` and a `downlink` column.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<JointStats>,
}

/// Maximal runs of consecutive steps in one joint state of the two links.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunStats {
    /// Number of runs.
    pub count: usize,
    /// Steps in such runs, summed.
    pub steps: usize,
    /// Mean run length in steps (0 when there is none).
    pub mean_length: f64,
    /// Longest run in steps (0 when there is none).
    pub max_length: usize,
}

impl RunStats {
    /// Runs of `true` in `flags`, cut runs counted with the length observed.
    pub fn of_runs(flags: impl IntoIterator<Item = bool>) -> Self {
        let lengths = blackout_lengths(&flags.into_iter().map(|f| !f).collect::<Vec<_>>());
        let steps: usize = lengths.iter().sum();
        RunStats {
            count: lengths.len(),
            steps,
            mean_length: if lengths.is_empty() {
                0.0
            } else {
                steps as f64 / lengths.len() as f64
            },
            max_length: lengths.iter().copied().max().unwrap_or(0),
        }
    }
}

/// The two links of a loop together, step by step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStats {
    /// Steps whose downlink packet was lost.
    pub downlink_losses: usize,
    /// Of those, steps whose uplink packet arrived.
    pub downlink_lost_uplink_ok: usize,
    /// downlink_lost_uplink_ok / downlink_losses (0 when the downlink loses nothing):
    /// the steps where a Reference Reset actuator can still act on a new command.
    pub fraction_downlink_lost_uplink_ok: f64,
    /// Runs of steps with both links down (joint blackouts).
    pub both_down: RunStats,
    /// Runs of steps with the downlink down and the uplink up.
    pub downlink_only: RunStats,
    /// Runs of steps with the uplink down and the downlink up.
    pub uplink_only: RunStats,
}

impl JointStats {
    /// Statistics of `uplink` and `downlink` arrival flags (`true` = arrived), over
    /// the common length.
    pub fn from_arrivals(uplink: &[bool], downlink: &[bool]) -> Self {
        let pairs: Vec<(bool, bool)> = uplink
            .iter()
            .copied()
            .zip(downlink.iter().copied())
            .collect();
        let downlink_losses = pairs.iter().filter(|(_, d)| !d).count();
        let downlink_lost_uplink_ok = pairs.iter().filter(|(u, d)| *u && !d).count();
        JointStats {
            downlink_losses,
            downlink_lost_uplink_ok,
            fraction_downlink_lost_uplink_ok: if downlink_losses == 0 {
                0.0
            } else {
                downlink_lost_uplink_ok as f64 / downlink_losses as f64
            },
            both_down: RunStats::of_runs(pairs.iter().map(|(u, d)| !u && !d)),
            downlink_only: RunStats::of_runs(pairs.iter().map(|(u, d)| *u && !d)),
            uplink_only: RunStats::of_runs(pairs.iter().map(|(u, d)| !u && *d)),
        }
    }
}

impl TraceStats {
    /// Statistics of every link of `trace`.
    pub fn of(trace: &TraceFile) -> Self {
        Self::of_window(trace, 0, trace.steps())
    }

    /// Statistics of the steps `from..to` of every link (clamped to the trace), e.g. a
    /// bad-channel stretch; blackouts cut by the window edges count as observed.
    pub fn of_window(trace: &TraceFile, from: usize, to: usize) -> Self {
        let to = to.min(trace.steps());
        let from = from.min(to);
        let column = |i: usize| -> Vec<bool> {
            trace.rows[from..to]
                .iter()
                .map(|r| r.arrivals.get(i).copied().unwrap_or(false))
                .collect()
        };
        let links = trace
            .links
            .iter()
            .enumerate()
            .map(|(i, name)| LinkStats {
                link: name.clone(),
                stats: BlackoutStats::from_arrivals(&column(i)),
            })
            .collect();
        let index = |name: &str| trace.links.iter().position(|l| l == name);
        let joint = match (index("uplink"), index("downlink")) {
            (Some(u), Some(d)) => Some(JointStats::from_arrivals(&column(u), &column(d))),
            _ => None,
        };
        TraceStats {
            period: trace.period,
            steps: to - from,
            provenance: trace.provenance.clone(),
            links,
            joint,
        }
    }
}
