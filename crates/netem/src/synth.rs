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
//! - [`Outage`]s force every link (or one) to lose every packet for a given time,
//!   independently of the chain (the "unexpected" blackout of thesis Fig. 1.1);
//! - per-link component, [`SynthModel::correlation`] = rho in [0, 1]: besides the
//!   shared medium chain, each link has its own chain with the same laws, and a link is
//!   in the bad state when the shared chain or its own is. The good-to-bad rates are
//!   split so that the stationary good fraction g = 1 / (1 + p E) of the single chain
//!   (p = 1 / good-mean steps, E = mean bad sojourn in steps) is kept on every link:
//!   the shared chain gets `1 + p_s E = (1 + p E)^rho`, each link `1 + p_l E =
//!   (1 + p E)^(1 - rho)`, and g_s g_l = g since the chains are independent. So the
//!   per-link loss rate does not depend on rho; rho = 1 is the shared model (the link
//!   chains never leave the good state, every output is the one of the shared model)
//!   and rho = 0 makes the links independent copies of it. In between, a link's bad
//!   episodes are the union of two independent streams, so a shared episode and an own
//!   one can overlap into a longer one: the burst-length law is exact at rho = 0 and 1.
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

/// XORed into [`Link::stream`] for the link's own channel state: a stream distinct
/// from every other one, so the shared chain and the arrival draws are untouched.
const LINK_STATE_XOR: u64 = 0x0000_0000_0000_ff00;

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

impl SynthSegment {
    /// Mean bad sojourn in steps at `period`: E(D) = sum over d >= 1 of P(D >= d),
    /// from the truncated Lomax law the generator draws from.
    pub fn mean_bad_steps(&self, period: f64) -> f64 {
        let tail = |x: f64| (1.0 + x / self.bad_scale_s).powf(-self.bad_alpha);
        let at_cap = tail(self.bad_max_s);
        let max_steps = (self.bad_max_s / period + 1e-9).floor().max(1.0) as u64;
        // D >= d + 1 iff X >= d T (d < max_steps), for the truncated law.
        let mut mean = 1.0;
        for d in 1..max_steps {
            let x = d as f64 * period;
            mean += ((tail(x) - at_cap) / (1.0 - at_cap)).max(0.0);
        }
        mean
    }
}

/// A forced loss of every packet on every link, or on one.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    /// Start time in seconds.
    pub start_s: f64,
    /// Duration in seconds.
    pub duration_s: f64,
    /// The link it hits; `None` = every link.
    pub link: Option<Link>,
}

/// A complete synthetic channel.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthModel {
    /// Parameter segments, by increasing start time.
    pub segments: Vec<SynthSegment>,
    /// Forced outages.
    pub outages: Vec<Outage>,
    /// rho in [0, 1]: the share of the bad-state time the links have in common (1 =
    /// one medium state for both links, 0 = independent per-link states).
    pub correlation: f64,
}

