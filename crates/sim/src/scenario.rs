//! Scenario files: one TOML that holds a whole experiment of `safeloop sim --scenario`
//! (plant, controller and its parameters, reference profile, x0, disturbance, channels per
//! link, duration, seeds). Paths inside (plant file, reference CSV, trace files) are relative
//! to the scenario's directory. The caller parses the TOML (with the file:line:col errors of
//! the daemons' configuration files); [`Scenario::resolve`] checks the values, naming the key.
//!
//! ```toml
//! description = "double integrator, N = 10"    # optional, printed nowhere but the file
//! duration = "80s"          # or a number of seconds
//! period = "1s"             # optional: the plant's own
//! seed = 1                  # run k uses seed + k
//! runs = 1
//! x0 = [1.0, 2.0]           # optional: at rest
//! u0 = [0.0]                # optional: zero
//! disturbance = "none"      # none | uniform | vertices
//!
//! [plant]
//! file = "plant.toml"       # a model file (format: `plant::file`), or: builtin = "segway"
//!
//! [controller]
//! kind = "mpc-tracking"     # none | rg-event | rg-rr | rg-au | mpc-tracking | networked-mpc
//! horizon = 10              # MPC horizon N
//! terminal = "moas"         # moas | steady-state (MPC for Tracking)
//! Q = [1.0, 1.0]            # MPC stage weights diag(Q), diag(R) (default: the plant's own)
//! R = [1.0]
//! steady_state_margin = 0.01  # epsilon of eq. 3.13 (RG) and eq. 4.13 (MPC for Tracking)
//! constraint_margin = 0.0     # relative tightening of the MPC's limits, in [0, 1)
//! max_blackout = 1000         # longest downlink blackout the governor plans for (steps)
//! tau = 30                    # Networked MPC fictitious delay (steps)
//!
//! [reference]               # exactly one of spec, piecewise, waypoints, csv
//! piecewise = [[0, 5], [20, -9], [40, 9], [60, 4]]   # [time s, value...]: held until the next
//! # spec = "step:5@1"        # any text form of `governor::reference`
//! # waypoints = [[0, 0], [2, 5]]                     # linear between the points
//! # csv = "profile.csv"      # time,value... rows; interpolation = "hold" (default) | "linear"
//!
//! [channel]                 # both (default perfect), or per link
//! uplink = "trace:arrivals.trace"
//! downlink = "trace:arrivals.trace"
//! ```

use std::path::{Path, PathBuf};

use governor::mpc::Terminal;
use governor::reference::Reference;
use netem::channel::ChannelSpec;
use serde::Deserialize;

use crate::catalogue::{ControllerKind, ControllerOptions, MpcWeights};
use crate::config::resolve_relative;
use crate::run::SimConfig;

/// A number of seconds, or a time with a unit (`"80s"`, `"5ms"`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Seconds {
    /// Seconds.
    Number(f64),
    /// Text for [`governor::reference::parse_seconds`].
    Text(String),
}

/// `[plant]`: a builtin or a model file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// Builtin name: segway, segway-nonlinear, double-integrator.
    pub builtin: Option<String>,
    /// A model file `*.toml`, relative to the scenario.
    pub file: Option<String>,
}

/// `[controller]`: the kind and the parameters of its design.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerPart {
    /// The kind.
    pub kind: ControllerKind,
    /// MPC horizon N.
    pub horizon: Option<usize>,
    /// MPC for Tracking terminal condition.
    pub terminal: Option<Terminal>,
    /// diag(Q) of the MPC stage cost.
    #[serde(rename = "Q")]
    pub q: Option<Vec<f64>>,
    /// diag(R) of the MPC stage cost.
    #[serde(rename = "R")]
    pub r: Option<Vec<f64>>,
    /// Steady-state margin epsilon in (0, 1) (eq. 3.13, eq. 4.13).
    pub steady_state_margin: Option<f64>,
    /// Relative tightening of the MPC's constraints in [0, 1).
    pub constraint_margin: Option<f64>,
    /// Longest downlink blackout the governor plans for (steps).
    pub max_blackout: Option<usize>,
    /// Exactly computed blackout lengths of Õ∞(i).
    pub exact_blackouts: Option<usize>,
    /// Networked MPC fictitious delay τ (steps).
    pub tau: Option<usize>,
    /// The RG family's model-mismatch margin: `auto`, `none` or a factor.
    pub model_margin: Option<crate::mismatch::ModelMargin>,
}

/// How a CSV profile is read between its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// Each value holds until the next row (piecewise-constant).
    #[default]
    Hold,
    /// Linear between rows (waypoints).
    Linear,
}

