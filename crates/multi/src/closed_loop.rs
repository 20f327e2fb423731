//! The simulated multi-agent loop: plant, smart actuators (ZOH, 5.9), 3 N links, a strategy,
//! and statistics from the true state (every constraint row, the distances included).
//!
//! Timing of step t (5.5-5.7): the controller computes v(t) from what arrived for t - 1; v_i(t)
//! reaches actuator i when θ_i(t) = 1; the plant applies u(t), the constraints are checked on
//! y(t) = C x(t) + D u(t); then sensor j sends x_j(t) (γ_j(t)) and actuator i sends u_i(t)
//! (ν_i(t)), for v(t+1).

use std::sync::Arc;

use governor::reference::Reference;
use nalgebra::DVector;
use netem::channel::{ArrivalProcess, ChannelSpec, Link};
use plant::disturbance::DisturbanceMode;
use plant::violation::ViolationRule;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::MultiError;
use crate::baselines::LeaderFollower;
use crate::controller::{Commands, Feedback, MultiRg};
use crate::design::MultiDesign;
use crate::scheduler::RoundRobin;

/// Which controller closes the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Strategy {
    /// The multi-agent RG of ch. 5; `colouring` updates a colour class per step.
    RgMulti {
        /// Parallel updates by colour class.
        colouring: bool,
    },
    /// Leader-follower with implicit communication (5.7), follower law u = p + K (d - d*).
    LeaderFollower {
        /// The gain K.
        gain: f64,
    },
    /// Centralized standard RG, every actuator every step (run it on a slow-period design and
    /// perfect links).
    Central,
}

/// Channel specs per agent and link family.
#[derive(Debug, Clone)]
pub struct LinkSpecs {
    /// θ_i: controller -> actuator i.
    pub theta: Vec<ChannelSpec>,
    /// γ_j: sensor j -> controller.
    pub gamma: Vec<ChannelSpec>,
    /// ν_i: actuator i's applied input -> controller.
    pub nu: Vec<ChannelSpec>,
}

impl LinkSpecs {
    /// The same spec on all 3 N links.
    pub fn uniform(spec: &ChannelSpec, n: usize) -> Self {
        Self {
            theta: vec![spec.clone(); n],
            gamma: vec![spec.clone(); n],
            nu: vec![spec.clone(); n],
        }
    }
}

/// One run.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Steps after the initial condition.
    pub steps: u64,
    /// Seed of the links and the disturbance.
    pub seed: u64,
    /// Reference in tracked-output units (every agent, or one value per agent).
    pub reference: Reference,
    /// Disturbance realization.
    pub disturbance: DisturbanceMode,
    /// Links.
    pub links: LinkSpecs,
    /// Keep the per-step records.
    pub record: bool,
}

/// One step of a run.
#[derive(Debug, Clone)]
pub struct StepRecord {
    /// Step index.
    pub t: u64,
    /// True state x(t).
    pub x: Vec<f64>,
    /// Applied inputs u(t).
    pub u: Vec<f64>,
    /// Constrained outputs y(t).
    pub y: Vec<f64>,
    /// Tracked outputs C_out x(t).
    pub tracked: Vec<f64>,
    /// Actuators sent a new input at this step (the schedule).
    pub selected: Vec<usize>,
}

/// Statistics of one run, from the true state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunStats {
    /// The seed.
    pub seed: u64,
    /// Steps with a violated row.
    pub violations: u64,
    /// Largest excess H y - h.
    pub max_violation: f64,
    /// Per row of H: steps violated.
    pub row_violations: Vec<u64>,
    /// Per row of H: largest excess.
    pub row_max_excess: Vec<f64>,
    /// Per constrained output: max |y|.
    pub max_abs: Vec<f64>,
    /// Per constrained output: max and min of y plus its display offset.
    pub range: Vec<(f64, f64)>,
    /// Time from the last reference change until every tracked output stays in its 2% band.
    pub settling_time_s: Option<f64>,
    /// Longest blackout per family (θ, γ, ν) over the agents, in steps.
    pub longest_blackout: [u64; 3],
    /// Arrivals per family over the agents.
    pub arrivals: [u64; 3],
    /// Steps with no actuator updated.
    pub idle_steps: u64,
}

/// A run's statistics and, if asked, its records.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Statistics.
    pub stats: RunStats,
    /// Records (empty unless `record`).
    pub records: Vec<StepRecord>,
}

