//! The sans-IO plant process against the simulator's plants stepped by hand: the same
//! trajectory bit for bit, bad inputs refused and held, out-of-order messages ignored.

use nalgebra::DVector;
use plant::builtin;
use plant::disturbance::{Disturbance, DisturbanceMode, StreamSeeds};
use plant::process::{InputError, PlantProcess, ProcessError, VIOLATION_TOLERANCE};
use plant::{Loop, Plant};

const SESSION: u64 = 0xfeed;

fn build(name: &str, lp: Loop, mode: DisturbanceMode, seed: u64) -> (Box<dyn Plant>, Disturbance) {
    let seeds = StreamSeeds::from_seed(seed);
    let plant = builtin::plant(name, lp, None, seeds.sensors).expect("builtin plant");
    let d = Disturbance::new(mode, plant.model().bw.clone(), seeds.disturbance);
    (plant, d)
}

fn input(k: u64, m: usize) -> Vec<f64> {
    (0..m)
        .map(|i| 0.3 * ((k as f64) * 0.05 + i as f64).sin())
        .collect()
}

/// One step of the simulator's engine, done by hand: record from the true state, draw w,
/// advance unless fallen, measure once.
struct ByHand {
    plant: Box<dyn Plant>,
    dist: Disturbance,
    meas: DVector<f64>,
}

impl ByHand {
    fn new(mut plant: Box<dyn Plant>, dist: Disturbance, x0: &[f64]) -> Self {
        plant.reset(&DVector::from_column_slice(x0));
        // x_0 is the known initial condition: reported as given, never measured.
        let meas = DVector::from_column_slice(x0);
        ByHand { plant, dist, meas }
    }

    /// (x, x_meas, y, x_meas of the next step, fallen before the step)
    fn step(&mut self, u: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, bool) {
        let u = DVector::from_column_slice(u);
        let x = self.plant.state().as_slice().to_vec();
        let x_meas = self.meas.as_slice().to_vec();
        let y = self.plant.constrained_output(&u).as_slice().to_vec();
        let w = self.dist.draw();
        let fallen = self.plant.fallen();
        if !fallen {
            self.plant.step(&u, &w);
        }
        self.meas = self.plant.measure();
        (x, x_meas, y, self.meas.as_slice().to_vec(), fallen)
    }
}

fn same_trajectory(name: &str, lp: Loop, mode: DisturbanceMode, x0: &[f64], steps: u64) {
    let (p1, d1) = build(name, lp, mode, 7);
    let (p2, d2) = build(name, lp, mode, 7);
    let m = p1.model().m();
    let mut proc = PlantProcess::new(p1, d1, x0).expect("process");
    let mut hand = ByHand::new(p2, d2, x0);

    let hello = proc.on_hello(SESSION);
    assert_eq!((hello.session, hello.step), (SESSION, 0));
    assert_eq!(hello.x, hand.meas.as_slice(), "{name}: x_0 as given");
    for k in 0..steps {
        let u = input(k, m);
        let st = proc.on_input(SESSION, k, &u).expect("accepted");
        assert_eq!(st.refused, None);
        let (x, x_meas, y, next_meas, fallen) = hand.step(&u);
        let r = &st.record;
        assert_eq!(r.step, k);
        assert_eq!(r.x, x, "{name}: true state of step {k}");
        assert_eq!(r.x_meas, x_meas, "{name}: measured state of step {k}");
        assert_eq!(r.u, u);
        assert_eq!(r.y, y, "{name}: constrained output of step {k}");
        assert_eq!(r.fallen, fallen);
        assert_eq!(st.state.step, k + 1);
        assert_eq!(st.state.x, next_meas, "{name}: reported x_{}", k + 1);
    }
    assert_eq!(proc.true_state(), hand.plant.state().as_slice());
    assert_eq!(proc.stats().steps, steps);
}

#[test]
fn linear_segway_follows_the_hand_stepped_trajectory_bit_for_bit() {
    same_trajectory(
        "segway",
        Loop::PreStabilized,
        DisturbanceMode::Uniform,
        &[0.0, 0.01, 0.0, 0.0],
        2000,
    );
    same_trajectory(
        "segway",
        Loop::OpenLoop,
        DisturbanceMode::Vertices,
        &[0.0; 4],
        300,
    );
}

#[test]
fn nonlinear_segway_follows_the_hand_stepped_trajectory_bit_for_bit() {
    // Sensor noise (seeded) and quantization: each state is measured exactly once.
    same_trajectory(
        "segway-nonlinear",
        Loop::PreStabilized,
        DisturbanceMode::Uniform,
        &[0.0, 0.02, 0.0, 0.0],
        1000,
    );
}

#[test]
fn double_integrator_follows_the_hand_stepped_trajectory_bit_for_bit() {
    same_trajectory(
        "double-integrator",
        Loop::PreStabilized,
        DisturbanceMode::Vertices,
        &[0.5, -0.2],
        1000,
    );
}

