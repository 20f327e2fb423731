//! `safeloop trace ...`: blackout statistics of trace files and synthetic traces.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use clap::{Subcommand, ValueEnum};
use netem::TraceFile;
use netem::stats::{BlackoutStats, JointStats, LinkStats, TraceStats, iid_ccdf};
use netem::synth::{self, Preset};

/// `safeloop trace` subcommands.
#[derive(Clone, Debug, Subcommand)]
pub enum TraceCmd {
    /// Record a link's arrival process with a peer running `trace echo` (thesis A.3).
    Record(crate::cmd_record::RecordArgs),
    /// Answer a `trace record` on the other host.
    Echo(crate::cmd_record::EchoArgs),
    /// Blackout statistics of a trace file, per link (loss rate, blackouts longer than 2,
    /// 10 and 100 packets, longest, histogram) and both links together (the fraction of
    /// lost downlink steps with a working uplink, runs with both or one link down).
    Stats {
        /// The trace file (format: traces/README.md).
        path: PathBuf,
        /// Print the statistics as JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Draw the blackout-length tail P(len >= L) on log-log axes next to an
        /// i.i.d. channel with the same loss rate (thesis Fig. 2.2), as a PNG.
        #[arg(long, value_name = "PNG")]
        plot: Option<PathBuf>,
    },
    /// Generate a SYNTHETIC heavy-tailed trace calibrated to thesis sec. 1.1.1.
    Synth {
        /// Channel preset.
        #[arg(long, value_enum)]
        preset: PresetArg,
        /// Random seed (default: the seed of the bundled `traces/<preset>.trace`).
        #[arg(long)]
        seed: Option<u64>,
        /// Output trace file.
        #[arg(long, value_name = "PATH")]
        out: PathBuf,
        /// Duration in seconds [default: 30].
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Sampling period in seconds [default: 0.005].
        #[arg(long, value_name = "SECONDS")]
        period: Option<f64>,
        /// Link correlation rho in [0, 1]: the share of the bad-state time the two links
        /// have in common (1 = one medium state for both, 0 = independent links; the
        /// per-link loss rate is the same for every rho).
        #[arg(long, value_name = "RHO", default_value_t = 1.0)]
        rho: f64,
    },
}

/// The presets of `netem::synth`, as command-line values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// ~15 blackouts > 2 packets in 30 s, longest ~12 (thesis Fig. 1.1 top).
    Good,
    /// `good` plus one sudden 120-packet blackout at 20 s (Fig. 1.1 bottom).
    GoodWithOutage,
    /// Loss ~0.7 from 5 s to 20 s with ~5 blackouts over 100 packets (Fig. 1.2 bottom).
    Bad,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Good => Preset::Good,
            PresetArg::GoodWithOutage => Preset::GoodWithOutage,
            PresetArg::Bad => Preset::Bad,
        }
    }
}

/// Runs one `safeloop trace` subcommand.
pub fn run(cmd: TraceCmd) -> Result<()> {
    match cmd {
        TraceCmd::Record(a) => crate::cmd_record::run_record(a),
        TraceCmd::Echo(a) => crate::cmd_record::run_echo(a),
        TraceCmd::Stats { path, json, plot } => stats(&path, json, plot.as_deref()),
        TraceCmd::Synth {
            preset,
            seed,
            out,
            duration,
            period,
            rho,
        } => synth(preset.into(), seed, &out, duration, period, rho),
    }
}

fn stats(path: &Path, json: bool, plot: Option<&Path>) -> Result<()> {
    if let Some(png) = plot {
        crate::error::check_output_dir("--plot", png)?;
    }
    let trace = TraceFile::read(path)?;
    let stats = TraceStats::of(&trace);
    if let Some(png) = plot {
        plot_ccdf(&stats, path, png).with_context(|| format!("drawing {}", png.display()))?;
    }
    if json {
        #[derive(serde::Serialize)]
        struct Report<'a> {
            path: String,
            #[serde(flatten)]
            stats: &'a TraceStats,
        }
        let report = Report {
            path: path.display().to_string(),
            stats: &stats,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
        if let Some(png) = plot {
            eprintln!("wrote {}", png.display());
        }
    } else {
        print!("{}", render_text(path, &trace, &stats));
        if let Some(png) = plot {
            println!("wrote {}", png.display());
        }
    }
    Ok(())
}

