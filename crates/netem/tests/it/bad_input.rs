//! Malformed specs and trace files: refused with an error that says where and why.

use crate::common::temp_path;
use netem::trace::TraceFile;
use netem::{ChannelSpec, Link, NetemError};

fn spec_err(s: &str) -> String {
    match s.parse::<ChannelSpec>() {
        Ok(spec) => panic!("`{s}` parsed as {spec:?}"),
        Err(e) => {
            assert!(matches!(e, NetemError::Spec { .. }), "{e:?}");
            e.to_string()
        }
    }
}

#[test]
fn malformed_specs_name_the_spec_field_and_reason() {
    let cases = [
        ("bernoulli:1.5", "probability 1.5 not in [0, 1]"),
        ("bernoulli:-0.1", "probability -0.1 not in [0, 1]"),
        ("bernoulli:NaN", "not in [0, 1]"),
        ("bernoulli:abc", "`abc` is not a number"),
        ("bernoulli", "missing"),
        ("bernoulli:", "missing"),
        ("perfect:1", "takes none"),
        ("piecewise:0.5@1", "must start at 0"),
        ("piecewise:0.5@0,0.6@0", "greater than the previous start"),
        (
            "piecewise:0.5@0,0.6@2,0.7@1",
            "greater than the previous start",
        ),
        ("piecewise:0.5", "not of the form P@T"),
        ("piecewise:0.5@0,2@1", "probability 2 not in [0, 1]"),
        ("piecewise:0.5@0,0.5@soon", "not a time in seconds"),
        ("gilbert-elliott:0.1,0.2,0.3", "expected 4 values"),
        (
            "gilbert-elliott:0.1,0.2,0.3,1.1",
            "probability 1.1 not in [0, 1]",
        ),
        ("gilbert-elliott:0,0,0.5,0.5", "p + r must be > 0"),
        ("trace:", "missing"),
        ("wifi:0.5", "unknown channel `wifi`"),
        ("", "unknown channel"),
    ];
    for (spec, reason) in cases {
        let msg = spec_err(spec);
        assert!(msg.contains(&format!("`{spec}`")), "{spec}: {msg}");
        assert!(msg.contains(reason), "{spec}: `{msg}` lacks `{reason}`");
    }
    let msg = spec_err("bernoulli:1.5");
    assert_eq!(
        msg,
        "invalid channel spec `bernoulli:1.5`: p: probability 1.5 not in [0, 1]"
    );
    let msg = spec_err("gilbert-elliott:0.1,0.2,0.3,1.1");
    assert!(msg.contains(": k: "), "{msg}");
}

#[test]
fn bad_period_is_refused_at_build() {
    for period in [0.0, -0.005, f64::NAN, f64::INFINITY] {
        let err = ChannelSpec::Perfect.build(Link::Uplink, 0, period).err();
        assert!(
            err.is_some_and(|e| e.to_string().contains("period")),
            "{period}"
        );
    }
}

#[test]
fn missing_trace_file_names_the_path() {
    let spec: ChannelSpec = "trace:/missing/file".parse().expect("a path parses");
    let err = spec
        .build(Link::Uplink, 0, 0.005)
        .err()
        .expect("no such file");
    assert!(matches!(err, NetemError::Io { .. }));
    assert!(err.to_string().contains("/missing/file"), "{err}");
}

const GOOD: &str = "\
# safeloop-trace v1
# period: 0.005 s
# links: uplink downlink
# steps: 4
# provenance: hand-written test
0 1 1
1 0 1
2 1 0
3 1 1
";

fn trace_err(text: &str) -> String {
    match TraceFile::parse(text) {
        Ok(t) => panic!("parsed: {t:?}"),
        Err(e) => {
            assert!(matches!(e, NetemError::Trace { .. }), "{e:?}");
            e.to_string()
        }
    }
}

#[test]
fn the_reference_text_parses() {
    let t = TraceFile::parse(GOOD).expect("parses");
    assert_eq!(t.steps(), 4);
    assert_eq!(t.column(0), [true, false, true, true]);
}

#[test]
fn bad_rows_name_the_line_and_reason() {
    let cases = [
        (
            GOOD.replace("2 1 0", "2 1 2"),
            "line 8: arrival flag of link `downlink` is `2`",
        ),
        (
            GOOD.replace("2 1 0", "2 1 0 1"),
            "line 8: wrong number of columns: expected 3",
        ),
        (
            GOOD.replace("1 0 1", "1 0"),
            "line 7: wrong number of columns: expected 3",
        ),
        (
            GOOD.replace("2 1 0", "3 1 0"),
            "line 8: non-consecutive step index: expected 2, found 3",
        ),
        (GOOD.replace("0 1 1", "x 1 1"), "line 6: step index `x`"),
        (
            GOOD.replace("2 1 0", "# late comment"),
            "line 8: `#` line after the first row",
        ),
    ];
    for (text, want) in cases {
        let msg = trace_err(&text);
        assert!(msg.contains(want), "`{msg}` lacks `{want}`");
    }
}

