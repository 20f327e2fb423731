//! `safeloop-actuator`: the plant-side daemon and clock master, a thin shell around
//! [`actuator::node::ActuatorNode`].
//!
//! Threads: the tick thread sleeps to absolute deadlines ([`crate::ticker`]), and at each step
//! t takes x_t from the plant (iceoryx2, lock-step), applies the uplink packet that arrived for
//! t, hands u_t to the plant and sends the downlink (t, x_t, u_t, s_t). A socket thread
//! authenticates datagrams, so junk never costs the tick thread anything; a log thread writes
//! the MCAP file, so compression never delays a tick.
//!
//! ```toml
//! [network]
//! listen = "0.0.0.0:47001"             # uplink packets arrive here
//! controller = "192.168.1.10:47002"    # downlink packets go there
//! key_file = "safeloop.key"            # mode 0600, relative to this file
//! loop_id = 1                          # packets are tagged with this loop's key (HKDF of the key)
//! # session = 1                        # tests only; default: the start time in ns (grows across restarts)
//!                                      # (fixed: steps count from the wall clock in periods)
//!
//! [loop]
//! period_ms = 5.0
//! design = "3f2a..."                   # the design fingerprint (`safeloop setup` writes it); the
//!                                      # controller refuses a session whose hello carries another
//! u0 = [0.0]                           # input applied at step 0, one entry per plant input
//! # steps = 2000                       # stop after this many steps (default: until SIGTERM)
//! # miss_threshold = 0.5               # a tick later than this many periods is a missed deadline
//!
//! [actuator]
//! kind = "zero-order-hold"             # zero-order-hold | integrator | mpc (with gain) | sequence-buffer
//! # monitor = false                    # the admissibility monitor: `safeloop setup` writes its
//! #                                    # set as [actuator.monitor]; false turns it off
//!
//! [plant]
//! service = "safeloop/segway"          # the iceoryx2 service of safeloop-plant
//! # hello_timeout_ms = 5000            # refuse to start when no plant answers within this
//! # state_timeout = 0.5                # periods to wait for x_t before holding
//!
//! [log]
//! path = "actuator.mcap"
//! ```

mod jump;
mod plant_side;
mod run;

pub use run::{RunSummary, run};

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use actuator::{ActuatorSpec, MonitorSpec, StartStatus};
use serde::{Deserialize, Serialize};
use wire::Key;

use crate::shell::{self, LogSection, ShellError, field};

pub use sim::config::META_SPEC;

/// `[network]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Network {
    /// Where uplink packets arrive.
    pub listen: SocketAddr,
    /// Where downlink packets go (the controller, or a netem proxy in front of it).
    pub controller: SocketAddr,
    /// The pre-shared key file.
    pub key_file: PathBuf,
    /// Session id; default: the start time in nanoseconds.
    #[serde(default)]
    pub session: Option<u64>,
    /// The loop id: packets are tagged with the key derived for it (default 0).
    #[serde(default)]
    pub loop_id: Option<u64>,
}

/// `[loop]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Period T in milliseconds.
    pub period_ms: f64,
    /// The input applied at step 0.
    pub u0: Vec<f64>,
    /// Stop after this many steps.
    #[serde(default)]
    pub steps: Option<u64>,
    /// Lateness, in periods, beyond which a tick counts as a missed deadline.
    #[serde(default)]
    pub miss_threshold: Option<f64>,
    /// The design fingerprint (64 hex digits) the hello carries; none: all zero, not checked.
    #[serde(default)]
    pub design: Option<String>,
    /// With a monitor: refuse to start (exit 2) when `u0` is not admissible for the measured
    /// x_0 instead of starting from another admissible input (a multi-agent loop's agents:
    /// another input is a hypothesis the controller never made). Default false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refuse_inadmissible_u0: Option<bool>,
}

