//! Reference Reset (`rg-rr`) against the event-based RG (`rg-event`) as the two links of
//! a synthetic `bad` channel fail more and more apart (thesis 3.8: RR gains only while
//! the downlink is lost and the uplink still delivers).
//!
//! For each link correlation rho and each seed, the `bad` preset trace is generated
//! (`safeloop trace synth --preset bad --seed S --rho RHO`), and the 1 m step at 5 ms is run
//! with both controllers on it. Prints a Markdown table (medians over the seeds) and a CSV
//! of every run, and draws the settling times and their ratio against rho.
//!
//! ```sh
//! cargo run -p safeloop --example rr_vs_event_rho -- --seeds 20 --out docs/img/rr-vs-event-rho.png
//! ```
//!
//! Options: `--plant P` (default `segway`), `--seeds N` (seeds 1..=N, default 20),
//! `--rhos a,b,..` (default 0,0.25,0.5,0.75,1), `--reference R` (default `step:1@5`, the
//! step when the bad stretch of the preset starts), `--duration D` (seconds, default 25),
//! `--csv PATH`, `--out PNG`.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use netem::ChannelSpec;
use netem::stats::TraceStats;
use netem::synth::{Preset, synth_preset_rho};
use rayon::prelude::*;
use safeloop::sim::{ControllerKind, DesignCache, Reference, SimConfig};

struct Args {
    plant: String,
    seeds: u64,
    rhos: Vec<f64>,
    reference: String,
    duration: f64,
    csv: Option<PathBuf>,
    out: Option<PathBuf>,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        plant: "segway".into(),
        seeds: 20,
        rhos: vec![0.0, 0.25, 0.5, 0.75, 1.0],
        reference: "step:1@5".into(),
        duration: 25.0,
        csv: None,
        out: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| anyhow!("{flag} needs a value"));
        match flag.as_str() {
            "--plant" => a.plant = value()?,
            "--seeds" => a.seeds = value()?.parse().context("--seeds")?,
            "--rhos" => {
                a.rhos = value()?
                    .split(',')
                    .map(|s| s.trim().parse::<f64>().context("--rhos"))
                    .collect::<Result<_>>()?;
            }
            "--reference" => a.reference = value()?,
            "--duration" => a.duration = value()?.parse().context("--duration")?,
            "--csv" => a.csv = Some(value()?.into()),
            "--out" => a.out = Some(value()?.into()),
            other => bail!("unknown option {other}"),
        }
    }
    Ok(a)
}

/// One seed at one rho.
struct Run {
    rho: f64,
    seed: u64,
    fraction: f64,
    settle: [Option<f64>; 2],
    violations: [u64; 2],
    excess: [f64; 2],
}

const KINDS: [ControllerKind; 2] = [ControllerKind::RgRr, ControllerKind::RgEvent];

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let dir = tempfile::tempdir().context("temporary directory")?;
    let reference: Reference = args.reference.parse().map_err(|e| anyhow!("{e:?}"))?;
    // One design per controller, shared by every run (the trace changes, the loop does not).
    let cache = DesignCache::new();
    let cells: Vec<(f64, u64)> = args
        .rhos
        .iter()
        .flat_map(|&rho| (1..=args.seeds).map(move |seed| (rho, seed)))
        .collect();
    let runs: Vec<Run> = cells
        .into_par_iter()
        .map(|(rho, seed)| -> Result<Run> {
            let trace = synth_preset_rho(Preset::Bad, seed, None, None, rho)?;
            let path = dir.path().join(format!("bad-{rho}-{seed}.trace"));
            trace.write(&path)?;
            let fraction = TraceStats::of(&trace)
                .joint
                .map_or(0.0, |j| j.fraction_downlink_lost_uplink_ok);
            let spec: ChannelSpec = format!("trace:{}", path.display())
                .parse()
                .map_err(|e| anyhow!("{e}"))?;
            let mut run = Run {
                rho,
                seed,
                fraction,
                settle: [None; 2],
                violations: [0; 2],
                excess: [0.0; 2],
            };
            for (i, kind) in KINDS.into_iter().enumerate() {
                let mut cfg = SimConfig::new(&args.plant, kind, reference.clone(), spec.clone());
                cfg.period = Some(0.005);
                cfg.duration = args.duration;
                let (_, stats, _) = cfg.run_one_with(1, false, &cache, None)?;
                run.settle[i] = stats.settling_time_s;
                run.violations[i] = stats.violations;
                run.excess[i] = stats.max_violation;
            }
            eprintln!(
                "rho {rho} seed {seed}: fraction {:.3}, rr {:?} s, event {:?} s",
                run.fraction, run.settle[0], run.settle[1]
            );
            Ok(run)
        })
        .collect::<Result<_>>()?;
    print!("{}", table(&args, &runs));
    if let Some(csv) = &args.csv {
        let mut text = String::from(
            "rho,seed,fraction_downlink_lost_uplink_ok,settling_rr_s,settling_event_s,violations_rr,violations_event,max_excess_rr,max_excess_event\n",
        );
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v}"));
        for r in &runs {
            let _ = writeln!(
                text,
                "{},{},{},{},{},{},{},{},{}",
                r.rho,
                r.seed,
                r.fraction,
                opt(r.settle[0]),
                opt(r.settle[1]),
                r.violations[0],
                r.violations[1],
                r.excess[0],
                r.excess[1]
            );
        }
        std::fs::write(csv, text).with_context(|| format!("{}", csv.display()))?;
    }
    if let Some(png) = &args.out {
        plot(&args, &runs, png).with_context(|| format!("drawing {}", png.display()))?;
        eprintln!("wrote {}", png.display());
    }
    Ok(())
}

