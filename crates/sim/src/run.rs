//! A closed-loop experiment described by names and specs, as on the command line: its parts
//! built through the catalogue, one run, and a batch of seeds in parallel. The same seed gives
//! the same run, bit for bit.

use netem::channel::{ChannelSpec, Link};
use plant::LinearModel;
use plant::disturbance::{Disturbance, DisturbanceMode};
use rayon::prelude::*;
use wire::Downlink;

use crate::SimError;
use crate::catalogue::{self, ControllerKind, ControllerOptions, DesignCache};
use crate::config::ControllerSection;
use crate::engine::{Engine, Parts, StepRecord, StepSink};
use crate::summary::{LoopInfo, RunStats, SettlingAgainst, Summary};
use governor::reference::{Reference, ReferenceMap};

/// A closed-loop experiment described by names and specs, as on the command line.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Builtin plant name or model file.
    pub plant: String,
    /// The controller kind.
    pub controller: ControllerKind,
    /// Desired reference in tracked-output units.
    pub reference: Reference,
    /// Uplink channel.
    pub uplink: ChannelSpec,
    /// Downlink channel.
    pub downlink: ChannelSpec,
    /// Simulated time in seconds (rounded to whole steps).
    pub duration: f64,
    /// Sampling period in seconds; `None` = the plant's own.
    pub period: Option<f64>,
    /// Seed of run 0.
    pub seed: u64,
    /// Disturbance mode.
    pub disturbance: DisturbanceMode,
    /// Controller settings (the plant's own MPC weights are filled in when `weights` is `None`).
    pub options: ControllerOptions,
    /// Initial state; `None` = at rest.
    pub x0: Option<Vec<f64>>,
    /// Initial input; `None` = zero.
    pub u0: Option<Vec<f64>>,
}

/// The seeds of one run. The channels use the run seed itself (netem separates the links by
/// stream), so `safeloop sim --seed S` sees the same arrivals as any other tool seeded with S.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSeeds {
    /// Both arrival processes.
    pub channel: u64,
    /// The disturbance source.
    pub disturbance: u64,
    /// The plant (sensor noise).
    pub plant: u64,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl RunSeeds {
    /// Derives the seeds of a run from its seed.
    pub fn from_seed(seed: u64) -> Self {
        RunSeeds {
            channel: seed,
            disturbance: splitmix(seed ^ 0x6469_7374_7572_6221), // "disturb!"
            plant: splitmix(seed ^ 0x706c_616e_7473_6e73),       // "plantsns"
        }
    }
}

fn row_description(model: &LinearModel, row: usize) -> String {
    let h = model.h.row(row);
    let nz: Vec<usize> = (0..h.len()).filter(|&j| h[j] != 0.0).collect();
    let rhs = model.h_rhs[row];
    match nz.as_slice() {
        [j] => {
            let name = &model.output_names[*j];
            let bound = rhs / h[*j];
            if h[*j] > 0.0 {
                format!("{name} <= {bound}")
            } else {
                format!("{name} >= {bound}")
            }
        }
        _ => format!("row {row} of H y <= h"),
    }
}

/// Per constrained output, the interval implied by the axis-aligned rows of H y <= h.
pub fn output_limits(model: &LinearModel) -> Vec<(Option<f64>, Option<f64>)> {
    let mut limits = vec![(None, None); model.p()];
    for row in 0..model.q() {
        let h = model.h.row(row);
        let nz: Vec<usize> = (0..h.len()).filter(|&j| h[j] != 0.0).collect();
        if let [j] = nz.as_slice() {
            let bound = model.h_rhs[row] / h[*j];
            let (lo, hi): &mut (Option<f64>, Option<f64>) = &mut limits[*j];
            if h[*j] > 0.0 {
                *hi = Some(hi.map_or(bound, |b: f64| b.min(bound)));
            } else {
                *lo = Some(lo.map_or(bound, |b: f64| b.max(bound)));
            }
        }
    }
    limits
}

