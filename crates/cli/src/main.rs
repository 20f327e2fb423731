//! `safeloop`: the command line. Thin: parsing, printing, exit codes; the work is in the library.
//!
//! Exit codes: 0 success, 1 failure that is not the input's fault (an output file that cannot
//! be written, a solver failure, a bug), 2 bad input (clap's own usage errors are 2 as well).
//! The innermost typed error of the chain decides, through its `exit_code`.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use netem::channel::ChannelSpec;

use safeloop::error::{CmdError, check_output_dir};
use safeloop::sim::{
    self, CatalogueError, ControllerKind, ControllerOptions, DisturbanceMode, Reference, SimConfig,
    SimError,
};
use safeloop::{cmd_moas, cmd_netem, cmd_replay, cmd_setup, cmd_trace, demo, plot, sim_log};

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
    Sim(Box<SimArgs>),
    /// The Segway under a bad channel, one row per controller, and demo.png.
    Demo(DemoArgs),
    /// Packet-arrival traces: statistics, synthesis, replay.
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
}

fn parse_controller(s: &str) -> Result<ControllerKind, String> {
    s.parse::<ControllerKind>().map_err(|e| e.to_string())
}

fn parse_channel(s: &str) -> Result<ChannelSpec, String> {
    s.parse::<ChannelSpec>().map_err(|e| e.to_string())
}

fn parse_reference(s: &str) -> Result<Reference, String> {
    s.parse::<Reference>().map_err(|e| e.to_string())
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    sim::parse_seconds(s).map_err(|e| e.to_string())
}

