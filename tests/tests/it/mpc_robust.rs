//! `mpc-tracking-robust` (tube-based MPC for Tracking, `governor::mpc::robust`) closed loop on
//! the linear open-loop Segway with disturbances in W, at 10 ms and 5 ms.
//!
//! The same engine and forced arrivals as `mpc_closed_loop.rs`. At every step: the true output
//! within the true limits, the error x - z within the tube (|row of H (C + D K) e| <= τ, Lemma A),
//! ẑ = z whenever Θ_t = 1 (Lemma 4.1 on the nominal state), and no infeasible solve. By default
//! each sweep runs a bounded part; `SAFELOOP_FULL=1` runs the counts of issue 17.

use std::sync::{Arc, OnceLock};

use actuator::TubeActuator;
use governor::Controller;
use governor::mpc::robust::{RobustDesign, RobustMpc};
use governor::mpc::{MpcDesign, MpcTracking, Terminal};
use governor::reference::{Reference, ReferenceMap};
use nalgebra::DVector;
use netem::channel::{ChannelSpec, Link};
use plant::disturbance::{Disturbance, DisturbanceMode};
use plant::{LinearModel, LinearPlant, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safeloop::sim::{
    ControllerOptions, DesignCache, Engine, Forced, Forkable, MpcWeights, Parts, SimConfig,
};
use safeloop_tests::{PatternLoop, every_pattern_pair};
use wire::Downlink;

fn full() -> bool {
    std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1")
}

fn segway(period: f64) -> LinearModel {
    plant::builtin::model("segway", Loop::OpenLoop, Some(period)).unwrap()
}

/// One design cache for every test here, so that the sim-path test reuses the designs.
fn cache() -> &'static DesignCache {
    static C: OnceLock<DesignCache> = OnceLock::new();
    C.get_or_init(DesignCache::new)
}

/// The settings `safeloop sim` uses for the Segway with `--horizon 20`.
fn settings() -> ControllerOptions {
    ControllerOptions {
        horizon: 20,
        weights: Some(MpcWeights::segway()),
        ..ControllerOptions::default()
    }
}

/// The N = 20 tube design at 10 ms and 5 ms, built once each.
fn robust(period: f64) -> Arc<RobustDesign> {
    static D10: OnceLock<Arc<RobustDesign>> = OnceLock::new();
    static D5: OnceLock<Arc<RobustDesign>> = OnceLock::new();
    let cell = if period > 0.0075 { &D10 } else { &D5 };
    cell.get_or_init(|| {
        let t = std::time::Instant::now();
        let d = cache().mpc_robust(&segway(period), &settings()).unwrap();
        println!(
            "tube design at T = {period} s: {:.1} s",
            t.elapsed().as_secs_f64()
        );
        d
    })
    .clone()
}

/// The nominal N = 20 design at 10 ms (for the contrast and the price).
fn nominal10() -> Arc<MpcDesign> {
    static D: OnceLock<Arc<MpcDesign>> = OnceLock::new();
    D.get_or_init(|| {
        cache()
            .mpc(&segway(0.01), &settings(), Terminal::Moas)
            .unwrap()
    })
    .clone()
}

/// The loop around either controller: the tube pair or the nominal pair (for the contrast).
struct Tube {
    engine: Engine,
    model: Arc<LinearModel>,
    /// |H (C + D K) e| per row, and τ (empty for the nominal pair).
    rows: nalgebra::DMatrix<f64>,
    tau: DVector<f64>,
    worst_excess: f64,
    worst_tube: f64,
    lemma_error: f64,
    consistent_steps: u64,
    position: Vec<f64>,
}

impl Clone for Tube {
    fn clone(&self) -> Self {
        Tube {
            engine: self.engine.fork().expect("the loop forks"),
            model: self.model.clone(),
            rows: self.rows.clone(),
            tau: self.tau.clone(),
            worst_excess: self.worst_excess,
            worst_tube: self.worst_tube,
            lemma_error: self.lemma_error,
            consistent_steps: self.consistent_steps,
            position: self.position.clone(),
        }
    }
}