impl SynthModel {
    /// Checks every parameter; errors name the segment and the field.
    pub fn validate(&self) -> Result<(), NetemError> {
        if self.segments.is_empty() {
            return Err(NetemError::param("synthetic model", "no segment"));
        }
        if !(0.0..=1.0).contains(&self.correlation) {
            return Err(NetemError::param(
                "link correlation (rho)",
                format!("{} not in [0, 1]", self.correlation),
            ));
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
        let outages: Vec<(u64, u64, Option<Link>)> = self
            .outages
            .iter()
            .map(|o| {
                let a = to_steps(o.start_s);
                (
                    a,
                    a.saturating_add((o.duration_s / period).round().max(1.0) as u64),
                    o.link,
                )
            })
            .collect();
        let rates: Vec<(f64, f64)> = self
            .segments
            .iter()
            .map(|s| self.entry_rates(s, period))
            .collect();

        let mut state_rng = ChaCha8Rng::seed_from_u64(seed);
        state_rng.set_stream(STATE_STREAM);
        let seeded = |stream: u64| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(stream);
            r
        };
        let mut link_rngs: Vec<ChaCha8Rng> = links.iter().map(|l| seeded(l.stream())).collect();
        let mut own_rngs: Vec<ChaCha8Rng> = links
            .iter()
            .map(|l| seeded(l.stream() ^ LINK_STATE_XOR))
            .collect();
        let capacity = usize::try_from(steps).unwrap_or(0);
        let mut out: Vec<Vec<bool>> = links.iter().map(|_| Vec::with_capacity(capacity)).collect();

        let mut seg = 0usize;
        let mut bad_left = 0u64; // remaining bad steps of the shared chain, 0 = good
        let mut own_left: Vec<u64> = vec![0; links.len()]; // the same per link
        for n in 0..steps {
            while starts.get(seg + 1).is_some_and(|s| *s <= n) {
                seg += 1;
            }
            let (Some(p), Some(&(shared_rate, own_rate))) =
                (self.segments.get(seg), rates.get(seg))
            else {
                break;
            };
            for (i, ((col, rng), link)) in out
                .iter_mut()
                .zip(link_rngs.iter_mut())
                .zip(links)
                .enumerate()
            {
                let bad = bad_left > 0 || own_left.get(i).is_some_and(|l| *l > 0);
                let arrival_p = if bad { p.bad_arrival } else { p.good_arrival };
                let forced = outages
                    .iter()
                    .any(|(a, b, l)| (*a..*b).contains(&n) && l.is_none_or(|l| l == *link));
                // Draw even when forced, so an outage does not shift later draws.
                let arrived = rng.random::<f64>() < arrival_p;
                col.push(arrived && !forced);
            }
            step_chain(&mut bad_left, &mut state_rng, shared_rate, p, period);
            if own_rate > 0.0 {
                for (left, rng) in own_left.iter_mut().zip(own_rngs.iter_mut()) {
                    step_chain(left, rng, own_rate, p, period);
                }
            }
        }
        Ok(out)
    }

    /// Good-to-bad probabilities per good step of the shared chain and of each link's
    /// own chain in segment `s` (the split of the module doc; exactly the single
    /// chain's rate and 0 at rho = 1, so the shared model's draws are unchanged).
    fn entry_rates(&self, s: &SynthSegment, period: f64) -> (f64, f64) {
        let p = 1.0 / (s.good_mean_s / period).max(1.0);
        let rho = self.correlation;
        if rho >= 1.0 {
            return (p, 0.0);
        }
        let e = s.mean_bad_steps(period);
        let odds = 1.0 + p * e;
        let split = |share: f64| ((odds.powf(share) - 1.0) / e).clamp(0.0, 1.0);
        (split(rho), split(1.0 - rho))
    }
}

