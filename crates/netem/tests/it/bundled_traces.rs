//! The bundled synthetic traces: regenerable, calibrated to thesis sec. 1.1.1, and
//! with a blackout tail heavier than an i.i.d. channel of the same loss rate.

use std::path::PathBuf;

use netem::stats::{BlackoutStats, TraceStats, iid_ccdf};
use netem::synth::{Preset, synth_preset};
use netem::trace::TraceFile;

fn path(preset: Preset) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../traces")
        .join(format!("{}.trace", preset.name()))
}

fn load(preset: Preset) -> TraceFile {
    TraceFile::read(path(preset)).unwrap_or_else(|e| panic!("{e}"))
}

fn in_range<T: PartialOrd + std::fmt::Debug>(what: &str, v: T, lo: T, hi: T) {
    assert!(
        v >= lo && v <= hi,
        "{what} = {v:?}, expected within [{lo:?}, {hi:?}]"
    );
}

#[test]
fn bundled_traces_are_what_the_documented_command_generates() {
    for preset in Preset::ALL {
        let text = std::fs::read_to_string(path(preset)).expect("bundled trace exists");
        let regenerated = synth_preset(preset, preset.bundled_seed(), None, None).expect("synth");
        assert!(
            regenerated.to_string() == text,
            "traces/{}.trace differs from `{}`: regenerate it",
            preset.name(),
            regenerated.provenance
        );
        assert!(
            text.len() < 1_000_000,
            "{} is {} bytes",
            preset.name(),
            text.len()
        );
    }
}

#[test]
fn bundled_traces_say_they_are_synthetic() {
    for preset in Preset::ALL {
        let t = load(preset);
        assert!(
            t.provenance
                .starts_with("synthetic: safeloop trace synth --preset ")
        );
        assert!(
            t.provenance
                .contains(&format!("--seed {}", preset.bundled_seed()))
        );
        assert!(t.comments.iter().any(|c| c.contains("SYNTHETIC")));
        assert_eq!(t.period, 0.005);
        assert_eq!(t.links, ["uplink", "downlink"]);
    }
}

/// Thesis Fig. 1.1 top: "only 15 times over 30 s (6000 packets) more than two
/// consecutive packets have been lost. The longest blackout has a length of 12".
/// Tolerances: 15 +- 3 and 12 +- 2 per link.
#[test]
fn good_matches_thesis_fig_1_1_top() {
    let t = load(Preset::Good);
    assert_eq!(t.steps(), 6000);
    for l in TraceStats::of(&t).links {
        let s = &l.stats;
        in_range(
            &format!("{} blackouts > 2", l.link),
            s.longer_than_2,
            12,
            18,
        );
        in_range(&format!("{} longest", l.link), s.longest, 10, 14);
        in_range(&format!("{} loss rate", l.link), s.loss_rate, 0.01, 0.08);
    }
}

/// Thesis Fig. 1.1 bottom: good conditions, then "a very long communication blackout
/// of 120 packets". Tolerance: the outage is 120..=124 (adjacent random losses can
/// lengthen it) and it is the only blackout over 20 packets.
#[test]
fn good_with_outage_matches_thesis_fig_1_1_bottom() {
    let t = load(Preset::GoodWithOutage);
    assert_eq!(t.steps(), 6000);
    for l in TraceStats::of(&t).links {
        let s = &l.stats;
        in_range(&format!("{} longest", l.link), s.longest, 120, 124);
        let over_20: usize = s.histogram.iter().filter(|h| h.0 > 20).map(|h| h.1).sum();
        assert_eq!(over_20, 1, "{}: {:?}", l.link, s.histogram);
        in_range(
            &format!("{} blackouts > 2", l.link),
            s.longer_than_2,
            12,
            20,
        );
    }
}

/// Thesis Fig. 1.2 bottom: "the average packet loss probability in the period from
/// 5 s to 20 s is 0.7 and 5 blackouts longer than 100 packets occur".
/// Tolerances: loss 0.70 +- 0.05, 5 +- 1 blackouts over 100 in that window.
#[test]
fn bad_matches_thesis_fig_1_2_bottom() {
    let t = load(Preset::Bad);
    let from = (5.0 / t.period).round() as usize;
    let to = (20.0 / t.period).round() as usize;
    for l in TraceStats::of_window(&t, from, to).links {
        let s = &l.stats;
        in_range(&format!("{} loss 5-20 s", l.link), s.loss_rate, 0.65, 0.75);
        in_range(
            &format!("{} blackouts > 100 in 5-20 s", l.link),
            s.longer_than_100,
            4,
            6,
        );
    }
}

/// Thesis Fig. 2.2: the Wi-Fi tail is heavier than the geometric tail of an i.i.d.
/// channel with the same loss rate. Checked as: P(len >= L) above the i.i.d. value
/// at every L from 3 to the longest blackout, and at least 100x above it at L = 10
/// and at the longest blackout (where "heavy" shows; at L <= 2 the two are close by
/// construction, both start at 1).
#[test]
fn tails_are_heavier_than_iid() {
    for preset in Preset::ALL {
        for l in TraceStats::of(&load(preset)).links {
            let s: &BlackoutStats = &l.stats;
            let who = format!("{} {}", preset.name(), l.link);
            for len in 3..=s.longest {
                let (emp, iid) = (s.ccdf_at(len), iid_ccdf(s.loss_rate, len));
                assert!(emp > iid, "{who}: P(len >= {len}) = {emp} vs i.i.d. {iid}");
            }
            for len in [10, s.longest] {
                let (emp, iid) = (s.ccdf_at(len), iid_ccdf(s.loss_rate, len));
                assert!(
                    emp >= 100.0 * iid,
                    "{who}: P(len >= {len}) = {emp} vs i.i.d. {iid}"
                );
            }
        }
    }
}

#[test]
fn readme_documents_the_bundled_seeds() {
    let readme = include_str!("../../../../traces/README.md");
    for preset in Preset::ALL {
        let line = readme
            .lines()
            .find(|l| l.starts_with(&format!("safeloop trace synth --preset {} ", preset.name())))
            .unwrap_or_else(|| panic!("README has no command for {}", preset.name()));
        assert!(
            line.contains(&format!("--seed {} ", preset.bundled_seed())),
            "{line}"
        );
    }
}

#[test]
fn the_outage_is_the_only_difference() {
    let (good, outage) = (load(Preset::Good), load(Preset::GoodWithOutage));
    let differing: Vec<u64> = good
        .rows
        .iter()
        .zip(&outage.rows)
        .filter(|(a, b)| a.arrivals != b.arrivals)
        .map(|(a, _)| a.step)
        .collect();
    assert!(!differing.is_empty());
    assert!(
        differing.iter().all(|s| (4000..4120).contains(s)),
        "{differing:?}"
    );
}
