//! The closed-loop engine against the timing model of docs/architecture.md, with scripted
//! channels and recording controller/actuator, plus determinism and batch aggregation.

use std::sync::{Arc, Mutex};

use actuator::{SmartActuator, ZeroOrderHold};
use governor::Controller;
use nalgebra::{DMatrix, DVector};
use netem::channel::{ArrivalProcess, ChannelSpec, Link};
use netem::stats::BlackoutStats;
use plant::{LinearModel, LinearPlant, Loop, Plant};
use safeloop::sim::{
    Disturbance, DisturbanceMode, Engine, Parts, Reference, ReferenceMap, Sent, SimConfig,
    StepRecord, run_batch,
};
use wire::{Command, Downlink, Uplink};

/// Arrival flags from a script; index k is step k.
struct Script {
    flags: Vec<bool>,
    next: usize,
}

impl ArrivalProcess for Script {
    fn next(&mut self) -> bool {
        let f = self.flags[self.next % self.flags.len()];
        self.next += 1;
        f
    }
}

fn script(flags: &[u8]) -> Box<dyn ArrivalProcess> {
    Box::new(Script {
        flags: flags.iter().map(|f| *f == 1).collect(),
        next: 0,
    })
}

type ControllerLog = Arc<Mutex<Vec<(u64, Option<Downlink>, Vec<f64>)>>>;
type ActuatorLog = Arc<Mutex<Vec<(u64, Option<Uplink>, Vec<f64>)>>>;

/// Sends `t` as the input of step t, so the applied input tells which packet it came from.
struct Recorder(ControllerLog);

impl Controller for Recorder {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        self.0
            .lock()
            .unwrap()
            .push((t, downlink.cloned(), r.to_vec()));
        Command::Input(vec![t as f64])
    }
}

struct RecordingHold(ZeroOrderHold, ActuatorLog);

impl SmartActuator for RecordingHold {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        self.1
            .lock()
            .unwrap()
            .push((t, uplink.cloned(), x.to_vec()));
        self.0.apply(t, uplink, x)
    }
    fn current(&self) -> &[f64] {
        self.0.current()
    }
    fn rejected(&self) -> u64 {
        self.0.rejected()
    }
}

fn double_integrator() -> LinearModel {
    plant::builtin::model("double-integrator", Loop::PreStabilized, None).unwrap()
}

fn parts_with(
    plant: Box<dyn Plant>,
    uplink: &[u8],
    downlink: &[u8],
    x0: Vec<f64>,
    steps: u64,
) -> (Parts, ControllerLog, ActuatorLog) {
    let clog = ControllerLog::default();
    let alog = ActuatorLog::default();
    let bw = plant.model().bw.clone();
    let parts = Parts {
        plant,
        controller: Box::new(Recorder(clog.clone())),
        actuator: Box::new(RecordingHold(
            ZeroOrderHold::new(vec![0.0]).unwrap(),
            alog.clone(),
        )),
        uplink: script(uplink),
        downlink: script(downlink),
        disturbance: Disturbance::new(DisturbanceMode::None, bw, 0),
        reference: "const:1".parse().unwrap(),
        reference_map: ReferenceMap::Identity,
        x0,
        u0: vec![0.0],
        steps,
        seed: 0,
    };
    (parts, clog, alog)
}

fn run_all(parts: Parts) -> Vec<StepRecord> {
    Engine::new(parts).unwrap().run(true).unwrap().1
}

