//! A run log fed to the same state machines again (`safeloop replay RUN.mcap`): any output
//! that differs from the logged one is reported.
//!
//! A controller log (`safeloop-controller` or `safeloop sim`) is replayed through the controller
//! registry: each `/controller/session` record starts a controller from its initial downlink,
//! each `/controller/step` record hands it the same (step, downlink, reference) and the command
//! must be the logged one, bit for bit. An actuator log is replayed through the smart actuator:
//! each `/actuator/tick` hands it the same (step, uplink, measured state) and u_t and s_t must
//! match. Whether a command was sent in time is a fact of the run, not of the state machine,
//! and is taken from the log.

use std::fmt;
use std::path::{Path, PathBuf};

use actuator::{ActuatorSpec, SmartActuator};
use governor::Controller;
use serde::Serialize;

use crate::actuator::META_SPEC;
use crate::controller::{ControllerSection, Design, META_PERIOD, META_SECTION, design};
use crate::log::{
    ActuatorTick, ControllerStep, LogContents, LogError, LoggedMessage, Record, SessionStart,
    read_log,
};
use crate::shell::ShellError;

/// Why a log could not be replayed, or did not replay identically.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] LogError),
    /// A metadata entry does not parse.
    #[error("{}: metadata `{key}` is not {expected}", path.display())]
    Meta {
        /// The log.
        path: PathBuf,
        /// The metadata key.
        key: &'static str,
        /// What it should hold.
        expected: &'static str,
        /// Why not.
        #[source]
        source: serde_json::Error,
    },
    /// The period the controller was designed for is missing.
    #[error("{}: metadata `{META_PERIOD}` missing or not a number", path.display())]
    Period {
        /// The log.
        path: PathBuf,
    },
    /// The logged controller section does not resolve to a design.
    #[error(transparent)]
    Design(ShellError),
    /// Neither a controller nor an actuator is described in the metadata.
    #[error(
        "{}: no controller or actuator to replay (metadata has neither `{META_SECTION}` nor `{META_SPEC}`; a plant log records physics, not a state machine)",
        path.display()
    )]
    Nothing {
        /// The log.
        path: PathBuf,
    },
    /// A record does not decode as its topic's type.
    #[error("message {index} on `{topic}` is not a valid {schema}")]
    Decode {
        /// Its index in the log.
        index: usize,
        /// Its topic.
        topic: String,
        /// The record type expected.
        schema: &'static str,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// A session's controller or actuator could not be built from its initial state.
    #[error("message {index}: session {session:#x}")]
    Session {
        /// Its index in the log.
        index: usize,
        /// The session.
        session: u64,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A step record came before any session record.
    #[error("message {index}: {what} before any {session_topic} record")]
    Order {
        /// Its index in the log.
        index: usize,
        /// What came (`a controller step`).
        what: &'static str,
        /// The session topic expected first.
        session_topic: &'static str,
    },
    /// Outputs differ from the log.
    #[error("{0} outputs differ from the log")]
    Differ(u64),
    /// The log holds no step to replay.
    #[error("{}: the log holds no step to replay", path.display())]
    Empty {
        /// The log.
        path: PathBuf,
    },
}

impl ReplayError {
    /// 2 when the log is unreadable or not a replayable run (the input), 1 when it replays
    /// differently (a failed check).
    pub fn exit_code(&self) -> u8 {
        match self {
            ReplayError::Differ(_) => 1,
            ReplayError::Design(e) => e.exit_code(),
            ReplayError::Log(_)
            | ReplayError::Meta { .. }
            | ReplayError::Period { .. }
            | ReplayError::Nothing { .. }
            | ReplayError::Decode { .. }
            | ReplayError::Session { .. }
            | ReplayError::Order { .. }
            | ReplayError::Empty { .. } => 2,
        }
    }
}

/// One output that differs.
#[derive(Debug, Clone, Serialize)]
pub struct Mismatch {
    /// Which state machine.
    pub role: &'static str,
    /// The step.
    pub step: u64,
    /// What was logged.
    pub logged: String,
    /// What the replay produced.
    pub replayed: String,
}

/// What a replay checked.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// Controller steps recomputed.
    pub controller_steps: u64,
    /// Controller sessions restarted.
    pub controller_sessions: u64,
    /// Actuator steps re-applied.
    pub actuator_steps: u64,
    /// Actuator sessions restarted.
    pub actuator_sessions: u64,
    /// The outputs that differ (the first 20).
    pub mismatches: Vec<Mismatch>,
    /// How many outputs differ in all.
    pub mismatch_count: u64,
    /// The log was cut short (a killed process); everything readable was replayed.
    pub truncated: bool,
}

impl ReplayReport {
    fn mismatch(&mut self, role: &'static str, step: u64, logged: String, replayed: String) {
        self.mismatch_count += 1;
        if self.mismatches.len() < 20 {
            self.mismatches.push(Mismatch {
                role,
                step,
                logged,
                replayed,
            });
        }
    }

    /// The report as text: one line of counts ending in `identical` or how many outputs
    /// differ, then one line per mismatch kept.
    pub fn display<'a>(&'a self, log: &'a Path) -> impl fmt::Display + 'a {
        Shown { report: self, log }
    }

    /// Fails when an output differs or when the log at `log` held no step at all.
    pub fn verdict(&self, log: &Path) -> Result<(), ReplayError> {
        if self.mismatch_count > 0 {
            return Err(ReplayError::Differ(self.mismatch_count));
        }
        if self.controller_steps + self.actuator_steps == 0 {
            return Err(ReplayError::Empty {
                path: log.to_path_buf(),
            });
        }
        Ok(())
    }
}

