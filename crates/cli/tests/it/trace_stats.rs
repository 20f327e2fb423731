//! `safeloop trace stats` on both links together: the JSON `joint` fields on a hand-made
//! trace, checked against counts made here by a different route (string runs).

use serde_json::Value;

use crate::cli::{safeloop, tmp, write_trace};

/// Uplink and downlink flags of the hand-made trace, one character per step.
const UP: &str = "1100111011000011110";
const DOWN: &str = "1001100011110000001";

/// Lengths of the runs of steps whose (uplink, downlink) pair is `(u, d)`, found by
/// splitting a string of pair codes, not by the scan `netem::stats` uses.
fn runs_of(u: char, d: char) -> Vec<usize> {
    let codes: String = UP
        .chars()
        .zip(DOWN.chars())
        .map(|(a, b)| if (a, b) == (u, d) { 'x' } else { '.' })
        .collect();
    codes
        .split('.')
        .filter(|s| !s.is_empty())
        .map(str::len)
        .collect()
}

fn check_runs(v: &Value, name: &str, runs: &[usize]) {
    let r = &v["joint"][name];
    let steps: usize = runs.iter().sum();
    assert_eq!(r["count"].as_u64(), Some(runs.len() as u64), "{name}: {r}");
    assert_eq!(r["steps"].as_u64(), Some(steps as u64), "{name}: {r}");
    let max = runs.iter().copied().max().unwrap_or(0);
    assert_eq!(r["max_length"].as_u64(), Some(max as u64), "{name}: {r}");
    let mean = if runs.is_empty() {
        0.0
    } else {
        steps as f64 / runs.len() as f64
    };
    let got = r["mean_length"].as_f64().expect("mean_length");
    assert!((got - mean).abs() < 1e-12, "{name}: mean {got} vs {mean}");
}

#[test]
fn trace_stats_json_has_the_joint_statistics() {
    let rows: Vec<String> = UP
        .chars()
        .zip(DOWN.chars())
        .enumerate()
        .map(|(k, (u, d))| format!("{k} {u} {d}"))
        .collect();
    let refs: Vec<&str> = rows.iter().map(String::as_str).collect();
    let path = write_trace("joint-stats.trace", "0.005", &refs);
    let out = safeloop(&["trace", "stats", path.to_str().unwrap(), "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).expect("json");

    let both = runs_of('0', '0');
    let down_only = runs_of('1', '0');
    let up_only = runs_of('0', '1');
    // The hand-made trace has each kind of run, some longer than one step.
    assert!(both.len() >= 2 && down_only.len() >= 2 && up_only.len() >= 2);
    let lost_down: usize = both.iter().sum::<usize>() + down_only.iter().sum::<usize>();
    let lost_down_up_ok: usize = down_only.iter().sum();
    let j = &v["joint"];
    assert_eq!(j["downlink_losses"].as_u64(), Some(lost_down as u64), "{j}");
    assert_eq!(
        j["downlink_lost_uplink_ok"].as_u64(),
        Some(lost_down_up_ok as u64),
        "{j}"
    );
    let fraction = j["fraction_downlink_lost_uplink_ok"].as_f64().unwrap();
    assert!((fraction - lost_down_up_ok as f64 / lost_down as f64).abs() < 1e-12);
    check_runs(&v, "both_down", &both);
    check_runs(&v, "downlink_only", &down_only);
    check_runs(&v, "uplink_only", &up_only);

    let text = safeloop(&["trace", "stats", path.to_str().unwrap()]);
    assert_eq!(text.code, 0, "{}", text.stderr);
    let line = text
        .stdout
        .lines()
        .find(|l| l.contains("lost downlink steps with a working uplink"))
        .unwrap_or_else(|| panic!("{}", text.stdout));
    assert!(
        line.contains(&format!("({lost_down_up_ok} of {lost_down})")),
        "{line}"
    );
}

#[test]
fn trace_stats_json_has_no_joint_without_both_links() {
    let path = tmp("one-link.trace");
    std::fs::write(
        &path,
        "# safeloop-trace v1\n# period: 0.005 s\n# links: uplink\n# delays: no\n# steps: 2\n\
         # provenance: written by the safeloop CLI tests\n0 1\n1 0\n",
    )
    .unwrap();
    let out = safeloop(&["trace", "stats", path.to_str().unwrap(), "--json"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).expect("json");
    assert!(v.get("joint").is_none(), "{v}");
    assert_eq!(v["links"][0]["stats"]["losses"].as_u64(), Some(1));
}

/// Settling times of `rg-rr` and `rg-event` for the 1 m step at 5 s (when the `bad`
/// preset's bad stretch starts), at 5 ms on the linear Segway, over trace file `path`.
fn rr_and_event(path: &std::path::Path) -> [f64; 2] {
    use safeloop::sim::{ControllerKind, DesignCache, SimConfig};
    // One design for every run of these tests: only the trace changes.
    static CACHE: std::sync::LazyLock<DesignCache> = std::sync::LazyLock::new(DesignCache::new);
    let cache = &*CACHE;
    let spec: netem::ChannelSpec = format!("trace:{}", path.display()).parse().unwrap();
    [ControllerKind::RgRr, ControllerKind::RgEvent].map(|kind| {
        let mut cfg = SimConfig::new("segway", kind, "step:1@5".parse().unwrap(), spec.clone());
        cfg.period = Some(0.005);
        cfg.duration = 25.0;
        let (_, stats, _) = cfg.run_one_with(1, false, cache, None).expect("run");
        assert_eq!(stats.violations, 0, "{kind:?} on {}", path.display());
        stats.settling_time_s.expect("settles")
    })
}

/// Thesis 3.8's direction on the bundled traces: Reference Reset settles well before the
/// event-based RG where the links fail partly apart (`bad-perlink.trace`), and with it
/// where they fail together (`bad.trace`, one shared state).
#[test]
fn rr_beats_event_rg_on_the_perlink_trace_only() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../traces");
    let [rr, event] = rr_and_event(&dir.join("bad-perlink.trace"));
    assert!(
        rr < 0.8 * event,
        "bad-perlink: rg-rr {rr} s vs rg-event {event} s"
    );
    let [rr, event] = rr_and_event(&dir.join("bad.trace"));
    assert!(
        (rr / event - 1.0).abs() < 0.02,
        "bad: rg-rr {rr} s vs rg-event {event} s"
    );
}

/// The gain follows the link correlation: on the trace generated at rho = 0 (independent
/// links) RR is faster, at rho = 1 (shared state, same seed) within 5 % of the event RG.
#[test]
fn rr_gain_grows_as_the_links_decorrelate() {
    let ratio = |rho: f64, seed: u64| {
        let t = netem::synth::synth_preset_rho(netem::synth::Preset::Bad, seed, None, None, rho)
            .expect("synth");
        let path = tmp(&format!("bad-rho{rho}-seed{seed}.trace"));
        t.write(&path).expect("write");
        let [rr, event] = rr_and_event(&path);
        rr / event
    };
    let independent = ratio(0.0, 1);
    assert!(independent < 0.9, "rho 0: ratio {independent}");
    let shared = ratio(1.0, 1);
    assert!((shared - 1.0).abs() < 0.05, "rho 1: ratio {shared}");
}
