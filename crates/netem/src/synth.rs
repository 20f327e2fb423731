//! A synthetic heavy-tailed channel, for the bundled traces (no public Wi-Fi recording
//! can be fetched here, so bundled traces are synthetic and say so).
//!
//! The model is a Gilbert-Elliott-like two-state chain shared by the links (both
//! directions share one radio medium, so interference hits both), with losses drawn
//! independently per link given the state:
//!
//! - good state: arrival probability `good_arrival` per link; the sojourn is
//!   geometric with mean `good_mean_s`;
//! - bad state: arrival probability `bad_arrival` per link; the sojourn is
//!   `D = 1 + floor(X / T)` steps where X is Lomax (Pareto type II),
//!   `P(X > x) = (1 + x / bad_scale_s)^-bad_alpha`, truncated (conditioned, not
//!   clipped) to `[0, bad_max_s]`: a power-law tail rather than a geometric one
//!   (thesis sec. 2, Fig. 2.2), with a probability that decreases from D = 1 on;
//! - parameters come from [`SynthSegment`]s that take over at given times (a trace
//!   can be good, then bad); a bad sojourn drawn in one segment runs to its end;
//! - [`Outage`]s force every link to lose every packet for a given time,
//!   independently of the chain (the "unexpected" blackout of thesis Fig. 1.1).
//!
//! Times are in seconds, so a model describes the same physical channel at any
//! period; the presets are calibrated at T = 5 ms against thesis sec. 1.1.1.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::channel::Link;
use crate::error::{NetemError, check_period};
use crate::trace::{TraceFile, TraceRow};

/// The period the presets are calibrated at (thesis: T = 5 ms).
pub const DEFAULT_PERIOD: f64 = 0.005;

/// More steps than this are refused: a trace that large is a typo, not a plan.
pub const MAX_STEPS: u64 = 50_000_000;

/// ChaCha stream of the shared channel state (the links use [`Link::stream`]).
const STATE_STREAM: u64 = 0x6e65_7465_6d5f_7374; // "netem_st"

/// Channel parameters from `start_s` on.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSegment {
    /// Time this segment takes over, in seconds (the first one starts at 0).
    pub start_s: f64,
    /// Arrival probability per link in the good state.
    pub good_arrival: f64,
    /// Arrival probability per link in the bad state.
    pub bad_arrival: f64,
    /// Mean good-state sojourn in seconds (geometric in steps).
    pub good_mean_s: f64,
    /// Lomax scale of the bad sojourn, in seconds (with `bad_scale_s` = T,
    /// P(D >= d) = d^-bad_alpha: a discrete Pareto law starting at one step).
    pub bad_scale_s: f64,
    /// Tail index: P(sojourn > x) = (1 + x / bad_scale_s)^-bad_alpha before truncation.
    pub bad_alpha: f64,
    /// Longest bad sojourn, in seconds (the law is truncated there).
    pub bad_max_s: f64,
}

/// A forced loss of every packet on every link.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    /// Start time in seconds.
    pub start_s: f64,
    /// Duration in seconds.
    pub duration_s: f64,
}

/// A complete synthetic channel.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthModel {
    /// Parameter segments, by increasing start time.
    pub segments: Vec<SynthSegment>,
    /// Forced outages.
    pub outages: Vec<Outage>,
}