/// `[reference]`: exactly one of the forms.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferencePart {
    /// A text form (`step:5@1`, `ramp:5@0..2`, ...).
    pub spec: Option<String>,
    /// `[time, value...]` rows, each value held until the next.
    pub piecewise: Option<Vec<Vec<f64>>>,
    /// `[time, value...]` rows, linear between them.
    pub waypoints: Option<Vec<Vec<f64>>>,
    /// A CSV of `time,value...` rows, relative to the scenario.
    pub csv: Option<String>,
    /// How the CSV is read between rows.
    pub interpolation: Option<Interpolation>,
}

/// `[channel]`: both links, or each.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelPart {
    /// Both links (default `perfect`).
    pub both: Option<String>,
    /// The uplink (controller to plant); overrides `both`.
    pub uplink: Option<String>,
    /// The downlink (plant to controller); overrides `both`.
    pub downlink: Option<String>,
}

/// A scenario file as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// What the scenario is (free text).
    pub description: Option<String>,
    /// Simulated time.
    pub duration: Option<Seconds>,
    /// Sampling period (the plant's own when left out).
    pub period: Option<Seconds>,
    /// Seed of run 0.
    pub seed: Option<u64>,
    /// Number of runs.
    pub runs: Option<u64>,
    /// Initial state.
    pub x0: Option<Vec<f64>>,
    /// Initial input.
    pub u0: Option<Vec<f64>>,
    /// none | uniform | vertices.
    pub disturbance: Option<String>,
    /// The plant.
    pub plant: PlantSection,
    /// The controller.
    pub controller: ControllerPart,
    /// The reference.
    pub reference: ReferencePart,
    /// The channels.
    #[serde(default)]
    pub channel: ChannelPart,
}

/// A scenario value that cannot be used: the file, the dotted key and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: key `{key}`: {reason}", file.display())]
pub struct ScenarioError {
    /// The scenario file.
    pub file: PathBuf,
    /// The dotted key (`controller.horizon`).
    pub key: String,
    /// Why.
    pub reason: String,
}

impl ScenarioError {
    /// Always 2: a scenario value is the input's fault.
    pub fn exit_code(&self) -> u8 {
        2
    }
}

/// A resolved scenario: the run configuration and the number of runs.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// What `safeloop sim` runs.
    pub config: SimConfig,
    /// Number of runs.
    pub runs: u64,
}

fn points(rows: &[Vec<f64>]) -> Vec<(f64, Vec<f64>)> {
    rows.iter()
        .map(|r| {
            (
                r.first().copied().unwrap_or(f64::NAN),
                r.iter().skip(1).copied().collect(),
            )
        })
        .collect()
}

/// `[time, value...]` rows as the text form, so the reference is checked by its parser and
/// round-trips through a daemon's `[controller] reference`.
fn rows_spec(kind: &str, rows: &[Vec<f64>]) -> Result<String, String> {
    if let Some(i) = rows.iter().position(|r| r.len() < 2) {
        return Err(format!("row {}: expected [time, value...]", i + 1));
    }
    let body = points(rows)
        .iter()
        .map(|(t, v)| {
            let v: Vec<String> = v.iter().map(f64::to_string).collect();
            format!("{}@{t}", v.join(","))
        })
        .collect::<Vec<_>>()
        .join(";");
    Ok(format!("{kind}:{body}"))
}

