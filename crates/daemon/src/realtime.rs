//! Real-time scheduling for the threads on a loop's critical path (the actuator's tick and
//! receive threads, the controller's control and receive threads, the plant's step thread).
//!
//! At a 1 ms period a loop step is several wake-ups in a row (the tick, the plant's answer, the
//! downlink at the controller, its command back at the actuator), each of which a busy machine
//! delays by a scheduler slice. `SCHED_FIFO` lets a waking loop thread preempt ordinary work.
//! The daemons ask for it and run without it: an unprivileged user without an `RLIMIT_RTPRIO`
//! allowance is refused by the kernel, which the daemon reports (a note per thread it asked for) and then ignores;
//! `SAFELOOP_REALTIME=0` in the environment stops them from asking. The log
//! threads stay at the ordinary priority: they are off the critical path by design.
//!
//! The kernel's real-time throttling (`/proc/sys/kernel/sched_rt_runtime_us`) keeps a thread
//! that misbehaves at this priority from taking a core for good.

/// The `SCHED_FIFO` priorities of the loop threads: the threads that decide a step above
/// the receive threads that feed them, so that screening datagrams does not delay a tick; a
/// receive thread also pauses under a flood ([`DutyLimit`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A thread that decides or applies a step (a tick, a control step, a plant step).
    Step,
    /// A thread that receives and screens datagrams for a step thread.
    Receive,
}

impl Role {
    /// Its `SCHED_FIFO` priority (1..=99; low values leave room for the system's own).
    pub fn priority(self) -> i32 {
        match self {
            Role::Step => 20,
            Role::Receive => 10,
        }
    }
}

/// Moves the calling thread to `SCHED_FIFO` at `role`'s priority; the error is the kernel's
/// refusal (`EPERM` without the privilege), after which the thread keeps its old policy.
pub fn promote(role: Role) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: role.priority(),
    };
    // SAFETY: `pthread_self` is always a valid handle of the calling thread and `param` is a
    // valid, initialized `sched_param` that outlives the call; the call changes only the
    // calling thread's scheduling policy.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// Whether the calling thread runs under `SCHED_FIFO`.
pub fn is_realtime() -> bool {
    // SAFETY: sched_getscheduler(0) reads the calling thread's policy and touches no memory.
    unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
}

/// Whether the daemons ask for real-time scheduling: unless `SAFELOOP_REALTIME=0`.
pub fn wanted() -> bool {
    std::env::var_os("SAFELOOP_REALTIME").is_none_or(|v| v != "0")
}

/// [`promote`] when [`wanted`], reporting a refusal on stderr as `name: note: ...`: the daemon
/// runs on at the ordinary priority. Returns whether the thread is promoted.
pub fn promote_or_note(name: &str, role: Role) -> bool {
    if !wanted() {
        return false;
    }
    match promote(role) {
        Ok(()) => true,
        Err(e) => {
            eprintln!(
                "{name}: note: real-time scheduling refused ({e}); running at the ordinary priority (SAFELOOP_REALTIME=0 stops asking)"
            );
            false
        }
    }
}

/// How long a receive thread may take datagrams without the socket ever going idle before it
/// pauses: a flood must not hold a core at real-time priority (that would starve every
/// ordinary thread on it and, through the kernel's real-time throttling, the step threads).
pub const BURST: std::time::Duration = std::time::Duration::from_millis(2);
/// The pause after a burst: the socket's buffer holds or drops what arrives meanwhile, so a
/// flooded receive thread takes at most BURST / (BURST + PAUSE) of its core.
pub const PAUSE: std::time::Duration = std::time::Duration::from_millis(1);
/// A gap between two datagrams longer than this means the socket went idle: a new burst.
const IDLE_GAP: std::time::Duration = std::time::Duration::from_micros(200);

/// The duty limit of a receive thread: call [`DutyLimit::datagram`] after each datagram and
/// [`DutyLimit::error`] after a failed receive.
#[derive(Debug)]
pub struct DutyLimit {
    busy_since: std::time::Instant,
    last: std::time::Instant,
    pauses: u64,
}

impl Default for DutyLimit {
    fn default() -> Self {
        let now = std::time::Instant::now();
        Self {
            busy_since: now,
            last: now,
            pauses: 0,
        }
    }
}

impl DutyLimit {
    /// Accounts one datagram; sleeps [`PAUSE`] when datagrams have come back to back for
    /// longer than [`BURST`]. Returns whether it paused.
    pub fn datagram(&mut self) -> bool {
        let now = std::time::Instant::now();
        if now.duration_since(self.last) > IDLE_GAP {
            self.busy_since = now;
        }
        self.last = now;
        if now.duration_since(self.busy_since) <= BURST {
            return false;
        }
        std::thread::sleep(PAUSE);
        self.pauses += 1;
        self.busy_since = std::time::Instant::now();
        self.last = self.busy_since;
        true
    }

    /// After a failed receive: a timeout is the socket's idle wake-up; any other error (one
    /// that may repeat at once, e.g. ICMP feedback) sleeps [`PAUSE`] so that it cannot spin.
    pub fn error(&mut self, e: &std::io::Error) {
        use std::io::ErrorKind::{TimedOut, WouldBlock};
        if !matches!(e.kind(), WouldBlock | TimedOut) {
            std::thread::sleep(PAUSE);
        }
    }

    /// One datagram from `sock` into `buf` (its length), accounted as [`DutyLimit::datagram`];
    /// `None` after a failed receive, accounted as [`DutyLimit::error`].
    pub fn recv(&mut self, sock: &std::net::UdpSocket, buf: &mut [u8]) -> Option<usize> {
        match sock.recv_from(buf) {
            Ok((n, _src)) => {
                self.datagram();
                Some(n)
            }
            Err(e) => {
                self.error(&e);
                None
            }
        }
    }

    /// How many times it paused.
    pub fn pauses(&self) -> u64 {
        self.pauses
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_to_back_datagrams_pause_after_a_burst_and_idle_gaps_reset_it() {
        let mut d = DutyLimit::default();
        let t0 = std::time::Instant::now();
        // Datagrams back to back (no gap): the first pause comes once BURST has passed.
        while !d.datagram() {
            assert!(t0.elapsed() < std::time::Duration::from_secs(5));
        }
        assert!(t0.elapsed() >= BURST + PAUSE);
        assert_eq!(d.pauses(), 1);
        // Datagrams with idle gaps between them never pause.
        let mut d = DutyLimit::default();
        for _ in 0..20 {
            std::thread::sleep(IDLE_GAP * 2);
            assert!(!d.datagram());
        }
        assert_eq!(d.pauses(), 0);
        // A timeout does not sleep; another error does.
        let t = std::time::Instant::now();
        d.error(&std::io::Error::from(std::io::ErrorKind::WouldBlock));
        assert!(t.elapsed() < PAUSE);
        d.error(&std::io::Error::from(std::io::ErrorKind::ConnectionRefused));
        assert!(t.elapsed() >= PAUSE);
    }

    #[test]
    fn a_promoted_thread_runs_fifo_or_the_refusal_leaves_it_as_it_was() {
        // Runs as root here and in CI (then promoted); as a user without the privilege the
        // kernel refuses and nothing changes. Either way the answer matches the thread's state.
        let h = std::thread::spawn(|| {
            let before = is_realtime();
            let r = promote(Role::Step);
            (before, r.is_ok(), is_realtime())
        });
        let (before, ok, after) = h.join().unwrap();
        assert!(!before);
        assert_eq!(ok, after);
        // The caller's thread is untouched by another thread's promotion.
        assert!(!is_realtime());
    }
}
