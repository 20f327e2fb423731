//! Exit codes: every error variant of the crate says whether the input (2) or the run (1) is at fault.

use netem::TraceFile;
use netem::*;

#[test]
fn inputs_are_2_outputs_1() {
    let io = || std::io::Error::other("x");
    for e in [
        NetemError::Spec {
            spec: "wifi:1".into(),
            field: "kind".into(),
            reason: "unknown".into(),
        },
        NetemError::Io {
            path: "a.trace".into(),
            error: io(),
        },
        NetemError::Trace {
            path: None,
            line: 3,
            reason: "r".into(),
        },
        NetemError::TraceUse {
            path: "a.trace".into(),
            reason: "r".into(),
        },
        NetemError::Param {
            field: "period".into(),
            reason: "r".into(),
        },
    ] {
        assert_eq!(e.exit_code(), 2, "{e}");
    }
    let write = NetemError::Write {
        path: "a.trace".into(),
        error: io(),
    };
    assert_eq!(write.exit_code(), 1);
}

#[test]
fn reading_and_writing_a_trace_are_told_apart() {
    let read = TraceFile::read("/nonexistent/in.trace").unwrap_err();
    assert!(matches!(read, NetemError::Io { .. }), "{read:?}");
    assert_eq!(read.exit_code(), 2);
    let trace = TraceFile::parse(
        "# safeloop-trace v1\n# period: 0.01 s\n# links: uplink downlink\n# delays: no\n\
         # steps: 1\n# provenance: test\n0 1 1\n",
    )
    .unwrap();
    let write = trace.write("/nonexistent/out.trace").unwrap_err();
    assert!(matches!(write, NetemError::Write { .. }), "{write:?}");
    assert_eq!(write.exit_code(), 1);
    // The OS error is the source, said once by whoever prints the chain.
    assert!(std::error::Error::source(&write).is_some());
    assert!(!write.to_string().contains("os error"), "{write}");
}
