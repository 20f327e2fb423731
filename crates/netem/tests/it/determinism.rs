//! Seeding, link independence and trace replay.

use crate::common::{take, temp_path};
use netem::trace::{TraceFile, TraceRow};
use netem::{ChannelSpec, Link, NetemError};

const T: f64 = 0.005;

const SPECS: [&str; 4] = [
    "bernoulli:0.5",
    "piecewise:0.9@0,0.2@10",
    "gilbert-elliott:0.05,0.2,0.1,0.95",
    "perfect",
];

fn seq(spec: &str, link: Link, seed: u64) -> Vec<bool> {
    let spec: ChannelSpec = spec.parse().expect("parses");
    take(spec.build(link, seed, T).expect("builds").as_mut(), 10_000)
}

#[test]
fn same_seed_same_sequence() {
    for spec in SPECS {
        for link in Link::ALL {
            assert_eq!(seq(spec, link, 42), seq(spec, link, 42), "{spec} {link}");
        }
    }
}

#[test]
fn different_links_and_seeds_differ() {
    for spec in &SPECS[..3] {
        assert_ne!(
            seq(spec, Link::Uplink, 42),
            seq(spec, Link::Downlink, 42),
            "{spec}"
        );
        assert_ne!(
            seq(spec, Link::Uplink, 42),
            seq(spec, Link::Uplink, 43),
            "{spec}"
        );
    }
}

fn sample_trace(links: &[&str], steps: u64) -> TraceFile {
    let mut t = TraceFile::new(T, links.iter().map(|s| s.to_string()).collect(), "test");
    // A deterministic but irregular pattern, different per column.
    t.rows = (0..steps)
        .map(|n| TraceRow {
            step: n,
            arrivals: (0..links.len() as u64)
                .map(|c| (n * 7 + c * 3) % 5 != 0 && (n / 11 + c) % 4 != 1)
                .collect(),
            delays_us: Vec::new(),
        })
        .collect();
    t
}

#[test]
fn trace_replay_reproduces_each_column_then_repeats() {
    let trace = sample_trace(&["uplink", "downlink"], 500);
    let path = temp_path("replay.trace");
    trace.write(&path).expect("write");
    let spec = ChannelSpec::Trace { path: path.clone() };
    for (i, link) in Link::ALL.into_iter().enumerate() {
        let mut p = spec.build(link, 0, T).expect("build");
        let got = take(p.as_mut(), 1250);
        let col = trace.column(i);
        assert_eq!(&got[..500], &col[..], "{link} first pass");
        assert_eq!(&got[500..1000], &col[..], "{link} second pass repeats");
        assert_eq!(&got[1000..], &col[..250], "{link} third pass");
    }
    assert_ne!(trace.column(0), trace.column(1));
}

#[test]
fn trace_columns_are_found_by_name_in_any_order() {
    let trace = sample_trace(&["downlink", "uplink"], 100);
    let path = temp_path("swapped.trace");
    trace.write(&path).expect("write");
    let spec = ChannelSpec::Trace { path };
    let mut up = spec.build(Link::Uplink, 0, T).expect("build");
    assert_eq!(take(up.as_mut(), 100), trace.column(1));
}

#[test]
fn single_column_trace_serves_both_links() {
    let trace = sample_trace(&["wifi"], 300);
    let path = temp_path("single.trace");
    trace.write(&path).expect("write");
    let spec = ChannelSpec::Trace { path };
    for link in Link::ALL {
        let mut p = spec.build(link, 7, T).expect("build");
        assert_eq!(take(p.as_mut(), 300), trace.column(0));
    }
}

#[test]
fn trace_period_must_match() {
    let trace = sample_trace(&["uplink", "downlink"], 10);
    let path = temp_path("period.trace");
    trace.write(&path).expect("write");
    let err = ChannelSpec::Trace { path: path.clone() }
        .build(Link::Uplink, 0, 0.001)
        .err()
        .expect("period mismatch is refused");
    let msg = err.to_string();
    assert!(msg.contains("0.005") && msg.contains("0.001"), "{msg}");
    assert!(msg.contains(&path.display().to_string()), "{msg}");
}

#[test]
fn trace_without_the_link_column_is_refused() {
    let trace = sample_trace(&["a", "b"], 10);
    let path = temp_path("nolink.trace");
    trace.write(&path).expect("write");
    let err = ChannelSpec::Trace { path }
        .build(Link::Downlink, 0, T)
        .err()
        .expect("refused");
    assert!(matches!(err, NetemError::TraceUse { .. }));
    assert!(err.to_string().contains("downlink"), "{err}");
}

#[test]
fn empty_trace_is_refused_at_build() {
    let trace = sample_trace(&["uplink"], 0);
    let path = temp_path("empty.trace");
    trace.write(&path).expect("write");
    let err = ChannelSpec::Trace { path }
        .build(Link::Uplink, 0, T)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("no rows"), "{err}");
}
