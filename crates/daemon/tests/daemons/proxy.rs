//! The loss-injection proxy: sans-IO decisions by step, and the real thing on loopback.

use std::collections::BTreeSet;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use daemon::proxy::{self, ProxyConfig, ProxyCore, Verdict};
use netem::TraceFile;
use netem::channel::{ChannelSpec, Link};
use wire::{Body, Downlink, Key, Packet, Uplink};

fn key() -> Key {
    Key::from_bytes([3; 32])
}

fn up(step: u64) -> Vec<u8> {
    wire::encode(&Packet::new(1, Body::Uplink(Uplink::empty(step))), &key())
}

fn down(step: u64) -> Vec<u8> {
    wire::encode(
        &Packet::new(
            1,
            Body::Downlink(Downlink {
                step,
                x: vec![1.0, 2.0],
                u: vec![0.0],
                s: vec![],
            }),
        ),
        &key(),
    )
}

/// bad.trace relabeled to `period`: its heavy-tailed pattern at another rate.
fn test_trace(period: f64, name: &str) -> (PathBuf, TraceFile) {
    let bundled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../traces/bad.trace");
    let mut t = TraceFile::read(&bundled).unwrap();
    t.period = period;
    t.provenance = format!("synthetic: traces/bad.trace relabeled to T = {period} s for a test");
    let path = crate::harness::temp_path(name);
    t.write(&path).unwrap();
    (path, t)
}

#[test]
fn core_decides_by_step_not_by_arrival_order() {
    let (path, t) = test_trace(0.005, "core.trace");
    let spec = ChannelSpec::Trace { path };
    let mut core = ProxyCore::new(&spec, &spec, 1, 0.005).unwrap();
    let col = t.column(t.link_index("uplink").unwrap());
    // Deliver steps out of order, with duplicates: each verdict must be the trace's row.
    let order: Vec<u64> = (0..3000u64)
        .rev()
        .chain(2990..3010)
        .chain(5990..6010)
        .collect();
    for &k in &order {
        let want = col[(k % col.len() as u64) as usize];
        let v = core.on_datagram(Link::Uplink, &up(k));
        assert_eq!(v == Verdict::Forward, want, "step {k}");
    }
    // Past the end the trace repeats: step 6000 + k is governed by row k.
    for k in 0..50u64 {
        let v = core.on_datagram(Link::Uplink, &up(6000 + k));
        assert_eq!(v == Verdict::Forward, col[k as usize]);
    }
    assert_eq!(
        core.on_datagram(Link::Downlink, b"not a packet"),
        Verdict::Unparseable
    );
    assert_eq!(
        core.on_datagram(Link::Downlink, &down(u64::MAX)),
        Verdict::OutOfRange
    );
    let c = core.counters();
    assert_eq!(c.downlink.unparseable, 1);
    assert_eq!(c.downlink.out_of_range, 1);
    assert_eq!(
        c.uplink.forwarded + c.uplink.dropped,
        order.len() as u64 + 50
    );
}

/// Sends `steps` packets at `period` from `sock` to `to`, built by `make`.
fn pace(
    sock: UdpSocket,
    to: SocketAddr,
    steps: u64,
    period: Duration,
    make: fn(u64) -> Vec<u8>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        for k in 0..steps {
            let due = t0 + period * k as u32;
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            sock.send_to(&make(k), to).unwrap();
        }
    })
}

/// Collects the step indices that arrive at `sock` until `stop`.
fn collect(sock: UdpSocket, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<u64>> {
    std::thread::spawn(move || {
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut buf = [0u8; 2048];
        let mut got = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            if let Ok((n, _)) = sock.recv_from(&mut buf) {
                let p =
                    wire::decode(&buf[..n], &key()).expect("the proxy forwards bytes unchanged");
                got.push(p.step());
            }
        }
        got
    })
}

struct Run {
    up_got: Vec<u64>,
    down_got: Vec<u64>,
    counters: proxy::ProxyCounters,
}

