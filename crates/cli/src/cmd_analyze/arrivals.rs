//! `safeloop analyze arrivals`: arrival probabilities, closed form (two sensors) or numerical
//! integration (more), against Monte Carlo.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context as _, Result};
use estimation::arrivals::{self, z_score};
use estimation::channel::{Channel, Receiver, outcome_label};
use serde::Serialize;

use super::common::{emit, flag_error, parse_finite};
use crate::error::{CmdError, check_output_dir};

/// Nodes per axis of the numerical integration for more than two sensors.
const NODES: usize = 300;

/// Arguments of `safeloop analyze arrivals`.
#[derive(clap::Args, Debug)]
pub struct ArrivalsArgs {
    /// Receiver: simple (6.12) or sic (6.14).
    #[arg(long, value_parser = parse_receiver)]
    pub receiver: Receiver,
    /// Reception threshold alpha on the SINR.
    #[arg(long, value_parser = parse_finite)]
    pub alpha: f64,
    /// Background noise power sigma^2.
    #[arg(long, value_parser = parse_finite)]
    pub noise: f64,
    /// Slow-fading channel gains s_i, comma-separated (one per sensor).
    #[arg(long, value_parser = parse_finite, value_delimiter = ',', default_value = "1,1")]
    pub gains: Vec<f64>,
    /// Transmit powers P_i, comma-separated (one per sensor).
    #[arg(long, value_parser = parse_finite, value_delimiter = ',', default_value = "1,1")]
    pub powers: Vec<f64>,
    /// Monte Carlo draws.
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u64).range(1..=1_000_000_000))]
    pub draws: u64,
    /// Seed of the Monte Carlo draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write a PNG of the probabilities as sensor 2's power sweeps 0..2 P_2 (two sensors).
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn parse_receiver(s: &str) -> Result<Receiver, String> {
    s.parse::<Receiver>().map_err(|e| e.to_string())
}

/// One outcome's probability three ways.
#[derive(Debug, Serialize)]
pub struct OutcomeRow {
    /// The closed form (two sensors) or the numerical integration (more).
    pub closed_form: f64,
    /// The Monte Carlo frequency.
    pub monte_carlo: f64,
    /// (monte_carlo - closed_form) / sqrt(p (1 - p) / draws).
    pub z: f64,
}

/// The report of `safeloop analyze arrivals`.
#[derive(Debug, Serialize)]
pub struct ArrivalsReport {
    /// The receiver.
    pub receiver: Receiver,
    /// alpha.
    pub alpha: f64,
    /// sigma^2.
    pub noise: f64,
    /// s_i.
    pub gains: Vec<f64>,
    /// P_i.
    pub powers: Vec<f64>,
    /// Monte Carlo draws.
    pub draws: u64,
    /// `closed_form` (two sensors) or `integration` (midpoint rule, 300 nodes per axis).
    pub method: String,
    /// Outcome label (gamma_1 gamma_2 ...) to its probabilities.
    pub probabilities: BTreeMap<String, OutcomeRow>,
    /// Sum of the closed-form probabilities.
    pub sum_closed_form: f64,
    /// Largest |z| over the outcomes.
    pub max_abs_z: f64,
}

/// Runs `safeloop analyze arrivals`.
pub fn run(args: &ArrivalsArgs) -> Result<()> {
    if let Some(p) = &args.plot {
        check_output_dir("--plot", p)?;
    }
    let channel = Channel {
        alpha: args.alpha,
        noise: args.noise,
        gains: args.gains.clone(),
        receiver: args.receiver,
    };
    channel.validate().map_err(flag_error)?;
    channel.validate_powers(&args.powers).map_err(flag_error)?;
    let n = channel.sensors();
    let (method, exact) = if n == 2 {
        (
            "closed_form",
            arrivals::closed_form(&channel, &args.powers)
                .map_err(flag_error)?
                .to_vec(),
        )
    } else {
        (
            "integration",
            arrivals::integrate(&channel, &args.powers, NODES).map_err(flag_error)?,
        )
    };
    let counts =
        arrivals::monte_carlo(&channel, &args.powers, args.draws, args.seed).map_err(flag_error)?;
    let mut probabilities = BTreeMap::new();
    let mut max_abs_z: f64 = 0.0;
    for mask in 0..(1u32 << n) {
        let z = z_score(exact[mask as usize], counts[mask as usize], args.draws);
        max_abs_z = max_abs_z.max(z.abs());
        probabilities.insert(
            outcome_label(mask, n),
            OutcomeRow {
                closed_form: exact[mask as usize],
                monte_carlo: counts[mask as usize] as f64 / args.draws as f64,
                z,
            },
        );
    }
    let report = ArrivalsReport {
        receiver: args.receiver,
        alpha: args.alpha,
        noise: args.noise,
        gains: args.gains.clone(),
        powers: args.powers.clone(),
        draws: args.draws,
        method: method.into(),
        probabilities,
        sum_closed_form: exact.iter().sum(),
        max_abs_z,
    };
    if let Some(png) = &args.plot {
        if n != 2 {
            return Err(CmdError::option("--plot", "the sweep is drawn for two sensors").into());
        }
        super::plot::arrivals(png, &channel, &args.powers)
            .with_context(|| format!("drawing {}", png.display()))?;
        eprintln!("wrote {}", png.display());
    }
    if args.json {
        return emit(&serde_json::to_string_pretty(&report)?);
    }
    let mut s = format!(
        "{} receiver, alpha {}, noise {}, gains {:?}, powers {:?}, {} draws ({})\noutcome  {:>12} {:>12} {:>8}\n",
        report.receiver,
        report.alpha,
        report.noise,
        report.gains,
        report.powers,
        report.draws,
        report.method,
        "exact",
        "monte carlo",
        "z"
    );
    // Outcomes from all received to none, as the thesis lists them.
    for (label, row) in report.probabilities.iter().rev() {
        s += &format!(
            "{label:<8} {:>12.6} {:>12.6} {:>+8.2}\n",
            row.closed_form, row.monte_carlo, row.z
        );
    }
    s += &format!("sum {:.12}", report.sum_closed_form);
    emit(&s)
}
