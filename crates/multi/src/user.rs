//! User multi-agent plants from TOML: the blocks (each a builtin model or a model file, with its
//! own sensor and actuator), the coupled constraints between them.
//!
//! ```toml
//! name = "my-pair"
//! period_ms = 10.0                     # optional: re-samples every block
//!
//! [[agents]]
//! name = "left"
//! model = "segway"                     # a builtin or a model file (relative to this file)
//! loop = "pre-stabilized"              # or open-loop
//! sensor = "state"                     # the agent's sensor measures its whole block state
//! actuator = "input"                   # its actuator applies its whole block input
//!
//! [[agents]]
//! name = "right"
//! model = "segway"
//!
//! [[couplings]]
//! name = "distance - 0.5 [m]"
//! state = [{ agent = 0, index = 0, coef = 0.0325 }, { agent = 1, index = 0, coef = -0.0325 }]
//! # input = [{ agent = 0, index = 0, coef = 1.0 }]
//! lo = -0.1
//! hi = 0.1
//! offset = 0.5                         # value of the quantity at rest, for display
//! ```
//!
//! Each block is one agent with one sensor (its whole state) and one actuator (its whole
//! input): the structure the estimator and the colouring rely on. `sensor` and `actuator` say
//! so explicitly; other values are refused rather than silently reinterpreted.

use std::path::Path;

use nalgebra::DVector;
use serde::Deserialize;

use crate::MultiError;
use crate::system::{Coupling, MultiSystem};

/// One term of a coupled row: `coef` times state (or input) `index` of agent `agent`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Term {
    /// Agent (0-based, file order).
    pub agent: usize,
    /// Index within the agent's state (or input).
    pub index: usize,
    /// Coefficient.
    pub coef: f64,
}

/// One `[[agents]]` entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentBlock {
    /// Name in reports.
    pub name: String,
    /// A builtin model name or a model file.
    pub model: String,
    /// `pre-stabilized` (default) or `open-loop`.
    #[serde(default, rename = "loop")]
    pub loop_kind: Option<String>,
    /// What the agent's sensor measures: `state` (its whole block state; the default).
    #[serde(default)]
    pub sensor: Option<String>,
    /// What the agent's actuator applies: `input` (its whole block input; the default).
    #[serde(default)]
    pub actuator: Option<String>,
}

/// One `[[couplings]]` entry: lo <= Σ state terms + Σ input terms <= hi.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CouplingSpec {
    /// Output name.
    pub name: String,
    /// Terms on the agents' states.
    #[serde(default)]
    pub state: Vec<Term>,
    /// Terms on the agents' inputs.
    #[serde(default)]
    pub input: Vec<Term>,
    /// Lower bound (< 0).
    pub lo: f64,
    /// Upper bound (> 0).
    pub hi: f64,
    /// Value of the quantity at rest, for display.
    #[serde(default)]
    pub offset: f64,
}

/// The file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserPlant {
    /// Name in reports (default: the file name).
    #[serde(default)]
    pub name: Option<String>,
    /// Period in ms for every block (default: each model's own, which must agree).
    #[serde(default)]
    pub period_ms: Option<f64>,
    /// The blocks.
    pub agents: Vec<AgentBlock>,
    /// The coupled constraints.
    #[serde(default)]
    pub couplings: Vec<CouplingSpec>,
}

/// A multi-agent plant by name: a builtin (`system::builtin`) or a plant file ([`load`], a
/// `.toml` with `[[agents]]`), at `period` (s) when given.
pub fn plant_by_name(name: &str, period: Option<f64>) -> Result<MultiSystem, MultiError> {
    if name.ends_with(".toml") {
        return load(Path::new(name), period);
    }
    crate::system::builtin(name, period)
}

/// Whether `name` is a multi-agent builtin or a multi-agent plant file.
pub fn is_multi_agent_plant(name: &str) -> bool {
    crate::system::is_multi_agent(name) || is_user_plant(name)
}

