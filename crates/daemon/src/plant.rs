//! `safeloop-plant`: the plant process next to the actuator, a thin shell around
//! [`plant::process::PlantProcess`].
//!
//! It answers the actuator over the iceoryx2 link ([`crate::plant_link`], lock-step: one
//! period per input), logs one `/plant/state` record per step with the **true** state, and
//! prints its statistics as one line of JSON on stdout when it stops (SIGINT, SIGTERM, or
//! `--steps N` inputs).
//!
//! ```toml
//! [plant]
//! model = "segway"            # segway | segway-nonlinear | double-integrator | path/to/model.toml
//! loop = "pre-stabilized"     # pre-stabilized (Reference Governor) | open-loop (MPC)
//! # period_ms = 5.0           # default: the model's own (10 ms); must equal the actuator's
//! # x0 = [0.0, 0.0, 0.0, 0.0] # true initial state (default: at rest)
//! # disturbance = "none"      # none | uniform (in W) | vertices (of W)
//! # seed = 1                  # disturbance and sensor noise, derived as `safeloop sim --seed`
//!
//! [link]
//! service = "safeloop/segway" # the iceoryx2 service prefix, the actuator's [plant] service
//!
//! [log]
//! path = "plant.mcap"         # optional; relative to this file
//! ```
//!
//! Paths in the file (a model file, the log) are relative to the file's directory.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use plant::builtin;
use plant::disturbance::{Disturbance, DisturbanceMode, StreamSeeds};
use plant::file::is_model_file;
use plant::process::{PlantProcess, ProcessError, Stats, StepRecord};
use plant::{Loop, PlantError};
use serde::{Deserialize, Serialize};

use crate::config::resolve_relative;
use crate::log::{Level, PlantState, RunMeta};
use crate::plant_link::{InputEvent, LinkError, MAX_INPUTS, MAX_STATES, PlantLink};
use crate::shell::{self, LogSection, ShellError, ShellLog};

/// The topic of the per-step records.
pub const STATE_TOPIC: &str = "/plant/state";

/// How long one wait for the actuator lasts before the stop flag is looked at again.
pub const POLL: Duration = Duration::from_millis(100);

/// Warnings (refused or ignored inputs, malformed messages) logged one by one before they are
/// only counted: an actuator gone wrong must not flood the log with flushes.
const WARN_LIMIT: u64 = 100;

/// The configuration file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// The simulated plant.
    pub plant: PlantSection,
    /// The iceoryx2 link.
    #[serde(default)]
    pub link: LinkSection,
    /// The run log.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<LogSection>,
}

/// `[plant]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// A builtin plant name or a model file `*.toml`.
    pub model: String,
    /// `pre-stabilized` or `open-loop`.
    #[serde(rename = "loop")]
    pub loop_kind: String,
    /// Sampling period in milliseconds (default: the model's own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_ms: Option<f64>,
    /// True initial state (default: zeros).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x0: Option<Vec<f64>>,
    /// `none`, `uniform` or `vertices`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<String>,
    /// Seed of the disturbance and sensor-noise streams.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// `[link]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSection {
    /// The iceoryx2 service prefix.
    #[serde(default = "default_service")]
    pub service: String,
}

fn default_service() -> String {
    "safeloop/default".into()
}

impl Default for LinkSection {
    fn default() -> Self {
        LinkSection {
            service: default_service(),
        }
    }
}

/// What the command line can override, and how long to run.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--service`: replaces `link.service`.
    pub service: Option<String>,
    /// `--log`: replaces `log.path` (relative to the working directory).
    pub log: Option<PathBuf>,
    /// `--steps N`: stop after N inputs were applied.
    pub steps: Option<u64>,
}

/// A configuration checked and turned into the things the daemon runs.
pub struct Setup {
    /// The plant process, at x0.
    pub process: PlantProcess,
    /// The link's service prefix.
    pub service: String,
    /// The log file, if any.
    pub log: Option<PathBuf>,
    /// The period in seconds.
    pub period: f64,
    /// The run metadata for the log.
    pub meta: RunMeta,
}

impl std::fmt::Debug for Setup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Setup")
            .field("service", &self.service)
            .field("log", &self.log)
            .field("period", &self.period)
            .finish_non_exhaustive()
    }
}

