//! The grid of `safeloop sweep`: its file, its cells in index order, the JSON line of a cell,
//! and which shard a job is (a flag, a Slurm array task, a Kubernetes Indexed Job).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::CmdError;

/// One slice of a grid: cells with index mod `count` = `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// K, 0-based.
    pub index: u64,
    /// N.
    pub count: u64,
}

/// `K/N` with 0 <= K < N.
pub fn parse_shard(s: &str) -> Result<Shard, String> {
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
            CmdError::option(
                "SLURM_ARRAY_TASK_COUNT",
                "unset (SLURM_ARRAY_TASK_ID is set)",
            )
        })?;
        // An array of 1..=N is shifted to 0..N by its minimum, when Slurm gives it.
        let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        return check(id.saturating_sub(min), count, "SLURM_ARRAY_TASK_ID");
    }
    if let Some(index) = num("JOB_COMPLETION_INDEX")? {
        let count = shards.ok_or_else(|| {
            CmdError::option(
                "--shards",
                "required with JOB_COMPLETION_INDEX (the completions)",
            )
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
    /// The value as the flag takes it.
    pub fn text(&self) -> String {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &'static [(&'static str, &'static str)]) -> impl Fn(&str) -> Option<String> {
        move |k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn the_shard_comes_from_the_flag_slurm_or_kubernetes() {
        let s = |index, count| Some(Shard { index, count });
        assert_eq!(parse_shard("1/4"), Ok(Shard { index: 1, count: 4 }));
        for bad in ["4/4", "1", "a/2", "0/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        assert_eq!(shard_from(None, None, &env(&[])).unwrap(), None);
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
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
