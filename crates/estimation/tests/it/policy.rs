//! Thesis 6.3-6.6: Lemma 6.1's bounds for the thesis' example, value iteration against brute
//! force, the one-step policy against its threshold forms, the finite horizon.

use std::time::Instant;

use estimation::channel::{Channel, Receiver};
use estimation::policy::dp::{self, Transitions};
use estimation::policy::grid::CovarianceGrid;
use estimation::policy::simulate::{Policy, simulate};
use estimation::policy::systems::Example;
use estimation::policy::{Hardware, PowerProblem, bounds, threshold};
use nalgebra::DMatrix;

fn problem(example: Example, receiver: Receiver, hardware: Hardware, mu: f64) -> PowerProblem {
    let channel = Channel {
        alpha: 0.75,
        noise: 0.1,
        gains: vec![1.0, 1.0],
        receiver,
    };
    PowerProblem::new(
        example.system(0.1).unwrap(),
        channel,
        vec![1.0, 1.0],
        hardware,
        mu,
        0.9,
    )
    .unwrap()
}

#[test]
fn lemma_6_1_bounds_of_the_thesis_example() {
    // J = {1, 2}, P_max = 1, s_i = 1, sigma^2 = 0.1, alpha = 0.75 (thesis 6.3 and 6.6).
    let simple = bounds::existence_bounds(
        &problem(
            Example::TwoSegways,
            Receiver::Simple,
            Hardware::Levels(4),
            0.1,
        ),
        &[0, 1],
    )
    .unwrap();
    let sic = bounds::existence_bounds(
        &problem(Example::TwoSegways, Receiver::Sic, Hardware::Levels(4), 0.1),
        &[0, 1],
    )
    .unwrap();
    println!("simple {simple:?}\nsic {sic:?}");
    // Independent closed forms: p_wc = exp(-alpha sigma^2) (6.24); p_mp = p11 (6.20), (6.26 corrected).
    let p_wc = (-0.075f64).exp();
    assert!((simple.p_wc - p_wc).abs() < 1e-12 && (sic.p_wc - p_wc).abs() < 1e-12);
    let bound_wc = (1.0 - p_wc).powf(-0.25);
    assert!((simple.eigenvalue_bound_wc - bound_wc).abs() < 1e-12);
    // Thesis: condition (1) without SIC lambda_u < 1.05, with SIC < 2.6, condition (2) < 1.6.
    assert!(
        (simple.eigenvalue_bound_mp - 1.04).abs() < 0.01,
        "{}",
        simple.eigenvalue_bound_mp
    );
    assert!(
        (sic.eigenvalue_bound_mp - 2.6).abs() < 0.01,
        "{}",
        sic.eigenvalue_bound_mp
    );
    // Condition (2) gives 1.93, not the printed 1.6 (see docs/estimation.md).
    assert!((bound_wc - 1.928).abs() < 1e-3, "{bound_wc}");
    // The Segway (|lambda_u| = e^{0.0626} per subsystem, two of them) meets both with SIC.
    assert!(sic.condition_mp && sic.condition_wc);
}

fn small_grid(p: &PowerProblem) -> CovarianceGrid {
    CovarianceGrid::learn(p, 3, 4, 50, 1).unwrap()
}

#[test]
fn value_iteration_equals_brute_force_on_a_small_grid() {
    for receiver in [Receiver::Simple, Receiver::Sic] {
        let p = problem(Example::TwoSegways, receiver, Hardware::Levels(3), 0.5);
        let grid = small_grid(&p);
        let tr = Transitions::new(&p, &grid).unwrap();
        let vi = dp::value_iteration(&p, &tr, 1e-10, 10_000).unwrap();
        assert!(vi.residual <= 1e-10);
        let (best, _) = dp::brute_force(&p, &tr).unwrap();
        let greedy = dp::evaluate_policy(&p, &tr, &vi.policy).unwrap();
        for d in 0..grid.len() {
            // Within the contraction bound of the residual.
            assert!(
                (vi.value[d] - best[d]).abs() < 1e-8,
                "{} vs {}",
                vi.value[d],
                best[d]
            );
            assert!((greedy[d] - best[d]).abs() < 1e-8);
        }
    }
}

