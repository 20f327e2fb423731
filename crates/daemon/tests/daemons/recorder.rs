//! The trace recorder on loopback: a clean run sees (almost) every probe in time, and with
//! the proxy in between replaying a trace it recovers that trace, the differences being
//! probes that arrived late (the machine's own stalls), never probes that vanished.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use daemon::proxy::{self, ProxyConfig};
use daemon::recorder::{self, Fate, RecorderConfig};
use netem::TraceFile;
use netem::channel::ChannelSpec;

fn free_addr() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

fn cfgs(
    rec_peer: SocketAddr,
    echo_peer: SocketAddr,
    rec_bind: SocketAddr,
    echo_bind: SocketAddr,
    period: Duration,
    secs: u64,
) -> (RecorderConfig, RecorderConfig) {
    let mut r = RecorderConfig::new(rec_bind, rec_peer);
    r.period = period;
    r.duration = Duration::from_secs(secs);
    r.same_clock = true;
    let mut e = RecorderConfig::new(echo_bind, echo_peer);
    e.period = period;
    e.duration = Duration::from_secs(secs + 10);
    e.same_clock = true;
    (r, e)
}

#[test]
fn clean_loopback_run_sees_every_probe() {
    let _g = crate::harness::serial();
    let (ra, ea) = (free_addr(), free_addr());
    let (rc, ec) = cfgs(ea, ra, ra, ea, Duration::from_millis(5), 3);
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let echo = std::thread::spawn(move || recorder::echo(&ec, s).unwrap());
    let (trace, sum) = recorder::record(&rc, stop).unwrap();
    let es = echo.join().unwrap();
    eprintln!(
        "{:?}\n{es:?}",
        (sum.in_time, sum.late, sum.lost, sum.unknown, &sum.side)
    );
    assert_eq!(trace.steps(), 600);
    assert_eq!(sum.lost, [0, 0], "loopback loses nothing");
    assert_eq!(sum.unknown, [0, 0]);
    // VM stalls can make probes late; they must stay rare.
    assert!(sum.late[0] + sum.late[1] < 60, "{sum:?}");
    assert!(
        trace
            .rows
            .iter()
            .all(|r| r.delays_us.iter().all(|d| d.is_some_and(|us| us < 200_000)))
    );
    let text = trace.to_string();
    let back = TraceFile::parse(&text).unwrap();
    assert_eq!(back, trace);
    assert!(
        trace.provenance.starts_with("recorded "),
        "{}",
        trace.provenance
    );
}

/// Through the proxy replaying a trace: every step the trace passes arrives (in time or,
/// after a stall, late), every step it drops never arrives.
#[test]
fn loopback_with_proxy_recovers_the_trace() {
    let _g = crate::harness::serial();
    let bundled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../traces/bad.trace");
    let known = TraceFile::read(&bundled).unwrap();
    let (ra, ea) = (free_addr(), free_addr());
    let mut pc = ProxyConfig::new("127.0.0.1:0".parse().unwrap(), ea);
    pc.forward_bind = "127.0.0.1:0".parse().unwrap();
    pc.uplink = ChannelSpec::Trace {
        path: bundled.clone(),
    };
    pc.downlink = pc.uplink.clone();
    pc.duration = Some(Duration::from_secs(30));
    let h = proxy::spawn(pc).unwrap();
    let (rc, ec) = cfgs(
        h.listen_addr(),
        h.forward_local_addr(),
        ra,
        ea,
        Duration::from_millis(5),
        8,
    );
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let echo = std::thread::spawn(move || recorder::echo(&ec, s).unwrap());
    let (trace, sum) = recorder::record(&rc, stop).unwrap();
    echo.join().unwrap();
    let counters = h.stop().unwrap();
    eprintln!(
        "{:?}\n{counters}",
        (sum.in_time, sum.late, sum.lost, sum.unknown)
    );
    let mut late = [0u32; 2];
    for (l, name) in ["uplink", "downlink"].iter().enumerate() {
        let want = known.column(known.link_index(name).unwrap());
        for r in &trace.rows {
            let k = r.step as usize;
            let got = r.arrivals[l];
            if got != want[k] {
                // Only a passed packet may differ, and only by arriving late.
                assert!(
                    want[k] && !got,
                    "{name} step {k}: recorded {got}, trace {}",
                    want[k]
                );
                assert_eq!(sum.fates[k][l], Fate::Late, "{name} step {k} vanished");
                late[l] += 1;
            }
        }
    }
    assert!(sum.lost[0] as usize >= known.column(0)[..1600].iter().filter(|a| !**a).count());
    eprintln!(
        "differences (late, machine-caused): uplink {} downlink {}",
        late[0], late[1]
    );
    assert!(late[0] + late[1] < 80);
}
