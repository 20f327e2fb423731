//! Packet-arrival processes: which step's packet arrives in time, on each link.
//!
//! A [`ChannelSpec`] is the textual, serializable description (`bernoulli:0.6`);
//! [`ChannelSpec::build`] turns it into a seeded [`ArrivalProcess`] for one link.
//! All probabilities are ARRIVAL probabilities (thesis sec. 3.7: `E[gamma]`).

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{NetemError, check_period};
use crate::trace::TraceFile;

/// A source of arrival flags for one link: `true` = the step's packet arrived in time.
pub trait ArrivalProcess: Send {
    /// The flag of the next step; one call per step, in step order.
    fn next(&mut self) -> bool;
    /// A copy in the current state (the same flags from here on), for a loop forked at a
    /// branch point; `None` when the process cannot be copied.
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        None
    }
}

/// Which direction of the loop a process serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Link {
    /// Controller -> plant (theta_t).
    Uplink,
    /// Plant -> controller (gamma_t).
    Downlink,
}

impl Link {
    /// Both links, uplink first.
    pub const ALL: [Link; 2] = [Link::Uplink, Link::Downlink];

    /// The column name used for this link in trace files.
    pub fn name(self) -> &'static str {
        match self {
            Link::Uplink => "uplink",
            Link::Downlink => "downlink",
        }
    }

    /// The ChaCha stream of this link: distinct per link, and away from the
    /// small stream numbers other crates are likely to use with the same seed.
    pub fn stream(self) -> u64 {
        match self {
            Link::Uplink => 0x6e65_7465_6d5f_7570,   // "netem_up"
            Link::Downlink => 0x6e65_7465_6d5f_646e, // "netem_dn"
        }
    }
}

impl fmt::Display for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A channel model, as written on the command line and in scenario files.
#[derive(Clone, Debug, PartialEq)]
pub enum ChannelSpec {
    /// Every packet arrives (`perfect`).
    Perfect,
    /// i.i.d. arrivals with probability `p` (`bernoulli:P`).
    Bernoulli {
        /// Arrival probability.
        p: f64,
    },
    /// i.i.d. arrivals whose probability changes at given times (`piecewise:P@T0,P@T1,...`).
    Piecewise {
        /// `(arrival probability, start time in s)`; the first starts at 0, starts increase.
        segments: Vec<(f64, f64)>,
    },
    /// Two-state Markov channel (`gilbert-elliott:p,r,h,k`).
    GilbertElliott {
        /// P(good -> bad) per step.
        p: f64,
        /// P(bad -> good) per step.
        r: f64,
        /// Arrival probability in the bad state.
        h: f64,
        /// Arrival probability in the good state.
        k: f64,
    },
    /// Replay of a trace file (`trace:PATH`); it repeats from the start past its end.
    Trace {
        /// The trace file.
        path: PathBuf,
    },
}

fn parse_prob(spec: &str, field: &str, text: &str) -> Result<f64, NetemError> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| NetemError::spec(spec, field, format!("`{text}` is not a number")))?;
    check_prob(spec, field, v)?;
    Ok(v)
}

fn check_prob(spec: &str, field: &str, v: f64) -> Result<(), NetemError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(NetemError::spec(
            spec,
            field,
            format!("probability {v} not in [0, 1]"),
        ))
    }
}

impl ChannelSpec {
    /// Checks ranges (useful for specs built in code rather than parsed).
    pub fn validate(&self) -> Result<(), NetemError> {
        let spec = self.to_string();
        let spec = spec.as_str();
        match self {
            ChannelSpec::Perfect => Ok(()),
            ChannelSpec::Bernoulli { p } => check_prob(spec, "p", *p),
            ChannelSpec::Piecewise { segments } => check_segments(spec, segments),
            ChannelSpec::GilbertElliott { p, r, h, k } => {
                check_prob(spec, "p", *p)?;
                check_prob(spec, "r", *r)?;
                check_prob(spec, "h", *h)?;
                check_prob(spec, "k", *k)?;
                if *p + *r <= 0.0 {
                    return Err(NetemError::spec(
                        spec,
                        "p, r",
                        "p + r must be > 0 (with p = r = 0 the chain never changes state)",
                    ));
                }
                Ok(())
            }
            ChannelSpec::Trace { path } => {
                if path.as_os_str().is_empty() {
                    Err(NetemError::spec(spec, "path", "empty path"))
                } else {
                    Ok(())
                }
            }
        }
    }

