//! Desired references r_t, how they map to a controller's input, and the small text formats of
//! the command line and the configuration files (`step:5@1`, `piecewise:5@0;-9@20`,
//! `waypoints:0@0;5@2`, `ramp:5@0..2`, `5ms`). A profile read from a CSV of times and values
//! ([`Reference::from_csv`]) is one of the same variants, so its text form is what a daemon's
//! `[controller] reference` accepts.

use std::fmt;
use std::str::FromStr;

/// A desired reference trajectory, in tracked-output units (Segway: metres).
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// `step:A` or `step:A@T`: zero before time `at` (s), `value` from then on.
    Step {
        /// The value after the step, one entry per tracked output.
        value: Vec<f64>,
        /// Time of the step in seconds (0 = from the start).
        at: f64,
    },
    /// `const:A`: `value` at every step.
    Const {
        /// The constant value, one entry per tracked output.
        value: Vec<f64>,
    },
    /// `piecewise:V0@T0;V1@T1;...`: zero before T0, then V_k from T_k (s) until T_{k+1}.
    Piecewise {
        /// (time in s, value) in strictly increasing time.
        points: Vec<(f64, Vec<f64>)>,
    },
    /// `waypoints:V0@T0;V1@T1;...` (or `ramp:A@T0..T1`): linear between the points, V0
    /// before T0 and the last value after the last time.
    Waypoints {
        /// (time in s, value) in strictly increasing time.
        points: Vec<(f64, Vec<f64>)>,
    },
}

/// A reference, period or duration that does not parse; the message says which part and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{text}`: {reason}")]
pub struct ParseError {
    /// The text as given.
    pub text: String,
    /// Why it was rejected.
    pub reason: String,
}

impl ParseError {
    /// The process exit code this error calls for: 2, the text given is at fault.
    pub fn exit_code(&self) -> u8 {
        2
    }
}

fn parse_error(text: &str, reason: impl Into<String>) -> ParseError {
    ParseError {
        text: text.to_string(),
        reason: reason.into(),
    }
}

/// The step at which time `time` begins: the first n with n * period >= time. The tolerance keeps
/// 0.1 s at step 20 for T = 5 ms despite rounding (the same rule as netem's piecewise channel).
pub fn first_step_at(time: f64, period: f64) -> u64 {
    (time / period - 1e-9).ceil().max(0.0) as u64
}

impl Reference {
    /// Number of tracked outputs this reference addresses.
    pub fn dim(&self) -> usize {
        match self {
            Reference::Step { value, .. } | Reference::Const { value } => value.len(),
            Reference::Piecewise { points } | Reference::Waypoints { points } => {
                points.first().map_or(0, |(_, v)| v.len())
            }
        }
    }

    /// r_t at step `t` of a loop with period `period`.
    pub fn at_step(&self, t: u64, period: f64) -> Vec<f64> {
        match self {
            Reference::Const { value } => value.clone(),
            Reference::Step { value, at } => {
                if t >= first_step_at(*at, period) {
                    value.clone()
                } else {
                    vec![0.0; value.len()]
                }
            }
            Reference::Piecewise { points } => points
                .iter()
                .rev()
                .find(|(at, _)| t >= first_step_at(*at, period))
                .map_or_else(|| vec![0.0; self.dim()], |(_, v)| v.clone()),
            Reference::Waypoints { points } => waypoint_at(points, t as f64 * period),
        }
    }

    /// The step from which r_t keeps its final value (0 for `const` and `step:A`; the last
    /// point's step for a profile).
    pub fn settles_from_step(&self, period: f64) -> u64 {
        match self {
            Reference::Const { .. } => 0,
            Reference::Step { at, .. } => first_step_at(*at, period),
            Reference::Piecewise { points } | Reference::Waypoints { points } => points
                .last()
                .map_or(0, |(at, _)| first_step_at(*at, period)),
        }
    }