#[test]
fn steps_follow_the_timing_model() {
    let model = double_integrator();
    let theta = [0, 1, 0, 1, 1, 0, 0, 1, 0, 0, 0, 1];
    let gamma = [0, 0, 1, 1, 0, 0, 1, 0, 1, 0, 0, 1];
    let steps = 11;
    let plant = Box::new(LinearPlant::new(model.clone(), DVector::zeros(2)));
    let (parts, clog, alog) = parts_with(plant, &theta, &gamma, vec![0.5, -0.2], steps);
    let recs = run_all(parts);
    let clog = clog.lock().unwrap();
    let alog = alog.lock().unwrap();
    assert_eq!(recs.len(), steps as usize + 1);
    assert_eq!(clog.len(), steps as usize);
    assert_eq!(alog.len(), steps as usize);

    // Step 0 is the known initial condition.
    assert_eq!(recs[0].x, vec![0.5, -0.2]);
    assert_eq!(recs[0].u, vec![0.0]);
    assert!(recs[0].theta && recs[0].gamma);
    assert_eq!(recs[0].sent, Sent::Nothing);

    let mut held = 0.0;
    let (mut bo_up, mut bo_down) = (0u64, 0u64);
    for t in 1..=steps as usize {
        let rec = &recs[t];
        assert_eq!(rec.t, t as u64);
        assert!((rec.time - t as f64 * model.period).abs() < 1e-12);

        // (a) the controller sees the downlink packet of t-1 iff gamma_{t-1} (gamma_0 known).
        let (ct, dl, r) = &clog[t - 1];
        assert_eq!(*ct, t as u64);
        assert_eq!(r, &vec![1.0]);
        let gamma_prev = t == 1 || gamma[t - 1] == 1;
        match dl {
            Some(d) => {
                assert!(
                    gamma_prev,
                    "step {t}: packet handed although gamma_(t-1) = 0"
                );
                assert_eq!(d.step, t as u64 - 1);
                assert_eq!(d.x, recs[t - 1].x_meas);
                assert_eq!(d.u, recs[t - 1].u);
            }
            None => assert!(
                !gamma_prev,
                "step {t}: packet of t-1 arrived but not handed"
            ),
        }
        assert_eq!(rec.sent, Sent::Input(vec![t as f64]));

        // (b) the actuator gets the packet of step t iff theta_t, and x measured at t.
        let (at, up, x) = &alog[t - 1];
        assert_eq!(*at, t as u64);
        assert_eq!(rec.theta, theta[t] == 1);
        match up {
            Some(u) => {
                assert!(rec.theta);
                assert_eq!(u.step, t as u64);
                assert_eq!(u.command, Command::Input(vec![t as f64]));
                held = t as f64;
            }
            None => assert!(!rec.theta),
        }
        assert_eq!(x, &rec.x_meas);
        assert_eq!(rec.x_meas, rec.x);
        assert_eq!(rec.u, vec![held], "zero-order hold at step {t}");

        // (c) y from the true state and the applied input.
        let x_t = DVector::from_column_slice(&rec.x);
        let y = model.output(&x_t, &DVector::from_column_slice(&rec.u));
        assert_eq!(rec.y, y.as_slice().to_vec());
        assert_eq!(rec.tracked, (&model.c_out * &x_t).as_slice().to_vec());

        // (d) gamma_t as scripted.
        assert_eq!(rec.gamma, gamma[t] == 1);

        // Blackouts: uplink counts losses ending at t; downlink is A.3's bo_t.
        bo_up = if theta[t] == 1 { 0 } else { bo_up + 1 };
        bo_down = if gamma_prev { 0 } else { bo_down + 1 };
        assert_eq!(rec.blackout_up, bo_up, "uplink blackout at {t}");
        assert_eq!(rec.blackout_down, bo_down, "downlink blackout at {t}");

        // (e) x_{t+1} = A x_t + B u_t without disturbance.
        if t < steps as usize {
            let next = &model.a * &x_t + &model.b * DVector::from_column_slice(&rec.u);
            let got = DVector::from_column_slice(&recs[t + 1].x);
            assert!((next - got).norm() < 1e-12);
        }
    }
}

/// Reports zeros as the measurement: a loop that judged safety from measurements would see
/// nothing wrong.
struct BlindSensor(LinearPlant);