/// `[plant]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// The iceoryx2 service prefix of the plant process.
    pub service: String,
    /// How long to wait for the plant at start, ms.
    #[serde(default)]
    pub hello_timeout_ms: Option<u64>,
    /// Periods to wait for x_t at each step.
    #[serde(default)]
    pub state_timeout: Option<f64>,
}

/// The whole actuator configuration file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    /// Sockets, key, session.
    pub network: Network,
    /// Timing and initial input.
    #[serde(rename = "loop")]
    pub timing: LoopSection,
    /// The smart actuator.
    pub actuator: ActuatorSpec,
    /// The plant link.
    pub plant: PlantSection,
    /// Where to log.
    #[serde(default)]
    pub log: Option<LogSection>,
}

/// A configuration checked and resolved.
pub struct Resolved {
    /// As written.
    pub config: ActuatorConfig,
    /// The file's text, for the log metadata.
    pub text: String,
    /// The loop's key (derived from the key file's for `network.loop_id`).
    pub key: Key,
    /// The design fingerprint the hello carries (all zero: none configured).
    pub design: [u8; 32],
    /// Period.
    pub period: Duration,
    /// Log path resolved against the configuration file's directory.
    pub log: Option<PathBuf>,
    /// The configuration file.
    pub origin: PathBuf,
}

/// Checks a parsed configuration (`origin`: the file, for messages and relative paths).
pub fn resolve(
    config: ActuatorConfig,
    text: String,
    origin: &Path,
) -> Result<Resolved, ShellError> {
    let p = origin;
    let t = &config.timing;
    // Time is counted in nanoseconds: a period must be at least a microsecond.
    if !(t.period_ms.is_finite() && (1e-3..=10_000.0).contains(&t.period_ms)) {
        return Err(field(
            p,
            "loop.period_ms",
            format!("{} ms is not in [0.001, 10000]", t.period_ms),
        ));
    }
    if t.u0.is_empty() || t.u0.iter().any(|v| !v.is_finite()) {
        return Err(field(
            p,
            "loop.u0",
            format!("{:?}: expected one finite number per plant input", t.u0),
        ));
    }
    if t.u0.len() > crate::plant_link::MAX_INPUTS {
        return Err(field(
            p,
            "loop.u0",
            format!(
                "{} inputs, the plant link carries at most {}",
                t.u0.len(),
                crate::plant_link::MAX_INPUTS
            ),
        ));
    }
    if let Some(m) = t.miss_threshold
        && !(m.is_finite() && m > 0.0)
    {
        return Err(field(
            p,
            "loop.miss_threshold",
            format!("{m} is not a positive number of periods"),
        ));
    }
    if let Some(s) = config.plant.state_timeout
        && !(s.is_finite() && s > 0.0 && s < 1.0)
    {
        return Err(field(
            p,
            "plant.state_timeout",
            format!("{s} is not a fraction of the period in (0, 1)"),
        ));
    }
    if config.plant.service.trim().is_empty() {
        return Err(field(p, "plant.service", "empty"));
    }
    if let ActuatorSpec::Mpc { gain, .. } = &config.actuator
        && gain.len() != t.u0.len()
    {
        return Err(field(
            p,
            "actuator.gain",
            format!("{} rows, loop.u0 has {} inputs", gain.len(), t.u0.len()),
        ));
    }
    // The monitor's set is checked now, not at the first tick: a broken one is a bad file.
    match config.actuator.monitor() {
        Some(MonitorSpec::Switch(true)) => {
            return Err(field(
                p,
                "actuator.monitor",
                "true needs the set (`safeloop setup` writes it as [actuator.monitor]); false turns the monitor off",
            ));
        }
        Some(MonitorSpec::Set(set)) => {
            if let Err(e) = actuator::Monitor::new(set) {
                return Err(field(p, "actuator.monitor", e.to_string()));
            }
            if set.m != t.u0.len() {
                return Err(field(
                    p,
                    "actuator.monitor",
                    format!(
                        "the set has m = {}, loop.u0 has {} inputs",
                        set.m,
                        t.u0.len()
                    ),
                ));
            }
        }
        Some(MonitorSpec::Switch(false)) | None => {}
    }
    let design = match &t.design {
        Some(d) => crate::handshake::from_hex(d).map_err(|e| field(p, "loop.design", e))?,
        None => [0; 32],
    };
    let key = shell::load_key(origin, &config.network.key_file)?
        .for_loop(config.network.loop_id.unwrap_or(0));
    let log = shell::log_path(origin, config.log.as_ref());
    let period = Duration::from_secs_f64(t.period_ms / 1000.0);
    Ok(Resolved {
        config,
        text,
        key,
        design,
        period,
        log,
        origin: origin.to_path_buf(),
    })
}