#[test]
fn repeated_hellos_answer_the_same_measurement_and_keep_the_state() {
    let (p, d) = build(
        "segway-nonlinear",
        Loop::PreStabilized,
        DisturbanceMode::Uniform,
        3,
    );
    let mut proc = PlantProcess::new(p, d, &[0.0, 0.05, 0.0, 0.0]).expect("process");
    let a = proc.on_hello(1);
    let b = proc.on_hello(1);
    assert_eq!(a, b);
    for k in 0..50 {
        proc.on_input(1, k, &[0.1]).expect("step");
    }
    let before = proc.true_state();
    // An actuator restart: the plant is physical, it keeps its state; steps restart at 0.
    let c = proc.on_hello(2);
    assert_eq!((c.session, c.step), (2, 0));
    assert_eq!(proc.true_state(), before);
    assert_eq!(proc.stats().sessions, 2);
    let st = proc
        .on_input(2, 0, &[0.0])
        .expect("first input of session 2");
    assert_eq!(st.record.x, before);
    assert_eq!(st.record.x_meas, c.x);
}

#[test]
fn bad_inputs_are_refused_and_the_previous_input_is_held() {
    let (p1, d1) = build("segway", Loop::PreStabilized, DisturbanceMode::Uniform, 5);
    let (p2, d2) = build("segway", Loop::PreStabilized, DisturbanceMode::Uniform, 5);
    let x0 = [0.0; 4];
    let mut proc = PlantProcess::new(p1, d1, &x0).expect("process");
    let mut hand = ByHand::new(p2, d2, &x0);
    proc.on_hello(SESSION);

    // Before any valid input the held input is zero.
    let st = proc.on_input(SESSION, 0, &[f64::NAN]).expect("advances");
    assert!(
        matches!(
            st.refused,
            Some(InputError::NonFinite {
                step: 0,
                index: 0,
                ..
            })
        ),
        "{:?}",
        st.refused
    );
    assert_eq!(st.record.u, vec![0.0]);
    let (x, ..) = hand.step(&[0.0]);
    assert_eq!(st.record.x, x);

    let st = proc.on_input(SESSION, 1, &[0.4]).expect("valid");
    assert_eq!(st.refused, None);
    hand.step(&[0.4]);

    for (k, bad) in [
        (2, vec![0.1, 0.2]),
        (3, vec![]),
        (4, vec![f64::INFINITY]),
        (5, vec![f64::NEG_INFINITY]),
    ] {
        let st = proc.on_input(SESSION, k, &bad).expect("advances");
        let e = st.refused.expect("refused");
        match (&e, bad.len()) {
            (
                InputError::Length {
                    expected: 1, got, ..
                },
                n,
            ) => assert_eq!(*got, n),
            (InputError::NonFinite { index: 0, .. }, 1) => {}
            other => panic!("unexpected refusal {other:?}"),
        }
        assert!(e.to_string().contains(&format!("step {k}")), "{e}");
        assert_eq!(st.record.u, vec![0.4], "held");
        let (x, _, y, next, _) = hand.step(&[0.4]);
        assert_eq!(st.record.x, x);
        assert_eq!(st.record.y, y);
        assert_eq!(st.state.x, next);
        assert_eq!(st.state.step, k + 1, "still in lock-step");
    }
    assert_eq!(proc.stats().refused, 5);
    assert_eq!(proc.stats().steps, 6);
    assert_eq!(proc.stats().ignored, 0);
}

#[test]
fn out_of_order_messages_are_ignored_and_the_plant_does_not_move() {
    let (p, d) = build(
        "double-integrator",
        Loop::PreStabilized,
        DisturbanceMode::None,
        1,
    );
    let mut proc = PlantProcess::new(p, d, &[0.1, 0.0]).expect("process");
    let e = proc.on_input(1, 0, &[0.0]).expect_err("no HELLO yet");
    assert!(matches!(e, ProcessError::NoSession { .. }), "{e:?}");

    proc.on_hello(1);
    // After HELLO the first input sets the step (an actuator that re-HELLOs goes on at its own).
    let st = proc.on_input(1, 40, &[0.5]).expect("re-synchronized");
    assert_eq!(st.state.step, 41);
    let x = proc.true_state();
    for (session, step, want) in [(1, 40, "duplicate"), (1, 43, "gap"), (2, 41, "session")] {
        let e = proc.on_input(session, step, &[0.5]).expect_err(want);
        match (want, &e) {
            ("duplicate" | "gap", ProcessError::Step { expected: 41, got }) => {
                assert_eq!(*got, step)
            }
            (
                "session",
                ProcessError::WrongSession {
                    current: 1, got: 2, ..
                },
            ) => {}
            _ => panic!("{want}: {e:?}"),
        }
        assert_eq!(proc.true_state(), x, "{want}: the plant must not move");
    }
    assert!(proc.on_input(1, 41, &[0.5]).is_ok());
    assert!(!proc.on_bye(2), "BYE of another session");
    assert!(proc.on_bye(1));
    assert!(matches!(
        proc.on_input(1, 42, &[0.5]),
        Err(ProcessError::NoSession { .. })
    ));
    assert_eq!(proc.stats().ignored, 5);
    assert_eq!(proc.stats().steps, 2);
    // The step of the next state must be nameable.
    proc.on_hello(3);
    assert!(matches!(
        proc.on_input(3, u64::MAX, &[0.0]),
        Err(ProcessError::Step { .. })
    ));
}

