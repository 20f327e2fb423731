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

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::{Args, Parser, Subcommand};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cmd_sim::{self, SimArgs};
use crate::error::{CmdError, check_output_dir};
use crate::emit;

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
    /// Write the JSON lines here [default: stdout].
    #[arg(long, value_name = "JSONL")]
    pub out: Option<PathBuf>,
}

/// `safeloop sweep merge`.
#[derive(Subcommand, Debug, Clone)]
pub enum SweepCmd {
    /// Join shards' JSON lines: the unsharded run's lines, a summary table, a plot.
    Merge(MergeArgs),
}

/// `safeloop sweep merge` arguments.
#[derive(Args, Debug, Clone)]
pub struct MergeArgs {
    /// The shards' JSONL files.
    #[arg(required = true, value_name = "JSONL")]
    pub inputs: Vec<PathBuf>,
    /// Write the merged lines here.
    #[arg(long, value_name = "JSONL")]
    pub out: Option<PathBuf>,
    /// Draw violations and settling time per grid point.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print the summary table as JSON.
    #[arg(long)]
    pub json: bool,
}

/// One slice of a grid: cells with index mod `count` = `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// K, 0-based.
    pub index: u64,
    /// N.
    pub count: u64,
}

fn parse_shard(s: &str) -> Result<Shard, String> {
    let bad = || format!("`{s}` is not K/N with 0 <= K < N (e.g. 0/4)");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let index: u64 = k.trim().parse().map_err(|_| bad())?;
    let count: u64 = n.trim().parse().map_err(|_| bad())?;
    if count == 0 || index >= count {
        return Err(bad());
    }
    Ok(Shard { index, count })
}

/// The shard a job is: `--shard`, else a Slurm array task, else a Kubernetes Indexed Job's
/// index with `shards`; `None`: the whole grid. `env` reads an environment variable.
pub fn shard_from(
    flag: Option<Shard>,
    shards: Option<u64>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<Shard>, CmdError> {
    if let Some(s) = flag {
        return Ok(Some(s));
    }
    let num = |name: &str| -> Result<Option<u64>, CmdError> {
        env(name)
            .map(|v| {
                v.trim()
                    .parse::<u64>()
                    .map_err(|_| CmdError::option(name, format!("`{v}` is not a whole number")))
            })
            .transpose()
    };
    let check = |index: u64, count: u64, what: &str| {
        if index < count {
            Ok(Some(Shard { index, count }))
        } else {
            Err(CmdError::option(
                what,
                format!("index {index} is not below the count {count}"),
            ))
        }
    };
    if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
        let count = num("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
            CmdError::option("SLURM_ARRAY_TASK_COUNT", "unset (SLURM_ARRAY_TASK_ID is set)")
        })?;
        // An array of 1..=N is shifted to 0..N by its minimum, when Slurm gives it.
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        return check(id.saturating_sub(min), count, "SLURM_ARRAY_TASK_ID");
    }
    if let Some(index) = num("JOB_COMPLETION_INDEX")? {
        let count = shards.ok_or_else(|| {
            CmdError::option("--shards", "required with JOB_COMPLETION_INDEX (the completions)")
        })?;
        return check(index, count, "JOB_COMPLETION_INDEX");
    }
    Ok(None)
}

/// `seeds = [1, 2]` or `seeds = { from = 1, count = 10 }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    /// The seeds.
    List(Vec<u64>),
    /// `count` seeds from `from`.
    Range {
        /// First seed.
        from: u64,
        /// How many.
        count: u64,
    },
}

/// A value of a field: a number or text, passed to the flag as text.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum FieldValue {
    /// A whole number.
    Int(i64),
    /// A number.
    Float(f64),
    /// Text.
    Text(String),
}

impl FieldValue {
    fn text(&self) -> String {
        match self {
            FieldValue::Int(v) => v.to_string(),
            FieldValue::Float(v) => v.to_string(),
            FieldValue::Text(v) => v.clone(),
        }
    }
}

/// A grid file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// The base scenario, relative to the grid file.
    pub scenario: String,
    /// Controllers (default: the scenario's).
    #[serde(default)]
    pub controllers: Vec<String>,
    /// Channels of both links (default: the scenario's).
    #[serde(default)]
    pub channels: Vec<String>,
    /// Seeds (default: the scenario's).
    pub seeds: Option<Seeds>,
    /// `safeloop sim` flags without dashes, each with its values.
    #[serde(default)]
    pub fields: BTreeMap<String, Vec<FieldValue>>,
}

/// One point of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Its index in the product.
    pub cell: u64,
    /// Cells in the grid.
    pub cells: u64,
    /// The controller (empty: the scenario's).
    pub controller: String,
    /// The channel of both links (empty: the scenario's).
    pub channel: String,
    /// The fields' values.
    pub fields: BTreeMap<String, FieldValue>,
    /// The seed (`None`: the scenario's).
    pub seed: Option<u64>,
}

/// A cell with its outcome: one JSON line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Line {
    /// The cell.
    #[serde(flatten)]
    pub cell: Cell,
    /// The summary of its run (`safeloop sim --json`).
    pub summary: serde_json::Value,
}

