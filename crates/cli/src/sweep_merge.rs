//! `safeloop sweep merge`: the shards' JSON lines joined in cell order (each cell exactly
//! once, so the result is the unsharded run's lines byte for byte), one summary row per grid
//! point over its seeds, and a plot of them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::prelude::*;
use serde::Serialize;

use clap::Args;

use crate::emit as emit_table;
use crate::error::{CmdError, check_output_dir, check_output_new, write_output};
use crate::sweep_grid::Line;

/// `safeloop sweep merge` arguments.
#[derive(Args, Debug, Clone)]
pub struct MergeArgs {
    /// The shards' JSONL files.
    #[arg(required = true, value_name = "JSONL")]
    pub inputs: Vec<PathBuf>,
    /// Write the merged lines here; an existing file is refused unless --force.
    #[arg(long, value_name = "JSONL")]
    pub out: Option<PathBuf>,
    /// Overwrite an existing --out file.
    #[arg(long)]
    pub force: bool,
    /// Draw violations and settling time per grid point.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print the summary table as JSON.
    #[arg(long)]
    pub json: bool,
}

/// One grid point over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointRow {
    /// Controller, channel and fields, as `controller channel key=value...`.
    pub point: String,
    /// Runs (seeds).
    pub runs: u64,
    /// Steps with a violation, summed over runs.
    pub violations: u64,
    /// Runs with a violation.
    pub runs_violated: u64,
    /// Largest excess over the runs.
    pub max_violation: f64,
    /// Mean settling time over the runs that settled (s); `None` when none did.
    pub settling_time_s: Option<f64>,
}

/// Reads the lines of `inputs`, checks that every cell of one grid is there exactly once, and
/// returns the lines in cell order with their parsed form.
pub fn join(inputs: &[PathBuf]) -> Result<Vec<(String, Line)>, CmdError> {
    let mut by_cell: BTreeMap<u64, (String, Line)> = BTreeMap::new();
    let mut cells: Option<u64> = None;
    for path in inputs {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CmdError::input(path, format!("cannot read: {e}")))?;
        for (i, raw) in text.lines().enumerate() {
            if raw.trim().is_empty() {
                continue;
            }
            let line: Line = serde_json::from_str(raw).map_err(|e| {
                CmdError::input(path, format!("line {}: not a sweep line: {e}", i + 1))
            })?;
            match cells {
                Some(c) if c != line.cell.cells => {
                    return Err(CmdError::input(
                        path,
                        format!(
                            "line {}: a grid of {} cells, the first file's has {c}",
                            i + 1,
                            line.cell.cells
                        ),
                    ));
                }
                _ => cells = Some(line.cell.cells),
            }
            let cell = line.cell.cell;
            if by_cell.insert(cell, (raw.to_string(), line)).is_some() {
                return Err(CmdError::input(path, format!("cell {cell} appears twice")));
            }
        }
    }
    let total = cells.unwrap_or(0);
    let missing: Vec<u64> = (0..total).filter(|c| !by_cell.contains_key(c)).collect();
    if !missing.is_empty() || by_cell.is_empty() {
        let first: Vec<String> = missing.iter().take(10).map(u64::to_string).collect();
        return Err(CmdError::option(
            "merge",
            format!(
                "{} of {total} cells missing (first: {}): a shard is missing",
                missing.len(),
                first.join(", ")
            ),
        ));
    }
    Ok(by_cell.into_values().collect())
}

fn point_name(line: &Line) -> String {
    let c = &line.cell;
    let mut s = format!(
        "{} {}",
        if c.controller.is_empty() {
            "-"
        } else {
            &c.controller
        },
        if c.channel.is_empty() {
            "-"
        } else {
            &c.channel
        }
    );
    for (k, v) in &c.fields {
        s.push_str(&format!(
            " {k}={}",
            serde_json::to_string(v).unwrap_or_default()
        ));
    }
    s
}

