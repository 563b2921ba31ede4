//! In-process transport: the stages run as threads of one process and an edge is a pair of
//! crossbeam channels carrying owned 64-byte-aligned buffers ([`AlignedBuf`]) with the same
//! message bytes as shared memory would.
//!
//! - data channel, bounded to `depth`: publisher -> subscriber;
//! - return channel: a released message's buffer goes back to the publisher, which both
//!   returns the credit and recycles the allocation (like iceoryx2's chunk pool), so steady
//!   state allocates nothing.
//!
//! Waiting is a channel receive with a timeout (a futex sleep, no spinning), woken by the
//! peer or every `check_interval` for the cancel flag and watchdog. A peer that drops its end
//! (thread ended or panicked) is seen as a disconnected channel.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};

use super::message::{LoanInner, RecvInner, next_publisher_id};
use super::policy::{WaitPolicy, Waiter, WakeCheck};
use super::{EdgeConfig, LoanedMessage, Publisher, ReceivedMessage, Subscriber, TransportError};
use crate::AlignedBuf;

/// Creates both ends of an in-process edge.
pub fn channel(
    edge: &str,
    config: &EdgeConfig,
) -> Result<(InprocPublisher, InprocSubscriber), TransportError> {
    config.validate(edge)?;
    let (data_tx, data_rx) = channel::bounded(config.depth);
    let (back_tx, back_rx) = channel::unbounded();
    let publisher = InprocPublisher {
        edge: edge.to_owned(),
        id: next_publisher_id(),
        depth: config.depth,
        wait: config.wait.clone(),
        data: data_tx,
        returns: back_rx,
        pool: Vec::new(),
        in_flight: 0,
        loans: Arc::new(AtomicUsize::new(0)),
    };
    let subscriber = InprocSubscriber {
        edge: edge.to_owned(),
        wait: config.wait.clone(),
        data: data_rx,
        back: InprocReturn(back_tx),
    };
    Ok((publisher, subscriber))
}

/// Where a released in-process message's buffer goes.
#[derive(Clone)]
pub(crate) struct InprocReturn(Sender<AlignedBuf>);

impl InprocReturn {
    pub(crate) fn release(&self, buf: AlignedBuf) {
        // The publisher may be gone already; then the buffer is simply freed.
        let _ = self.0.send(buf);
    }
}

/// Sending end of an in-process edge.
pub struct InprocPublisher {
    edge: String,
    id: u64,
    depth: usize,
    wait: WaitPolicy,
    data: Sender<AlignedBuf>,
    returns: Receiver<AlignedBuf>,
    /// Released buffers, ready for reuse (at most depth + 1).
    pool: Vec<AlignedBuf>,
    in_flight: usize,
    loans: Arc<AtomicUsize>,
}

impl InprocPublisher {
    fn take_return(&mut self, buf: AlignedBuf) {
        self.in_flight = self.in_flight.saturating_sub(1);
        if self.pool.len() <= self.depth {
            self.pool.push(buf);
        }
    }

    /// Collects released buffers without blocking. Err if the subscriber side is gone
    /// entirely.
    fn drain_returns(&mut self) -> Result<(), TransportError> {
        loop {
            match self.returns.try_recv() {
                Ok(buf) => self.take_return(buf),
                Err(TryRecvError::Empty) => return Ok(()),
                Err(TryRecvError::Disconnected) => return self.gone(),
            }
        }
    }

    fn gone(&self) -> Result<(), TransportError> {
        if self.in_flight == 0 {
            Ok(())
        } else {
            Err(TransportError::Closed {
                edge: self.edge.clone(),
                undelivered: self.in_flight,
            })
        }
    }

    /// Blocks until a buffer comes back or the wait ends.
    fn wait_for_return(
        &mut self,
        waiter: &Waiter,
        waiting_for: &'static str,
    ) -> Result<(), TransportError> {
        if let WakeCheck::Stop(e) = waiter.check(&self.edge, waiting_for) {
            return Err(e);
        }
        match self.returns.recv_timeout(waiter.slice()) {
            Ok(buf) => {
                self.take_return(buf);
                Ok(())
            }
            Err(RecvTimeoutError::Timeout) => Ok(()),
            Err(RecvTimeoutError::Disconnected) => {
                // Every receiver-side handle is gone: nothing can ever come back.
                let undelivered = self.in_flight;
                self.in_flight = 0;
                Err(TransportError::Closed {
                    edge: self.edge.clone(),
                    undelivered,
                })
            }
        }
    }
}

