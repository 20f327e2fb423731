use nalgebra::{DMatrix, DVector};

use super::linear::{self, SEGWAY_A_OL, SEGWAY_B_OL};
use super::*;
use crate::lqr::spectral_radius;
use crate::model::Plant;
use crate::thesis::Loop;

fn v(x: &[f64]) -> DVector<f64> {
    DVector::from_row_slice(x)
}

fn segway(lp: Loop, period: f64, sensors: SensorModel, seed: u64) -> NonlinearSegway {
    NonlinearSegway::new(SegwayParams::A2, sensors, lp, Some(period), seed).unwrap()
}

#[test]
fn linearization_reproduces_a2() {
    let (a, b) = SegwayParams::A2.linearize_discrete(0.01).unwrap();
    let mut table = String::from("entry      A.2      model    rel.err\n");
    let mut worst: f64 = 0.0;
    for i in 0..4 {
        for j in 0..5 {
            let (want, got, name) = if j < 4 {
                (SEGWAY_A_OL[i][j], a[(i, j)], format!("A({i},{j})"))
            } else {
                (SEGWAY_B_OL[i], b[(i, 0)], format!("B({i})  "))
            };
            let checked = want.abs() > 0.01;
            let rel = if want != 0.0 {
                (got - want) / want
            } else {
                f64::NAN
            };
            if checked {
                worst = worst.max(rel.abs());
            }
            let mark = if checked || want == 0.0 { ' ' } else { '*' };
            let rel_s = if want == 0.0 {
                format!("abs {:+.1e}", got - want)
            } else {
                format!("{:+.2}%", 100.0 * rel)
            };
            table += &format!("{name}  {want:+.4}  {got:+.6}  {rel_s}{mark}\n");
        }
    }
    println!("{table}");
    // The docs (README, `segway::linear`) say "within 0.13%": this pins it.
    assert!(worst < 0.0013, "worst relative error {worst}\n{table}");
    // The wheel angle never feeds back (rolling on flat ground): column 0 is e_1.
    for i in 0..4 {
        let want = if i == 0 { 1.0 } else { 0.0 };
        assert!((a[(i, 0)] - want).abs() < 1e-12, "A({i},0) = {}", a[(i, 0)]);
    }
}

#[test]
fn linearization_matches_analytic_jacobian() {
    // Independent check of the central differences: the hand-derived linear model.
    let p = SegwayParams::A2;
    let jr = 2.0 * p.gear_ratio.powi(2) * p.rotor_inertia;
    let m11 = (p.wheel_mass + p.body_mass) * p.wheel_radius.powi(2) + p.wheel_inertia + jr;
    let m12 = p.body_mass * p.wheel_radius * p.com_height - jr;
    let m22 = p.body_mass * p.com_height.powi(2) + p.body_inertia + jr;
    let det = m11 * m22 - m12 * m12;
    let (pp, qq, ss) = (m22 / det, -m12 / det, m11 / det);
    let g = p.body_mass * p.gravity * p.com_height;
    let alpha = 2.0 * p.gear_ratio * p.torque_constant / p.armature_resistance;
    let beta = 2.0
        * (p.gear_ratio.powi(2) * p.torque_constant * p.back_emf_constant / p.armature_resistance
            + p.gear_friction);
    let bw = p.rolling_friction;
    let want_a = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.0,
            0.0,
            1.0,
            0.0, //
            0.0,
            0.0,
            0.0,
            1.0, //
            0.0,
            qq * g,
            -(beta + bw) * pp + beta * qq,
            beta * (pp - qq), //
            0.0,
            ss * g,
            -(beta + bw) * qq + beta * ss,
            beta * (qq - ss),
        ],
    );
    let want_b = DMatrix::from_row_slice(4, 1, &[0.0, 0.0, alpha * (pp - qq), alpha * (qq - ss)]);
    let (ac, bc) = p.linearize();
    assert!(
        (&ac - &want_a).amax() < 1e-6 * want_a.amax(),
        "{ac}\n{want_a}"
    );
    assert!(
        (&bc - &want_b).amax() < 1e-6 * want_b.amax(),
        "{bc}\n{want_b}"
    );
}

