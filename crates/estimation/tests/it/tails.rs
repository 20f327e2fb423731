//! Thesis ch. 2 on the toy system A = 1.2: thresholds, the tail exponent, Hill and log-log
//! estimates, the Gaussian comparison, vector forms against the scalar ones.

use std::time::Instant;

use estimation::intermittent::{Arrivals, Gain, ScalarEstimator, VectorSystem};
use estimation::{lyapunov, mean_square, tail};
use nalgebra::DMatrix;

const A: f64 = 1.2;
const A_KC: f64 = 0.5;
const GAMMA: f64 = 0.4;

#[test]
fn toy_thresholds_in_gamma() {
    let lyap = lyapunov::scalar_threshold(A, A_KC).unwrap();
    let ms = mean_square::scalar_threshold(A, A_KC).unwrap();
    // Independent check: the exponent and the factor change sign exactly there.
    assert!(lyapunov::scalar_exponent(A, A_KC, lyap).abs() < 1e-12);
    assert!((mean_square::scalar_factor(A, A_KC, ms) - 1.0).abs() < 1e-12);
    assert!(lyapunov::scalar_exponent(A, A_KC, lyap + 1e-3) < 0.0);
    assert!(mean_square::scalar_factor(A, A_KC, ms - 1e-3) > 1.0);
    // Mean-square stability is the stricter condition (thesis 2.3).
    assert!(lyap < ms, "lyapunov {lyap} ms {ms}");
    println!(
        "toy A = {A}, A-KC = {A_KC}: lyapunov threshold {lyap:.6}, mean-square threshold {ms:.6}"
    );
    // gamma_c of the optimal estimator (R = 0, K = A): 1 - 1/A^2, from the Riccati bisection.
    let sys = VectorSystem {
        a: DMatrix::from_element(1, 1, A),
        c: DMatrix::from_element(1, 1, 1.0),
        q: DMatrix::from_element(1, 1, 1.0),
        r: DMatrix::from_element(1, 1, 0.0),
    };
    let gc = mean_square::critical_rate(&sys).unwrap();
    assert!((gc.lower_bound - (1.0 - 1.0 / (A * A))).abs() < 1e-12);
    assert!((gc.riccati - gc.lower_bound).abs() < 5e-3, "{gc:?}");
}

#[test]
fn tail_exponent_solves_the_kesten_equation() {
    for (a, f, g) in [
        (1.2, 0.5, 0.4),
        (1.2, 0.5, 0.9),
        (2.0, 0.3, 0.7),
        (1.2, -0.5, 0.4),
    ] {
        let alpha = tail::kesten_exponent(a, f, g).unwrap();
        let lhs = (1.0 - g) * f64::powf(a.abs(), alpha) + g * f64::powf(f.abs(), alpha);
        assert!(
            (lhs - 1.0).abs() < 1e-9,
            "({a}, {f}, {g}): alpha {alpha}, lhs {lhs}"
        );
        // (2.10) is E F^2 < 1: mean-square stable exactly when alpha > 2.
        assert_eq!(mean_square::scalar_factor(a, f, g) < 1.0, alpha > 2.0);
    }
    // A - KC = 0 (K = A): the closed form r̄ = log(1/(1-gamma)) / log A of Proposition 2.1.
    let alpha = tail::kesten_exponent(1.2, 0.0, 0.4).unwrap();
    assert!((alpha - (1.0f64 / 0.6).ln() / 1.2f64.ln()).abs() < 1e-9);
    // No tail exponent without a stationary error.
    assert!(tail::kesten_exponent(1.2, 0.5, 0.1).is_err());
}

/// The run of the CLI contract's case: long enough for Hill and the log-log fit to pin the
/// exponent (SAFELOOP_FULL=1: ten times longer).
fn toy_run(steps: usize) -> Vec<f64> {
    ScalarEstimator::toy(A, A_KC).simulate(Arrivals::Bernoulli(GAMMA), 1000, steps, 7)
}

#[test]
fn hill_and_loglog_agree_with_the_equation() {
    let started = Instant::now();
    let steps = if crate::full() {
        100_000_000
    } else {
        10_000_000
    };
    let errors = toy_run(steps);
    let alpha = tail::kesten_exponent(A, A_KC, GAMMA).unwrap();
    let est = tail::estimate(&errors, 20, 0.002).unwrap();
    println!(
        "alpha {alpha:.4}; hill {:?}; loglog {:?}; {:?}",
        est.hill,
        est.loglog,
        started.elapsed()
    );
    assert!(est.hill.contains(alpha), "hill {:?} vs {alpha}", est.hill);
    assert!(
        est.loglog.contains(alpha),
        "loglog {:?} vs {alpha}",
        est.loglog
    );
    assert!(est.hill.overlaps(&est.loglog));
    // The default size stays within the test budget; the full run is ten times longer.
    assert!(crate::full() || started.elapsed().as_secs() < 20);
}

