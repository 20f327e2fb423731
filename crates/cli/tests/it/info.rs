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
    assert_eq!(again.stderr.matches("run.mcap").count(), 1, "{}", again.stderr);
    assert_eq!(std::fs::read(&log).unwrap(), first, "the refused run touched the log");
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
    for t in ["/plant/state", "/controller/step", "/actuator/tick", "/link/uplink"] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    let text = safeloop(&["info", log_s]);
    assert!(text.stdout.contains("100 plant steps, 0 violating"), "{}", text.stdout);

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
