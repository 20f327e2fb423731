//! The typed run configuration: the `[controller]` section that the controller daemon reads,
//! `safeloop setup` writes, a log carries for its replay and `safeloop sim` builds from its
//! flags, and [`Design`], what it resolves to (model, settings, reference map) with an error
//! that names the key at fault.

use std::path::{Path, PathBuf};

use governor::mpc::Terminal;
use governor::reference::{ParseError, Reference, ReferenceMap};
use plant::LinearModel;
use serde::{Deserialize, Serialize};

use crate::catalogue::{ControllerKind, ControllerOptions, MpcWeights};

/// The log metadata key holding the `[controller]` section (plant resolved) as JSON: replay
/// rebuilds the controller from it.
pub const META_SECTION: &str = "controller_section";

/// The log metadata key holding the period in seconds, printed to round-trip exactly.
pub const META_PERIOD: &str = "period_s";

/// The log metadata key holding the actuator's spec as JSON: replay rebuilds the actuator.
pub const META_SPEC: &str = "actuator_spec";

/// `[controller]`: which controller, for which plant, tracking what, tuned how. Keys left out
/// take the defaults of [`ControllerOptions`].
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// The controller kind (`rg-rr`, `mpc-tracking`, ...).
    pub name: ControllerKind,
    /// Builtin plant name or model file (`*.toml`, relative to the configuration file).
    pub plant: String,
    /// Reference spec (`step:5`, `step:5@1`, `const:0`), tracked-output units, time from the
    /// actuator's step 0.
    pub reference: String,
    /// Longest downlink blackout handled (RG).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_blackout: Option<usize>,
    /// Steady-state margin epsilon in (0, 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epsilon: Option<f64>,
    /// Exactly computed blackout lengths of Õ∞(i) (RG).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_blackouts: Option<usize>,
    /// MPC horizon N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<usize>,
    /// MPC for Tracking terminal condition: moas | steady-state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub terminal: Option<Terminal>,
    /// Networked MPC fictitious delay τ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<usize>,
    /// MPC relative constraint margin in [0, 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    /// The RG family's model-mismatch margin: `none` (the default), `auto` or a factor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_margin: Option<crate::mismatch::ModelMargin>,
}

/// A `[controller]` key whose value cannot be used, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct FieldError {
    /// The key, dotted (`controller.reference`, `loop.period_ms`).
    pub field: &'static str,
    /// Why.
    pub reason: String,
}

impl FieldError {
    /// Always 2: a value in a configuration is the input's fault.
    pub fn exit_code(&self) -> u8 {
        2
    }
}

fn field(field: &'static str, reason: impl Into<String>) -> FieldError {
    FieldError {
        field,
        reason: reason.into(),
    }
}

/// What a controller is built from, once its section is checked: also what a replay rebuilds
/// from a log's metadata.
#[derive(Debug, Clone)]
pub struct Design {
    /// The section with `plant` resolved (a model file's path made absolute).
    pub section: ControllerSection,
    /// The period in seconds (exactly the value the model was built with).
    pub period_s: f64,
    /// The design model at that period, in the kind's plant loop.
    pub model: LinearModel,
    /// The settings, validated for the kind.
    pub options: ControllerOptions,
    /// The reference.
    pub reference: Reference,
    /// Output units to controller units.
    pub map: ReferenceMap,
}

/// `p` against the directory of the file `origin` (as given when `p` is absolute).
pub fn resolve_relative(origin: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        return p.to_owned();
    }
    match origin.parent() {
        Some(dir) => dir.join(p),
        None => p.to_owned(),
    }
}

/// A model file named by `plant` made absolute (relative to `origin`'s directory); a builtin
/// name as it is.
pub fn resolve_plant(plant: &str, origin: &Path) -> String {
    if plant::file::is_model_file(plant) {
        let path = resolve_relative(origin, Path::new(plant));
        std::path::absolute(&path)
            .unwrap_or(path)
            .display()
            .to_string()
    } else {
        plant.to_string()
    }
}

/// The MPC weights a plant comes with: a builtin's own (the Segway's of thesis 4.6-4.7, by
/// the builtin name), a model file's `Q` and `R` keys; `None` (identity) otherwise. A file that
/// cannot be read gives `None` here: reading its model reports why.
pub fn plant_weights(plant: &str) -> Option<MpcWeights> {
    if plant::file::is_model_file(plant) {
        return plant::file::read_weights(Path::new(plant))
            .ok()
            .flatten()
            .map(|w| MpcWeights { q: w.q, r: w.r });
    }
    MpcWeights::for_builtin(plant)
}

impl ControllerSection {
    /// The section of a loop built from `options` (every key written out).
    pub fn from_options(
        kind: ControllerKind,
        plant: &str,
        reference: &Reference,
        o: &ControllerOptions,
    ) -> Self {
        ControllerSection {
            name: kind,
            plant: plant.to_string(),
            reference: reference.to_string(),
            max_blackout: Some(o.max_blackout),
            epsilon: Some(o.epsilon),
            exact_blackouts: Some(o.exact_blackouts),
            horizon: Some(o.horizon),
            terminal: Some(o.terminal),
            tau: Some(o.tau),
            margin: Some(o.margin),
            model_margin: Some(o.model_margin),
        }
    }

