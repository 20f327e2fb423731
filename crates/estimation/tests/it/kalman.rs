//! The information-form update (6.7) against the covariance form, and the segway model.

use estimation::kalman::MultiSensorSystem;
use estimation::policy::systems::{Example, segway_discrete};
use nalgebra::DMatrix;

#[test]
fn information_form_equals_covariance_form() {
    let sys = Example::TwoSegways.system(0.1).unwrap();
    let mut p = DMatrix::<f64>::identity(4, 4) * 0.3;
    p[(0, 1)] = 0.1;
    p[(1, 0)] = 0.1;
    for mask in 0..4 {
        let a = sys.update(&p, mask).unwrap();
        let b = sys.update_covariance_form(&p, mask).unwrap();
        assert!((&a - &b).abs().max() < 1e-12, "mask {mask}");
    }
    // A coupled system with a 2-row sensor.
    let coupled = MultiSensorSystem::new(
        DMatrix::from_row_slice(3, 3, &[1.1, 0.2, 0.0, 0.0, 0.9, 0.3, 0.1, 0.0, 1.0]),
        DMatrix::identity(3, 3) * 0.2,
        vec![
            DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, 1.0, 1.0]),
            DMatrix::from_row_slice(1, 3, &[0.0, 0.0, 1.0]),
        ],
        vec![
            DMatrix::from_row_slice(2, 2, &[0.5, 0.1, 0.1, 0.4]),
            DMatrix::from_element(1, 1, 0.3),
        ],
    )
    .unwrap();
    let p = DMatrix::identity(3, 3) * 2.0;
    for mask in 0..4 {
        let a = coupled.update(&p, mask).unwrap();
        let b = coupled.update_covariance_form(&p, mask).unwrap();
        assert!((&a - &b).abs().max() < 1e-12, "mask {mask}");
    }
}

#[test]
fn segway_discretization_is_the_matrix_exponential() {
    let (l, t) = (0.25, 0.01);
    let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 9.81 / l, 0.0]);
    // Taylor series of expm(Ac T): an independent computation of the closed form.
    let mut term = DMatrix::<f64>::identity(2, 2);
    let mut sum = term.clone();
    for k in 1..30 {
        term = &term * &ac * (t / k as f64);
        sum += &term;
    }
    assert!((segway_discrete(l, t) - sum).abs().max() < 1e-14);
    // Unstable: eigenvalue e^{wT} with w = sqrt(g/l).
    let eig = Example::TwoSegways.subsystem().complex_eigenvalues();
    let top = eig.iter().map(|z| z.norm()).fold(0.0, f64::max);
    assert!((top - ((9.81f64 / l).sqrt() * t).exp()).abs() < 1e-12);
}