impl Scenario {
    /// Checks every value and builds the run configuration; `origin` (the scenario file)
    /// anchors relative paths and names the file in errors.
    pub fn resolve(&self, origin: &Path) -> Result<Resolved, ScenarioError> {
        let err = |key: &str, reason: String| ScenarioError {
            file: origin.to_owned(),
            key: key.to_string(),
            reason,
        };
        let path_of = |p: &str| resolve_relative(origin, Path::new(p)).display().to_string();
        let plant = match (&self.plant.builtin, &self.plant.file) {
            (Some(b), None) => b.clone(),
            (None, Some(f)) if plant::file::is_model_file(f) => path_of(f),
            (None, Some(f)) => return Err(err("plant.file", format!("`{f}` is not a `*.toml`"))),
            _ => {
                return Err(err(
                    "plant",
                    "expected exactly one of `builtin` and `file`".into(),
                ));
            }
        };
        let reference = self.reference(origin, &path_of)?;
        let channel = |key: &str, spec: &Option<String>| -> Result<Option<ChannelSpec>, _> {
            let Some(spec) = spec else { return Ok(None) };
            let parsed: ChannelSpec = spec.parse().map_err(|e| err(key, format!("{e}")))?;
            Ok(Some(match parsed {
                ChannelSpec::Trace { path } => ChannelSpec::Trace {
                    path: resolve_relative(origin, &path),
                },
                other => other,
            }))
        };
        let both = channel("channel.both", &self.channel.both)?.unwrap_or(ChannelSpec::Perfect);
        let c = &self.controller;
        let mut cfg = SimConfig::new(&plant, c.kind, reference, both.clone());
        cfg.uplink = channel("channel.uplink", &self.channel.uplink)?.unwrap_or(both.clone());
        cfg.downlink = channel("channel.downlink", &self.channel.downlink)?.unwrap_or(both);
        let seconds = |key: &str, s: &Seconds| -> Result<f64, ScenarioError> {
            let v = match s {
                Seconds::Number(v) => *v,
                Seconds::Text(t) => {
                    governor::reference::parse_seconds(t).map_err(|e| err(key, e.to_string()))?
                }
            };
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(err(key, format!("{v} is not a positive finite time")))
            }
        };
        if let Some(d) = &self.duration {
            cfg.duration = seconds("duration", d)?;
        }
        cfg.period = self
            .period
            .as_ref()
            .map(|p| seconds("period", p))
            .transpose()?;
        cfg.seed = self.seed.unwrap_or(1);
        if let Some(mode) = &self.disturbance {
            cfg.disturbance = mode.parse().map_err(|e: String| err("disturbance", e))?;
        }
        cfg.x0 = self.x0.clone();
        cfg.u0 = self.u0.clone();
        let d = ControllerOptions::default();
        let weights = match (&c.q, &c.r) {
            (None, None) => None,
            (q, r) => {
                let model = cfg.model().map_err(|e| err("plant", format!("{e}")))?;
                Some(MpcWeights {
                    q: q.clone().unwrap_or_else(|| vec![1.0; model.n()]),
                    r: r.clone().unwrap_or_else(|| vec![1.0; model.m()]),
                })
            }
        };
        cfg.options = ControllerOptions {
            max_blackout: c.max_blackout.unwrap_or(d.max_blackout),
            epsilon: c.steady_state_margin.unwrap_or(d.epsilon),
            exact_blackouts: c.exact_blackouts.unwrap_or(d.exact_blackouts),
            horizon: c.horizon.unwrap_or(d.horizon),
            terminal: c.terminal.unwrap_or(d.terminal),
            tau: c.tau.unwrap_or(d.tau),
            margin: c.constraint_margin.unwrap_or(d.margin),
            model_margin: c.model_margin.unwrap_or(d.model_margin),
            weights,
            ..d
        };
        if cfg.options.terminal == Terminal::None {
            return Err(err(
                "controller.terminal",
                "none is not a terminal condition of MPC for Tracking: expected moas or steady-state"
                    .into(),
            ));
        }
        let runs = self.runs.unwrap_or(1);
        if !(1..=1_000_000).contains(&runs) {
            return Err(err("runs", format!("{runs} is not in 1..=1000000")));
        }
        // The plant is read here so that a reference or x0 of the wrong size names its key.
        let model = cfg.model().map_err(|e| {
            let key = if self.plant.file.is_some() {
                "plant.file"
            } else {
                "plant.builtin"
            };
            err(key, e.to_string())
        })?;
        let tracked = model.c_out.nrows();
        if cfg.reference.dim() != tracked {
            return Err(err(
                "reference",
                format!(
                    "{} value(s), plant `{}` tracks {tracked} output(s)",
                    cfg.reference.dim(),
                    model.name
                ),
            ));
        }
        for (key, v, len) in [("x0", &cfg.x0, model.n()), ("u0", &cfg.u0, model.m())] {
            if let Some(v) = v
                && (v.len() != len || v.iter().any(|x| !x.is_finite()))
            {
                return Err(err(
                    key,
                    format!("expected {len} finite numbers, got {v:?}"),
                ));
            }
        }
        cfg.validate().map_err(|e| match e {
            crate::SimError::Param { field, reason } => err(&scenario_key(field), reason),
            other => err("controller", other.to_string()),
        })?;
        Ok(Resolved { config: cfg, runs })
    }

    fn reference(
        &self,
        origin: &Path,
        path_of: &dyn Fn(&str) -> String,
    ) -> Result<Reference, ScenarioError> {
        let err = |key: &str, reason: String| ScenarioError {
            file: origin.to_owned(),
            key: key.to_string(),
            reason,
        };
        let r = &self.reference;
        let given = [
            r.spec.is_some(),
            r.piecewise.is_some(),
            r.waypoints.is_some(),
            r.csv.is_some(),
        ];
        if given.iter().filter(|g| **g).count() != 1 {
            return Err(err(
                "reference",
                "expected exactly one of `spec`, `piecewise`, `waypoints`, `csv`".into(),
            ));
        }
        if r.interpolation.is_some() && r.csv.is_none() {
            return Err(err(
                "reference.interpolation",
                "only a `csv` profile takes an interpolation".into(),
            ));
        }
        let parse = |key: &str, text: &str| {
            text.parse::<Reference>()
                .map_err(|e| err(key, e.to_string()))
        };
        if let Some(spec) = &r.spec {
            return parse("reference.spec", spec);
        }
        if let Some(rows) = &r.piecewise {
            let spec = rows_spec("piecewise", rows).map_err(|e| err("reference.piecewise", e))?;
            return parse("reference.piecewise", &spec);
        }
        if let Some(rows) = &r.waypoints {
            let spec = rows_spec("waypoints", rows).map_err(|e| err("reference.waypoints", e))?;
            return parse("reference.waypoints", &spec);
        }
        let csv = r.csv.as_deref().unwrap_or_default();
        let path = path_of(csv);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| err("reference.csv", format!("{path}: cannot read: {e}")))?;
        let linear = r.interpolation.unwrap_or_default() == Interpolation::Linear;
        Reference::from_csv(&text, &path, linear).map_err(|e| err("reference.csv", e.to_string()))
    }
}