impl Plant for BlindSensor {
    fn model(&self) -> &LinearModel {
        self.0.model()
    }
    fn state(&self) -> DVector<f64> {
        self.0.state()
    }
    fn reset(&mut self, x: &DVector<f64>) {
        self.0.reset(x)
    }
    fn measure(&mut self) -> DVector<f64> {
        DVector::zeros(self.0.model().n())
    }
    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64> {
        self.0.constrained_output(u)
    }
    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>) {
        self.0.step(u, w)
    }
}

#[test]
fn violations_come_from_the_true_state() {
    let model = double_integrator();
    // Velocity 20 m/s against a limit of 10: violated from the start in the true state.
    let plant = Box::new(BlindSensor(LinearPlant::new(model, DVector::zeros(2))));
    let (parts, _, alog) = parts_with(plant, &[1], &[1], vec![0.0, 20.0], 5);
    let (stats, recs) = Engine::new(parts).unwrap().run(true).unwrap();
    // The inner loop swings the true velocity 20 -> -7.5 -> 120 while the sensor reads 0.
    assert!(recs[0].violation && !recs[1].violation && recs[2].violation);
    assert!(stats.violations >= 2);
    assert!(stats.max_violation >= 9.0, "{}", stats.max_violation);
    assert!(recs[1..].iter().all(|r| r.x_meas == vec![0.0, 0.0]));
    // The actuator got the (blind) measurement, the records the truth.
    assert!(
        alog.lock()
            .unwrap()
            .iter()
            .all(|(_, _, x)| x == &vec![0.0, 0.0])
    );
    assert_eq!(recs[1].y, vec![recs[1].x[1]]);
}

/// Falls after a given number of steps and counts how often it is stepped.
struct Faller {
    inner: LinearPlant,
    fall_after: usize,
    stepped: Arc<Mutex<usize>>,
}

impl Plant for Faller {
    fn model(&self) -> &LinearModel {
        self.inner.model()
    }
    fn state(&self) -> DVector<f64> {
        self.inner.state()
    }
    fn reset(&mut self, x: &DVector<f64>) {
        self.inner.reset(x)
    }
    fn measure(&mut self) -> DVector<f64> {
        self.inner.measure()
    }
    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64> {
        self.inner.constrained_output(u)
    }
    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>) {
        *self.stepped.lock().unwrap() += 1;
        self.inner.step(u, w)
    }
    fn fallen(&self) -> bool {
        *self.stepped.lock().unwrap() >= self.fall_after
    }
}

#[test]
fn a_fallen_plant_stops_moving_but_is_still_recorded() {
    let stepped = Arc::new(Mutex::new(0));
    let plant = Box::new(Faller {
        inner: LinearPlant::new(double_integrator(), DVector::zeros(2)),
        fall_after: 4,
        stepped: stepped.clone(),
    });
    let (parts, _, _) = parts_with(plant, &[1], &[1], vec![0.0, 0.0], 10);
    let (stats, recs) = Engine::new(parts).unwrap().run(true).unwrap();
    assert_eq!(*stepped.lock().unwrap(), 4);
    assert_eq!(recs.len(), 11);
    assert!(stats.fallen);
    assert_eq!(stats.settling_time_s, None);
    let first_fallen = recs.iter().position(|r| r.fallen).unwrap();
    // Four steps taken (during t = 0..=3, u_0 included): the state of step 4 is the first
    // fallen one.
    assert_eq!(first_fallen, 4);
    assert!(
        recs[first_fallen..]
            .iter()
            .all(|r| r.x == recs[first_fallen].x)
    );
}

fn segway_cfg(channel: &str) -> SimConfig {
    SimConfig::new(
        "segway",
        safeloop::sim::ControllerKind::None,
        "step:5".parse().unwrap(),
        channel.parse().unwrap(),
    )
}

