//! The userspace loss-injection UDP proxy behind `safeloop netem`, on a tokio runtime of its
//! own thread.
//!
//! Kernel netem is not available on the target machines, so loss is injected here: the
//! controller sends to `listen`, the proxy forwards to the actuator at `forward`, and the
//! actuator's replies (to the proxy's forward-side socket) go back to the last controller
//! address seen. Each direction has its own arrival process and the fate of a packet is
//! decided by the step index it carries ([`wire::peek_step`], no key needed), not by its
//! arrival order: step k of a trace governs the packet of step k, whatever was lost or
//! reordered before it. The decision logic is netem's sans-IO [`ProxyCore`]; [`spawn`] wraps it
//! in sockets.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket as StdUdpSocket};
use std::sync::Arc;
use std::time::Duration;

use netem::NetemError;
use netem::channel::{ChannelSpec, Link};
pub use netem::proxy::{
    DirCounters, MAX_AHEAD, ProxyCore, ProxyCounters, StepGate, Verdict, trace_period,
};

/// Everything `safeloop netem` needs.
#[derive(Debug, Clone)]
pub struct ProxyConfig {
    /// Where the controller sends.
    pub listen: SocketAddr,
    /// The actuator.
    pub forward: SocketAddr,
    /// Local address of the forward-side socket (the actuator's "controller address");
    /// port 0 = any free port.
    pub forward_bind: SocketAddr,
    /// Where downlink packets go before the controller has sent anything (a controller daemon
    /// speaks only after its first downlink); later, the source of the latest uplink packet.
    pub controller: Option<SocketAddr>,
    /// Controller -> actuator channel.
    pub uplink: ChannelSpec,
    /// Actuator -> controller channel.
    pub downlink: ChannelSpec,
    /// Seed of the random channel models.
    pub seed: u64,
    /// Loop period in seconds (places piecewise segments; must equal a trace's period).
    pub period: f64,
    /// Extra one-way delay added to every forwarded packet.
    pub delay: Duration,
    /// Stop after this long (None = until stopped, SIGINT or SIGTERM).
    pub duration: Option<Duration>,
    /// Stop on SIGINT or SIGTERM (the command line does; tests do not).
    pub stop_on_sigint: bool,
}

impl ProxyConfig {
    /// A config with perfect channels, no delay, no time limit, seed 1, T = 5 ms.
    pub fn new(listen: SocketAddr, forward: SocketAddr) -> Self {
        let forward_bind = if forward.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        ProxyConfig {
            listen,
            forward,
            forward_bind,
            controller: None,
            uplink: ChannelSpec::Perfect,
            downlink: ChannelSpec::Perfect,
            seed: 1,
            period: 0.005,
            delay: Duration::ZERO,
            duration: None,
            stop_on_sigint: false,
        }
    }
}

