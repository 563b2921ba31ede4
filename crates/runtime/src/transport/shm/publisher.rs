//! [`ShmPublisher`]: the sending end of a shared-memory edge.
//!
//! - **Ready handshake** ([`Publisher::connect`], run by the first loan at the latest): the
//!   credit listener exists before the publisher port, so nothing addressed to this end is
//!   missed. On creation the publisher sends a ready event on the data service (waking a
//!   subscriber that waits for it). `connect` then waits until the subscriber acknowledges
//!   with a ready event on the credit service, which the subscriber sends only after it has
//!   connected to this publisher and mapped its data segment, then connects its own side.
//!   No message is sent before that, so none can be lost, whichever process started first.
//! - **Credits**: `sent - credits` messages are in flight; each credit event (its exact count
//!   is kept by iceoryx2's counting event bit set) is one released message. `loan` waits on
//!   the credit listener while `in flight + loaned == depth`, so iceoryx2's subscriber buffer
//!   (= depth) can never be full: nothing is overwritten or discarded, and the iceoryx2
//!   backpressure handler (installed as a safety net, counting its calls) never runs.
//! - **Liveness**: when a wait slice passes without events, the service's nodes are checked
//!   with iceoryx2's node monitor; a dead subscriber's resources are removed and the call
//!   returns [`TransportError::PeerDied`]; a subscriber that left cleanly gives
//!   [`TransportError::Closed`].

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{
    AllocationStrategy, BackpressureStrategy, CallbackProgression, EventId, PortFactory, ipc,
};

use super::ShmLoan;
use super::run::RunPaths;
use super::services::{
    Block64, EV_CLOSED, EV_CREDIT, EV_DATA, EV_READY, EdgeServices, MessageLen, PAYLOAD_ALIGN,
    blocks_for, open_edge,
};
use crate::transport::message::{LoanInner, next_publisher_id};
use crate::transport::policy::{Waiter, WakeCheck};
use crate::transport::{EdgeConfig, LoanedMessage, Publisher, TransportError, WaitPolicy};

/// Sending end of a shared-memory edge. Not `Send`: create it on the thread that uses it.
pub struct ShmPublisher {
    edge: String,
    id: u64,
    depth: usize,
    wait: WaitPolicy,
    growable: bool,
    max_len: usize,
    // Ports before services before node (drop order).
    publisher: Option<IoxPublisher<ipc::Service, [Block64], MessageLen>>,
    data_notifier: Option<Notifier<ipc::Service>>,
    credit_listener: Listener<ipc::Service>,
    services: EdgeServices,
    sent: u64,
    credits: u64,
    connected: bool,
    subscriber_ready: bool,
    subscriber_closed: bool,
    failed: Option<TransportError>,
    loans: Arc<AtomicUsize>,
    backpressure_calls: Arc<AtomicU64>,
}

impl ShmPublisher {
    /// Creates the publishing end of `edge` in run `run`, with a fixed pool of
    /// `depth` chunks of `max_message_len` bytes (a larger loan is an error naming the
    /// limit). Returns at once; the handshake happens in [`Publisher::connect`] (or the first
    /// loan).
    pub fn create(
        run: &RunPaths,
        edge: &str,
        config: &EdgeConfig,
    ) -> Result<ShmPublisher, TransportError> {
        Self::create_with(run, edge, config, false)
    }

    /// Like [`create`](Self::create); `growable = true` lets iceoryx2 grow the pool
    /// (`AllocationStrategy::PowerOfTwo`, new segments of twice the size) when a message is
    /// larger than `max_message_len`.
    ///
    /// Caveat, measured with iceoryx2 0.10: the subscriber maps a grown (dynamic) segment
    /// only when it receives its first sample from it; messages still queued when the
    /// publisher leaves before that are lost ("Lost chunk" warning). The fixed pool has no
    /// such window, which is why it is the default. Always [`finish`](Publisher::finish)
    /// before dropping a growable publisher.
    pub fn create_with(
        run: &RunPaths,
        edge: &str,
        config: &EdgeConfig,
        growable: bool,
    ) -> Result<ShmPublisher, TransportError> {
        config.validate(edge)?;
        let services = open_edge(run, edge, "pub", config.depth, &config.wait)?;
        let err = |op: &'static str, detail: String| TransportError::Iceoryx {
            edge: edge.to_owned(),
            op,
            detail,
        };
        // The listener exists before anything can look for this publisher, so no credit or
        // ready event addressed to it is ever missed.
        let credit_listener = services
            .credit
            .listener_builder()
            .create()
            .map_err(|e| err("credit listener creation", format!("{e:?}")))?;
        let data_notifier = services
            .data
            .notifier_builder()
            .default_event_id(EventId::new(EV_DATA))
            .create()
            .map_err(|e| err("data notifier creation", format!("{e:?}")))?;

