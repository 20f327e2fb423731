//! `safeloop analyze tails`: the estimation error's tail under intermittent observations.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use estimation::intermittent::{Arrivals, Gain, ScalarEstimator, VectorSystem};
use estimation::{lyapunov, mean_square, tail};
use nalgebra::DMatrix;

use super::common::{emit, flag_error, parse_finite};
use super::report::{TailsReport, Thresholds};
use crate::error::{CmdError, check_output_dir};

/// Arguments of `safeloop analyze tails`.
#[derive(clap::Args, Debug)]
pub struct TailsArgs {
    /// Scalar system: the state coefficient A (with --a-kc); or use --plant.
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub a: Option<f64>,
    /// Scalar system: A - KC, the error's multiplier when a packet arrives (C = 1 unless --c).
    #[arg(long = "a-kc", value_parser = parse_finite, allow_hyphen_values = true)]
    pub a_kc: Option<f64>,
    /// Scalar system: output coefficient C.
    #[arg(long, value_parser = parse_finite, default_value_t = 1.0, allow_hyphen_values = true)]
    pub c: f64,
    /// A plant file (`*.toml`, see `safeloop sim --plant`): A and the tracked output C, with
    /// the steady-state Kalman predictor gain for Q = q I, R = r I; or use --a.
    #[arg(long, value_name = "FILE")]
    pub plant: Option<PathBuf>,
    /// Process noise variance (per state).
    #[arg(long, value_parser = parse_finite, default_value_t = 1.0)]
    pub q: f64,
    /// Measurement noise variance (per output).
    #[arg(long, value_parser = parse_finite, default_value_t = 0.0)]
    pub r: f64,
    /// I.i.d. arrival rate gamma (Bernoulli), or use --trace.
    #[arg(long, value_parser = parse_finite)]
    pub arrival: Option<f64>,
    /// A packet-arrival trace whose link column is the arrival sequence (repeated as needed).
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// The trace's link to use.
    #[arg(long, default_value = "downlink")]
    pub link: String,
    /// Simulated steps for the tail estimates.
    #[arg(long, default_value_t = 10_000_000, value_parser = clap::value_parser!(u64).range(1000..=1_000_000_000))]
    pub steps: u64,
    /// Blocks the run is cut into for the confidence intervals.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(2..=1000))]
    pub blocks: u64,
    /// Fraction of each block's largest |e| used by Hill and the log-log fit.
    #[arg(long, value_parser = parse_finite, default_value_t = 0.002)]
    pub tail_fraction: f64,
    /// Seed of the noise and arrivals.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write a PNG: error evolution vs a Gaussian, the CCDF, the stability regions.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Where the system comes from, resolved.
enum System {
    Scalar(ScalarEstimator),
    Vector {
        sys: VectorSystem,
        k: DMatrix<f64>,
        name: String,
    },
}

fn system(args: &TailsArgs) -> Result<System> {
    match (&args.plant, args.a, args.a_kc) {
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
            Err(CmdError::option("--plant", "give either --plant or --a with --a-kc").into())
        }
        (None, Some(a), Some(a_kc)) => {
            if args.c == 0.0 {
                return Err(CmdError::option("--c", "must not be 0").into());
            }
            let est = ScalarEstimator {
                a,
                c: args.c,
                k: (a - a_kc) / args.c,
                q: args.q,
                r: args.r,
            };
            est.validate().map_err(flag_error)?;
            Ok(System::Scalar(est))
        }
        (None, Some(_), None) => Err(CmdError::option("--a-kc", "required with --a").into()),
        (None, None, _) => Err(CmdError::option("--a", "give --a with --a-kc, or --plant").into()),
        (Some(path), None, None) => {
            let model = plant::file::read(path)?;
            if args.q <= 0.0 || args.r < 0.0 {
                return Err(CmdError::option("--q", "a plant needs q > 0 and r >= 0").into());
            }
            let (n, p) = (model.n(), model.c_out.nrows());
            let sys = VectorSystem {
                a: model.a.clone(),
                c: model.c_out.clone(),
                q: DMatrix::identity(n, n) * args.q,
                r: DMatrix::identity(p, p) * args.r,
            };
            let k = sys
                .predictor_gain()
                .map_err(|e| CmdError::input(path, e.to_string()))?;
            Ok(System::Vector {
                sys,
                k,
                name: path.display().to_string(),
            })
        }
    }
}

