//! `safeloop sim` on a multi-agent plant (`segway-pair`, `segway-line:N`): its own flags and
//! controllers (`rg-multi`, `leader-follower --gain K`, `rg-slow`), the usual summary, and a
//! plot of every agent, the distances with their band and the schedule.
//!
//! `safeloop sim` hands its arguments here when `--plant` names a multi-agent plant
//! ([`intercept`]), so the single-agent command line stays as it is.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context as _;
use clap::Parser;
use netem::channel::ChannelSpec;
use rayon::prelude::*;
use serde::Serialize;

use multi::closed_loop::run;
use multi::{DesignOptions, LinkSpecs, MultiDesign, RunConfig, RunResult, Strategy};

use crate::error::check_output_dir;
use crate::sim::{DisturbanceMode, LoopInfo, Reference, RunStats, Summary, output_limits};

/// The multi-agent controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MultiKind {
    /// Thesis ch. 5: one actuator per step (or one colour class with `--colouring`).
    RgMulti,
    /// Leader-follower with implicit communication (5.7).
    LeaderFollower,
    /// Centralized standard RG at T = 0.1 s on ideal links (5.7).
    RgSlow,
}

impl std::str::FromStr for MultiKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rg-multi" => Ok(MultiKind::RgMulti),
            "leader-follower" => Ok(MultiKind::LeaderFollower),
            "rg-slow" => Ok(MultiKind::RgSlow),
            other => Err(format!(
                "`{other}` is not a multi-agent controller: expected rg-multi, leader-follower, rg-slow"
            )),
        }
    }
}

impl MultiKind {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            MultiKind::RgMulti => "rg-multi",
            MultiKind::LeaderFollower => "leader-follower",
            MultiKind::RgSlow => "rg-slow",
        }
    }
}

/// Period of the slow-communication baseline (5.7).
pub const SLOW_PERIOD: f64 = 0.1;

fn parse_channel(s: &str) -> Result<ChannelSpec, String> {
    s.parse::<ChannelSpec>().map_err(|e| e.to_string())
}

fn parse_reference(s: &str) -> Result<Reference, String> {
    s.parse::<Reference>().map_err(|e| e.to_string())
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    crate::sim::parse_seconds(s).map_err(|e| e.to_string())
}

/// `safeloop sim` for multi-agent plants.
#[derive(Parser, Debug)]
#[command(
    name = "safeloop sim",
    about = "Simulate a multi-agent loop (thesis ch. 5)"
)]
pub struct MultiSimArgs {
    /// Multi-agent plant: segway-pair, segway-line:N (N >= 2).
    #[arg(long)]
    pub plant: String,
    /// rg-multi, leader-follower (with --gain), rg-slow.
    #[arg(long)]
    pub controller: MultiKind,
    /// Follower gain K of leader-follower (u = K (d - d*)).
    #[arg(long, default_value_t = 0.25)]
    pub gain: f64,
    /// rg-multi: update one colour class of the interaction graph per step.
    #[arg(long)]
    pub colouring: bool,
    /// Desired reference in metres, for every agent (step:A, step:A@T, const:A) or one value
    /// per agent (step:A1,A2).
    #[arg(long, value_parser = parse_reference)]
    pub reference: Reference,
    /// Channel of every link (3 per agent).
    #[arg(long, value_parser = parse_channel, default_value = "perfect")]
    pub channel: ChannelSpec,
    /// Controller -> actuator links θ_i: once for all agents or once per agent; overrides --channel.
    #[arg(long, value_parser = parse_channel, visible_alias = "uplink")]
    pub theta: Vec<ChannelSpec>,
    /// Sensor -> controller links γ_i (as --theta).
    #[arg(long, value_parser = parse_channel)]
    pub gamma: Vec<ChannelSpec>,
    /// Actuator -> controller acknowledgment links ν_i (as --theta).
    #[arg(long, value_parser = parse_channel)]
    pub nu: Vec<ChannelSpec>,
    /// Both plant -> controller families (γ and ν); overridden by --gamma / --nu.
    #[arg(long, value_parser = parse_channel)]
    pub downlink: Option<ChannelSpec>,
    /// Simulated time (s, or with a unit).
    #[arg(long, value_parser = parse_seconds, default_value = "6")]
    pub duration: f64,
    /// Seed of the first run; run k uses seed + k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of runs (in parallel).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub runs: u64,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write a PNG of the first run.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Disturbance: none, uniform, vertices (of W; rg-multi then designs with W).
    #[arg(long, default_value = "none")]
    pub disturbance: DisturbanceMode,
    /// Steady-state margin ε.
    #[arg(long, default_value_t = 0.01)]
    pub epsilon: f64,
}

