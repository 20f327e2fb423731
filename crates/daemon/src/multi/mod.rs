//! `safeloop-controller` serving N actuators: the multi-agent Reference Governor of thesis ch. 5
//! ([`multi::MultiRg`]) behind one UDP socket per agent, one `safeloop-actuator` and one
//! `safeloop-plant` per agent (each plant simulates its own block).
//!
//! The controller daemon takes this path when its configuration has a `[multi]` table:
//!
//! ```toml
//! [network]
//! key_file = "safeloop.key"        # one key; each agent's packets use its own loop key
//!
//! [loop]
//! period_ms = 10.0
//! # wait = 0.3, guard = 0.1        # per agent, as in the single-agent controller
//!
//! [multi]
//! plant = "segway-pair"            # a multi-agent builtin
//! reference = "step:1@0.2"         # tracked-output units, time from the joint step 0
//! # colouring = false              # update one colour class per step
//!
//! [[multi.agents]]
//! name = "agent 1"
//! block = 0                        # the plant block (sensor and actuator) of this agent
//! listen = "127.0.0.1:47102"       # this agent's downlinks arrive here
//! actuator = "127.0.0.1:47101"     # its uplinks go there
//! loop_id = 11                     # its loop key (protocol v2's per-loop key)
//!
//! [log]
//! path = "controller.mcap"
//! ```
//!
//! How the agents share a step index, and why drift is safe: see `docs/multi-agent.md` and
//! [`run`].

mod agent;
mod records;
mod replay;
mod run;
mod setup;

pub use agent::{AgentEvent, AgentLink, Mismatch};
pub use records::{MultiSession, MultiStart, MultiStep};
pub use replay::{MultiReplay, replay};
pub use run::{MultiSummary, run};
pub use setup::{MultiSetupOptions, files as setup_files, write as setup_write};

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use governor::reference::Reference;
use multi::{DesignOptions, MultiDesign};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use wire::Key;

use crate::controller::LoopSection;
use crate::shell::{self, LogSection, ShellError, field};

/// The log metadata role of the multi-agent controller.
pub const ROLE: &str = "multi-controller";

/// `[network]` of the multi-agent controller.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MultiNetwork {
    /// The pre-shared key file (each agent's loop key is derived from it).
    pub key_file: PathBuf,
}

/// One `[[multi.agents]]` entry.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSection {
    /// Name in logs and messages.
    pub name: String,
    /// The plant block (sensor and actuator index) this agent drives.
    pub block: usize,
    /// Where this agent's downlinks arrive.
    pub listen: SocketAddr,
    /// Where its uplinks go (its actuator, or a netem proxy in front of it).
    pub actuator: SocketAddr,
    /// Its loop id.
    pub loop_id: u64,
}

/// `[multi]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MultiSection {
    /// A multi-agent builtin (`segway-pair`, `segway-line:N`).
    pub plant: String,
    /// The reference, tracked-output units (one value for all agents, or one per agent).
    pub reference: String,
    /// Update one colour class of the interaction graph per step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colouring: Option<bool>,
    /// Steady-state margin ε of O_ε (default 0.01).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epsilon: Option<f64>,
    /// The agents, one per block.
    pub agents: Vec<AgentSection>,
}

/// The whole multi-agent controller configuration.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MultiConfig {
    /// The key.
    pub network: MultiNetwork,
    /// Timing.
    #[serde(rename = "loop")]
    pub timing: LoopSection,
    /// The plant and the agents.
    pub multi: MultiSection,
    /// Where to log.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<LogSection>,
}

/// The design of a `[multi]` section: what the controller and replay build.
pub struct MultiPlan {
    /// The joint design.
    pub design: Arc<MultiDesign>,
    /// The reference.
    pub reference: Reference,
    /// Per agent (in `agents` order), its design fingerprint.
    pub fingerprints: Vec<[u8; 32]>,
}