    /// A profile from CSV text: one row `time,value[,value...]` per point (times in s,
    /// strictly increasing; a first row that is not numeric is a header; `#` lines are
    /// comments). `linear` interpolates between the rows (waypoints), otherwise each value
    /// holds until the next row (piecewise-constant). `origin` names the text in errors.
    pub fn from_csv(text: &str, origin: &str, linear: bool) -> Result<Reference, ParseError> {
        let mut points: Vec<(f64, Vec<f64>)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let at = |reason: String| parse_error(origin, format!("line {}: {reason}", i + 1));
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let nums: Result<Vec<f64>, _> = cells.iter().map(|c| c.parse::<f64>()).collect();
            let nums = match nums {
                Ok(n) => n,
                Err(_) if points.is_empty() && i == first_content_line(text) => continue,
                Err(_) => return Err(at(format!("`{line}` is not `time,value[,value...]`"))),
            };
            if nums.len() < 2 {
                return Err(at(format!(
                    "`{line}`: expected a time and at least one value"
                )));
            }
            if let Some((_, v)) = points.first()
                && v.len() != nums.len() - 1
            {
                return Err(at(format!(
                    "{} value(s), the first row has {}",
                    nums.len() - 1,
                    v.len()
                )));
            }
            points.push((nums[0], nums[1..].to_vec()));
        }
        check_points(origin, &points)?;
        Ok(if linear {
            Reference::Waypoints { points }
        } else {
            Reference::Piecewise { points }
        })
    }
}

fn first_content_line(text: &str) -> usize {
    text.lines()
        .position(|l| {
            let l = l.trim();
            !l.is_empty() && !l.starts_with('#')
        })
        .unwrap_or(0)
}

/// The linear interpolation of `points` at `time`, held outside their span.
fn waypoint_at(points: &[(f64, Vec<f64>)], time: f64) -> Vec<f64> {
    let Some(k) = points.iter().position(|(at, _)| *at > time + 1e-12) else {
        return points.last().map(|(_, v)| v.clone()).unwrap_or_default();
    };
    if k == 0 {
        return points[0].1.clone();
    }
    let (t0, v0) = &points[k - 1];
    let (t1, v1) = &points[k];
    let a = ((time - t0) / (t1 - t0)).clamp(0.0, 1.0);
    v0.iter().zip(v1).map(|(x, y)| x + a * (y - x)).collect()
}

/// Times finite, >= 0 and strictly increasing, values of one dimension, finite, at least one.
fn check_points(text: &str, points: &[(f64, Vec<f64>)]) -> Result<(), ParseError> {
    if points.is_empty() {
        return Err(parse_error(text, "no points"));
    }
    let dim = points[0].1.len();
    for (k, (at, v)) in points.iter().enumerate() {
        if !(at.is_finite() && *at >= 0.0) {
            return Err(parse_error(
                text,
                format!("point {}: time {at} must be a finite time >= 0 s", k + 1),
            ));
        }
        if k > 0 && *at <= points[k - 1].0 {
            return Err(parse_error(
                text,
                format!(
                    "point {}: time {at} s is not after the previous point's {} s",
                    k + 1,
                    points[k - 1].0
                ),
            ));
        }
        if v.len() != dim {
            return Err(parse_error(
                text,
                format!("point {}: {} value(s), point 1 has {dim}", k + 1, v.len()),
            ));
        }
        if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
            return Err(parse_error(
                text,
                format!("point {}: value {bad} is not finite", k + 1),
            ));
        }
    }
    Ok(())
}

/// `V@T` with a time in seconds.
fn parse_point(text: &str, part: &str, k: usize) -> Result<(f64, Vec<f64>), ParseError> {
    let Some((v, t)) = part.rsplit_once('@') else {
        return Err(parse_error(
            text,
            format!("point {}: `{}` is not `VALUE@TIME`", k + 1, part.trim()),
        ));
    };
    let t = t.trim();
    let at: f64 = t.parse().map_err(|_| {
        parse_error(
            text,
            format!("point {}: time `{t}` is not a number of seconds", k + 1),
        )
    })?;
    Ok((at, parse_values(text, v)?))
}

fn parse_points(text: &str, args: &str) -> Result<Vec<(f64, Vec<f64>)>, ParseError> {
    let points = args
        .split(';')
        .enumerate()
        .map(|(k, p)| parse_point(text, p, k))
        .collect::<Result<Vec<_>, _>>()?;
    check_points(text, &points)?;
    Ok(points)
}