/// When `argv` is `safeloop sim ... --plant P ...` with a multi-agent P, runs it.
pub fn intercept(argv: Vec<OsString>) -> Option<anyhow::Result<()>> {
    let args: Vec<String> = argv
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    if args.get(1).map(String::as_str) != Some("sim") {
        return None;
    }
    let plant = args.iter().enumerate().find_map(|(k, a)| {
        a.strip_prefix("--plant=")
            .map(str::to_string)
            .or_else(|| (a == "--plant").then(|| args.get(k + 1).cloned()).flatten())
    })?;
    if !multi::user::is_multi_agent_plant(&plant) {
        return None;
    }
    let mut rest = vec![OsString::from("safeloop sim")];
    rest.extend(argv.into_iter().skip(2));
    let parsed = MultiSimArgs::parse_from(rest);
    Some(run_multi(parsed))
}

/// The summary of `sim --json` plus what only a multi-agent loop has.
#[derive(Debug, Serialize)]
pub struct MultiSummary {
    /// The usual summary (violations count every row, distances included).
    #[serde(flatten)]
    pub summary: Summary,
    /// Number of agents.
    pub agents: usize,
    /// Per-agent channel specs: θ, γ, ν.
    pub links: Vec<[String; 3]>,
    /// rg-multi: colour classes of the interaction graph (scheduled one per step with
    /// --colouring).
    pub colour_classes: Vec<Vec<usize>>,
    /// Whether ∂U is viable, i.e. convergence to a Pareto-optimal point is guaranteed.
    pub convergence_guaranteed: bool,
    /// The viability report.
    pub viability: multi::viability::Viability,
    /// Largest and smallest distance between neighbours over all runs (m).
    pub distance_range_m: Option<(f64, f64)>,
    /// Largest |tilt| over all agents and runs (rad).
    pub max_abs_tilt_rad: f64,
    /// Steps on which no actuator got a new input, summed over runs.
    pub idle_steps: u64,
}

fn per_agent(
    specs: &[ChannelSpec],
    fallback: &ChannelSpec,
    n: usize,
    flag: &str,
) -> anyhow::Result<Vec<ChannelSpec>> {
    match specs.len() {
        0 => Ok(vec![fallback.clone(); n]),
        1 => Ok(vec![specs[0].clone(); n]),
        k if k == n => Ok(specs.to_vec()),
        k => Err(multi::MultiError::Invalid(format!(
            "--{flag} given {k} times: give it once (every agent) or {n} times (one per agent)"
        ))
        .into()),
    }
}

/// Runs `safeloop sim` on a multi-agent plant.
pub fn run_multi(args: MultiSimArgs) -> anyhow::Result<()> {
    if let Some(path) = &args.plot {
        check_output_dir("--plot", path)?;
    }
    let (design, summary, results) = simulate(&args)?;
    if let Some(path) = &args.plot {
        plot_multi(path, &design, &summary.summary, &results[0])?;
        eprintln!("wrote {}", path.display());
    }
    let text = if args.json {
        serde_json::to_string_pretty(&summary)?
    } else {
        format!(
            "{}agents {}  colour classes {:?}  convergence guaranteed {}  distance range {}  idle steps {}",
            summary.summary,
            summary.agents,
            summary.colour_classes,
            summary.convergence_guaranteed,
            summary
                .distance_range_m
                .map_or("-".to_string(), |(lo, hi)| format!("[{lo:.4}, {hi:.4}] m")),
            summary.idle_steps
        )
    };
    crate::sim_multi_out::emit(&text)
}