    /// Long-run mean arrival probability, when it is known without running the process:
    /// `None` for piecewise specs with several segments (time-varying) and for traces
    /// (compute it from the file with [`crate::stats`]).
    pub fn mean_arrival(&self) -> Option<f64> {
        match self {
            ChannelSpec::Perfect => Some(1.0),
            ChannelSpec::Bernoulli { p } => Some(*p),
            ChannelSpec::Piecewise { segments } => match segments.as_slice() {
                [(p, _)] => Some(*p),
                _ => None,
            },
            ChannelSpec::GilbertElliott { p, r, h, k } => {
                let s = p + r;
                (s > 0.0).then(|| (r * k + p * h) / s)
            }
            ChannelSpec::Trace { .. } => None,
        }
    }

    /// A seeded arrival process for `link`; the same `(seed, link)` always gives the
    /// same sequence, and the two links of one seed are independent streams.
    /// `period` (s) places piecewise segments in time and must equal a trace's period.
    pub fn build(
        &self,
        link: Link,
        seed: u64,
        period: f64,
    ) -> Result<Box<dyn ArrivalProcess>, NetemError> {
        check_period(period)?;
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(link.stream());
        Ok(match self {
            ChannelSpec::Perfect => Box::new(Perfect),
            ChannelSpec::Bernoulli { p } => Box::new(Bernoulli { p: *p, rng }),
            ChannelSpec::Piecewise { segments } => Box::new(Piecewise::new(segments, period, rng)),
            ChannelSpec::GilbertElliott { p, r, h, k } => {
                Box::new(GilbertElliott::new(*p, *r, *h, *k, rng))
            }
            ChannelSpec::Trace { path } => {
                let trace = TraceFile::read(path)?;
                Box::new(TraceReplay::from_trace(&trace, path, link, period)?)
            }
        })
    }
}

fn check_segments(spec: &str, segments: &[(f64, f64)]) -> Result<(), NetemError> {
    let Some(first) = segments.first() else {
        return Err(NetemError::spec(spec, "segments", "no segment"));
    };
    if first.1 != 0.0 {
        return Err(NetemError::spec(
            spec,
            "segment 1 start",
            format!("the first segment must start at 0, not {}", first.1),
        ));
    }
    let mut prev = f64::NEG_INFINITY;
    for (i, (p, t)) in segments.iter().enumerate() {
        check_prob(spec, &format!("segment {} probability", i + 1), *p)?;
        if !t.is_finite() || *t <= prev {
            return Err(NetemError::spec(
                spec,
                format!("segment {} start", i + 1),
                format!("start {t} s must be finite and greater than the previous start"),
            ));
        }
        prev = *t;
    }
    Ok(())
}