/// `ramp:A@T0..T1`: from 0 at T0 to A at T1.
fn parse_ramp(text: &str, args: &str) -> Result<Reference, ParseError> {
    let bad = || {
        parse_error(
            text,
            "expected `ramp:A@T0..T1` (A from 0 at T0 s to A at T1 s)",
        )
    };
    let (v, span) = args.rsplit_once('@').ok_or_else(bad)?;
    let (t0, t1) = span.split_once("..").ok_or_else(bad)?;
    let time = |t: &str| t.trim().parse::<f64>().map_err(|_| bad());
    let value = parse_values(text, v)?;
    let points = vec![(time(t0)?, vec![0.0; value.len()]), (time(t1)?, value)];
    check_points(text, &points)?;
    Ok(Reference::Waypoints { points })
}

fn parse_values(text: &str, part: &str) -> Result<Vec<f64>, ParseError> {
    let mut out = Vec::new();
    for (i, item) in part.split(',').enumerate() {
        let item = item.trim();
        let v: f64 = item
            .parse()
            .map_err(|_| parse_error(text, format!("value {}: `{item}` is not a number", i + 1)))?;
        if !v.is_finite() {
            return Err(parse_error(
                text,
                format!("value {}: `{item}` is not a finite number", i + 1),
            ));
        }
        out.push(v);
    }
    Ok(out)
}

impl FromStr for Reference {
    type Err = ParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let text = s.trim();
        let Some((kind, args)) = text.split_once(':') else {
            return Err(parse_error(s, EXPECTED));
        };
        match kind.trim() {
            "step" => {
                let (value, at) = match args.rsplit_once('@') {
                    Some((v, t)) => {
                        let t = t.trim();
                        let at: f64 = t.parse().map_err(|_| {
                            parse_error(s, format!("step time `{t}` is not a number of seconds"))
                        })?;
                        if !(at.is_finite() && at >= 0.0) {
                            return Err(parse_error(
                                s,
                                format!("step time `{t}` must be a finite time >= 0 s"),
                            ));
                        }
                        (parse_values(s, v)?, at)
                    }
                    None => (parse_values(s, args)?, 0.0),
                };
                Ok(Reference::Step { value, at })
            }
            "const" => Ok(Reference::Const {
                value: parse_values(s, args)?,
            }),
            "piecewise" => Ok(Reference::Piecewise {
                points: parse_points(s, args)?,
            }),
            "waypoints" => Ok(Reference::Waypoints {
                points: parse_points(s, args)?,
            }),
            "ramp" => parse_ramp(s, args),
            other => Err(parse_error(
                s,
                format!(
                    "unknown reference kind `{other}`: expected step, const, piecewise, waypoints or ramp{}",
                    did_you_mean(other, &["step", "const", "piecewise", "waypoints", "ramp"])
                ),
            )),
        }
    }
}

/// The forms a reference takes, for error messages and help.
pub const EXPECTED: &str = "expected `step:A`, `step:A@T`, `const:A`, `piecewise:A@T0;B@T1;...`, `waypoints:A@T0;B@T1;...` or `ramp:A@T0..T1`";

/// `" (did you mean `x`?)"` for the candidate closest to `given` by edit distance, when it is
/// within a third of its length; empty otherwise.
pub fn did_you_mean(given: &str, candidates: &[&str]) -> String {
    let best = candidates
        .iter()
        .map(|c| (edit_distance(given, c), *c))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, c)) if d > 0 && d <= c.len().div_ceil(3).max(1) => {
            format!(" (did you mean `{c}`?)")
        }
        _ => String::new(),
    }
}

/// Levenshtein distance over chars (the "did you mean" of every name the CLI takes).
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

fn join(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

fn join_points(points: &[(f64, Vec<f64>)]) -> String {
    points
        .iter()
        .map(|(at, v)| format!("{}@{at}", join(v)))
        .collect::<Vec<_>>()
        .join(";")
}

impl fmt::Display for Reference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reference::Step { value, at } if *at == 0.0 => write!(f, "step:{}", join(value)),
            Reference::Step { value, at } => write!(f, "step:{}@{at}", join(value)),
            Reference::Const { value } => write!(f, "const:{}", join(value)),
            Reference::Piecewise { points } => write!(f, "piecewise:{}", join_points(points)),
            Reference::Waypoints { points } => write!(f, "waypoints:{}", join_points(points)),
        }
    }
}

