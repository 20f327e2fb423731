//! The Reference Governor family on `segway-nonlinear` at T = 5 ms, sensors on, and the
//! model-mismatch margin (`sim::mismatch`, `ControllerOptions::model_margin`): the sampled
//! one-step error covers a fresh sample set; with the encoder's quantization as a bounded input
//! the full robust design is still empty (the leftover per step is measured by sensor), the
//! once-bounded one exists, and `rg-rr` and `rg-au` with it stay inside over the must-show
//! channels; with the discard rule's exception at i = 0
//! (`governor::rg::ReferenceReset`) the nominal design stays inside where the thesis rule left
//! the tilt limit (the stored summary of the rule before); the exception is checked on a state
//! where the known applied input is inadmissible; the 5 ms design variants' model files are
//! checked.
//!
//! Bounded by default; `SAFELOOP_FULL=1` runs the whole sweep and the nominal design over more
//! seeds and channels.

use std::time::Instant;

use netem::channel::ChannelSpec;
use safeloop::sim::mismatch::{self, ModelMargin};
use safeloop::sim::{ControllerKind, ControllerOptions, DesignCache, Reference, SimConfig};

const PERIOD: f64 = 0.005;

fn full() -> bool {
    std::env::var_os("SAFELOOP_FULL").is_some_and(|v| v == "1")
}

fn config(controller: &str, step: f64, channel: ChannelSpec, margin: ModelMargin) -> SimConfig {
    let mut cfg = SimConfig::new(
        "segway-nonlinear",
        controller.parse().unwrap(),
        Reference::Step {
            value: vec![step],
            at: 0.0,
        },
        channel,
    );
    cfg.period = Some(PERIOD);
    cfg.duration = if step > 2.0 { 8.0 } else { 4.0 };
    cfg.options = ControllerOptions {
        model_margin: margin,
        max_blackout: 200,
        ..ControllerOptions::default()
    };
    cfg
}

fn trace(name: &str) -> ChannelSpec {
    format!("trace:{}/../traces/{name}", env!("CARGO_MANIFEST_DIR"))
        .parse()
        .unwrap()
}

/// (violating steps, largest excess, refused commands, fallen) of one run.
fn run(cfg: &SimConfig, seed: u64, cache: &DesignCache) -> (u64, f64, u64, bool) {
    let (_, s, _) = cfg.run_one_with(seed, false, cache, None).expect("run");
    (s.violations, s.max_violation, s.inadmissible, s.fallen)
}

