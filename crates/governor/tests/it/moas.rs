//! Õ∞(i) against its definition (eq. 3.17-3.18), independently of the construction.

use governor::{GovernorError, Moas, MoasOptions};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// σ(F_k) along each constraint row, straight from the definition F_k = C ⊕_{l<=k} A^l W.
fn sigma_by_definition(model: &LinearModel, k: usize) -> DVector<f64> {
    let mut s = DVector::zeros(model.q());
    let mut al = DMatrix::<f64>::identity(model.n(), model.n());
    for _ in 0..=k {
        let img = &model.h * &model.c * &al * &model.bw; // q x d: H C A^l Bw
        for l in 0..model.q() {
            s[l] += img.row(l).iter().map(|v| v.abs()).sum::<f64>();
        }
        al = &model.a * al;
    }
    s
}

/// Whether z = (x, u) satisfies every defining inequality of Õ∞(i) for k = 0..=k_max, with the
/// worst violation.
fn violation_by_definition(
    model: &LinearModel,
    sig: &[DVector<f64>],
    sig_inf: &DVector<f64>,
    eps: f64,
    z: &DVector<f64>,
    i: usize,
    k_max: usize,
) -> f64 {
    let (n, m) = (model.n(), model.m());
    let mut x = z.rows(0, n).into_owned();
    let u = z.rows(n, m).into_owned();
    let mut worst = f64::NEG_INFINITY;
    for k in 0..=k_max {
        let y = &model.c * &x + &model.d * &u;
        let e = &model.h * y - (&model.h_rhs - &sig[k + i]);
        worst = worst.max(e.max());
        x = &model.a * x + &model.b * &u;
    }
    // O_ε: the steady-state output of u inside (1-ε)(Y ~ F∞).
    let xs = model.equilibrium(&u).unwrap();
    let yss = &model.c * xs + &model.d * &u;
    let e = &model.h * yss - (&model.h_rhs - sig_inf) * (1.0 - eps);
    worst.max(e.max())
}

fn check_against_definition(model: &LinearModel, exact: usize, samples: usize) {
    let opts = MoasOptions {
        exact_blackouts: exact,
        ..Default::default()
    };
    let moas = Moas::build(model, &opts).unwrap();
    let k_max = 400;
    let sig: Vec<DVector<f64>> = (0..=k_max + exact + 1)
        .map(|k| sigma_by_definition(model, k))
        .collect();
    let sig_inf = sigma_by_definition(model, 20_000);
    assert!(
        (&sig_inf - &moas.sigma_inf).amax() < 1e-9,
        "σ(F∞) {} vs {}",
        sig_inf,
        moas.sigma_inf
    );
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let dim = model.n() + model.m();
    for i in 0..=exact {
        let set = moas.set(i);
        assert!(set.rows() > 0);
        println!(
            "{}: i = {i}: t_i <= {}, rows {}",
            model.name,
            set.t_star,
            set.rows()
        );
        let mut outside_detected = 0;
        for _ in 0..samples {
            // A random ray from the interior point 0, cut at the computed boundary.
            let d = DVector::from_fn(dim, |_, _| rng.random_range(-1.0..1.0));
            let ad = &set.poly.a * &d;
            let t_max = (0..set.rows())
                .filter(|&j| ad[j] > 0.0)
                .map(|j| set.poly.b[j] / ad[j])
                .fold(f64::INFINITY, f64::min);
            assert!(t_max.is_finite(), "Õ∞({i}) unbounded along {d}");
            let inside = &d * (t_max * (1.0 - 1e-6));
            let outside = &d * (t_max * (1.0 + 1e-3));
            let v_in =
                violation_by_definition(model, &sig, &sig_inf, opts.epsilon, &inside, i, k_max);
            assert!(
                v_in <= 1e-9,
                "i = {i}: a point of the computed set violates the definition by {v_in}"
            );
            let v_out =
                violation_by_definition(model, &sig, &sig_inf, opts.epsilon, &outside, i, k_max);
            outside_detected += (v_out > 0.0) as usize;
        }
        // Exactness: just outside the computed boundary, the definition is violated.
        assert_eq!(
            outside_detected, samples,
            "i = {i}: the computed set is smaller than Õ∞(i)"
        );
    }
    // The tail set S lies inside every Õ∞(i) (it is used for long blackouts).
    for _ in 0..samples {
        let d = DVector::from_fn(dim, |_, _| rng.random_range(-1.0..1.0));
        let ad = &moas.tail.poly.a * &d;
        let t_max = (0..moas.tail.rows())
            .filter(|&j| ad[j] > 0.0)
            .map(|j| moas.tail.poly.b[j] / ad[j])
            .fold(f64::INFINITY, f64::min);
        let inside = &d * (t_max * (1.0 - 1e-6));
        for i in [0, exact, exact + 200] {
            let sig_i: Vec<DVector<f64>> = (0..=k_max)
                .map(|k| sigma_by_definition(model, k + i))
                .collect();
            let v =
                violation_by_definition(model, &sig_i, &sig_inf, opts.epsilon, &inside, 0, k_max);
            assert!(v <= 1e-9, "tail point violates Õ∞({i}) by {v}");
        }
    }
}