#[test]
fn statistics_count_violations_with_the_simulators_tolerance() {
    // Double integrator: velocity limited to [-10, 10]; the pre-stabilized loop tracks a
    // constant input, so a large one drives the velocity past the limit.
    let (p, d) = build(
        "double-integrator",
        Loop::PreStabilized,
        DisturbanceMode::None,
        1,
    );
    let model = p.model().clone();
    let mut proc = PlantProcess::new(p, d, &[0.0, 0.0]).expect("process");
    proc.on_hello(1);
    let mut violations = 0;
    let mut max_excess: f64 = 0.0;
    let mut max_abs = vec![0.0f64; model.p()];
    for k in 0..3000 {
        let u = [if k < 1500 { 40.0 } else { 0.0 }];
        let st = proc.on_input(1, k, &u).expect("step");
        let y = DVector::from_column_slice(&st.record.y);
        let excess = model.excess(&y);
        let violated = excess
            .iter()
            .zip(model.h_rhs.iter())
            .any(|(e, h)| *e > VIOLATION_TOLERANCE * h.abs().max(1.0));
        assert_eq!(st.record.violation, violated, "step {k}");
        let signed = (&model.h * &y - &model.h_rhs).max();
        assert_eq!(st.record.max_excess, signed);
        violations += u64::from(violated);
        max_excess = max_excess.max(excess.max());
        for (m, v) in max_abs.iter_mut().zip(y.iter()) {
            *m = m.max(v.abs());
        }
    }
    let s = proc.stats();
    assert!(
        violations > 0,
        "the test must drive the plant past its limit"
    );
    assert_eq!(s.violations, violations);
    assert_eq!(s.max_excess, max_excess);
    assert_eq!(s.max_abs_y, max_abs);
    assert!(!s.fallen);
    let json = serde_json::to_value(s).expect("json");
    for key in ["steps", "violations", "max_excess", "max_abs_y", "fallen"] {
        assert!(json.get(key).is_some(), "{key} in {json}");
    }
}

#[test]
fn a_fallen_segway_stops_but_the_disturbance_stream_goes_on() {
    let (p1, d1) = build(
        "segway-nonlinear",
        Loop::OpenLoop,
        DisturbanceMode::Uniform,
        9,
    );
    let (p2, d2) = build(
        "segway-nonlinear",
        Loop::OpenLoop,
        DisturbanceMode::Uniform,
        9,
    );
    let x0 = [0.0, 0.3, 0.0, 0.0];
    let mut proc = PlantProcess::new(p1, d1, &x0).expect("process");
    let mut hand = ByHand::new(p2, d2, &x0);
    proc.on_hello(1);
    let mut fell_at = None;
    for k in 0..2000 {
        let st = proc.on_input(1, k, &[0.0]).expect("step");
        let (x, ..) = hand.step(&[0.0]);
        assert_eq!(st.record.x, x);
        if st.state.fallen && fell_at.is_none() {
            fell_at = Some(k);
        }
    }
    let k = fell_at.expect("an uncontrolled Segway tilted 0.3 rad falls");
    assert!(proc.stats().fallen);
    assert!(k < 1999);
    let x = proc.true_state();
    proc.on_input(1, 2000, &[5.0]).expect("step");
    assert_eq!(proc.true_state(), x, "a fallen plant does not move");
}

#[test]
fn x0_must_fit_the_model() {
    let (p, d) = build("segway", Loop::PreStabilized, DisturbanceMode::None, 1);
    let e = PlantProcess::new(p, d, &[0.0; 3]).expect_err("3 of 4");
    assert!(
        e.to_string().contains("3 entries") && e.to_string().contains("4 states"),
        "{e}"
    );
    let (p, d) = build("segway", Loop::PreStabilized, DisturbanceMode::None, 1);
    let e = PlantProcess::new(p, d, &[0.0, f64::NAN, 0.0, 0.0]).expect_err("NaN");
    assert!(e.to_string().contains("entry 1"), "{e}");
}

#[test]
fn stream_seeds_are_derived_as_the_simulator_derives_them() {
    // Golden values of `safeloop sim`'s RunSeeds (splitmix64 of the seed xor a tag): a change
    // here means `--seed S` no longer draws what the simulator draws.
    let s = StreamSeeds::from_seed(1);
    assert_eq!(s.disturbance, 0x1929_0e2c_de75_1678);
    assert_eq!(s.sensors, 0x2fc8_5e0d_567f_775e);
    let s = StreamSeeds::from_seed(42);
    assert_eq!(s.disturbance, 0xa8e0_5ce0_2438_2df4);
    assert_eq!(s.sensors, 0x88e1_b43f_9604_5772);
}
