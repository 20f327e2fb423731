//! MPC for Tracking over lossy links, closed loop on the linear open-loop Segway (thesis ch. 4).
//!
//! The loop is the simulator's engine (the daemons' state machines on a virtual clock), stepped
//! with imposed arrival patterns, looked into (the controller's estimate, the actuator's Θ_t)
//! and forked at branch points. Timing as in docs/architecture.md: the controller computes step
//! t from the downlink of t-1 if it arrived; the actuator applies U_t if it arrived.
//!
//! Solves dominate the run time; with the dense active-set solver the full 2,000-seed sweep
//! takes ~13 s on 2 cores, so it is the default (`SAFELOOP_MPC_SEEDS` changes it).

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use actuator::{Monitor, MpcActuator, SmartActuator};
use governor::Controller;
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, Terminal};
use governor::reference::{Reference, ReferenceMap};
use nalgebra::DVector;
use netem::channel::{ChannelSpec, Link};
use plant::disturbance::{Disturbance, DisturbanceMode};
use plant::{LinearModel, LinearPlant, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safeloop::sim::{Engine, Forced, Forkable, Parts};
use safeloop_tests::{PatternLoop, every_pattern_pair};
use wire::Downlink;

fn segway() -> LinearModel {
    plant::builtin::model("segway", Loop::OpenLoop, None).unwrap()
}

fn design(horizon: usize, terminal: Terminal, deadline: Option<Duration>) -> Arc<MpcDesign> {
    MpcDesign::new(
        &segway(),
        &MpcOptions {
            horizon,
            terminal,
            deadline,
            ..MpcOptions::segway()
        },
    )
    .unwrap()
}

/// The N = 50 Õ∞ design of thesis sec. 4.6, built once (its terminal set takes seconds).
fn moas50() -> Arc<MpcDesign> {
    static D: OnceLock<Arc<MpcDesign>> = OnceLock::new();
    D.get_or_init(|| design(50, Terminal::Moas, None)).clone()
}

/// A shorter-horizon Õ∞ design for the large sweeps (same guarantees, cheaper solves).
fn moas20() -> Arc<MpcDesign> {
    static D: OnceLock<Arc<MpcDesign>> = OnceLock::new();
    D.get_or_init(|| design(20, Terminal::Moas, None)).clone()
}

/// The simulator's engine around an MPC for Tracking and its actuator, stepped with imposed
/// arrivals, forked at branch points, and looked into (the estimate, Θ_t).
struct Mpc {
    engine: Engine,
    model: Arc<LinearModel>,
    /// True state after the last step.
    x: DVector<f64>,
    worst_excess: f64,
    /// Steps with Θ_t = 1, each checked against Lemma 4.1.
    consistent_steps: u64,
    /// Largest |x_t - x̂_{t|t-1}| over the steps with Θ_t = 1.
    lemma_error: f64,
    /// Wheel-angle trajectory (for the settling comparison).
    position: Vec<f64>,
}

impl Clone for Mpc {
    fn clone(&self) -> Self {
        Mpc {
            engine: self.engine.fork().expect("the MPC loop forks"),
            model: self.model.clone(),
            x: self.x.clone(),
            worst_excess: self.worst_excess,
            consistent_steps: self.consistent_steps,
            lemma_error: self.lemma_error,
            position: self.position.clone(),
        }
    }
}

impl PatternLoop for Mpc {
    fn step(&mut self, gamma_prev: bool, theta: bool) {
        Mpc::step(self, gamma_prev, theta);
    }
    fn worst_excess(&self) -> f64 {
        self.worst_excess
    }
}

impl Mpc {
    fn at_rest(design: Arc<MpcDesign>, r: f64) -> Self {
        let model = Arc::new(segway());
        let last = Downlink {
            step: 0,
            x: vec![0.0; 4],
            u: vec![0.0],
            s: vec![0.0],
        };
        // With its admissibility monitor, which must refuse none of the sequences.
        let monitor = Monitor::new(&governor::monitor::mpc_set(&design).unwrap()).unwrap();
        let act =
            MpcActuator::monitored(design.gain_rows(), &last.x, last.u.clone(), Some(monitor))
                .unwrap();
        let ctrl = MpcTracking::new(design, &last).unwrap();
        let perfect = |link| ChannelSpec::Perfect.build(link, 0, model.period).unwrap();
        let parts = Parts {
            plant: Box::new(LinearPlant::new((*model).clone(), DVector::zeros(4))),
            controller: Box::new(Forkable(ctrl)),
            actuator: Box::new(Forkable(act)),
            uplink: perfect(Link::Uplink),
            downlink: perfect(Link::Downlink),
            disturbance: Disturbance::new(DisturbanceMode::None, model.bw.clone(), 0),
            reference: Reference::Const { value: vec![r] },
            reference_map: ReferenceMap::Identity,
            x0: vec![0.0; 4],
            u0: vec![0.0],
            steps: u64::MAX / 2,
            seed: 0,
        };
        Self {
            engine: Engine::new(parts).unwrap(),
            model,
            x: DVector::zeros(4),
            worst_excess: f64::NEG_INFINITY,
            consistent_steps: 0,
            lemma_error: 0.0,
            position: vec![0.0],
        }
    }

    /// The controller inside the engine.
    fn ctrl(&self) -> &MpcTracking {
        self.engine
            .controller()
            .and_then(|c| c.as_any())
            .and_then(|a| a.downcast_ref::<MpcTracking>())
            .expect("an MPC for Tracking")
    }

    /// The actuator inside the engine.
    fn act(&self) -> &MpcActuator {
        self.engine
            .actuator()
            .as_any()
            .and_then(|a| a.downcast_ref::<MpcActuator>())
            .expect("an MPC actuator")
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
        if compute && self.act().consistent() {
            self.consistent_steps += 1;
            let x = DVector::from_column_slice(&rec.x);
            let err = (self.ctrl().estimate() - &x).amax() / x.amax().max(1.0);
            self.lemma_error = self.lemma_error.max(err);
        }
        let y = DVector::from_column_slice(&rec.y);
        self.worst_excess = self.worst_excess.max(self.model.excess(&y).max());
        self.x = DVector::from_vec(self.engine.true_state());
        self.position.push(self.x[0]);
    }

    /// One step; `gamma_prev`: the downlink of t-1 reaches the controller; `theta`: U_t reaches
    /// the actuator. Lemma 4.1 is checked at every step with Θ_t = 1.
    fn step(&mut self, gamma_prev: bool, theta: bool) {
        self.forced(gamma_prev, theta, true);
    }

    /// Steps without a controller call: both links dark forever, so its output cannot matter.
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
        assert_eq!(
            self.act().inadmissible(),
            0,
            "{label}: the monitor refused a sequence"
        );
        let d = self.ctrl().diagnostics();
        assert_eq!(
            (d.infeasible, d.solver_failures),
            (0, 0),
            "{label}: recursive feasibility lost: {d:?}"
        );
        assert!(
            self.lemma_error <= 1e-9,
            "{label}: Lemma 4.1 fails: |x - x̂| = {:e}",
            self.lemma_error
        );
    }
}

