//! Trace files round-trip through text and disk; the README example is valid.

use crate::common::temp_path;
use netem::trace::{TraceFile, TraceRow};
use proptest::prelude::*;

fn with_delays() -> TraceFile {
    let mut t = TraceFile::new(
        0.001,
        vec!["uplink".into(), "downlink".into()],
        "recorded 2026-12-12, lab, host PC <-> Raspberry Pi 3B, 802.11n HT7, 1 MAC retry",
    );
    t.comments = vec![
        "free comment".into(),
        String::new(),
        "  indented #hash: x".into(),
    ];
    t.has_delays = true;
    t.rows = (0..50)
        .map(|n| TraceRow {
            step: n,
            arrivals: vec![n % 3 != 0, n % 7 != 0],
            delays_us: vec![(n % 3 != 0).then_some(800 + n), (n % 5 != 0).then_some(900)],
        })
        .collect();
    t
}

#[test]
fn text_round_trip() {
    let t = with_delays();
    let text = t.to_string();
    assert_eq!(TraceFile::parse(&text).expect("parses"), t);
    assert!(
        text.starts_with("# safeloop-trace v1\n# period: 0.001 s\n"),
        "{text}"
    );
}

#[test]
fn disk_round_trip() {
    let t = with_delays();
    let path = temp_path("roundtrip.trace");
    t.write(&path).expect("write");
    assert_eq!(TraceFile::read(&path).expect("read"), t);
}

#[test]
fn write_refuses_what_would_not_read_back() {
    let mut t = with_delays();
    t.comments.push("period: 3".into());
    assert!(t.write(temp_path("refused.trace")).is_err());
    let mut t = with_delays();
    t.rows[3].arrivals.pop();
    assert!(t.validate().is_err());
    let mut t = with_delays();
    t.provenance = "two\nlines".into();
    assert!(t.validate().is_err());
}

#[test]
fn readme_example_is_a_valid_trace() {
    let readme = include_str!("../../../../traces/README.md");
    let start = readme
        .find("```text\n# safeloop-trace v1")
        .expect("example in README")
        + 8;
    let len = readme[start..].find("```").expect("end of example");
    let t = TraceFile::parse(&readme[start..start + len]).expect("README example parses");
    assert!(t.has_delays && t.steps() > 0);
}

fn trace() -> impl Strategy<Value = TraceFile> {
    (
        1usize..4,
        any::<bool>(),
        0usize..40,
        proptest::collection::vec("[ -~]{0,20}", 0..3),
        1e-6..10.0f64,
    )
        .prop_flat_map(|(links, delays, steps, comments, period)| {
            let row = (
                proptest::collection::vec(any::<bool>(), links),
                proptest::collection::vec(proptest::option::of(0u64..10_000_000), links),
            );
            proptest::collection::vec(row, steps).prop_map(move |rows| {
                let mut t = TraceFile::new(
                    period,
                    (0..links).map(|i| format!("link{i}")).collect(),
                    "synthetic: proptest",
                );
                t.comments = comments.clone();
                t.has_delays = delays;
                t.rows = rows
                    .into_iter()
                    .enumerate()
                    .map(|(i, (arrivals, d))| TraceRow {
                        step: i as u64,
                        arrivals,
                        delays_us: if delays { d } else { Vec::new() },
                    })
                    .collect();
                t
            })
        })
}

proptest! {
    #[test]
    fn any_valid_trace_round_trips(t in trace()) {
        prop_assume!(t.validate().is_ok());
        let back = TraceFile::parse(&t.to_string()).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(back, t);
    }
}