fn parts(
    model: &LinearModel,
    controller: Box<dyn Controller>,
    actuator: Box<dyn actuator::SmartActuator>,
    mode: DisturbanceMode,
    seed: u64,
    r: f64,
) -> Parts {
    let perfect = |link| ChannelSpec::Perfect.build(link, 0, model.period).unwrap();
    Parts {
        plant: Box::new(LinearPlant::new(model.clone(), DVector::zeros(4))),
        controller,
        actuator,
        uplink: perfect(Link::Uplink),
        downlink: perfect(Link::Downlink),
        disturbance: Disturbance::new(mode, model.bw.clone(), seed),
        reference: Reference::Const { value: vec![r] },
        reference_map: ReferenceMap::Identity,
        x0: vec![0.0; 4],
        u0: vec![0.0],
        steps: u64::MAX / 2,
        seed,
    }
}

fn rest() -> Downlink {
    Downlink {
        step: 0,
        x: vec![0.0; 4],
        u: vec![0.0],
        s: vec![],
    }
}

impl PatternLoop for Tube {
    fn step(&mut self, gamma_prev: bool, theta: bool) {
        Tube::step(self, gamma_prev, theta);
    }
    fn worst_excess(&self) -> f64 {
        self.worst_excess
    }
}

impl Tube {
    fn new(d: &Arc<RobustDesign>, mode: DisturbanceMode, seed: u64, r: f64) -> Self {
        let model = Arc::new(d.model.clone());
        let act = TubeActuator::new(
            d.nominal.gain_rows(),
            d.ancillary_rows(),
            d.a_rows(),
            d.b_rows(),
            &[0.0; 4],
            vec![0.0],
        )
        .unwrap();
        let ctrl = RobustMpc::new(d.clone(), &rest()).unwrap();
        let p = parts(&model, Box::new(ctrl), Box::new(act), mode, seed, r);
        let rows = &model.h * (&model.c + &model.d * &d.ancillary);
        Self::around(Engine::new(p).unwrap(), model, rows, d.tightening.clone())
    }

    /// The nominal MPC for Tracking on the same plant and disturbance (no tube).
    fn nominal(d: &Arc<MpcDesign>, model: &LinearModel, mode: DisturbanceMode, seed: u64) -> Self {
        let act = actuator::MpcActuator::new(d.gain_rows(), &[0.0; 4], vec![0.0]).unwrap();
        let ctrl = MpcTracking::new(d.clone(), &rest()).unwrap();
        let p = parts(
            model,
            Box::new(Forkable(ctrl)),
            Box::new(Forkable(act)),
            mode,
            seed,
            1.0,
        );
        let model = Arc::new(model.clone());
        Self::around(
            Engine::new(p).unwrap(),
            model,
            nalgebra::DMatrix::zeros(0, 4),
            DVector::zeros(0),
        )
    }

    fn around(
        engine: Engine,
        model: Arc<LinearModel>,
        rows: nalgebra::DMatrix<f64>,
        tau: DVector<f64>,
    ) -> Self {
        Tube {
            engine,
            model,
            rows,
            tau,
            worst_excess: f64::NEG_INFINITY,
            worst_tube: f64::NEG_INFINITY,
            lemma_error: 0.0,
            consistent_steps: 0,
            position: vec![0.0],
        }
    }

    fn ctrl(&self) -> &RobustMpc {
        self.engine
            .controller()
            .and_then(|c| c.as_any())
            .and_then(|a| a.downcast_ref::<RobustMpc>())
            .expect("a tube MPC")
    }

    fn act(&self) -> &TubeActuator {
        self.engine
            .actuator()
            .as_any()
            .and_then(|a| a.downcast_ref::<TubeActuator>())
            .expect("a tube actuator")
    }