#[test]
fn truncated_traces_are_refused() {
    // Cut in the middle of the last row.
    let cut = &GOOD[..GOOD.len() - 3];
    let msg = trace_err(cut);
    assert!(msg.contains("line 9: truncated row"), "{msg}");
    // Cut at a row boundary: only the `steps` header can tell.
    let cut = GOOD.trim_end_matches("3 1 1\n");
    let msg = trace_err(cut);
    assert!(msg.contains("steps: 4") && msg.contains("3 rows"), "{msg}");
    // Cut inside the header.
    let msg = trace_err("# safeloop-trace v1\n# period: 0.005 s\n");
    assert!(msg.contains("missing header key `links`"), "{msg}");
}

#[test]
fn bad_headers_name_the_line_and_reason() {
    let cases = [
        (
            GOOD.replace("0.005 s", "-0.005"),
            "line 2: bad period `-0.005`",
        ),
        (GOOD.replace("0.005 s", "fast"), "line 2: bad period `fast`"),
        (GOOD.replace("0.005 s", "0"), "line 2: bad period `0`"),
        (GOOD.replace("0.005 s", "5 ms"), "line 2: bad period `5 ms`"),
        (
            GOOD.replace("# period: 0.005 s\n", ""),
            "missing header key `period`",
        ),
        (
            GOOD.replace("# provenance: hand-written test\n", ""),
            "missing header key `provenance`",
        ),
        (
            GOOD.replace("# steps: 4\n", ""),
            "missing header key `steps`",
        ),
        (
            GOOD.replace("# steps: 4\n", "# steps: 4\n# steps: 4\n"),
            "line 5: duplicate header key `steps`",
        ),
        (
            GOOD.replace("uplink downlink", "up up"),
            "line 3: link `up` named twice",
        ),
        (
            GOOD.replace("uplink downlink", "up#1"),
            "line 3: bad link name",
        ),
        (
            GOOD.replace("v1", "v2"),
            "line 1: unsupported format version 2",
        ),
        (
            GOOD.replace("# safeloop-trace v1", "step up down"),
            "line 1: not a safeloop trace",
        ),
        (
            GOOD.replace("# steps: 4", "# steps: 4\n# delays: maybe"),
            "line 5: bad `delays` value `maybe`",
        ),
        (String::new(), "line 1: empty file"),
    ];
    for (text, want) in cases {
        let msg = trace_err(&text);
        assert!(msg.contains(want), "`{msg}` lacks `{want}`");
    }
}

#[test]
fn bad_delays_are_refused() {
    let text = GOOD
        .replace("# steps: 4", "# steps: 4\n# delays: yes")
        .replace("0 1 1\n", "0 1 1 812 -\n")
        .replace("1 0 1\n", "1 0 1 - 900\n")
        .replace("2 1 0\n", "2 1 0 1200 -\n")
        .replace("3 1 1\n", "3 1 1 1.5ms 700\n");
    let msg = trace_err(&text);
    assert!(
        msg.contains("line 10: delay of link `uplink` is `1.5ms`"),
        "{msg}"
    );
}

#[test]
fn file_errors_name_the_path_and_line() {
    let path = temp_path("bad-row.trace");
    std::fs::write(&path, GOOD.replace("2 1 0", "2 1 7")).expect("write");
    let err = TraceFile::read(&path).expect_err("bad row");
    let msg = err.to_string();
    assert!(
        msg.starts_with(&format!("{}: line 8:", path.display())),
        "{msg}"
    );
}

#[test]
fn garbage_never_panics() {
    // A few hostile inputs; the property is "returns", not what it returns.
    let inputs = [
        "#",
        "# safeloop-trace v",
        "# safeloop-trace v99999999999999999999",
        "# safeloop-trace v1\n# steps: 18446744073709551615\n",
        "# safeloop-trace v1\n# period: 1e308 s\n# links: a\n# steps: 1\n# provenance: x\n0 1\n",
        "\u{feff}# safeloop-trace v1",
        "# safeloop-trace v1\n# links: \n",
    ];
    for text in inputs {
        let _ = TraceFile::parse(text);
    }
    for spec in [
        "piecewise:,,,",
        "gilbert-elliott:,,,",
        "trace",
        ":",
        "::::",
        "piecewise:@",
    ] {
        let _ = spec.parse::<ChannelSpec>();
    }
}