struct Shown<'a> {
    report: &'a ReplayReport,
    log: &'a Path,
}

impl fmt::Display for Shown<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.report;
        write!(
            f,
            "{}: replayed {} controller steps ({} sessions) and {} actuator steps ({} sessions){}: {}",
            self.log.display(),
            r.controller_steps,
            r.controller_sessions,
            r.actuator_steps,
            r.actuator_sessions,
            if r.truncated {
                " from a log cut short"
            } else {
                ""
            },
            if r.mismatch_count == 0 {
                "identical".to_string()
            } else {
                format!("{} outputs differ", r.mismatch_count)
            }
        )?;
        for m in &r.mismatches {
            write!(
                f,
                "\n  {} step {}: logged {} replayed {}",
                m.role, m.step, m.logged, m.replayed
            )?;
        }
        Ok(())
    }
}

fn decode<T: Record>(m: &LoggedMessage, index: usize) -> Result<T, ReplayError> {
    serde_json::from_value(m.json.clone()).map_err(|source| ReplayError::Decode {
        index,
        topic: m.topic.clone(),
        schema: T::SCHEMA_NAME,
        source,
    })
}

/// The controller design and the actuator spec the log's metadata describes.
fn machines(
    contents: &LogContents,
    path: &Path,
) -> Result<(Option<Design>, Option<ActuatorSpec>), ReplayError> {
    let meta = &contents.meta;
    let controller_design = match meta.get(META_SECTION) {
        Some(json) => {
            let section: ControllerSection =
                serde_json::from_str(json).map_err(|source| ReplayError::Meta {
                    path: path.to_path_buf(),
                    key: META_SECTION,
                    expected: "a controller section",
                    source,
                })?;
            let period_s: f64 = meta
                .get(META_PERIOD)
                .and_then(|p| p.parse().ok())
                .ok_or_else(|| ReplayError::Period {
                    path: path.to_path_buf(),
                })?;
            Some(design(&section, period_s, path).map_err(ReplayError::Design)?)
        }
        None => None,
    };
    let actuator_spec: Option<ActuatorSpec> = match meta.get(META_SPEC) {
        Some(json) => Some(
            serde_json::from_str(json).map_err(|source| ReplayError::Meta {
                path: path.to_path_buf(),
                key: META_SPEC,
                expected: "an actuator section",
                source,
            })?,
        ),
        None => None,
    };
    if controller_design.is_none() && actuator_spec.is_none() {
        return Err(ReplayError::Nothing {
            path: path.to_path_buf(),
        });
    }
    Ok((controller_design, actuator_spec))
}

/// Replays the log at `path`, its designs built in memory.
pub fn replay(path: &Path) -> Result<ReplayReport, ReplayError> {
    replay_with(path, &sim::DesignCache::new())
}

/// [`replay`] with the designs taken from `cache` (a caller replaying many logs of one
/// design builds it once).
pub fn replay_with(path: &Path, cache: &sim::DesignCache) -> Result<ReplayReport, ReplayError> {
    let contents = read_log(path)?;
    let mut report = ReplayReport {
        truncated: contents.truncated,
        ..ReplayReport::default()
    };
    let (controller_design, actuator_spec) = machines(&contents, path)?;
    let mut controller: Option<Box<dyn Controller>> = None;
    let mut act: Option<Box<dyn SmartActuator>> = None;
    for (i, m) in contents.messages.iter().enumerate() {
        match m.topic.as_str() {
            "/controller/session" => {
                let Some(d) = &controller_design else {
                    continue;
                };
                let s: SessionStart = decode(m, i)?;
                let built = sim::catalogue::controller(
                    d.section.name,
                    &d.model,
                    &s.initial,
                    &d.options,
                    cache,
                )
                .map_err(|e| ReplayError::Session {
                    index: i,
                    session: s.session,
                    source: Box::new(e),
                })?;
                controller = Some(built);
                report.controller_sessions += 1;
            }
            "/controller/step" => {
                let Some(c) = controller.as_mut() else {
                    if controller_design.is_some() {
                        return Err(ReplayError::Order {
                            index: i,
                            what: "a controller step",
                            session_topic: "/controller/session",
                        });
                    }
                    continue;
                };
                let s: ControllerStep = decode(m, i)?;
                let cmd = c.compute(s.step, s.downlink.as_ref(), &s.r);
                report.controller_steps += 1;
                if cmd != s.command {
                    report.mismatch(
                        "controller",
                        s.step,
                        format!("{:?}", s.command),
                        format!("{cmd:?}"),
                    );
                }
            }
            "/actuator/session" => {
                let Some(spec) = &actuator_spec else { continue };
                let s: SessionStart = decode(m, i)?;
                let built = spec.build(&s.initial.x, s.initial.u.clone()).map_err(|e| {
                    ReplayError::Session {
                        index: i,
                        session: s.session,
                        source: Box::new(e),
                    }
                })?;
                act = Some(built);
                report.actuator_sessions += 1;
            }
            "/actuator/tick" => {
                let Some(a) = act.as_mut() else {
                    if actuator_spec.is_some() {
                        return Err(ReplayError::Order {
                            index: i,
                            what: "an actuator tick",
                            session_topic: "/actuator/session",
                        });
                    }
                    continue;
                };
                let s: ActuatorTick = decode(m, i)?;
                let u = a.apply(s.step, s.uplink.as_ref(), &s.x);
                let st = a.status();
                report.actuator_steps += 1;
                if u != s.u || st != s.s {
                    report.mismatch(
                        "actuator",
                        s.step,
                        format!("u {:?} s {:?}", s.u, s.s),
                        format!("u {u:?} s {st:?}"),
                    );
                }
            }
            _ => {}
        }
    }
    Ok(report)
}