    fn forced(&mut self, gamma_prev: bool, theta: bool, compute: bool) {
        let rec = self
            .engine
            .step_forced(Forced {
                gamma_prev,
                theta,
                w: None,
                compute,
            })
            .unwrap()
            .unwrap();
        let y = DVector::from_column_slice(&rec.y);
        // Unclamped H y - h: how close to its limits the loop runs, not only whether it crossed.
        let raw = (&self.model.h * &y - &self.model.h_rhs).max();
        self.worst_excess = self.worst_excess.max(raw);
        let x = DVector::from_column_slice(&rec.x);
        self.position.push(x[0]);
        if self.tau.is_empty() {
            return;
        }
        // Lemma A: the deviation from the nominal state stays in F∞ along every row.
        let z = DVector::from_column_slice(self.act().nominal_state());
        let dev = (&self.rows * (&x - &z)).abs() - &self.tau;
        self.worst_tube = self.worst_tube.max(dev.max());
        if compute && self.act().nominal().consistent() {
            self.consistent_steps += 1;
            let err = (self.ctrl().estimate() - &z).amax() / z.amax().max(1.0);
            self.lemma_error = self.lemma_error.max(err);
        }
    }

    fn step(&mut self, gamma_prev: bool, theta: bool) {
        self.forced(gamma_prev, theta, true);
    }

    fn dark(&mut self, steps: usize) {
        for _ in 0..steps {
            self.forced(false, false, false);
        }
    }

    fn assert_sound(&self, label: &str) {
        assert!(
            self.worst_excess <= 1e-9,
            "{label}: constraint violated by {:e}",
            self.worst_excess
        );
        assert!(
            self.worst_tube <= 1e-9,
            "{label}: x - z left the tube by {:e}",
            self.worst_tube
        );
        let d = self.ctrl().diagnostics();
        assert_eq!(
            (d.infeasible, d.solver_failures),
            (0, 0),
            "{label}: recursive feasibility lost: {d:?}"
        );
        assert!(
            self.lemma_error <= 1e-9,
            "{label}: Lemma 4.1 fails on z: {:e}",
            self.lemma_error
        );
    }
}

const MODES: [DisturbanceMode; 2] = [DisturbanceMode::Vertices, DisturbanceMode::Uniform];
const PERIODS: [f64; 2] = [0.01, 0.005];

#[test]
fn the_nominal_design_violates_where_the_tube_does_not() {
    // The contrast that gives the other tests their teeth: the nominal MPC for Tracking on the
    // same plant, channel and vertex disturbances leaves its limits.
    let model = segway(0.01);
    let nominal = nominal10();
    let d = robust(0.01);
    let (violated, tube_worst): (usize, f64) = (0..4u64)
        .into_par_iter()
        .map(|seed| {
            let mut a = Tube::nominal(&nominal, &model, DisturbanceMode::Vertices, seed);
            let mut b = Tube::new(&d, DisturbanceMode::Vertices, seed, 1.0);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..400 {
                let (g, th) = (rng.random_bool(0.5), rng.random_bool(0.5));
                a.step(g, th);
                b.step(g, th);
            }
            b.assert_sound(&format!("tube seed {seed}"));
            (usize::from(a.worst_excess > 1e-6), b.worst_excess)
        })
        .reduce(|| (0, f64::NEG_INFINITY), |x, y| (x.0 + y.0, x.1.max(y.1)));
    println!("nominal violated in {violated} of 4 runs; tube worst excess {tube_worst:e}");
    assert!(
        violated >= 2,
        "the nominal design stayed inside in {violated}"
    );
    // The tightening is real and leaves room: 0 < τ < h / 2 on every row.
    println!(
        "τ = {:?} against h = {:?}",
        d.tightening.as_slice(),
        d.model.h_rhs.as_slice()
    );
    for (t, h) in d.tightening.iter().zip(d.model.h_rhs.iter()) {
        assert!(*t > 0.0 && *t < 0.5 * h, "τ = {t} against h = {h}");
    }
    // The tube loop ran close to its true limits: W was not absorbed by a loose design.
    assert!(tube_worst > -0.05, "tube loop stayed {tube_worst} inside");
}