/// Controller and actuator both send `steps` packets at `period` through a proxy.
fn run_through_proxy(
    uplink: ChannelSpec,
    downlink: ChannelSpec,
    period: Duration,
    steps: u64,
    junk: bool,
) -> Run {
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let ctl = UdpSocket::bind(lo).unwrap();
    let act = UdpSocket::bind(lo).unwrap();
    let mut cfg = ProxyConfig::new(lo, act.local_addr().unwrap());
    cfg.forward_bind = lo;
    cfg.uplink = uplink;
    cfg.downlink = downlink;
    cfg.period = period.as_secs_f64();
    cfg.seed = 7;
    cfg.duration = Some(Duration::from_secs(
        steps * period.as_millis() as u64 / 1000 + 30,
    ));
    let h = proxy::spawn(cfg).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let act_rx = collect(act.try_clone().unwrap(), stop.clone());
    let ctl_rx = collect(ctl.try_clone().unwrap(), stop.clone());
    let s1 = pace(ctl, h.listen_addr(), steps, period, up);
    // The proxy learns the controller's address from its first packet: start the
    // downlink a little later so that no downlink packet finds no controller.
    std::thread::sleep(Duration::from_millis(30));
    let s2 = pace(act, h.forward_local_addr(), steps, period, down);
    if junk {
        let j = UdpSocket::bind(lo).unwrap();
        for i in 0..200u32 {
            let _ = j.send_to(&i.to_le_bytes().repeat(i as usize % 20), h.listen_addr());
            let mut truncated = up(u64::from(i));
            truncated.truncate(i as usize % 40);
            let _ = j.send_to(&truncated, h.listen_addr());
            // Paced: a burst would overflow the socket buffer and drop real packets too.
            if i % 10 == 9 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
    s1.join().unwrap();
    s2.join().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let up_got = act_rx.join().unwrap();
    let down_got = ctl_rx.join().unwrap();
    let counters = h.stop().unwrap();
    Run {
        up_got,
        down_got,
        counters,
    }
}

/// The proxy at 1 kHz for 20 s in both directions drops exactly the packets its trace
/// says, by count and by position, and drops (and counts) junk instead of crashing.
#[test]
fn trace_at_1khz_for_20s_drops_exactly_the_trace() {
    let _g = crate::harness::serial();
    let (path, t) = test_trace(0.001, "1khz.trace");
    let spec = ChannelSpec::Trace { path };
    let steps = 20_000u64;
    let started = Instant::now();
    let r = run_through_proxy(spec.clone(), spec, Duration::from_millis(1), steps, true);
    let elapsed = started.elapsed();
    for (name, got, c) in [
        ("uplink", &r.up_got, r.counters.uplink),
        ("downlink", &r.down_got, r.counters.downlink),
    ] {
        let col = t.column(t.link_index(name).unwrap());
        let want: BTreeSet<u64> = (0..steps)
            .filter(|k| col[(*k as usize) % col.len()])
            .collect();
        let got_set: BTreeSet<u64> = got.iter().copied().collect();
        assert_eq!(got.len(), got_set.len(), "{name}: a packet was duplicated");
        let missing: Vec<_> = want.difference(&got_set).take(10).collect();
        let extra: Vec<_> = got_set.difference(&want).take(10).collect();
        assert!(
            missing.is_empty() && extra.is_empty(),
            "{name}: missing {missing:?}, extra {extra:?}"
        );
        let dropped = steps - want.len() as u64;
        assert_eq!(c.dropped, dropped, "{name}");
        assert_eq!(c.forwarded, want.len() as u64, "{name}");
        assert_eq!(c.no_peer, 0);
        eprintln!(
            "{name}: {steps} packets, trace says drop {dropped} ({:.3}), proxy dropped {}, delivered {} at exactly the trace's positions",
            dropped as f64 / steps as f64,
            c.dropped,
            got.len()
        );
    }
    assert_eq!(r.counters.uplink.unparseable, 400, "junk datagrams counted");
    eprintln!("elapsed {elapsed:?}; counters:\n{}", r.counters);
}

/// A Bernoulli spec delivers its arrival probability within 4 sigma (1 kHz, 5 s, both ways).
#[test]
fn bernoulli_rate_within_4_sigma() {
    let _g = crate::harness::serial();
    let p = 0.7;
    let steps = 5000u64;
    let r = run_through_proxy(
        ChannelSpec::Bernoulli { p },
        ChannelSpec::Bernoulli { p },
        Duration::from_millis(1),
        steps,
        false,
    );
    let sigma = (p * (1.0 - p) / steps as f64).sqrt();
    for (name, got, c) in [
        ("uplink", &r.up_got, r.counters.uplink),
        ("downlink", &r.down_got, r.counters.downlink),
    ] {
        let rate = got.len() as f64 / steps as f64;
        eprintln!(
            "{name}: arrival rate {rate:.4} vs p = {p}, sigma {sigma:.4}, z = {:.2}",
            (rate - p) / sigma
        );
        assert!((rate - p).abs() < 4.0 * sigma, "{name}: {rate}");
        assert_eq!(c.forwarded, got.len() as u64);
    }
}

#[test]
fn delay_is_added() {
    let _g = crate::harness::serial();
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let ctl = UdpSocket::bind(lo).unwrap();
    let act = UdpSocket::bind(lo).unwrap();
    act.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut cfg = ProxyConfig::new(lo, act.local_addr().unwrap());
    cfg.delay = Duration::from_millis(30);
    cfg.duration = Some(Duration::from_secs(5));
    let h = proxy::spawn(cfg).unwrap();
    let t = Instant::now();
    ctl.send_to(&up(0), h.listen_addr()).unwrap();
    let mut buf = [0u8; 256];
    act.recv_from(&mut buf).unwrap();
    let d = t.elapsed();
    assert!(
        d >= Duration::from_millis(29) && d < Duration::from_millis(500),
        "{d:?}"
    );
    h.stop().unwrap();
}

#[test]
fn missing_trace_file_is_a_clear_error() {
    let _g = crate::harness::serial();
    let lo: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let mut cfg = ProxyConfig::new(lo, lo);
    cfg.uplink = "trace:/nonexistent/x.trace".parse().unwrap();
    let e = proxy::spawn(cfg).err().unwrap();
    // The OS error is the source of the message, not part of it: read the whole chain.
    let e = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(": ");
    assert!(
        e.contains("/nonexistent/x.trace") && e.contains("No such file"),
        "{e}"
    );
}