        let backpressure_calls = Arc::new(AtomicU64::new(0));
        let calls = Arc::clone(&backpressure_calls);
        let cancel = config.wait.cancel.clone();
        let give_up = config.wait.timeout.unwrap_or(Duration::from_secs(60));
        let depth = config.depth;
        let publisher = services
            .pubsub
            .publisher_builder()
            .initial_max_slice_len(blocks_for(config.max_message_len.max(1)))
            .allocation_strategy(if growable {
                AllocationStrategy::PowerOfTwo
            } else {
                AllocationStrategy::Static
            })
            .max_loaned_samples(depth)
            // Credits bound the chunks in use to `depth`: a released chunk is back in the
            // publisher's completion queue before its credit is notified, and every loan
            // collects returned chunks first.
            .override_sample_preallocation(move |_| depth)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            // Unreachable while the credit invariant holds; if it ever runs, wait politely
            // and never drop data silently.
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                calls.fetch_add(1, Ordering::Relaxed);
                if cancel.is_cancelled() || info.elapsed_time > give_up {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    std::thread::sleep(Duration::from_micros(500));
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| err("publisher creation", format!("{e:?}")))?;
        // Wake a subscriber that is already waiting for a publisher.
        data_notifier
            .notify_with_custom_event_id(EventId::new(EV_READY))
            .map_err(|e| err("ready notify", format!("{e:?}")))?;
        Ok(ShmPublisher {
            edge: edge.to_owned(),
            id: next_publisher_id(),
            depth,
            wait: config.wait.clone(),
            growable,
            max_len: config.max_message_len.max(1),
            publisher: Some(publisher),
            data_notifier: Some(data_notifier),
            credit_listener,
            services,
            sent: 0,
            credits: 0,
            connected: false,
            subscriber_ready: false,
            subscriber_closed: false,
            failed: None,
            loans: Arc::new(AtomicUsize::new(0)),
            backpressure_calls,
        })
    }

    /// How often iceoryx2's backpressure handler ran (0 while the credit scheme works).
    pub fn backpressure_handler_calls(&self) -> u64 {
        self.backpressure_calls.load(Ordering::Relaxed)
    }

    fn iox_err(&self, op: &'static str, detail: impl std::fmt::Debug) -> TransportError {
        TransportError::Iceoryx {
            edge: self.edge.clone(),
            op,
            detail: format!("{detail:?}"),
        }
    }

    /// Waits up to `slice` for events from the subscriber; returns how many arrived.
    fn wait_events(&mut self, slice: Option<Duration>) -> Result<u64, TransportError> {
        let (mut credits, mut closed, mut ready) = (0u64, false, false);
        let cb = |a: iceoryx2::prelude::EventActivation| match a.id.as_value() {
            EV_CREDIT => credits += a.count,
            EV_CLOSED => closed = true,
            EV_READY => ready = true,
            _ => {}
        };
        let n = match slice {
            Some(t) => self.credit_listener.timed_wait(cb, t),
            None => self.credit_listener.try_wait(cb),
        }
        .map_err(|e| self.iox_err("credit listener wait", e))?;
        // Never more credits than messages sent (guards against a confused peer).
        self.credits = (self.credits + credits).min(self.sent);
        self.subscriber_closed |= closed;
        self.subscriber_ready |= ready;
        Ok(n)
    }

    fn in_flight_now(&self) -> usize {
        (self.sent - self.credits) as usize
    }

    /// Node-monitor check of the subscriber; Err if it died or left.
    fn check_peer(&mut self) -> Result<(), TransportError> {
        let own = *self.services.node.id();
        let mut dead = Vec::new();
        let _ = self.services.pubsub.nodes(|state| {
            if let NodeState::Dead(view) = state
                && *view.id() != own
            {
                dead.push(view);
            }
            CallbackProgression::Continue
        });
        if !dead.is_empty() {
            let mut detail = format!(
                "its node {} was found dead by the iceoryx2 node monitor",
                dead[0].id().value()
            );
            for view in dead {
                if let Err(e) = view.blocking_remove_stale_resources(Duration::from_secs(2)) {
                    detail.push_str(&format!("; removing its stale resources failed: {e:?}"));
                }
            }
            detail.push_str(&format!(
                "; {} message(s) were in flight",
                self.in_flight_now()
            ));
            let e = TransportError::PeerDied {
                edge: self.edge.clone(),
                peer: "subscriber",
                detail,
            };
            self.failed = Some(e.clone());
            return Err(e);
        }
        if self.connected
            && (self.subscriber_closed
                || self
                    .services
                    .pubsub
                    .dynamic_config()
                    .number_of_subscribers()
                    == 0)
        {
            // Late credits may still be pending from a subscriber that left cleanly.
            self.wait_events(None)?;
            if self.in_flight_now() > 0 || self.loans.load(Ordering::SeqCst) > 0 {
                let e = TransportError::Closed {
                    edge: self.edge.clone(),
                    undelivered: self.in_flight_now(),
                };
                self.failed = Some(e.clone());
                return Err(e);
            }
        }
        Ok(())
    }

    fn publisher(
        &self,
    ) -> Result<&IoxPublisher<ipc::Service, [Block64], MessageLen>, TransportError> {
        self.publisher
            .as_ref()
            .ok_or_else(|| self.iox_err("publisher", "already dropped"))
    }

    /// Blocks until all in-flight messages are released or the wait ends.
    fn wait_until(
        &mut self,
        waiting_for: &'static str,
        done: impl Fn(&Self) -> bool,
    ) -> Result<(), TransportError> {
        self.wait_events(None)?;
        let waiter = Waiter::new(&self.wait);
        while !done(self) {
            if let WakeCheck::Stop(e) = waiter.check(&self.edge, waiting_for) {
                return Err(e);
            }
            // A slice without events, or the subscriber announcing it leaves: look at it.
            if self.wait_events(Some(waiter.slice()))? == 0 || self.subscriber_closed {
                self.check_peer()?;
            }
        }
        Ok(())
    }
}

