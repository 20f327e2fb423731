//! Sweeps: shards merged equal the unsharded run byte for byte, the shard comes from the
//! Slurm and Kubernetes variables, and the cluster examples have what their schedulers need.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{Value, json};

use super::cli::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A grid of 2 controllers x 2 horizons x 2 seeds on the double-integrator example, 20 s each.
fn small_grid(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let scenario = repo().join("examples/double-integrator/scenario.toml");
    let text = format!(
        "scenario = \"{}\"\ncontrollers = [\"mpc-tracking\", \"networked-mpc\"]\nseeds = [1, 2]\n[fields]\nhorizon = [5, 10]\nduration = [\"20s\"]\ntau = [3]\n",
        scenario.display()
    );
    let path = dir.join("grid.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run_ok(args: &[&str]) -> Out {
    let out = safeloop(args);
    assert_eq!(out.code, 0, "{args:?}\n{}", out.stderr);
    out
}

fn run_env(args: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_safeloop"));
    cmd.args(args);
    for k in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "JOB_COMPLETION_INDEX",
    ] {
        cmd.env_remove(k);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

#[test]
fn four_shards_merged_equal_the_unsharded_run_byte_for_byte() {
    let dir = tmp("sweep-shards");
    let grid = small_grid(&dir);
    let grid = grid.to_str().unwrap();
    let all = dir.join("all.jsonl");
    run_ok(&["sweep", grid, "--out", all.to_str().unwrap()]);
    let whole = std::fs::read(&all).unwrap();
    let lines: Vec<Value> = String::from_utf8(whole.clone())
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 8);
    // MPC for Tracking keeps its guarantee on every cell (the Networked MPC baseline has none).
    assert!(
        lines[..4].iter().all(|l| l["summary"]["violations"] == 0),
        "{lines:?}"
    );
    // Cells in product order: controller, fields, seed.
    assert_eq!(lines[0]["controller"], "mpc-tracking");
    assert_eq!(
        (
            lines[1]["seed"].clone(),
            lines[2]["fields"]["horizon"].clone()
        ),
        (json!(2), json!(10))
    );
    assert_eq!(lines[4]["controller"], "networked-mpc");
    assert_eq!(lines[5]["summary"]["steps"], 20);

    let mut shards = Vec::new();
    for k in 0..4 {
        let p = dir.join(format!("shard-{k}.jsonl"));
        run_ok(&[
            "sweep",
            grid,
            "--shard",
            &format!("{k}/4"),
            "--out",
            p.to_str().unwrap(),
        ]);
        shards.push(p.display().to_string());
    }
    // Slurm's variables pick the same slice as --shard.
    let slurm = dir.join("slurm-2.jsonl");
    let out = run_env(
        &["sweep", grid, "--out", slurm.to_str().unwrap()],
        &[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(&slurm).unwrap(),
        std::fs::read(&shards[2]).unwrap()
    );
    // So does a Kubernetes Indexed Job's index with --shards.
    let k8s = dir.join("k8s-3.jsonl");
    let out = run_env(
        &[
            "sweep",
            grid,
            "--shards",
            "4",
            "--out",
            k8s.to_str().unwrap(),
        ],
        &[("JOB_COMPLETION_INDEX", "3")],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(&k8s).unwrap(),
        std::fs::read(&shards[3]).unwrap()
    );

    let merged = dir.join("merged.jsonl");
    let png = dir.join("sweep.png");
    let mut args = vec!["sweep", "merge"];
    // Shards in any order.
    args.extend(shards.iter().rev().map(String::as_str));
    args.extend([
        "--out",
        merged.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
        "--json",
    ]);
    let out = run_ok(&args);
    assert_eq!(
        std::fs::read(&merged).unwrap(),
        whole,
        "merged shards differ from the unsharded run"
    );
    let table = json(&out);
    let rows = table.as_array().unwrap();
    assert_eq!(rows.len(), 4, "{table}");
    assert!(rows.iter().all(|r| r["runs"] == 2), "{table}");
    assert!(rows[..2].iter().all(|r| r["violations"] == 0), "{table}");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);

    // A missing or doubled shard is refused.
    let out = safeloop(&["sweep", "merge", &shards[0], &shards[1], &shards[2]]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr.contains("2 of 8 cells missing"),
        "{}",
        out.stderr
    );
    let out = safeloop(&["sweep", "merge", &shards[0], &shards[0]]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("appears twice"), "{}", out.stderr);

    // An existing --out is kept: refused before the sweep runs, written again only with --force.
    std::fs::write(&merged, "kept\n").unwrap();
    let mut again: Vec<&str> = vec!["sweep", "merge"];
    again.extend(shards.iter().map(String::as_str));
    again.extend(["--out", merged.to_str().unwrap()]);
    let out = safeloop(&again);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("exists"), "{}", out.stderr);
    assert_eq!(std::fs::read_to_string(&merged).unwrap(), "kept\n");
    again.push("--force");
    run_ok(&again);
    assert_eq!(std::fs::read(&merged).unwrap(), whole);
    let out = safeloop(&["sweep", grid, "--out", all.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("exists"), "{}", out.stderr);
    assert_eq!(std::fs::read(&all).unwrap(), whole);
}

#[test]
fn trace_record_refuses_an_existing_out_before_recording() {
    let dir = tmp("record-exists");
    std::fs::create_dir_all(&dir).unwrap();
    let out_path = dir.join("mine.trace");
    std::fs::write(&out_path, "recorded earlier\n").unwrap();
    let t0 = std::time::Instant::now();
    let out = safeloop(&[
        "trace",
        "record",
        "--peer",
        "127.0.0.1:9",
        "--bind",
        "127.0.0.1:0",
        "--duration",
        "30",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("exists"), "{}", out.stderr);
    // Refused before the 30 s recording, not after it.
    assert!(t0.elapsed().as_secs() < 20, "took {:?}", t0.elapsed());
    assert_eq!(
        std::fs::read_to_string(&out_path).unwrap(),
        "recorded earlier\n"
    );
}

/// Parses the block-style YAML subset of a Kubernetes manifest (maps, `- ` sequences, flow
/// sequences of scalars, quoted and plain scalars, comments) into JSON.
fn yaml(text: &str) -> Value {
    let lines: Vec<(usize, String)> = text
        .lines()
        .map(|l| {
            let no_comment = if l.trim_start().starts_with('#') {
                ""
            } else {
                l
            };
            (
                l.len() - l.trim_start().len(),
                no_comment.trim_end().to_string(),
            )
        })
        .filter(|(_, l)| !l.trim().is_empty())
        .collect();
    let mut i = 0;
    block(&lines, &mut i, 0)
}

fn scalar(s: &str) -> Value {
    let s = s.trim();
    if let Some(inner) = s.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
        return Value::Array(inner.split(',').map(scalar).collect());
    }
    if (s.starts_with('"') && s.ends_with('"')) || (s.starts_with('\'') && s.ends_with('\'')) {
        return Value::String(s[1..s.len() - 1].to_string());
    }
    match s.parse::<i64>() {
        Ok(v) => json!(v),
        Err(_) => Value::String(s.to_string()),
    }
}

fn block(lines: &[(usize, String)], i: &mut usize, indent: usize) -> Value {
    let is_seq = lines[*i].1.trim_start().starts_with("- ");
    if is_seq {
        let mut out = Vec::new();
        while *i < lines.len()
            && lines[*i].0 == indent
            && lines[*i].1.trim_start().starts_with("- ")
        {
            let rest = lines[*i].1.trim_start()[2..].to_string();
            if rest.contains(": ") || rest.ends_with(':') {
                // A map that starts on the dash line: re-read it as a map at indent + 2.
                let mut sub: Vec<(usize, String)> =
                    vec![(indent + 2, format!("{}{rest}", " ".repeat(indent + 2)))];
                *i += 1;
                while *i < lines.len() && lines[*i].0 > indent {
                    sub.push(lines[*i].clone());
                    *i += 1;
                }
                let mut j = 0;
                out.push(block(&sub, &mut j, indent + 2));
            } else {
                out.push(scalar(&rest));
                *i += 1;
            }
        }
        return Value::Array(out);
    }
    let mut map = serde_json::Map::new();
    while *i < lines.len() && lines[*i].0 == indent {
        let line = lines[*i].1.trim_start().to_string();
        let (key, value) = line.split_once(':').expect("key: value");
        *i += 1;
        let value = value.trim();
        let v = if value.is_empty() {
            let child = lines.get(*i).map_or(indent, |l| l.0);
            if child > indent
                || lines
                    .get(*i)
                    .is_some_and(|l| l.1.trim_start().starts_with("- "))
            {
                block(lines, i, child)
            } else {
                Value::Null
            }
        } else {
            scalar(value)
        };
        map.insert(key.trim().to_string(), v);
    }
    Value::Object(map)
}

#[test]
fn the_cluster_examples_have_what_their_schedulers_need() {
    let dir = repo().join("examples/sweep");
    let text = std::fs::read_to_string(dir.join("k8s-indexed-job.yaml")).unwrap();
    let job = yaml(&text);
    // Cross-checked against PyYAML where it is installed.
    let py = Command::new("python3")
        .args([
            "-c",
            "import json,sys,yaml; print(json.dumps(yaml.safe_load(open(sys.argv[1]))))",
        ])
        .arg(dir.join("k8s-indexed-job.yaml"))
        .output();
    if let Ok(py) = py
        && py.status.success()
    {
        let theirs: Value = serde_json::from_slice(&py.stdout).unwrap();
        assert_eq!(job, theirs, "the subset parser disagrees with PyYAML");
    }
    assert_eq!(job["apiVersion"], "batch/v1");
    assert_eq!(job["kind"], "Job");
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    let completions = spec["completions"].as_i64().unwrap();
    assert!(spec["parallelism"].as_i64().unwrap() >= 1);
    assert_eq!(spec["template"]["spec"]["restartPolicy"], "Never");
    let container = &spec["template"]["spec"]["containers"][0];
    let env: BTreeMap<String, Value> = container["env"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["name"].as_str().unwrap().to_string(), e.clone()))
        .collect();
    assert_eq!(
        env["JOB_COMPLETION_INDEX"]["valueFrom"]["fieldRef"]["fieldPath"],
        "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    );
    let command = container["args"][0].as_str().unwrap();
    assert!(
        command.contains("safeloop sweep examples/sweep/grid.toml"),
        "{command}"
    );
    assert!(
        command.contains(&format!("--shards {completions}")),
        "{command}"
    );
    assert!(command.contains("${JOB_COMPLETION_INDEX}"), "{command}");

    let slurm = std::fs::read_to_string(dir.join("slurm-array.sh")).unwrap();
    let array = slurm
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array="))
        .expect("an #SBATCH --array line");
    let (lo, hi) = array.split_once('-').unwrap();
    let (lo, hi): (i64, i64) = (lo.parse().unwrap(), hi.parse().unwrap());
    assert_eq!(
        lo, 0,
        "safeloop's shards are 0-based without SLURM_ARRAY_TASK_MIN"
    );
    assert_eq!(
        hi - lo + 1,
        completions,
        "the Slurm array and the Job split the grid alike"
    );
    assert!(
        slurm.contains("safeloop sweep examples/sweep/grid.toml"),
        "{slurm}"
    );
    assert!(
        !slurm.contains("--shard "),
        "the shard comes from Slurm's variables"
    );

    // The example grid itself is valid: every shard the array runs, merged, is the whole grid.
    let out_dir = tmp("sweep-example");
    std::fs::create_dir_all(&out_dir).unwrap();
    let mut shards = Vec::new();
    for k in lo..=hi {
        let p = out_dir.join(format!("shard-{k}.jsonl"));
        let out = Command::new(env!("CARGO_BIN_EXE_safeloop"))
            .current_dir(repo())
            .args([
                "sweep",
                "examples/sweep/grid.toml",
                "--out",
                p.to_str().unwrap(),
            ])
            .env("SLURM_ARRAY_TASK_ID", k.to_string())
            .env("SLURM_ARRAY_TASK_COUNT", completions.to_string())
            .env_remove("SLURM_ARRAY_TASK_MIN")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        shards.push(p.display().to_string());
    }
    let mut args = vec!["sweep", "merge"];
    args.extend(shards.iter().map(String::as_str));
    args.push("--json");
    let table = json(&run_ok(&args));
    assert_eq!(table.as_array().unwrap().len(), 8, "{table}");
}

#[test]
fn the_yaml_subset_parser_reads_what_it_claims() {
    let v = yaml(
        "a: 1\nb:\n  - x\n  - name: n\n    value: \"v\"\nc: [\"p\", q]\n# comment\nd:\n  e: f\n",
    );
    assert_eq!(
        v,
        json!({"a": 1, "b": ["x", {"name": "n", "value": "v"}], "c": ["p", "q"], "d": {"e": "f"}})
    );
}