/// The scenario key of a setting the simulator names by its command-line flag.
fn scenario_key(flag: &str) -> String {
    match flag {
        "epsilon" => "controller.steady_state_margin".into(),
        "margin" => "controller.constraint_margin".into(),
        "max-blackout" => "controller.max_blackout".into(),
        "model-margin" => "controller.model_margin".into(),
        "weights" => "controller.Q".into(),
        "horizon" | "tau" | "terminal" => format!("controller.{flag}"),
        other => other.replace('-', "_"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(text: &str) -> Scenario {
        toml::from_str(text).unwrap()
    }

    const BASE: &str = "[plant]\nbuiltin = \"double-integrator\"\n[controller]\nkind = \"rg-rr\"\n[reference]\nspec = \"step:1\"\n";

    #[test]
    fn a_minimal_scenario_takes_the_defaults() {
        let r = scenario(BASE).resolve(Path::new("dir/s.toml")).unwrap();
        assert_eq!(r.runs, 1);
        assert_eq!(r.config.duration, 6.0);
        assert_eq!(r.config.plant, "double-integrator");
        assert_eq!(r.config.options, ControllerOptions::default());
    }

    #[test]
    fn paths_are_relative_to_the_scenario_and_rows_become_profiles() {
        let text = "duration = \"2s\"\nx0 = [1.0, 2.0]\n[plant]\nbuiltin = \"double-integrator\"\n[controller]\nkind = \"mpc-tracking\"\nhorizon = 10\nsteady_state_margin = 0.05\n[reference]\npiecewise = [[0, 5], [1, -9]]\n[channel]\nuplink = \"trace:a.trace\"\n";
        let s = scenario(text);
        let r = s.resolve(Path::new("dir/s.toml")).unwrap();
        assert_eq!(r.config.plant, "double-integrator");
        assert_eq!(r.config.uplink.to_string(), "trace:dir/a.trace");
        assert_eq!(r.config.downlink, ChannelSpec::Perfect);
        assert_eq!(r.config.x0, Some(vec![1.0, 2.0]));
        assert_eq!(
            (r.config.options.horizon, r.config.options.epsilon),
            (10, 0.05)
        );
        assert_eq!(r.config.duration, 2.0);
        let p = points(s.reference.piecewise.as_ref().unwrap());
        assert_eq!(p, vec![(0.0, vec![5.0]), (1.0, vec![-9.0])]);
        let reference = s
            .reference(Path::new("dir/s.toml"), &|p| p.to_string())
            .unwrap();
        assert_eq!(reference.to_string(), "piecewise:5@0;-9@1");
    }

    #[test]
    fn errors_name_the_key() {
        for (edit, key) in [
            (
                BASE.replace("spec = \"step:1\"", "spec = \"stp:1\""),
                "reference.spec",
            ),
            (format!("{BASE}waypoints = [[0, 1]]\n"), "reference"),
            (format!("duration = \"-1s\"\n{BASE}"), "duration"),
            (format!("runs = 0\n{BASE}"), "runs"),
            (
                format!("disturbance = \"sometimes\"\n{BASE}"),
                "disturbance",
            ),
            (
                BASE.replace(
                    "kind = \"rg-rr\"",
                    "kind = \"rg-rr\"\nsteady_state_margin = 0",
                ),
                "controller.steady_state_margin",
            ),
            (
                BASE.replace("builtin = \"double-integrator\"", "file = \"x.json\""),
                "plant.file",
            ),
            (
                format!("{BASE}[channel]\nboth = \"bernoulli:2\"\n"),
                "channel.both",
            ),
            (
                BASE.replace("builtin = \"double-integrator\"", "file = \"missing.toml\""),
                "plant.file",
            ),
            (BASE.replace("step:1", "step:1,2"), "reference"),
            (format!("x0 = [1.0]\n{BASE}"), "x0"),
        ] {
            let e = scenario(&edit).resolve(Path::new("s.toml")).unwrap_err();
            assert_eq!(e.key, key, "{edit}: {e}");
            assert!(e.to_string().starts_with("s.toml: key `"), "{e}");
        }
    }
}
