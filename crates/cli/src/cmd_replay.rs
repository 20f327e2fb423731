//! `safeloop replay RUN.mcap`: feeds the logged inputs of a run to the same state machines again
//! and fails if any output differs.
//!
//! A controller log (`safeloop-controller` or `safeloop sim`) is replayed through the controller
//! registry: each `/controller/session` record starts a controller from its initial downlink,
//! each `/controller/step` record hands it the same (step, downlink, reference) and the command
//! must be the logged one, bit for bit. An actuator log is replayed through the smart actuator:
//! each `/actuator/tick` hands it the same (step, uplink, measured state) and u_t and s_t must
//! match. Whether a command was sent in time is a fact of the run, not of the state machine,
//! and is taken from the log.

use std::path::{Path, PathBuf};

use actuator::{ActuatorSpec, SmartActuator};
use anyhow::{Context, Result};
use clap::Args;
use daemon::log::{ActuatorTick, ControllerStep, LoggedMessage, Record, SessionStart, read_log};
use governor::Controller;
use serde::Serialize;
use sim::config::{ControllerSection, META_PERIOD, META_SECTION, META_SPEC};

use crate::error::CmdError;

/// `safeloop replay` arguments.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// The MCAP log of a daemon or of `safeloop sim --log`.
    pub log: PathBuf,
    /// Draw the logged run (tracked output, tilt, input, arrivals) to this PNG.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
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

fn decode<T: Record>(m: &LoggedMessage, i: usize) -> Result<T> {
    serde_json::from_value(m.json.clone()).with_context(|| {
        format!(
            "message {i} on `{}` is not a valid {}",
            m.topic,
            T::SCHEMA_NAME
        )
    })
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
}

/// Replays the log at `path`.
pub fn replay(path: &Path) -> Result<ReplayReport> {
    let contents = read_log(path)?;
    let meta = &contents.meta;
    let mut report = ReplayReport {
        truncated: contents.truncated,
        ..ReplayReport::default()
    };
    let controller_design = match meta.get(META_SECTION) {
        Some(json) => {
            let section: ControllerSection = serde_json::from_str(json).with_context(|| {
                format!(
                    "{}: metadata `{}` is not a controller section",
                    path.display(),
                    META_SECTION
                )
            })?;
            let period_s: f64 = meta
                .get(META_PERIOD)
                .and_then(|p| p.parse().ok())
                .with_context(|| {
                    format!(
                        "{}: metadata `{}` missing or not a number",
                        path.display(),
                        META_PERIOD
                    )
                })?;
            Some(
                section
                    .resolve(period_s, path)
                    .with_context(|| format!("{}: controller section", path.display()))?,
            )
        }
        None => None,
    };
    let actuator_spec: Option<ActuatorSpec> = match meta.get(META_SPEC) {
        Some(json) => Some(serde_json::from_str(json).with_context(|| {
            format!(
                "{}: metadata `{}` is not an actuator section",
                path.display(),
                META_SPEC
            )
        })?),
        None => None,
    };
    if controller_design.is_none() && actuator_spec.is_none() {
        return Err(CmdError::input(
            path,
            format!(
                "no controller or actuator to replay (metadata has neither `{}` nor `{}`; a plant log records physics, not a state machine)",
                META_SECTION,
                META_SPEC
            ),
        )
        .into());
    }
    let cache = sim::DesignCache::new();
    let mut controller: Option<Box<dyn Controller>> = None;
    let mut act: Option<Box<dyn SmartActuator>> = None;
    for (i, m) in contents.messages.iter().enumerate() {
        match m.topic.as_str() {
            "/controller/session" => {
                let Some(d) = &controller_design else {
                    continue;
                };
                let s: SessionStart = decode(m, i)?;
                controller = Some(
                    sim::catalogue::controller(
                        d.section.name,
                        &d.model,
                        &s.initial,
                        &d.options,
                        &cache,
                    )
                    .with_context(|| format!("message {i}: session {:#x}", s.session))?,
                );
                report.controller_sessions += 1;
            }
            "/controller/step" => {
                let Some(c) = controller.as_mut() else {
                    if controller_design.is_some() {
                        return Err(CmdError::input(
                            path,
                            format!(
                                "message {i}: a controller step before any /controller/session record"
                            ),
                        )
                        .into());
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
                act = Some(
                    spec.build(&s.initial.x, s.initial.u.clone())
                        .with_context(|| format!("message {i}: session {:#x}", s.session))?,
                );
                report.actuator_sessions += 1;
            }
            "/actuator/tick" => {
                let Some(a) = act.as_mut() else {
                    if actuator_spec.is_some() {
                        return Err(CmdError::input(
                            path,
                            format!(
                                "message {i}: an actuator tick before any /actuator/session record"
                            ),
                        )
                        .into());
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

/// Runs `safeloop replay`.
pub fn run(args: ReplayArgs) -> Result<()> {
    let report = replay(&args.log)?;
    if let Some(png) = &args.plot {
        crate::plot::plot_log(png, &args.log)?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{}: replayed {} controller steps ({} sessions) and {} actuator steps ({} sessions){}: {}",
            args.log.display(),
            report.controller_steps,
            report.controller_sessions,
            report.actuator_steps,
            report.actuator_sessions,
            if report.truncated {
                " from a log cut short"
            } else {
                ""
            },
            if report.mismatch_count == 0 {
                "identical".to_string()
            } else {
                format!("{} outputs differ", report.mismatch_count)
            }
        );
        for m in &report.mismatches {
            println!(
                "  {} step {}: logged {} replayed {}",
                m.role, m.step, m.logged, m.replayed
            );
        }
    }
    if report.mismatch_count > 0 {
        return Err(CmdError::Mismatch {
            count: report.mismatch_count,
        }
        .into());
    }
    if report.controller_steps + report.actuator_steps == 0 {
        return Err(CmdError::input(&args.log, "the log holds no step to replay").into());
    }
    Ok(())
}
