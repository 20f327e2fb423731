//! Replay of a multi-agent controller log: the same design from the logged configuration, the
//! logged initial condition, resets, feedback and references fed to a fresh [`MultiRg`]; every
//! command must come out bit for bit as logged.

use std::path::Path;

use multi::MultiRg;
use multi::controller::Feedback;
use nalgebra::DVector;
use serde::Serialize;

use super::records::{MultiStart, MultiStep};
use super::{MultiConfig, ROLE};
use crate::log::read_log;
use crate::shell::{ShellError, field};

/// What a replay found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MultiReplay {
    /// Joint steps replayed.
    pub steps: u64,
    /// Commands compared (selected agents).
    pub commands: u64,
    /// Steps whose commands differ from the log, first few.
    pub mismatches: Vec<u64>,
    /// Number of steps that differ.
    pub mismatch_count: u64,
    /// The log was cut short (a killed controller): everything before the cut was replayed.
    pub truncated: bool,
}

/// Replays the multi-agent controller log at `path`.
pub fn replay(path: &Path) -> Result<MultiReplay, ShellError> {
    let log = read_log(path)?;
    if log.meta.role() != Some(ROLE) {
        return Err(field(
            path,
            "safeloop.role",
            format!("not a {ROLE} log (role {:?})", log.meta.role()),
        ));
    }
    let text = log
        .meta
        .entries
        .get("config")
        .cloned()
        .ok_or_else(|| field(path, "safeloop.config", "no configuration in the log"))?;
    let cfg: MultiConfig = crate::config::parse(&text, path)?;
    let plan = super::plan(&cfg, path)?;
    let starts = log.records::<MultiStart>("/multi/start")?;
    let Some((_, start)) = starts.into_iter().next() else {
        return Ok(MultiReplay {
            truncated: log.truncated,
            ..MultiReplay::default()
        });
    };
    let mut rg = MultiRg::new(
        plan.design.clone(),
        super::run::scheduler(&plan, cfg.multi.colouring.unwrap_or(false)),
        DVector::from_vec(start.x0),
        DVector::from_vec(start.u0),
    );
    let mut out = MultiReplay {
        truncated: log.truncated,
        ..MultiReplay::default()
    };
    let blocks: Vec<usize> = cfg.multi.agents.iter().map(|a| a.block).collect();
    let na = plan.design.system.n_actuators();
    for (_, s) in log.records::<MultiStep>("/multi/step")? {
        for r in &s.resets {
            if let Some(b) = blocks.get(r.agent) {
                rg.reset_agent(*b, s.step, &r.x, &r.u);
            }
        }
        let mut fb: Vec<Option<(Vec<f64>, Vec<f64>)>> = vec![None; na];
        for (i, f) in s.feedback.iter().enumerate() {
            if let Some(b) = blocks.get(i) {
                fb[*b] = f.clone();
            }
        }
        let acks: Vec<Option<&[f64]>> = fb
            .iter()
            .map(|f| f.as_ref().map(|(_, u)| u.as_slice()))
            .collect();
        let meas: Vec<Option<&[f64]>> = fb
            .iter()
            .map(|f| f.as_ref().map(|(x, _)| x.as_slice()))
            .collect();
        let cmds = rg.step(
            s.step,
            &Feedback {
                acks: &acks,
                measurements: &meas,
            },
            &DVector::from_vec(s.r.clone()),
        );
        out.steps += 1;
        let same = blocks.iter().enumerate().all(|(i, b)| {
            let ours = cmds[*b].as_ref().map(|v| v.as_slice().to_vec());
            let logged = s.commands.get(i).cloned().flatten();
            let bits = |v: &Option<Vec<f64>>| {
                v.as_ref()
                    .map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            };
            bits(&ours) == bits(&logged)
        });
        out.commands += s.commands.iter().filter(|c| c.is_some()).count() as u64;
        if !same {
            out.mismatch_count += 1;
            if out.mismatches.len() < 10 {
                out.mismatches.push(s.step);
            }
        }
    }
    Ok(out)
}