/// Per rho: the medians over seeds, the ratio rr / event of each seed that settled with
/// both, and the runs with violations.
fn rows(args: &Args, runs: &[Run]) -> Vec<[Option<f64>; 6]> {
    args.rhos
        .iter()
        .map(|&rho| {
            let at: Vec<&Run> = runs.iter().filter(|r| r.rho == rho).collect();
            let ratio: Vec<f64> = at
                .iter()
                .filter_map(|r| Some(r.settle[0]? / r.settle[1]?))
                .collect();
            [
                Some(rho),
                median(at.iter().map(|r| r.fraction).collect()),
                median(at.iter().filter_map(|r| r.settle[0]).collect()),
                median(at.iter().filter_map(|r| r.settle[1]).collect()),
                median(ratio),
                Some(at.iter().filter(|r| r.settle[0] < r.settle[1]).count() as f64),
            ]
        })
        .collect()
}

fn table(args: &Args, runs: &[Run]) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "| rho | lost downlink steps with a working uplink | rg-rr settling [s] | rg-event settling [s] | ratio rr/event | seeds rr faster | runs violated rr / event | max excess rr / event |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|---|");
    let f = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |v| format!("{v:.d$}"));
    for (row, &rho) in rows(args, runs).iter().zip(&args.rhos) {
        let at: Vec<&Run> = runs.iter().filter(|r| r.rho == rho).collect();
        let violated = |i: usize| at.iter().filter(|r| r.violations[i] > 0).count();
        let excess = |i: usize| at.iter().map(|r| r.excess[i]).fold(0.0, f64::max);
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} of {} | {} / {} | {:.4} / {:.4} |",
            f(row[0], 2),
            f(row[1], 3),
            f(row[2], 2),
            f(row[3], 2),
            f(row[4], 3),
            f(row[5], 0),
            at.len(),
            violated(0),
            violated(1),
            excess(0),
            excess(1)
        );
    }
    o
}

fn plot(args: &Args, runs: &[Run], png: &std::path::Path) -> Result<()> {
    use plotters::prelude::*;
    safeloop::plot::ensure_font();
    let err = |e: &dyn std::fmt::Display| anyhow!("{e}");
    let root = BitMapBackend::new(png, (1100, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (left, right) = root.split_horizontally(550);
    let rows = rows(args, runs);
    let t_max = runs
        .iter()
        .flat_map(|r| r.settle.iter().flatten().copied())
        .fold(1.0f64, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&left)
        .caption(
            format!("{}: 1 m step at 5 ms, preset bad", args.plant),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(-0.05f64..1.05, 0.0..t_max)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("link correlation rho")
        .y_desc("settling time [s]")
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (name, color)) in [("rg-rr", BLUE), ("rg-event", RED)].into_iter().enumerate() {
        let shift = if i == 0 { -0.01 } else { 0.01 };
        chart
            .draw_series(runs.iter().filter_map(|r| {
                r.settle[i].map(|t| Circle::new((r.rho + shift, t), 2, color.mix(0.35).filled()))
            }))
            .map_err(|e| err(&e))?;
        let line: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|row| Some((row[0]?, row[2 + i]?)))
            .collect();
        chart
            .draw_series(LineSeries::new(line, color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(format!("{name} (median; dots: seeds)"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;

    let mut chart = ChartBuilder::on(&right)
        .caption("settling ratio rg-rr / rg-event", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(-0.05f64..1.05, 0.4f64..1.2)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("link correlation rho")
        .y_desc("ratio (< 1: RR faster)")
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(runs.iter().filter_map(|r| {
            let ratio = (r.settle[0]? / r.settle[1]?).clamp(0.4, 1.2);
            Some(Circle::new((r.rho, ratio), 2, BLACK.mix(0.35).filled()))
        }))
        .map_err(|e| err(&e))?;
    let line: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|row| Some((row[0]?, row[4]?)))
        .collect();
    chart
        .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))
        .map_err(|e| err(&e))?
        .label("median over seeds")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(
            vec![(-0.05, 0.7), (1.05, 0.7)],
            ShapeStyle::from(&GREEN).stroke_width(1),
        ))
        .map_err(|e| err(&e))?
        .label("thesis 3.8: 30 % faster (0.7)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN.stroke_width(1)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
