//! Exit codes: every error variant of the crate says whether the input (2) or the run (1) is at fault.

use plant::process::{InputError, ProcessError};
use plant::*;

#[test]
fn model_errors_are_2_numerical_failures_1() {
    let s = String::new;
    let input = [
        PlantError::Dimension {
            model: s(),
            field: s(),
            expected: s(),
            found: s(),
        },
        PlantError::NonFinite {
            model: s(),
            field: s(),
            row: 0,
            col: 0,
            value: f64::NAN,
        },
        PlantError::File {
            path: s(),
            reason: s(),
        },
        PlantError::Read {
            path: s(),
            source: std::io::Error::other("gone"),
        },
        PlantError::Invalid {
            model: s(),
            field: s(),
            reason: s(),
        },
        PlantError::UnknownPlant {
            name: s(),
            known: Vec::new(),
        },
    ];
    for e in input {
        assert_eq!(e.exit_code(), 2, "{e}");
    }
    let numerical = PlantError::Numerical {
        operation: "logm".into(),
        reason: s(),
    };
    assert_eq!(numerical.exit_code(), 1);
}

#[test]
fn a_missing_model_file_keeps_the_os_error_as_its_source() {
    let e = plant::file::read(std::path::Path::new("/nonexistent/model.toml")).unwrap_err();
    assert!(matches!(e, PlantError::Read { .. }), "{e:?}");
    assert_eq!(e.exit_code(), 2);
    assert!(std::error::Error::source(&e).is_some());
    assert!(!e.to_string().contains("os error"), "{e}");
}

#[test]
fn refused_messages_blame_the_message() {
    let process = [
        ProcessError::NoSession {
            session: 1,
            step: 0,
        },
        ProcessError::WrongSession {
            current: 1,
            got: 2,
            step: 0,
        },
        ProcessError::Step {
            expected: 1,
            got: 3,
        },
        ProcessError::X0 {
            reason: "length".into(),
        },
    ];
    for e in process {
        assert_eq!(e.exit_code(), 2, "{e}");
    }
    let input = [
        InputError::Length {
            step: 0,
            expected: 1,
            got: 2,
        },
        InputError::NonFinite {
            step: 0,
            index: 0,
            value: f64::NAN,
        },
    ];
    for e in input {
        assert_eq!(e.exit_code(), 2, "{e}");
    }
}
