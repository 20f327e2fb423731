//! The `[controller]` section of the controller daemon's configuration and what it resolves
//! to ([`Design`]): the run configuration that `safeloop sim`, `replay`, `setup` and `plot`
//! share with the daemon. A run log keeps the section (plant resolved) in its metadata, so a
//! replay rebuilds exactly the controller that ran.

use std::path::Path;

use governor::mpc::Terminal;
use governor::reference::{Reference, ReferenceMap};
use governor::registry::{self, ControllerOptions};
use serde::{Deserialize, Serialize};

use crate::shell::{ShellError, field};

/// The log metadata key holding the `[controller]` section (plant resolved) as JSON: replay
/// rebuilds the controller from it.
pub const META_SECTION: &str = "controller_section";

/// The log metadata key holding the period in seconds, printed to round-trip exactly.
pub const META_PERIOD: &str = "period_s";

/// `[controller]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSection {
    /// Registry name.
    pub name: String,
    /// Builtin plant name or model file.
    pub plant: String,
    /// Reference spec (`step:5`, `step:5@1`, `const:0`).
    pub reference: String,
    /// Longest downlink blackout handled (RG).
    #[serde(default)]
    pub max_blackout: Option<usize>,
    /// Steady-state margin epsilon.
    #[serde(default)]
    pub epsilon: Option<f64>,
    /// Exactly computed blackout lengths of Õ∞(i).
    #[serde(default)]
    pub exact_blackouts: Option<usize>,
    /// MPC horizon N.
    #[serde(default)]
    pub horizon: Option<usize>,
    /// MPC terminal condition: moas | steady-state.
    #[serde(default)]
    pub terminal: Option<String>,
    /// Networked MPC fictitious delay τ.
    #[serde(default)]
    pub tau: Option<usize>,
    /// MPC relative constraint margin in [0, 1).
    #[serde(default)]
    pub margin: Option<f64>,
}

/// What a controller is built from, once the configuration is checked: also what a replay
/// rebuilds from the log's metadata.
pub struct Design {
    /// The controller section with `plant` resolved (a model file's path made absolute).
    pub section: ControllerSection,
    /// The period in seconds (exactly the value the model was built with).
    pub period_s: f64,
    /// The design model at that period.
    pub model: plant::LinearModel,
    /// Tuning.
    pub options: ControllerOptions,
    /// The reference.
    pub reference: Reference,
    /// Output units to controller units.
    pub map: ReferenceMap,
}

/// Checks `[controller]` for a loop of period `period_s` seconds; `origin` names the file in
/// messages and anchors a relative model path.
pub fn design(
    section: &ControllerSection,
    period_s: f64,
    origin: &Path,
) -> Result<Design, ShellError> {
    let p = origin;
    let c = section;
    if !(period_s.is_finite() && period_s > 0.0 && period_s <= 10.0) {
        return Err(field(
            p,
            "loop.period_ms",
            format!("{} ms is not in (0, 10000]", period_s * 1e3),
        ));
    }
    let family =
        registry::family(&c.name).map_err(|e| field(p, "controller.name", e.to_string()))?;
    let lp = match family {
        registry::Family::ReferenceGovernor => plant::Loop::PreStabilized,
        registry::Family::Mpc => plant::Loop::OpenLoop,
    };
    let plant_name = if plant::file::is_model_file(&c.plant) {
        let path = crate::config::resolve_relative(origin, Path::new(&c.plant));
        std::path::absolute(&path)
            .unwrap_or(path)
            .display()
            .to_string()
    } else {
        c.plant.clone()
    };
    let model = plant::builtin::model(&plant_name, lp, Some(period_s))
        .map_err(|e| field(p, "controller.plant", e.to_string()))?;
    let reference: Reference =
        c.reference
            .parse()
            .map_err(|e: governor::reference::ParseError| {
                field(p, "controller.reference", e.to_string())
            })?;
    if reference.dim() != model.c_out.nrows() {
        return Err(field(
            p,
            "controller.reference",
            format!(
                "{} value(s), plant `{}` tracks {} output(s)",
                reference.dim(),
                model.name,
                model.c_out.nrows()
            ),
        ));
    }
    let map = ReferenceMap::for_family(family, &model)
        .map_err(|reason| field(p, "controller.reference", reason))?;
    let d = ControllerOptions::default();
    let terminal = match &c.terminal {
        None => d.terminal,
        Some(t) => t
            .parse::<Terminal>()
            .map_err(|e| field(p, "controller.terminal", e.to_string()))?,
    };
    let epsilon = c.epsilon.unwrap_or(d.epsilon);
    if !(epsilon.is_finite() && epsilon >= 0.0) {
        return Err(field(
            p,
            "controller.epsilon",
            format!("{epsilon} is not >= 0"),
        ));
    }
    let margin = c.margin.unwrap_or(d.margin);
    if !(margin.is_finite() && (0.0..1.0).contains(&margin)) {
        return Err(field(
            p,
            "controller.margin",
            format!("{margin} is not in [0, 1)"),
        ));
    }
    let horizon = c.horizon.unwrap_or(d.horizon);
    if horizon == 0 {
        return Err(field(p, "controller.horizon", "must be at least 1"));
    }
    let options = ControllerOptions {
        max_blackout: c.max_blackout.unwrap_or(d.max_blackout),
        epsilon,
        exact_blackouts: c.exact_blackouts.unwrap_or(d.exact_blackouts),
        horizon,
        terminal,
        tau: c.tau.unwrap_or(d.tau),
        margin,
        ..d
    };
    let section = ControllerSection {
        plant: plant_name,
        ..c.clone()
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
