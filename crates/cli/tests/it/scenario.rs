//! Scenario files and the per-step CSV: the bundled examples run from one file each with no
//! violation, flags override fields, errors name the file, the position and the key, and the
//! CSV reads in Python with the documented columns.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::cli::*;

/// The repository root (examples/ and traces/ live there).
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn example(rel: &str) -> String {
    repo().join("examples").join(rel).display().to_string()
}

fn sim_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["sim"];
    all.extend_from_slice(args);
    all.push("--json");
    let out = safeloop(&all);
    assert_eq!(out.code, 0, "{args:?}\n{}", out.stderr);
    json(&out)
}

/// Reads `csv` with Python's csv module and prints, as JSON, what the test checks: the
/// header, the row count, every row's t and the first row's state, and whether every numeric
/// column parses as a float.
const PY_CHECK: &str = r#"
import csv, json, sys
with open(sys.argv[1], newline="") as f:
    rows = list(csv.DictReader(f))
    f.seek(0)
    header = next(csv.reader(f))
text = {"command", "command_q", "s"} | {c for c in header if c.startswith("command")}
numeric_ok = all(float(r[c]) == float(r[c]) for r in rows for c in header if c not in text)
print(json.dumps({
    "header": header,
    "rows": len(rows),
    "t": [int(r["t"]) for r in rows],
    "x_first": [float(rows[0]["x0"]), float(rows[0]["x1"])],
    "violations": sum(int(r["violation"]) for r in rows),
    "theta_up": sum(int(r["theta"]) for r in rows),
    "consistent": sum(int(r["consistent"]) for r in rows),
    "commands": sorted({r["command"] for r in rows}),
    "r": [float(r["r0"]) for r in rows],
    "numeric_ok": numeric_ok,
}))
"#;