impl SimConfig {
    /// A configuration with the defaults of `safeloop sim`.
    pub fn new(
        plant: &str,
        controller: ControllerKind,
        reference: Reference,
        channel: ChannelSpec,
    ) -> Self {
        SimConfig {
            plant: plant.to_string(),
            controller,
            reference,
            uplink: channel.clone(),
            downlink: channel,
            duration: 6.0,
            period: None,
            seed: 1,
            disturbance: DisturbanceMode::None,
            options: ControllerOptions::default(),
            x0: None,
            u0: None,
        }
    }

    /// The settings the designs are built with: the given ones, with the plant's own MPC
    /// weights when none are given.
    pub fn effective_options(&self) -> ControllerOptions {
        let mut o = self.options.clone();
        if o.weights.is_none() {
            o.weights = crate::config::plant_weights(&self.plant);
        }
        o
    }

    /// The controller as a daemon's `[controller]` section would name it (what a replay of a
    /// simulated run rebuilds it from).
    pub fn controller_section(&self) -> ControllerSection {
        let plant = if plant::file::is_model_file(&self.plant) {
            let p = std::path::Path::new(&self.plant);
            std::path::absolute(p)
                .unwrap_or_else(|_| p.to_path_buf())
                .display()
                .to_string()
        } else {
            self.plant.clone()
        };
        ControllerSection::from_options(self.controller, &plant, &self.reference, &self.options)
    }

