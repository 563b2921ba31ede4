//! The transport abstraction: one [`Publisher`] and one [`Subscriber`] per pipeline edge,
//! with two implementations that carry the same message bytes:
//!
//! - [`shm`]: iceoryx2 zero-copy shared memory between OS processes;
//! - [`inproc`]: crossbeam channels of 64-byte-aligned buffers between threads.
//!
//! Semantics shared by both (a stage cannot tell which one it runs on):
//!
//! - **Credit-based backpressure, never a drop.** An edge has a depth `N` of credits. A
//!   loan takes one; it comes back when the consumer drops the [`ReceivedMessage`] of that
//!   message (or when an unsent loan is dropped). With all `N` taken, [`Publisher::loan`]
//!   blocks until the consumer releases a message. So the producer is never more than `N`
//!   messages ahead of the consumer's releases, and at most `N` messages of an edge exist at
//!   any time (queued, being read, or being written), whatever the stream length.
//! - **Event-driven waits.** A blocked call sleeps on an event (iceoryx2 listener / channel
//!   receive) and wakes when the peer acts, or every [`WaitPolicy::check_interval`] to check
//!   the cancel flag, the watchdog and whether the peer is still alive; it never spins.
//! - **Dead peers are noticed**: a blocked call returns [`TransportError::PeerDied`] /
//!   [`TransportError::Timeout`] / [`TransportError::Cancelled`] instead of blocking forever.
//! - **Clean end**: a producer sends an end-of-stream message and calls
//!   [`Publisher::finish`], which waits until the consumer has released everything. After the
//!   producer is gone and everything was received, [`Subscriber::recv`] returns `Ok(None)`.

pub mod inproc;
pub mod lanes;
pub mod shm;

mod error;
mod message;
mod policy;

pub use error::TransportError;
pub use lanes::{Dealer, Merger, Replica};
pub use message::{LoanedMessage, ReceivedMessage};
pub use policy::{CancelFlag, EdgeConfig, WaitPolicy};

/// Sending end of one edge.
pub trait Publisher {
    /// Name of the edge.
    fn edge(&self) -> &str;

    /// Completes the ready handshake: returns once a subscriber is connected, so no message
    /// can be lost. Called by the first [`loan`](Publisher::loan) if not called before.
    fn connect(&mut self) -> Result<(), TransportError>;

    /// A 64-byte-aligned buffer of exactly `len` bytes to write one message into, blocking
    /// while all `depth` credits are taken (backpressure).
    fn loan(&mut self, len: usize) -> Result<LoanedMessage, TransportError>;

    /// Delivers a loaned, written message. Never blocks for queue space (the loan reserved
    /// it).
    fn send(&mut self, message: LoanedMessage) -> Result<(), TransportError>;

    /// Messages sent and not yet released by the consumer (loans not counted).
    fn in_flight(&self) -> usize;

    /// Waits until the consumer has released every message sent (call after the last
    /// send, before dropping the publisher).
    fn finish(&mut self) -> Result<(), TransportError>;
}

/// Receiving end of one edge.
pub trait Subscriber {
    /// Name of the edge.
    fn edge(&self) -> &str;

    /// Completes the ready handshake: returns once the publisher is connected. Called by the
    /// first [`recv`](Subscriber::recv) if not called before.
    fn connect(&mut self) -> Result<(), TransportError>;

    /// The next message, blocking until one arrives. `Ok(None)`: the publisher finished and
    /// left, and every message was received. Dropping the returned message releases it and
    /// returns its credit to the publisher.
    fn recv(&mut self) -> Result<Option<ReceivedMessage>, TransportError>;
}

impl<P: Publisher + ?Sized> Publisher for Box<P> {
    fn edge(&self) -> &str {
        (**self).edge()
    }
    fn connect(&mut self) -> Result<(), TransportError> {
        (**self).connect()
    }
    fn loan(&mut self, len: usize) -> Result<LoanedMessage, TransportError> {
        (**self).loan(len)
    }
    fn send(&mut self, message: LoanedMessage) -> Result<(), TransportError> {
        (**self).send(message)
    }
    fn in_flight(&self) -> usize {
        (**self).in_flight()
    }
    fn finish(&mut self) -> Result<(), TransportError> {
        (**self).finish()
    }
}

impl<S: Subscriber + ?Sized> Subscriber for Box<S> {
    fn edge(&self) -> &str {
        (**self).edge()
    }
    fn connect(&mut self) -> Result<(), TransportError> {
        (**self).connect()
    }
    fn recv(&mut self) -> Result<Option<ReceivedMessage>, TransportError> {
        (**self).recv()
    }
}
