//! `safeloop sweep GRID.toml`: a grid of simulations (controllers x channels x scenario fields
//! x seeds) run with rayon, or one deterministic slice of it (`--shard K/N`, or from a Slurm
//! array's `SLURM_ARRAY_TASK_ID`/`SLURM_ARRAY_TASK_COUNT`, or a Kubernetes Indexed Job's
//! `JOB_COMPLETION_INDEX` with `--shards N`), one JSON line per cell; `safeloop sweep merge`
//! joins the shards' lines into the unsharded run's lines, a summary table and a plot.
//!
//! ```toml
//! scenario = "../double-integrator/scenario.toml"  # the base scenario (relative to the grid)
//! controllers = ["mpc-tracking", "networked-mpc"]   # default: the scenario's
//! channels = ["perfect", "bernoulli:0.8"]           # both links; default: the scenario's
//! seeds = [1, 2, 3]                                 # or: seeds = { from = 1, count = 10 }
//! [fields]                                          # any `safeloop sim` flag, without dashes
//! horizon = [5, 10]
//! ```
//!
//! Cell i is the i-th of the product in the order controllers, channels, fields (by name,
//! each in its listed order), seeds; shard K of N runs the cells with i mod N = K. A cell's line
//! depends only on the cell, so merged shards equal the unsharded run byte for byte.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::{Args, Parser, Subcommand};
use rayon::prelude::*;

use crate::cmd_sim::{self, SimArgs};
use crate::error::{CmdError, check_output_new, write_output};
use crate::sweep_grid::{Cell, Grid, Line, Shard, parse_shard, shard_from};
use crate::sweep_merge::MergeArgs;

/// `safeloop sweep` arguments.
#[derive(Args, Debug, Clone)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    /// `merge`: join shards.
    #[command(subcommand)]
    pub merge: Option<SweepCmd>,
    /// The grid file (*.toml).
    #[arg(value_name = "GRID")]
    pub grid: Option<PathBuf>,
    /// Run shard K of N (0 <= K < N) [default: SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT, or
    /// JOB_COMPLETION_INDEX with --shards, else the whole grid].
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// The number of shards when the index comes from JOB_COMPLETION_INDEX (Kubernetes).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub shards: Option<u64>,
    /// Write the JSON lines here [default: stdout]; an existing file is refused unless --force.
    #[arg(long, value_name = "JSONL")]
    pub out: Option<PathBuf>,
    /// Overwrite an existing --out file.
    #[arg(long)]
    pub force: bool,
}

/// `safeloop sweep merge`.
#[derive(Subcommand, Debug, Clone)]
pub enum SweepCmd {
    /// Join shards' JSON lines: the unsharded run's lines, a summary table, a plot.
    Merge(MergeArgs),
}

#[derive(Parser)]
#[command(name = "sim", no_binary_name = true)]
struct SimFlags {
    #[command(flatten)]
    args: SimArgs,
}

/// The `safeloop sim` arguments of a cell, parsed by `sim`'s own parser (so a field is
/// checked exactly as its flag is).
fn cell_args(scenario: &Path, cell: &Cell) -> Result<SimArgs, CmdError> {
    let mut argv: Vec<String> = vec!["--scenario".into(), scenario.display().to_string()];
    if !cell.controller.is_empty() {
        argv.extend(["--controller".into(), cell.controller.clone()]);
    }
    if !cell.channel.is_empty() {
        argv.extend(["--channel".into(), cell.channel.clone()]);
    }
    if let Some(seed) = cell.seed {
        argv.extend(["--seed".into(), seed.to_string()]);
    }
    for (key, value) in &cell.fields {
        if matches!(
            key.as_str(),
            "scenario" | "json" | "plot" | "log" | "out" | "runs"
        ) {
            return Err(CmdError::option(
                format!("fields.{key}"),
                "not a grid field (a sweep writes only its JSON lines, one run per cell)",
            ));
        }
        argv.push(format!("--{}", key.replace('_', "-")));
        argv.push(value.text());
    }
    SimFlags::try_parse_from(&argv)
        .map(|f| f.args)
        .map_err(|e| {
            let text = e.to_string();
            let first = text.lines().next().unwrap_or_default();
            CmdError::option(
                format!("cell {}", cell.cell),
                first.trim_start_matches("error: ").to_string(),
            )
        })
}

/// Reads a grid file.
pub fn load(path: &Path) -> Result<(Grid, PathBuf)> {
    let (grid, _text): (Grid, String) = daemon::config::load(path).map_err(CmdError::from)?;
    let scenario = sim::config::resolve_relative(path, Path::new(&grid.scenario));
    if grid.fields.values().any(Vec::is_empty) {
        return Err(CmdError::input(path, "a field with no values gives an empty grid").into());
    }
    Ok((grid, scenario))
}

/// Runs the cells of `shard` (all when `None`) and returns their lines in cell order.
pub fn run_cells(grid: &Grid, scenario: &Path, shard: Option<Shard>) -> Result<Vec<String>> {
    let cells: Vec<Cell> = grid
        .cells()
        .into_iter()
        .filter(|c| shard.is_none_or(|s| c.cell % s.count == s.index))
        .collect();
    // Every cell's arguments are checked before any runs.
    let configs = cells
        .iter()
        .map(|c| {
            let a = cell_args(scenario, c)?;
            let (cfg, _) = cmd_sim::config(&a)?;
            cfg.validate()?;
            Ok(cfg)
        })
        .collect::<Result<Vec<_>>>()?;
    cells
        .par_iter()
        .zip(configs.par_iter())
        .map(|(cell, cfg)| {
            let batch =
                sim::run_batch(cfg, 1, &|| {}).with_context(|| format!("cell {}", cell.cell))?;
            let line = Line {
                cell: cell.clone(),
                summary: serde_json::to_value(&batch.summary)?,
            };
            Ok(serde_json::to_string(&line)?)
        })
        .collect()
}

fn write_lines(out: &Option<PathBuf>, force: bool, lines: &[String]) -> Result<()> {
    let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
    match out {
        Some(path) => Ok(write_output("--out", path, force, &text)?),
        None => {
            let mut o = std::io::stdout().lock();
            match o.write_all(text.as_bytes()).and_then(|()| o.flush()) {
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("stdout"),
                _ => Ok(()),
            }
        }
    }
}

/// Runs `safeloop sweep`.
pub fn run(a: SweepArgs) -> Result<()> {
    if let Some(SweepCmd::Merge(m)) = a.merge {
        return crate::sweep_merge::run(m);
    }
    let Some(grid_path) = &a.grid else {
        return Err(CmdError::option("GRID", "a grid file, or `merge`").into());
    };
    if let Some(out) = &a.out {
        check_output_new("--out", out, a.force)?;
    }
    let shard = shard_from(a.shard, a.shards, &|k| std::env::var(k).ok())?;
    let (grid, scenario) = load(grid_path)?;
    let lines = run_cells(&grid, &scenario, shard)?;
    write_lines(&a.out, a.force, &lines)?;
    if let Some(out) = &a.out {
        let which = shard.map_or("all cells".to_string(), |s| {
            format!("shard {}/{}", s.index, s.count)
        });
        eprintln!("wrote {} ({} lines, {which})", out.display(), lines.len());
    }
    Ok(())
}