/// A configuration checked and resolved.
pub struct Resolved {
    /// As written.
    pub config: MultiConfig,
    /// Its text (in the log metadata, for replay).
    pub text: String,
    /// The design.
    pub plan: MultiPlan,
    /// Per agent, its loop key.
    pub keys: Vec<Key>,
    /// The log path.
    pub log: Option<PathBuf>,
}

/// Whether the configuration file at `path` is a multi-agent one (has a `[multi]` table);
/// a file that cannot be read or parsed is not, and the single-agent loader reports why.
pub fn is_multi(path: &Path) -> bool {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .is_some_and(|t| t.contains_key("multi"))
}

/// The actuator law agent `block` runs: a zero-order hold (5.9) with the per-agent monitor of
/// its own block ([`multi::monitor`]: it never refuses a correct controller's command and keeps
/// the block's own constraints whatever arrives).
pub fn agent_spec(
    system: &multi::MultiSystem,
    block: usize,
    epsilon: f64,
) -> Result<actuator::ActuatorSpec, multi::MultiError> {
    let set = multi::monitor::agent_set(system, block, epsilon)?;
    Ok(actuator::ActuatorSpec::ZeroOrderHold {
        monitor: Some(actuator::MonitorSpec::Set(Box::new(set))),
    })
}

/// The design fingerprint of agent `index` (its block `block`) of a multi-agent design: the
/// joint model, the margin, the scheduler and the agent's block and actuator law (its monitor
/// set included).
pub fn fingerprint(
    system: &multi::MultiSystem,
    epsilon: f64,
    colouring: bool,
    block: usize,
) -> Result<[u8; 32], multi::MultiError> {
    let mut h = Sha256::new();
    h.update(b"safeloop multi design v2\0");
    h.update(system.name.as_bytes());
    let m = &system.model;
    for mat in [&m.a, &m.b, &m.c, &m.d, &m.h, &m.c_out] {
        h.update((mat.nrows() as u64).to_le_bytes());
        h.update((mat.ncols() as u64).to_le_bytes());
        for v in mat.iter() {
            h.update(v.to_bits().to_le_bytes());
        }
    }
    for v in m.h_rhs.iter() {
        h.update(v.to_bits().to_le_bytes());
    }
    h.update(m.period.to_bits().to_le_bytes());
    h.update(epsilon.to_bits().to_le_bytes());
    h.update([u8::from(colouring)]);
    h.update((block as u64).to_le_bytes());
    h.update(
        serde_json::to_string(&agent_spec(system, block, epsilon)?)
            .unwrap_or_default()
            .as_bytes(),
    );
    Ok(h.finalize().into())
}

/// Checks `[multi]` and `[loop]` and builds the design; `origin` names the file in messages.
pub fn plan(cfg: &MultiConfig, origin: &Path) -> Result<MultiPlan, ShellError> {
    let (system, reference, options) = check(cfg, origin)?;
    let fingerprints = fingerprints(cfg, &system, options.epsilon)
        .map_err(|e| field(origin, "multi.plant", e.to_string()))?;
    let design = Arc::new(
        MultiDesign::new(system, options)
            .map_err(|e| field(origin, "multi.plant", e.to_string()))?,
    );
    Ok(MultiPlan {
        design,
        reference,
        fingerprints,
    })
}

/// Per agent (configuration order), its design fingerprint.
pub fn fingerprints(
    cfg: &MultiConfig,
    system: &multi::MultiSystem,
    epsilon: f64,
) -> Result<Vec<[u8; 32]>, multi::MultiError> {
    let colouring = cfg.multi.colouring.unwrap_or(false);
    cfg.multi
        .agents
        .iter()
        .map(|a| fingerprint(system, epsilon, colouring, a.block))
        .collect()
}

