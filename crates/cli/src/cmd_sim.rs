//! `safeloop sim`: the closed loop in process, from flags or a scenario file (`--scenario`,
//! whose fields the flags given override), with the summary on stdout and, on request, a plot,
//! an MCAP log and a per-step CSV of the first run.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use netem::channel::ChannelSpec;

use crate::error::{CmdError, check_output_dir};
use crate::{args, emit, plot, sim_csv, sim_log};
use sim::scenario::Scenario;
use sim::{ControllerKind, ControllerOptions, DisturbanceMode, Reference, SimConfig};

/// `safeloop sim` arguments; with `--scenario`, each flag given overrides its field.
#[derive(Args, Debug, Clone, Default)]
pub struct SimArgs {
    /// Scenario file (*.toml: plant, controller, reference profile, x0, channels, duration,
    /// seeds; see examples/); the flags given override its fields.
    #[arg(long, value_name = "TOML")]
    pub scenario: Option<PathBuf>,
    /// Plant: segway, segway-nonlinear, double-integrator, or a model file *.toml [required
    /// without --scenario]; the multi-agent segway-pair and segway-line:N take their own
    /// flags (controllers rg-multi, leader-follower --gain K, rg-slow).
    #[arg(long, value_parser = args::plant)]
    pub plant: Option<String>,
    /// Remote controller: none, rg-event, rg-rr, rg-au, mpc-tracking, networked-mpc,
    /// mpc-tracking-robust [required without --scenario].
    #[arg(long, value_parser = args::controller)]
    pub controller: Option<ControllerKind>,
    /// Reference in tracked-output units: step:A, step:A@T, const:A, piecewise:A@T0;B@T1;...,
    /// waypoints:A@T0;B@T1;..., ramp:A@T0..T1 (T in s) [required without --scenario].
    #[arg(long, value_parser = args::reference, allow_hyphen_values = true)]
    pub reference: Option<Reference>,
    /// Channel of both links: perfect, bernoulli:P, piecewise:P@T0,P@T1,...,
    /// gilbert-elliott:p,r,h,k, trace:PATH [default: perfect].
    #[arg(long, value_parser = args::channel)]
    pub channel: Option<ChannelSpec>,
    /// Uplink (controller -> plant) channel; overrides --channel.
    #[arg(long, value_parser = args::channel)]
    pub uplink: Option<ChannelSpec>,
    /// Downlink (plant -> controller) channel; overrides --channel.
    #[arg(long, value_parser = args::channel)]
    pub downlink: Option<ChannelSpec>,
    /// Simulated time: 6, 6s, 500ms [default: 6s].
    #[arg(long, value_parser = args::seconds, allow_hyphen_values = true)]
    pub duration: Option<f64>,
    /// Seed of the first run; run k uses seed + k [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of runs (in parallel); the summary aggregates them [default: 1].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub runs: Option<u64>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write a PNG of the first run.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Write the first run as an MCAP log (Foxglove opens it; `safeloop replay` checks it).
    /// An existing file is refused unless --force.
    #[arg(long, value_name = "MCAP")]
    pub log: Option<PathBuf>,
    /// Overwrite an existing --log or --out file.
    #[arg(long)]
    pub force: bool,
    /// Write every step of the first run as CSV (columns: see the README). An existing file
    /// is refused unless --force.
    #[arg(long, value_name = "CSV")]
    pub out: Option<PathBuf>,
    /// Sampling period: 5ms, 0.005, 0.01s [default: the plant's own].
    #[arg(long, value_parser = args::seconds, allow_hyphen_values = true)]
    pub period: Option<f64>,
    /// Initial state x0, comma-separated (e.g. 1,2) [default: at rest].
    #[arg(long, value_parser = args::vector, allow_hyphen_values = true)]
    pub x0: Option<args::Numbers>,
    /// Disturbance: none, uniform (in W), vertices (of W) [default: none].
    #[arg(long, value_parser = ["none", "uniform", "vertices"])]
    pub disturbance: Option<String>,
    /// Longest downlink blackout the governor handles (steps) [default: 1000].
    #[arg(long)]
    pub max_blackout: Option<usize>,
    /// Steady-state margin epsilon in (0, 1): of O_eps (eq. 3.13) for the Reference
    /// Governors, of the admissible steady states (eq. 4.13) for MPC for Tracking [default: 0.01].
    #[arg(long, visible_alias = "steady-state-margin", value_parser = args::finite, allow_hyphen_values = true)]
    pub epsilon: Option<f64>,
    /// MPC prediction horizon N (mpc-tracking, mpc-tracking-robust, networked-mpc) [default: 50].
    #[arg(long)]
    pub horizon: Option<usize>,
    /// MPC for Tracking terminal condition: moas (Õ∞ for tracking) or steady-state (x(N) = x̄)
    /// [default: moas].
    #[arg(long, value_parser = ["moas", "steady-state"])]
    pub terminal: Option<String>,
    /// Networked MPC fictitious delay τ (steps) [default: 30].
    #[arg(long)]
    pub tau: Option<usize>,
    /// MPC relative constraint margin in [0, 1): tightens the limits the MPC plans with, for
    /// plants the linear model only approximates (e.g. 0.3 for segway-nonlinear) [default: 0].
    #[arg(long, visible_alias = "constraint-margin", value_parser = args::margin, allow_hyphen_values = true)]
    pub margin: Option<f64>,
    /// The Reference Governors' model-mismatch margin: none (the nominal W), auto (on
    /// segway-nonlinear: W enlarged by the encoder's quantization and the sampled one-step
    /// error times 1.5, limits tightened by the sampled reading and output errors), once (the
    /// nominal W, the limits tightened as by auto), or a factor >= 1 over the sampled errors
    /// [default: none; the full design is empty at 5 ms with the default sensors].
    #[arg(long, value_parser = |s: &str| s.parse::<sim::mismatch::ModelMargin>())]
    pub model_margin: Option<sim::mismatch::ModelMargin>,
    /// Run the smart actuator without its admissibility monitor (for experiments: safety then
    /// rests on the controller alone).
    #[arg(long)]
    pub no_monitor: bool,
}