#[test]
fn segway_sets_match_their_definition_up_to_k_400() {
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    check_against_definition(&model, 6, 150);
}

#[test]
fn double_integrator_sets_match_their_definition_up_to_k_400() {
    let model = builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
    check_against_definition(&model, 6, 150);
}

#[test]
fn sets_shrink_with_the_blackout_length() {
    // Thm 3.1 point 1: Õ∞(i+1) ⊆ Õ∞(i); along any ray the boundary moves inwards.
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let moas = Moas::build(
        &model,
        &MoasOptions {
            exact_blackouts: 10,
            ..Default::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let d = DVector::from_fn(5, |_, _| rng.random_range(-1.0..1.0));
        let reach = |i: usize| {
            let s = moas.set(i);
            let ad = &s.poly.a * &d;
            (0..s.rows())
                .filter(|&j| ad[j] > 0.0)
                .map(|j| s.poly.b[j] / ad[j])
                .fold(f64::INFINITY, f64::min)
        };
        for i in 0..10 {
            assert!(reach(i + 1) <= reach(i) * (1.0 + 1e-12));
        }
        assert!(reach(usize::MAX) <= reach(10) * (1.0 + 1e-12));
    }
}

#[test]
fn open_loop_segway_is_rejected_as_unstable() {
    let model = builtin::model("segway", Loop::OpenLoop, None).unwrap();
    match Moas::build(&model, &MoasOptions::default()) {
        Err(GovernorError::NotStable { spectral_radius }) => {
            assert!((spectral_radius - 1.0741).abs() < 1e-3)
        }
        other => panic!("expected NotStable, got {other:?}"),
    }
}

#[test]
fn too_large_disturbance_gives_an_empty_set_error() {
    let mut model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    model.bw *= 10.0;
    let err = Moas::build(&model, &MoasOptions::default()).unwrap_err();
    assert!(matches!(err, GovernorError::EmptySet { .. }), "{err}");
    assert!(
        err.to_string().contains("does not contain the origin"),
        "{err}"
    );
}

#[test]
fn mismatched_dimensions_are_an_error() {
    let mut model = builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
    model.d = DMatrix::zeros(2, 1);
    let err = Moas::build(&model, &MoasOptions::default()).unwrap_err();
    assert!(err.to_string().contains("field D"), "{err}");
    let mut model = builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
    model.h_rhs = DVector::from_vec(vec![1.0]);
    assert!(
        Moas::build(&model, &MoasOptions::default())
            .unwrap_err()
            .to_string()
            .contains("field h")
    );
}

#[test]
fn bad_epsilon_is_an_error() {
    let model = builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
    for eps in [0.0, 1.0, -0.5, f64::NAN] {
        let err = Moas::build(
            &model,
            &MoasOptions {
                epsilon: eps,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(err.to_string().contains("epsilon"), "{err}");
    }
}