fn arrival_sequence(args: &TailsArgs) -> Result<Option<Vec<bool>>> {
    let Some(path) = &args.trace else {
        return Ok(None);
    };
    if args.arrival.is_some() {
        return Err(CmdError::option("--arrival", "give either --arrival or --trace").into());
    }
    let trace = netem::TraceFile::read(path)?;
    let link = trace.link_index(&args.link).ok_or_else(|| {
        CmdError::option(
            "--link",
            format!("{} has no link `{}`", path.display(), args.link),
        )
    })?;
    let col = trace.column(link);
    if col.is_empty() {
        return Err(CmdError::input(path, "the trace has no rows").into());
    }
    Ok(Some(col))
}

/// Runs `safeloop analyze tails`.
pub fn run(args: &TailsArgs) -> Result<()> {
    if let Some(p) = &args.plot {
        check_output_dir("--plot", p)?;
    }
    if !(args.tail_fraction > 0.0 && args.tail_fraction < 0.5) {
        return Err(CmdError::option("--tail-fraction", "must lie in (0, 0.5)").into());
    }
    let system = system(args)?;
    let seq = arrival_sequence(args)?;
    let arrivals = match (&seq, args.arrival) {
        (Some(s), _) => Arrivals::Sequence(s),
        (None, Some(g)) => Arrivals::Bernoulli(g),
        (None, None) => {
            return Err(CmdError::option("--arrival", "give --arrival or --trace").into());
        }
    };
    arrivals.validate().map_err(flag_error)?;
    let gamma = arrivals.rate();
    let source = match &args.trace {
        Some(p) => format!("trace:{}:{}", p.display(), args.link),
        None => "bernoulli".to_string(),
    };
    let steps = args.steps as usize;
    let blocks = args.blocks as usize;
    let (report, errors) = match &system {
        System::Scalar(est) => scalar(args, est, arrivals, gamma, source, steps)?,
        System::Vector { sys, k, name } => {
            vector(args, sys, k, name, arrivals, gamma, source, steps)?
        }
    };
    let mut report = report;
    if report.bounded_in_probability {
        report.estimates =
            Some(tail::estimate(&errors, blocks, args.tail_fraction).map_err(flag_error)?);
        report.hill = report.estimates.map(|e| e.hill);
        report.gaussian_1e4 = tail::gaussian_comparison(&errors, 1e-4).ok();
    }
    if let Some(png) = &args.plot {
        let scalar = match &system {
            System::Scalar(e) => Some((e.a, e.closed_loop())),
            System::Vector { .. } => None,
        };
        super::plot::tails(png, &report, &errors, scalar)
            .with_context(|| format!("drawing {}", png.display()))?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        emit(&serde_json::to_string_pretty(&report)?)
    } else {
        emit(&text(&report))
    }
}

#[allow(clippy::too_many_arguments)]
fn vector(
    args: &TailsArgs,
    sys: &VectorSystem,
    k: &DMatrix<f64>,
    name: &str,
    arrivals: Arrivals<'_>,
    gamma: f64,
    source: String,
    steps: usize,
) -> Result<(TailsReport, Vec<f64>)> {
    let f = &sys.a - k * &sys.c;
    let lyap = lyapunov::vector_exponent(
        &sys.a,
        &f,
        arrivals,
        20,
        (steps / 20).clamp(1000, 50_000),
        args.seed,
    )
    .map_err(flag_error)?;
    let radius = mean_square::vector_radius(&sys.a, &f, gamma);
    let bounded = lyap.hi < 0.0;
    let errors = if bounded {
        sys.simulate_norms(&Gain::Constant(k.clone()), arrivals, 1000, steps, args.seed)
            .map_err(flag_error)?
    } else {
        Vec::new()
    };
    Ok((
        TailsReport {
            system: name.to_string(),
            a: None,
            a_kc: None,
            arrival: gamma,
            arrivals: source,
            lyapunov_exponent: lyap.estimate,
            lyapunov_interval: Some(lyap),
            lyapunov_bound: lyapunov::norm_bound(&sys.a, &f, gamma),
            bounded_in_probability: bounded,
            ms_factor: radius,
            ms_stable: radius < 1.0,
            thresholds: None,
            tail_exponent: None,
            estimates: None,
            hill: None,
            gaussian_1e4: None,
            steps: args.steps,
            seed: args.seed,
        },
        errors,
    ))
}