/// Parses a time in seconds: `5ms`, `0.005`, `0.01s`, `10 ms`, `8`. Positive and finite.
pub fn parse_seconds(s: &str) -> Result<f64, ParseError> {
    let text = s.trim();
    let (number, scale) = if let Some(n) = text.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = text.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = text.strip_suffix('s') {
        (n, 1.0)
    } else {
        (text, 1.0)
    };
    let v: f64 = number
        .trim()
        .parse()
        .map_err(|_| parse_error(s, "expected a time such as `5ms`, `0.005`, `0.01s`"))?;
    let secs = v * scale;
    if !(secs.is_finite() && secs > 0.0) {
        return Err(parse_error(
            s,
            "must be a positive finite time such as `5ms`, `0.005`, `0.01s`",
        ));
    }
    Ok(secs)
}

/// How a reference in tracked-output units becomes what a controller is handed.
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceMap {
    /// As is (MPC family: it tracks the output target itself).
    Identity,
    /// Multiplied by this matrix (RG family: the input whose equilibrium has C_out x = r).
    Matrix(nalgebra::DMatrix<f64>),
}

impl ReferenceMap {
    /// The map a controller family needs on `model`; `Err` says why the RG family cannot track.
    pub fn for_family(family: crate::Family, model: &plant::LinearModel) -> Result<Self, String> {
        match family {
            crate::Family::Mpc => Ok(ReferenceMap::Identity),
            crate::Family::ReferenceGovernor => model
                .tracking_gain()
                .and_then(|g| g.pseudo_inverse(1e-12).ok())
                .filter(|m| m.iter().all(|v| v.is_finite()))
                .map(ReferenceMap::Matrix)
                .ok_or_else(|| {
                    format!(
                        "plant `{}` has no steady-state gain from input to tracked output",
                        model.name
                    )
                }),
        }
    }