/// The runs of `args` and their summary (what `sim` prints), without printing.
pub fn simulate(
    args: &MultiSimArgs,
) -> anyhow::Result<(Arc<MultiDesign>, MultiSummary, Vec<RunResult>)> {
    if !(args.epsilon > 0.0 && args.epsilon < 1.0) {
        return Err(multi::MultiError::Invalid(format!(
            "--epsilon {}: must lie in (0, 1)",
            args.epsilon
        ))
        .into());
    }
    let period = (args.controller == MultiKind::RgSlow).then_some(SLOW_PERIOD);
    let sys = multi::user::plant_by_name(&args.plant, period)?;
    let n = sys.n_actuators();
    let ideal = args.controller == MultiKind::RgSlow;
    let perfect = ChannelSpec::Perfect;
    let down = args
        .downlink
        .clone()
        .unwrap_or_else(|| args.channel.clone());
    let links = if ideal {
        LinkSpecs::uniform(&perfect, n)
    } else {
        LinkSpecs {
            theta: per_agent(&args.theta, &args.channel, n, "theta")?,
            gamma: per_agent(&args.gamma, &down, n, "gamma")?,
            nu: per_agent(&args.nu, &down, n, "nu")?,
        }
    };
    let disturbances = args.disturbance != DisturbanceMode::None;
    let design = Arc::new(MultiDesign::new(
        sys,
        DesignOptions {
            epsilon: args.epsilon,
            disturbances: disturbances && args.controller != MultiKind::LeaderFollower,
            ..DesignOptions::default()
        },
    )?);
    let strategy = match args.controller {
        MultiKind::RgMulti => Strategy::RgMulti {
            colouring: args.colouring,
        },
        MultiKind::LeaderFollower => Strategy::LeaderFollower { gain: args.gain },
        MultiKind::RgSlow => Strategy::Central,
    };
    let model_period = design.system.model.period;
    let steps = (args.duration / model_period).round().max(1.0) as u64;
    let results: Vec<RunResult> = (0..args.runs)
        .into_par_iter()
        .map(|k| {
            run(
                &design,
                strategy,
                &RunConfig {
                    steps,
                    seed: args.seed.wrapping_add(k),
                    reference: args.reference.clone(),
                    disturbance: args.disturbance,
                    links: links.clone(),
                    record: k == 0 && args.plot.is_some(),
                },
            )
        })
        .collect::<Result<_, _>>()?;
    let summary = summarize(args, &design, &links, steps, &results);
    Ok((design, summary, results))
}

