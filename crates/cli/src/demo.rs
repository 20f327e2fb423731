//! `safeloop demo`: the Segway under a bad channel, one row per controller, every controller on
//! the same channel and disturbance realization (same seed), so the rows differ only by design.

use std::fmt::Write as _;

use netem::channel::ChannelSpec;
use serde::Serialize;

use crate::controllers;
use crate::sim::{DisturbanceMode, LoopInfo, Reference, SimConfig, SimError, StepRecord, Summary};

/// The controllers the demo compares, in table order. Names not (yet) registered in
/// [`controllers::NAMES`] are skipped, so a newly registered controller joins the demo.
pub const DEMO_CONTROLLERS: &[&str] = &["none", "rg-event", "rg-rr", "rg-au", "mpc"];

/// The demo's channel on both links: Gilbert-Elliott with long bursts. Good state 1 s on
/// average (98% arrivals), bad state 0.5 s on average (5% arrivals); 67% arrivals overall.
pub const DEMO_CHANNEL: &str = "gilbert-elliott:0.01,0.02,0.05,0.98";

/// The scenario of one demo row.
pub fn demo_config(controller: &str, seed: u64) -> Result<SimConfig, SimError> {
    let channel: ChannelSpec = DEMO_CHANNEL
        .parse()
        .map_err(|e| SimError::Internal(format!("demo channel: {e}")))?;
    let reference: Reference = "step:5"
        .parse()
        .map_err(|e| SimError::Internal(format!("demo reference: {e}")))?;
    let mut cfg = SimConfig::new("segway", controller, reference, channel);
    cfg.period = Some(0.01);
    cfg.duration = 8.0;
    cfg.seed = seed;
    cfg.disturbance = DisturbanceMode::Uniform;
    Ok(cfg)
}

/// One controller's result.
#[derive(Debug, Clone, Serialize)]
pub struct DemoRow {
    /// Summary of the run.
    #[serde(flatten)]
    pub summary: Summary,
    /// Every step (not serialized: the JSON stays a summary).
    #[serde(skip)]
    pub records: Vec<StepRecord>,
    /// Loop description, for plotting.
    #[serde(skip)]
    pub info: LoopInfo,
}

/// The controllers of [`DEMO_CONTROLLERS`] that exist today.
pub fn available_controllers() -> Vec<&'static str> {
    DEMO_CONTROLLERS
        .iter()
        .copied()
        .filter(|c| controllers::NAMES.contains(c))
        .collect()
}

/// Runs every available demo controller once with `seed`.
pub fn run_demo(seed: u64) -> Result<Vec<DemoRow>, SimError> {
    available_controllers()
        .into_iter()
        .map(|c| {
            let cfg = demo_config(c, seed)?;
            let (info, stats, records) = cfg.run_one(seed, true)?;
            let summary = Summary::new(&info, seed, std::slice::from_ref(&stats));
            Ok(DemoRow {
                summary,
                records,
                info,
            })
        })
        .collect()
}

/// The comparison table, one row per controller.
pub fn table(rows: &[DemoRow]) -> String {
    let mut out = String::new();
    let Some(first) = rows.first() else {
        return out;
    };
    let s0 = &first.summary;
    let _ = writeln!(
        out,
        "plant {} (T = {} s), reference {}, {} s, disturbance {}",
        s0.plant, s0.period_s, s0.reference, s0.duration_s, s0.disturbance
    );
    let _ = writeln!(out, "channel (both links) {}, seed {}", s0.uplink, s0.seed);
    let _ = writeln!(out);

    let mut header = vec!["controller".to_string(), "violations".to_string()];
    for o in &s0.outputs {
        header.push(match o.upper.or(o.lower.map(f64::abs)) {
            Some(l) => format!("max |{}| (limit {l})", o.name),
            None => format!("max |{}|", o.name),
        });
    }
    header.push("settling".into());
    header.push("longest b/o up / down".into());
    let mut body: Vec<Vec<String>> = Vec::new();
    for row in rows {
        let s = &row.summary;
        let mut cells = vec![s.controller.clone(), s.violations.to_string()];
        cells.extend(s.outputs.iter().map(|o| format!("{:.4}", o.max_abs)));
        cells.push(match s.settling_time_s {
            Some(t) => format!("{t:.2} s"),
            None if s.fallen > 0 => "fell".to_string(),
            None => "never".to_string(),
        });
        cells.push(format!(
            "{:.2} s / {:.2} s",
            s.longest_blackout.uplink as f64 * s.period_s,
            s.longest_blackout.downlink as f64 * s.period_s
        ));
        body.push(cells);
    }
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            std::iter::once(&header)
                .chain(&body)
                .map(|r| r[c].chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| {
        let mut l = String::new();
        for (c, cell) in cells.iter().enumerate() {
            if c == 0 {
                let _ = write!(l, "{cell:<w$}", w = widths[c]);
            } else {
                let _ = write!(l, "  {cell:>w$}", w = widths[c]);
            }
        }
        l
    };
    let head = line(&header);
    let _ = writeln!(out, "{head}");
    let _ = writeln!(out, "{}", "-".repeat(head.chars().count()));
    for cells in &body {
        let _ = writeln!(out, "{}", line(cells));
    }
    out
}
