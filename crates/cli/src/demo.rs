//! `safeloop demo`: the Segway under a bad channel, one row per controller, every controller on
//! the same channel and disturbance realization (same seed), so the rows differ only by design.

use std::fmt::Write as _;

use netem::channel::ChannelSpec;
use serde::Serialize;

use crate::sim::{
    ControllerKind, DesignCache, DisturbanceMode, LoopInfo, Reference, SimConfig, SimError,
    StepRecord, Summary,
};

/// The controllers the demo compares, in table order: every kind of the catalogue, so a new
/// kind joins the demo by being added to [`ControllerKind::ALL`].
pub const DEMO_CONTROLLERS: &[ControllerKind] = ControllerKind::ALL;

/// The bundled bad channel (both links), compiled into the binary so the demo needs no files:
/// a synthetic heavy-tailed trace at T = 5 ms, loss 0.7 for 15 s with blackouts over 100
/// packets (traces/README.md).
pub const DEMO_TRACE: &str = include_str!("../../../traces/bad.trace");

/// How the demo's channel is labelled.
pub const DEMO_CHANNEL: &str = "trace:traces/bad.trace (bundled)";

/// The MPC rows repeated with disturbances at the vertices of W: the nominal MPC for Tracking
/// (thesis ch. 4) rides its limits and exceeds them, the tube-based `mpc-tracking-robust` does
/// not (its proof: `governor::mpc::robust`).
pub const DEMO_DISTURBED: &[ControllerKind] = &[
    ControllerKind::MpcTracking,
    ControllerKind::MpcTrackingRobust,
];

/// The best RG design at 5 ms (docs/rg-design.md): Reference Reset on the Segway with the
/// printed A.2 K used at 5 ms and W scaled, the model file `docs/models/segway-5ms-printed-k.toml`
/// compiled into the binary. Shown next to the builtin rows, which use the dlqr inner loop.
pub const DEMO_BEST_RG: &str = include_str!("../../../docs/models/segway-5ms-printed-k.toml");

/// How the best RG design's row is labelled.
pub const DEMO_BEST_RG_LABEL: &str = "rg-rr, printed A.2 K";

/// The scenario of one demo row: the Segway at 5 ms, a 5 m step, no disturbance realized (the
/// governors still plan for W); the rows of [`DEMO_DISTURBED`] are then repeated with
/// disturbances at the vertices of W.
pub fn demo_config(controller: ControllerKind, seed: u64) -> Result<SimConfig, SimError> {
    let reference: Reference = "step:5"
        .parse()
        .map_err(|e| SimError::Internal(format!("demo reference: {e}")))?;
    // The channel spec is replaced by the embedded trace in `run_one_demo`.
    let mut cfg = SimConfig::new("segway", controller, reference, ChannelSpec::Perfect);
    cfg.period = Some(0.005);
    cfg.duration = 25.0;
    cfg.seed = seed;
    cfg.disturbance = DisturbanceMode::None;
    Ok(cfg)
}

/// One demo run on the embedded trace.
fn run_one_demo(
    cfg: &SimConfig,
    seed: u64,
    cache: &DesignCache,
) -> Result<(LoopInfo, crate::sim::RunStats, Vec<StepRecord>), SimError> {
    let trace = netem::trace::TraceFile::parse(DEMO_TRACE)
        .map_err(|e| SimError::Internal(format!("bundled trace: {e}")))?;
    let (mut parts, mut info) = cfg.parts(seed, cache)?;
    let period = cfg.period.unwrap_or(0.005);
    let replay = |link| {
        netem::channel::TraceReplay::from_trace(&trace, "traces/bad.trace", link, period)
            .map_err(|e| SimError::Internal(format!("bundled trace: {e}")))
    };
    parts.uplink = Box::new(replay(netem::channel::Link::Uplink)?);
    parts.downlink = Box::new(replay(netem::channel::Link::Downlink)?);
    info.uplink = DEMO_CHANNEL.to_string();
    info.downlink = DEMO_CHANNEL.to_string();
    let (stats, records) = crate::sim::Engine::new(parts)?.run(true)?;
    Ok((info, stats, records))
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

/// Runs every demo controller once with `seed`, then the best RG design (after the builtin
/// `rg-*` rows, before the disturbed MPC rows).
pub fn run_demo(seed: u64) -> Result<Vec<DemoRow>, SimError> {
    let cache = DesignCache::new();
    let row = |cfg: &SimConfig, label: Option<String>| -> Result<DemoRow, SimError> {
        let (info, stats, records) = run_one_demo(cfg, seed, &cache)?;
        let mut summary = Summary::new(&info, seed, std::slice::from_ref(&stats));
        if let Some(label) = label {
            summary.controller = label;
        }
        Ok(DemoRow {
            summary,
            records,
            info,
        })
    };
    let mut rows = DEMO_CONTROLLERS
        .iter()
        .map(|&c| row(&demo_config(c, seed)?, None))
        .collect::<Result<Vec<_>, _>>()?;
    // The model file goes through a private temporary copy: a plant is named by a path.
    let dir = std::env::temp_dir().join(format!("safeloop-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .map_err(|e| SimError::Internal(format!("demo: {}: {e}", dir.display())))?;
    let file = dir.join("segway-5ms-printed-k.toml");
    let best = std::fs::write(&file, DEMO_BEST_RG)
        .map_err(|e| SimError::Internal(format!("demo: {}: {e}", file.display())))
        .and_then(|()| {
            let mut cfg = demo_config(ControllerKind::RgRr, seed)?;
            cfg.plant = file.display().to_string();
            let mut r = row(&cfg, Some(DEMO_BEST_RG_LABEL.to_string()))?;
            r.summary.plant = "docs/models/segway-5ms-printed-k.toml (bundled)".into();
            Ok(r)
        });
    let _ = std::fs::remove_dir_all(&dir);
    let at = rows
        .iter()
        .rposition(|r| r.summary.controller.starts_with("rg-"))
        .map_or(rows.len(), |i| i + 1);
    rows.insert(at, best?);
    for &c in DEMO_DISTURBED {
        let mut cfg = demo_config(c, seed)?;
        cfg.disturbance = DisturbanceMode::Vertices;
        rows.push(row(&cfg, Some(format!("{c}, w at vertices of W")))?);
    }
    Ok(rows)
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
        // A diverging baseline reaches absurd magnitudes: keep the column readable.
        cells.extend(s.outputs.iter().map(|o| {
            if o.max_abs.abs() < 1e6 {
                format!("{:.4}", o.max_abs)
            } else {
                format!("{:.3e}", o.max_abs)
            }
        }));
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
    // The multi-agent table (thesis 5.7), same seed.
    match crate::demo_multi::table(s0.seed) {
        Ok(t) => out.push_str(&t),
        Err(e) => {
            let _ = writeln!(out, "\nmulti-agent table: {e:#}");
        }
    }
    out
}