    /// Checks every setting before anything is built, naming the first one at fault.
    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(SimError::Param {
                field: "duration",
                reason: format!(
                    "{} is not a positive finite number of seconds",
                    self.duration
                ),
            });
        }
        if let Some(p) = self.period
            && !(p.is_finite() && p > 0.0)
        {
            return Err(SimError::Param {
                field: "period",
                reason: format!("{p} is not a positive finite number of seconds"),
            });
        }
        // A setting out of its domain is named as the flag that set it.
        self.effective_options()
            .validate(self.controller)
            .map_err(|e| match e {
                crate::CatalogueError::Setting { field, reason } => {
                    SimError::Param { field, reason }
                }
                other => SimError::Controller(other),
            })
    }

    /// The design model of the loop (the plant's linear model in the controller's loop).
    pub fn model(&self) -> Result<LinearModel, SimError> {
        plant::builtin::model(&self.plant, self.controller.plant_loop(), self.period).map_err(
            |error| SimError::Plant {
                name: self.plant.clone(),
                error,
            },
        )
    }

    /// Builds the parts of the run with seed `seed`, and the loop's description.
    pub fn parts(&self, seed: u64, cache: &DesignCache) -> Result<(Parts, LoopInfo), SimError> {
        self.validate()?;
        let seeds = RunSeeds::from_seed(seed);
        let kind = self.controller;
        let plant = plant::builtin::plant(&self.plant, kind.plant_loop(), self.period, seeds.plant)
            .map_err(|error| SimError::Plant {
                name: self.plant.clone(),
                error,
            })?;
        let model = plant.model().clone();
        let period = model.period;
        let steps_f = (self.duration / period).round();
        if !(1.0..=1e9).contains(&steps_f) {
            return Err(SimError::Param {
                field: "duration",
                reason: format!(
                    "{} s is {steps_f} steps of {period} s; expected 1 to 1e9 steps",
                    self.duration
                ),
            });
        }
        let steps = steps_f as u64;
        let x0 = self.x0.clone().unwrap_or_else(|| vec![0.0; model.n()]);
        let u0 = self.u0.clone().unwrap_or_else(|| vec![0.0; model.m()]);
        let initial = Downlink {
            step: 0,
            x: x0.clone(),
            u: u0.clone(),
            s: Vec::new(),
        };

        let channel = |link: Link, spec: &ChannelSpec| {
            spec.build(link, seeds.channel, period)
                .map_err(|error| SimError::Channel {
                    link,
                    spec: spec.to_string(),
                    error,
                })
        };
        let uplink = channel(Link::Uplink, &self.uplink)?;
        let downlink = channel(Link::Downlink, &self.downlink)?;
        // Designed last: a governor design can take a while, bad input should fail first.
        let opts = self.effective_options();
        let (controller, actuator) = catalogue::build(kind, &model, &initial, &opts, cache)?;

        let reference_map = ReferenceMap::for_family(kind.family(), &model).map_err(|reason| {
            SimError::Reference {
                spec: self.reference.to_string(),
                reason,
            }
        })?;
        let info = LoopInfo {
            plant: self.plant.clone(),
            controller: kind.name().to_string(),
            uplink: self.uplink.to_string(),
            downlink: self.downlink.to_string(),
            reference: self.reference.to_string(),
            disturbance: self.disturbance.to_string(),
            period_s: period,
            steps,
            output_names: model.output_names.clone(),
            output_limits: output_limits(&model),
            constraints: (0..model.q()).map(|i| row_description(&model, i)).collect(),
            tracked_dim: model.c_out.nrows(),
            settling_target: self.reference.at_step(steps, period),
            settling_against: SettlingAgainst::Reference,
        };
        let parts = Parts {
            disturbance: Disturbance::new(self.disturbance, model.bw.clone(), seeds.disturbance),
            plant,
            controller,
            actuator,
            uplink,
            downlink,
            reference: self.reference.clone(),
            reference_map,
            x0,
            u0,
            steps,
            seed,
        };
        Ok((parts, info))
    }

    /// Runs the loop once with seed `seed` (designs built afresh); with `keep`, returns every
    /// record.
    pub fn run_one(
        &self,
        seed: u64,
        keep: bool,
    ) -> Result<(LoopInfo, RunStats, Vec<StepRecord>), SimError> {
        self.run_one_with(seed, keep, &DesignCache::new(), None)
    }

    /// [`SimConfig::run_one`] with the caller's design cache; `sink` gets every step too (a
    /// run log).
    pub fn run_one_with(
        &self,
        seed: u64,
        keep: bool,
        cache: &DesignCache,
        sink: Option<Box<dyn StepSink>>,
    ) -> Result<(LoopInfo, RunStats, Vec<StepRecord>), SimError> {
        self.run_one_settling(seed, keep, cache, sink, None)
    }

    /// What settling is measured against: the reference's final value, or, for a controller
    /// that enforces the constraints, the closest admissible steady state when that value is
    /// not one ([`crate::settling::settling_target`]).
    pub fn settling(&self, info: &LoopInfo) -> Result<(Vec<f64>, SettlingAgainst), SimError> {
        let r_final = info.settling_target.clone();
        if self.controller == ControllerKind::None {
            return Ok((r_final, SettlingAgainst::Reference));
        }
        let model = self.model()?;
        Ok(crate::settling::settling_target(
            &model,
            &r_final,
            self.options.epsilon,
        ))
    }

    fn run_one_settling(
        &self,
        seed: u64,
        keep: bool,
        cache: &DesignCache,
        sink: Option<Box<dyn StepSink>>,
        settling: Option<&(Vec<f64>, SettlingAgainst)>,
    ) -> Result<(LoopInfo, RunStats, Vec<StepRecord>), SimError> {
        let (parts, mut info) = self.parts(seed, cache)?;
        // The engine first: it checks the reference's dimension the settling target needs.
        let mut engine = Engine::new(parts)?;
        let (target, against) = match settling {
            Some(s) => s.clone(),
            None => self.settling(&info)?,
        };
        if against == SettlingAgainst::AdmissibleTarget {
            engine.settle_toward(target.clone());
        }
        info.settling_target = target;
        info.settling_against = against;
        if let Some(sink) = sink {
            engine.attach_sink(sink);
        }
        let (stats, records) = engine.run(keep)?;
        Ok((info, stats, records))
    }
}

/// The outcome of [`run_batch`].
#[derive(Debug, Clone)]
pub struct Batch {
    /// Description of the loop.
    pub info: LoopInfo,
    /// Aggregate over runs.
    pub summary: Summary,
    /// Per-run statistics, in seed order.
    pub runs: Vec<RunStats>,
    /// Every step of the first run.
    pub first: Vec<StepRecord>,
}

/// Runs seeds `cfg.seed .. cfg.seed + runs` in parallel with one design cache (rayon's pool,
/// one worker per core), with the results of running them one by one. `on_run_done` is called
/// once per run (from worker threads), e.g. to advance a progress bar.
pub fn run_batch(
    cfg: &SimConfig,
    runs: usize,
    on_run_done: &(dyn Fn() + Sync),
) -> Result<Batch, SimError> {
    run_batch_with(cfg, runs, None, on_run_done)
}

