//! `Display` and `FromStr` of channel specs round-trip; `mean_arrival` is the theory.

use netem::ChannelSpec;
use proptest::prelude::*;

fn prob() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(1.0), 0.0..=1.0f64]
}

fn spec() -> impl Strategy<Value = ChannelSpec> {
    prop_oneof![
        Just(ChannelSpec::Perfect),
        prob().prop_map(|p| ChannelSpec::Bernoulli { p }),
        proptest::collection::vec((prob(), 0.001..100.0f64), 0..5).prop_map(|rest| {
            let mut t = 0.0;
            let mut segments = vec![(0.5, 0.0)];
            for (p, dt) in rest {
                t += dt;
                segments.push((p, t));
            }
            ChannelSpec::Piecewise { segments }
        }),
        (prob(), prob(), prob(), prob())
            .prop_filter("p + r > 0", |(p, r, _, _)| p + r > 0.0)
            .prop_map(|(p, r, h, k)| ChannelSpec::GilbertElliott { p, r, h, k }),
        "[a-z0-9_./-]{1,30}".prop_map(|s| ChannelSpec::Trace { path: s.into() }),
    ]
}

proptest! {
    #[test]
    fn display_parses_back(s in spec()) {
        let text = s.to_string();
        let back = text.parse::<ChannelSpec>().map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(back, s);
    }
}

#[test]
fn documented_forms_parse() {
    let cases = [
        ("perfect", ChannelSpec::Perfect),
        ("bernoulli:0.6", ChannelSpec::Bernoulli { p: 0.6 }),
        (
            "piecewise:0.9@0,0.3@5,0.9@20",
            ChannelSpec::Piecewise {
                segments: vec![(0.9, 0.0), (0.3, 5.0), (0.9, 20.0)],
            },
        ),
        (
            "gilbert-elliott:0.01,0.2,0.1,0.99",
            ChannelSpec::GilbertElliott {
                p: 0.01,
                r: 0.2,
                h: 0.1,
                k: 0.99,
            },
        ),
        (
            "trace:traces/good.trace",
            ChannelSpec::Trace {
                path: "traces/good.trace".into(),
            },
        ),
    ];
    for (text, want) in cases {
        assert_eq!(text.parse::<ChannelSpec>().expect(text), want);
        assert_eq!(want.to_string(), text);
    }
}

#[test]
fn mean_arrival_is_the_steady_state() {
    assert_eq!(ChannelSpec::Perfect.mean_arrival(), Some(1.0));
    assert_eq!(ChannelSpec::Bernoulli { p: 0.2 }.mean_arrival(), Some(0.2));
    let ge = ChannelSpec::GilbertElliott {
        p: 0.1,
        r: 0.3,
        h: 0.2,
        k: 1.0,
    };
    assert!((ge.mean_arrival().expect("some") - (0.3 + 0.02) / 0.4).abs() < 1e-15);
    let one = ChannelSpec::Piecewise {
        segments: vec![(0.4, 0.0)],
    };
    assert_eq!(one.mean_arrival(), Some(0.4));
    let two = ChannelSpec::Piecewise {
        segments: vec![(0.4, 0.0), (0.9, 1.0)],
    };
    assert_eq!(two.mean_arrival(), None);
    assert_eq!(ChannelSpec::Trace { path: "x".into() }.mean_arrival(), None);
}

#[test]
fn specs_serialize_as_their_text() {
    let spec = ChannelSpec::GilbertElliott {
        p: 0.01,
        r: 0.2,
        h: 0.1,
        k: 0.99,
    };
    let json = serde_json::to_string(&spec).expect("serializes");
    assert_eq!(json, "\"gilbert-elliott:0.01,0.2,0.1,0.99\"");
    assert_eq!(
        serde_json::from_str::<ChannelSpec>(&json).expect("deserializes"),
        spec
    );
    let err = serde_json::from_str::<ChannelSpec>("\"bernoulli:1.5\"").expect_err("refused");
    assert!(
        err.to_string().contains("probability 1.5 not in [0, 1]"),
        "{err}"
    );
}
