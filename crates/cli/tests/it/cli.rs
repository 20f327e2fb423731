//! The `safeloop` binary end to end: outputs, exit codes, determinism, plots.
//! Every spawned process runs under a deadline and is killed past it.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const DEADLINE: Duration = Duration::from_secs(120);

pub(crate) struct Out {
    pub(crate) code: i32,
    pub(crate) stdout: String,
    pub(crate) stderr: String,
}

/// One bad invocation: the arguments, the exit code it must give and a part of its message.
pub(crate) struct BadRun {
    pub(crate) args: Vec<String>,
    pub(crate) code: i32,
    pub(crate) needle: &'static str,
}

/// A [`BadRun`] from borrowed arguments.
pub(crate) fn bad_run(args: &[&str], code: i32, needle: &'static str) -> BadRun {
    bad_run_owned(args.iter().map(|s| s.to_string()).collect(), code, needle)
}

/// A [`BadRun`] from owned arguments.
pub(crate) fn bad_run_owned(args: Vec<String>, code: i32, needle: &'static str) -> BadRun {
    BadRun { args, code, needle }
}

/// Runs each row: its exit code, its needle in stderr, and the message led by `error: `
/// (clap's usage errors, exit 2, may be exempted with `usage_may_differ`). Returns each run's
/// stderr for checks of the caller's own.
pub(crate) fn check_bad_runs(rows: &[BadRun], usage_may_differ: bool) -> Vec<String> {
    rows.iter()
        .map(|r| {
            let args: Vec<&str> = r.args.iter().map(String::as_str).collect();
            let out = safeloop(&args);
            assert_eq!(
                out.code, r.code,
                "{args:?}: exit {}, expected {}\n{}",
                out.code, r.code, out.stderr
            );
            assert!(
                out.stderr.contains(r.needle),
                "{args:?}: stderr lacks `{}`:\n{}",
                r.needle,
                out.stderr
            );
            if !(usage_may_differ && r.code == 2 && out.stderr.contains("Usage")) {
                assert!(
                    out.stderr.starts_with("error: "),
                    "{args:?}:\n{}",
                    out.stderr
                );
            }
            out.stderr
        })
        .collect()
}

pub(crate) fn safeloop(args: &[&str]) -> Out {
    let mut child = Command::new(env!("CARGO_BIN_EXE_safeloop"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn safeloop");
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        out.read_to_string(&mut s).map(|_| s)
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).map(|_| s)
    });
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if start.elapsed() > DEADLINE {
            let _ = child.kill();
            let _ = child.wait();
            panic!("safeloop {args:?} still running after {DEADLINE:?}; killed");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = Out {
        code: status.code().unwrap_or(-1),
        stdout: t_out.join().unwrap().unwrap(),
        stderr: t_err.join().unwrap().unwrap(),
    };
    assert!(
        !out.stderr.contains("panicked"),
        "safeloop {args:?} panicked:\n{}",
        out.stderr
    );
    out
}

pub(crate) fn json(out: &Out) -> Value {
    assert_eq!(out.code, 0, "stderr:\n{}", out.stderr);
    serde_json::from_str(&out.stdout).unwrap_or_else(|e| panic!("{e}:\n{}", out.stdout))
}

pub(crate) fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("safeloop-cli");
    std::fs::create_dir_all(&dir).unwrap();
    // A file left by an earlier run of the tests: outputs are never overwritten silently.
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    path
}

pub(crate) const NAIVE: &[&str] = &[
    "sim",
    "--plant",
    "segway",
    "--controller",
    "none",
    "--reference",
    "step:5",
    "--channel",
    "bernoulli:0.5",
];

pub(crate) fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    base.iter().chain(extra).copied().collect()
}

#[test]
fn naive_step_on_the_segway_violates_the_constraints() {
    let s = json(&safeloop(&with(NAIVE, &["--json"])));
    assert_eq!(s["runs"], 1);
    assert_eq!(s["steps"], 600);
    assert!(s["violations"].as_u64().unwrap() > 0, "{s:#}");
    assert!(s["max_violation"].as_f64().unwrap() > 0.0);
    let tilt = &s["outputs"][0];
    assert!(tilt["name"].as_str().unwrap().starts_with("tilt"));
    assert_eq!(tilt["upper"].as_f64(), Some(0.1));
    assert!(tilt["max_abs"].as_f64().unwrap() > 0.1, "{tilt}");
    let volt = &s["outputs"][1];
    assert!(volt["max_abs"].as_f64().unwrap() > 11.0, "{volt}");
    assert_eq!(s["fallen"], 0);
    let bo = &s["longest_blackout"];
    assert!(bo["uplink"].as_u64().unwrap() > 0 && bo["downlink"].as_u64().unwrap() > 0);
    assert_eq!(s["constraints"].as_array().unwrap().len(), 4);
    assert!(s.get("settling_time_s").is_some());
}

