//! `safeloop info` and the never-overwrite rule of `sim --log`, end to end.

use serde_json::Value;

use crate::cli::safeloop;

const SIM: [&str; 9] = [
    "sim",
    "--plant",
    "segway",
    "--controller",
    "rg-rr",
    "--reference",
    "step:1",
    "--duration",
    "1",
];

#[test]
fn sim_log_refuses_an_existing_file_unless_forced_and_info_summarises_it() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.mcap");
    let log_s = log.to_str().unwrap();
    let with_log = |extra: &[&str]| {
        let mut a: Vec<&str> = SIM.to_vec();
        a.extend(["--log", log_s]);
        a.extend(extra);
        safeloop(&a)
    };
    assert_eq!(with_log(&[]).code, 0);
    let first = std::fs::read(&log).unwrap();

    let again = with_log(&[]);
    assert_eq!(again.code, 2, "{}", again.stderr);
    assert!(again.stderr.contains("already exists") && again.stderr.contains("--force"));
    assert_eq!(
        again.stderr.matches("run.mcap").count(),
        1,
        "{}",
        again.stderr
    );
    assert_eq!(
        std::fs::read(&log).unwrap(),
        first,
        "the refused run touched the log"
    );
    assert_eq!(with_log(&["--force"]).code, 0);

    let out = safeloop(&["info", log_s, "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).unwrap();
    let i = &v[0];
    assert_eq!(i["metadata"]["role"], "sim");
    assert_eq!(i["truncated"], false);
    // 1 s at the Segway's 10 ms: 100 plant steps, none violating.
    assert_eq!(i["safety"]["steps"], 100);
    assert_eq!(i["safety"]["violating_steps"], 0);
    assert!(i["safety"]["max_excess"].as_f64().unwrap() < 0.0);
    // The log time is the wall clock of the run, not 1970.
    assert!(i["start"].as_str().unwrap() > "2020", "{}", i["start"]);
    let topics: Vec<&str> = i["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["topic"].as_str().unwrap())
        .collect();
    for t in [
        "/plant/state",
        "/controller/step",
        "/actuator/tick",
        "/link/uplink",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    let text = safeloop(&["info", log_s]);
    assert!(
        text.stdout.contains("100 plant steps, 0 violating"),
        "{}",
        text.stdout
    );

    // A log cut short still gets a summary, flagged.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &first[..first.len() / 2]).unwrap();
    let out = safeloop(&["info", cut.to_str().unwrap(), "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).unwrap();
    assert_eq!(v[0]["truncated"], true);
}

#[test]
fn info_on_a_missing_file_or_a_text_file_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.mcap");
    let out = safeloop(&["info", missing.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("nope.mcap"));
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not a log\n").unwrap();
    let out = safeloop(&["info", text.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("not an MCAP file"), "{}", out.stderr);
    // `replay` of a missing log is the same bad input.
    assert_eq!(safeloop(&["replay", missing.to_str().unwrap()]).code, 2);
}

/// A plant daemon's log: the true state only, the Segway's outputs (tilt, voltage) inside.
fn write_plant_log(path: &std::path::Path) {
    use daemon::log::{PlantState, RunLog, RunMeta};
    let meta = RunMeta::new("plant")
        .with("plant", "segway")
        .with("period_s", "0.01");
    let mut log = RunLog::create(path, &meta).unwrap();
    for k in 0..200u64 {
        let s = (k as f64 * 0.05).sin();
        let st = PlantState {
            step: k,
            time: k as f64 * 0.01,
            x: vec![s, 0.02 * s, 0.0, 0.0],
            x_meas: vec![s, 0.02 * s, 0.0, 0.0],
            u: vec![3.0 * s],
            y: vec![0.02 * s, 3.0 * s],
            violation: false,
            max_excess: -0.05,
            fallen: false,
        };
        log.write("/plant/state", 1_000 + k * 10_000_000, &st)
            .unwrap();
    }
    log.finish().unwrap();
}

#[test]
fn replay_draws_a_plant_log_and_several_logs_of_one_run_together() {
    let dir = tempfile::tempdir().unwrap();
    let plant = dir.path().join("plant.mcap");
    write_plant_log(&plant);
    let plant_s = plant.to_str().unwrap();
    let png = dir.path().join("plant.png");

    // Alone and without --plot there is nothing to do: bad input, named.
    let out = safeloop(&["replay", plant_s]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("plant log"), "{}", out.stderr);

    let out = safeloop(&["replay", plant_s, "--plot", png.to_str().unwrap()]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);

    let sim = dir.path().join("sim.mcap");
    let mut a: Vec<&str> = SIM.to_vec();
    a.extend(["--log", sim.to_str().unwrap()]);
    assert_eq!(safeloop(&a).code, 0);
    let both = dir.path().join("both.png");
    let out = safeloop(&[
        "replay",
        sim.to_str().unwrap(),
        plant_s,
        "--plot",
        both.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).unwrap();
    let entries = v.as_array().unwrap();
    assert_eq!(entries.len(), 2);
    assert!(entries[0]["report"].is_object(), "{v}");
    assert!(entries[1]["report"].is_null(), "{v}");
    assert!(std::fs::metadata(&both).unwrap().len() > 1000);
}

#[test]
fn sim_out_refuses_an_existing_csv_unless_forced_and_never_the_log_file() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("run.csv");
    std::fs::write(&csv, "recorded,by,hand\n").unwrap();
    let csv_s = csv.to_str().unwrap();
    let with = |extra: &[&str]| {
        let mut a: Vec<&str> = SIM.to_vec();
        a.extend(extra);
        safeloop(&a)
    };
    let out = with(&["--out", csv_s]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("--force"), "{}", out.stderr);
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), "recorded,by,hand\n");
    assert_eq!(with(&["--out", csv_s, "--force"]).code, 0);
    assert!(std::fs::read_to_string(&csv).unwrap().starts_with("t,"));

    let both = dir.path().join("both.mcap");
    let both_s = both.to_str().unwrap();
    let out = with(&["--log", both_s, "--out", both_s]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(!both.exists(), "a refused run created {both_s}");
}
