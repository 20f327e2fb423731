//! Blackout statistics on hand-made sequences, and CCDF properties.

use crate::common::{flags, take};
use netem::stats::{BlackoutStats, blackout_lengths, iid_ccdf};
use netem::{ChannelSpec, Link};
use proptest::prelude::*;

#[test]
fn hand_made_sequence_exact_counts() {
    let a = flags("1001011 0000");
    assert_eq!(blackout_lengths(&a), [2, 1, 4]);
    let s = BlackoutStats::from_arrivals(&a);
    assert_eq!(s.steps, 11);
    assert_eq!(s.losses, 7);
    assert!((s.loss_rate - 7.0 / 11.0).abs() < 1e-15);
    assert_eq!(s.blackouts, 3);
    assert_eq!(s.longest, 4);
    assert_eq!(
        (s.longer_than_2, s.longer_than_10, s.longer_than_100),
        (1, 0, 0)
    );
    assert_eq!(s.histogram, [(1, 1), (2, 1), (4, 1)]);
    let ccdf: Vec<(usize, f64)> = s.ccdf.iter().map(|p| (p.length, p.empirical)).collect();
    assert_eq!(ccdf, [(1, 1.0), (2, 2.0 / 3.0), (4, 1.0 / 3.0)]);
    assert_eq!(s.ccdf_at(3), 1.0 / 3.0);
    assert_eq!(s.ccdf_at(5), 0.0);
    let bins: Vec<(usize, usize, usize)> = s
        .log2_histogram
        .iter()
        .map(|b| (b.from, b.to, b.count))
        .collect();
    assert_eq!(bins, [(1, 1, 1), (2, 2, 1), (3, 4, 1)]);
}

#[test]
fn thresholds_are_strict() {
    // Runs of 2, 3, 10, 11, 100, 101.
    let mut a = Vec::new();
    for len in [2, 3, 10, 11, 100, 101] {
        a.push(true);
        a.extend(std::iter::repeat_n(false, len));
    }
    a.push(true);
    let s = BlackoutStats::from_arrivals(&a);
    assert_eq!(s.blackouts, 6);
    assert_eq!(s.longer_than_2, 5);
    assert_eq!(s.longer_than_10, 3);
    assert_eq!(s.longer_than_100, 1);
    assert_eq!(s.longest, 101);
}

#[test]
fn edge_sequences() {
    let empty = BlackoutStats::from_arrivals(&[]);
    assert_eq!((empty.steps, empty.blackouts, empty.longest), (0, 0, 0));
    assert_eq!(empty.loss_rate, 0.0);
    assert!(empty.ccdf.is_empty() && empty.log2_histogram.is_empty());

    let all_in = BlackoutStats::from_arrivals(&[true; 50]);
    assert_eq!(
        (all_in.blackouts, all_in.losses, all_in.ccdf_at(1)),
        (0, 0, 0.0)
    );

    // Runs cut by the start and the end count as observed.
    let all_lost = BlackoutStats::from_arrivals(&[false; 50]);
    assert_eq!(
        (all_lost.blackouts, all_lost.longest, all_lost.loss_rate),
        (1, 50, 1.0)
    );
    assert_eq!(blackout_lengths(&flags("0010")), [2, 1]);
}

#[test]
fn iid_reference_is_geometric() {
    assert_eq!(iid_ccdf(0.3, 0), 1.0);
    assert_eq!(iid_ccdf(0.3, 1), 1.0);
    assert!((iid_ccdf(0.3, 4) - 0.027).abs() < 1e-15);
    assert_eq!(iid_ccdf(0.0, 2), 0.0);
    assert_eq!(iid_ccdf(1.0, 1000), 1.0);
    // A long blackout underflows to 0 rather than misbehaving.
    assert_eq!(iid_ccdf(0.5, usize::MAX), 0.0);
}

#[test]
fn iid_channel_matches_its_reference() {
    // 1e6 Bernoulli steps with loss 0.3: ~210000 blackouts, P(len >= L) = 0.3^(L-1).
    let spec: ChannelSpec = "bernoulli:0.7".parse().expect("parses");
    let a = take(
        spec.build(Link::Uplink, 3, 0.005).expect("builds").as_mut(),
        1_000_000,
    );
    let s = BlackoutStats::from_arrivals(&a);
    let n = s.blackouts as f64;
    for l in 2..=6 {
        let q = iid_ccdf(s.loss_rate, l);
        let sigma = (q * (1.0 - q) / n).sqrt();
        assert!((s.ccdf_at(l) - q).abs() < 4.0 * sigma, "L={l}");
    }
}

#[test]
fn stats_serialize_for_json() {
    let s = BlackoutStats::from_arrivals(&flags("10010001"));
    let json = serde_json::to_string(&s).expect("serializes");
    let back: BlackoutStats = serde_json::from_str(&json).expect("deserializes");
    assert_eq!(back, s);
    assert!(json.contains("\"longer_than_2\":1"), "{json}");
}

proptest! {
    #[test]
    fn ccdf_properties(a in proptest::collection::vec(any::<bool>(), 0..400)) {
        let s = BlackoutStats::from_arrivals(&a);
        let lengths = blackout_lengths(&a);
        prop_assert_eq!(lengths.iter().sum::<usize>(), s.losses);
        prop_assert_eq!(a.iter().filter(|x| !**x).count(), s.losses);
        prop_assert_eq!(s.histogram.iter().map(|h| h.1).sum::<usize>(), s.blackouts);
        prop_assert_eq!(s.log2_histogram.iter().map(|h| h.count).sum::<usize>(), s.blackouts);
        if let Some(first) = s.ccdf.first() {
            prop_assert_eq!(first.empirical, 1.0);
        }
        for w in s.ccdf.windows(2) {
            prop_assert!(w[0].length < w[1].length);
            prop_assert!(w[0].empirical > w[1].empirical);
            prop_assert!(w[0].iid >= w[1].iid);
        }
        if let Some(last) = s.ccdf.last() {
            prop_assert_eq!(last.length, s.longest);
            prop_assert!(last.empirical > 0.0);
        }
        for p in &s.ccdf {
            prop_assert_eq!(p.empirical, s.ccdf_at(p.length));
            prop_assert!(p.iid >= 0.0 && p.iid <= 1.0);
        }
    }
}