#[test]
fn readable_table_without_json() {
    let out = safeloop(NAIVE);
    assert_eq!(out.code, 0, "{}", out.stderr);
    for needle in [
        "violations",
        "max |tilt",
        "settling time",
        "longest blackout",
    ] {
        assert!(
            out.stdout.contains(needle),
            "{needle} missing:\n{}",
            out.stdout
        );
    }
}

#[test]
fn same_seed_same_output_bit_for_bit() {
    let args = [
        "sim",
        "--plant",
        "segway-nonlinear",
        "--controller",
        "none",
        "--reference",
        "step:0.5",
        "--channel",
        "gilbert-elliott:0.02,0.1,0.1,0.95",
        "--disturbance",
        "uniform",
        "--duration",
        "2",
        "--seed",
        "42",
        "--json",
    ];
    let a = safeloop(&args);
    let b = safeloop(&args);
    assert_eq!(a.code, 0, "{}", a.stderr);
    assert_eq!(a.stdout, b.stdout);
    let mut other = args.to_vec();
    other[14] = "43";
    let c = safeloop(&other);
    assert_ne!(a.stdout, c.stdout, "the seed must change the run");
}

#[test]
fn runs_are_summed() {
    let mut per_run = Vec::new();
    for seed in ["1", "2", "3", "4"] {
        per_run.push(json(&safeloop(&with(
            NAIVE,
            &[
                "--duration",
                "2",
                "--disturbance",
                "vertices",
                "--seed",
                seed,
                "--json",
            ],
        ))));
    }
    let all = json(&safeloop(&with(
        NAIVE,
        &[
            "--duration",
            "2",
            "--disturbance",
            "vertices",
            "--seed",
            "1",
            "--runs",
            "4",
            "--json",
        ],
    )));
    assert_eq!(all["runs"], 4);
    let sum: u64 = per_run
        .iter()
        .map(|s| s["violations"].as_u64().unwrap())
        .sum();
    assert_eq!(all["violations"].as_u64().unwrap(), sum);
    for link in ["uplink", "downlink"] {
        let max = per_run
            .iter()
            .map(|s| s["longest_blackout"][link].as_u64().unwrap())
            .max()
            .unwrap();
        assert_eq!(all["longest_blackout"][link].as_u64().unwrap(), max);
    }
    let max_tilt = per_run
        .iter()
        .map(|s| s["outputs"][0]["max_abs"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(all["outputs"][0]["max_abs"].as_f64().unwrap(), max_tilt);
}

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn plot_is_a_valid_png() {
    let path = tmp("naive.png");
    let _ = std::fs::remove_file(&path);
    let out = safeloop(&with(NAIVE, &["--plot", path.to_str().unwrap()]));
    assert_eq!(out.code, 0, "{}", out.stderr);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let (w, h, pixels) = decode_png(&path);
    assert_eq!(w, 1200);
    assert!(h >= 900, "{h}");
    // Not a blank canvas: many pixels are neither white nor one flat colour.
    let non_white = pixels.chunks(3).filter(|p| p != &[255, 255, 255]).count();
    assert!(non_white > (w * h / 20) as usize, "{non_white}");
}

#[test]
fn demo_prints_a_table_and_writes_demo_png() {
    let dir = tmp("demo-out");
    let _ = std::fs::remove_dir_all(&dir);
    let out = safeloop(&["demo", "--out", dir.to_str().unwrap()]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stdout.contains("controller"), "{}", out.stdout);
    assert!(
        out.stdout.lines().any(|l| l.starts_with("none ")),
        "{}",
        out.stdout
    );
    let (w, _, _) = decode_png(&dir.join("demo.png"));
    assert_eq!(w, 1200);

    let rows = json(&safeloop(&[
        "demo",
        "--out",
        dir.to_str().unwrap(),
        "--json",
    ]));
    let rows = rows.as_array().unwrap();
    assert_eq!(rows[0]["controller"], "none");
    assert!(rows[0]["violations"].as_u64().unwrap() > 0);
    // Every controller runs on the same channel realization.
    for r in rows {
        assert_eq!(r["longest_blackout"], rows[0]["longest_blackout"]);
        assert_eq!(r["arrival_rate"], rows[0]["arrival_rate"]);
    }
}

/// Bad input exits 2 with a message that names what is wrong, and never panics.
fn assert_bad(args: &[&str], needles: &[&str]) {
    let out = safeloop(args);
    assert_eq!(out.code, 2, "{args:?}: exit {}\n{}", out.code, out.stderr);
    for n in needles {
        assert!(
            out.stderr.contains(n),
            "{args:?}: stderr lacks `{n}`:\n{}",
            out.stderr
        );
    }
}

pub(crate) fn naive_with(flag: &str, value: &str) -> Vec<String> {
    let mut args: Vec<String> = NAIVE.iter().map(|s| s.to_string()).collect();
    match args.iter().position(|a| a == flag) {
        Some(i) => args[i + 1] = value.to_string(),
        None => {
            args.push(flag.to_string());
            args.push(value.to_string());
        }
    }
    args
}

fn bad(flag: &str, value: &str, needles: &[&str]) {
    let args = naive_with(flag, value);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    assert_bad(&args, needles);
}

#[test]
fn malformed_channel_specs_exit_2() {
    bad(
        "--channel",
        "bernoulli:1.5",
        &["--channel", "bernoulli:1.5", "p"],
    );
    bad(
        "--channel",
        "bernoulli:x",
        &["--channel", "`x` is not a number"],
    );
    bad(
        "--channel",
        "wifi:0.5",
        &["--channel", "unknown channel `wifi`"],
    );
    bad(
        "--channel",
        "gilbert-elliott:0.1,0.2",
        &["--channel", "4 values"],
    );
    bad(
        "--uplink",
        "piecewise:1@0,0.5@nan",
        &["--uplink", "segment 2"],
    );
}

#[test]
fn unknown_plant_and_controller_exit_2() {
    bad(
        "--plant",
        "segwayy",
        &["--plant", "segwayy", "segway-nonlinear"],
    );
    bad("--controller", "pid", &["--controller", "pid", "none"]);
}

#[test]
fn bad_references_and_numbers_exit_2() {
    bad("--reference", "step:nan", &["--reference", "finite"]);
    bad("--reference", "step:inf", &["--reference", "finite"]);
    bad("--reference", "step:1@-2", &["--reference", "step time"]);
    bad("--reference", "ramp:1", &["--reference", "ramp"]);
    bad(
        "--reference",
        "step:1,2",
        &["--reference", "tracks 1 output"],
    );
    bad("--duration", "nan", &["--duration"]);
    bad("--period", "0", &["--period"]);
    bad("--period", "5min", &["--period"]);
    bad("--epsilon", "inf", &["--epsilon", "finite"]);
    bad("--disturbance", "gaussian", &["--disturbance", "gaussian"]);
    bad("--runs", "0", &["--runs"]);
}

pub(crate) fn write_trace(name: &str, period: &str, rows: &[&str]) -> PathBuf {
    let path = tmp(name);
    let mut text = format!(
        "# safeloop-trace v1\n# period: {period} s\n# links: uplink downlink\n# delays: no\n\
         # steps: {}\n# provenance: written by the safeloop CLI tests\n",
        rows.len()
    );
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn trace_files_are_replayed_and_bad_rows_named() {
    // Uplink never arrives: the naive hold keeps 0 V and the robot stays put.
    let rows: Vec<String> = (0..50).map(|k| format!("{k} 0 1")).collect();
    let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
    let good = write_trace("silent-uplink.trace", "0.01", &rows);
    let spec = format!("trace:{}", good.display());
    let mut args = naive_with("--channel", &spec);
    args.extend(["--duration", "1", "--json"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let s = json(&safeloop(&args));
    assert_eq!(s["violations"], 0, "{s:#}");
    assert_eq!(s["arrival_rate"]["uplink"].as_f64(), Some(0.0));
    assert_eq!(s["arrival_rate"]["downlink"].as_f64(), Some(1.0));

    // Line 9 is the third data row (6 header lines + 2 good rows).
    let bad_trace = write_trace("bad-row.trace", "0.01", &["0 1 1", "1 1 0", "2 1 x"]);
    let spec = format!("trace:{}", bad_trace.display());
    bad(
        "--channel",
        &spec,
        &["bad-row.trace", "line 9", "arrival flag"],
    );

    let wrong_period = write_trace("fast.trace", "0.005", &["0 1 1"]);
    let spec = format!("trace:{}", wrong_period.display());
    bad("--downlink", &spec, &["downlink channel", "period"]);

    bad("--channel", "trace:/nonexistent/x.trace", &["x.trace"]);
}

#[test]
fn unwritable_plot_exits_1() {
    let out = safeloop(&with(
        NAIVE,
        &["--duration", "0.5", "--plot", "/nonexistent-dir/x.png"],
    ));
    assert_eq!(out.code, 1, "{}", out.stderr);
    assert!(out.stderr.contains("x.png"), "{}", out.stderr);
}

#[test]
fn moas_reports_every_blackout_length() {
    let v = json(&safeloop(&[
        "moas",
        "--plant",
        "segway",
        "--max-blackout",
        "5",
        "--json",
    ]));
    let sets = v["sets"].as_array().unwrap();
    assert_eq!(sets.len(), 6);
    let mut prev_hi = f64::INFINITY;
    for (i, s) in sets.iter().enumerate() {
        assert_eq!(s["i"].as_u64().unwrap() as usize, i);
        assert!(s["rows"].as_u64().unwrap() > 4);
        assert!(s["t_star"].as_u64().is_some());
        let step = s["step_from_rest"].as_array().unwrap();
        let (lo, hi) = (step[0].as_f64().unwrap(), step[1].as_f64().unwrap());
        // The origin is admissible, and longer blackouts admit smaller steps (Thm 3.1.1).
        assert!(lo < 0.0 && hi > 0.0, "{step:?}");
        assert!(hi <= prev_hi + 1e-12);
        prev_hi = hi;
    }
    assert_eq!(v["tail"]["i"], "tail");
    let tail = v["tail"]["step_from_rest"].as_array().unwrap();
    assert!(tail[1].as_f64().unwrap() <= prev_hi + 1e-12);
}

#[test]
fn moas_bad_input_exits_2() {
    assert_bad(&["moas", "--plant", "segwayy"], &["segwayy", "segway"]);
    assert_bad(
        &["moas", "--plant", "segway", "--epsilon", "0"],
        &["epsilon"],
    );
    assert_bad(
        &["moas", "--plant", "segway", "--period=-3ms"],
        &["period", "positive"],
    );
}

#[test]
fn plant_files_are_read_and_bad_entries_named() {
    let good = "period = 0.01\nA = [[0.5]]\nB = [[0.5]]\nC = [[1.0]]\nD = [[0.0]]\nH = [[1.0], [-1.0]]\nh = [1.0, 1.0]\nBw = [[0.01]]\n";
    let path = tmp("scalar.toml");
    std::fs::write(&path, good).unwrap();
    let p = path.to_str().unwrap();
    let v = json(&safeloop(&[
        "sim",
        "--plant",
        p,
        "--controller",
        "rg-rr",
        "--reference",
        "step:3",
        "--channel",
        "bernoulli:0.5",
        "--disturbance",
        "vertices",
        "--json",
    ]));
    // r = 3 is not admissible (|x| <= 1): the governor stops short of it, safely.
    assert_eq!(v["violations"], 0);
    let bad = tmp("nan.toml");
    std::fs::write(&bad, good.replace("A = [[0.5]]", "A = [[nan]]")).unwrap();
    assert_bad(
        &[
            "sim",
            "--plant",
            bad.to_str().unwrap(),
            "--controller",
            "none",
            "--reference",
            "step:1",
        ],
        &["field A", "(0, 0)", "NaN"],
    );
    let typo = tmp("typo.toml");
    std::fs::write(&typo, good.replace("period", "periode")).unwrap();
    assert_bad(
        &[
            "sim",
            "--plant",
            typo.to_str().unwrap(),
            "--controller",
            "none",
            "--reference",
            "step:1",
        ],
        &["typo.toml", "periode"],
    );
}

#[test]
fn mpc_margin_outside_unit_interval_exits_2() {
    bad("--margin", "1.5", &["--margin", "[0, 1)"]);
    assert_bad(
        &[
            "sim",
            "--plant",
            "segway",
            "--controller",
            "none",
            "--reference",
            "step:5",
            "--margin=-0.1",
        ],
        &["--margin", "[0, 1)"],
    );
}
