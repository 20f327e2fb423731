//! `safeloop info LOG...`: a summary of each run log (duration, start and end, topics with
//! counts and schemas, the session, the plant's safety record), like `mcap info` or
//! `ros2 bag info`. A log cut short by a kill is summarised up to the cut.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use daemon::log::{LogError, LogInfo, read_log, summarize};

/// `safeloop info` arguments.
#[derive(Args, Debug, Clone)]
pub struct InfoArgs {
    /// MCAP logs of the daemons or of `safeloop sim --log`.
    #[arg(required = true, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Print a JSON array of summaries on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Summarises one log file.
pub fn info(path: &std::path::Path) -> Result<LogInfo, LogError> {
    let contents = read_log(path)?;
    let bytes = std::fs::metadata(path)
        .map_err(|source| LogError::Open {
            path: path.to_owned(),
            source,
        })?
        .len();
    Ok(summarize(&contents, bytes))
}

/// Runs `safeloop info`.
pub fn run(args: InfoArgs) -> Result<()> {
    let infos = args
        .logs
        .iter()
        .map(|p| info(p))
        .collect::<Result<Vec<_>, _>>()?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&infos)?);
    } else {
        for (k, i) in infos.iter().enumerate() {
            if k > 0 {
                println!();
            }
            print!("{i}");
        }
    }
    Ok(())
}