    /// The controller's reference for the tracked-output reference `r`.
    pub fn apply(&self, r: &[f64]) -> Vec<f64> {
        match self {
            ReferenceMap::Identity => r.to_vec(),
            ReferenceMap::Matrix(m) => (m * nalgebra::DVector::from_column_slice(r))
                .as_slice()
                .to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_references() {
        assert_eq!(
            "step:5".parse::<Reference>().unwrap(),
            Reference::Step {
                value: vec![5.0],
                at: 0.0
            }
        );
        assert_eq!(
            "step:1,-2@0.5".parse::<Reference>().unwrap(),
            Reference::Step {
                value: vec![1.0, -2.0],
                at: 0.5
            }
        );
        assert_eq!(
            "const:3".parse::<Reference>().unwrap(),
            Reference::Const { value: vec![3.0] }
        );
        for r in ["step:5", "step:1,-2@0.5", "const:3"] {
            assert_eq!(r.parse::<Reference>().unwrap().to_string(), r);
        }
    }

    #[test]
    fn rejects_bad_references() {
        for bad in [
            "5",
            "step:",
            "step:x",
            "step:nan",
            "step:inf",
            "step:1@-1",
            "step:1@nan",
            "ramp:1",
            "const:1,,2",
        ] {
            let e = bad.parse::<Reference>().unwrap_err();
            assert!(e.to_string().contains(bad.trim()), "{e}");
        }
        assert!(
            "step:NaN"
                .parse::<Reference>()
                .unwrap_err()
                .reason
                .contains("finite")
        );
    }

    #[test]
    fn step_switches_on_its_step() {
        let r: Reference = "step:2@0.1".parse().unwrap();
        assert_eq!(r.at_step(19, 0.005), vec![0.0]);
        assert_eq!(r.at_step(20, 0.005), vec![2.0]);
        assert_eq!(r.settles_from_step(0.005), 20);
        assert_eq!(r.settles_from_step(0.01), 10);
    }

    #[test]
    fn parses_seconds() {
        let close = |a: f64, b: f64| (a - b).abs() < 1e-15;
        assert!(close(parse_seconds("5ms").unwrap(), 0.005));
        assert!(close(parse_seconds("0.005").unwrap(), 0.005));
        assert!(close(parse_seconds("10ms").unwrap(), 0.01));
        assert!(close(parse_seconds("0.01s").unwrap(), 0.01));
        assert!(close(parse_seconds(" 8 s").unwrap(), 8.0));
        for bad in ["", "ms", "-5ms", "0", "nan", "inf", "5 min", "1e400"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn profiles_parse_round_trip_and_follow_their_points() {
        let p: Reference = "piecewise:5@0;-9@20;9@40;4@60".parse().unwrap();
        assert_eq!(p.to_string(), "piecewise:5@0;-9@20;9@40;4@60");
        assert_eq!(p.to_string().parse::<Reference>().unwrap(), p);
        assert_eq!(p.at_step(0, 1.0), vec![5.0]);
        assert_eq!(p.at_step(19, 1.0), vec![5.0]);
        assert_eq!(p.at_step(20, 1.0), vec![-9.0]);
        assert_eq!(p.at_step(59, 1.0), vec![9.0]);
        assert_eq!(p.at_step(1000, 1.0), vec![4.0]);
        assert_eq!(p.settles_from_step(1.0), 60);
        let late: Reference = "piecewise:1@2".parse().unwrap();
        assert_eq!(late.at_step(1, 1.0), vec![0.0]);

        let w: Reference = "waypoints:0,1@0;2,3@2".parse().unwrap();
        assert_eq!(w.dim(), 2);
        assert_eq!(w.at_step(1, 1.0), vec![1.0, 2.0]);
        assert_eq!(w.at_step(5, 1.0), vec![2.0, 3.0]);
        assert_eq!(w.to_string().parse::<Reference>().unwrap(), w);

        let r: Reference = "ramp:5@1..3".parse().unwrap();
        // Independent of the interpolation code: 5 * (t - 1) / 2 inside the span.
        for t in 0..6u64 {
            let want = (5.0 * (t as f64 - 1.0) / 2.0).clamp(0.0, 5.0);
            assert!((r.at_step(t, 1.0)[0] - want).abs() < 1e-12, "t = {t}");
        }
        assert_eq!(r.settles_from_step(0.5), 6);
    }

    #[test]
    fn bad_profiles_say_which_point() {
        for (bad, says) in [
            ("piecewise:1@1;2@1", "point 2"),
            ("piecewise:1@0;2", "point 2"),
            ("waypoints:1@0;2,3@1", "point 2"),
            ("piecewise:1@-1", "point 1"),
            ("ramp:5@3", "ramp:A@T0..T1"),
            ("ramp:5@3..1", "point 2"),
            ("stpe:1", "did you mean `step`"),
        ] {
            let e = bad.parse::<Reference>().unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn csv_profiles_read_with_or_without_a_header() {
        let text = "# a profile\ntime,position\n0,5\n20,-9\n40,9\n60,4\n";
        let r = Reference::from_csv(text, "p.csv", false).unwrap();
        assert_eq!(r, "piecewise:5@0;-9@20;9@40;4@60".parse().unwrap());
        let r = Reference::from_csv("0,0\n2,4\n", "p.csv", true).unwrap();
        assert_eq!(r.at_step(1, 1.0), vec![2.0]);
        let e = Reference::from_csv("t,v\n0,1\nx,2\n", "p.csv", false).unwrap_err();
        assert!(
            e.to_string().contains("p.csv") && e.to_string().contains("line 3"),
            "{e}"
        );
        let e = Reference::from_csv("0,1\n1,2,3\n", "p.csv", false).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        assert!(Reference::from_csv("t,v\n", "p.csv", false).is_err());
    }

    #[test]
    fn did_you_mean_picks_a_close_name_only() {
        assert_eq!(
            did_you_mean("rg-r", &["rg-rr", "none"]),
            " (did you mean `rg-rr`?)"
        );
        assert_eq!(did_you_mean("zzzzzz", &["rg-rr", "none"]), "");
        assert_eq!(did_you_mean("none", &["none"]), "");
    }
}