impl Publisher for ShmPublisher {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        if self.connected {
            return Ok(());
        }
        let waiter = Waiter::new(&self.wait);
        self.wait_events(None)?;
        loop {
            // The subscriber acknowledges once it is connected to this publisher (and has
            // mapped its data segment): only then is a sent message sure to arrive.
            if self.subscriber_ready
                && self
                    .services
                    .pubsub
                    .dynamic_config()
                    .number_of_subscribers()
                    >= 1
                && self.publisher()?.update_connections().is_ok()
            {
                break;
            }
            if let WakeCheck::Stop(e) =
                waiter.check(&self.edge, "the subscriber to connect (ready handshake)")
            {
                return Err(e);
            }
            if self.wait_events(Some(waiter.slice()))? == 0 {
                self.check_peer()?;
            }
        }
        self.connected = true;
        Ok(())
    }

    fn loan(&mut self, len: usize) -> Result<LoanedMessage, TransportError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        self.connect()?;
        if !self.growable && len > self.max_len {
            return Err(TransportError::OutOfMemory {
                edge: self.edge.clone(),
                len,
                detail: format!(
                    "the edge is sized for messages of at most {} bytes (EdgeConfig::max_message_len)",
                    self.max_len
                ),
            });
        }
        let depth = self.depth;
        self.wait_until("the consumer to release a message (backpressure)", |s| {
            s.in_flight_now() + s.loans.load(Ordering::SeqCst) < depth
        })?;
        let mut sample = self
            .publisher()?
            .loan_slice_uninit(blocks_for(len))
            .map_err(|e| TransportError::OutOfMemory {
                edge: self.edge.clone(),
                len,
                detail: format!("{e:?}"),
            })?;
        sample.user_header_mut().len = len as u64;
        // SAFETY: the chunk lies in a shared memory mapping, whose bytes are always
        // initialised (zero-filled by the kernel, later overwritten by earlier messages), so
        // viewing them as plain bytes is sound; `Block64` has no invalid bit patterns.
        let sample = unsafe { sample.assume_init() };
        let addr = sample.payload().as_ptr() as usize;
        if !addr.is_multiple_of(PAYLOAD_ALIGN) {
            return Err(TransportError::Misaligned {
                edge: self.edge.clone(),
                addr,
            });
        }
        Ok(LoanedMessage::new(
            LoanInner::Shm(ShmLoan {
                sample,
                len: len as u64,
            }),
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
        let Some(LoanInner::Shm(loan)) = message.inner.take() else {
            return Err(TransportError::ForeignLoan {
                edge: self.edge.clone(),
            });
        };
        let delivered = loan.sample.send().map_err(|e| self.iox_err("send", e))?;
        if delivered == 0 {
            self.check_peer()?;
            return Err(TransportError::Closed {
                edge: self.edge.clone(),
                undelivered: self.in_flight_now() + 1,
            });
        }
        self.sent += 1;
        if let Some(n) = &self.data_notifier {
            n.notify().map_err(|e| self.iox_err("data notify", e))?;
        }
        Ok(())
    }

    fn in_flight(&self) -> usize {
        self.in_flight_now()
    }

    fn finish(&mut self) -> Result<(), TransportError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        if !self.connected {
            return Ok(());
        }
        self.wait_until("the consumer to release the last messages", |s| {
            s.in_flight_now() == 0
        })
    }
}

impl Drop for ShmPublisher {
    fn drop(&mut self) {
        // Leave the service first, then tell the subscriber (it checks the publisher count).
        self.publisher = None;
        if let Some(n) = self.data_notifier.take() {
            let _ = n.notify_with_custom_event_id(EventId::new(EV_CLOSED));
        }
    }
}