#[test]
fn the_telescoped_margin_covers_a_fresh_sample_set_and_only_the_once_bounded_design_exists() {
    let started = Instant::now();
    let model = plant::builtin::model("segway-nonlinear", plant::Loop::PreStabilized, Some(PERIOD))
        .unwrap();
    let cache = DesignCache::new();
    let nominal = safeloop::sim::catalogue::rg_design(
        ControllerKind::RgRr,
        &model,
        &ControllerOptions {
            model_margin: ModelMargin::None,
            ..ControllerOptions::default()
        },
        &cache,
    )
    .unwrap();
    let design = mismatch::design_estimate(&nominal, mismatch::AUTO_FACTOR).unwrap();
    let fresh_n = if full() { 200_000 } else { 5_000 };
    let fresh =
        mismatch::staged_estimate(&nominal, mismatch::AUTO_FACTOR, fresh_n, 0xf4e5).unwrap();
    let excess = design.excess(&fresh, mismatch::AUTO_FACTOR);
    let raw = design.excess(&fresh, 1.0);
    println!(
        "design: {} samples, max |r - b s| {:?}, max |s| {}, max |eps| {:?}, max |output err| {:?}, max |n| {:?}, max |q| {} (half a count {}), g {:?}\nfresh: {} samples, max |r - b s| {:?}, max |s| {}, max |eps| {:?}, max |output err| {:?}\nlargest excess over factor {}: {excess:.4} (over the raw max: {raw:.4}); {:.1} s",
        design.samples,
        design.state,
        design.along_b,
        design.reading,
        design.output,
        design.noise,
        design.quantization,
        design.quant.half_count,
        design.quant.g().as_slice(),
        fresh.samples,
        fresh.state,
        fresh.along_b,
        fresh.reading,
        fresh.output,
        mismatch::AUTO_FACTOR,
        started.elapsed().as_secs_f64()
    );
    // The full design (W ⊕ gQ ⊕ W_r) is still empty at the auto factor: what is left per
    // step, along B, is the IMU noise and the difference quotient's own error through K
    // (measured below); the once-bounded design exists.
    let build = |m: &plant::LinearModel| {
        governor::Moas::build(
            m,
            &governor::MoasOptions {
                exact_blackouts: 0,
                ..Default::default()
            },
        )
    };
    for (cover, factor) in [
        (mismatch::Cover::Full, mismatch::AUTO_FACTOR),
        (mismatch::Cover::Full, 1.45),
        (mismatch::Cover::Full, 1.4),
        (mismatch::Cover::Full, 1.3),
        (mismatch::Cover::Full, 1.0),
        (mismatch::Cover::Once, mismatch::AUTO_FACTOR),
    ] {
        println!(
            "factor {factor}: largest excess of the fresh set {:.4}",
            design.excess(&fresh, factor)
        );
        let robust = mismatch::covered_model(&nominal.model, &design, factor, cover).unwrap();
        let moas = build(&robust);
        println!(
            "{cover:?}, factor {factor}: limits {:?} (nominal {:?}), design: {}",
            robust.h_rhs.as_slice(),
            nominal.model.h_rhs.as_slice(),
            moas.as_ref()
                .err()
                .map_or("built".into(), |e| e.to_string())
        );
        if factor == mismatch::AUTO_FACTOR {
            assert_eq!(moas.is_ok(), cover == mismatch::Cover::Once, "{cover:?}");
        }
    }
    // Where the per-step leftover comes from: the same estimate with the IMU noise off, with
    // an ideal encoder, and with both.
    let quant = mismatch::Quantization::segway_nonlinear(&nominal.model).unwrap();
    let mut along = Vec::new();
    for (what, sensors) in [
        ("default sensors", plant::segway::SensorModel::default()),
        (
            "no IMU noise",
            plant::segway::SensorModel {
                tilt_noise_std: 0.0,
                tilt_rate_noise_std: 0.0,
                ..Default::default()
            },
        ),
        (
            "ideal encoder",
            plant::segway::SensorModel {
                counts_per_rev: 0,
                ..Default::default()
            },
        ),
        ("ideal sensors", plant::segway::SensorModel::IDEAL),
    ] {
        let mut p = plant::segway::NonlinearSegway::new(
            plant::segway::SegwayParams::A2,
            sensors,
            plant::Loop::PreStabilized,
            Some(PERIOD),
            11,
        )
        .unwrap();
        let e = mismatch::estimate(&nominal, &mut p, 5_000, 0x5eed, &quant).unwrap();
        let m = mismatch::robust_model(&nominal.model, &e, mismatch::AUTO_FACTOR);
        let built = m
            .as_ref()
            .map_err(|e| e.to_string())
            .and_then(|m| build(m).map(|_| ()).map_err(|e| e.to_string()));
        println!(
            "{what}: max |s| {:.4}, max |eps| {:?}, max |output err| {:?}, full design: {}",
            e.along_b,
            e.reading,
            e.output,
            built.err().unwrap_or_else(|| "built".into())
        );
        along.push(e.along_b);
    }
    // Each sensor's noise adds to the leftover along B.
    assert!(along[0] > along[1] && along[0] > along[2] && along[3] < along[1].min(along[2]));
    // The quantization is bounded by half a count, and the sampler saw it nearly reach it.
    assert!(design.quantization <= design.quant.half_count * (1.0 + 1e-9));
    assert!(design.quantization > 0.9 * design.quant.half_count);
    // The reading is off by up to one encoder count per period (2 pi / 1920 / 5 ms =
    // 0.654 rad/s) on the wheel rate plus the gyro's noise; it enters ε once.
    let count = std::f64::consts::TAU / 1920.0 / PERIOD;
    assert!(
        design.noise[2] > 0.5 * count && design.noise[2] < 2.0 * count,
        "{:?}",
        design.noise
    );
    // The error is real (a linear model of a nonlinear, sensed robot is not exact) ...
    assert!(design.state.iter().all(|e| *e > 0.0), "{:?}", design.state);
    // ... and the factor covers what a fresh sample set finds.
    assert!(excess <= 0.0, "fresh samples exceed the margin by {excess}");
}