/// The stream of link `family` (0 θ, 1 γ, 2 ν) of agent `agent`: independent per link.
fn link_seed(seed: u64, agent: usize, family: usize) -> u64 {
    seed ^ 0x9E37_79B9_7F4A_7C15u64.wrapping_mul((3 * agent + family + 1) as u64)
}

fn build_links(
    specs: &[ChannelSpec],
    family: usize,
    seed: u64,
    period: f64,
) -> Result<Vec<Box<dyn ArrivalProcess>>, MultiError> {
    let link = if family == 0 {
        Link::Uplink
    } else {
        Link::Downlink
    };
    specs
        .iter()
        .enumerate()
        .map(|(i, s)| Ok(s.build(link, link_seed(seed, i, family), period)?))
        .collect()
}

/// Either controller, behind one step function.
enum Policy {
    Rg(Box<MultiRg>),
    Lf(Box<LeaderFollower>),
}

/// Runs one closed loop of `design` under `strategy` from rest at the origin.
pub fn run(
    design: &Arc<MultiDesign>,
    strategy: Strategy,
    cfg: &RunConfig,
) -> Result<RunResult, MultiError> {
    let sys = &design.system;
    let model = &sys.model;
    let (n, m, na, ns) = (model.n(), model.m(), sys.n_actuators(), sys.n_sensors());
    if cfg.links.theta.len() != na || cfg.links.nu.len() != na || cfg.links.gamma.len() != ns {
        return Err(MultiError::Invalid(format!(
            "{}: {} actuators and {} sensors, but {}/{}/{} θ/ν/γ channel specs",
            sys.name,
            na,
            ns,
            cfg.links.theta.len(),
            cfg.links.nu.len(),
            cfg.links.gamma.len()
        )));
    }
    let period = model.period;
    let mut theta = build_links(&cfg.links.theta, 0, cfg.seed, period)?;
    let mut gamma = build_links(&cfg.links.gamma, 1, cfg.seed, period)?;
    let mut nu = build_links(&cfg.links.nu, 2, cfg.seed, period)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(0x6d75_6c74_695f_7764); // "multi_wd"
    let r_final = cfg
        .reference
        .at_step(cfg.reference.settles_from_step(period), period);
    let settle_from = cfg.reference.settles_from_step(period);

    let x0 = DVector::zeros(n);
    let u0 = DVector::zeros(m);
    let mut policy = match strategy {
        Strategy::RgMulti { colouring } => {
            let sched: Box<dyn crate::scheduler::Scheduler> = if colouring {
                Box::new(RoundRobin::coloured(&design.colouring))
            } else {
                Box::new(RoundRobin::single(na))
            };
            Policy::Rg(Box::new(MultiRg::new(
                design.clone(),
                sched,
                x0.clone(),
                u0.clone(),
            )))
        }
        Strategy::Central => Policy::Rg(Box::new(
            MultiRg::new(
                design.clone(),
                Box::new(RoundRobin::all(na)),
                x0.clone(),
                u0.clone(),
            )
            .with_joint_update(),
        )),
        Strategy::LeaderFollower { gain } => {
            Policy::Lf(Box::new(LeaderFollower::new(design, gain)?))
        }
    };

    let rule = ViolationRule::from_rhs(model.h_rhs.as_slice());
    let q = model.q();
    let p = model.p();
    let mut stats = RunStats {
        seed: cfg.seed,
        violations: 0,
        max_violation: 0.0,
        row_violations: vec![0; q],
        row_max_excess: vec![0.0; q],
        max_abs: vec![0.0; p],
        range: vec![(f64::INFINITY, f64::NEG_INFINITY); p],
        settling_time_s: None,
        longest_blackout: [0; 3],
        arrivals: [0; 3],
        idle_steps: 0,
    };
    let mut blackout = [vec![0u64; na], vec![0u64; ns], vec![0u64; na]];
    let mut records = Vec::new();
    let mut x = x0;
    let mut u = u0;
    let mut acks: Vec<Option<Vec<f64>>> = vec![None; na];
    let mut meas: Vec<Option<Vec<f64>>> = vec![None; ns];
    let band: Vec<f64> = r_final_tracked(sys, &r_final)
        .iter()
        .map(|r| 0.02 * if r.abs() > 0.0 { r.abs() } else { 1.0 })
        .collect();
    let r_tracked = r_final_tracked(sys, &r_final);
    let mut last_out: Option<u64> = None;
    let dw = model.bw.ncols();

    for t in 0..=cfg.steps {
        let mut selected = Vec::new();
        if t > 0 {
            let r_now = sys.reference_to_input(&cfg.reference.at_step(t, period))?;
            let ack_refs: Vec<Option<&[f64]>> = acks.iter().map(|a| a.as_deref()).collect();
            let meas_refs: Vec<Option<&[f64]>> = meas.iter().map(|a| a.as_deref()).collect();
            let fb = Feedback {
                acks: &ack_refs,
                measurements: &meas_refs,
            };
            let cmds: Commands = match &mut policy {
                Policy::Rg(c) => c.step(t, &fb, &r_now),
                Policy::Lf(c) => c.step(t, &x, &r_now),
            };
            let ideal = matches!(policy, Policy::Lf(_));
            for (i, cmd) in cmds.iter().enumerate() {
                let arrived = theta[i].next() || ideal;
                note(&mut blackout[0][i], &mut stats, 0, arrived);
                if let Some(v) = cmd {
                    selected.push(i);
                    if arrived {
                        let c = sys.actuators[i].clone();
                        u.rows_mut(c.start, c.len()).copy_from(v);
                    }
                }
            }
            if selected.is_empty() {
                stats.idle_steps += 1;
            }
        }
        let y = &model.c * &x + &model.d * &u;
        let excess = (&model.h * &y - &model.h_rhs).map(|e| e.max(0.0));
        let mut violated = false;
        for (k, e) in excess.iter().enumerate() {
            if rule.row_violated(k, *e) {
                stats.row_violations[k] += 1;
                violated = true;
            }
            stats.row_max_excess[k] = stats.row_max_excess[k].max(*e);
            stats.max_violation = stats.max_violation.max(*e);
        }
        stats.violations += u64::from(violated);
        for (o, v) in y.iter().enumerate() {
            stats.max_abs[o] = stats.max_abs[o].max(v.abs());
            let shown = v + sys.output_offset[o];
            stats.range[o] = (stats.range[o].0.min(shown), stats.range[o].1.max(shown));
        }
        let tracked = &model.c_out * &x;
        let inside = tracked
            .iter()
            .zip(&r_tracked)
            .zip(&band)
            .all(|((y, r), b)| (y - r).abs() <= *b);
        if !inside || t < settle_from {
            last_out = Some(t);
        }
        if cfg.record {
            records.push(StepRecord {
                t,
                x: x.iter().copied().collect(),
                u: u.iter().copied().collect(),
                y: y.iter().copied().collect(),
                tracked: tracked.iter().copied().collect(),
                selected,
            });
        }
        // Sensors and acknowledgments of step t, for v(t+1).
        for j in 0..ns {
            let arrived = gamma[j].next();
            note(&mut blackout[1][j], &mut stats, 1, arrived);
            let rows = sys.sensors[j].clone();
            meas[j] = arrived.then(|| x.rows(rows.start, rows.len()).iter().copied().collect());
        }
        for i in 0..na {
            let arrived = nu[i].next();
            note(&mut blackout[2][i], &mut stats, 2, arrived);
            let c = sys.actuators[i].clone();
            acks[i] = arrived.then(|| u.rows(c.start, c.len()).iter().copied().collect());
        }
        let w: DVector<f64> = match cfg.disturbance {
            DisturbanceMode::None => DVector::zeros(dw),
            DisturbanceMode::Uniform => DVector::from_fn(dw, |_, _| rng.random_range(-1.0..=1.0)),
            DisturbanceMode::Vertices => {
                DVector::from_fn(dw, |_, _| if rng.random::<bool>() { 1.0 } else { -1.0 })
            }
        };
        x = &model.a * &x + &model.b * &u + &model.bw * w;
    }
    stats.settling_time_s = match last_out {
        Some(k) if k == cfg.steps => None,
        Some(k) => Some((k + 1).saturating_sub(settle_from) as f64 * period),
        None => Some(0.0),
    };
    Ok(RunResult { stats, records })
}

fn note(counter: &mut u64, stats: &mut RunStats, family: usize, arrived: bool) {
    if arrived {
        *counter = 0;
        stats.arrivals[family] += 1;
    } else {
        *counter += 1;
        stats.longest_blackout[family] = stats.longest_blackout[family].max(*counter);
    }
}

/// The tracked outputs' final values: the reference broadcast to every tracked output.
fn r_final_tracked(sys: &crate::MultiSystem, r: &[f64]) -> Vec<f64> {
    let k = sys.model.c_out.nrows();
    if r.len() == 1 {
        vec![r[0]; k]
    } else {
        r.to_vec()
    }
}
