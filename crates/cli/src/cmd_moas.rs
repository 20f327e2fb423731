//! `safeloop moas`: the Maximal Output Admissible Sets with packet loss of a plant, per blackout.

use std::time::Instant;

use governor::{Moas, MoasOptions};
use plant::builtin::{self, Loop};
use serde::Serialize;

/// Arguments of `safeloop moas`.
#[derive(clap::Args, Debug)]
pub struct MoasArgs {
    /// Builtin plant (the pre-stabilized variant is used).
    #[arg(long, default_value = "segway")]
    pub plant: String,
    /// Longest blackout L to report: sets Õ∞(0..=L).
    #[arg(long, default_value_t = 10)]
    pub max_blackout: usize,
    /// Sampling period, e.g. 5ms (default: the plant's own).
    #[arg(long, value_parser = crate::sim::parse_seconds)]
    pub period: Option<f64>,
    /// Steady-state margin ε of O_ε (eq. 3.13).
    #[arg(long, default_value_t = 0.01)]
    pub epsilon: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One blackout length's set.
#[derive(Debug, Serialize)]
pub struct MoasRow {
    /// Blackout length i.
    pub i: usize,
    /// Determination index t_i (an upper bound: the largest prediction step keeping a row).
    pub t_star: usize,
    /// Number of rows kept (screened; see the governor's moas module).
    pub rows: usize,
    /// Interval of reference steps from rest admissible at once, in tracked-output units;
    /// `None` for vector inputs.
    pub step_from_rest: Option<(f64, f64)>,
}

/// The whole report.
#[derive(Debug, Serialize)]
pub struct MoasReport {
    /// Plant name.
    pub plant: String,
    /// Sampling period in seconds.
    pub period_s: f64,
    /// ε used.
    pub epsilon: f64,
    /// Support of F∞ along each constraint row.
    pub sigma_inf: Vec<f64>,
    /// Prediction steps k >= k_end are implied for every blackout.
    pub k_end: usize,
    /// Wall time to build all sets, in seconds.
    pub build_s: f64,
    /// One entry per blackout length.
    pub sets: Vec<MoasRow>,
    /// The tail set used past the exactly computed blackouts.
    pub tail: MoasRow,
}

/// Builds the report (the `moas` command without printing).
pub fn report(args: &MoasArgs) -> anyhow::Result<MoasReport> {
    let model = builtin::model(&args.plant, Loop::PreStabilized, args.period)?;
    let start = Instant::now();
    let moas = Moas::build(
        &model,
        &MoasOptions {
            epsilon: args.epsilon,
            exact_blackouts: args.max_blackout,
            ..MoasOptions::default()
        },
    )?;
    let build_s = start.elapsed().as_secs_f64();
    let gain = model
        .tracking_gain()
        .filter(|g| g.nrows() == 1 && g.ncols() == 1)
        .map(|g| g[(0, 0)]);
    let row = |i: usize, set: &governor::MoasSet| {
        // From rest (x = 0): the admissible constant inputs v satisfy g_u v <= b.
        let step = (model.m() == 1).then(|| {
            let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
            for r in 0..set.rows() {
                let g = set.g_u[(r, 0)];
                if g > 1e-14 {
                    hi = hi.min(set.poly.b[r] / g);
                } else if g < -1e-14 {
                    lo = lo.max(set.poly.b[r] / g);
                }
            }
            match gain {
                Some(k) if k >= 0.0 => (lo * k, hi * k),
                Some(k) => (hi * k, lo * k),
                None => (lo, hi),
            }
        });
        MoasRow {
            i,
            t_star: set.t_star,
            rows: set.rows(),
            step_from_rest: step,
        }
    };
    let sets = (0..=args.max_blackout)
        .map(|i| row(i, moas.set(i)))
        .collect();
    Ok(MoasReport {
        plant: args.plant.clone(),
        period_s: model.period,
        epsilon: args.epsilon,
        sigma_inf: moas.sigma_inf.iter().copied().collect(),
        k_end: moas.k_end,
        build_s,
        sets,
        tail: row(usize::MAX, &moas.tail),
    })
}

/// Runs `safeloop moas`.
pub fn run(args: MoasArgs) -> anyhow::Result<()> {
    let rep = report(&args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
        return Ok(());
    }
    println!(
        "plant {} (T = {} s), epsilon {}, sigma(F_inf) = {:?}, rows k >= {} implied, built in {:.3} s",
        rep.plant, rep.period_s, rep.epsilon, rep.sigma_inf, rep.k_end, rep.build_s
    );
    println!(
        "{:>6} {:>8} {:>6}  step from rest (tracked units)",
        "i", "t_i <=", "rows"
    );
    let fmt_step = |s: &Option<(f64, f64)>| {
        s.map_or("-".to_string(), |(lo, hi)| format!("[{lo:.4}, {hi:.4}]"))
    };
    for r in &rep.sets {
        println!(
            "{:>6} {:>8} {:>6}  {}",
            r.i,
            r.t_star,
            r.rows,
            fmt_step(&r.step_from_rest)
        );
    }
    println!(
        "{:>6} {:>8} {:>6}  {}",
        "tail",
        rep.tail.t_star,
        rep.tail.rows,
        fmt_step(&rep.tail.step_from_rest)
    );
    Ok(())
}