/// Checks `[multi]` and `[loop]` without building the design (seconds for a MOAS): the plant,
/// the agents' blocks, the reference.
pub fn check(
    cfg: &MultiConfig,
    origin: &Path,
) -> Result<(multi::MultiSystem, Reference, DesignOptions), ShellError> {
    let period_s = cfg.timing.period_ms / 1000.0;
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(field(origin, "loop.period_ms", "not a positive period"));
    }
    let m = &cfg.multi;
    let system = multi::user::plant_by_name(&m.plant, Some(period_s))
        .map_err(|e| field(origin, "multi.plant", e.to_string()))?;
    let na = system.n_actuators();
    let mut blocks: Vec<usize> = m.agents.iter().map(|a| a.block).collect();
    blocks.sort_unstable();
    if blocks != (0..na).collect::<Vec<_>>() {
        return Err(field(
            origin,
            "multi.agents",
            format!(
                "`{}` has {na} blocks: every block 0..{na} needs exactly one agent (found blocks {blocks:?})",
                m.plant
            ),
        ));
    }
    let reference: Reference =
        m.reference
            .parse()
            .map_err(|e: governor::reference::ParseError| {
                field(origin, "multi.reference", e.to_string())
            })?;
    system
        .reference_to_input(&reference.at_step(0, period_s))
        .map_err(|e| field(origin, "multi.reference", e.to_string()))?;
    let options = DesignOptions {
        epsilon: m.epsilon.unwrap_or(DesignOptions::default().epsilon),
        ..DesignOptions::default()
    };
    Ok((system, reference, options))
}

/// Checks a parsed configuration (`text` its file's text, `origin` its path).
pub fn resolve(config: MultiConfig, text: String, origin: &Path) -> Result<Resolved, ShellError> {
    let defaults = governor::node::NodeTiming::new(1);
    let (wait, guard) = (
        config.timing.wait.unwrap_or(defaults.wait),
        config.timing.guard.unwrap_or(defaults.guard),
    );
    if !(wait >= 0.0 && guard >= 0.0 && wait + guard < 1.0) {
        return Err(field(
            origin,
            "loop.wait",
            format!("wait {wait} and guard {guard} must be >= 0 with wait + guard < 1 period"),
        ));
    }
    let plan = plan(&config, origin)?;
    let key = shell::load_key(origin, &config.network.key_file)?;
    let keys = config
        .multi
        .agents
        .iter()
        .map(|a| key.for_loop(a.loop_id))
        .collect();
    let log = shell::log_path(origin, config.log.as_ref());
    Ok(Resolved {
        config,
        text,
        plan,
        keys,
        log,
    })
}

/// Refuses the single-agent flags of `safeloop-controller` (`given`: each flag and whether it
/// was on the command line): a `[multi]` configuration gives every agent its own addresses and
/// always runs rg-multi, so the flag would be silently ignored.
pub fn refuse_single_agent_flags(
    config: &Path,
    given: &[(&'static str, bool)],
) -> Result<(), ShellError> {
    match given.iter().find(|(_, on)| *on) {
        Some((flag, _)) => Err(field(
            config,
            flag,
            format!(
                "{flag} does not apply to a `[multi]` configuration: each agent's `listen` and \
                 `actuator` are set in its `[[multi.agents]]` entry and the controller is always \
                 rg-multi; drop the flag"
            ),
        )),
        None => Ok(()),
    }
}

/// The daemon: loads `config`, runs until SIGINT or SIGTERM, prints the summary as JSON.
/// `log` replaces `log.path` (relative to the working directory); a single-agent flag in
/// `given` is refused ([`refuse_single_agent_flags`]).
pub fn main(
    config: &Path,
    log: Option<PathBuf>,
    given: &[(&'static str, bool)],
) -> Result<(), ShellError> {
    refuse_single_agent_flags(config, given)?;
    let (mut cfg, text) = crate::config::load::<MultiConfig>(config)?;
    if let Some(l) = log {
        cfg.log = Some(shell::log_override(l));
    }
    let resolved = resolve(cfg, text, config)?;
    let stop = shell::stop_on_signals()?;
    let summary = run(resolved, stop)?;
    shell::print_summary(&summary)
}