/// One row per grid point, in the order the points first appear.
pub fn table(lines: &[(String, Line)]) -> Vec<PointRow> {
    let mut order: Vec<String> = Vec::new();
    let mut acc: BTreeMap<String, (PointRow, Vec<f64>)> = BTreeMap::new();
    for (_, line) in lines {
        let name = point_name(line);
        let s = &line.summary;
        let num = |k: &str| s.get(k).and_then(serde_json::Value::as_f64).unwrap_or(0.0);
        let entry = acc.entry(name.clone()).or_insert_with(|| {
            order.push(name.clone());
            (
                PointRow {
                    point: name.clone(),
                    runs: 0,
                    violations: 0,
                    runs_violated: 0,
                    max_violation: 0.0,
                    settling_time_s: None,
                },
                Vec::new(),
            )
        });
        entry.0.runs += num("runs") as u64;
        entry.0.violations += num("violations") as u64;
        entry.0.runs_violated += num("runs_violated") as u64;
        entry.0.max_violation = entry.0.max_violation.max(num("max_violation"));
        if let Some(t) = s.get("settling_time_s").and_then(serde_json::Value::as_f64) {
            entry.1.push(t);
        }
    }
    order
        .into_iter()
        .filter_map(|name| acc.remove(&name))
        .map(|(mut row, settled)| {
            row.settling_time_s =
                (!settled.is_empty()).then(|| settled.iter().sum::<f64>() / settled.len() as f64);
            row
        })
        .collect()
}

fn render(rows: &[PointRow]) -> String {
    let width = rows.iter().map(|r| r.point.len()).max().unwrap_or(5).max(5);
    let mut out = format!(
        "{:<width$}  {:>5}  {:>10}  {:>13}  {:>13}  {:>10}",
        "point", "runs", "violations", "runs violated", "max violation", "settling"
    );
    for r in rows {
        out.push_str(&format!(
            "\n{:<width$}  {:>5}  {:>10}  {:>13}  {:>13.6}  {:>10}",
            r.point,
            r.runs,
            r.violations,
            r.runs_violated,
            r.max_violation,
            r.settling_time_s
                .map_or("never".to_string(), |t| format!("{t:.3} s"))
        ));
    }
    out
}

/// Two panels over the grid points: runs violated, and mean settling time.
pub fn plot(path: &Path, rows: &[PointRow]) -> Result<(), CmdError> {
    let fail = |e: &dyn std::fmt::Display| CmdError::Output {
        option: "--plot".into(),
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    };
    crate::plot::ensure_font();
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let panels = root.split_evenly((2, 1));
    let n = rows.len().max(1) as f64;
    let series: [(&str, Vec<f64>); 2] = [
        (
            "runs violated",
            rows.iter().map(|r| r.runs_violated as f64).collect(),
        ),
        (
            "settling [s]",
            rows.iter()
                .map(|r| r.settling_time_s.unwrap_or(0.0))
                .collect(),
        ),
    ];
    for (panel, (name, values)) in panels.iter().zip(series) {
        let top = values.iter().copied().fold(0.0f64, f64::max).max(1.0) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5..(n - 0.5), 0.0..top)
            .map_err(|e| fail(&e))?;
        chart
            .configure_mesh()
            .y_desc(name)
            .x_desc("grid point (merge's table order)")
            .draw()
            .map_err(|e| fail(&e))?;
        chart
            .draw_series(values.iter().enumerate().map(|(i, v)| {
                let x = i as f64;
                Rectangle::new([(x - 0.35, 0.0), (x + 0.35, *v)], BLUE.filled())
            }))
            .map_err(|e| fail(&e))?;
    }
    root.present().map_err(|e| fail(&e))?;
    Ok(())
}

/// Runs `safeloop sweep merge`.
pub fn run(a: MergeArgs) -> Result<()> {
    if let Some(p) = &a.out {
        check_output_new("--out", p, a.force)?;
    }
    if let Some(p) = &a.plot {
        check_output_dir("--plot", p)?;
    }
    let lines = join(&a.inputs)?;
    if let Some(out) = &a.out {
        let text: String = lines.iter().map(|(raw, _)| format!("{raw}\n")).collect();
        write_output("--out", out, a.force, &text)?;
        eprintln!("wrote {} ({} lines)", out.display(), lines.len());
    }
    let rows = table(&lines);
    if let Some(p) = &a.plot {
        plot(p, &rows)?;
        eprintln!("wrote {}", p.display());
    }
    if a.json {
        emit_table(&serde_json::to_string_pretty(&rows)?)
    } else {
        emit_table(&render(&rows))
    }
}