/// What the daemon reports about its monitor and step 0 (level, message): a warning when the
/// actuator runs without a monitor it could have, an error when no admissible input exists
/// for x_0 (the configured `loop.u0` is held, every command is still checked).
pub fn start_notes(spec: &ActuatorSpec, status: StartStatus) -> Vec<(crate::log::Level, String)> {
    use crate::log::Level;
    let mut notes = Vec::new();
    if spec.monitor().is_none() && !matches!(spec, ActuatorSpec::SequenceBuffer {}) {
        notes.push((
            Level::Warning,
            "no admissibility monitor in [actuator]: safety depends on the controller (`safeloop setup` writes one; `monitor = false` says so on purpose)".to_string(),
        ));
    }
    match status {
        StartStatus::NoAdmissibleInput => notes.push((
            Level::Error,
            "step 0: no admissible input for the measured x_0; holding loop.u0 and refusing every inadmissible command".to_string(),
        )),
        StartStatus::Adjusted => notes.push((
            Level::Warning,
            "step 0: loop.u0 is not admissible for the measured x_0; started from an admissible input instead".to_string(),
        )),
        StartStatus::Admissible | StartStatus::Unchecked => {}
    }
    notes
}

/// Step 0's input under `loop.refuse_inadmissible_u0`: an error naming `loop.u0` when the
/// configured input was not admissible for the measured `x0` (nothing is applied then).
pub fn check_start(r: &Resolved, x0: &[f64], status: StartStatus) -> Result<(), ShellError> {
    let refused = matches!(
        status,
        StartStatus::Adjusted | StartStatus::NoAdmissibleInput
    );
    if refused && r.config.timing.refuse_inadmissible_u0 == Some(true) {
        return Err(field(
            &r.origin,
            "loop.u0",
            format!(
                "{:?} is not admissible for the measured x_0 = {x0:?} (the monitor refuses it) and \
                 loop.refuse_inadmissible_u0 is set: nothing was applied; set u0 to the input the \
                 plant holds",
                r.config.timing.u0
            ),
        ));
    }
    Ok(())
}

/// Reads and checks a configuration file.
pub fn load(path: &Path) -> Result<Resolved, ShellError> {
    let (config, text) = crate::config::load::<ActuatorConfig>(path)?;
    resolve(config, text, path)
}

/// What the command line can override.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--listen`: replaces `network.listen`.
    pub listen: Option<SocketAddr>,
    /// `--controller`: replaces `network.controller`.
    pub controller: Option<SocketAddr>,
    /// `--service`: replaces `plant.service`.
    pub service: Option<String>,
    /// `--steps`: replaces `loop.steps`.
    pub steps: Option<u64>,
    /// `--log`: replaces `log.path` (relative to the working directory).
    pub log: Option<PathBuf>,
}