#[test]
fn safety_and_recursive_feasibility_under_iid_025_arrivals_with_disturbances() {
    let seeds: u64 = if full() { 2000 } else { 24 };
    let start = std::time::Instant::now();
    for period in PERIODS {
        let d = robust(period);
        // The same 1.2 s of transient at both periods, then 3 s dark.
        let steps = (1.2 / period).round() as usize;
        for mode in MODES {
            let (consistent, discarded): (u64, u64) = (0..seeds)
                .into_par_iter()
                .map(|seed| {
                    let mut rng = ChaCha8Rng::seed_from_u64(5000 + seed);
                    let r = [1.0, -1.0, 2.0, 0.5][seed as usize % 4];
                    let mut lp = Tube::new(&d, mode, seed, r);
                    for _ in 0..steps {
                        lp.step(rng.random_bool(0.25), rng.random_bool(0.25));
                    }
                    lp.dark(2 * steps + 60);
                    lp.assert_sound(&format!("T {period}, {mode}, seed {seed}"));
                    (lp.consistent_steps, lp.act().nominal().discarded())
                })
                .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
            println!(
                "T = {period} s, {mode}: {seeds} seeds x {steps} steps at 0.25/0.25 + dark: 0 violations, 0 infeasible, {consistent} steps with Θ=1 checked, {discarded} discarded"
            );
            assert!(discarded > 0 && consistent > seeds);
        }
    }
    println!("i.i.d. sweep: {:.1} s", start.elapsed().as_secs_f64());
}

