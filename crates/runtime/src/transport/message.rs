//! The two message handles the transports hand out: [`LoanedMessage`] (memory to write the
//! next message into) and [`ReceivedMessage`] (a received message, released on drop).
//!
//! Both deref to the message bytes; on the shared-memory transport those bytes *are* the
//! iceoryx2 sample in shared memory, on the in-process transport an owned aligned buffer.

use std::ops::{Deref, DerefMut};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use crate::AlignedBuf;
use crate::message::{MessageView, ParseError};

use super::inproc::InprocReturn;
use super::shm::{ShmLoan, ShmReceived};

/// Memory for one outgoing message: exactly the requested length, 64-byte aligned. Write
/// the message (see [`MessageLayout::write`](crate::message::MessageLayout::write)), then
/// pass it to [`Publisher::send`](super::Publisher::send). While it exists it holds one of the
/// edge's `depth` credits; dropping it unsent gives memory and credit back.
pub struct LoanedMessage {
    pub(crate) inner: Option<LoanInner>,
    /// Identity of the publisher that loaned it.
    pub(crate) owner: u64,
    /// The publisher's count of outstanding loans, decremented on drop.
    pub(crate) loans: Arc<AtomicUsize>,
}

pub(crate) enum LoanInner {
    Inproc(AlignedBuf),
    Shm(ShmLoan),
}

impl LoanedMessage {
    pub(crate) fn new(inner: LoanInner, owner: u64, loans: &Arc<AtomicUsize>) -> LoanedMessage {
        loans.fetch_add(1, Ordering::SeqCst);
        LoanedMessage {
            inner: Some(inner),
            owner,
            loans: Arc::clone(loans),
        }
    }
}

impl Drop for LoanedMessage {
    fn drop(&mut self) {
        self.loans.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Deref for LoanedMessage {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match &self.inner {
            Some(LoanInner::Inproc(b)) => b,
            Some(LoanInner::Shm(s)) => s.bytes(),
            None => &[],
        }
    }
}

impl DerefMut for LoanedMessage {
    fn deref_mut(&mut self) -> &mut [u8] {
        match &mut self.inner {
            Some(LoanInner::Inproc(b)) => b,
            Some(LoanInner::Shm(s)) => s.bytes_mut(),
            None => &mut [],
        }
    }
}

/// One received message. Deref gives its bytes (64-byte aligned, in place); dropping it
/// releases the memory and returns one credit to the publisher.
pub struct ReceivedMessage {
    pub(crate) inner: Option<RecvInner>,
}

pub(crate) enum RecvInner {
    Inproc { buf: AlignedBuf, back: InprocReturn },
    Shm(ShmReceived),
}

impl ReceivedMessage {
    /// Validates the bytes as a frame message.
    pub fn view(&self) -> Result<MessageView<'_>, ParseError> {
        MessageView::parse(self)
    }
}

impl Deref for ReceivedMessage {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match &self.inner {
            Some(RecvInner::Inproc { buf, .. }) => buf,
            Some(RecvInner::Shm(s)) => s.bytes(),
            None => &[],
        }
    }
}

impl Drop for ReceivedMessage {
    fn drop(&mut self) {
        match self.inner.take() {
            Some(RecvInner::Inproc { buf, back }) => back.release(buf),
            Some(RecvInner::Shm(s)) => s.release(),
            None => {}
        }
    }
}

/// A process-wide unique id for a publisher (to reject loans sent on the wrong one).
pub(crate) fn next_publisher_id() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}
