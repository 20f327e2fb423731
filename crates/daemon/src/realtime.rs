//! Real-time scheduling for the threads on a loop's critical path (the actuator's tick and
//! receive threads, the controller's control and receive threads, the plant's step thread).
//!
//! At a 1 ms period a loop step is several wake-ups in a row (the tick, the plant's answer, the
//! downlink at the controller, its command back at the actuator), each of which a busy machine
//! delays by a scheduler slice. `SCHED_FIFO` lets a waking loop thread preempt ordinary work.
//! The daemons ask for it and run without it: an unprivileged user without an `RLIMIT_RTPRIO`
//! allowance is refused by the kernel, which the daemon reports once and then ignores;
//! `SAFELOOP_REALTIME=0` in the environment stops them from asking. The log
//! threads stay at the ordinary priority: they are off the critical path by design.
//!
//! The kernel's real-time throttling (`/proc/sys/kernel/sched_rt_runtime_us`) keeps a thread
//! that misbehaves at this priority from taking a core for good.

/// The `SCHED_FIFO` priorities of the loop threads: the threads that decide a step above
/// the receive threads that feed them, so that a flood of datagrams cannot delay a tick.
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

#[cfg(test)]
mod tests {
    use super::*;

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