#[test]
fn heavier_than_the_gaussian_of_the_same_variance() {
    let errors = toy_run(2_000_000);
    let far = tail::gaussian_comparison(&errors, 1e-4).unwrap();
    let near = tail::gaussian_comparison(&errors, 1e-1).unwrap();
    println!("1e-4: {far:?}\n1e-1: {near:?}");
    // Proposition 2.1 (|A| > 1, gamma < 1): the far quantile exceeds the Gaussian's, and the
    // excess grows into the tail.
    assert!(far.ratio > 1.2, "{far:?}");
    assert!(far.ratio > near.ratio);
    // Control: with every packet received the error is Gaussian (AR(1) with coefficient 0.5).
    let gauss =
        ScalarEstimator::toy(A, A_KC).simulate(Arrivals::Bernoulli(1.0), 1000, 2_000_000, 7);
    let g = tail::gaussian_comparison(&gauss, 1e-4).unwrap();
    assert!((g.ratio - 1.0).abs() < 0.05, "{g:?}");
}

#[test]
fn vector_forms_reduce_to_the_scalar_ones() {
    let a = DMatrix::from_element(1, 1, A);
    let f = DMatrix::from_element(1, 1, A_KC);
    let est = lyapunov::vector_exponent(&a, &f, Arrivals::Bernoulli(GAMMA), 20, 20_000, 3).unwrap();
    let exact = lyapunov::scalar_exponent(A, A_KC, GAMMA);
    assert!(est.contains(exact), "{est:?} vs {exact}");
    assert!((lyapunov::norm_bound(&a, &f, GAMMA) - exact).abs() < 1e-12);
    let r = mean_square::vector_radius(&a, &f, GAMMA);
    assert!((r - mean_square::scalar_factor(A, A_KC, GAMMA)).abs() < 1e-12);
}

#[test]
fn vector_lyapunov_below_the_norm_bound() {
    // A rotation-like unstable A where the norm bound (2.9) is loose.
    let a = DMatrix::from_row_slice(2, 2, &[1.1, 1.0, 0.0, 0.9]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let k = DMatrix::from_row_slice(2, 1, &[1.0, 0.2]);
    let f = &a - &k * &c;
    let est = lyapunov::vector_exponent(&a, &f, Arrivals::Bernoulli(0.5), 20, 10_000, 5).unwrap();
    let bound = lyapunov::norm_bound(&a, &f, 0.5);
    assert!(est.hi < bound, "{est:?} vs bound {bound}");
    // The second-moment recursion against a direct Monte Carlo of E e^2 growth is covered by
    // the scalar case; here the radius must exceed the exponent's exp(2 lambda).
    let rho = mean_square::vector_radius(&a, &f, 0.5);
    assert!(rho >= (2.0 * est.lo).exp());
}

#[test]
fn optimal_gain_beats_a_constant_gain() {
    let sys = VectorSystem {
        a: DMatrix::from_row_slice(2, 2, &[1.05, 0.1, 0.0, 0.95]),
        c: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
        q: DMatrix::identity(2, 2) * 0.1,
        r: DMatrix::from_element(1, 1, 0.1),
    };
    let k = sys.predictor_gain().unwrap();
    let arr = Arrivals::Bernoulli(0.7);
    let ms = |v: Vec<f64>| v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64;
    let constant = ms(sys
        .simulate_norms(&Gain::Constant(k), arr, 500, 200_000, 9)
        .unwrap());
    let optimal = ms(sys
        .simulate_norms(&Gain::Optimal, arr, 500, 200_000, 9)
        .unwrap());
    println!("mean square error: constant gain {constant:.4}, optimal {optimal:.4}");
    assert!(optimal < constant);
}

#[test]
fn crossing_the_mean_square_threshold_changes_nothing_qualitative() {
    // Thesis Figs. 2.5-2.6: K = A (A - KC = 0), loss probability 0.99 and 1.01 times 1/A^2.
    let critical = 1.0 / (A * A);
    let quantile = |loss: f64| {
        let errors = ScalarEstimator::toy(A, 0.0).simulate(
            Arrivals::Bernoulli(1.0 - loss),
            1000,
            1_000_000,
            3,
        );
        let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
        abs.sort_unstable_by(f64::total_cmp);
        estimation::stats::sorted_quantile(&abs, 0.999)
    };
    let (below, above) = (0.99 * critical, 1.01 * critical);
    assert!(mean_square::scalar_factor(A, 0.0, 1.0 - below) < 1.0);
    assert!(mean_square::scalar_factor(A, 0.0, 1.0 - above) > 1.0);
    // The tail exponent moves continuously through 2 ...
    let (ab, aa) = (
        tail::kesten_exponent(A, 0.0, 1.0 - below).unwrap(),
        tail::kesten_exponent(A, 0.0, 1.0 - above).unwrap(),
    );
    assert!(ab > 2.0 && aa < 2.0 && ab - aa < 0.2, "{ab} {aa}");
    // ... and the error's 1e-3 quantile barely changes.
    let (qb, qa) = (quantile(below), quantile(above));
    println!("1e-3 quantile of |e|: {qb:.3} (mean-square stable), {qa:.3} (not)");
    assert!(qa / qb < 1.5 && qa / qb > 1.0 / 1.5, "{qb} {qa}");
    // With every packet received, A - KC = 0.99 against 1.01 is the difference between a
    // bounded error and a divergent one.
    let peak = |f: f64| {
        ScalarEstimator::toy(A, f)
            .simulate(Arrivals::Bernoulli(1.0), 0, 5000, 3)
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()))
    };
    assert!(peak(1.01) > 1e6 * peak(0.99));
}
