//! Desired references r_t, how they map to a controller's input, and the small text formats of
//! the command line and the configuration files (`step:5@1`, `5ms`).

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
        }
    }

    /// The step from which r_t keeps its final value (0 for `const` and `step:A`).
    pub fn settles_from_step(&self, period: f64) -> u64 {
        match self {
            Reference::Const { .. } => 0,
            Reference::Step { at, .. } => first_step_at(*at, period),
        }
    }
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
            return Err(parse_error(s, "expected `step:A`, `step:A@T` or `const:A`"));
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
            other => Err(parse_error(
                s,
                format!("unknown reference kind `{other}`: expected `step` or `const`"),
            )),
        }
    }
}

fn join(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

impl fmt::Display for Reference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reference::Step { value, at } if *at == 0.0 => write!(f, "step:{}", join(value)),
            Reference::Step { value, at } => write!(f, "step:{}@{at}", join(value)),
            Reference::Const { value } => write!(f, "const:{}", join(value)),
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
        return Err(parse_error(s, "must be a positive finite time"));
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
}
