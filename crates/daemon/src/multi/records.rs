//! What the multi-agent controller logs: enough to compute every step again (replay).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The JSON schema of `T`, titled `name`.
fn schema<T: JsonSchema>(name: &str) -> String {
    let mut s = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator()
        .into_root_schema_for::<T>();
    s.insert("title".into(), name.into());
    serde_json::to_string_pretty(&s.to_value()).unwrap_or_default()
}

macro_rules! record {
    ($t:ty, $name:literal) => {
        impl crate::log::Record for $t {
            const SCHEMA_NAME: &'static str = $name;
            fn json_schema() -> &'static str {
                static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
                TEXT.get_or_init(|| schema::<$t>($name))
            }
        }
    };
}

/// The joint step 0 (topic `/multi/start`): the known initial condition of 5.1.
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct MultiStart {
    /// Joint x(0), every block.
    pub x0: Vec<f64>,
    /// Joint u(0).
    pub u0: Vec<f64>,
    /// Per agent, its step index at joint step 0.
    pub offsets: Vec<i64>,
}
record!(MultiStart, "safeloop.MultiStart");

/// A session of one agent aligned to the joint clock (topic `/multi/session`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct MultiSession {
    /// Agent index (configuration order).
    pub agent: usize,
    /// The actuator's session id, as a decimal string (a u64 does not fit JSON numbers).
    pub session: String,
    /// The agent's step at joint step t is `t + offset`.
    pub offset: i64,
    /// The first joint step that uses this alignment.
    pub from_step: u64,
    /// For a restart: whether every hypothesis was in Õ∞ after it.
    pub admissible: bool,
}
record!(MultiSession, "safeloop.MultiSession");

/// An agent's block replaced by a restarted session's known state before a step.
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct Reset {
    /// Agent index.
    pub agent: usize,
    /// Its x at the previous joint step.
    pub x: Vec<f64>,
    /// Its u at the previous joint step.
    pub u: Vec<f64>,
}

/// One joint step (topic `/multi/step`): its inputs (resets, what arrived, the reference) and
/// outputs (the commands, and whether each went out in time).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct MultiStep {
    /// Joint step t.
    pub step: u64,
    /// Blocks reset from a restarted session before the step.
    pub resets: Vec<Reset>,
    /// Per agent, (x, u) of joint step t - 1 if its downlink arrived in time.
    pub feedback: Vec<Option<(Vec<f64>, Vec<f64>)>>,
    /// The joint reference in input units.
    pub r: Vec<f64>,
    /// Per agent, the input computed for step t (none: not selected or none admissible).
    pub commands: Vec<Option<Vec<f64>>>,
    /// Per agent, whether the command was sent before the agent's deadline.
    pub sent: Vec<bool>,
    /// Solve time of the step, microseconds.
    pub solve_us: f64,
}
record!(MultiStep, "safeloop.MultiStep");
