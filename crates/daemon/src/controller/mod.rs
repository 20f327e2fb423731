//! `safeloop-controller`: the remote controller daemon, a thin shell around
//! [`governor::node::ControllerNode`] — one UDP socket, a monotonic clock, an MCAP log.
//!
//! The configuration file (TOML, every table `deny_unknown_fields`):
//!
//! ```toml
//! [network]
//! listen = "0.0.0.0:47002"          # downlink packets arrive here
//! actuator = "192.168.1.20:47001"   # uplink packets go there
//! key_file = "safeloop.key"         # 32 raw bytes or 64 hex digits, mode 0600, relative to this file
//! loop_id = 1                       # packets are tagged with this loop's key (HKDF of the key)
//!
//! [loop]
//! period_ms = 5.0
//! wait = 0.3      # periods to wait for a step's downlink before computing without it
//! guard = 0.1     # periods before the actuator's tick after which nothing is sent
//!
//! [controller]
//! name = "rg-rr"              # rg-rr | rg-au | rg-event | mpc-tracking | mpc-tracking-robust | networked-mpc | none
//! plant = "segway"            # a builtin model or a model file
//! reference = "step:5@1"      # tracked-output units, time from the actuator's step 0
//! # max_blackout, epsilon, exact_blackouts, horizon, terminal, tau, margin: as `safeloop sim`
//!
//! [log]
//! path = "controller.mcap"
//! ```

pub mod config;
mod run;
mod screen;

pub use config::{ControllerSection, Design, META_PERIOD, META_SECTION, design};
pub use run::{RunSummary, build_node, run};

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wire::Key;

use crate::shell::{self, LogSection, ShellError, field};

/// `[network]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Where downlink packets arrive.
    pub listen: SocketAddr,
    /// Where uplink packets go (the actuator, or a netem proxy in front of it).
    pub actuator: SocketAddr,
    /// The pre-shared key file.
    pub key_file: PathBuf,
    /// The loop id: packets are tagged with the key derived for it (default 0).
    #[serde(default)]
    pub loop_id: Option<u64>,
}

/// `[loop]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Period T in milliseconds; must equal the actuator's.
    pub period_ms: f64,
    /// Periods to wait for a step's downlink.
    #[serde(default)]
    pub wait: Option<f64>,
    /// Periods of guard before the actuator's tick.
    #[serde(default)]
    pub guard: Option<f64>,
}

/// The whole controller configuration file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Sockets and key.
    pub network: Network,
    /// Timing.
    #[serde(rename = "loop")]
    pub timing: LoopSection,
    /// The controller.
    pub controller: ControllerSection,
    /// Where to log.
    #[serde(default)]
    pub log: Option<LogSection>,
}

/// A configuration checked and resolved: what [`run`] and replay need.
pub struct Resolved {
    /// The configuration as written.
    pub config: ControllerConfig,
    /// Its text (goes into the log metadata).
    pub text: String,
    /// What the controller is built from.
    pub design: Design,
    /// The loop's key (derived from the key file's for `network.loop_id`).
    pub key: Key,
    /// The log path, resolved against the configuration file's directory.
    pub log: Option<PathBuf>,
}

/// Checks a parsed configuration; `origin` is the file path (for messages and relative paths),
/// `text` the file's text.
pub fn resolve(
    config: ControllerConfig,
    text: String,
    origin: &Path,
) -> Result<Resolved, ShellError> {
    for (name, v) in [
        ("loop.wait", config.timing.wait),
        ("loop.guard", config.timing.guard),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && (0.0..1.0).contains(&v))
        {
            return Err(field(
                origin,
                name,
                format!("{v} is not a fraction of the period in [0, 1)"),
            ));
        }
    }
    // The wait deadline must come before the send deadline, or every step whose downlink was
    // lost would be skipped (computed after the last moment its command could still be sent).
    let defaults = governor::node::NodeTiming::new(1);
    let (wait, guard) = (
        config.timing.wait.unwrap_or(defaults.wait),
        config.timing.guard.unwrap_or(defaults.guard),
    );
    if wait + guard >= 1.0 {
        return Err(field(
            origin,
            "loop.wait",
            format!(
                "wait {wait} + guard {guard} >= 1 period: a step whose downlink is lost would never be sent"
            ),
        ));
    }
    let design = design(&config.controller, config.timing.period_ms / 1000.0, origin)?;
    let key = shell::load_key(origin, &config.network.key_file)?
        .for_loop(config.network.loop_id.unwrap_or(0));
    let log = shell::log_path(origin, config.log.as_ref());
    Ok(Resolved {
        config,
        text,
        design,
        key,
        log,
    })
}

/// Reads and checks a configuration file.
pub fn load(path: &Path) -> Result<Resolved, ShellError> {
    let (config, text) = crate::config::load::<ControllerConfig>(path)?;
    resolve(config, text, path)
}

/// What the command line can override.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--listen`: replaces `network.listen`.
    pub listen: Option<SocketAddr>,
    /// `--actuator`: replaces `network.actuator`.
    pub actuator: Option<SocketAddr>,
    /// `--controller`: replaces `controller.name`.
    pub controller: Option<sim::ControllerKind>,
    /// `--log`: replaces `log.path` (relative to the working directory).
    pub log: Option<PathBuf>,
}

/// The whole daemon: loads `config` with `overrides`, runs until SIGINT or SIGTERM and prints
/// the summary as JSON on stdout.
pub fn main(config: &Path, overrides: Overrides) -> Result<(), ShellError> {
    let (mut cfg, text) = crate::config::load::<ControllerConfig>(config)?;
    if let Some(a) = overrides.listen {
        cfg.network.listen = a;
    }
    if let Some(a) = overrides.actuator {
        cfg.network.actuator = a;
    }
    if let Some(c) = overrides.controller {
        cfg.controller.name = c;
    }
    if let Some(l) = overrides.log {
        cfg.log = Some(shell::log_override(l));
    }
    let resolved = resolve(cfg, text, config)?;
    let stop = shell::stop_on_signals()?;
    let summary = run(resolved, stop)?;
    shell::print_summary(&summary)
}