#[test]
fn lemma_4_1_estimate_equals_state_whenever_theta_is_one_random_patterns() {
    let d = moas20();
    let cases: Vec<(u64, f64, f64)> = (0..24)
        .map(|k| {
            let p = [
                (0.25, 0.25),
                (0.5, 0.5),
                (0.9, 0.9),
                (0.9, 0.2),
                (0.2, 0.9),
                (0.6, 0.3),
            ];
            let (pu, pd) = p[k as usize % p.len()];
            (k, pu, pd)
        })
        .collect();
    let checked: u64 = cases
        .par_iter()
        .map(|&(seed, pu, pd)| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut lp = Mpc::at_rest(d.clone(), if seed % 2 == 0 { 1.0 } else { -0.6 });
            for _ in 0..250 {
                let g = rng.random_bool(pd);
                let th = rng.random_bool(pu);
                lp.step(g, th);
            }
            lp.assert_sound(&format!("seed {seed}, up {pu}, down {pd}"));
            lp.consistent_steps
        })
        .sum();
    assert!(checked > 1000, "only {checked} steps with Θ_t = 1");
}

#[test]
fn lemma_4_1_under_adversarial_patterns() {
    let d = moas20();
    // (uplink, downlink) as functions of t: patterns that try to make a stale sequence look
    // fresh (uplink back exactly when the downlink is gone, alternations, long bursts).
    type Pattern = fn(u64) -> (bool, bool);
    let patterns: [(&str, Pattern); 7] = [
        ("alternate in phase", |t| (t % 2 == 0, t % 2 == 0)),
        ("alternate out of phase", |t| (t % 2 == 0, t % 2 == 1)),
        ("uplink every 3rd, downlink every 2nd", |t| {
            (t % 3 == 0, t % 2 == 0)
        }),
        ("downlink dark 40, uplink perfect", |t| (true, t % 50 >= 40)),
        ("uplink dark 40, downlink perfect", |t| (t % 50 >= 40, true)),
        ("one uplink loss inside each downlink gap", |t| {
            (t % 7 != 3, t % 7 == 0)
        }),
        ("bursts of both, shifted", |t| {
            ((t / 9) % 2 == 0, ((t + 4) / 11) % 2 == 0)
        }),
    ];
    for (name, pat) in patterns {
        let mut lp = Mpc::at_rest(d.clone(), 1.0);
        for t in 1..=300u64 {
            let (up, down_prev) = pat(t);
            lp.step(down_prev, up);
        }
        lp.assert_sound(name);
        if name == "alternate out of phase" {
            // γ_{t-1} θ_t = 0 always (Assumption 4.1 item 5 fails): every sequence is built on
            // an estimate the actuator cannot confirm, so all are discarded and the plant rests.
            assert_eq!(lp.consistent_steps, 0, "{name}");
            assert!(lp.x.amax() < 1e-9, "{name}: moved to {}", lp.x);
            continue;
        }
        assert!(
            lp.consistent_steps > 10,
            "{name}: Θ_t = 1 only {} times",
            lp.consistent_steps
        );
        if name.starts_with("one uplink loss") || name.starts_with("uplink every") {
            assert!(
                lp.act().discarded() > 0,
                "{name}: the mismatch test was never exercised"
            );
        }
    }
}