fn synth(
    preset: Preset,
    seed: Option<u64>,
    out: &Path,
    duration: Option<f64>,
    period: Option<f64>,
    rho: f64,
) -> Result<()> {
    let seed = seed.unwrap_or(preset.bundled_seed());
    let trace = synth::synth_preset_rho(preset, seed, duration, period, rho)?;
    trace.write(out)?;
    let stats = TraceStats::of(&trace);
    println!(
        "wrote {}: {} steps x {} = {} s, SYNTHETIC ({})",
        out.display(),
        trace.steps(),
        fmt_duration(trace.period),
        trim(trace.duration_s(), 3),
        trace.provenance
    );
    for l in &stats.links {
        let s = &l.stats;
        println!(
            "  {:<9} loss {:.3}, blackouts > 2: {}, > 10: {}, > 100: {}, longest {}",
            l.link, s.loss_rate, s.longer_than_2, s.longer_than_10, s.longer_than_100, s.longest
        );
    }
    if let Some(j) = &stats.joint {
        println!(
            "  joint     lost downlink steps with a working uplink {:.3}, both down: {} runs, longest {}",
            j.fraction_downlink_lost_uplink_ok, j.both_down.count, j.both_down.max_length
        );
    }
    Ok(())
}

/// `x` with at most `decimals` decimals and no trailing zeros.
fn trim(x: f64, decimals: usize) -> String {
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn fmt_duration(seconds: f64) -> String {
    if seconds < 1.0 {
        format!("{} ms", trim(seconds * 1e3, 3))
    } else {
        format!("{} s", trim(seconds, 3))
    }
}

fn render_text(path: &Path, trace: &TraceFile, stats: &TraceStats) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    // Writing to a String cannot fail; the results are ignored for that reason.
    let _ = writeln!(
        o,
        "{}: {} steps x {} = {}, links: {}",
        path.display(),
        stats.steps,
        fmt_duration(stats.period),
        fmt_duration(trace.duration_s()),
        trace.links.join(" ")
    );
    let _ = writeln!(o, "provenance: {}", stats.provenance);
    for LinkStats { link, stats: s } in &stats.links {
        let _ = writeln!(o);
        let _ = writeln!(o, "{link}");
        render_link(&mut o, s, stats.period);
    }
    if let Some(j) = &stats.joint {
        render_joint(&mut o, j, stats.period);
    }
    o
}

fn render_joint(o: &mut String, j: &JointStats, period: f64) {
    use std::fmt::Write;
    let _ = writeln!(o);
    let _ = writeln!(o, "uplink and downlink together");
    let _ = writeln!(
        o,
        "  lost downlink steps with a working uplink  {:.4}  ({} of {})",
        j.fraction_downlink_lost_uplink_ok, j.downlink_lost_uplink_ok, j.downlink_losses
    );
    let _ = writeln!(
        o,
        "  {:<15} {:>6} {:>8} {:>11} {:>8}",
        "runs", "count", "steps", "mean len", "longest"
    );
    for (name, r) in [
        ("both down", &j.both_down),
        ("downlink only", &j.downlink_only),
        ("uplink only", &j.uplink_only),
    ] {
        let _ = writeln!(
            o,
            "  {name:<15} {:>6} {:>8} {:>11.2} {:>8}  ({})",
            r.count,
            r.steps,
            r.mean_length,
            r.max_length,
            fmt_duration(r.max_length as f64 * period)
        );
    }
}

