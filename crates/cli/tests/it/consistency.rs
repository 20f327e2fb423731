//! One consistent command line: the same duration syntax everywhere, values listed in the
//! help and suggested when mistyped, one cause per message, exit 2 for bad input and 1 for a
//! run that fails, outputs refused before the work. A table of bad inputs, one row each.

use std::time::{Duration, Instant};

use super::cli::*;

/// `sim` on the double integrator for 0.1 s, each base flag left out when `extra` sets it.
fn sim(extra: &[&str]) -> Vec<String> {
    let mut v = vec!["sim".to_string()];
    for (flag, value) in [
        ("--plant", "double-integrator"),
        ("--controller", "rg-rr"),
        ("--reference", "step:1"),
        ("--duration", "0.1"),
    ] {
        if !extra.contains(&flag) {
            v.extend([flag.to_string(), value.to_string()]);
        }
    }
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn netem(extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "netem",
        "--listen",
        "127.0.0.1:0",
        "--forward",
        "127.0.0.1:9",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn setup(extra: &[&str]) -> Vec<String> {
    let dir = tmp("consistency-setup-never");
    let mut v = vec!["setup".to_string(), dir.display().to_string()];
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

#[test]
fn bad_inputs_exit_2_and_failed_runs_exit_1_with_one_cause() {
    let dir = tmp("consistency");
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let syntax = file("syntax.toml", "[plant\nbuiltin = 1\n");
    let horizon0 = file(
        "horizon0.toml",
        "[plant]\nbuiltin = \"double-integrator\"\n[controller]\nkind = \"mpc-tracking\"\nhorizon = 0\n[reference]\nspec = \"step:1\"\n",
    );
    let grid_bad = file(
        "grid-bad.toml",
        &format!("scenario = \"{horizon0}\"\n[fields]\nhorizon = [\"ten\"]\n"),
    );
    let grid_unknown = file("grid-unknown.toml", "scenario = \"x.toml\"\nshards = 2\n");
    let not_jsonl = file("not.jsonl", "{\"cell\": 1}\n");
    let o = bad_run_owned;
    let row = bad_run;
    let rows = [
        // One duration syntax, negative values reach the parser.
        o(
            sim(&["--duration", "-1"]),
            2,
            "must be a positive finite time",
        ),
        o(
            sim(&["--duration", "5min"]),
            2,
            "expected a time such as `5ms`",
        ),
        o(sim(&["--period", "nan"]), 2, "--period"),
        o(sim(&["--period", "0s"]), 2, "positive"),
        o(
            netem(&["--period", "5ms", "--uplink", "wifi:1"]),
            2,
            "unknown channel `wifi`",
        ),
        o(
            netem(&["--period", "-1"]),
            2,
            "must be a positive finite time",
        ),
        o(netem(&["--duration", "5 parsecs"]), 2, "--duration"),
        o(netem(&["--delay", "-2ms"]), 2, "--delay"),
        o(
            netem(&["--delay", "2ms", "--delay-ms", "2"]),
            2,
            "cannot be used with",
        ),
        o(
            setup(&["--period-ms", "nan"]),
            2,
            "not a positive finite number of milliseconds",
        ),
        o(setup(&["--period", "-5ms"]), 2, "positive"),
        o(
            setup(&["--period", "5ms", "--period-ms", "5"]),
            2,
            "cannot be used with",
        ),
        row(
            &[
                "trace",
                "record",
                "--peer",
                "127.0.0.1:9",
                "--bind",
                "127.0.0.1:0",
                "--period",
                "5min",
            ],
            2,
            "not a period",
        ),
        row(
            &[
                "trace",
                "record",
                "--peer",
                "127.0.0.1:9",
                "--bind",
                "127.0.0.1:0",
                "--duration",
                "-3",
            ],
            2,
            "positive",
        ),
        // Values with "did you mean".
        o(sim(&["--controller", "rg-r"]), 2, "rg-rr"),
        o(sim(&["--plant", "segwya"]), 2, "did you mean `segway`"),
        o(sim(&["--terminal", "moa"]), 2, "moas"),
        o(sim(&["--disturbance", "unifrom"]), 2, "uniform"),
        o(sim(&["--reference", "stp:1"]), 2, "did you mean `step`"),
        o(setup(&["--controller", "rg-r"]), 2, "rg-rr"),
        o(setup(&["--plant", "segwya"]), 2, "did you mean `segway`"),
        // Domains.
        o(sim(&["--reference", "piecewise:1@1;2@0"]), 2, "point 2"),
        o(sim(&["--x0", "1,x"]), 2, "entry 2"),
        o(sim(&["--x0", "1,2,3"]), 2, "x0"),
        o(sim(&["--steady-state-margin", "0"]), 2, "epsilon"),
        o(setup(&["--margin", "1.5"]), 2, "margin in [0, 1)"),
        o(setup(&["--reference", "ramp:1"]), 2, "ramp:A@T0..T1"),
        // Host names: resolved, or named when they do not resolve.
        o(
            netem(&["--controller", "no-such-host.invalid:1"]),
            2,
            "does not resolve",
        ),
        o(
            setup(&["--actuator-host", "no-such-host.invalid"]),
            2,
            "does not resolve",
        ),
        // Scenarios.
        row(
            &["sim", "--controller", "rg-rr", "--reference", "step:1"],
            2,
            "--plant: required without --scenario",
        ),
        row(
            &["sim", "--scenario", "/nonexistent/s.toml"],
            2,
            "s.toml: cannot read",
        ),
        row(&["sim", "--scenario", &syntax], 2, "syntax.toml:1:"),
        row(
            &["sim", "--scenario", &horizon0],
            2,
            "key `controller.horizon`",
        ),
        // Sweeps.
        row(
            &["sweep", "/nonexistent/grid.toml"],
            2,
            "grid.toml: cannot read",
        ),
        row(&["sweep", &grid_bad, "--shard", "4/4"], 2, "K/N"),
        row(&["sweep", &grid_bad], 2, "cell 0"),
        row(&["sweep", &grid_unknown], 2, "unknown field `shards`"),
        row(
            &["sweep", "merge", &not_jsonl],
            2,
            "line 1: not a sweep line",
        ),
        // Outputs refused before the work: 1.
        o(
            sim(&["--out", "/nonexistent-dir/x.csv"]),
            1,
            "--out /nonexistent-dir/x.csv: cannot be written",
        ),
        o(
            sim(&["--log", "/nonexistent-dir/x.mcap"]),
            1,
            "--log /nonexistent-dir/x.mcap",
        ),
    ];
    assert!(rows.len() >= 30, "{}", rows.len());
    let stderrs = check_bad_runs(&rows, false);
    for (r, err) in rows.iter().zip(&stderrs) {
        assert!(
            err.matches("os error").count() <= 1,
            "{:?}: a cause twice:\n{err}",
            r.args
        );
        assert!(!err.contains(" { "), "{:?}: a Debug dump:\n{err}", r.args);
    }
    assert!(
        !tmp("consistency-setup-never").exists(),
        "a refused setup wrote files"
    );
}

#[test]
fn an_unwritable_csv_is_refused_before_the_runs() {
    let start = Instant::now();
    let out = safeloop(&with(
        NAIVE,
        &[
            "--duration",
            "60",
            "--runs",
            "10000",
            "--out",
            "/nonexistent-dir/early.csv",
        ],
    ));
    assert_eq!(out.code, 1, "{}", out.stderr);
    assert!(
        start.elapsed() < Duration::from_secs(20),
        "{:?}",
        start.elapsed()
    );
}

#[test]
fn the_help_lists_values_and_model_files() {
    let top = safeloop(&["--help"]);
    let trace_line = top
        .stdout
        .lines()
        .find(|l| l.trim_start().starts_with("trace"))
        .unwrap();
    assert!(!trace_line.contains("replay"), "{trace_line}");
    assert!(top.stdout.contains("sweep"), "{}", top.stdout);
    let help = safeloop(&["sim", "--help"]).stdout;
    for k in safeloop::sim::ControllerKind::ALL {
        assert!(help.contains(k.name()), "sim --help lacks {}", k.name());
    }
    for needle in [
        "*.toml",
        "--scenario",
        "--out",
        "--x0",
        "steady-state-margin",
        "ramp:A@T0..T1",
        "[possible values: none, uniform, vertices]",
    ] {
        assert!(help.contains(needle), "sim --help lacks {needle}\n{help}");
    }
    let help = safeloop(&["setup", "--help"]).stdout;
    assert!(!help.contains("see the README"), "{help}");
    for needle in ["--period <PERIOD>", "--period-ms", "*.toml", "mpc-tracking"] {
        assert!(help.contains(needle), "setup --help lacks {needle}\n{help}");
    }
}

#[test]
fn setup_with_host_names_writes_configs_the_daemons_accept() {
    let dir = tmp("setup-localhost");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.display().to_string();
    let out = safeloop(&[
        "setup",
        &d,
        "--actuator-host",
        "localhost",
        "--controller-host",
        "localhost",
        "--period",
        "10ms",
        "--reference",
        "piecewise:1@0;2@1",
        "--plant",
        "double-integrator",
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let actuator = std::fs::read_to_string(dir.join("actuator.toml")).unwrap();
    assert!(actuator.contains("127.0.0.1"), "{actuator}");
    assert!(actuator.contains("period_ms = 10"), "{actuator}");
    daemon::controller::load(&dir.join("controller.toml")).expect("the controller accepts it");
    daemon::actuator::load(&dir.join("actuator.toml")).expect("the actuator accepts it");
}