impl SynthModel {
    /// Checks every parameter; errors name the segment and the field.
    pub fn validate(&self) -> Result<(), NetemError> {
        if self.segments.is_empty() {
            return Err(NetemError::param("synthetic model", "no segment"));
        }
        let mut prev = f64::NEG_INFINITY;
        for (i, s) in self.segments.iter().enumerate() {
            let field = |f: &str| format!("synthetic segment {}: {f}", i + 1);
            let bad = |f: &str, reason: String| Err(NetemError::param(field(f), reason));
            if i == 0 && s.start_s != 0.0 {
                return bad(
                    "start_s",
                    format!("{} s, the first must start at 0", s.start_s),
                );
            }
            if !s.start_s.is_finite() || s.start_s <= prev {
                return bad(
                    "start_s",
                    format!("{} s is not after the previous start", s.start_s),
                );
            }
            prev = s.start_s;
            for (name, v) in [
                ("good_arrival", s.good_arrival),
                ("bad_arrival", s.bad_arrival),
            ] {
                if !(0.0..=1.0).contains(&v) {
                    return bad(name, format!("probability {v} not in [0, 1]"));
                }
            }
            for (name, v) in [
                ("good_mean_s", s.good_mean_s),
                ("bad_scale_s", s.bad_scale_s),
                ("bad_alpha", s.bad_alpha),
                ("bad_max_s", s.bad_max_s),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return bad(name, format!("{v} is not a positive finite number"));
                }
            }
        }
        for (i, o) in self.outages.iter().enumerate() {
            let ok = o.start_s.is_finite()
                && o.start_s >= 0.0
                && o.duration_s.is_finite()
                && o.duration_s > 0.0;
            if !ok {
                return Err(NetemError::param(
                    format!("synthetic outage {}", i + 1),
                    format!(
                        "start {} s / duration {} s must be finite, start >= 0, duration > 0",
                        o.start_s, o.duration_s
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Arrival flags of every link in `links` (outer index = link) for `steps` steps.
    pub fn generate(
        &self,
        links: &[Link],
        steps: u64,
        period: f64,
        seed: u64,
    ) -> Result<Vec<Vec<bool>>, NetemError> {
        self.validate()?;
        check_period(period)?;
        if steps > MAX_STEPS {
            return Err(NetemError::param(
                "duration",
                format!("{steps} steps is more than the limit of {MAX_STEPS}"),
            ));
        }
        let to_steps = |s: f64| (s / period - 1e-9).ceil().max(0.0) as u64;
        let starts: Vec<u64> = self.segments.iter().map(|s| to_steps(s.start_s)).collect();
        let outages: Vec<(u64, u64)> = self
            .outages
            .iter()
            .map(|o| {
                let a = to_steps(o.start_s);
                (
                    a,
                    a.saturating_add((o.duration_s / period).round().max(1.0) as u64),
                )
            })
            .collect();

        let mut state_rng = ChaCha8Rng::seed_from_u64(seed);
        state_rng.set_stream(STATE_STREAM);
        let mut link_rngs: Vec<ChaCha8Rng> = links
            .iter()
            .map(|l| {
                let mut r = ChaCha8Rng::seed_from_u64(seed);
                r.set_stream(l.stream());
                r
            })
            .collect();
        let capacity = usize::try_from(steps).unwrap_or(0);
        let mut out: Vec<Vec<bool>> = links.iter().map(|_| Vec::with_capacity(capacity)).collect();

        let mut seg = 0usize;
        let mut bad_left = 0u64; // remaining bad steps, 0 = good state
        for n in 0..steps {
            while starts.get(seg + 1).is_some_and(|s| *s <= n) {
                seg += 1;
            }
            let Some(p) = self.segments.get(seg) else {
                break;
            };
            let arrival_p = if bad_left > 0 {
                p.bad_arrival
            } else {
                p.good_arrival
            };
            let forced = outages.iter().any(|(a, b)| (*a..*b).contains(&n));
            for (col, rng) in out.iter_mut().zip(link_rngs.iter_mut()) {
                // Draw even when forced, so an outage does not shift later draws.
                let arrived = rng.random::<f64>() < arrival_p;
                col.push(arrived && !forced);
            }
            if bad_left > 0 {
                bad_left -= 1;
            } else {
                let good_mean_steps = (p.good_mean_s / period).max(1.0);
                if state_rng.random::<f64>() < 1.0 / good_mean_steps {
                    // Inverse CDF of the Lomax law truncated to [0, bad_max_s]: a
                    // plain cap would pile the tail mass up at exactly the cap.
                    let u = state_rng.random::<f64>();
                    let tail = (1.0 + p.bad_max_s / p.bad_scale_s).powf(-p.bad_alpha);
                    let x =
                        p.bad_scale_s * ((1.0 - u * (1.0 - tail)).powf(-1.0 / p.bad_alpha) - 1.0);
                    let max_steps = (p.bad_max_s / period + 1e-9).floor().max(1.0);
                    let d = (1.0 + (x.max(0.0) / period + 1e-9).floor()).min(max_steps);
                    bad_left = d as u64;
                }
            }
        }
        Ok(out)
    }
}

/// The bundled, thesis-calibrated models.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Good channel (thesis Fig. 1.1 top): ~15 blackouts > 2 packets in 30 s, longest ~12.
    Good,
    /// Good channel plus one sudden 0.6 s (120-packet) outage (Fig. 1.1 bottom).
    GoodWithOutage,
    /// Good for 5 s, then loss ~0.7 with blackouts over 100 packets until 20 s (Fig. 1.2 bottom).
    Bad,
}

/// The good-channel parameters shared by the presets.
fn good_segment(start_s: f64) -> SynthSegment {
    SynthSegment {
        start_s,
        good_arrival: 0.99,
        bad_arrival: 0.05,
        good_mean_s: 0.25,
        bad_scale_s: 0.005,
        bad_alpha: 1.9,
        bad_max_s: 1.0,
    }
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Good, Preset::GoodWithOutage, Preset::Bad];

    /// Its name on the command line and in `traces/`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Good => "good",
            Preset::GoodWithOutage => "good-with-outage",
            Preset::Bad => "bad",
        }
    }

    /// The seed of the bundled `traces/<name>.trace`.
    pub fn bundled_seed(self) -> u64 {
        match self {
            Preset::Good => 261,
            Preset::GoodWithOutage => 261,
            Preset::Bad => 118,
        }
    }

    /// Default duration in seconds.
    pub fn default_duration_s(self) -> f64 {
        30.0
    }

    /// The model.
    pub fn model(self) -> SynthModel {
        match self {
            Preset::Good => SynthModel {
                segments: vec![good_segment(0.0)],
                outages: vec![],
            },
            Preset::GoodWithOutage => SynthModel {
                segments: vec![good_segment(0.0)],
                outages: vec![Outage {
                    start_s: 20.0,
                    duration_s: 0.6,
                }],
            },
            Preset::Bad => SynthModel {
                segments: vec![
                    good_segment(0.0),
                    SynthSegment {
                        start_s: 5.0,
                        good_arrival: 0.9,
                        bad_arrival: 0.0,
                        good_mean_s: 0.08,
                        bad_scale_s: 0.04,
                        bad_alpha: 0.8,
                        bad_max_s: 2.0,
                    },
                    good_segment(20.0),
                ],
                outages: vec![],
            },
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = NetemError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s.trim())
            .ok_or_else(|| {
                NetemError::param(
                    "preset",
                    format!("unknown preset `{s}`: expected good, good-with-outage or bad"),
                )
            })
    }
}

/// The command that regenerates a preset trace (recorded as its provenance).
pub fn synth_command(preset: Preset, seed: u64, duration_s: f64, period: f64) -> String {
    format!(
        "safeloop trace synth --preset {preset} --seed {seed} --duration {duration_s} --period {period}"
    )
}

/// A two-link (uplink, downlink) trace of `preset`; `None` takes the preset's
/// default duration and [`DEFAULT_PERIOD`]. Deterministic in all arguments.
pub fn synth_preset(
    preset: Preset,
    seed: u64,
    duration_s: Option<f64>,
    period: Option<f64>,
) -> Result<TraceFile, NetemError> {
    let duration_s = duration_s.unwrap_or(preset.default_duration_s());
    let period = period.unwrap_or(DEFAULT_PERIOD);
    let model = preset.model();
    let mut trace = synthesize(&model, duration_s, period, seed)?;
    trace.provenance = format!(
        "synthetic: {}",
        synth_command(preset, seed, duration_s, period)
    );
    trace.comments.insert(
        0,
        format!("SYNTHETIC trace, preset `{preset}`: not a recording; see traces/README.md"),
    );
    Ok(trace)
}

/// A two-link (uplink, downlink) trace of any model, with a generic provenance.
pub fn synthesize(
    model: &SynthModel,
    duration_s: f64,
    period: f64,
    seed: u64,
) -> Result<TraceFile, NetemError> {
    check_period(period)?;
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(NetemError::param(
            "duration",
            format!("{duration_s} s is not a positive finite number of seconds"),
        ));
    }
    let steps_f = (duration_s / period).round();
    if steps_f > MAX_STEPS as f64 {
        return Err(NetemError::param(
            "duration",
            format!("{duration_s} s at {period} s per step is more than {MAX_STEPS} steps"),
        ));
    }
    let steps = (steps_f as u64).max(1);
    let links = Link::ALL;
    let columns = model.generate(&links, steps, period, seed)?;
    let mut trace = TraceFile::new(
        period,
        links.iter().map(|l| l.name().to_string()).collect(),
        format!("synthetic: netem::synth model, seed {seed}"),
    );
    trace.comments = describe(model);
    trace.rows = (0..steps)
        .map(|n| {
            let i = n as usize;
            TraceRow {
                step: n,
                arrivals: columns
                    .iter()
                    .map(|c| c.get(i).copied().unwrap_or(false))
                    .collect(),
                delays_us: Vec::new(),
            }
        })
        .collect();
    Ok(trace)
}

/// Header comment lines that spell out the model, so a trace file documents itself.
fn describe(model: &SynthModel) -> Vec<String> {
    let mut out = vec![
        "model (netem::synth): shared good/bad chain, per-link independent losses given the state;"
            .to_string(),
        "good sojourn geometric; bad sojourn 1 + floor(X/T), X Lomax: P(X > x) = (1 + x/scale)^-alpha, truncated at cap"
            .to_string(),
    ];
    for s in &model.segments {
        out.push(format!(
            "segment from {} s = arrival good {} bad {}, good mean {} s, bad scale {} s alpha {} cap {} s",
            s.start_s, s.good_arrival, s.bad_arrival, s.good_mean_s, s.bad_scale_s, s.bad_alpha, s.bad_max_s
        ));
    }
    for o in &model.outages {
        out.push(format!(
            "outage at {} s for {} s = every packet of every link lost",
            o.start_s, o.duration_s
        ));
    }
    out
}