impl Grid {
    /// The cells in index order.
    pub fn cells(&self) -> Vec<Cell> {
        let opt = |v: &[String]| -> Vec<String> {
            if v.is_empty() {
                vec![String::new()]
            } else {
                v.to_vec()
            }
        };
        let seeds: Vec<Option<u64>> = match &self.seeds {
            None => vec![None],
            Some(Seeds::List(s)) => s.iter().map(|s| Some(*s)).collect(),
            Some(Seeds::Range { from, count }) => (0..*count).map(|k| Some(from + k)).collect(),
        };
        let mut points: Vec<BTreeMap<String, FieldValue>> = vec![BTreeMap::new()];
        for (key, values) in &self.fields {
            points = points
                .iter()
                .flat_map(|p| {
                    values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.insert(key.clone(), v.clone());
                        q
                    })
                })
                .collect();
        }
        let mut out = Vec::new();
        for controller in opt(&self.controllers) {
            for channel in opt(&self.channels) {
                for fields in &points {
                    for seed in &seeds {
                        out.push(Cell {
                            cell: out.len() as u64,
                            cells: 0,
                            controller: controller.clone(),
                            channel: channel.clone(),
                            fields: fields.clone(),
                            seed: *seed,
                        });
                    }
                }
            }
        }
        let total = out.len() as u64;
        for c in &mut out {
            c.cells = total;
        }
        out
    }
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
        if matches!(key.as_str(), "scenario" | "json" | "plot" | "log" | "out" | "runs") {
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
            let batch = sim::run_batch(cfg, 1, &|| {})
                .with_context(|| format!("cell {}", cell.cell))?;
            let line = Line {
                cell: cell.clone(),
                summary: serde_json::to_value(&batch.summary)?,
            };
            Ok(serde_json::to_string(&line)?)
        })
        .collect()
}

fn write_lines(out: &Option<PathBuf>, lines: &[String]) -> Result<()> {
    let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
    match out {
        Some(path) => std::fs::write(path, text).map_err(|source| {
            CmdError::Output {
                option: "--out".into(),
                path: path.clone(),
                source,
            }
            .into()
        }),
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
        check_output_dir("--out", out)?;
    }
    let shard = shard_from(a.shard, a.shards, &|k| std::env::var(k).ok())?;
    let (grid, scenario) = load(grid_path)?;
    let lines = run_cells(&grid, &scenario, shard)?;
    write_lines(&a.out, &lines)?;
    if let Some(out) = &a.out {
        let which = shard.map_or("all cells".to_string(), |s| {
            format!("shard {}/{}", s.index, s.count)
        });
        eprintln!("wrote {} ({} lines, {which})", out.display(), lines.len());
    }
    Ok(())
}

/// Prints, for the merge's table, one line.
pub(crate) fn emit_table(text: &str) -> Result<()> {
    emit(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &'static [(&'static str, &'static str)]) -> impl Fn(&str) -> Option<String> {
        move |k| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
    }

    #[test]
    fn the_shard_comes_from_the_flag_slurm_or_kubernetes() {
        let s = |index, count| Some(Shard { index, count });
        assert_eq!(parse_shard("1/4"), Ok(Shard { index: 1, count: 4 }));
        for bad in ["4/4", "1", "a/2", "0/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        assert_eq!(shard_from(None, None, &env(&[])).unwrap(), None);
        let slurm = env(&[("SLURM_ARRAY_TASK_ID", "2"), ("SLURM_ARRAY_TASK_COUNT", "4")]);
        assert_eq!(shard_from(None, None, &slurm).unwrap(), s(2, 4));
        let one_based = env(&[
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
        ]);
        assert_eq!(shard_from(None, None, &one_based).unwrap(), s(3, 4));
        let k8s = env(&[("JOB_COMPLETION_INDEX", "3")]);
        assert_eq!(shard_from(None, Some(4), &k8s).unwrap(), s(3, 4));
        assert!(shard_from(None, None, &k8s).is_err());
        assert!(shard_from(None, Some(3), &k8s).is_err());
        assert_eq!(shard_from(s(0, 2), None, &slurm).unwrap(), s(0, 2));
    }

    #[test]
    fn cells_are_the_product_in_a_fixed_order() {
        let grid: Grid = toml::from_str(
            "scenario = \"s.toml\"\ncontrollers = [\"a\", \"b\"]\nseeds = { from = 5, count = 2 }\n[fields]\nhorizon = [1, 2, 3]\n",
        )
        .unwrap();
        let cells = grid.cells();
        assert_eq!(cells.len(), 12);
        assert!(cells.iter().all(|c| c.cells == 12));
        assert_eq!(
            (
                cells[0].controller.as_str(),
                cells[0].seed,
                &cells[0].fields["horizon"]
            ),
            ("a", Some(5), &FieldValue::Int(1))
        );
        assert_eq!(cells[1].seed, Some(6));
        assert_eq!(cells[2].fields["horizon"], FieldValue::Int(2));
        assert_eq!(cells[6].controller, "b");
    }
}
