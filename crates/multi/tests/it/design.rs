//! The offline part: structure, colouring, viability, the MOAS of the joint system.

use multi::colouring::{Colouring, interaction_graph};
use multi::system::{Coupling, MultiSystem};
use multi::viability::{Viability, check_viability};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;

use crate::common;

#[test]
fn segway_line_structure_and_two_colours() {
    for n in [2, 3, 5, 8] {
        let sys = multi::system::builtin(&format!("segway-line:{n}"), None).unwrap();
        assert!(sys.decoupled());
        assert_eq!(sys.model.n(), 4 * n);
        assert_eq!(sys.model.q(), 4 * n + 2 * (n - 1));
        let adj = interaction_graph(&sys);
        // A path: neighbours share a rope, nothing else is shared.
        for (i, row) in adj.iter().enumerate() {
            for (j, a) in row.iter().enumerate() {
                assert_eq!(*a, i.abs_diff(j) == 1, "N = {n}, ({i}, {j})");
            }
        }
        let c = Colouring::greedy(adj);
        assert!(c.is_proper());
        assert_eq!(c.classes.len(), 2, "N = {n}: {:?}", c.classes);
    }
    assert!(multi::system::builtin("segway-line:1", None).is_err());
    assert!(multi::system::builtin("segway-line:x", None).is_err());
}

#[test]
fn singletons_are_the_thesis_schedule() {
    let c = Colouring::singletons(4);
    assert!(c.is_proper());
    assert_eq!(c.classes, vec![vec![0], vec![1], vec![2], vec![3]]);
}

#[test]
fn pair_design_is_viable_and_starts_admissible() {
    let d = common::pair();
    assert!(d.viability.guaranteed(), "{:?}", d.viability);
    let (x0, u0) = (DVector::zeros(8), DVector::zeros(2));
    assert!(d.admissible(0, &x0, &u0, 0.0));
    // The distance band bounds u1 - u2 at steady state: a 0.2 m offset is out.
    let r = 0.034;
    let u_bad = DVector::from_vec(vec![0.2 / r, 0.0]);
    let x_bad = DVector::from_fn(8, |i, _| if i == 0 { 0.2 / r } else { 0.0 });
    assert!(!d.admissible(0, &x_bad, &u_bad, 1e-9));
}

/// A scalar first-order agent x+ = 0.5 x + 0.5 u (unit DC gain), |y| <= 10.
fn scalar_block() -> LinearModel {
    LinearModel {
        name: "scalar".into(),
        a: DMatrix::from_element(1, 1, 0.5),
        b: DMatrix::from_element(1, 1, 0.5),
        c: DMatrix::from_element(1, 1, 1.0),
        d: DMatrix::zeros(1, 1),
        h: DMatrix::from_row_slice(2, 1, &[1.0, -1.0]),
        h_rhs: DVector::from_vec(vec![10.0, 10.0]),
        bw: DMatrix::zeros(1, 0),
        period: 0.01,
        c_out: DMatrix::from_element(1, 1, 1.0),
        output_names: vec!["y".into()],
        state_names: vec!["x".into()],
    }
}

fn two_scalars(rows: &[([f64; 2], f64)]) -> MultiSystem {
    let couplings: Vec<Coupling> = rows
        .iter()
        .enumerate()
        .map(|(k, (c, hi))| Coupling {
            name: format!("c{k}"),
            c: DVector::from_row_slice(c),
            d: DVector::zeros(2),
            lo: -100.0,
            hi: *hi,
            offset: 0.0,
        })
        .collect();
    let b = scalar_block();
    MultiSystem::from_blocks(
        "two",
        &[b.clone(), b],
        &["a".into(), "b".into()],
        &couplings,
    )
    .unwrap()
}

#[test]
fn viability_detects_a_wedge_vertex() {
    // u1 - 2 u2 <= 1 and -2 u1 + u2 <= 1 meet at (-1, -1); there (1, 1) is admissible but
    // neither agent can move alone: the vertex is not viable (Figure 5.4, left).
    let sys = two_scalars(&[([1.0, -2.0], 1.0), ([-2.0, 1.0], 1.0)]);
    match check_viability(&sys, 0.01).unwrap() {
        Viability::NotViable { faces, witness } => {
            assert!(!faces.is_empty());
            assert!(witness[0] > 0.0 && witness[1] > 0.0, "{witness:?}");
        }
        v => panic!("{v:?}"),
    }
    // A box corner is viable: each agent can move along its own edge.
    let sys = two_scalars(&[([1.0, 0.0], 1.0), ([0.0, 1.0], 1.0)]);
    assert!(check_viability(&sys, 0.01).unwrap().guaranteed());
    // So is a difference band with an upper bound on the sum (distance and a bound on both).
    let sys = two_scalars(&[([1.0, -1.0], 1.0), ([-1.0, 1.0], 1.0), ([1.0, 1.0], 3.0)]);
    assert!(check_viability(&sys, 0.01).unwrap().guaranteed());
}