/// Why the proxy could not run.
#[derive(Debug, thiserror::Error)]
pub enum ProxyError {
    /// A channel spec or trace that cannot be used.
    #[error(transparent)]
    Channel(#[from] NetemError),
    /// A socket that could not be bound or configured.
    #[error("{what} {addr}")]
    Socket {
        /// Which socket.
        what: &'static str,
        /// Its address.
        addr: SocketAddr,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The runtime could not start or the proxy thread died.
    #[error("proxy runtime: {0}")]
    Runtime(String),
}

impl ProxyError {
    /// 2 for a channel spec or trace that cannot be used, 1 for sockets and the runtime.
    pub fn exit_code(&self) -> u8 {
        match self {
            ProxyError::Channel(_) => 2,
            ProxyError::Socket { .. } | ProxyError::Runtime(_) => 1,
        }
    }
}

/// A running proxy (on its own thread); [`ProxyHandle::stop`] or the end of the configured
/// duration ends it.
pub struct ProxyHandle {
    listen: SocketAddr,
    forward_local: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<ProxyCounters>>,
}

impl ProxyHandle {
    /// The address the controller should send to (with the actual port if 0 was asked).
    pub fn listen_addr(&self) -> SocketAddr {
        self.listen
    }

    /// The local address of the forward-side socket: where the actuator must send replies.
    pub fn forward_local_addr(&self) -> SocketAddr {
        self.forward_local
    }

    /// Stops the proxy and returns its counters.
    pub fn stop(mut self) -> Result<ProxyCounters, ProxyError> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        self.join_inner()
    }

    /// Waits until the proxy ends by itself (duration or SIGINT) and returns its counters.
    pub fn join(mut self) -> Result<ProxyCounters, ProxyError> {
        self.join_inner()
    }

    fn join_inner(&mut self) -> Result<ProxyCounters, ProxyError> {
        match self.thread.take() {
            Some(t) => t
                .join()
                .map_err(|_| ProxyError::Runtime("proxy thread panicked".into())),
            None => Err(ProxyError::Runtime("already joined".into())),
        }
    }
}

impl Drop for ProxyHandle {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

fn bind(what: &'static str, addr: SocketAddr) -> Result<StdUdpSocket, ProxyError> {
    let err = |source| ProxyError::Socket { what, addr, source };
    let s = StdUdpSocket::bind(addr).map_err(err)?;
    s.set_nonblocking(true).map_err(err)?;
    Ok(s)
}

/// Binds both sockets, builds the channel models and starts the proxy on its own thread.
pub fn spawn(cfg: ProxyConfig) -> Result<ProxyHandle, ProxyError> {
    let core = ProxyCore::new(&cfg.uplink, &cfg.downlink, cfg.seed, cfg.period)?;
    let listen = bind("listen", cfg.listen)?;
    let fwd = bind("forward-side", cfg.forward_bind)?;
    let local = |s: &StdUdpSocket, what, addr| {
        s.local_addr()
            .map_err(|source| ProxyError::Socket { what, addr, source })
    };
    let listen_addr = local(&listen, "listen", cfg.listen)?;
    let forward_local = local(&fwd, "forward-side", cfg.forward_bind)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ProxyError::Runtime(e.to_string()))?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("netem-proxy".into())
        .spawn(move || rt.block_on(serve(core, listen, fwd, cfg, stop_rx)))
        .map_err(|e| ProxyError::Runtime(e.to_string()))?;
    Ok(ProxyHandle {
        listen: listen_addr,
        forward_local,
        stop: Some(stop_tx),
        thread: Some(thread),
    })
}

/// A packet waiting out the configured delay.
struct Delayed {
    due: tokio::time::Instant,
    bytes: Vec<u8>,
    to: SocketAddr,
    link: Link,
}

async fn serve(
    mut core: ProxyCore,
    listen: StdUdpSocket,
    fwd: StdUdpSocket,
    cfg: ProxyConfig,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) -> ProxyCounters {
    let (listen, fwd) = match (
        tokio::net::UdpSocket::from_std(listen),
        tokio::net::UdpSocket::from_std(fwd),
    ) {
        (Ok(l), Ok(f)) => (Arc::new(l), Arc::new(f)),
        // Only fails outside a runtime, which cannot happen here; report nothing forwarded.
        _ => return core.counters(),
    };
    let end = cfg
        .duration
        .map(|d| tokio::time::Instant::now() + d)
        .unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(100 * 365 * 86_400));
    let sigint = async {
        if cfg.stop_on_sigint {
            interrupted().await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::pin!(sigint);
    let mut controller: Option<SocketAddr> = cfg.controller;
    let mut buf_up = vec![0u8; 65_536];
    let mut buf_down = vec![0u8; 65_536];
    // A constant delay keeps FIFO order, so one queue with the head's deadline suffices.
    let mut delayed: VecDeque<Delayed> = VecDeque::new();
    let far = tokio::time::Instant::now() + Duration::from_secs(100 * 365 * 86_400);
    loop {
        let next_due = delayed.front().map_or(far, |d| d.due);
        tokio::select! {
            _ = &mut stop => break,
            _ = &mut sigint => break,
            _ = tokio::time::sleep_until(end) => break,
            _ = tokio::time::sleep_until(next_due), if !delayed.is_empty() => {
                let now = tokio::time::Instant::now();
                while delayed.front().is_some_and(|d| d.due <= now) {
                    if let Some(d) = delayed.pop_front() {
                        let sock = match d.link { Link::Uplink => &fwd, Link::Downlink => &listen };
                        if sock.send_to(&d.bytes, d.to).await.is_err() {
                            core.count(d.link, |c| c.send_errors += 1);
                        }
                    }
                }
            }
            r = listen.recv_from(&mut buf_up) => {
                // Receive errors (e.g. ICMP feedback) are transient: keep serving.
                let Ok((n, src)) = r else { continue };
                let verdict = core.on_datagram(Link::Uplink, &buf_up[..n]);
                // Junk must not redirect the replies: only a datagram that looks like a
                // packet names the controller (forging one needs no key, but then the
                // loop's authentication rejects what arrives there).
                if matches!(verdict, Verdict::Forward | Verdict::Drop) {
                    controller = Some(src);
                }
                if verdict == Verdict::Forward {
                    if cfg.delay.is_zero() {
                        if fwd.send_to(&buf_up[..n], cfg.forward).await.is_err() {
                            core.count(Link::Uplink, |c| c.send_errors += 1);
                        }
                    } else {
                        delayed.push_back(Delayed {
                            due: tokio::time::Instant::now() + cfg.delay,
                            bytes: buf_up[..n].to_vec(),
                            to: cfg.forward,
                            link: Link::Uplink,
                        });
                    }
                }
            }
            r = fwd.recv_from(&mut buf_down) => {
                let Ok((n, src)) = r else { continue };
                if src != cfg.forward {
                    core.count(Link::Downlink, |c| c.stranger += 1);
                    continue;
                }
                let verdict = core.on_datagram(Link::Downlink, &buf_down[..n]);
                if verdict != Verdict::Forward {
                    continue;
                }
                let Some(to) = controller else {
                    // Decided (so the step's fate is fixed) but nowhere to go yet.
                    core.count(Link::Downlink, |c| { c.forwarded -= 1; c.no_peer += 1; });
                    continue;
                };
                if cfg.delay.is_zero() {
                    if listen.send_to(&buf_down[..n], to).await.is_err() {
                        core.count(Link::Downlink, |c| c.send_errors += 1);
                    }
                } else {
                    delayed.push_back(Delayed {
                        due: tokio::time::Instant::now() + cfg.delay,
                        bytes: buf_down[..n].to_vec(),
                        to,
                        link: Link::Downlink,
                    });
                }
            }
        }
    }
    core.counters()
}

/// Resolves on SIGINT or SIGTERM: a proxy stopped by `kill` or a job runner still prints its
/// counters. If a handler cannot be installed, that signal keeps its default action.
pub async fn interrupted() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
