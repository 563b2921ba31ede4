//! Per-edge settings: queue depth, largest message, and how blocking calls wait
//! (watchdog timeout, liveness check interval, cancel flag).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::TransportError;

/// A shared flag that makes every blocked transport call return
/// [`TransportError::Cancelled`] at its next wake (within one check interval).
#[derive(Clone, Debug, Default)]
pub struct CancelFlag(Arc<AtomicBool>);

impl CancelFlag {
    /// A flag that is not set.
    pub fn new() -> CancelFlag {
        CancelFlag::default()
    }

    /// Sets the flag.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether the flag is set.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// The shared atomic, e.g. for a signal handler.
    pub fn as_atomic(&self) -> &Arc<AtomicBool> {
        &self.0
    }
}

/// How a blocking call (loan waiting for credit, recv waiting for data, the handshake)
/// waits.
#[derive(Clone, Debug)]
pub struct WaitPolicy {
    /// Watchdog: the longest one blocking call waits before returning
    /// [`TransportError::Timeout`], even if the peer looks alive (a hung peer). `None`: wait
    /// as long as the peer is alive.
    pub timeout: Option<Duration>,
    /// How often a blocked call wakes up, without any event, to check the cancel flag, the
    /// watchdog and the peer's liveness. Events wake it immediately.
    pub check_interval: Duration,
    /// Cancels every blocked call.
    pub cancel: CancelFlag,
}

impl Default for WaitPolicy {
    /// Watchdog 300 s (a model stage may take seconds per frame on a CPU), checks every 100 ms.
    fn default() -> WaitPolicy {
        WaitPolicy {
            timeout: Some(Duration::from_secs(300)),
            check_interval: Duration::from_millis(100),
            cancel: CancelFlag::new(),
        }
    }
}

/// Settings of one edge. Both ends of an edge must use the same `depth`.
#[derive(Clone, Debug)]
pub struct EdgeConfig {
    /// Messages that may exist at once on the edge (loaned, queued or held by the consumer),
    /// >= 1. 2 lets producer and consumer work in parallel.
    pub depth: usize,
    /// The largest message the edge carries, in bytes (`MessageLayout::total_len` of the
    /// biggest frame). Shared memory is preallocated for `depth` messages of this size
    /// and a larger loan is an error (see [`shm`](super::shm) for the growable variant).
    /// Ignored by the in-process transport, which allocates what each loan asks for.
    pub max_message_len: usize,
    /// How blocking calls wait.
    pub wait: WaitPolicy,
}

impl EdgeConfig {
    /// An edge of `depth` messages of at most `max_message_len` bytes, default waits.
    pub fn new(depth: usize, max_message_len: usize) -> EdgeConfig {
        EdgeConfig {
            depth,
            max_message_len,
            wait: WaitPolicy::default(),
        }
    }

    pub(crate) fn validate(&self, edge: &str) -> Result<(), TransportError> {
        if self.depth == 0 {
            return Err(TransportError::InvalidConfig {
                edge: edge.to_owned(),
                problem: "depth is 0; an edge needs room for at least one message".into(),
            });
        }
        if self.wait.check_interval.is_zero() {
            return Err(TransportError::InvalidConfig {
                edge: edge.to_owned(),
                problem: "wait.check_interval is 0; that would spin".into(),
            });
        }
        Ok(())
    }
}

/// Bookkeeping of one blocking call: its own copy of the policy and when it started.
pub(crate) struct Waiter {
    policy: WaitPolicy,
    started: Instant,
}

/// What a wake-up decided.
pub(crate) enum WakeCheck {
    /// Keep waiting.
    Continue,
    /// Give up with this error.
    Stop(TransportError),
}

impl Waiter {
    pub(crate) fn new(policy: &WaitPolicy) -> Waiter {
        Waiter {
            policy: policy.clone(),
            started: Instant::now(),
        }
    }

    /// How long to sleep at most before the next check.
    pub(crate) fn slice(&self) -> Duration {
        let interval = self.policy.check_interval;
        match self.policy.timeout {
            Some(t) => interval
                .min(t.saturating_sub(self.started.elapsed()))
                .max(Duration::from_millis(1)),
            None => interval,
        }
    }

    /// Cancel flag and watchdog check, run on every wake.
    pub(crate) fn check(&self, edge: &str, waiting_for: &'static str) -> WakeCheck {
        if self.policy.cancel.is_cancelled() {
            return WakeCheck::Stop(TransportError::Cancelled {
                edge: edge.to_owned(),
            });
        }
        if let Some(t) = self.policy.timeout {
            let waited = self.started.elapsed();
            if waited >= t {
                return WakeCheck::Stop(TransportError::Timeout {
                    edge: edge.to_owned(),
                    waiting_for,
                    waited,
                });
            }
        }
        WakeCheck::Continue
    }
}