    /// The settings the section asks for, defaults filled in and the plant's own MPC weights.
    pub fn options(&self) -> ControllerOptions {
        let d = ControllerOptions::default();
        ControllerOptions {
            max_blackout: self.max_blackout.unwrap_or(d.max_blackout),
            epsilon: self.epsilon.unwrap_or(d.epsilon),
            exact_blackouts: self.exact_blackouts.unwrap_or(d.exact_blackouts),
            horizon: self.horizon.unwrap_or(d.horizon),
            terminal: self.terminal.unwrap_or(d.terminal),
            tau: self.tau.unwrap_or(d.tau),
            margin: self.margin.unwrap_or(d.margin),
            model_margin: self.model_margin.unwrap_or(d.model_margin),
            weights: plant_weights(&self.plant),
            ..d
        }
    }

    /// Checks the section for a loop of period `period_s` seconds; `origin` (the configuration
    /// file) anchors a relative model path. Every error names its key.
    pub fn resolve(&self, period_s: f64, origin: &Path) -> Result<Design, FieldError> {
        // The daemons count time in nanoseconds: a period must be at least a microsecond.
        if !(period_s.is_finite() && (1e-6..=10.0).contains(&period_s)) {
            return Err(field(
                "loop.period_ms",
                format!("{} ms is not in [0.001, 10000]", period_s * 1e3),
            ));
        }
        let kind = self.name;
        if self.terminal == Some(Terminal::None) {
            return Err(field(
                "controller.terminal",
                "none is not a terminal condition of MPC for Tracking: expected moas or steady-state",
            ));
        }
        let plant_name = resolve_plant(&self.plant, origin);
        let model = plant::builtin::model(&plant_name, kind.plant_loop(), Some(period_s))
            .map_err(|e| field("controller.plant", e.to_string()))?;
        let reference: Reference = self
            .reference
            .parse()
            .map_err(|e: ParseError| field("controller.reference", e.to_string()))?;
        if reference.dim() != model.c_out.nrows() {
            return Err(field(
                "controller.reference",
                format!(
                    "{} value(s), plant `{}` tracks {} output(s)",
                    reference.dim(),
                    model.name,
                    model.c_out.nrows()
                ),
            ));
        }
        let map = ReferenceMap::for_family(kind.family(), &model)
            .map_err(|reason| field("controller.reference", reason))?;
        let options = self.options();
        options.validate(kind).map_err(|e| match e {
            crate::catalogue::CatalogueError::Setting { field: f, reason } => FieldError {
                field: controller_key(f),
                reason,
            },
            other => field("controller.name", other.to_string()),
        })?;
        let section = ControllerSection {
            plant: plant_name,
            ..self.clone()
        };
        Ok(Design {
            section,
            period_s,
            model,
            options,
            reference,
            map,
        })
    }
}

/// The `[controller]` key of a setting the catalogue names by its command-line flag.
fn controller_key(setting: &'static str) -> &'static str {
    match setting {
        "epsilon" => "controller.epsilon",
        "horizon" => "controller.horizon",
        "margin" => "controller.margin",
        "tau" => "controller.tau",
        "max-blackout" => "controller.max_blackout",
        "model-margin" => "controller.model_margin",
        "weights" => "controller.plant",
        _ => "controller",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(text: &str) -> Result<ControllerSection, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    #[test]
    fn the_section_round_trips_through_toml_and_names_bad_keys() {
        let s = section("name = \"mpc-tracking\"\nplant = \"segway\"\nreference = \"step:1\"\nterminal = \"steady-state\"\n").unwrap();
        assert_eq!(s.name, ControllerKind::MpcTracking);
        assert_eq!(s.terminal, Some(Terminal::SteadyState));
        let back = section(&toml::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
        let e =
            section("name = \"rg-r\"\nplant = \"segway\"\nreference = \"step:1\"\n").unwrap_err();
        assert!(e.contains("rg-r"), "{e}");
        let e =
            section("name = \"rg-rr\"\nplant = \"segway\"\nreference = \"step:1\"\nhorizn = 3\n")
                .unwrap_err();
        assert!(e.contains("horizn"), "{e}");
    }

    #[test]
    fn resolve_names_the_key_at_fault() {
        let base =
            section("name = \"rg-rr\"\nplant = \"segway\"\nreference = \"step:1\"\n").unwrap();
        let origin = Path::new("controller.toml");
        assert!(base.resolve(0.01, origin).is_ok());
        let bad_eps = ControllerSection {
            epsilon: Some(0.0),
            ..base.clone()
        };
        assert_eq!(
            bad_eps.resolve(0.01, origin).unwrap_err().field,
            "controller.epsilon"
        );
        let bad_ref = ControllerSection {
            reference: "step:1,2".into(),
            ..base.clone()
        };
        assert_eq!(
            bad_ref.resolve(0.01, origin).unwrap_err().field,
            "controller.reference"
        );
        assert_eq!(
            base.resolve(0.0, origin).unwrap_err().field,
            "loop.period_ms"
        );
        let bad_plant = ControllerSection {
            plant: "nope".into(),
            ..base
        };
        assert_eq!(
            bad_plant.resolve(0.01, origin).unwrap_err().field,
            "controller.plant"
        );
    }
}