fn python_reads(csv: &Path) -> serde_json::Value {
    let out = Command::new("python3")
        .args(["-c", PY_CHECK, csv.to_str().unwrap()])
        .output()
        .expect("python3 runs (CI has it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_double_integrator_example_runs_from_one_file_and_its_csv_reads_in_python() {
    let csv = tmp("di-example.csv");
    let scenario = example("double-integrator/scenario.toml");
    let s = sim_json(&["--scenario", &scenario, "--out", csv.to_str().unwrap()]);
    assert_eq!(s["violations"], 0, "{s}");
    assert_eq!(s["controller"], "mpc-tracking");
    assert_eq!(s["steps"], 80);
    assert_eq!(s["reference"], "piecewise:5@0;-9@20;9@40;4@60");
    // The last reference value (4) is admissible: settling is against it.
    assert_eq!(s["settling_against"], "reference");
    let py = python_reads(&csv);
    let header: Vec<String> = serde_json::from_value(py["header"].clone()).unwrap();
    let documented = [
        "t",
        "time_s",
        "x0",
        "x1",
        "u0",
        "r0",
        "tracked0",
        "y0",
        "y1",
        "y2",
        "command",
        "command_q",
        "command0",
        "theta",
        "gamma",
        "consistent",
        "s",
        "blackout_up",
        "blackout_down",
        "solve_us",
        "violation",
        "max_excess",
    ];
    assert_eq!(header, documented);
    assert_eq!(py["rows"], 80);
    let t: Vec<u64> = serde_json::from_value(py["t"].clone()).unwrap();
    assert_eq!(t, (1..=80).collect::<Vec<_>>());
    assert_eq!(py["numeric_ok"], true);
    assert_eq!(py["violations"], 0);
    // x_1 = A x_0 + B u_0 with x_0 = (1, 2), u_0 = 0: (1 + 2, 2).
    assert_eq!(py["x_first"], serde_json::json!([3.0, 2.0]));
    // Arrivals in the CSV agree with the summary's rate; Θ_t never exceeds θ_t.
    let theta = py["theta_up"].as_f64().unwrap();
    let rate = s["arrival_rate"]["uplink"].as_f64().unwrap();
    assert!((theta / 80.0 - rate).abs() < 1e-12, "{theta} vs {rate}");
    assert!(py["consistent"].as_f64().unwrap() <= theta);
    assert_eq!(py["commands"], serde_json::json!(["sequence"]));
    let r: Vec<f64> = serde_json::from_value(py["r"].clone()).unwrap();
    assert_eq!(
        (r[0], r[19], r[20], r[40], r[79]),
        (5.0, -9.0, -9.0, 9.0, 4.0)
    );
}

#[test]
fn an_inadmissible_reference_settles_against_the_admissible_target() {
    let scenario = example("double-integrator/scenario.toml");
    let s = sim_json(&["--scenario", &scenario, "--reference", "const:9"]);
    assert_eq!(s["violations"], 0, "{s}");
    assert_eq!(s["settling_against"], "admissible-target");
    // |position| <= 8 with the steady-state margin 0.01: 7.92.
    let target = s["settling_target"][0].as_f64().unwrap();
    assert!((target - 7.92).abs() < 1e-6, "{target}");
    assert!(s["settling_time_s"].is_number(), "{s}");
}

#[test]
fn flags_override_the_scenario_fields() {
    let scenario = example("double-integrator/scenario.toml");
    let s = sim_json(&[
        "--scenario",
        &scenario,
        "--controller",
        "networked-mpc",
        "--duration",
        "10s",
        "--channel",
        "perfect",
        "--seed",
        "7",
    ]);
    assert_eq!(s["controller"], "networked-mpc");
    assert_eq!(s["steps"], 10);
    assert_eq!(s["uplink"], "perfect");
    assert_eq!(s["seed"], 7);
}

#[test]
fn the_segway_demo_and_the_ramp_examples_have_no_violation() {
    let demo = example("segway-demo.toml");
    let s = sim_json(&["--scenario", &demo]);
    assert_eq!(
        (s["violations"].as_u64(), s["steps"].as_u64()),
        (Some(0), Some(5000)),
        "{s}"
    );
    assert!(s["uplink"].as_str().unwrap().ends_with("bad.trace"), "{s}");
    let csv = tmp("ramp-example.csv");
    let ramp = example("ramp.toml");
    let s = sim_json(&["--scenario", &ramp, "--out", csv.to_str().unwrap()]);
    assert_eq!(s["violations"], 0, "{s}");
    let py = python_reads(&csv);
    let r: Vec<f64> = serde_json::from_value(py["r"].clone()).unwrap();
    // 0 until 1 s, 2 (t - 1) / 4 until 5 s, 2 after, at T = 10 ms (row k is step k + 1).
    for (k, v) in r.iter().enumerate() {
        let time = (k + 1) as f64 * 0.01;
        let want = (2.0 * (time - 1.0) / 4.0).clamp(0.0, 2.0);
        assert!((v - want).abs() < 1e-9, "t = {time}: {v} vs {want}");
    }
}

#[test]
fn a_user_plant_named_segway_carries_its_own_weights() {
    let dir = tmp("segway-named");
    std::fs::create_dir_all(&dir).unwrap();
    let plant = std::fs::read_to_string(repo().join("examples/double-integrator/plant.toml"))
        .unwrap()
        .replace("name = \"double-integrator-mpc\"", "name = \"segway\"");
    let path = dir.join("segway.toml");
    std::fs::write(&path, plant).unwrap();
    let s = sim_json(&[
        "--plant",
        path.to_str().unwrap(),
        "--controller",
        "mpc-tracking",
        "--reference",
        "step:3",
        "--horizon",
        "10",
        "--x0",
        "1,2",
        "--duration",
        "20s",
    ]);
    assert_eq!(s["violations"], 0, "{s}");
    // A wrong Q (3 entries for 2 states) names the file's key.
    let bad = std::fs::read_to_string(&path)
        .unwrap()
        .replace("Q = [1.0, 1.0]", "Q = [1.0, 1.0, 1.0]");
    std::fs::write(&path, bad).unwrap();
    let out = safeloop(&[
        "sim",
        "--plant",
        path.to_str().unwrap(),
        "--controller",
        "mpc-tracking",
        "--reference",
        "step:3",
    ]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr.contains("field Q: 3 entries, expected 2"),
        "{}",
        out.stderr
    );
}

#[test]
fn scenario_errors_name_file_position_and_key() {
    let dir = tmp("scenario-errors");
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let base = "[plant]\nbuiltin = \"double-integrator\"\n[controller]\nkind = \"rg-rr\"\n[reference]\nspec = \"step:1\"\n";
    let cases = [
        (
            write(
                "type.toml",
                &base.replace("kind = \"rg-rr\"", "kind = \"rg-rr\"\nhorizon = \"ten\""),
            ),
            "type.toml:5:11",
        ),
        (
            write("unknown.toml", &format!("{base}colour = 1\n")),
            "unknown field `colour`",
        ),
        (
            write("kind.toml", &base.replace("rg-rr", "rg-r")),
            "kind.toml:4:8",
        ),
        (
            write("semantic.toml", &base.replace("step:1", "step:1,2")),
            "key `reference`: 2 value(s)",
        ),
        (
            write(
                "csv.toml",
                &base.replace("spec = \"step:1\"", "csv = \"missing.csv\""),
            ),
            "key `reference.csv`",
        ),
    ];
    for (path, needle) in cases {
        let out = safeloop(&["sim", "--scenario", &path]);
        assert_eq!(out.code, 2, "{path}: {}", out.stderr);
        assert!(
            out.stderr.contains(needle),
            "{path}: lacks `{needle}`\n{}",
            out.stderr
        );
        assert!(
            out.stderr.matches("os error").count() <= 1,
            "{}",
            out.stderr
        );
    }
}

#[test]
fn a_csv_reference_profile_is_read_relative_to_the_scenario() {
    let dir = tmp("scenario-csv");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("profile.csv"), "time,position\n0,0.5\n0.5,1\n").unwrap();
    let text = "duration = 1\n[plant]\nbuiltin = \"double-integrator\"\n[controller]\nkind = \"rg-rr\"\n[reference]\ncsv = \"profile.csv\"\ninterpolation = \"linear\"\n";
    let path = dir.join("s.toml");
    std::fs::write(&path, text).unwrap();
    let s = sim_json(&["--scenario", path.to_str().unwrap()]);
    assert_eq!(s["reference"], "waypoints:0.5@0;1@0.5");
    assert_eq!(s["violations"], 0);
}