/// Checks `cfg` (read from `path`, whose text is `text`) and builds the plant process.
pub fn setup(
    path: &Path,
    text: &str,
    cfg: &PlantConfig,
    overrides: &Overrides,
) -> Result<Setup, ShellError> {
    let field = |key: &'static str, reason: String| shell::field(path, key, reason);
    let p = &cfg.plant;
    let lp = match p.loop_kind.trim() {
        "pre-stabilized" => Loop::PreStabilized,
        "open-loop" => Loop::OpenLoop,
        other => {
            return Err(field(
                "plant.loop",
                format!("unknown loop `{other}`: expected pre-stabilized or open-loop"),
            ));
        }
    };
    let period = match p.period_ms {
        None => None,
        Some(ms) if ms.is_finite() && ms > 0.0 => Some(ms / 1000.0),
        Some(ms) => {
            return Err(field(
                "plant.period_ms",
                format!("{ms} is not a positive finite number of milliseconds"),
            ));
        }
    };
    let mode: DisturbanceMode = match &p.disturbance {
        None => DisturbanceMode::None,
        Some(s) => s.parse().map_err(|e| field("plant.disturbance", e))?,
    };
    let seed = p.seed.unwrap_or(1);
    let seeds = StreamSeeds::from_seed(seed);
    let model_name = if is_model_file(&p.model) {
        resolve_relative(path, Path::new(&p.model))
            .display()
            .to_string()
    } else {
        p.model.clone()
    };
    let plant = builtin::plant(&model_name, lp, period, seeds.sensors)
        .map_err(|e: PlantError| field("plant.model", e.to_string()))?;
    let model = plant.model().clone();
    if model.n() > MAX_STATES {
        return Err(field(
            "plant.model",
            format!(
                "{} states, the plant link carries at most {MAX_STATES}",
                model.n()
            ),
        ));
    }
    if model.m() > MAX_INPUTS {
        return Err(field(
            "plant.model",
            format!(
                "{} inputs, the plant link carries at most {MAX_INPUTS}",
                model.m()
            ),
        ));
    }
    let x0 = p.x0.clone().unwrap_or_else(|| vec![0.0; model.n()]);
    let disturbance = Disturbance::new(mode, model.bw.clone(), seeds.disturbance);
    let process = PlantProcess::new(plant, disturbance, &x0).map_err(|e| match e {
        ProcessError::X0 { reason } => field("plant.x0", reason),
        other => field("plant.x0", other.to_string()),
    })?;

    let service = match &overrides.service {
        Some(s) => s.clone(),
        None => cfg.link.service.clone(),
    };
    if service.trim().is_empty() {
        let key = if overrides.service.is_some() {
            "--service"
        } else {
            "link.service"
        };
        return Err(field(key, "the service name is empty".into()));
    }
    let log = match &overrides.log {
        Some(l) => Some(l.clone()),
        None => shell::log_path(path, cfg.log.as_ref()),
    };
    let meta = RunMeta::new("plant")
        .with("config", text)
        .with("plant", p.model.as_str())
        .with("loop", p.loop_kind.as_str())
        .with("period_ms", (model.period * 1000.0).to_string())
        .with("disturbance", mode.to_string())
        .with("seed", seed.to_string())
        .with("service", service.as_str())
        .with("version", env!("CARGO_PKG_VERSION"));
    Ok(Setup {
        process,
        service,
        log,
        period: model.period,
        meta,
    })
}

fn log_record(r: StepRecord) -> PlantState {
    PlantState {
        step: r.step,
        time: r.time,
        x: r.x,
        x_meas: r.x_meas,
        u: r.u,
        y: r.y,
        violation: r.violation,
        max_excess: r.max_excess,
        fallen: r.fallen,
    }
}

/// Counts warnings and says whether this one is still logged.
struct Limiter {
    seen: u64,
}

impl Limiter {
    fn admit(&mut self) -> Option<String> {
        self.seen += 1;
        match self.seen {
            n if n < WARN_LIMIT => Some(String::new()),
            WARN_LIMIT => Some(format!(
                " (warning {WARN_LIMIT}: further ones are only counted)"
            )),
            _ => None,
        }
    }
}

