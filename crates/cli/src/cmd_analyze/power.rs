//! `safeloop analyze power`: sensor power policies on the systems of thesis 6.6.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use estimation::channel::{Channel, Receiver};
use estimation::policy::bounds::{ExistenceBounds, existence_bounds};
use estimation::policy::dp::{self, Transitions};
use estimation::policy::grid::CovarianceGrid;
use estimation::policy::simulate::{Policy, simulate};
use estimation::policy::systems::Example;
use estimation::policy::{Hardware, PowerProblem, policy_name};

use super::common::{emit, flag_error, parse_finite};
use super::report::{Curve, CurvePoint, Horizon, PowerReport};
use crate::error::{CmdError, check_output_dir};

/// Arguments of `safeloop analyze power`.
#[derive(clap::Args, Debug)]
pub struct PowerArgs {
    /// System of thesis 6.6: two-segways or two-drones.
    #[arg(long, default_value = "two-segways", value_parser = parse_example)]
    pub system: Example,
    /// Receiver: sic or simple.
    #[arg(long, default_value = "sic", value_parser = parse_receiver)]
    pub receiver: Receiver,
    /// Power levels M per sensor, evenly spaced from 0 to P_max.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(2..=16))]
    pub levels: u64,
    /// The "Simple tx" hardware instead: powers {0, P_max}, one sensor per slot.
    #[arg(long)]
    pub simple_tx: bool,
    /// SIC (M = --levels) vs Simple rc (M = --levels, simple receiver) vs Simple tx, side by side.
    #[arg(long)]
    pub compare: bool,
    /// Planning horizon: one-step, infinite, or a number of stages K.
    #[arg(long, default_value = "one-step")]
    pub horizon: Horizon,
    /// Power weights mu of the cost (6.33), comma-separated: one point of each curve per value.
    #[arg(long, value_parser = parse_finite, value_delimiter = ',', default_value = "0,0.02,0.05,0.1,0.2,0.5,1,2,5")]
    pub mu: Vec<f64>,
    /// Reception threshold alpha.
    #[arg(long, value_parser = parse_finite, default_value_t = 0.75)]
    pub alpha: f64,
    /// Background noise power sigma^2.
    #[arg(long, value_parser = parse_finite, default_value_t = 0.1)]
    pub noise: f64,
    /// Process noise Q = q I per step (thesis: 0.1).
    #[arg(long, value_parser = parse_finite, default_value_t = 0.1)]
    pub q: f64,
    /// Measurement noise variance R of each position sensor (the thesis does not give it).
    #[arg(long, value_parser = parse_finite, default_value_t = 0.1)]
    pub r: f64,
    /// Discount factor beta.
    #[arg(long, value_parser = parse_finite, default_value_t = 0.9)]
    pub beta: f64,
    /// Covariance grid points (k-means centroids) for the infinite and finite horizons.
    #[arg(long, default_value_t = 150, value_parser = clap::value_parser!(u64).range(1..=5000))]
    pub clusters: u64,
    /// Simulated steps per point of a curve.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
    pub steps: u64,
    /// Seed of the grid and the simulations.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write a PNG: mean trace of the error covariance vs mean transmit power per policy.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

fn parse_example(s: &str) -> Result<Example, String> {
    s.parse::<Example>().map_err(|e| e.to_string())
}

fn parse_receiver(s: &str) -> Result<Receiver, String> {
    s.parse::<Receiver>().map_err(|e| e.to_string())
}

fn problem(args: &PowerArgs, receiver: Receiver, hardware: Hardware) -> Result<PowerProblem> {
    let system = args
        .system
        .system_with(args.q, args.r)
        .map_err(flag_error)?;
    let channel = Channel {
        alpha: args.alpha,
        noise: args.noise,
        gains: vec![1.0; system.sensors()],
        receiver,
    };
    let p_max = vec![1.0; system.sensors()];
    let mu0 = args.mu.first().copied().unwrap_or(0.0);
    PowerProblem::new(system, channel, p_max, hardware, mu0, args.beta).map_err(flag_error)
}

fn curve(args: &PowerArgs, receiver: Receiver, hardware: Hardware) -> Result<Curve> {
    let base = problem(args, receiver, hardware)?;
    let grid = match args.horizon {
        Horizon::OneStep => None,
        _ => Some(
            CovarianceGrid::learn(&base, args.clusters as usize, 40, 250, args.seed)
                .map_err(flag_error)?,
        ),
    };
    let steps = args.steps as usize;
    let mut points = Vec::with_capacity(args.mu.len());
    for (i, &mu) in args.mu.iter().enumerate() {
        if mu < 0.0 {
            return Err(CmdError::option("--mu", format!("{mu} is negative")).into());
        }
        let p = base.with_mu(mu);
        let seed = args.seed.wrapping_add(1 + i as u64);
        let (perf, vi) = match (&grid, args.horizon) {
            (None, _) | (_, Horizon::OneStep) => {
                (simulate(&p, Policy::OneStep, 500, steps, seed), None)
            }
            (Some(grid), horizon) => {
                let tr = Transitions::new(&p, grid).map_err(flag_error)?;
                let sol = match horizon {
                    Horizon::Finite(k) => dp::finite_horizon(&p, &tr, k),
                    _ => dp::value_iteration(&p, &tr, 1e-6, 1_000_000),
                }
                .map_err(flag_error)?;
                let policy = Policy::Lookup {
                    grid,
                    actions: &sol.policy,
                };
                let vi =
                    matches!(horizon, Horizon::Infinite).then_some((sol.iterations, sol.residual));
                (simulate(&p, policy, 500, steps, seed), vi)
            }
        };
        let perf = perf.map_err(flag_error)?;
        points.push(CurvePoint {
            mu,
            mean_power: perf.mean_power,
            mean_trace: perf.mean_trace,
            simultaneous: perf.simultaneous,
            average_cost: perf.mean_trace + mu * perf.mean_power,
            vi_iterations: vi.map(|v| v.0),
            vi_residual: vi.map(|v| v.1),
        });
    }
    Ok(Curve {
        name: policy_name(receiver, hardware),
        receiver,
        hardware,
        trace_at_power_1: at_power(&points, 1.0),
        points,
    })
}

/// The mean trace linearly interpolated at mean power `x`, between the two nearest points
/// around it (`None` when no point lies on either side).
fn at_power(points: &[CurvePoint], x: f64) -> Option<f64> {
    let below = points
        .iter()
        .filter(|p| p.mean_power <= x)
        .max_by(|a, b| a.mean_power.total_cmp(&b.mean_power))?;
    let above = points
        .iter()
        .filter(|p| p.mean_power >= x)
        .min_by(|a, b| a.mean_power.total_cmp(&b.mean_power))?;
    let span = above.mean_power - below.mean_power;
    if span <= 1e-12 {
        return Some(0.5 * (above.mean_trace + below.mean_trace));
    }
    let t = (x - below.mean_power) / span;
    Some(below.mean_trace + t * (above.mean_trace - below.mean_trace))
}

/// Runs `safeloop analyze power`.
pub fn run(args: &PowerArgs) -> Result<()> {
    if let Some(p) = &args.plot {
        check_output_dir("--plot", p)?;
    }
    if args.mu.is_empty() {
        return Err(CmdError::option("--mu", "give at least one value").into());
    }
    let levels = Hardware::Levels(args.levels as usize);
    let runs: Vec<(Receiver, Hardware)> = if args.compare {
        vec![
            (Receiver::Sic, levels),
            (Receiver::Simple, levels),
            (Receiver::Simple, Hardware::SingleTransmitter),
        ]
    } else if args.simple_tx {
        vec![(args.receiver, Hardware::SingleTransmitter)]
    } else {
        vec![(args.receiver, levels)]
    };
    let all: Vec<usize> = (0..2).collect();
    let bounds_simple =
        existence_bounds(&problem(args, Receiver::Simple, levels)?, &all).map_err(flag_error)?;
    let bounds_sic =
        existence_bounds(&problem(args, Receiver::Sic, levels)?, &all).map_err(flag_error)?;
    let policies = runs
        .iter()
        .map(|&(r, h)| curve(args, r, h))
        .collect::<Result<Vec<_>>>()?;
    let ratio = if args.compare {
        match (policies[0].trace_at_power_1, policies[1].trace_at_power_1) {
            (Some(s), Some(r)) if r > 0.0 => Some(s / r),
            _ => None,
        }
    } else {
        None
    };
    let report = PowerReport {
        system: format!("{:?}", args.system),
        alpha: args.alpha,
        noise: args.noise,
        q: args.q,
        r: args.r,
        beta: args.beta,
        horizon: args.horizon,
        bounds_simple,
        bounds_sic,
        policies,
        sic_over_simple_rc_at_power_1: ratio,
    };
    if let Some(png) = &args.plot {
        super::plot::power(png, &report).with_context(|| format!("drawing {}", png.display()))?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        return emit(&serde_json::to_string_pretty(&report)?);
    }
    emit(&text(&report))
}

fn text(r: &PowerReport) -> String {
    let b = |x: &ExistenceBounds| {
        format!(
            "p_mp {:.4} (condition 1 {}; one unstable eigenvalue: |l| < {:.3}), p_wc {:.4} (condition 2 {}; |l| < {:.3})",
            x.p_mp,
            x.condition_mp,
            x.eigenvalue_bound_mp,
            x.p_wc,
            x.condition_wc,
            x.eigenvalue_bound_wc
        )
    };
    let mut s = format!(
        "{} alpha {} noise {} Q {} I R {} beta {}, horizon {:?}\nLemma 6.1, simple: {}\nLemma 6.1, SIC:    {}\n",
        r.system,
        r.alpha,
        r.noise,
        r.q,
        r.r,
        r.beta,
        r.horizon,
        b(&r.bounds_simple),
        b(&r.bounds_sic)
    );
    for c in &r.policies {
        s += &format!(
            "{}\n  {:>8} {:>10} {:>10} {:>8}\n",
            c.name, "mu", "power", "trace", "simult."
        );
        for p in &c.points {
            s += &format!(
                "  {:>8.3} {:>10.4} {:>10.4} {:>8.3}\n",
                p.mu, p.mean_power, p.mean_trace, p.simultaneous
            );
        }
        if let Some(t) = c.trace_at_power_1 {
            s += &format!("  trace at mean power 1: {t:.4}\n");
        }
    }
    if let Some(x) = r.sic_over_simple_rc_at_power_1 {
        s += &format!("SIC / Simple rc at mean power 1: {x:.3}\n");
    }
    s.trim_end().to_string()
}