#[test]
fn finite_horizon_tends_to_the_infinite_one() {
    let p = problem(Example::TwoDrones, Receiver::Sic, Hardware::Levels(4), 0.2);
    let grid = CovarianceGrid::learn(&p, 40, 10, 100, 2).unwrap();
    let tr = Transitions::new(&p, &grid).unwrap();
    let vi = dp::value_iteration(&p, &tr, 1e-9, 10_000).unwrap();
    let vmax = vi.value.iter().cloned().fold(0.0, f64::max);
    for k in [1usize, 10, 50] {
        let fh = dp::finite_horizon(&p, &tr, k).unwrap();
        let gap = fh
            .value
            .iter()
            .zip(&vi.value)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // V_K = T^K 0 and |T^K 0 - V| <= beta^K |V|.
        assert!(
            gap <= 0.9f64.powi(k as i32) * vmax + 1e-6,
            "K = {k}: gap {gap}"
        );
    }
    // K = 1 on the grid is the one-step policy at the grid points.
    let fh = dp::finite_horizon(&p, &tr, 1).unwrap();
    for (d, c) in grid.centroids.iter().enumerate() {
        let (u, cost) = p.one_step(c).unwrap();
        assert!(
            (tr.costs[d][fh.policy[d]] - cost).abs() < 1e-9,
            "grid point {d}: {u} vs {}",
            fh.policy[d]
        );
    }
}

/// Block-diagonal covariances of the decoupled system, each block [[s, s/4], [s/4, s]].
fn covariance_grid(values: &[f64]) -> Vec<DMatrix<f64>> {
    let mut out = Vec::new();
    for &a in values {
        for &b in values {
            let mut p = DMatrix::zeros(4, 4);
            for (at, s) in [(0, a), (2, b)] {
                p[(at, at)] = s;
                p[(at + 1, at + 1)] = s;
                p[(at, at + 1)] = s / 4.0;
                p[(at + 1, at)] = s / 4.0;
            }
            out.push(p);
        }
    }
    out
}

#[test]
fn one_step_policy_equals_brute_force_and_its_thresholds() {
    let values: Vec<f64> = (0..12).map(|i| 0.05 * 1.6f64.powi(i)).collect();
    for receiver in [Receiver::Simple, Receiver::Sic] {
        for hardware in [Hardware::Levels(2), Hardware::Levels(4)] {
            for mu in [0.0, 0.05, 0.5, 2.0] {
                let p = problem(Example::TwoSegways, receiver, hardware, mu);
                for cov in covariance_grid(&values) {
                    // Brute force: the full joint outcome distribution and full-matrix updates.
                    let (_, best) = p.one_step(&cov).unwrap();
                    // Proposition 6.3: marginals and psi only.
                    let u = threshold::psi_policy(&p, &cov).unwrap();
                    let costs = p.costs_from_traces(&p.next_traces(&cov).unwrap());
                    assert!(
                        (costs[u] - best).abs() < 1e-9 * best.max(1.0),
                        "{receiver} mu {mu}"
                    );
                    if hardware == Hardware::Levels(2) {
                        let psi = [
                            p.system.psi(&cov, 0).unwrap(),
                            p.system.psi(&cov, 1).unwrap(),
                        ];
                        let mask = threshold::proposition_6_5(&p, psi).unwrap();
                        let idx = p
                            .actions
                            .iter()
                            .position(|a| (0..2).all(|i| (a[i] > 0.0) == (mask & (1 << i) != 0)))
                            .unwrap();
                        assert!(
                            (costs[idx] - best).abs() < 1e-9 * best.max(1.0),
                            "{receiver} mu {mu}: region {mask}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn one_step_policy_is_monotone_in_each_covariance() {
    // Proposition 6.4: sensor i's power does not decrease when P_i grows, P_j fixed.
    let values: Vec<f64> = (0..15).map(|i| 0.05 * 1.5f64.powi(i)).collect();
    let p = problem(Example::TwoSegways, Receiver::Sic, Hardware::Levels(4), 0.3);
    let grid = covariance_grid(&values);
    for j in 0..values.len() {
        let mut last = 0.0;
        for i in 0..values.len() {
            let u = p.one_step(&grid[i * values.len() + j]).unwrap().0;
            assert!(p.actions[u][0] >= last - 1e-12);
            last = p.actions[u][0];
        }
    }
}

#[test]
fn value_iteration_policy_runs_on_the_segways() {
    let started = Instant::now();
    let p = problem(Example::TwoSegways, Receiver::Sic, Hardware::Levels(4), 0.1);
    let grid = CovarianceGrid::learn(&p, 100, 20, 100, 3).unwrap();
    let tr = Transitions::new(&p, &grid).unwrap();
    let vi = dp::value_iteration(&p, &tr, 1e-6, 10_000).unwrap();
    println!(
        "value iteration: {} iterations, residual {:.2e}",
        vi.iterations, vi.residual
    );
    let lookup = simulate(
        &p,
        Policy::Lookup {
            grid: &grid,
            actions: &vi.policy,
        },
        500,
        5000,
        4,
    )
    .unwrap();
    let silent = simulate(&p, Policy::Fixed(0), 0, 200, 4).unwrap();
    println!("lookup {lookup:?}");
    // Transmitting keeps the unstable estimate bounded; silence lets it grow.
    assert!(lookup.mean_trace < silent.mean_trace);
    assert!(started.elapsed().as_secs() < 20);
}