#[test]
fn naive_step_violates_and_lost_uplink_keeps_the_plant_at_rest() {
    let (_, stats, recs) = segway_cfg("bernoulli:0.5").run_one(1, true).unwrap();
    assert!(stats.violations > 0);
    assert!(stats.max_abs[0] > 0.1, "tilt {}", stats.max_abs[0]);
    assert!(recs.iter().any(|r| r.violation));

    // No uplink packet ever arrives: the hold keeps u0 = 0 and the robot stays put.
    let mut cfg = segway_cfg("perfect");
    cfg.uplink = "bernoulli:0".parse().unwrap();
    let (_, stats, recs) = cfg.run_one(1, true).unwrap();
    assert_eq!(stats.violations, 0);
    assert_eq!(stats.max_violation, 0.0);
    assert!(
        recs.iter()
            .all(|r| r.u == vec![0.0] && r.x.iter().all(|v| *v == 0.0))
    );
    assert_eq!(stats.longest_blackout_up, 600);
}

#[test]
fn reference_is_converted_to_the_input_and_tracked() {
    let mut cfg = segway_cfg("perfect");
    cfg.reference = "step:1".parse().unwrap();
    cfg.duration = 8.0;
    let (info, stats, recs) = cfg.run_one(1, true).unwrap();
    let model = plant::builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let v = model
        .reference_to_input(&DVector::from_element(1, 1.0))
        .unwrap();
    assert_eq!(recs[1].sent, Sent::Input(vec![v[0]]));
    assert!((recs[1].u[0] - v[0]).abs() < 1e-12);
    let settle = stats.settling_time_s.expect("a perfect channel settles");
    assert!(settle > 0.0 && settle < 8.0);
    let k = (settle / info.period_s).round() as usize;
    assert!(recs[k..].iter().all(|r| (r.tracked[0] - 1.0).abs() <= 0.02));
    assert!(recs[..k].iter().any(|r| (r.tracked[0] - 1.0).abs() > 0.02));
}

#[test]
fn channels_are_the_seeded_netem_streams_with_row_k_at_step_k() {
    let mut cfg = segway_cfg("gilbert-elliott:0.05,0.2,0.1,0.95");
    cfg.duration = 3.0;
    let (info, stats, recs) = cfg.run_one(7, true).unwrap();
    for (link, pick) in [
        (
            Link::Uplink,
            (|r: &StepRecord| r.theta) as fn(&StepRecord) -> bool,
        ),
        (Link::Downlink, |r: &StepRecord| r.gamma),
    ] {
        let mut p = cfg.uplink.build(link, 7, info.period_s).unwrap();
        let expected: Vec<bool> = (0..recs.len()).map(|_| p.next()).collect();
        let got: Vec<bool> = recs.iter().map(pick).collect();
        assert_eq!(got[1..], expected[1..], "{link}");
    }
    let theta: Vec<bool> = recs[1..].iter().map(|r| r.theta).collect();
    assert_eq!(
        stats.longest_blackout_up as usize,
        BlackoutStats::from_arrivals(&theta).longest
    );
    let gamma: Vec<bool> = recs[1..recs.len() - 1].iter().map(|r| r.gamma).collect();
    assert_eq!(
        stats.longest_blackout_down as usize,
        BlackoutStats::from_arrivals(&gamma).longest
    );
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    let mut cfg = SimConfig::new(
        "segway-nonlinear",
        safeloop::sim::ControllerKind::None,
        "step:0.5".parse().unwrap(),
        "gilbert-elliott:0.02,0.1,0.1,0.95".parse().unwrap(),
    );
    cfg.disturbance = DisturbanceMode::Uniform;
    cfg.duration = 2.0;
    let a = cfg.run_one(3, true).unwrap();
    let b = cfg.run_one(3, true).unwrap();
    let c = cfg.run_one(4, true).unwrap();
    let bits = |recs: &[StepRecord]| -> Vec<u64> {
        recs.iter()
            .flat_map(|r| r.x.iter().chain(&r.x_meas).chain(&r.u).chain(&r.y))
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&a.2), bits(&b.2));
    assert_eq!(a.1, b.1);
    assert_ne!(bits(&a.2), bits(&c.2), "the seed must matter");
}