#[test]
fn exhaustive_short_blackouts_with_disturbances_then_permanent_loss() {
    // Every uplink x downlink pattern of length L from a point of the constrained transient,
    // then both links dead: at vertex disturbances (the worst case for linear rows).
    let len: u32 = if full() { 6 } else { 4 };
    let t0 = std::time::Instant::now();
    for period in PERIODS {
        let d = robust(period);
        let warm = (0.15 / period).round() as usize;
        let mut base = Tube::new(&d, DisturbanceMode::Vertices, 3, 1.0);
        for _ in 0..warm {
            base.step(true, true);
        }
        let worst = every_pattern_pair(base, len, |lp, pat| {
            lp.dark((1.0 / period) as usize);
            lp.assert_sound(&format!("T {period}, pattern {pat:b}"));
        });
        println!(
            "T = {period} s: all {} pattern pairs of length {len}, vertex disturbances, worst excess {worst:e}",
            1u32 << (2 * len)
        );
    }
    println!("exhaustive: {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn gilbert_elliott_bursts_with_disturbances() {
    // Both links bursty (good: 0.95 arrivals, bad: 0.05; mean bursts of 10 steps), independent.
    let seeds: u64 = if full() { 500 } else { 8 };
    let start = std::time::Instant::now();
    for period in PERIODS {
        let d = robust(period);
        let steps = (3.0 / period) as usize;
        for mode in MODES {
            let longest: usize = (0..seeds)
                .into_par_iter()
                .map(|seed| {
                    let mut rng = ChaCha8Rng::seed_from_u64(9000 + seed);
                    let mut lp = Tube::new(&d, mode, seed, if seed % 2 == 0 { 1.0 } else { -1.5 });
                    let (mut bad_up, mut bad_down) = (false, false);
                    let (mut run, mut longest) = (0usize, 0usize);
                    for _ in 0..steps {
                        for bad in [&mut bad_up, &mut bad_down] {
                            let flip = if *bad { 0.1 } else { 0.02 };
                            if rng.random_bool(flip) {
                                *bad = !*bad;
                            }
                        }
                        let p = |bad: bool| if bad { 0.05 } else { 0.95 };
                        let th = rng.random_bool(p(bad_up));
                        let g = rng.random_bool(p(bad_down));
                        run = if th { 0 } else { run + 1 };
                        longest = longest.max(run);
                        lp.step(g, th);
                    }
                    lp.assert_sound(&format!("GE T {period}, {mode}, seed {seed}"));
                    longest
                })
                .max()
                .unwrap_or(0);
            println!(
                "T = {period} s, {mode}: {seeds} Gilbert-Elliott runs of {steps} steps, longest uplink blackout {longest} steps: 0 violations"
            );
            assert!(longest >= 20, "no long burst was exercised");
        }
    }
    println!(
        "Gilbert-Elliott sweep: {:.1} s",
        start.elapsed().as_secs_f64()
    );
}

/// Time for the wheel angle to enter and stay in the 2% band around the target.
fn settling_steps(position: &[f64], target: f64) -> usize {
    let band = 0.02 * target.abs();
    position
        .iter()
        .rposition(|p| (p - target).abs() > band)
        .map_or(0, |k| k + 1)
}

#[test]
fn the_price_settling_of_a_1m_step_robust_against_nominal_perfect_channel() {
    // Without disturbance, so the difference is the tightening alone.
    let model = segway(0.01);
    let nominal = nominal10();
    let d = robust(0.01);
    let mut a = Tube::nominal(&nominal, &model, DisturbanceMode::None, 0);
    let mut b = Tube::new(&d, DisturbanceMode::None, 0, 1.0);
    for _ in 0..600 {
        a.step(true, true);
        b.step(true, true);
    }
    b.assert_sound("perfect channel");
    let target = 1.0 / plant::builtin::SEGWAY_WHEEL_RADIUS;
    let (sa, sb) = (
        settling_steps(&a.position, target),
        settling_steps(&b.position, target),
    );
    println!(
        "perfect channel, N = 20, 1 m step: settling (2%) nominal {:.2} s, robust {:.2} s",
        sa as f64 * 0.01,
        sb as f64 * 0.01
    );
    assert!(sa > 0 && sb < 600, "robust never settled");
    // A tighter tilt limit cannot make the step faster.
    assert!(sb >= sa, "robust {sb} faster than nominal {sa}");
}

fn sim(plant: &str, channel: &str, mode: DisturbanceMode) -> SimConfig {
    let mut cfg = SimConfig::new(
        plant,
        "mpc-tracking-robust".parse().unwrap(),
        "step:1".parse().unwrap(),
        channel.parse().unwrap(),
    );
    cfg.period = Some(0.005);
    cfg.duration = 8.0;
    cfg.disturbance = mode;
    cfg.options = ControllerOptions {
        horizon: 20,
        ..ControllerOptions::default()
    };
    cfg
}

fn bad_trace() -> String {
    format!("trace:{}/../traces/bad.trace", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_price_on_the_bad_trace_and_the_nonlinear_segway_through_the_catalogue() {
    // Through `safeloop sim`'s path (catalogue, design cache, engine): the bad trace at 5 ms.
    robust(0.005);
    let run = |cfg: SimConfig, seed: u64| {
        let (info, stats, _) = cfg.run_one_with(seed, false, cache(), None).unwrap();
        safeloop::sim::Summary::new(&info, seed, std::slice::from_ref(&stats))
    };
    let tilt = |s: &safeloop::sim::Summary| s.outputs[0].max_abs;
    let trace = bad_trace();
    let robust_none = run(sim("segway", &trace, DisturbanceMode::None), 1);
    let disturbed = run(sim("segway", &trace, DisturbanceMode::Vertices), 1);
    println!(
        "bad trace, 1 m step, N = 20: settling robust {:?} s, robust with w at the vertices of W {:?} s ({} violations, max |tilt| {:.4})",
        robust_none.settling_time_s,
        disturbed.settling_time_s,
        disturbed.violations,
        tilt(&disturbed)
    );
    if full() {
        let mut nominal = sim("segway", &trace, DisturbanceMode::None);
        nominal.controller = "mpc-tracking".parse().unwrap();
        let nominal = run(nominal, 1);
        println!(
            "bad trace, 1 m step, N = 20: settling nominal {:?} s",
            nominal.settling_time_s
        );
    }
    assert_eq!(robust_none.violations + disturbed.violations, 0);
    assert!(robust_none.settling_time_s.is_some() && disturbed.settling_time_s.is_some());
    // The nonlinear Segway: model error and sensor noise are outside the proof; the margin
    // left on each output is the measurement.
    let seeds = if full() { 8 } else { 1 };
    for seed in 1..=seeds {
        let s = run(sim("segway-nonlinear", &trace, DisturbanceMode::None), seed);
        println!(
            "segway-nonlinear, robust, bad trace, seed {seed}: {} violations, max |tilt| {:.4} (limit 0.1), max |voltage| {:.3} (limit 11), settling {:?} s, fallen {}",
            s.violations,
            tilt(&s),
            s.outputs[1].max_abs,
            s.settling_time_s,
            s.fallen
        );
        assert_eq!((s.violations, s.fallen), (0, 0), "seed {seed}");
    }
}
