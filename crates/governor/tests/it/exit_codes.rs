//! Exit codes: every error variant of the crate says whether the input (2) or the run (1) is at fault.

use governor::node::NodeError;
use governor::*;

fn input_errors() -> Vec<GovernorError> {
    vec![
        GovernorError::Model(plant::PlantError::Invalid {
            model: "m".into(),
            field: "A".into(),
            reason: "r".into(),
        }),
        GovernorError::Dimension {
            what: "x".into(),
            expected: "2".into(),
            found: "3".into(),
        },
        GovernorError::NotStable {
            spectral_radius: 1.5,
        },
        GovernorError::EmptySet {
            row: 0,
            margin: -1.0,
        },
        GovernorError::NotFinitelyDetermined { steps: 10 },
        GovernorError::Invalid("epsilon".into()),
        GovernorError::NotStabilizable {
            model: "m".into(),
            reason: "r".into(),
        },
        GovernorError::InfeasibleInitialState { reason: "r".into() },
    ]
}

#[test]
fn designs_the_inputs_make_impossible_are_2_solver_failures_1() {
    for e in input_errors() {
        assert_eq!(e.exit_code(), 2, "{e}");
    }
    for e in [
        GovernorError::Solver("stalled".into()),
        GovernorError::Internal("cache".into()),
        GovernorError::Model(plant::PlantError::Numerical {
            operation: "riccati".into(),
            reason: "diverged".into(),
        }),
    ] {
        assert_eq!(e.exit_code(), 1, "{e}");
    }
}

#[test]
fn an_empty_moas_is_the_inputs_fault() {
    let model = plant::builtin::model("segway", plant::Loop::PreStabilized, None).unwrap();
    let e = Moas::build(
        &model,
        &MoasOptions {
            epsilon: 0.0,
            ..MoasOptions::default()
        },
    )
    .map(|_| ())
    .expect_err("epsilon 0 is outside (0, 1)");
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("epsilon"), "{e}");
}

#[test]
fn node_and_parse_errors_are_2() {
    let start = NodeError::Start {
        session: 1,
        step: 0,
        reason: "r".into(),
    };
    assert_eq!(start.exit_code(), 2);
    let parse = "ramp:1"
        .parse::<reference::Reference>()
        .expect_err("ramp is no reference");
    assert_eq!(parse.exit_code(), 2);
}