fn parse_margin(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (0.0..1.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` is not a margin in [0, 1)")),
    }
}

fn parse_finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("`{s}` is not a finite number")),
    }
}

#[derive(Args, Debug)]
struct SimArgs {
    /// Builtin plant: segway, segway-nonlinear, double-integrator; the multi-agent segway-pair
    /// and segway-line:N take their own flags (rg-multi, leader-follower --gain K, rg-slow).
    #[arg(long)]
    plant: String,
    /// Remote controller: none, rg-event, rg-rr, rg-au, mpc-tracking, networked-mpc.
    #[arg(long, value_parser = parse_controller)]
    controller: ControllerKind,
    /// Desired reference in tracked-output units: step:A, step:A@T (T in s), const:A.
    #[arg(long, value_parser = parse_reference)]
    reference: Reference,
    /// Channel of both links: perfect, bernoulli:P, piecewise:P@T0,P@T1,..., gilbert-elliott:p,r,h,k, trace:PATH.
    #[arg(long, value_parser = parse_channel, default_value = "perfect")]
    channel: ChannelSpec,
    /// Uplink (controller -> plant) channel; overrides --channel.
    #[arg(long, value_parser = parse_channel)]
    uplink: Option<ChannelSpec>,
    /// Downlink (plant -> controller) channel; overrides --channel.
    #[arg(long, value_parser = parse_channel)]
    downlink: Option<ChannelSpec>,
    /// Simulated time (s, or with a unit: 6, 6s, 500ms).
    #[arg(long, value_parser = parse_seconds, default_value = "6")]
    duration: f64,
    /// Seed of the first run; run k uses seed + k.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of runs (in parallel); the summary aggregates them.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    runs: u64,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Write a PNG of the first run.
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
    /// Write the first run as an MCAP log (Foxglove opens it; `safeloop replay` checks it).
    #[arg(long, value_name = "MCAP")]
    log: Option<PathBuf>,
    /// Sampling period (5ms, 0.005, 0.01s); default: the plant's own.
    #[arg(long, value_parser = parse_seconds)]
    period: Option<f64>,
    /// Disturbance: none, uniform (in W), vertices (of W).
    #[arg(long, default_value = "none")]
    disturbance: DisturbanceMode,
    /// Longest downlink blackout the governor handles (steps).
    #[arg(long, default_value_t = ControllerOptions::default().max_blackout)]
    max_blackout: usize,
    /// Steady-state margin epsilon (eq. 3.13).
    #[arg(long, value_parser = parse_finite, default_value_t = ControllerOptions::default().epsilon)]
    epsilon: f64,
    /// MPC prediction horizon N (mpc-tracking, networked-mpc).
    #[arg(long, default_value_t = ControllerOptions::default().horizon)]
    horizon: usize,
    /// MPC for Tracking terminal condition: moas (Õ∞ for tracking) or steady-state (x(N) = x̄).
    #[arg(long, default_value = "moas")]
    terminal: governor::mpc::Terminal,
    /// Networked MPC fictitious delay τ (steps).
    #[arg(long, default_value_t = ControllerOptions::default().tau)]
    tau: usize,
    /// MPC relative constraint margin in [0, 1): tightens the limits the MPC plans with, for
    /// plants the linear model only approximates (e.g. 0.3 for segway-nonlinear).
    #[arg(long, value_parser = parse_margin, default_value_t = ControllerOptions::default().margin)]
    margin: f64,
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

/// Prints `text` and a newline on stdout; a closed pipe (`| head`) is not an error.
fn emit(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("stdout"),
        _ => Ok(()),
    }
}

fn run_sim(args: SimArgs) -> anyhow::Result<()> {
    let mut cfg = SimConfig::new(
        &args.plant,
        args.controller,
        args.reference,
        args.channel.clone(),
    );
    cfg.uplink = args.uplink.unwrap_or_else(|| args.channel.clone());
    cfg.downlink = args.downlink.unwrap_or(args.channel);
    cfg.duration = args.duration;
    cfg.period = args.period;
    cfg.seed = args.seed;
    cfg.disturbance = args.disturbance;
    cfg.options = ControllerOptions {
        max_blackout: args.max_blackout,
        epsilon: args.epsilon,
        horizon: args.horizon,
        terminal: args.terminal,
        tau: args.tau,
        margin: args.margin,
        ..ControllerOptions::default()
    };
    // Refused before the runs: a long batch must not end in "cannot write the plot".
    if let Some(path) = &args.plot {
        check_output_dir("--plot", path)?;
    }
    if let Some(path) = &args.log {
        check_output_dir("--log", path)?;
    }
    let runs = args.runs as usize;
    let bar = if runs > 1 {
        let bar = ProgressBar::new(args.runs);
        if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed}") {
            bar.set_style(style);
        }
        bar
    } else {
        ProgressBar::hidden()
    };
    let sink: Option<Box<dyn sim::StepSink>> = match &args.log {
        Some(path) => {
            let model = cfg.model()?;
            let spec = sim::catalogue::actuator_spec(
                cfg.controller,
                &model,
                &cfg.effective_options(),
                &sim::DesignCache::new(),
            )?;
            let description = format!(
                "safeloop sim --plant {} --controller {} --reference {} --uplink {} --downlink {} --seed {}",
                cfg.plant, cfg.controller, cfg.reference, cfg.uplink, cfg.downlink, cfg.seed
            );
            let log = sim_log::SimLog::create(
                path,
                &cfg.controller_section(),
                model.period,
                &spec,
                &description,
            )
            .map_err(|e| SimError::Log(format!("{}: {e}", path.display())))?;
            Some(Box::new(log))
        }
        None => None,
    };
    let batch = sim::run_batch_with(&cfg, runs, sink, &|| bar.inc(1))?;
    bar.finish_and_clear();
    if let Some(path) = &args.plot {
        plot::plot_run(path, &batch.info, &batch.first)?;
        eprintln!("wrote {}", path.display());
    }
    if args.json {
        emit(&serde_json::to_string_pretty(&batch.summary)?)
    } else {
        emit(&batch.summary.to_string())
    }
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
        Command::Sim(args) => run_sim(*args),
        Command::Demo(args) => run_demo(args),
        Command::Trace(cmd) => cmd_trace::run(cmd),
        Command::Moas(args) => cmd_moas::run(args),
        Command::Netem(args) => cmd_netem::run(args),
        Command::Replay(args) => cmd_replay::run(args),
        Command::Setup(args) => cmd_setup::run(args),
    }
}
