//! The per-link component of the synthetic generator (`SynthModel::correlation`, rho):
//! every link keeps the thesis 1.1.1 statistics at rho = 0 and rho = 1, the links fail
//! together at rho = 1 and independently at rho = 0, and the loss rate is the closed
//! form's at every rho. Measured by generating and counting; `SAFELOOP_FULL=1` takes
//! 1000 seeds instead of 200.

use std::time::{Duration, Instant};

use netem::stats::{JointStats, TraceStats};
use netem::synth::{BUNDLED, Preset, SynthModel, SynthSegment, synth_preset_rho, synthesize};
use netem::trace::TraceFile;

fn seeds() -> u64 {
    if std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1") {
        1000
    } else {
        200
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn near(what: &str, v: f64, target: f64, tol: f64) {
    assert!(
        (v - target).abs() <= tol,
        "{what} = {v}, expected {target} +- {tol}"
    );
}

fn gen_preset(preset: Preset, seed: u64, rho: f64) -> TraceFile {
    synth_preset_rho(preset, seed, None, None, rho).expect("synth")
}

/// The 5-20 s window of a `bad` trace (thesis Fig. 1.2 bottom).
fn bad_window(t: &TraceFile) -> TraceStats {
    let from = (5.0 / t.period).round() as usize;
    let to = (20.0 / t.period).round() as usize;
    TraceStats::of_window(t, from, to)
}

/// Thesis 1.1.1 per link, medians over seeds: Fig. 1.1 top "15 times over 30 s ...
/// more than two consecutive packets", "longest blackout ... 12 packets"; Fig. 1.2
/// bottom "loss probability in the period from 5 s to 20 s is 0.7 and 5 blackouts
/// longer than 100 packets". Same tolerances as the bundled traces' test.
#[test]
fn every_link_matches_the_thesis_at_rho_0_half_and_1() {
    let start = Instant::now();
    // rho = 0.5 too: overlapping episodes shift the medians, within the tolerances.
    for rho in [0.0, 0.5, 1.0] {
        for link in 0..2 {
            let (mut over2, mut longest, mut loss, mut over100) = (vec![], vec![], vec![], vec![]);
            for seed in 1..=seeds() {
                let g = TraceStats::of(&gen_preset(Preset::Good, seed, rho));
                over2.push(g.links[link].stats.longer_than_2 as f64);
                longest.push(g.links[link].stats.longest as f64);
                let b = bad_window(&gen_preset(Preset::Bad, seed, rho));
                loss.push(b.links[link].stats.loss_rate);
                over100.push(b.links[link].stats.longer_than_100 as f64);
            }
            let who = |s: &str| format!("rho {rho} link {link}: median {s}");
            near(&who("good blackouts > 2"), median(over2), 15.0, 3.0);
            near(&who("good longest"), median(longest), 12.0, 2.0);
            near(&who("bad 5-20 s loss"), median(loss), 0.70, 0.05);
            near(
                &who("bad 5-20 s blackouts > 100"),
                median(over100),
                5.0,
                1.0,
            );
        }
    }
    assert!(
        start.elapsed() < Duration::from_secs(60),
        "{:?}",
        start.elapsed()
    );
}

/// Joint losses over the bad window, summed over seeds: (both lost, uplink lost,
/// downlink lost, steps).
fn joint_counts(rho: f64) -> (f64, f64, f64, f64) {
    let (mut both, mut up, mut down, mut steps) = (0.0, 0.0, 0.0, 0.0);
    for seed in 1..=seeds() / 2 {
        let t = gen_preset(Preset::Bad, seed, rho);
        for r in &t.rows[1000..4000] {
            let (u, d) = (!r.arrivals[0], !r.arrivals[1]);
            both += f64::from(u8::from(u && d));
            up += f64::from(u8::from(u));
            down += f64::from(u8::from(d));
            steps += 1.0;
        }
    }
    (both / steps, up / steps, down / steps, steps)
}

/// rho = 0: P(both lost) is the product of the per-link loss rates (independent
/// links); rho = 1: a lost downlink step almost always has a lost uplink step too
/// (the shared state; thesis 1.1.1 gives no joint statistics, this is the model's).
#[test]
fn links_fail_apart_at_rho_0_and_together_at_rho_1() {
    let (both, up, down, _) = joint_counts(0.0);
    near("rho 0: P(both lost)", both, up * down, 0.02);
    near(
        "rho 0: P(uplink ok | downlink lost)",
        1.0 - both / down,
        1.0 - up,
        0.02,
    );
    let (both1, up1, down1, _) = joint_counts(1.0);
    assert!(both1 > up1 * down1 + 0.1, "{both1} vs {up1} * {down1}");
    let ok1 = 1.0 - both1 / down1;
    assert!(ok1 < 0.1, "rho 1: P(uplink ok | downlink lost) = {ok1}");
    // In between, the fraction grows as rho falls.
    let (both_h, _, down_h, _) = joint_counts(0.5);
    let ok_h = 1.0 - both_h / down_h;
    assert!(ok1 < ok_h && ok_h < 1.0 - both / down, "{ok1} {ok_h}");
}

/// The stationary loss rate 1 - (g k + (1 - g) h), g = 1 / (1 + p E), is kept at every
/// rho (E from `mean_bad_steps`, checked here against the mean of sampled sojourns).
#[test]
fn loss_rate_is_the_closed_form_at_every_rho() {
    let seg = SynthSegment {
        start_s: 0.0,
        good_arrival: 0.95,
        bad_arrival: 0.1,
        good_mean_s: 0.1,
        bad_scale_s: 0.01,
        bad_alpha: 1.5,
        bad_max_s: 0.5,
    };
    let period = 0.005;
    let e = seg.mean_bad_steps(period);
    let p = period / seg.good_mean_s;
    let g = 1.0 / (1.0 + p * e);
    let closed = 1.0 - (g * seg.good_arrival + (1.0 - g) * seg.bad_arrival);
    // E checked against the bad runs of a channel that always loses in the bad state
    // and never in the good one (each bad sojourn is then one blackout, unless two
    // touch: the good sojourn lasts at least one step, so they never do).
    let probe = SynthModel {
        segments: vec![SynthSegment {
            good_arrival: 1.0,
            bad_arrival: 0.0,
            ..seg.clone()
        }],
        outages: vec![],
        correlation: 1.0,
    };
    let t = synthesize(&probe, 2000.0, period, 7).expect("probe");
    let s = &TraceStats::of(&t).links[0].stats;
    let sampled = s.losses as f64 / s.blackouts as f64;
    near("mean bad sojourn (steps)", sampled, e, 0.05 * e);
    for rho in [0.0, 0.25, 0.5, 0.75, 1.0] {
        let model = SynthModel {
            segments: vec![seg.clone()],
            outages: vec![],
            correlation: rho,
        };
        let (mut lost, mut steps) = (0usize, 0usize);
        for seed in 1..=seeds() / 4 {
            let t = synthesize(&model, 100.0, period, seed).expect("synth");
            for l in TraceStats::of(&t).links {
                lost += l.stats.losses;
                steps += l.stats.steps;
            }
        }
        near(
            &format!("rho {rho}: loss rate"),
            lost as f64 / steps as f64,
            closed,
            0.01,
        );
    }
}

#[test]
fn rho_out_of_range_is_refused() {
    for rho in [-0.1, 1.5, f64::NAN] {
        let err = synth_preset_rho(Preset::Good, 1, None, None, rho).expect_err("refused");
        assert!(err.to_string().contains("rho"), "{err}");
    }
}

/// The bundled per-link traces: regenerated byte for byte by their command, labeled
/// synthetic, each link within the thesis tolerances, and more lost downlink steps
/// with a working uplink than the shared-state trace of the same preset and seed.
#[test]
fn bundled_perlink_traces() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../traces");
    let readme = include_str!("../../../../traces/README.md");
    for b in BUNDLED.iter().filter(|b| b.correlation != 1.0) {
        let text = std::fs::read_to_string(dir.join(b.file)).expect("bundled trace exists");
        let t = b.generate().expect("synth");
        assert!(
            t.to_string() == text,
            "traces/{} differs from `{}`",
            b.file,
            t.provenance
        );
        assert!(
            t.provenance
                .starts_with("synthetic: safeloop trace synth --preset ")
        );
        assert!(t.provenance.ends_with(&format!("--rho {}", b.correlation)));
        let cmd = t.provenance.trim_start_matches("synthetic: ");
        assert!(readme.contains(cmd), "traces/README.md lacks `{cmd}`");
        let stats = TraceStats::of(&t);
        let shared = TraceStats::of(&gen_preset(b.preset, b.seed, 1.0));
        for l in &stats.links {
            let s = &l.stats;
            match b.preset {
                Preset::Good => {
                    near(
                        &format!("{} > 2", b.file),
                        s.longer_than_2 as f64,
                        15.0,
                        3.0,
                    );
                    near(&format!("{} longest", b.file), s.longest as f64, 12.0, 2.0);
                }
                Preset::Bad => {
                    let w = bad_window(&t);
                    let ws = &w.links.iter().find(|x| x.link == l.link).unwrap().stats;
                    near(&format!("{} loss 5-20 s", b.file), ws.loss_rate, 0.70, 0.05);
                    near(
                        &format!("{} > 100", b.file),
                        ws.longer_than_100 as f64,
                        5.0,
                        1.0,
                    );
                }
                Preset::GoodWithOutage => {}
            }
        }
        let frac = |s: &TraceStats| {
            let j: &JointStats = s.joint.as_ref().expect("two links");
            j.fraction_downlink_lost_uplink_ok
        };
        assert!(
            frac(&stats) > frac(&shared) + 0.1,
            "{}: {} vs shared {}",
            b.file,
            frac(&stats),
            frac(&shared)
        );
    }
}

/// The "Both links together" table of traces/README.md is what `TraceStats` measures
/// on the bundled files (the fraction with its counts, and each kind of run).
#[test]
fn readme_joint_table_is_measured() {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../traces");
    let readme = include_str!("../../../../traces/README.md");
    let mut seen = 0;
    for b in &BUNDLED {
        let prefix = format!("| `{}` | {} | ", b.file, b.correlation);
        let Some(line) = readme.lines().find(|l| l.starts_with(&prefix)) else {
            panic!("README joint table lacks {}", b.file);
        };
        let t = TraceFile::read(dir.join(b.file)).expect("bundled");
        let j = TraceStats::of(&t).joint.expect("two links");
        let runs = |r: &netem::stats::RunStats| {
            format!("{}, {:.2}, {}", r.count, r.mean_length, r.max_length)
        };
        let want = format!(
            "{prefix}{:.3} ({} of {}) | {} | {} | {} |",
            j.fraction_downlink_lost_uplink_ok,
            j.downlink_lost_uplink_ok,
            j.downlink_losses,
            runs(&j.both_down),
            runs(&j.downlink_only),
            runs(&j.uplink_only)
        );
        assert_eq!(line, want);
        seen += 1;
    }
    assert_eq!(seen, BUNDLED.len());
}
