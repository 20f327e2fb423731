//! `safeloop replay LOG...`: feeds the logged inputs of a run to the same state machines again
//! and fails if any output differs. The replay itself is `daemon::replay`; this is the command
//! line around it (printing, `--json`, `--plot`).
//!
//! Several logs of one run (the three daemons' logs) are replayed one by one and drawn together
//! by `--plot`. A plant log records physics, not a state machine: with `--plot` it is drawn
//! (tilt, voltage, limits) and skipped by the replay; alone and without `--plot` it is an error.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;
pub use daemon::replay::{Mismatch, ReplayError, ReplayReport, replay};
use serde::Serialize;

/// `safeloop replay` arguments.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// MCAP logs of one run: a daemon's (controller, actuator, plant) or `safeloop sim --log`'s.
    #[arg(required = true, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Draw the logged run (tracked output, constrained outputs with their limits, input,
    /// arrivals) from all the logs together to this PNG.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print the report as JSON (one object for one log, an array for several).
    #[arg(long)]
    pub json: bool,
}

/// One log's outcome in a multi-log replay.
#[derive(Debug, Serialize)]
struct Entry<'a> {
    log: String,
    /// `None` for a log with no state machine (a plant log).
    report: Option<&'a ReplayReport>,
}

/// Runs `safeloop replay`.
pub fn run(args: ReplayArgs) -> Result<()> {
    if let Some(png) = &args.plot {
        crate::error::check_output_dir("--plot", png)?;
    }
    let mut reports: Vec<(&Path, Option<ReplayReport>)> = Vec::new();
    for log in &args.logs {
        if let Some(r) = crate::sim_multi_setup::replay(log, args.json) {
            r?;
            continue;
        }
        match replay(log) {
            Ok(r) => reports.push((log, Some(r))),
            // A plant log has nothing to replay; it is still worth drawing with the others.
            Err(ReplayError::Nothing { .. }) if args.plot.is_some() || args.logs.len() > 1 => {
                reports.push((log, None));
            }
            Err(e) => return Err(e.into()),
        }
    }
    if reports.is_empty() {
        // Only multi-agent controller logs: replayed and printed above.
        return Ok(());
    }
    if reports.iter().all(|(_, r)| r.is_none()) && args.plot.is_none() {
        // Several plant logs and no plot: nothing at all to do is still the input's fault.
        return Err(replay(&args.logs[0]).unwrap_err().into());
    }
    if let Some(png) = &args.plot {
        let logs: Vec<&Path> = args.logs.iter().map(PathBuf::as_path).collect();
        crate::plot::plot_logs_png(png, &logs)?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        if let [(_, Some(report))] = reports.as_slice() {
            println!("{}", serde_json::to_string_pretty(report)?);
        } else {
            let entries: Vec<Entry<'_>> = reports
                .iter()
                .map(|(log, r)| Entry {
                    log: log.display().to_string(),
                    report: r.as_ref(),
                })
                .collect();
            println!("{}", serde_json::to_string_pretty(&entries)?);
        }
    } else {
        for (log, r) in &reports {
            match r {
                Some(report) => println!("{}", report.display(log)),
                None => println!("{}: a plant log: drawn, nothing to replay", log.display()),
            }
        }
    }
    for (log, r) in &reports {
        if let Some(report) = r {
            report.verdict(log)?;
        }
    }
    Ok(())
}