#[test]
fn small_motion_follows_the_linearization() {
    // RK4 with the voltage held must agree with the exact ZOH of the Jacobian up to
    // second-order terms in the state.
    let (a, b) = SegwayParams::A2.linearize_discrete(0.005).unwrap();
    let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::IDEAL, 0);
    let x0 = v(&[0.01, 1e-3, -0.02, 0.01]);
    s.reset(&x0);
    let u = v(&[0.5]);
    s.step(&u, &v(&[0.0; 4]));
    let want = &a * &x0 + &b * &u;
    assert!(
        (s.state() - &want).amax() < 1e-7,
        "{} vs {}",
        s.state(),
        want
    );
}

#[test]
fn falls_from_large_tilt_and_freezes() {
    let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::default(), 1);
    s.reset(&v(&[0.0, 1.0, 0.0, 0.0]));
    assert!(!s.fallen());
    let zero_u = v(&[0.0]);
    let zero_w = v(&[0.0; 4]);
    let mut steps = 0;
    while !s.fallen() && steps < 2000 {
        s.step(&zero_u, &zero_w);
        steps += 1;
    }
    assert!(s.fallen(), "did not fall in {steps} steps: {}", s.state());
    // Falling forward from 1 rad takes a fraction of a second.
    assert!(steps < 200, "{steps}");
    let frozen = s.state();
    assert!(frozen[1] > std::f64::consts::FRAC_PI_2);
    for _ in 0..10 {
        s.step(&v(&[5.0]), &v(&[0.1; 4]));
    }
    assert_eq!(s.state(), frozen);
    s.reset(&v(&[0.0; 4]));
    assert!(!s.fallen());
}

#[test]
fn voltage_saturates_at_11_volts() {
    // Open loop: 20 V and 11 V give the same motion.
    let run = |u: f64| {
        let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::IDEAL, 0);
        for _ in 0..20 {
            s.step(&v(&[u]), &v(&[0.0; 4]));
        }
        (s.state(), s.applied_voltage())
    };
    let (x20, a20) = run(20.0);
    let (x11, a11) = run(11.0);
    let (x5, _) = run(5.0);
    assert_eq!(x20, x11);
    assert_eq!((a20, a11), (11.0, 11.0));
    assert!((x5 - &x11).amax() > 1e-3);
    let (xm, am) = run(-30.0);
    assert_eq!(am, -11.0);
    assert_eq!(xm, run(-11.0).0);

    // Pre-stabilized: the constrained output reports the commanded voltage, the plant gets
    // the saturated one.
    let mut s = segway(Loop::PreStabilized, 0.005, SensorModel::IDEAL, 0);
    let (k, nr) = linear::segway_nonlinear_inner_loop(0.005).unwrap();
    let x0 = v(&[0.0, 0.05, 0.0, 0.0]);
    s.reset(&x0);
    let big = v(&[20.0]);
    let y = s.constrained_output(&big);
    let want = -(&k * &x0)[(0, 0)] + nr[(0, 0)] * 20.0;
    assert_eq!(y[0], 0.05);
    assert!((y[1] - want).abs() < 1e-12, "{} vs {want}", y[1]);
    assert!(want.abs() > VOLTAGE_LIMIT, "{want}");
    s.step(&big, &v(&[0.0; 4]));
    assert_eq!(s.applied_voltage(), VOLTAGE_LIMIT * want.signum());
}