fn render_link(o: &mut String, s: &BlackoutStats, period: f64) {
    use std::fmt::Write;
    let _ = writeln!(
        o,
        "  loss rate        {:.4}  ({} of {} packets)",
        s.loss_rate, s.losses, s.steps
    );
    let _ = writeln!(o, "  blackouts        {}", s.blackouts);
    let _ = writeln!(o, "  longer than 2    {}", s.longer_than_2);
    let _ = writeln!(o, "  longer than 10   {}", s.longer_than_10);
    let _ = writeln!(o, "  longer than 100  {}", s.longer_than_100);
    let _ = writeln!(
        o,
        "  longest          {} ({})",
        s.longest,
        fmt_duration(s.longest as f64 * period)
    );
    if s.blackouts > 0 {
        for l in [3, 11, 101] {
            if l <= s.longest {
                let _ = writeln!(
                    o,
                    "  {:<16} {:.3e}  (i.i.d., same loss: {:.3e})",
                    format!("P(len >= {l})"),
                    s.ccdf_at(l),
                    iid_ccdf(s.loss_rate, l)
                );
            }
        }
        let _ = writeln!(o, "  histogram (blackout length: count)");
        let max = s
            .log2_histogram
            .iter()
            .map(|b| b.count)
            .max()
            .unwrap_or(0)
            .max(1);
        for b in &s.log2_histogram {
            let label = if b.from == b.to {
                b.from.to_string()
            } else {
                format!("{}-{}", b.from, b.to)
            };
            // At least one mark for a non-empty bin: a rare long blackout must show.
            let width = if b.count == 0 {
                0
            } else {
                (b.count * 40).div_ceil(max).max(1)
            };
            let _ = writeln!(o, "    {label:>9} {:>6}  {}", b.count, "#".repeat(width));
        }
    }
}

fn plot_ccdf(stats: &TraceStats, trace_path: &Path, png: &Path) -> Result<()> {
    use plotters::prelude::*;

    crate::plot::ensure_font();

    let longest = stats
        .links
        .iter()
        .map(|l| l.stats.longest)
        .max()
        .unwrap_or(0);
    let x_max = (longest as f64 * 1.5).max(10.0);
    let emp_min = stats
        .links
        .iter()
        .flat_map(|l| l.stats.ccdf.iter().map(|p| p.empirical))
        .fold(1.0f64, f64::min);
    // A decade below the rarest observed blackout; the i.i.d. curve is cut there.
    let y_min = (emp_min / 10.0).clamp(1e-12, 0.1);

    let root = BitMapBackend::new(png, (900, 600)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("{e}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let name = trace_path.file_name().map_or_else(
        || trace_path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("Blackout length tail: {name}"), ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((1.0..x_max).log_scale(), (y_min..1.0).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("blackout length L [packets]")
        .y_desc("P(length >= L)")
        .x_label_formatter(&|v| trim(*v, 1))
        .y_label_formatter(&|v| {
            if *v >= 0.01 {
                trim(*v, 2)
            } else {
                format!("{v:.0e}")
            }
        })
        .draw()
        .map_err(|e| err(&e))?;

    let palette = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (i, l) in stats.links.iter().enumerate() {
        let color = palette[i % palette.len()];
        let s = &l.stats;
        if s.blackouts == 0 {
            continue;
        }
        let points: Vec<(f64, f64)> = s
            .ccdf
            .iter()
            .map(|p| (p.length as f64, p.empirical))
            .collect();
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(format!("{} (loss {:.3})", l.link, s.loss_rate))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart
            .draw_series(points.iter().map(|p| Circle::new(*p, 3, color.filled())))
            .map_err(|e| err(&e))?;

        let iid: Vec<(f64, f64)> = (1..)
            .map(|len: usize| (len as f64, iid_ccdf(s.loss_rate, len)))
            .take_while(|(x, y)| *x <= x_max && *y >= y_min)
            .collect();
        chart
            .draw_series(DashedLineSeries::new(iid, 6, 4, color.stroke_width(1)))
            .map_err(|e| err(&e))?
            .label(format!("i.i.d., same loss ({})", l.link))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(1))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trims_numbers() {
        assert_eq!(trim(5.0, 3), "5");
        assert_eq!(trim(0.005 * 1e3, 3), "5");
        assert_eq!(trim(2.5, 3), "2.5");
        assert_eq!(fmt_duration(0.005), "5 ms");
        assert_eq!(fmt_duration(30.0), "30 s");
    }

    #[test]
    fn text_report_has_the_thesis_numbers() {
        let mut t = TraceFile::new(0.005, vec!["uplink".into()], "test");
        let flags = "1000100000000000001001";
        t.rows = flags
            .chars()
            .enumerate()
            .map(|(i, c)| netem::TraceRow {
                step: i as u64,
                arrivals: vec![c == '1'],
                delays_us: Vec::new(),
            })
            .collect();
        let text = render_text(Path::new("x.trace"), &t, &TraceStats::of(&t));
        assert!(text.contains("longer than 2    2"), "{text}");
        assert!(text.contains("longer than 10   1"), "{text}");
        assert!(text.contains("longest          13 (65 ms)"), "{text}");
    }
}