#[test]
fn the_full_margin_is_refused_with_the_cause() {
    let cache = DesignCache::new();
    let cfg = config("rg-rr", 1.0, ChannelSpec::Perfect, ModelMargin::Auto);
    let Err(e) = cfg.run_one_with(1, false, &cache, None) else {
        panic!("the full robust design was built")
    };
    let chain = format!("{e:?}");
    assert!(chain.contains("EmptySet"), "{chain}");
}

/// The must-show channels: perfect, the bundled traces, Bernoulli arrivals per link and a
/// Gilbert-Elliott channel; (label, uplink, downlink, runs).
fn sweep_channels(full: bool) -> Vec<(String, ChannelSpec, ChannelSpec, u64)> {
    let mut out = vec![(
        "perfect".to_string(),
        ChannelSpec::Perfect,
        ChannelSpec::Perfect,
        1,
    )];
    let traces: &[&str] = if full {
        &[
            "good.trace",
            "bad.trace",
            "good-with-outage.trace",
            "good-perlink.trace",
            "bad-perlink.trace",
        ]
    } else {
        &["bad-perlink.trace"]
    };
    for t in traces {
        out.push((t.to_string(), trace(t), trace(t), 1));
    }
    let runs = if full { 30 } else { 1 };
    // Bounded: the pair where the nominal rg-au left the voltage limit (up 0.9, down 0.3).
    let pairs: Vec<(f64, f64)> = if full {
        [0.3, 0.6, 0.9]
            .iter()
            .flat_map(|&u| [0.3, 0.6, 0.9].map(|d| (u, d)))
            .collect()
    } else {
        vec![(0.9, 0.3)]
    };
    for (pu, pd) in pairs {
        let (u, d) = (
            format!("bernoulli:{pu}").parse().unwrap(),
            format!("bernoulli:{pd}").parse().unwrap(),
        );
        out.push((format!("bernoulli up {pu} down {pd}"), u, d, runs));
    }
    if !full {
        return out;
    }
    let ge: ChannelSpec = "gilbert-elliott:0.05,0.2,0.1,0.95".parse().unwrap();
    out.push(("gilbert-elliott".into(), ge.clone(), ge, runs));
    out
}