fn seeds() -> u64 {
    std::env::var("SAFELOOP_MPC_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000)
}

#[test]
fn safety_and_recursive_feasibility_under_iid_025_arrivals_many_seeds() {
    let d = moas20();
    let n = seeds();
    let start = std::time::Instant::now();
    let (consistent, discarded): (u64, u64) = (0..n)
        .into_par_iter()
        .map(|seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
            // Steps forward and back, so the transient keeps hitting the tilt limit.
            let r = [1.0, -1.0, 2.0, 0.5][seed as usize % 4];
            let mut lp = Mpc::at_rest(d.clone(), r);
            for _ in 0..120 {
                let g = rng.random_bool(0.25);
                let th = rng.random_bool(0.25);
                lp.step(g, th);
            }
            // Then the links die for good: the actuator must stay safe on its own.
            lp.dark(300);
            lp.assert_sound(&format!("seed {seed}"));
            (lp.consistent_steps, lp.act().discarded())
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    println!(
        "{n} seeds x 120 steps at 0.25/0.25 + 300 dark steps: 0 violations, 0 infeasible, {consistent} steps with Θ=1 checked, {discarded} sequences discarded, {:.1} s",
        start.elapsed().as_secs_f64()
    );
    assert!(discarded > 0);
}

/// A state along the constrained transient of a 1 m step (tilt near its limit).
fn transient_start(d: &Arc<MpcDesign>, steps: usize) -> Mpc {
    let mut lp = Mpc::at_rest(d.clone(), 1.0);
    for _ in 0..steps {
        lp.step(true, true);
    }
    lp
}

#[test]
fn exhaustive_short_blackouts_then_permanent_loss() {
    // Every uplink x downlink pattern of length L, from two points of the transient (L = 6 and
    // L = 5); afterwards both links are dead forever and the actuator's fallback must keep the
    // plant safe. A shorter pattern followed by the permanent loss is one of these, so this
    // covers every pattern of length <= L.
    let d = moas20();
    for (warm, len) in [(15usize, 6u32), (40, 5)] {
        let worst = every_pattern_pair(transient_start(&d, warm), len, |lp, pat| {
            lp.dark(400);
            lp.assert_sound(&format!("warm {warm}, pattern {pat:b}"));
        });
        println!(
            "warm {warm}: all {} pattern pairs of length {len}, worst excess {worst:e}",
            1u32 << (2 * len)
        );
    }
}

#[test]
fn exhaustive_short_blackouts_then_recovery() {
    // Every pattern of length 4 on both links (256), then a perfect channel: stale sequences
    // must be discarded and the loop must recover without violation or infeasibility.
    let d = moas20();
    every_pattern_pair(transient_start(&d, 20), 4, |lp, pat| {
        for _ in 0..30 {
            lp.step(true, true);
        }
        lp.assert_sound(&format!("pattern {pat:08b}"));
    });
}

/// Time for the wheel angle to enter and stay in the 2% band around the target.
fn settling_steps(position: &[f64], target: f64) -> usize {
    let band = 0.02 * target.abs();
    position
        .iter()
        .rposition(|p| (p - target).abs() > band)
        .map_or(0, |k| k + 1)
}

/// Settling steps (Õ∞, x̄) and wheel angle at 2 s (Õ∞, x̄).
type Outcome = (usize, usize, f64, f64);

#[test]
fn thesis_4_6_larger_terminal_set_reaches_the_reference_faster() {
    // Arrival 0.25 on both links, 1 m step: S = Õ∞ with N = 50 against x(N) = x̄ with N = 100.
    let moas = moas50();
    let ss = design(100, Terminal::SteadyState, None);
    let target = 1.0 / 0.034;
    let runs = 8u64;
    let results: Vec<Outcome> = (0..runs)
        .into_par_iter()
        .map(|seed| {
            let mut out = Vec::new();
            for d in [&moas, &ss] {
                let mut rng = ChaCha8Rng::seed_from_u64(77 + seed);
                let mut lp = Mpc::at_rest(d.clone(), 1.0);
                for _ in 0..600 {
                    let g = rng.random_bool(0.25);
                    let th = rng.random_bool(0.25);
                    lp.step(g, th);
                }
                lp.assert_sound("4.6");
                // Position after 2 s: how far along the robot is.
                out.push((settling_steps(&lp.position, target), lp.position[200]));
            }
            (out[0].0, out[1].0, out[0].1, out[1].1)
        })
        .collect();
    let mean =
        |f: &dyn Fn(&Outcome) -> f64| results.iter().map(f).sum::<f64>() / results.len() as f64;
    let (m_settle, s_settle) = (mean(&|r| r.0 as f64 * 0.01), mean(&|r| r.1 as f64 * 0.01));
    let (m_pos, s_pos) = (mean(&|r| r.2 * 0.034), mean(&|r| r.3 * 0.034));
    println!(
        "4.6 over {runs} seeds: settling (2%) Õ∞ N=50 {m_settle:.2} s vs x(N)=x̄ N=100 {s_settle:.2} s; position at 2 s {m_pos:.3} m vs {s_pos:.3} m; per seed {results:?}"
    );
    assert!(m_pos > s_pos, "Õ∞ N=50 is not ahead at 2 s");
    assert!(m_settle < s_settle, "Õ∞ N=50 does not settle faster");
}

#[test]
fn deadline_misses_are_lost_packets_and_keep_the_guarantees() {
    // A deadline of 0 drops every solution; a deadline near the median drops about half, at
    // random (wall-clock dependent): whatever is dropped, nothing may break.
    let base = design(20, Terminal::Moas, None);
    let mut probe = Mpc::at_rest(base.clone(), 1.0);
    for _ in 0..60 {
        probe.step(true, true);
    }
    let mut times = probe.ctrl().stats().solve_times.clone();
    times.sort_by(f64::total_cmp);
    let median = Duration::from_secs_f64(times[times.len() / 2]);
    for (label, deadline) in [("zero", Duration::ZERO), ("median", median)] {
        let d = design(20, Terminal::Moas, Some(deadline));
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut lp = Mpc::at_rest(d, 1.0);
        for _ in 0..300 {
            let g = rng.random_bool(0.6);
            let th = rng.random_bool(0.6);
            lp.step(g, th);
        }
        lp.dark(200);
        lp.assert_sound(label);
        let s = lp.ctrl().stats();
        println!(
            "deadline {label} ({deadline:?}): {} of {} solves missed",
            s.deadline_misses, s.solves
        );
        assert!(s.deadline_misses > 0, "{label}: no miss exercised");
        if label == "zero" {
            assert_eq!(s.deadline_misses, s.solves);
            // Nothing was ever sent: the actuator held the initial steady state.
            assert!(lp.x.amax() < 1e-9);
        }
    }
}