/// [`run_batch`] whose first run also feeds `first_sink` (a run log).
pub fn run_batch_with(
    cfg: &SimConfig,
    runs: usize,
    first_sink: Option<Box<dyn StepSink>>,
    on_run_done: &(dyn Fn() + Sync),
) -> Result<Batch, SimError> {
    if runs == 0 {
        return Err(SimError::Param {
            field: "runs",
            reason: "must be at least 1".into(),
        });
    }
    cfg.validate()?;
    let cache = DesignCache::new();
    // The designs first (the parts of run 0 build them into the cache), then every run at
    // once, run 0 included: no core waits while one run builds or runs alone.
    let (_, info) = cfg.parts(cfg.seed, &cache)?;
    let settling = cfg.settling(&info)?;
    let first_sink = std::sync::Mutex::new(first_sink);
    let mut all: Vec<(LoopInfo, RunStats, Vec<StepRecord>)> = (0..runs as u64)
        .into_par_iter()
        .map(|k| {
            let sink = if k == 0 {
                first_sink.lock().ok().and_then(|mut s| s.take())
            } else {
                None
            };
            let out = cfg.run_one_settling(
                cfg.seed.wrapping_add(k),
                k == 0,
                &cache,
                sink,
                Some(&settling),
            );
            on_run_done();
            out
        })
        .collect::<Result<_, _>>()?;
    let rest = all.split_off(1);
    let Some((info, first_stats, first)) = all.pop() else {
        return Err(SimError::Internal("a batch without its first run".into()));
    };
    let rest: Vec<RunStats> = rest.into_iter().map(|(_, s, _)| s).collect();
    let mut stats = vec![first_stats];
    stats.extend(rest);
    let summary = Summary::new(&info, cfg.seed, &stats);
    Ok(Batch {
        info,
        summary,
        runs: stats,
        first,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant::Loop;

    #[test]
    fn limits_and_rows_are_read_from_axis_aligned_constraints() {
        let model = plant::builtin::model("segway", Loop::PreStabilized, None).unwrap();
        assert_eq!(
            output_limits(&model),
            vec![(Some(-0.1), Some(0.1)), (Some(-11.0), Some(11.0))]
        );
        assert_eq!(row_description(&model, 0), "tilt [rad] <= 0.1");
        assert_eq!(row_description(&model, 3), "motor voltage [V] >= -11");

        let mut skew = model.clone();
        skew.h[(0, 1)] = 1.0;
        assert_eq!(row_description(&skew, 0), "row 0 of H y <= h");
        assert_eq!(output_limits(&skew)[0], (Some(-0.1), None));
    }

    #[test]
    fn a_parallel_batch_equals_its_runs_one_by_one() {
        let start = std::time::Instant::now();
        let mut cfg = SimConfig::new(
            "double-integrator",
            ControllerKind::RgRr,
            "step:1".parse().unwrap(),
            "bernoulli:0.4".parse().unwrap(),
        );
        cfg.duration = 3.0;
        cfg.seed = 5;
        let runs = 6;
        let batch = run_batch(&cfg, runs, &|| {}).unwrap();
        let cache = DesignCache::new();
        let one_by_one: Vec<(LoopInfo, RunStats, Vec<StepRecord>)> = (0..runs as u64)
            .map(|k| cfg.run_one_with(5 + k, k == 0, &cache, None).unwrap())
            .collect();
        let stats: Vec<RunStats> = one_by_one.iter().map(|r| r.1.clone()).collect();
        assert_eq!(batch.runs, stats);
        assert_eq!(batch.first, one_by_one[0].2);
        assert_eq!(batch.summary, Summary::new(&one_by_one[0].0, 5, &stats));
        assert!(
            stats.iter().any(|s| s != &stats[0]),
            "the seeds must matter"
        );
        assert!(start.elapsed().as_secs() < 20, "{:?}", start.elapsed());
    }

    #[test]
    fn run_seeds_are_distinct_streams() {
        let a = RunSeeds::from_seed(1);
        let b = RunSeeds::from_seed(2);
        assert_eq!(a.channel, 1);
        assert_ne!(a.disturbance, a.plant);
        assert_ne!(a.disturbance, b.disturbance);
        assert_ne!(a.plant, b.plant);
    }
}
