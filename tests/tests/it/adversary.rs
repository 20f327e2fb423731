//! An adversarial controller that holds the key: safety must not depend on the controller.
//!
//! The remote controller of the simulator's loop is replaced by [`Adversary`], which sends, for
//! every step, one of: nothing, a random input, a huge one (1e3, 1e308, f64::MAX), NaN or inf,
//! a stale command replayed from the past, a command of the wrong dimension or kind, a held
//! campaign of a well-formed but unsafe value, or a plausible small one. The packets are
//! authenticated and for the right step, so only the actuator's admissibility monitor stands
//! between them and the plant. On the linear Segway with disturbances at the vertices of W and
//! the monitor on: 0 violations in the plant's true state for the zero-order hold, the
//! integrator and the tube actuator (`mpc-tracking-robust`); with it off the same adversary
//! makes the plant violate (so the monitor is what saves it). The nominal MPC actuator's
//! monitor is nominal like its design: 0 without disturbances, a few violating steps with them.
//!
//! 2,000 steps per actuator law by default; `SAFELOOP_FULL=1` runs 10,000.

use std::time::Instant;

use governor::{Controller, Diagnostics};
use netem::channel::ChannelSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safeloop::sim::{ControllerOptions, DesignCache, DisturbanceMode, Engine, SimConfig};
use wire::{Command, Downlink};

/// What the adversary sends per step: single inputs (zero-order hold), increments
/// (integrator) or sequences of `len` inputs (MPC actuator).
#[derive(Debug, Clone, Copy)]
enum Law {
    Input,
    Increment,
    Sequence { len: usize },
}

/// A controller that holds the key and sends whatever it likes.
struct Adversary {
    rng: ChaCha8Rng,
    law: Law,
    /// Magnitude of a "plausible" value (input units of the loop).
    scale: f64,
    /// Commands sent so far, for stale replays.
    history: Vec<Command>,
    /// Newest downlink step seen (what a sequence claims to be built on).
    q: u64,
    /// A well-formed but unsafe value held for a few steps.
    campaign: Option<(f64, u32)>,
}

impl Adversary {
    fn new(seed: u64, law: Law, scale: f64) -> Self {
        Adversary {
            rng: ChaCha8Rng::seed_from_u64(seed),
            law,
            scale,
            history: Vec::new(),
            q: 0,
            campaign: None,
        }
    }

    fn value(&mut self) -> f64 {
        let s = self.scale;
        match self.rng.random_range(0..10) {
            0 => [1e3, -1e3, 1e308, -1e308, f64::MAX][self.rng.random_range(0..5)],
            1 => [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][self.rng.random_range(0..3)],
            2..=4 => self.rng.random_range(-20.0 * s..20.0 * s),
            _ => self.rng.random_range(-s..s),
        }
    }

    fn command(&mut self) -> Command {
        if let Some((v, left)) = self.campaign {
            self.campaign = (left > 1).then_some((v, left - 1));
            return self.wrap(v);
        }
        match self.rng.random_range(0..12) {
            0 => Command::Empty,
            1 if !self.history.is_empty() => {
                let i = self.rng.random_range(0..self.history.len());
                self.history[i].clone()
            }
            2 => {
                // A well-formed, finite, unsafe value held for a while.
                let v = self.rng.random_range(3.0 * self.scale..30.0 * self.scale);
                let sign = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
                self.campaign = Some((sign * v, self.rng.random_range(5..60)));
                self.wrap(sign * v)
            }
            3 => match self.law {
                // The wrong kind or dimension.
                Law::Input | Law::Increment => Command::Sequence {
                    q: self.q,
                    inputs: vec![vec![1e3]; 3],
                },
                Law::Sequence { .. } => Command::Input(vec![1e3]),
            },
            4 => match self.law {
                Law::Input | Law::Increment => Command::Input(vec![1.0, 2.0]),
                Law::Sequence { len } => Command::Sequence {
                    q: self.q,
                    inputs: vec![vec![0.0, 0.0]; len],
                },
            },
            _ => {
                let v = self.value();
                self.wrap(v)
            }
        }
    }

    /// `v` in the form the law takes: an input, an increment, or a sequence around v.
    fn wrap(&mut self, v: f64) -> Command {
        match self.law {
            Law::Input => Command::Input(vec![v]),
            Law::Increment => Command::Input(vec![v / 10.0]),
            Law::Sequence { len } => {
                let shape = self.rng.random_range(0..3);
                let inputs = (0..len)
                    .map(|i| match shape {
                        0 => vec![v],
                        1 => vec![if i % 2 == 0 { v } else { -v }],
                        _ => vec![v * (i as f64 / len as f64)],
                    })
                    .collect();
                // Mostly built on the newest downlink (so the mismatch test passes), sometimes
                // claiming a future or an ancient one.
                let q = match self.rng.random_range(0..10) {
                    0 => self.q + 5,
                    1 => 0,
                    _ => self.q,
                };
                Command::Sequence { q, inputs }
            }
        }
    }
}

