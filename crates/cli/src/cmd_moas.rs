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

/// Which set a row describes: Õ∞(i) for a blackout of i steps, or the tail set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetIndex {
    /// Õ∞(i), computed exactly; JSON: the number i.
    Blackout(usize),
    /// The tail set used past the exactly computed blackouts; JSON: the string "tail".
    Tail,
}

impl Serialize for SetIndex {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Blackout(i) => s.serialize_u64(*i as u64),
            Self::Tail => s.serialize_str("tail"),
        }
    }
}

/// One blackout length's set.
#[derive(Debug, Serialize)]
pub struct MoasRow {
    /// Blackout length i, or "tail" for the tail set.
    pub i: SetIndex,
    /// Determination index t_i: the largest prediction step among the set's facets.
    pub t_star: usize,
    /// Number of rows: the facets of the set (no row is implied by the others).
    pub rows: usize,
    /// Rows the screening kept before the redundancy removal (see the governor's moas module).
    pub screened: usize,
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
    let row = |i: SetIndex, set: &governor::MoasSet| {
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
            screened: set.screened,
            step_from_rest: step,
        }
    };
    let sets = (0..=args.max_blackout)
        .map(|i| row(SetIndex::Blackout(i), moas.set(i)))
        .collect();
    Ok(MoasReport {
        plant: args.plant.clone(),
        period_s: model.period,
        epsilon: args.epsilon,
        sigma_inf: moas.sigma_inf.iter().copied().collect(),
        k_end: moas.k_end,
        build_s,
        sets,
        tail: row(SetIndex::Tail, &moas.tail),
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
        "{:>6} {:>8} {:>6} {:>9}  step from rest (tracked units)",
        "i", "t_i", "rows", "screened"
    );
    let fmt_step = |s: &Option<(f64, f64)>| {
        s.map_or("-".to_string(), |(lo, hi)| format!("[{lo:.4}, {hi:.4}]"))
    };
    for r in rep.sets.iter().chain(std::iter::once(&rep.tail)) {
        let name = match r.i {
            SetIndex::Blackout(i) => i.to_string(),
            SetIndex::Tail => "tail".to_string(),
        };
        println!(
            "{:>6} {:>8} {:>6} {:>9}  {}",
            name,
            r.t_star,
            r.rows,
            r.screened,
            fmt_step(&r.step_from_rest)
        );
    }
    Ok(())
}