impl FromStr for ChannelSpec {
    type Err = NetemError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let spec = s.trim();
        let (kind, args) = match spec.split_once(':') {
            Some((k, a)) => (k.trim(), Some(a)),
            None => (spec, None),
        };
        let need_args = |usage: &str| {
            args.filter(|a| !a.trim().is_empty()).ok_or_else(|| {
                NetemError::spec(s, "arguments", format!("missing, expected `{usage}`"))
            })
        };
        let parsed = match kind {
            "perfect" => {
                if args.is_some() {
                    return Err(NetemError::spec(s, "arguments", "`perfect` takes none"));
                }
                ChannelSpec::Perfect
            }
            "bernoulli" => ChannelSpec::Bernoulli {
                p: parse_prob(s, "p", need_args("bernoulli:P")?)?,
            },
            "piecewise" => {
                let mut segments = Vec::new();
                for (i, part) in need_args("piecewise:P@T0,P@T1,...")?.split(',').enumerate() {
                    let field = format!("segment {}", i + 1);
                    let (p, t) = part.split_once('@').ok_or_else(|| {
                        NetemError::spec(s, &field, format!("`{part}` is not of the form P@T"))
                    })?;
                    let p = parse_prob(s, &format!("{field} probability"), p)?;
                    let t: f64 = t.trim().parse().map_err(|_| {
                        NetemError::spec(
                            s,
                            format!("{field} start"),
                            format!("`{t}` is not a time in seconds"),
                        )
                    })?;
                    segments.push((p, t));
                }
                check_segments(s, &segments)?;
                ChannelSpec::Piecewise { segments }
            }
            "gilbert-elliott" => {
                let parts: Vec<&str> = need_args("gilbert-elliott:p,r,h,k")?.split(',').collect();
                if parts.len() != 4 {
                    return Err(NetemError::spec(
                        s,
                        "arguments",
                        format!("expected 4 values p,r,h,k, found {}", parts.len()),
                    ));
                }
                let spec = ChannelSpec::GilbertElliott {
                    p: parse_prob(s, "p", parts[0])?,
                    r: parse_prob(s, "r", parts[1])?,
                    h: parse_prob(s, "h", parts[2])?,
                    k: parse_prob(s, "k", parts[3])?,
                };
                spec.validate().map_err(|e| match e {
                    NetemError::Spec { field, reason, .. } => NetemError::spec(s, field, reason),
                    other => other,
                })?;
                spec
            }
            "trace" => {
                // The path is taken verbatim (not trimmed): file names may contain spaces.
                let path = args.unwrap_or("");
                if path.is_empty() {
                    return Err(NetemError::spec(
                        s,
                        "path",
                        "missing, expected `trace:PATH`",
                    ));
                }
                ChannelSpec::Trace {
                    path: PathBuf::from(path),
                }
            }
            other => {
                return Err(NetemError::spec(
                    s,
                    "kind",
                    format!(
                        "unknown channel `{other}`: expected perfect, bernoulli:P, \
                         piecewise:P@T0,P@T1,..., gilbert-elliott:p,r,h,k or trace:PATH"
                    ),
                ));
            }
        };
        Ok(parsed)
    }
}

impl fmt::Display for ChannelSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // `{}` on f64 prints the shortest text that parses back to the same value.
        match self {
            ChannelSpec::Perfect => f.write_str("perfect"),
            ChannelSpec::Bernoulli { p } => write!(f, "bernoulli:{p}"),
            ChannelSpec::Piecewise { segments } => {
                f.write_str("piecewise:")?;
                for (i, (p, t)) in segments.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    write!(f, "{p}@{t}")?;
                }
                Ok(())
            }
            ChannelSpec::GilbertElliott { p, r, h, k } => {
                write!(f, "gilbert-elliott:{p},{r},{h},{k}")
            }
            ChannelSpec::Trace { path } => write!(f, "trace:{}", path.display()),
        }
    }
}

// Scenario files carry specs in their textual form (`uplink = "bernoulli:0.6"`).
impl serde::Serialize for ChannelSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for ChannelSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Every packet arrives.
#[derive(Clone)]
struct Perfect;

impl ArrivalProcess for Perfect {
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        Some(Box::new(self.clone()))
    }

    fn next(&mut self) -> bool {
        true
    }
}

/// i.i.d. arrivals.
#[derive(Clone)]
struct Bernoulli {
    p: f64,
    rng: ChaCha8Rng,
}

impl ArrivalProcess for Bernoulli {
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        Some(Box::new(self.clone()))
    }

    fn next(&mut self) -> bool {
        // random() is in [0, 1): p = 1 always arrives, p = 0 never does.
        self.rng.random::<f64>() < self.p
    }
}

/// i.i.d. arrivals with a step-indexed schedule of probabilities.
#[derive(Clone)]
struct Piecewise {
    /// `(first step, probability)`, increasing first steps.
    schedule: Vec<(u64, f64)>,
    current: usize,
    step: u64,
    rng: ChaCha8Rng,
}