#[test]
fn rr_and_au_with_the_once_bounded_margin_stay_inside_on_the_nonlinear_robot() {
    // The whole sweep (SAFELOOP_FULL=1): 1 + 5 traces + 9 x 30 + 30 = 306 runs per
    // controller and step, 1,224 in all, the 1 m step over 8 s and the 5 m step over 25 s,
    // spread over the cores. By default a bounded part: perfect, the per-link bad trace and
    // Bernoulli up 0.9 / down 0.3, one run each, over 4 s and 8 s (where the nominal rg-au
    // left the voltage limit).
    use rayon::prelude::*;
    let started = Instant::now();
    let cache = DesignCache::new();
    let mut jobs = Vec::new();
    for kind in ["rg-rr", "rg-au"] {
        for step in [1.0, 5.0] {
            for (name, up, down, runs) in sweep_channels(full()) {
                for seed in 100..100 + runs {
                    let mut cfg = config(kind, step, up.clone(), ModelMargin::Once);
                    cfg.downlink = down.clone();
                    cfg.options.max_blackout = ControllerOptions::default().max_blackout;
                    if full() {
                        cfg.duration = if step > 2.0 { 25.0 } else { 8.0 };
                    }
                    jobs.push((format!("{kind} step {step} {name} seed {seed}"), cfg, seed));
                }
            }
        }
    }
    // Build the designs once before the runs share them.
    for kind in ["rg-rr", "rg-au"] {
        let cfg = config(kind, 1.0, ChannelSpec::Perfect, ModelMargin::Once);
        cfg.run_one_with(1, false, &cache, None).expect("design");
    }
    let results: Vec<(String, safeloop::sim::RunStats)> = jobs
        .par_iter()
        .map(|(label, cfg, seed)| {
            let (_, s, _) = cfg.run_one_with(*seed, false, &cache, None).expect("run");
            (label.clone(), s)
        })
        .collect();
    let mut bad = 0;
    let mut worst = (0.0f64, 0.0f64);
    let mut settle: std::collections::BTreeMap<String, (f64, f64, usize)> = Default::default();
    for (label, s) in &results {
        if s.violations > 0 || s.fallen {
            bad += 1;
            println!(
                "{label}: {} violations, excess {:.3e}, fallen {}",
                s.violations, s.max_violation, s.fallen
            );
        }
        worst = (worst.0.max(s.max_abs[0]), worst.1.max(s.max_abs[1]));
        let key: String = label.split(' ').take(3).collect::<Vec<_>>().join(" ");
        let t = s.settling_time_s.unwrap_or(f64::INFINITY);
        let e = settle.entry(key).or_insert((f64::INFINITY, 0.0, 0));
        *e = (
            e.0.min(t),
            e.1.max(t),
            e.2 + usize::from(s.settling_time_s.is_none()),
        );
    }
    for (k, (lo, hi, never)) in &settle {
        println!("{k}: settling {lo:.2}-{hi:.2} s, {never} runs not settled");
    }
    if full() {
        // The price: settling next to the nominal design, perfect channel and bad.trace.
        for kind in ["rg-rr", "rg-au"] {
            for step in [1.0, 5.0] {
                for (name, ch) in [
                    ("perfect", ChannelSpec::Perfect),
                    ("bad.trace", trace("bad.trace")),
                ] {
                    let t = |margin| {
                        let mut cfg = config(kind, step, ch.clone(), margin);
                        cfg.duration = if step > 2.0 { 25.0 } else { 8.0 };
                        cfg.options.max_blackout = ControllerOptions::default().max_blackout;
                        let (_, s, _) = cfg.run_one_with(1, false, &cache, None).expect("run");
                        (s.settling_time_s, s.violations, s.max_abs.clone())
                    };
                    println!(
                        "price {kind} step {step} {name}: none {:?}, once {:?}",
                        t(ModelMargin::None),
                        t(ModelMargin::Once)
                    );
                }
            }
        }
    }
    println!(
        "{} runs, {bad} with a violation or a fall, max |tilt| {:.4}, max |voltage| {:.3}; {:.1} s",
        results.len(),
        worst.0,
        worst.1,
        started.elapsed().as_secs_f64()
    );
    assert_eq!(bad, 0);
}

#[test]
fn the_nominal_design_stays_inside_on_the_nonlinear_robot_with_the_discard_exception() {
    let started = Instant::now();
    let cache = DesignCache::new();
    let mut channels = vec![
        ("perfect", ChannelSpec::Perfect),
        ("bad.trace", trace("bad.trace")),
    ];
    if full() {
        channels.push(("good.trace", trace("good.trace")));
        channels.push(("good-with-outage.trace", trace("good-with-outage.trace")));
    }
    let seeds: u64 = if full() { 5 } else { 1 };
    let mut total = 0;
    for kind in ["rg-rr", "rg-au"] {
        for step in [1.0, 5.0] {
            for (name, ch) in &channels {
                for seed in 1..=seeds {
                    let mut cfg = config(kind, step, ch.clone(), ModelMargin::None);
                    cfg.options.monitor = false;
                    let (v, e, _, fallen) = run(&cfg, seed, &cache);
                    println!(
                        "{kind} step {step} {name} seed {seed}: {v} violations, excess {e:.2e}"
                    );
                    assert!(!fallen, "{kind} {step} {name} {seed} fell");
                    total += v;
                }
            }
        }
    }
    println!(
        "{total} violating steps; {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert_eq!(total, 0);
}

#[test]
fn the_discard_exception_removes_the_violations_the_thesis_rule_had_on_the_nonlinear_robot() {
    // The stored summary of this scenario (crates/cli/tests/golden/rg_rr_nonlinear.*) was
    // printed by the governor with the thesis' discard rule: it left the tilt limit.
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../crates/cli/tests/golden/rg_rr_nonlinear.before-discard-exception.json");
    let before: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&golden).unwrap()).unwrap();
    let before_v = before["violations"].as_u64().unwrap();
    let mut cfg = config(
        "rg-rr",
        1.0,
        "bernoulli:0.7".parse().unwrap(),
        ModelMargin::None,
    );
    cfg.duration = 2.0;
    cfg.options.monitor = false;
    cfg.options.max_blackout = ControllerOptions::default().max_blackout;
    let cache = DesignCache::new();
    let now: u64 = (4..6).map(|seed| run(&cfg, seed, &cache).0).sum();
    println!("thesis rule (stored): {before_v} violating steps; with the exception: {now}");
    assert!(before_v > 0);
    assert_eq!(now, 0);
}