fn required<T: Clone>(v: &Option<T>, flag: &str) -> Result<T, CmdError> {
    v.clone()
        .ok_or_else(|| CmdError::option(flag, "required without --scenario"))
}

/// The run configuration and run count the arguments describe: the scenario's, with every
/// flag given laid over it.
pub fn config(a: &SimArgs) -> Result<(SimConfig, u64)> {
    let (mut cfg, mut runs) = match &a.scenario {
        Some(path) => {
            let (scenario, _text): (Scenario, String) =
                daemon::config::load(path).map_err(CmdError::from)?;
            let resolved = scenario.resolve(path)?;
            (resolved.config, resolved.runs)
        }
        None => {
            let cfg = SimConfig::new(
                &required(&a.plant, "--plant")?,
                required(&a.controller, "--controller")?,
                required(&a.reference, "--reference")?,
                ChannelSpec::Perfect,
            );
            (cfg, 1)
        }
    };
    if let Some(p) = &a.plant {
        if *p != cfg.plant {
            // A scenario's weights belong to its plant.
            cfg.options.weights = None;
        }
        cfg.plant.clone_from(p);
    }
    if let Some(c) = a.controller {
        cfg.controller = c;
    }
    if let Some(r) = &a.reference {
        cfg.reference = r.clone();
    }
    if let Some(c) = &a.channel {
        cfg.uplink = c.clone();
        cfg.downlink = c.clone();
    }
    if let Some(c) = &a.uplink {
        cfg.uplink = c.clone();
    }
    if let Some(c) = &a.downlink {
        cfg.downlink = c.clone();
    }
    if let Some(d) = a.duration {
        cfg.duration = d;
    }
    if let Some(p) = a.period {
        cfg.period = Some(p);
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(r) = a.runs {
        runs = r;
    }
    if let Some(x0) = &a.x0 {
        cfg.x0 = Some(x0.0.clone());
    }
    if let Some(d) = &a.disturbance {
        cfg.disturbance = d
            .parse::<DisturbanceMode>()
            .map_err(|e| CmdError::option("--disturbance", e.to_string()))?;
    }
    let o: &mut ControllerOptions = &mut cfg.options;
    if let Some(v) = a.max_blackout {
        o.max_blackout = v;
    }
    if let Some(v) = a.epsilon {
        o.epsilon = v;
    }
    if let Some(v) = a.horizon {
        o.horizon = v;
    }
    if let Some(t) = &a.terminal {
        o.terminal = t
            .parse()
            .map_err(|e: String| CmdError::option("--terminal", e))?;
    }
    if let Some(v) = a.tau {
        o.tau = v;
    }
    if let Some(v) = a.margin {
        o.margin = v;
    }
    if a.no_monitor {
        o.monitor = false;
    }
    if let Some(m) = a.model_margin {
        o.model_margin = m;
    }
    Ok((cfg, runs))
}

/// Runs `safeloop sim`.
pub fn run(a: SimArgs) -> Result<()> {
    let (cfg, runs) = config(&a)?;
    cfg.validate()?;
    if let Some(x0) = &cfg.x0 {
        let n = cfg.model()?.n();
        if x0.len() != n {
            return Err(CmdError::option(
                "--x0",
                format!(
                    "{} value(s), plant `{}` has {n} states",
                    x0.len(),
                    cfg.plant
                ),
            )
            .into());
        }
    }
    // Refused before the runs: a long batch must not end in "cannot write the plot".
    for (flag, path) in [("--plot", &a.plot), ("--log", &a.log), ("--out", &a.out)] {
        if let Some(path) = path {
            check_output_dir(flag, path)?;
        }
    }
    let bar = if runs > 1 {
        let bar = ProgressBar::new(runs);
        if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed}") {
            bar.set_style(style);
        }
        bar
    } else {
        ProgressBar::hidden()
    };
    let mut sinks: Vec<Box<dyn sim::StepSink>> = Vec::new();
    if a.log.is_some() && a.log == a.out {
        return Err(CmdError::option("--out", "is the --log file: give them two paths").into());
    }
    if let Some(path) = &a.log {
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
            daemon::log::now_ns(),
            a.force,
        )?;
        sinks.push(Box::new(log));
    }
    if let Some(path) = &a.out {
        let model = cfg.model()?;
        let csv = sim_csv::CsvSink::create(path, &model, a.force).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                CmdError::Exists { path: path.clone() }
            } else {
                CmdError::Output {
                    option: "--out".into(),
                    path: path.clone(),
                    source,
                }
            }
        })?;
        sinks.push(Box::new(csv));
    }
    let sink = sim_csv::tee(sinks);
    let batch = sim::run_batch_with(&cfg, runs as usize, sink, &|| bar.inc(1))?;
    bar.finish_and_clear();
    if let Some(path) = &a.plot {
        plot::plot_run(path, &batch.info, &batch.first)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &a.out {
        eprintln!("wrote {}", path.display());
    }
    if a.json {
        emit(&serde_json::to_string_pretty(&batch.summary)?)
    } else {
        emit(&batch.summary.to_string())
    }
}