/// One step of a good/bad chain after the step's arrivals: a bad sojourn counts down;
/// in the good state, with probability `rate`, a bad sojourn of D steps is drawn.
fn step_chain(bad_left: &mut u64, rng: &mut ChaCha8Rng, rate: f64, p: &SynthSegment, period: f64) {
    if *bad_left > 0 {
        *bad_left -= 1;
    } else if rng.random::<f64>() < rate {
        // Inverse CDF of the Lomax law truncated to [0, bad_max_s]: a plain cap
        // would pile the tail mass up at exactly the cap.
        let u = rng.random::<f64>();
        let tail = (1.0 + p.bad_max_s / p.bad_scale_s).powf(-p.bad_alpha);
        let x = p.bad_scale_s * ((1.0 - u * (1.0 - tail)).powf(-1.0 / p.bad_alpha) - 1.0);
        let max_steps = (p.bad_max_s / period + 1e-9).floor().max(1.0);
        let d = (1.0 + (x.max(0.0) / period + 1e-9).floor()).min(max_steps);
        *bad_left = d as u64;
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
                correlation: 1.0,
            },
            Preset::GoodWithOutage => SynthModel {
                segments: vec![good_segment(0.0)],
                outages: vec![Outage {
                    start_s: 20.0,
                    duration_s: 0.6,
                    link: None,
                }],
                correlation: 1.0,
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
                correlation: 1.0,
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

/// The command that regenerates a preset trace (recorded as its provenance); `--rho`
/// appears only when it is not the default 1, so older provenance lines still hold.
pub fn synth_command(
    preset: Preset,
    seed: u64,
    duration_s: f64,
    period: f64,
    correlation: f64,
) -> String {
    let mut cmd = format!(
        "safeloop trace synth --preset {preset} --seed {seed} --duration {duration_s} --period {period}"
    );
    if correlation != 1.0 {
        cmd.push_str(&format!(" --rho {correlation}"));
    }
    cmd
}

/// A two-link (uplink, downlink) trace of `preset` with the shared model (rho = 1);
/// `None` takes the preset's default duration and [`DEFAULT_PERIOD`].
pub fn synth_preset(
    preset: Preset,
    seed: u64,
    duration_s: Option<f64>,
    period: Option<f64>,
) -> Result<TraceFile, NetemError> {
    synth_preset_rho(preset, seed, duration_s, period, 1.0)
}

/// [`synth_preset`] with link correlation `correlation` (rho in [0, 1]).
/// Deterministic in all arguments.
pub fn synth_preset_rho(
    preset: Preset,
    seed: u64,
    duration_s: Option<f64>,
    period: Option<f64>,
    correlation: f64,
) -> Result<TraceFile, NetemError> {
    let duration_s = duration_s.unwrap_or(preset.default_duration_s());
    let period = period.unwrap_or(DEFAULT_PERIOD);
    let model = SynthModel {
        correlation,
        ..preset.model()
    };
    let mut trace = synthesize(&model, duration_s, period, seed)?;
    trace.provenance = format!(
        "synthetic: {}",
        synth_command(preset, seed, duration_s, period, correlation)
    );
    trace.comments.insert(
        0,
        format!("SYNTHETIC trace, preset `{preset}`: not a recording; see traces/README.md"),
    );
    Ok(trace)
}

/// A trace file bundled in `traces/`, with what regenerates it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bundled {
    /// File name in `traces/`.
    pub file: &'static str,
    /// The preset it was made from.
    pub preset: Preset,
    /// Its seed.
    pub seed: u64,
    /// Its link correlation rho.
    pub correlation: f64,
}

/// Link correlation of the bundled per-link traces: a choice (the thesis gives no
/// joint statistics of its two links), half of the bad-state time shared.
pub const PERLINK_CORRELATION: f64 = 0.5;

/// Every bundled trace: the three shared-model presets, then the per-link ones.
pub const BUNDLED: [Bundled; 5] = [
    Bundled {
        file: "good.trace",
        preset: Preset::Good,
        seed: 261,
        correlation: 1.0,
    },
    Bundled {
        file: "good-with-outage.trace",
        preset: Preset::GoodWithOutage,
        seed: 261,
        correlation: 1.0,
    },
    Bundled {
        file: "bad.trace",
        preset: Preset::Bad,
        seed: 118,
        correlation: 1.0,
    },
    Bundled {
        file: "good-perlink.trace",
        preset: Preset::Good,
        seed: 615,
        correlation: PERLINK_CORRELATION,
    },
    Bundled {
        file: "bad-perlink.trace",
        preset: Preset::Bad,
        seed: 740,
        correlation: PERLINK_CORRELATION,
    },
];

impl Bundled {
    /// The trace this entry's command generates.
    pub fn generate(&self) -> Result<TraceFile, NetemError> {
        synth_preset_rho(self.preset, self.seed, None, None, self.correlation)
    }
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
    if model.correlation != 1.0 {
        out.push(format!(
            "per-link chains (same laws), link correlation rho = {}: a link is bad when the shared chain or its own is",
            model.correlation
        ));
    }
    for o in &model.outages {
        let whom = o.link.map_or("every link".to_string(), |l| l.to_string());
        out.push(format!(
            "outage at {} s for {} s = every packet of {whom} lost",
            o.start_s, o.duration_s
        ));
    }
    out
}