#[test]
fn rr_sends_the_closest_admissible_input_when_the_applied_one_is_not_admissible_any_more() {
    use governor::Controller;
    use governor::rg::{ReferenceReset, RgOptions};
    use wire::{Command, Downlink};
    let model = plant::builtin::model("segway", plant::Loop::PreStabilized, Some(PERIOD)).unwrap();
    let cache = DesignCache::new();
    let design = safeloop::sim::catalogue::rg_design(
        ControllerKind::RgRr,
        &model,
        &ControllerOptions::default(),
        &cache,
    )
    .unwrap();
    let at = |step: u64, u: f64| Downlink {
        step,
        x: vec![0.0; 4],
        u: vec![u],
        s: vec![],
    };
    let set = design.moas.set(0);
    let admissible = |x: &nalgebra::DVector<f64>, v: f64| {
        (0..set.rows()).all(|r| {
            set.g_x.row(r).dot(&x.transpose()) + set.g_u[(r, 0)] * v <= set.poly.b[r] + 1e-9
        })
    };
    // At rest with u_s = 5 rad applied (the voltage row alone asks for |Nr| 5 > 11 V): the
    // reference is u_s itself, so the thesis rule (||r - v|| > ||r - u_s|| = 0) discards every
    // v != u_s and the plant keeps an input the governor knows is inadmissible.
    let u_s = 5.0;
    let mut rr = ReferenceReset::new(design.clone(), &at(0, 0.0), RgOptions::default()).unwrap();
    let x_hat = &model.a * nalgebra::DVector::<f64>::zeros(4) + &model.b * u_s;
    assert!(
        !admissible(&x_hat, u_s),
        "the case needs an inadmissible u_s"
    );
    let got = rr.compute(2, Some(&at(1, u_s)), &[u_s]);
    let Command::Input(v) = got else {
        panic!("expected an input, got {got:?}")
    };
    assert!(v[0] < u_s && admissible(&x_hat, v[0]), "v = {v:?}");
    assert_eq!(rr.diagnostics().discarded, 0);
    // With u_s admissible the thesis rule is unchanged: a v farther from r than u_s is
    // discarded during a blackout.
    let mut rr = ReferenceReset::new(design.clone(), &at(0, 0.0), RgOptions::default()).unwrap();
    let small = 0.05;
    let x1 = (&model.b * small).column(0).into_owned();
    assert!(admissible(&x1, small));
    assert!(matches!(
        rr.compute(2, Some(&at(1, small)), &[small]),
        Command::Input(_)
    ));
}

/// The linear Segway at 5 ms under one of the two inner loops (dlqr on the re-sampled A.2
/// model, or the printed A.2 K used as it is) and one of the two W (scaled to 5 ms, or the
/// 10 ms bound per step): the 5 ms design variants docs/rg-design.md compares.
fn variant(printed_k: bool, scaled_w: bool) -> plant::LinearModel {
    use nalgebra::DMatrix;
    use plant::builtin::{SEGWAY_BW, SEGWAY_K, SEGWAY_NR, segway_inner_loop, segway_open_loop};
    let (a_ol, b_ol) = segway_open_loop(PERIOD).unwrap();
    let (k, nr) = if printed_k {
        (
            DMatrix::from_row_slice(1, 4, &SEGWAY_K),
            DMatrix::from_element(1, 1, SEGWAY_NR),
        )
    } else {
        segway_inner_loop(PERIOD).unwrap()
    };
    let (a, b) = plant::lqr::prestabilize(&a_ol, &b_ol, &k, &nr).unwrap();
    let base = plant::builtin::model("segway", plant::Loop::PreStabilized, Some(PERIOD)).unwrap();
    let mut c = DMatrix::<f64>::zeros(2, 4);
    c[(0, 1)] = 1.0;
    c.set_row(1, &(-&k).row(0));
    let scale = if scaled_w { PERIOD / 0.01 } else { 1.0 };
    plant::LinearModel {
        name: "segway".into(),
        a,
        b,
        c,
        d: DMatrix::from_row_slice(2, 1, &[0.0, nr[(0, 0)]]),
        bw: DMatrix::from_iterator(4, 1, SEGWAY_BW.iter().map(|w| w * scale)),
        ..base
    }
}