impl Publisher for InprocPublisher {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        Ok(())
    }

    fn loan(&mut self, len: usize) -> Result<LoanedMessage, TransportError> {
        self.drain_returns()?;
        let waiter = Waiter::new(&self.wait);
        while self.in_flight + self.loans.load(Ordering::SeqCst) >= self.depth {
            self.wait_for_return(&waiter, "the consumer to release a message (backpressure)")?;
        }
        let buf = match self.pool.iter().position(|b| b.capacity() >= len) {
            Some(i) => {
                let mut b = self.pool.swap_remove(i);
                b.set_len(len);
                b
            }
            None => {
                // Drop one too-small buffer so the pool stays bounded, then allocate.
                self.pool.pop();
                AlignedBuf::zeroed(len).map_err(|e| TransportError::OutOfMemory {
                    edge: self.edge.clone(),
                    len,
                    detail: e.to_string(),
                })?
            }
        };
        Ok(LoanedMessage::new(
            LoanInner::Inproc(buf),
            self.id,
            &self.loans,
        ))
    }

    fn send(&mut self, mut message: LoanedMessage) -> Result<(), TransportError> {
        if message.owner != self.id {
            return Err(TransportError::ForeignLoan {
                edge: self.edge.clone(),
            });
        }
        let Some(LoanInner::Inproc(buf)) = message.inner.take() else {
            return Err(TransportError::ForeignLoan {
                edge: self.edge.clone(),
            });
        };
        // The loan reserved a credit, so the bounded channel has room: this never blocks.
        self.in_flight += 1;
        self.data.send(buf).map_err(|_| TransportError::Closed {
            edge: self.edge.clone(),
            undelivered: self.in_flight,
        })
    }

    fn in_flight(&self) -> usize {
        self.in_flight
    }

    fn finish(&mut self) -> Result<(), TransportError> {
        self.drain_returns()?;
        let waiter = Waiter::new(&self.wait);
        while self.in_flight > 0 {
            self.wait_for_return(&waiter, "the consumer to release the last messages")?;
        }
        Ok(())
    }
}

/// Receiving end of an in-process edge.
pub struct InprocSubscriber {
    edge: String,
    wait: WaitPolicy,
    data: Receiver<AlignedBuf>,
    back: InprocReturn,
}

impl Subscriber for InprocSubscriber {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        Ok(())
    }

    fn recv(&mut self) -> Result<Option<ReceivedMessage>, TransportError> {
        let waiter = Waiter::new(&self.wait);
        loop {
            if let WakeCheck::Stop(e) = waiter.check(&self.edge, "the next message") {
                return Err(e);
            }
            match self.data.recv_timeout(waiter.slice()) {
                Ok(buf) => {
                    return Ok(Some(ReceivedMessage {
                        inner: Some(RecvInner::Inproc {
                            buf,
                            back: self.back.clone(),
                        }),
                    }));
                }
                Err(RecvTimeoutError::Timeout) => {}
                // Publisher dropped and the queue is drained.
                Err(RecvTimeoutError::Disconnected) => return Ok(None),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn cfg(depth: usize) -> EdgeConfig {
        let mut c = EdgeConfig::new(depth, 4096);
        c.wait.timeout = Some(Duration::from_secs(20));
        c.wait.check_interval = Duration::from_millis(10);
        c
    }

    #[test]
    fn loans_block_at_depth_and_credits_come_back_on_drop() {
        let (mut p, mut s) = channel("e", &cfg(2)).unwrap();
        for i in 0..2u8 {
            let mut m = p.loan(100).unwrap();
            assert_eq!(m.len(), 100);
            assert_eq!(m.as_ptr() as usize % 64, 0);
            m[0] = i;
            p.send(m).unwrap();
        }
        assert_eq!(p.in_flight(), 2);
        // A third loan must wait: prove it with a short watchdog.
        p.wait.timeout = Some(Duration::from_millis(30));
        assert!(matches!(p.loan(100), Err(TransportError::Timeout { .. })));
        let first = s.recv().unwrap().unwrap();
        assert_eq!(first[0], 0);
        drop(first);
        p.wait.timeout = Some(Duration::from_secs(20));
        let m = p.loan(100).unwrap();
        p.send(m).unwrap();
        assert_eq!(p.in_flight(), 2);
        assert_eq!(s.recv().unwrap().unwrap()[0], 1);
    }

    #[test]
    fn subscriber_sees_end_after_publisher_drop_and_cancel_works() {
        let (mut p, mut s) = channel("e", &cfg(1)).unwrap();
        let m = p.loan(10).unwrap();
        p.send(m).unwrap();
        drop(p);
        assert!(s.recv().unwrap().is_some());
        assert!(s.recv().unwrap().is_none());

        let (_p, mut s) = channel("e", &cfg(1)).unwrap();
        s.wait.cancel.cancel();
        assert!(matches!(s.recv(), Err(TransportError::Cancelled { .. })));
    }

    #[test]
    fn foreign_loans_and_dropped_subscribers_are_errors() {
        let (mut p1, _s1) = channel("a", &cfg(1)).unwrap();
        let (mut p2, s2) = channel("b", &cfg(1)).unwrap();
        let m = p1.loan(10).unwrap();
        assert!(matches!(
            p2.send(m),
            Err(TransportError::ForeignLoan { .. })
        ));
        // The dropped foreign loan returned its credit to p1.
        let m = p1.loan(10).unwrap();
        p1.send(m).unwrap();
        drop(s2);
        let m = p2.loan(10).unwrap();
        assert!(matches!(p2.send(m), Err(TransportError::Closed { .. })));
    }
}
