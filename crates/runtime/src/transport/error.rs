//! [`TransportError`]: why a loan, send, receive, handshake or cleanup did not succeed.

use std::time::Duration;

/// A transport operation failed. Each message names the edge.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransportError {
    /// The process at the other end of the edge died (found dead by iceoryx2's node
    /// monitoring, or its channel end was dropped without finishing).
    #[error(
        "edge '{edge}': the {peer} at the other end died ({detail}); check that stage's exit status and log"
    )]
    PeerDied {
        /// Edge.
        edge: String,
        /// "publisher" or "subscriber".
        peer: &'static str,
        /// How it was found.
        detail: String,
    },
    /// The consumer went away cleanly while the producer still had messages to send.
    #[error(
        "edge '{edge}': the subscriber closed the edge; {undelivered} message(s) were not consumed"
    )]
    Closed {
        /// Edge.
        edge: String,
        /// Messages in flight when it was noticed.
        undelivered: usize,
    },
    /// The watchdog expired: the peer is alive but did nothing for too long.
    #[error(
        "edge '{edge}': waited {waited:?} for {waiting_for} (watchdog); is the peer stage hung or not started? Raise WaitPolicy::timeout for slow stages"
    )]
    Timeout {
        /// Edge.
        edge: String,
        /// What the call waited for.
        waiting_for: &'static str,
        /// How long.
        waited: Duration,
    },
    /// The cancel flag was set.
    #[error("edge '{edge}': cancelled")]
    Cancelled {
        /// Edge.
        edge: String,
    },
    /// Bad settings.
    #[error("edge '{edge}': invalid configuration: {problem}")]
    InvalidConfig {
        /// Edge.
        edge: String,
        /// What is wrong.
        problem: String,
    },
    /// A run id or edge name that cannot be used in resource names.
    #[error("invalid {what} {name:?}: {problem}")]
    InvalidName {
        /// "run id" or "edge name".
        what: &'static str,
        /// The name.
        name: String,
        /// What is wrong.
        problem: &'static str,
    },
    /// A message loaned from one transport was sent on another.
    #[error(
        "edge '{edge}': the message was loaned from another edge or transport; send it on the publisher that loaned it"
    )]
    ForeignLoan {
        /// Edge.
        edge: String,
    },
    /// Shared memory handed out a payload that is not 64-byte aligned (the message format
    /// requires it).
    #[error("edge '{edge}': shared-memory payload at {addr:#x} is not 64-byte aligned")]
    Misaligned {
        /// Edge.
        edge: String,
        /// Address.
        addr: usize,
    },
    /// Memory for a message could not be obtained.
    #[error("edge '{edge}': could not obtain {len} bytes for a message: {detail}")]
    OutOfMemory {
        /// Edge.
        edge: String,
        /// Bytes requested.
        len: usize,
        /// Cause.
        detail: String,
    },
    /// An iceoryx2 call failed.
    #[error("edge '{edge}': iceoryx2 {op} failed: {detail}")]
    Iceoryx {
        /// Edge (or run id for run-wide operations).
        edge: String,
        /// The operation.
        op: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A filesystem operation on the run's resource directory failed.
    #[error("run '{run}': {op} {path}: {detail}")]
    Io {
        /// Run id.
        run: String,
        /// The operation.
        op: &'static str,
        /// The path.
        path: String,
        /// The OS error.
        detail: String,
    },
}
