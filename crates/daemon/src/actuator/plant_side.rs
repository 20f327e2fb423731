//! The plant link as the actuator's tick loop sees it: lock-step, with a plant that may go
//! away and come back (a restarted plant answers a HELLO again).

use std::time::{Duration, Instant};

use actuator::node::ActuatorNode;

use crate::log::Level;
use crate::plant_link::{ActuatorLink, LinkError};
use crate::shell::{ShellError, ShellLog};

/// The plant link as the tick loop sees it: lock-step, with a plant that may go away and
/// come back.
pub(super) struct Plant {
    /// The iceoryx2 link to the plant daemon.
    pub(super) link: ActuatorLink,
    /// The plant's session (a restarted plant has a new one).
    pub(super) session: u64,
    /// The plant counts its own steps (it only advances on inputs): input k -> state k + 1.
    pub(super) next: u64,
    /// Consecutive steps without a state.
    pub(super) missing: u64,
    /// About a second of silence before the plant counts as gone.
    pub(super) gone_after: u64,
    /// How long a tick waits for the state before holding the input.
    pub(super) state_timeout: Duration,
    /// When the last HELLO to a silent plant went out (re-sent at a bounded rate).
    pub(super) last_rehello: Instant,
    /// The plant answered a HELLO after going silent: it restarted, at a state of its own.
    pub(super) restarted: bool,
}

impl Plant {
    /// x_t, or `None` when the plant did not answer in time (the input stays held).
    pub(super) fn state(
        &mut self,
        t: u64,
        node: &ActuatorNode,
        log: &ShellLog,
    ) -> Result<Option<Vec<f64>>, ShellError> {
        // Once the plant counts as gone, only a HELLO now and then probes it: waiting on the
        // link at every tick would spend each period on a dead peer.
        let polled = if self.missing >= self.gone_after {
            None
        } else {
            // After a miss, only look for the late answer: a dead peer must not cost a period.
            let wait = if self.missing == 0 {
                self.state_timeout
            } else {
                Duration::ZERO
            };
            self.link.wait_state(self.session, self.next, wait)?
        };
        if let Some(s) = polled {
            if self.missing >= self.gone_after {
                answers_again(t, log);
            }
            self.missing = 0;
            return Ok(Some(s.x));
        }
        self.missing += 1;
        if self.missing == 1 {
            log.event(
                Level::Warning,
                format!(
                    "step {t}: no state from the plant within {:?}: holding {:?}",
                    self.state_timeout,
                    node.current()
                ),
            );
        }
        if self.missing == self.gone_after {
            log.event(
                Level::Error,
                format!(
                    "step {t}: the plant has not answered for {} steps",
                    self.gone_after
                ),
            );
            eprintln!("safeloop-actuator: step {t}: the plant does not answer; holding the input");
        }
        // A plant that restarted waits for a HELLO: ask again now and then.
        if self.missing < self.gone_after || self.last_rehello.elapsed() < Duration::from_secs(1) {
            return Ok(None);
        }
        self.last_rehello = Instant::now();
        match self.link.hello(self.session, self.state_timeout) {
            Ok(x) => {
                self.next = 0;
                self.missing = 0;
                self.restarted = true;
                answers_again(t, log);
                Ok(Some(x))
            }
            Err(LinkError::NoPlant { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Sends u_t to the plant and counts the input it will answer with the next state.
    pub(super) fn send_input(&mut self, u: &[f64]) -> Result<(), ShellError> {
        self.link.send_input(self.session, self.next, u)?;
        self.next += 1;
        Ok(())
    }
}

fn answers_again(t: u64, log: &ShellLog) {
    log.event(Level::Warning, format!("step {t}: the plant answers again"));
    eprintln!("safeloop-actuator: step {t}: the plant answers again");
}