#[test]
fn disturbance_design_needs_decoupled_dynamics() {
    let d = common::pair_w();
    assert!(d.disturbances);
    // Longer sensor blackouts can only shrink the set: the origin stays, margins shrink.
    let x = DVector::zeros(8);
    let u = DVector::zeros(2);
    for age in [0, 5, 20, 100] {
        assert!(d.admissible(age, &x, &u, 0.0));
    }
    let mut sys = multi::system::builtin("segway-pair", None).unwrap();
    sys.model.a[(0, 4)] = 1e-3;
    let err = multi::MultiDesign::new(
        sys,
        multi::DesignOptions {
            disturbances: true,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert_eq!(err.exit_code(), 2);
}

#[test]
fn inner_approximation_cuts_the_wedge_vertex_and_the_design_uses_it() {
    use multi::viability::{check_rows, inner_approximation, steady_state_rows};
    let sys = two_scalars(&[([1.0, -2.0], 1.0), ([-2.0, 1.0], 1.0)]);
    let approx = inner_approximation(&sys, 0.01, 0.2).unwrap();
    assert!(!approx.cuts.is_empty());
    assert!(approx.viability.guaranteed(), "{:?}", approx.viability);
    // Independently: U' = U plus the cuts, checked again, and the vertex (-1, -1) (scaled by
    // 1 - ε) is outside U' while the origin is strictly inside.
    let (a, b) = steady_state_rows(&sys, 0.01).unwrap();
    let k = a.nrows();
    let mut a2 = DMatrix::zeros(k + approx.cuts.len(), 2);
    let mut b2 = DVector::zeros(k + approx.cuts.len());
    a2.rows_mut(0, k).copy_from(&a);
    b2.rows_mut(0, k).copy_from(&b);
    for (j, (c, d)) in approx.cuts.iter().enumerate() {
        a2[(k + j, 0)] = c[0];
        a2[(k + j, 1)] = c[1];
        b2[k + j] = *d;
        assert!(*d > 0.0);
        assert!(
            c[0] * -0.99 + c[1] * -0.99 > *d,
            "the vertex is not cut: {c:?} {d}"
        );
    }
    assert!(check_rows(&a2, &b2).guaranteed());
    // The design reports convergence from U' and every set carries the cuts as rows on u.
    let d = multi::MultiDesign::new(sys.clone(), multi::DesignOptions::default()).unwrap();
    assert!(d.inner.is_some());
    assert!(d.viability.guaranteed());
    let set = d.set(0);
    let cut_rows = (0..set.g_x.nrows())
        .filter(|r| set.g_x.row(*r).norm() == 0.0 && set.g_u.row(*r).norm() > 0.0)
        .count();
    assert!(cut_rows >= approx.cuts.len());
    assert!(d.admissible(0, &DVector::zeros(2), &DVector::zeros(2), 0.0));
    assert!(!d.admissible(
        0,
        &DVector::from_vec(vec![-0.99, -0.99]),
        &DVector::from_vec(vec![-0.99, -0.99]),
        1e-9
    ));
    // Without U': not guaranteed, no cuts.
    let d0 = multi::MultiDesign::new(
        sys,
        multi::DesignOptions {
            cut_depth: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(d0.inner.is_none() && !d0.viability.guaranteed());
}

#[test]
fn the_example_plant_file_is_the_builtin_pair() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let file = root.join("segway-pair.toml");
    let name = file.display().to_string();
    assert!(multi::user::is_multi_agent_plant(&name));
    let user = multi::user::plant_by_name(&name, None).unwrap();
    let pair = multi::system::builtin("segway-pair", None).unwrap();
    let (a, b) = (&user.model, &pair.model);
    for (x, y) in [
        (&a.a, &b.a),
        (&a.b, &b.b),
        (&a.c, &b.c),
        (&a.d, &b.d),
        (&a.h, &b.h),
    ] {
        assert_eq!(x, y);
    }
    assert_eq!(a.h_rhs, b.h_rhs);
    assert_eq!(user.sensors, pair.sensors);
    assert_eq!(user.actuators, pair.actuators);
    // A file with an unsupported sensor, or a term out of range, is refused with exit code 2.
    let dir = std::env::temp_dir().join(format!("multi-user-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(&file).unwrap();
    for (from, to) in [
        ("sensor = \"state\"", "sensor = \"position\""),
        ("index = 0, coef = -0.034", "index = 9, coef = -0.034"),
    ] {
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, text.replacen(from, to, 1)).unwrap();
        let e = multi::user::plant_by_name(&bad.display().to_string(), None).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
    }
}
