//! Bad inputs of the `safeloop` binary, table-driven: each exits with the code its error
//! calls for (2 the input, 1 the run) and names what is at fault, once.

use std::path::Path;
use std::time::{Duration, Instant};

use super::cli::*;

#[test]
fn exit_codes_per_error() {
    let malformed = write_trace("exit-codes-bad.trace", "0.01", &["0 1 1", "1 1 q"]);
    let malformed = malformed.to_str().unwrap();
    let good = write_trace(
        "exit-codes-good.trace",
        "0.01",
        &["0 1 1", "1 0 1", "2 1 1"],
    );
    let good = good.to_str().unwrap();
    let missing_spec = "trace:/nonexistent/missing.trace";
    let never = tmp("never-written.trace");
    let _ = std::fs::remove_file(&never);
    let never = never.to_str().unwrap();
    // NAIVE with one option set (replaced if NAIVE has it), for 0.2 s.
    let sim = |[flag, value]: [&str; 2]| -> Vec<String> {
        let mut args = naive_with(flag, value);
        args.extend(["--duration", "0.2"].map(String::from));
        args
    };
    let rr = |extra: &[&str]| -> Vec<String> {
        [
            "sim",
            "--plant",
            "segway",
            "--controller",
            "rg-rr",
            "--reference",
            "step:1",
            "--duration",
            "0.2",
        ]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
    };
    let netem = |extra: &[&str]| -> Vec<String> {
        [
            "netem",
            "--listen",
            "127.0.0.1:0",
            "--forward",
            "127.0.0.1:9",
        ]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
    };
    let owned = bad_run_owned;
    let case = bad_run;
    let cases = [
        // sim: input at fault, 2.
        owned(
            sim(["--channel", missing_spec]),
            2,
            "missing.trace: cannot be read",
        ),
        owned(sim(["--channel", "bernoulli:1.5"]), 2, "bernoulli:1.5"),
        owned(sim(["--uplink", "gilbert-elliott:0.1"]), 2, "4 values"),
        owned(
            sim(["--downlink", &format!("trace:{malformed}")]),
            2,
            "line 8",
        ),
        owned(sim(["--plant", "segwayy"]), 2, "unknown plant `segwayy`"),
        owned(sim(["--controller", "pid"]), 2, "unknown controller `pid`"),
        owned(rr(&["--epsilon", "0"]), 2, "--epsilon: 0 is not in (0, 1)"),
        owned(rr(&["--epsilon", "1"]), 2, "epsilon"),
        owned(sim(["--plant", "/nonexistent/model.toml"]), 2, "model.toml"),
        // sim: an output that cannot be written, 1.
        owned(
            sim(["--plot", "/nonexistent-dir/x.png"]),
            1,
            "--plot /nonexistent-dir/x.png: cannot be written",
        ),
        owned(
            sim(["--log", "/nonexistent-dir/x.mcap"]),
            1,
            "--log /nonexistent-dir/x.mcap",
        ),
        // moas.
        case(
            &["moas", "--plant", "segway", "--epsilon", "0"],
            2,
            "epsilon",
        ),
        case(
            &["moas", "--plant", "segway", "--epsilon", "1.5"],
            2,
            "(0, 1)",
        ),
        case(&["moas", "--plant", "segwayy"], 2, "segwayy"),
        case(&["moas", "--plant", "segway", "--period", "0"], 2, "period"),
        // trace.
        case(
            &["trace", "stats", "/nonexistent/missing.trace"],
            2,
            "missing.trace: cannot be read",
        ),
        case(&["trace", "stats", malformed], 2, "line 8"),
        case(
            &["trace", "stats", good, "--plot", "/nonexistent-dir/x.png"],
            1,
            "x.png",
        ),
        case(
            &[
                "trace",
                "synth",
                "--preset",
                "good",
                "--out",
                "/nonexistent-dir/x.trace",
            ],
            1,
            "/nonexistent-dir/x.trace: cannot be written",
        ),
        case(
            &[
                "trace",
                "synth",
                "--preset",
                "good",
                "--out",
                never,
                "--duration=-1",
            ],
            2,
            "duration",
        ),
        // netem: refused before any socket is bound.
        owned(netem(&["--uplink", "wifi:1"]), 2, "unknown channel `wifi`"),
        owned(
            netem(&["--downlink", missing_spec]),
            2,
            "missing.trace: cannot be read",
        ),
        owned(netem(&["--delay-ms=-5"]), 2, "--delay-ms"),
        case(
            &["netem", "--listen", "nowhere", "--forward", "127.0.0.1:9"],
            2,
            "--listen",
        ),
    ];
    assert!(cases.len() >= 15);
    check_bad_runs(&cases, true);
    assert!(!Path::new(never).exists(), "a refused synth wrote {never}");
}

#[test]
fn each_cause_is_printed_once() {
    let args = naive_with("--channel", "trace:/nonexistent/once.trace");
    let out = safeloop(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr
            .starts_with("error: uplink channel `trace:/nonexistent/once.trace`"),
        "{}",
        out.stderr
    );
    assert_eq!(out.stderr.matches("os error").count(), 1, "{}", out.stderr);
    assert_eq!(
        out.stderr.matches("once.trace: cannot be read").count(),
        1,
        "{}",
        out.stderr
    );
    assert!(out.stderr.contains("\n  caused by: "), "{}", out.stderr);
}

#[test]
fn an_unwritable_plot_is_refused_before_the_runs() {
    // 10,000 runs of 60 s would take minutes: the refusal must come first.
    let start = Instant::now();
    let out = safeloop(&with(
        NAIVE,
        &[
            "--duration",
            "60",
            "--runs",
            "10000",
            "--plot",
            "/nonexistent-dir/early.png",
        ],
    ));
    assert_eq!(out.code, 1, "{}", out.stderr);
    assert!(out.stderr.contains("early.png"), "{}", out.stderr);
    assert!(
        start.elapsed() < Duration::from_secs(20),
        "{:?}",
        start.elapsed()
    );
}
