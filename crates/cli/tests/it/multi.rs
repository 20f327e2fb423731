//! `safeloop sim` on multi-agent plants: the command-line contract of issue 14.

use serde_json::Value;

use crate::cli::safeloop;

fn json(args: &[&str]) -> Value {
    let out = safeloop(args);
    assert_eq!(out.code, 0, "{args:?}: {}", out.stderr);
    serde_json::from_str(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", out.stdout))
}

#[test]
fn segway_pair_rg_multi_contract() {
    let v = json(&[
        "sim",
        "--plant",
        "segway-pair",
        "--controller",
        "rg-multi",
        "--channel",
        "bernoulli:0.5",
        "--reference",
        "step:1",
        "--runs",
        "50",
        "--json",
    ]);
    assert_eq!(v["runs"], 50);
    assert_eq!(v["violations"], 0);
    assert!(
        v["settling_time_s"]
            .as_f64()
            .is_some_and(|s| s > 1.0 && s < 6.0),
        "{v}"
    );
    let rows = v["constraints"].as_array().unwrap();
    assert_eq!(
        rows.len(),
        10,
        "tilt, voltage of 2 agents and the distance, both sides"
    );
    assert!(
        rows.iter()
            .any(|r| r["constraint"] == "distance 1-2 [m] <= 0.6")
    );
    assert!(
        rows.iter()
            .any(|r| r["constraint"] == "distance 1-2 [m] >= 0.4")
    );
    assert_eq!(v["convergence_guaranteed"], true);
    let (lo, hi) = (
        v["distance_range_m"][0].as_f64().unwrap(),
        v["distance_range_m"][1].as_f64().unwrap(),
    );
    assert!(lo >= 0.4 - 1e-9 && hi <= 0.6 + 1e-9, "{lo} {hi}");
}

#[test]
fn baselines_and_lines() {
    // Leader-follower at the thesis' best gain leaves the distance band (5.7).
    let v = json(&[
        "sim",
        "--plant",
        "segway-pair",
        "--controller",
        "leader-follower",
        "--gain",
        "0.25",
        "--reference",
        "step:1",
        "--duration",
        "3",
        "--json",
    ]);
    assert!(v["violations"].as_u64().unwrap() > 0, "{v}");
    assert!(v["distance_range_m"][1].as_f64().unwrap() > 0.6);
    let v = json(&[
        "sim",
        "--plant",
        "segway-pair",
        "--controller",
        "rg-slow",
        "--reference",
        "step:1",
        "--json",
    ]);
    assert_eq!(v["violations"], 0);
    assert_eq!(v["period_s"], 0.1);
    assert!(v["settling_time_s"].as_f64().is_some());
    let dir = std::env::temp_dir().join(format!("safeloop-multi-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("line3.png");
    let v = json(&[
        "sim",
        "--plant",
        "segway-line:3",
        "--controller",
        "rg-multi",
        "--colouring",
        "--channel",
        "bernoulli:0.9",
        "--reference",
        "step:0.2",
        "--duration",
        "2",
        "--json",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(v["agents"], 3);
    assert_eq!(v["colour_classes"].as_array().unwrap().len(), 2);
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_multi_agent_input_is_exit_2() {
    for args in [
        &[
            "sim",
            "--plant",
            "segway-line:1",
            "--controller",
            "rg-multi",
            "--reference",
            "step:1",
        ][..],
        &[
            "sim",
            "--plant",
            "segway-pair",
            "--controller",
            "rg-rr",
            "--reference",
            "step:1",
        ][..],
        &[
            "sim",
            "--plant",
            "segway-pair",
            "--controller",
            "rg-multi",
            "--reference",
            "step:1",
            "--theta",
            "perfect",
            "--theta",
            "perfect",
            "--theta",
            "perfect",
        ][..],
    ] {
        let out = safeloop(args);
        assert_eq!(out.code, 2, "{args:?}: {}", out.stderr);
    }
}

#[test]
fn setup_writes_a_multi_agent_loop_and_sim_runs_the_example_plant_file() {
    let dir = crate::cli::tmp("setup-pair");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let out = safeloop(&["setup", d, "--plant", "segway-pair", "--loop-id", "40"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let ctrl: toml::Table = std::fs::read_to_string(dir.join("controller.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let agents = ctrl["multi"]["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 2);
    for (k, a) in agents.iter().enumerate() {
        let act: toml::Table =
            std::fs::read_to_string(dir.join(format!("agent{}-actuator.toml", k + 1)))
                .unwrap()
                .parse()
                .unwrap();
        // Each agent has its own loop id, the same one on both ends, and its own ports.
        assert_eq!(
            act["network"]["loop_id"].as_integer(),
            a["loop_id"].as_integer()
        );
        assert_eq!(a["loop_id"].as_integer(), Some(40 + k as i64));
        assert_eq!(act["network"]["controller"].as_str(), a["listen"].as_str());
        assert!(dir.join(format!("agent{}-plant.toml", k + 1)).exists());
    }
    // A second setup refuses to overwrite.
    assert_eq!(safeloop(&["setup", d, "--plant", "segway-pair"]).code, 2);
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../examples/segway-pair.toml"
    );
    let v = json(&[
        "sim",
        "--plant",
        file,
        "--controller",
        "rg-multi",
        "--channel",
        "bernoulli:0.5",
        "--reference",
        "step:1",
        "--runs",
        "2",
        "--json",
    ]);
    assert_eq!(v["violations"], 0);
    assert_eq!(v["agents"], 2);
}
