//! `safeloop replay RUN.mcap`: feeds the logged inputs of a run to the same state machines again
//! and fails if any output differs. The replay itself is `daemon::replay`; this is the command
//! line around it (printing, `--json`, `--plot`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
pub use daemon::replay::{Mismatch, ReplayReport, replay};

/// `safeloop replay` arguments.
#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// The MCAP log of a daemon or of `safeloop sim --log`.
    pub log: PathBuf,
    /// Draw the logged run (tracked output, tilt, input, arrivals) to this PNG.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `safeloop replay`.
pub fn run(args: ReplayArgs) -> Result<()> {
    let report = replay(&args.log)?;
    if let Some(png) = &args.plot {
        crate::plot::plot_log(png, &args.log)?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", report.display(&args.log));
    }
    report.verdict(&args.log)?;
    Ok(())
}