/// Whether `name` is a multi-agent plant file: a `.toml` whose top level has `[[agents]]`.
pub fn is_user_plant(name: &str) -> bool {
    name.ends_with(".toml")
        && std::fs::read_to_string(name)
            .ok()
            .and_then(|t| t.parse::<toml::Table>().ok())
            .is_some_and(|t| t.contains_key("agents"))
}

/// Reads the multi-agent plant file at `path`; `period` (s) overrides the file's period.
pub fn load(path: &Path, period: Option<f64>) -> Result<MultiSystem, MultiError> {
    let bad = |m: String| MultiError::Invalid(format!("{}: {m}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let spec: UserPlant = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let period = period.or(spec.period_ms.map(|p| p / 1000.0));
    if spec.agents.len() < 2 {
        return Err(bad("a multi-agent plant needs at least 2 agents".into()));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut blocks = Vec::new();
    for (k, a) in spec.agents.iter().enumerate() {
        if a.sensor.as_deref().is_some_and(|s| s != "state") {
            return Err(bad(format!(
                "agents[{k}].sensor: only `state` (the block's whole state) is supported"
            )));
        }
        if a.actuator.as_deref().is_some_and(|s| s != "input") {
            return Err(bad(format!(
                "agents[{k}].actuator: only `input` (the block's whole input) is supported"
            )));
        }
        let lp = match a.loop_kind.as_deref().unwrap_or("pre-stabilized") {
            "pre-stabilized" => plant::Loop::PreStabilized,
            "open-loop" => plant::Loop::OpenLoop,
            other => {
                return Err(bad(format!(
                    "agents[{k}].loop: `{other}` is not pre-stabilized or open-loop"
                )));
            }
        };
        let model = if plant::file::is_model_file(&a.model) {
            dir.join(&a.model).display().to_string()
        } else {
            a.model.clone()
        };
        blocks.push(
            plant::builtin::model(&model, lp, period)
                .map_err(|e| bad(format!("agents[{k}].model: {e}")))?,
        );
    }
    let n: usize = blocks.iter().map(|b| b.n()).sum();
    let m: usize = blocks.iter().map(|b| b.m()).sum();
    let (mut s0, mut i0) = (vec![0], vec![0]);
    for b in &blocks {
        s0.push(s0.last().copied().unwrap_or(0) + b.n());
        i0.push(i0.last().copied().unwrap_or(0) + b.m());
    }
    let mut couplings = Vec::new();
    for (k, c) in spec.couplings.iter().enumerate() {
        let (mut cx, mut du) = (DVector::zeros(n), DVector::zeros(m));
        for (terms, dims, starts, out, what) in [
            (
                &c.state,
                blocks.iter().map(|b| b.n()).collect::<Vec<_>>(),
                &s0,
                &mut cx,
                "state",
            ),
            (
                &c.input,
                blocks.iter().map(|b| b.m()).collect::<Vec<_>>(),
                &i0,
                &mut du,
                "input",
            ),
        ] {
            for t in terms {
                if t.agent >= blocks.len() || t.index >= dims[t.agent] || !t.coef.is_finite() {
                    return Err(bad(format!(
                        "couplings[{k}].{what}: agent {} index {} coef {} is out of range",
                        t.agent, t.index, t.coef
                    )));
                }
                out[starts[t.agent] + t.index] += t.coef;
            }
        }
        couplings.push(Coupling {
            name: c.name.clone(),
            c: cx,
            d: du,
            lo: c.lo,
            hi: c.hi,
            offset: c.offset,
        });
    }
    let name = spec
        .name
        .clone()
        .unwrap_or_else(|| path.display().to_string());
    let names: Vec<String> = spec.agents.iter().map(|a| a.name.clone()).collect();
    MultiSystem::from_blocks(&name, &blocks, &names, &couplings)
}
