//! `safeloop-plant`: the simulated plant next to the actuator (see `plant::daemon`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::Parser;
use plant::daemon::{DaemonError, Overrides, PlantConfig};

/// Simulates a plant for safeloop-actuator over iceoryx2, one period per input, and logs its
/// true state.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// The configuration file (TOML; see `plant::daemon`).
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
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("safeloop-plant: error: {e:#}");
            let user = e
                .downcast_ref::<DaemonError>()
                .is_some_and(DaemonError::is_user_error);
            ExitCode::from(if user { 2 } else { 1 })
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let (config, text) =
        daemon::config::load::<PlantConfig>(&args.config).map_err(DaemonError::from)?;
    let overrides = Overrides {
        service: args.service,
        log: args.log,
        steps: args.steps,
    };
    let setup = plant::daemon::setup(&args.config, &text, &config, &overrides)?;

    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("cannot install the SIGINT/SIGTERM handler")?;

    let stats = plant::daemon::serve(setup, overrides.steps, &stop)?;
    println!("{}", serde_json::to_string(&stats)?);
    Ok(())
}