fn scalar(
    args: &TailsArgs,
    est: &ScalarEstimator,
    arrivals: Arrivals<'_>,
    gamma: f64,
    source: String,
    steps: usize,
) -> Result<(TailsReport, Vec<f64>)> {
    let (a, f) = (est.a, est.closed_loop());
    let iid = matches!(arrivals, Arrivals::Bernoulli(_));
    let (lyap, interval) = if iid {
        (lyapunov::scalar_exponent(a, f, gamma), None)
    } else {
        let i = lyapunov::vector_exponent(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, f),
            arrivals,
            20,
            (steps / 20).clamp(1000, 500_000),
            args.seed,
        )
        .map_err(flag_error)?;
        (i.estimate, Some(i))
    };
    let bounded = match interval {
        Some(i) => i.hi < 0.0,
        None => lyap < 0.0,
    };
    let factor = mean_square::scalar_factor(a, f, gamma);
    let gamma_c = (a.abs() > 1.0).then(|| 1.0 - 1.0 / (a * a));
    let errors = if bounded {
        est.simulate(arrivals, 1000, steps, args.seed)
    } else {
        Vec::new()
    };
    Ok((
        TailsReport {
            system: "scalar".into(),
            a: Some(a),
            a_kc: Some(f),
            arrival: gamma,
            arrivals: source,
            lyapunov_exponent: lyap,
            lyapunov_interval: interval,
            lyapunov_bound: lyapunov::scalar_exponent(a, f, gamma),
            bounded_in_probability: bounded,
            ms_factor: factor,
            ms_stable: factor < 1.0,
            thresholds: Some(Thresholds {
                lyapunov: lyapunov::scalar_threshold(a, f),
                mean_square: mean_square::scalar_threshold(a, f),
                gamma_c,
            }),
            tail_exponent: if iid {
                tail::kesten_exponent(a, f, gamma).ok()
            } else {
                None
            },
            estimates: None,
            hill: None,
            gaussian_1e4: None,
            steps: args.steps,
            seed: args.seed,
        },
        errors,
    ))
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.4}"))
}

fn text(r: &TailsReport) -> String {
    let mut s = format!(
        "system {} ({}), arrival rate {:.4}\n",
        r.system, r.arrivals, r.arrival
    );
    s += &format!(
        "Lyapunov exponent {:.5}{} (bound (2.9) {:.5}): {}\n",
        r.lyapunov_exponent,
        r.lyapunov_interval
            .map_or(String::new(), |i| format!(" [{:.5}, {:.5}]", i.lo, i.hi)),
        r.lyapunov_bound,
        if r.bounded_in_probability {
            "bounded in probability"
        } else {
            "no stationary error"
        }
    );
    s += &format!(
        "mean-square factor {:.5}: {}\n",
        r.ms_factor,
        if r.ms_stable {
            "mean-square stable"
        } else {
            "not mean-square stable"
        }
    );
    if let Some(t) = &r.thresholds {
        s += &format!(
            "thresholds in gamma: Lyapunov {}, mean-square {}, gamma_c (optimal) {}\n",
            opt(t.lyapunov),
            opt(t.mean_square),
            opt(t.gamma_c)
        );
    }
    s += &format!("tail exponent (2.15): {}\n", opt(r.tail_exponent));
    if let Some(e) = &r.estimates {
        s += &format!(
            "Hill {:.4} [{:.4}, {:.4}], log-log fit {:.4} [{:.4}, {:.4}] ({} blocks x {} order statistics)\n",
            e.hill.estimate,
            e.hill.lo,
            e.hill.hi,
            e.loglog.estimate,
            e.loglog.lo,
            e.loglog.hi,
            e.blocks,
            e.k_per_block
        );
    }
    if let Some(g) = &r.gaussian_1e4 {
        s += &format!(
            "P(|e| > q) = 1e-4: q = {:.3}, Gaussian of the same variance {:.3} (ratio {:.2})\n",
            g.empirical, g.gaussian, g.ratio
        );
    }
    s.trim_end().to_string()
}
