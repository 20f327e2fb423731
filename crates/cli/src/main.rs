//! `safeloop`: the command line. Thin: parsing, printing, exit codes; the work is in the library.
//!
//! Exit codes: 0 success, 1 failure that is not the input's fault (an output file that cannot
//! be written, a solver failure, a bug), 2 bad input (clap's own usage errors are 2 as well).
//! The innermost typed error of the chain decides, through its `exit_code`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};

use safeloop::error::CmdError;
use safeloop::sim::{self, CatalogueError, SimError};
use safeloop::{
    cmd_info, cmd_moas, cmd_netem, cmd_replay, cmd_setup, cmd_sim, cmd_sweep, cmd_trace, demo,
    emit, plot,
};

#[derive(Parser, Debug)]
#[command(
    name = "safeloop",
    version,
    about = "Keep a machine inside its safety limits while it is controlled over lossy Wi-Fi"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate the closed loop in process, with channel models or traces in place of the network.
    Sim(Box<cmd_sim::SimArgs>),
    /// The Segway under a bad channel, one row per controller, and demo.png.
    Demo(DemoArgs),
    /// Packet-arrival traces: statistics, synthesis, recording (record/echo).
    #[command(subcommand)]
    Trace(cmd_trace::TraceCmd),
    /// Maximal Output Admissible Sets with packet loss: t_i, rows, admissible steps from rest.
    Moas(cmd_moas::MoasArgs),
    /// Userspace loss-injection UDP proxy between controller and actuator.
    Netem(cmd_netem::NetemArgs),
    /// Feed a recorded MCAP log to the state machines again; fails if any output differs.
    Replay(cmd_replay::ReplayArgs),
    /// Write a key and the three daemons' configuration files for one loop.
    Setup(cmd_setup::SetupArgs),
    /// Run a grid of simulations (or one shard of it: Slurm, Kubernetes), or merge shards.
    Sweep(cmd_sweep::SweepArgs),
    /// Summarise run logs: duration, topics, session, violations (like `mcap info`).
    Info(cmd_info::InfoArgs),
    /// Estimation over lossy links: error tails, arrival probabilities, sensor power policies.
    #[command(subcommand)]
    Analyze(safeloop::cmd_analyze::AnalyzeCmd),
}

#[derive(Args, Debug)]
struct DemoArgs {
    /// Directory for demo.png (created if missing).
    #[arg(long, default_value = ".")]
    out: PathBuf,
    /// Seed of the channel and disturbance realization shared by all controllers.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the summaries as a JSON array on stdout.
    #[arg(long)]
    json: bool,
}

fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    let rows = demo::run_demo(args.seed)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let path = args.out.join("demo.png");
    let runs: Vec<plot::LabeledRun<'_>> = rows
        .iter()
        .map(|r| plot::LabeledRun {
            label: &r.summary.controller,
            records: &r.records,
        })
        .collect();
    if let Some(first) = rows.first() {
        let title = format!(
            "demo: {} under {} (both links), seed {}",
            first.info.plant, first.info.uplink, args.seed
        );
        plot::plot_runs(&path, &first.info, &title, &runs)?;
    }
    if args.json {
        emit(&serde_json::to_string_pretty(&rows)?)
    } else {
        emit(&format!("{}\nwrote {}", demo::table(&rows), path.display()))
    }
}

/// The exit code one typed error of the workspace calls for; `None` for any other error
/// (an `std::io::Error` from a context, a third-party error), which says nothing by itself.
fn code_of(cause: &(dyn std::error::Error + 'static)) -> Option<u8> {
    macro_rules! typed {
        ($($t:ty),* $(,)?) => {
            $(if let Some(e) = cause.downcast_ref::<$t>() {
                return Some(e.exit_code());
            })*
        };
    }
    typed!(
        SimError,
        CmdError,
        CatalogueError,
        sim::config::FieldError,
        sim::scenario::ScenarioError,
        governor::GovernorError,
        governor::node::NodeError,
        governor::reference::ParseError,
        plant::PlantError,
        plant::process::ProcessError,
        plant::process::InputError,
        actuator::ActuatorError,
        netem::NetemError,
        daemon::proxy::ProxyError,
        daemon::recorder::RecorderError,
        daemon::setup::SetupError,
        daemon::replay::ReplayError,
        daemon::shell::ShellError,
        daemon::log::LogError,
        estimation::EstimationError,
        wire::KeyError,
        wire::DecodeError,
        wire::EncodeError,
        multi::MultiError,
    );
    // The plot module is being split elsewhere; its variants are classified here until
    // `PlotError` has an `exit_code` of its own.
    cause.downcast_ref::<plot::PlotError>().map(|e| match e {
        plot::PlotError::Empty { .. } | plot::PlotError::Log(_) => 2,
        plot::PlotError::Draw { .. } => 1,
    })
}

/// The code of the innermost typed error in the chain (the one that knows what went wrong),
/// 1 when there is none: a failure that no typed error blames on the input is not its fault.
fn exit_code(err: &anyhow::Error) -> u8 {
    err.chain().filter_map(code_of).last().unwrap_or(1)
}

/// `error: <message>` then each cause on its own line, skipping a cause whose text an outer
/// message already carries (a wrapper that quotes its source).
fn render(err: &anyhow::Error) -> String {
    let mut out = format!("error: {err}");
    for cause in err.chain().skip(1) {
        let text = cause.to_string();
        if !text.is_empty() && !out.contains(&text) {
            out.push_str("\n  caused by: ");
            out.push_str(&text);
        }
    }
    out
}

fn main() -> ExitCode {
    // A multi-agent plant has its own flags and controllers (sim_multi); the rest is as before.
    let result = match safeloop::sim_multi::intercept(std::env::args_os().collect()) {
        Some(result) => result,
        None => dispatch(Cli::parse()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("{}", render(&err));
            ExitCode::from(exit_code(&err))
        }
    }
}

fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(args) => cmd_sim::run(*args),
        Command::Demo(args) => run_demo(args),
        Command::Trace(cmd) => cmd_trace::run(cmd),
        Command::Moas(args) => cmd_moas::run(args),
        Command::Netem(args) => cmd_netem::run(args),
        Command::Replay(args) => cmd_replay::run(args),
        Command::Setup(args) => cmd_setup::run(args),
        Command::Sweep(args) => cmd_sweep::run(args),
        Command::Info(args) => cmd_info::run(args),
        Command::Analyze(cmd) => safeloop::cmd_analyze::run(cmd),
    }
}