fn summarize(
    args: &MultiSimArgs,
    design: &MultiDesign,
    links: &LinkSpecs,
    steps: u64,
    results: &[RunResult],
) -> MultiSummary {
    let sys = &design.system;
    let model = &sys.model;
    let name_of = |specs: &[ChannelSpec]| {
        let first = specs[0].to_string();
        if specs.iter().all(|s| s.to_string() == first) {
            first
        } else {
            specs
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(";")
        }
    };
    let controller = match (args.controller, args.colouring) {
        (MultiKind::RgMulti, true) => "rg-multi (colouring)".to_string(),
        (MultiKind::LeaderFollower, _) => format!("leader-follower (K = {})", args.gain),
        (k, _) => k.name().to_string(),
    };
    let info = LoopInfo {
        plant: args.plant.clone(),
        controller,
        uplink: name_of(&links.theta),
        downlink: format!("{} (γ), {} (ν)", name_of(&links.gamma), name_of(&links.nu)),
        reference: args.reference.to_string(),
        disturbance: args.disturbance.to_string(),
        period_s: model.period,
        steps,
        output_names: model.output_names.clone(),
        output_limits: output_limits(model),
        constraints: (0..model.q()).map(|k| row_text(design, k)).collect(),
        tracked_dim: model.c_out.nrows(),
        // Each agent settles on the reference itself (the multi-agent RG keeps it admissible
        // or reports the design as not viable).
        settling_target: {
            let r = args.reference.at_step(steps, model.period);
            if r.len() == 1 {
                vec![r[0]; model.c_out.nrows()]
            } else {
                r
            }
        },
        settling_against: crate::sim::SettlingAgainst::Reference,
    };
    let stats: Vec<RunStats> = results
        .iter()
        .map(|r| {
            let s = &r.stats;
            RunStats {
                seed: s.seed,
                violations: s.violations,
                max_violation: s.max_violation,
                row_violations: s.row_violations.clone(),
                row_max_excess: s.row_max_excess.clone(),
                max_abs: s.max_abs.clone(),
                settling_time_s: s.settling_time_s,
                longest_blackout_up: s.longest_blackout[0],
                longest_blackout_down: s.longest_blackout[1].max(s.longest_blackout[2]),
                arrivals_up: s.arrivals[0] / sys.n_actuators().max(1) as u64,
                arrivals_down: s.arrivals[1] / sys.n_sensors().max(1) as u64,
                fallen: false,
                rejected: 0,
                // Every agent's actuator is a plain zero-order hold (no monitor yet).
                inadmissible: 0,
            }
        })
        .collect();
    let summary = Summary::new(&info, args.seed, &stats);
    let distance_rows: Vec<usize> = (0..model.p())
        .filter(|o| sys.output_offset[*o] != 0.0)
        .collect();
    let distance_range_m = (!distance_rows.is_empty()).then(|| {
        results
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |acc, r| {
                distance_rows.iter().fold(acc, |(lo, hi), o| {
                    (lo.min(r.stats.range[*o].0), hi.max(r.stats.range[*o].1))
                })
            })
    });
    let tilt_rows: Vec<usize> = (0..model.p())
        .filter(|o| model.output_names[*o].contains("tilt"))
        .collect();
    let max_abs_tilt_rad = results
        .iter()
        .flat_map(|r| tilt_rows.iter().map(|o| r.stats.max_abs[*o]))
        .fold(0.0, f64::max);
    MultiSummary {
        summary,
        agents: sys.n_actuators(),
        links: (0..sys.n_actuators())
            .map(|i| {
                [
                    links.theta[i].to_string(),
                    links.gamma.get(i).map_or("-".into(), |s| s.to_string()),
                    links.nu[i].to_string(),
                ]
            })
            .collect(),
        colour_classes: design.colouring.classes.clone(),
        convergence_guaranteed: design.viability.guaranteed(),
        viability: design.viability.clone(),
        distance_range_m,
        max_abs_tilt_rad,
        idle_steps: results.iter().map(|r| r.stats.idle_steps).sum(),
    }
}

/// Row k of H y <= h in words, with the distance's offset put back (`distance 1-2 >= 0.4`).
fn row_text(design: &MultiDesign, k: usize) -> String {
    let sys = &design.system;
    let model = &sys.model;
    let h = model.h.row(k);
    let nz: Vec<usize> = (0..h.len()).filter(|j| h[*j] != 0.0).collect();
    match nz.as_slice() {
        [j] => {
            let off = sys.output_offset[*j];
            let name = if off != 0.0 {
                model.output_names[*j].replace(" - 0.5", "")
            } else {
                model.output_names[*j].clone()
            };
            let bound = model.h_rhs[k] / h[*j] + off;
            let bound = (bound * 1e9).round() / 1e9;
            if h[*j] > 0.0 {
                format!("{name} <= {bound}")
            } else {
                format!("{name} >= {bound}")
            }
        }
        _ => format!("row {k} of H y <= h"),
    }
}

/// Draws the first run: per agent position, tilt and voltage, the distances with their band,
/// and the schedule.
fn plot_multi(
    path: &Path,
    design: &MultiDesign,
    summary: &Summary,
    run: &RunResult,
) -> anyhow::Result<()> {
    crate::sim_multi_out::plot(path, design, summary, run)
        .with_context(|| format!("--plot {}", path.display()))
}