fn toml_of(m: &plant::LinearModel, what: &str) -> String {
    let rows = |x: &nalgebra::DMatrix<f64>| {
        let r: Vec<String> = x
            .row_iter()
            .map(|r| {
                let v: Vec<String> = r.iter().map(|v| format!("{v:?}")).collect();
                format!("[{}]", v.join(", "))
            })
            .collect();
        format!("[{}]", r.join(", "))
    };
    let h: Vec<String> = m.h_rhs.iter().map(|v| format!("{v:?}")).collect();
    format!(
        "# {what}\n# Generated by tests/tests/it/rg_nonlinear.rs (the test checks it), see docs/rg-design.md.\nname = \"segway\"\nperiod = {:?}\nA = {}\nB = {}\nC = {}\nD = {}\nH = {}\nh = [{}]\nBw = {}\nC_out = {}\noutput_names = [\"tilt [rad]\", \"motor voltage [V]\"]\nstate_names = [\"wheel angle [rad]\", \"tilt [rad]\", \"wheel rate [rad/s]\", \"tilt rate [rad/s]\"]\nQ = [10.0, 1000.0, 1.0, 1.0]\nR = [1.0]\n",
        m.period,
        rows(&m.a),
        rows(&m.b),
        rows(&m.c),
        rows(&m.d),
        rows(&m.h),
        h.join(", "),
        rows(&m.bw),
        rows(&m.c_out),
    )
}

#[test]
fn the_5ms_variant_model_files_are_the_designs_they_name() {
    let dir = format!("{}/../docs/models", env!("CARGO_MANIFEST_DIR"));
    let default =
        plant::builtin::model("segway", plant::Loop::PreStabilized, Some(PERIOD)).unwrap();
    // The builtin is the dlqr inner loop with W scaled: the variant (false, true).
    let same = variant(false, true);
    assert_eq!(
        (&same.a, &same.b, &same.c, &same.d, &same.bw),
        (&default.a, &default.b, &default.c, &default.d, &default.bw)
    );
    let mut stale = Vec::new();
    for (file, printed_k, scaled_w, what) in [
        (
            "segway-5ms-printed-k.toml",
            true,
            true,
            "The linear Segway at 5 ms with the printed A.2 K (10 ms gains used at 5 ms), W scaled to 5 ms.",
        ),
        (
            "segway-5ms-unscaled-w.toml",
            false,
            false,
            "The linear Segway at 5 ms with the dlqr inner loop, W the 10 ms bound per step (not scaled).",
        ),
        (
            "segway-5ms-printed-k-unscaled-w.toml",
            true,
            false,
            "The linear Segway at 5 ms with the printed A.2 K and W the 10 ms bound per step.",
        ),
    ] {
        let want = variant(printed_k, scaled_w);
        let text = toml_of(&want, what);
        let path = format!("{dir}/{file}");
        match plant::file::read(std::path::Path::new(&path)) {
            Ok(got)
                if (&got.a, &got.b, &got.c, &got.d, &got.bw, &got.h_rhs)
                    == (&want.a, &want.b, &want.c, &want.d, &want.bw, &want.h_rhs) => {}
            _ => stale.push(format!("--- {path}\n{text}")),
        }
    }
    assert!(
        stale.is_empty(),
        "model files to regenerate:\n{}",
        stale.join("\n")
    );
}