#[test]
fn same_seed_gives_identical_measurements() {
    let run = |seed: u64| {
        let mut s = segway(Loop::PreStabilized, 0.005, SensorModel::default(), seed);
        s.reset(&v(&[0.0, 0.02, 0.0, 0.0]));
        let mut out = Vec::new();
        for k in 0..200 {
            out.push(s.measure());
            s.step(&v(&[if k > 50 { 1.0 } else { 0.0 }]), &v(&[0.0; 4]));
        }
        out
    };
    let (a, b, c) = (run(42), run(42), run(43));
    let bits = |m: &Vec<DVector<f64>>| -> Vec<u64> {
        m.iter()
            .flat_map(|x| x.iter().map(|v| v.to_bits()))
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn sensors_quantize_and_add_noise() {
    let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::default(), 9);
    let x = v(&[0.3, 0.01, 0.0, 0.0]);
    s.reset(&x);
    let step = std::f64::consts::TAU / 1920.0;
    let mut tilt_err = Vec::new();
    for _ in 0..400 {
        s.reset(&x);
        let m = s.measure();
        // Encoder reading of theta - psi is a whole number of counts.
        let enc = m[0] - m[1];
        assert!((enc / step - (enc / step).round()).abs() < 1e-6);
        assert!((enc - (x[0] - x[1])).abs() <= step / 2.0 + 1e-12);
        tilt_err.push(m[1] - x[1]);
    }
    let sd = (tilt_err.iter().map(|e| e * e).sum::<f64>() / tilt_err.len() as f64).sqrt();
    assert!((sd - 1e-3).abs() < 2e-4, "tilt noise sd {sd}");
}

#[test]
fn prestabilized_robot_balances_and_tracks() {
    for period in [0.01, 0.005] {
        let mut s = segway(Loop::PreStabilized, period, SensorModel::default(), 5);
        s.reset(&v(&[0.0, 0.03, 0.0, 0.0]));
        let steps = (8.0 / period) as usize;
        // v = 0.5 rad of wheel angle (1.7 cm), well inside the constraints.
        let mut max_tilt: f64 = 0.0;
        for k in 0..steps {
            s.step(&v(&[if k * 2 > steps { 0.5 } else { 0.0 }]), &v(&[0.0; 4]));
            max_tilt = max_tilt.max(s.state()[1].abs());
        }
        println!("T={period}: max tilt {max_tilt}, final {}", s.state());
        assert!(!s.fallen());
        assert!(max_tilt < 0.05, "T={period}: max tilt {max_tilt}");
        let x = s.state();
        assert!(
            (x[0] - 0.5).abs() < 0.05,
            "T={period}: wheel angle {}",
            x[0]
        );
        assert!(x[1].abs() < 0.01, "T={period}: tilt {}", x[1]);
    }
}

#[test]
fn inner_loop_stabilizes_the_nonlinear_linearization() {
    for period in [0.01, 0.005, 0.001] {
        let (a, b) = SegwayParams::A2.linearize_discrete(period).unwrap();
        let (k, _) = linear::segway_inner_loop(period).unwrap();
        let rho = spectral_radius(&(&a - &b * &k)).unwrap();
        assert!(rho < 1.0, "T={period}: rho {rho}");
    }
}

#[test]
fn dlqr_on_consistent_linearization() {
    // The comparison quoted in the docs of builtin::SEGWAY_K.
    let (a, b) = SegwayParams::A2.linearize_discrete(0.01).unwrap();
    let q = DMatrix::from_diagonal(&v(&linear::SEGWAY_Q));
    let r = DMatrix::from_element(1, 1, linear::SEGWAY_R);
    let k = crate::lqr::dlqr(&a, &b, &q, &r).unwrap();
    println!("dlqr K on the linearization at 10 ms: {k}");
    for (j, w) in [-2.8927, -75.7304, -2.1380, -8.4451].iter().enumerate() {
        assert!((k[(0, j)] - w).abs() < 0.01 * w.abs(), "{k}");
    }
}

#[test]
fn rejects_bad_parameters() {
    let mut p = SegwayParams::A2;
    p.com_height = -0.1;
    let err = NonlinearSegway::new(p, SensorModel::default(), Loop::OpenLoop, None, 0)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("com_height") && err.contains("positive"),
        "{err}"
    );
    let sm = SensorModel {
        tilt_noise_std: f64::NAN,
        ..SensorModel::default()
    };
    let err = NonlinearSegway::new(SegwayParams::A2, sm, Loop::OpenLoop, None, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("tilt_noise_std"), "{err}");
}
