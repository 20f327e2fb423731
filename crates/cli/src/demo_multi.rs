//! The multi-agent table of `safeloop demo` (thesis 5.7): `segway-pair`, both agents 1 m, every
//! one of the six links Bernoulli 0.5, one row per controller: the multi-agent RG of ch. 5, the
//! leader-follower baseline (K = 0.25) and the slow centralized RG on an ideal channel (no
//! colouring row: a pair's two agents share the rope, so its colour classes are the singletons
//! and the row would repeat the first). Violations count the tilts, the voltages and the
//! distance.

use std::fmt::Write as _;

use clap::Parser as _;

use crate::sim_multi::{MultiSimArgs, simulate};

/// The rows: label and the `safeloop sim` arguments after `--plant segway-pair`.
pub const ROWS: &[(&str, &[&str])] = &[
    ("rg-multi (ch. 5)", &["--controller", "rg-multi"]),
    (
        "leader-follower K = 0.25",
        &["--controller", "leader-follower", "--gain", "0.25"],
    ),
    ("rg-slow (T = 0.1 s, ideal)", &["--controller", "rg-slow"]),
];

/// The multi-agent table for seed `seed`.
pub fn table(seed: u64) -> anyhow::Result<String> {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "\nmulti-agent: segway-pair (T = 0.01 s), both agents step:1, 6 s, every link bernoulli:0.5, seed {seed}"
    );
    let header = [
        "controller",
        "violations",
        "max |tilt| (limit 0.1)",
        "distance (band [0.4, 0.6])",
        "settling",
    ];
    let mut body: Vec<[String; 5]> = vec![header.map(str::to_string)];
    for (label, extra) in ROWS {
        let seed_text = seed.to_string();
        let mut argv = vec![
            "safeloop sim",
            "--plant",
            "segway-pair",
            "--channel",
            "bernoulli:0.5",
            "--reference",
            "step:1",
            "--duration",
            "6",
            "--seed",
            &seed_text,
        ];
        argv.extend_from_slice(extra);
        let args = MultiSimArgs::try_parse_from(argv)?;
        let (_, s, _) = simulate(&args)?;
        body.push([
            (*label).to_string(),
            s.summary.violations.to_string(),
            format!("{:.4}", s.max_abs_tilt_rad),
            s.distance_range_m
                .map_or("-".into(), |(lo, hi)| format!("[{lo:.3}, {hi:.3}] m")),
            s.summary
                .settling_time_s
                .map_or("never".into(), |t| format!("{t:.2} s")),
        ]);
    }
    let widths: Vec<usize> = (0..5)
        .map(|c| body.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
        .collect();
    for (k, row) in body.iter().enumerate() {
        let mut l = format!("{:<w$}", row[0], w = widths[0]);
        for c in 1..5 {
            let _ = write!(l, "  {:>w$}", row[c], w = widths[c]);
        }
        let _ = writeln!(out, "{l}");
        if k == 0 {
            let _ = writeln!(out, "{}", "-".repeat(l.chars().count()));
        }
    }
    Ok(out)
}