#[test]
fn a_batch_sums_its_runs_in_seed_order() {
    let mut cfg = segway_cfg("bernoulli:0.3");
    cfg.disturbance = DisturbanceMode::Vertices;
    cfg.duration = 2.0;
    cfg.seed = 11;
    let batch = run_batch(&cfg, 4, &|| ()).unwrap();
    let singles: Vec<_> = (0..4)
        .map(|k| cfg.run_one(11 + k, false).unwrap().1)
        .collect();
    assert_eq!(batch.runs, singles);
    let s = &batch.summary;
    assert_eq!(s.runs, 4);
    assert_eq!(
        s.violations,
        singles.iter().map(|r| r.violations).sum::<u64>()
    );
    assert_eq!(
        s.longest_blackout.uplink,
        singles.iter().map(|r| r.longest_blackout_up).max().unwrap()
    );
    let max_tilt = singles.iter().map(|r| r.max_abs[0]).fold(0.0, f64::max);
    assert_eq!(s.outputs[0].max_abs, max_tilt);
    assert_eq!(batch.first.len() as u64, s.steps + 1);
    assert_eq!(batch.first, cfg.run_one(11, true).unwrap().2);
}

#[test]
fn disturbances_stay_in_w_and_vertices_are_vertices() {
    let bw = DMatrix::from_row_slice(3, 2, &[0.5, 0.0, 0.0, 2.0, 1.0, 1.0]);
    let mut vert = Disturbance::new(DisturbanceMode::Vertices, bw.clone(), 5);
    let mut unif = Disturbance::new(DisturbanceMode::Uniform, bw.clone(), 5);
    let mut none = Disturbance::new(DisturbanceMode::None, bw.clone(), 5);
    let pinv = bw.clone().pseudo_inverse(1e-12).unwrap();
    let (mut seen_pos, mut seen_neg) = (false, false);
    for _ in 0..200 {
        let wbar = &pinv * vert.draw();
        for v in wbar.iter() {
            assert!((v.abs() - 1.0).abs() < 1e-9, "vertex coordinate {v}");
            seen_pos |= *v > 0.0;
            seen_neg |= *v < 0.0;
        }
        let wbar = &pinv * unif.draw();
        assert!(wbar.iter().all(|v| v.abs() <= 1.0 + 1e-9));
        assert_eq!(none.draw(), DVector::zeros(3));
    }
    assert!(seen_pos && seen_neg);
}

#[test]
fn bad_parts_are_refused_with_the_field_named() {
    let model = double_integrator();
    let plant = Box::new(LinearPlant::new(model.clone(), DVector::zeros(2)));
    let (parts, _, _) = parts_with(plant, &[1], &[1], vec![0.0, f64::NAN], 3);
    let e = Engine::new(parts).err().unwrap().to_string();
    assert!(e.contains("x0"), "{e}");

    let mut cfg = segway_cfg("perfect");
    cfg.reference = Reference::Const {
        value: vec![1.0, 2.0],
    };
    let e = cfg.run_one(1, false).err().unwrap().to_string();
    assert!(e.contains("--reference"), "{e}");
    cfg.reference = "step:1".parse().unwrap();
    cfg.duration = f64::INFINITY;
    let e = cfg.run_one(1, false).err().unwrap().to_string();
    assert!(e.contains("--duration"), "{e}");
    cfg.duration = 1.0;
    cfg.uplink = ChannelSpec::Trace {
        path: "/nonexistent/safeloop.trace".into(),
    };
    let e = cfg.run_one(1, false).err().unwrap().to_string();
    assert!(
        e.contains("uplink channel") && e.contains("safeloop.trace"),
        "{e}"
    );
}