/// The whole daemon: loads `config` with `overrides`, runs until SIGINT, SIGTERM or
/// `loop.steps`, and prints the summary as JSON on stdout.
pub fn main(config: &Path, overrides: Overrides) -> Result<(), ShellError> {
    let (mut cfg, text) = crate::config::load::<ActuatorConfig>(config)?;
    if let Some(a) = overrides.listen {
        cfg.network.listen = a;
    }
    if let Some(a) = overrides.controller {
        cfg.network.controller = a;
    }
    if let Some(s) = overrides.service {
        cfg.plant.service = s;
    }
    if let Some(s) = overrides.steps {
        cfg.timing.steps = Some(s);
    }
    if let Some(l) = overrides.log {
        cfg.log = Some(shell::log_override(l));
    }
    let resolved = resolve(cfg, text, config)?;
    let stop = shell::stop_on_signals()?;
    let summary = run(resolved, stop)?;
    shell::print_summary(&summary)
}

#[cfg(test)]
mod monitor_tests {
    use super::*;

    /// The `[actuator]` section `safeloop setup` writes for rg-rr on the Segway at 5 ms (the
    /// catalogue's spec), then the file edited three ways.
    #[test]
    fn the_catalogue_spec_carries_the_monitor_false_turns_it_off_and_true_alone_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let kind = sim::ControllerKind::RgRr;
        let model = plant::builtin::model("segway", kind.plant_loop(), Some(0.005)).unwrap();
        let spec = sim::catalogue::actuator_spec(
            kind,
            &model,
            &sim::ControllerOptions::default(),
            &sim::DesignCache::new(),
        )
        .unwrap();
        let key = dir.path().join("k");
        std::fs::write(&key, format!("{}\n", "ab".repeat(32))).unwrap();
        std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o600))
            .unwrap();
        let config = ActuatorConfig {
            network: Network {
                listen: "127.0.0.1:1".parse().unwrap(),
                controller: "127.0.0.1:2".parse().unwrap(),
                key_file: "k".into(),
                session: None,
                loop_id: None,
            },
            timing: LoopSection {
                period_ms: 5.0,
                u0: vec![0.0],
                steps: None,
                miss_threshold: None,
                design: None,
                refuse_inadmissible_u0: None,
            },
            actuator: spec,
            plant: PlantSection {
                service: "s".into(),
                hello_timeout_ms: None,
                state_timeout: None,
            },
            log: None,
        };
        let path = dir.path().join("actuator.toml");
        std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
        let r = load(&path).unwrap();
        assert!(r.config.actuator.monitored(), "setup wrote no monitor");
        let Some(MonitorSpec::Set(set)) = r.config.actuator.monitor() else {
            unreachable!("monitored")
        };
        let x0 = vec![0.0; set.n];
        let mut a = r.config.actuator.build(&x0, vec![0.0]).unwrap();
        assert_eq!(a.start(&x0), StartStatus::Admissible);
        assert!(start_notes(&r.config.actuator, StartStatus::Admissible).is_empty());

        let text = std::fs::read_to_string(&path).unwrap();
        let mut doc: toml::Table = toml::from_str(&text).unwrap();
        let mut with = |monitor: Option<toml::Value>| {
            let act = doc["actuator"].as_table_mut().unwrap();
            match monitor {
                Some(v) => act.insert("monitor".into(), v),
                None => act.remove("monitor"),
            };
            std::fs::write(&path, toml::to_string(&doc).unwrap()).unwrap();
            load(&path)
        };
        let off = with(Some(toml::Value::Boolean(false))).unwrap();
        assert!(!off.config.actuator.monitored());
        assert!(start_notes(&off.config.actuator, StartStatus::Unchecked).is_empty());
        let e = crate::shell::render(&with(Some(toml::Value::Boolean(true))).err().unwrap());
        assert!(e.contains("actuator.monitor"), "{e}");
        // Absent: it runs, and says that safety depends on the controller.
        let absent = with(None).unwrap();
        let notes = start_notes(&absent.config.actuator, StartStatus::NoAdmissibleInput);
        assert_eq!(notes.len(), 2, "{notes:?}");
    }
}
