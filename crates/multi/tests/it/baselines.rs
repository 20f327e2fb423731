//! The leader-follower baseline of thesis 5.7 and the readings of its law u_2 = K (d - d*):
//! what moves the sweep and what does not (docs/multi-agent.md, "The leader-follower sweep").

use multi::closed_loop::run;
use multi::{LinkSpecs, MultiDesign, RunConfig, Strategy};
use nalgebra::DVector;
use netem::channel::ChannelSpec;
use plant::disturbance::DisturbanceMode;

use crate::common;

/// Agent 1's applied inputs under `strategy` on perfect links, 1 m step, 8 s.
fn leader_path(design: &std::sync::Arc<MultiDesign>, strategy: Strategy) -> Vec<f64> {
    let cfg = RunConfig {
        steps: 800,
        seed: 1,
        reference: "step:1".parse().unwrap(),
        disturbance: DisturbanceMode::None,
        links: LinkSpecs::uniform(&ChannelSpec::Perfect, 2),
        record: true,
    };
    let r = run(design, strategy, &cfg).unwrap();
    r.records.iter().map(|rec| rec.u[0]).collect()
}

/// Follower law on the joint model with agent 1 on `path`: `integrating` reads u_2 as an
/// increment of the follower's reference per step, else u_2 = θ_2 + K (d - d*) / R (a
/// correction of the follower's own position, the crate's reading). Returns the largest
/// distance (m) and the largest |tilt| of either agent (rad).
fn follow(design: &MultiDesign, path: &[f64], k: f64, integrating: bool) -> (f64, f64) {
    let model = &design.system.model;
    let radius = model.c_out[(0, 0)];
    let (mut x, mut u) = (DVector::<f64>::zeros(8), DVector::<f64>::zeros(2));
    let (mut dmax, mut tilt, mut r2) = (0.0f64, 0.0f64, 0.0);
    for t in 0..800 {
        let d = 0.5 + radius * (x[0] - x[4]);
        u[0] = path[t.min(path.len() - 1)];
        u[1] = if integrating {
            r2 += k * (d - 0.5) / radius;
            r2
        } else {
            x[4] + k * (d - 0.5) / radius
        };
        let y = &model.c * &x + &model.d * &u;
        dmax = dmax.max(d);
        tilt = tilt.max(y[0].abs()).max(y[2].abs());
        x = &model.a * &x + &model.b * &u;
    }
    (dmax, tilt)
}

#[test]
fn the_leader_path_does_not_move_the_sweep_and_no_gain_meets_both_limits() {
    let design = common::pair();
    let own = leader_path(&design, Strategy::LeaderFollower { gain: 0.25 });
    let joint = leader_path(&design, Strategy::RgMulti { colouring: false });
    let mut rows = Vec::new();
    // The sweep as docs/multi-agent.md gives it: (K, max distance m, tilt beyond 0.1 rad).
    let expected = [
        (0.1, 1.327, false),
        (0.25, 1.184, false),
        (0.5, 1.033, false),
        (1.0, 0.857, false),
        (2.0, 0.699, true),
        (4.0, 0.603, true),
    ];
    for (k, d_expected, tilts_out) in expected {
        let (d_own, tilt_own) = follow(&design, &own, k, false);
        let (d_joint, _) = follow(&design, &joint, k, false);
        // The leader following its own RG or agent 1's path under rg-multi: the same sweep.
        assert!(
            (d_own - d_joint).abs() < 0.01,
            "K {k}: {d_own} vs {d_joint}"
        );
        // Thesis 5.7: no K keeps both the distance (<= 0.6 m) and the tilts (<= 0.1 rad).
        assert!(
            d_own > 0.6 || tilt_own > 0.1 + 1e-9,
            "K {k}: {d_own} m, {tilt_own} rad"
        );
        assert!((d_own - d_expected).abs() < 0.01, "K {k}: {d_own} m");
        assert_eq!(
            tilt_own > 0.1 + 1e-9,
            tilts_out,
            "K {k}: tilt {tilt_own} rad"
        );
        rows.push((k, d_own, tilt_own));
        // Reading u_2 as an increment per step makes the follower unstable at every K.
        let (d_int, _) = follow(&design, &own, k, true);
        assert!(d_int > 10.0, "K {k} integrating: {d_int} m");
    }
    eprintln!("leader-follower sweep (K, max distance m, max tilt rad): {rows:.3?}");
    // The closed loop of the crate gives the same as this hand-written loop at K = 0.25.
    let cfg = RunConfig {
        steps: 800,
        seed: 1,
        reference: "step:1".parse().unwrap(),
        disturbance: DisturbanceMode::None,
        links: LinkSpecs::uniform(&ChannelSpec::Perfect, 2),
        record: false,
    };
    let r = run(&design, Strategy::LeaderFollower { gain: 0.25 }, &cfg).unwrap();
    let distance = design.system.model.c.nrows() - 1;
    assert!((r.stats.range[distance].1 - rows[1].1).abs() < 0.01);
    assert!(
        (1.17..1.20).contains(&rows[1].1),
        "K = 0.25: {} m",
        rows[1].1
    );
}