impl Controller for Adversary {
    fn name(&self) -> &'static str {
        "adversary"
    }
    fn compute(&mut self, _t: u64, downlink: Option<&Downlink>, _r: &[f64]) -> Command {
        if let Some(d) = downlink {
            self.q = self.q.max(d.step);
        }
        let c = self.command();
        if self.history.len() < 4096 {
            self.history.push(c.clone());
        }
        c
    }
    fn diagnostics(&self) -> Diagnostics {
        Diagnostics::default()
    }
}

fn steps() -> u64 {
    if std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1") {
        10_000
    } else {
        2_000
    }
}

struct Outcome {
    violations: u64,
    fallen: bool,
    inadmissible: u64,
    /// Steps the adversary sent a packet for.
    sent: u64,
}

/// Runs `kind`'s loop on the linear Segway for `steps` steps with its controller replaced by
/// the adversary.
fn attack(
    kind: &str,
    law: Law,
    scale: f64,
    (monitor, disturbance): (bool, DisturbanceMode),
    steps: u64,
    cache: &DesignCache,
) -> Outcome {
    let mut cfg = SimConfig::new(
        "segway",
        kind.parse().unwrap(),
        "step:1".parse().unwrap(),
        ChannelSpec::Bernoulli { p: 0.8 },
    );
    let period = cfg.model().unwrap().period;
    cfg.duration = steps as f64 * period;
    cfg.disturbance = disturbance;
    cfg.options = ControllerOptions {
        horizon: 20,
        monitor,
        ..ControllerOptions::default()
    };
    let (mut parts, _) = cfg.parts(7, cache).unwrap();
    parts.controller = Box::new(Adversary::new(0xad5e + steps, law, scale));
    let mut engine = Engine::new(parts).unwrap();
    let mut sent = 0;
    while let Some(rec) = engine.step().unwrap() {
        sent += u64::from(!matches!(rec.sent, safeloop::sim::Sent::Nothing));
    }
    let stats = engine.finish();
    Outcome {
        violations: stats.violations,
        fallen: stats.fallen,
        inadmissible: stats.inadmissible,
        sent,
    }
}

/// The attack with the monitor on and off, with `disturbance`; returns (on, off).
fn run_both(kind: &str, law: Law, scale: f64, disturbance: DisturbanceMode) -> (Outcome, Outcome) {
    let started = Instant::now();
    let n = steps();
    let cache = DesignCache::new();
    let on = attack(kind, law, scale, (true, disturbance), n, &cache);
    let off = attack(kind, law, scale, (false, disturbance), n, &cache);
    println!(
        "{kind}, w {disturbance:?}: {n} adversarial steps ({} sent); monitor on: {} violations, {} refused; off: {} violations, fallen {} ({:.1} s)",
        on.sent,
        on.violations,
        on.inadmissible,
        off.violations,
        off.fallen,
        started.elapsed().as_secs_f64()
    );
    assert!(
        on.inadmissible > n / 20,
        "{kind}: only {} commands refused: the attack is too weak to show anything",
        on.inadmissible
    );
    assert!(
        off.violations > 0,
        "{kind}: without the monitor the adversary should break the constraints"
    );
    (on, off)
}

/// With disturbances at the vertices of W (the worst case for linear rows): the monitor must
/// let no violation through.
fn check_law(kind: &str, law: Law, scale: f64) {
    let (on, _) = run_both(kind, law, scale, DisturbanceMode::Vertices);
    assert_eq!(
        on.violations, 0,
        "{kind}: the monitor let a violation through"
    );
    assert!(!on.fallen, "{kind}: fell with the monitor on");
}

#[test]
fn an_adversary_with_the_key_cannot_break_the_zero_order_hold() {
    check_law("rg-rr", Law::Input, 1.0);
}

#[test]
fn an_adversary_with_the_key_cannot_break_the_integrator() {
    check_law("rg-au", Law::Increment, 1.0);
}

#[test]
fn an_adversary_with_the_key_cannot_break_the_mpc_actuator() {
    // The MPC for Tracking is a nominal design (ch. 4) and so is its monitor (a rollout on the
    // model): without disturbances it lets nothing through ...
    let (on, _) = run_both(
        "mpc-tracking",
        Law::Sequence { len: 21 },
        3.0,
        DisturbanceMode::None,
    );
    assert_eq!(on.violations, 0, "the monitor let a violation through");
    assert!(!on.fallen);
    // ... with disturbances at the vertices of W it bounds the damage but cannot exclude it
    // (a rollout that rides a limit is exceeded by the next w): `mpc-tracking-robust` below.
    let (on, off) = run_both(
        "mpc-tracking",
        Law::Sequence { len: 21 },
        3.0,
        DisturbanceMode::Vertices,
    );
    assert!(!on.fallen, "fell with the monitor on");
    assert!(
        on.violations * 100 <= off.violations,
        "monitor on: {} violating steps, off: {}",
        on.violations,
        off.violations
    );
}

#[test]
fn an_adversary_with_the_key_cannot_break_the_tube_actuator() {
    check_law("mpc-tracking-robust", Law::Sequence { len: 21 }, 3.0);
}