/// Answers one message of the actuator; a link failure ends the run.
fn on_event(
    ev: InputEvent,
    p: &mut PlantProcess,
    link: &mut PlantLink,
    log: &ShellLog,
    warn: &mut Limiter,
) -> Result<(), LinkError> {
    match ev {
        InputEvent::Hello { session } => {
            let fresh = p.session() != Some(session);
            let s = p.on_hello(session);
            link.publish_state(s.session, s.step, &s.x, s.fallen)?;
            if fresh {
                log.event(
                    Level::Info,
                    format!("HELLO of session {session:#x}: x0 = {:?}", s.x),
                );
            }
        }
        InputEvent::Input { session, step, u } => match p.on_input(session, step, &u) {
            Ok(st) => {
                let s = &st.state;
                link.publish_state(s.session, s.step, &s.x, s.fallen)?;
                if let Some(e) = &st.refused
                    && let Some(note) = warn.admit()
                {
                    log.event(
                        Level::Warning,
                        format!("refused: {e}; held {:?}{note}", st.record.u),
                    );
                }
                log.write(STATE_TOPIC, log_record(st.record));
            }
            Err(e) => {
                if let Some(note) = warn.admit() {
                    log.event(Level::Warning, format!("ignored: {e}{note}"));
                }
            }
        },
        InputEvent::Bye { session } => {
            if p.on_bye(session) {
                log.event(Level::Info, format!("BYE of session {session:#x}"));
            }
        }
    }
    Ok(())
}

/// Serves the actuator until `stop` is set, the link fails, or `steps` inputs were applied.
/// Prints the ready line on stderr once the link is open; returns the statistics.
pub fn serve(mut setup: Setup, steps: Option<u64>, stop: &AtomicBool) -> Result<Stats, ShellError> {
    // Before the log: a second plant on a service must not touch anything of the first.
    let _lock = crate::service_lock::acquire(&setup.service)?;
    let log = ShellLog::open(setup.log.as_deref(), &setup.meta)?;
    let mut link = match PlantLink::open(&setup.service) {
        Ok(l) => l,
        Err(e) => {
            log.event(Level::Fatal, e.to_string());
            let _ = log.finish();
            return Err(e.into());
        }
    };
    let model = setup.process.model();
    eprintln!(
        "safeloop-plant: ready on service {} (plant `{}`, {} states, {} inputs, period {} ms)",
        setup.service,
        model.name,
        model.n(),
        model.m(),
        setup.period * 1000.0
    );
    log.event(
        Level::Info,
        format!(
            "ready on service {}, x0 = {:?}",
            setup.service,
            setup.process.true_state()
        ),
    );

    // After the log thread started: it keeps the ordinary priority.
    crate::realtime::promote_or_note("safeloop-plant", crate::realtime::Role::Step);
    let p = &mut setup.process;
    let mut warn = Limiter { seen: 0 };
    let result = loop {
        if stop.load(Ordering::Relaxed) || steps.is_some_and(|n| p.stats().steps >= n) {
            break Ok(());
        }
        let ev = match link.recv(POLL) {
            Ok(Some(ev)) => ev,
            Ok(None) => continue,
            Err(e @ LinkError::BadMessage { .. }) => {
                if let Some(note) = warn.admit() {
                    log.event(Level::Warning, format!("{e}{note}"));
                }
                continue;
            }
            Err(e) => break Err(e),
        };
        if let Err(e) = on_event(ev, p, &mut link, &log, &mut warn) {
            break Err(e);
        }
    };
    let stats = p.stats().clone();
    match &result {
        Ok(()) => log.event(
            Level::Info,
            format!(
                "stopped after {} steps: {}",
                stats.steps,
                serde_json::to_string(&stats).unwrap_or_default()
            ),
        ),
        Err(e) => log.event(Level::Fatal, e.to_string()),
    }
    log.finish()?;
    result?;
    Ok(stats)
}

/// The whole daemon: loads `config` with `overrides`, serves until SIGINT, SIGTERM or
/// `--steps`, and prints the statistics as JSON on stdout.
pub fn main(config: &Path, overrides: Overrides) -> Result<(), ShellError> {
    let (cfg, text) = crate::config::load::<PlantConfig>(config)?;
    let setup = setup(config, &text, &cfg, &overrides)?;
    let stop = shell::stop_on_signals()?;
    let stats = serve(setup, overrides.steps, &stop)?;
    shell::print_summary(&stats)
}