impl Piecewise {
    fn new(segments: &[(f64, f64)], period: f64, rng: ChaCha8Rng) -> Self {
        // A segment starts at the first step n with n * period >= start; the small
        // tolerance keeps a start of 0.1 s at step 20 for T = 5 ms despite rounding.
        let schedule = segments
            .iter()
            .map(|(p, t)| ((t / period - 1e-9).ceil().max(0.0) as u64, *p))
            .collect();
        Piecewise {
            schedule,
            current: 0,
            step: 0,
            rng,
        }
    }
}

impl ArrivalProcess for Piecewise {
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        Some(Box::new(self.clone()))
    }

    fn next(&mut self) -> bool {
        while self
            .schedule
            .get(self.current + 1)
            .is_some_and(|(start, _)| *start <= self.step)
        {
            self.current += 1;
        }
        self.step = self.step.saturating_add(1);
        let p = self.schedule.get(self.current).map_or(1.0, |s| s.1);
        self.rng.random::<f64>() < p
    }
}

/// Two-state Markov channel; it starts in its stationary distribution so that
/// statistics over any window are unbiased from step 0.
#[derive(Clone)]
struct GilbertElliott {
    p: f64,
    r: f64,
    h: f64,
    k: f64,
    bad: bool,
    rng: ChaCha8Rng,
}

impl GilbertElliott {
    fn new(p: f64, r: f64, h: f64, k: f64, mut rng: ChaCha8Rng) -> Self {
        let bad = rng.random::<f64>() < p / (p + r);
        GilbertElliott {
            p,
            r,
            h,
            k,
            bad,
            rng,
        }
    }
}

impl ArrivalProcess for GilbertElliott {
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        Some(Box::new(self.clone()))
    }

    fn next(&mut self) -> bool {
        let arrival = self.rng.random::<f64>() < if self.bad { self.h } else { self.k };
        let u = self.rng.random::<f64>();
        self.bad = if self.bad { u >= self.r } else { u < self.p };
        arrival
    }
}

/// Replays one column of a trace; past the end it repeats from the start, so that
/// a run longer than the recording keeps realistic (recorded) loss patterns.
#[derive(Clone)]
pub struct TraceReplay {
    flags: Vec<bool>,
    pos: usize,
}

impl TraceReplay {
    /// The column of `trace` for `link`: the column named after the link, or the only
    /// column of a single-link trace. `origin` only labels errors.
    pub fn from_trace(
        trace: &TraceFile,
        origin: impl Into<PathBuf>,
        link: Link,
        period: f64,
    ) -> Result<Self, NetemError> {
        let origin = origin.into();
        let use_err = |reason: String| NetemError::TraceUse {
            path: origin.clone(),
            reason,
        };
        check_period(period)?;
        if (trace.period - period).abs() > 1e-9 * period.max(trace.period) {
            return Err(use_err(format!(
                "trace period {} s differs from the loop period {} s",
                trace.period, period
            )));
        }
        let column = match trace.link_index(link.name()) {
            Some(i) => i,
            None if trace.links.len() == 1 => 0,
            None => {
                return Err(use_err(format!(
                    "no column `{}` (columns: {})",
                    link.name(),
                    trace.links.join(" ")
                )));
            }
        };
        let flags = trace.column(column);
        if flags.is_empty() {
            return Err(use_err("the trace has no rows".to_string()));
        }
        Ok(TraceReplay { flags, pos: 0 })
    }

    /// Length of one pass over the recording, in steps.
    pub fn len(&self) -> usize {
        self.flags.len()
    }

    /// Always false: an empty trace is refused at construction.
    pub fn is_empty(&self) -> bool {
        self.flags.is_empty()
    }
}

impl ArrivalProcess for TraceReplay {
    fn fork(&self) -> Option<Box<dyn ArrivalProcess>> {
        Some(Box::new(self.clone()))
    }

    fn next(&mut self) -> bool {
        let flag = self.flags.get(self.pos).copied().unwrap_or(false);
        self.pos += 1;
        if self.pos >= self.flags.len() {
            self.pos = 0;
        }
        flag
    }
}
