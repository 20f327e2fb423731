//! `safeloop-plant`: the simulated plant next to the actuator (see `daemon::plant`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use daemon::plant::{self, Overrides};

/// Simulates a plant for safeloop-actuator over iceoryx2, one period per input, and logs its
/// true state.
#[derive(Parser, Debug)]
#[command(name = "safeloop-plant", version)]
struct Args {
    /// The configuration file (TOML; see `daemon::plant`).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Override `link.service`.
    #[arg(long)]
    service: Option<String>,
    /// Override `log.path` (relative to the working directory).
    #[arg(long, value_name = "MCAP")]
    log: Option<PathBuf>,
    /// Stop after this many inputs were applied.
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let overrides = Overrides {
        service: args.service,
        log: args.log,
        steps: args.steps,
    };
    daemon::shell::main("safeloop-plant", || plant::main(&args.config, overrides))
}
