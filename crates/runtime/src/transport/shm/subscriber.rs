//! [`ShmSubscriber`]: the receiving end of a shared-memory edge.
//!
//! - On creation it creates its data listener and credit notifier, then its subscriber port
//!   (which iceoryx2 registers last, so a publisher that sees it can connect to it).
//! - [`Subscriber::connect`] (run by the first recv at the latest) waits until the publisher
//!   is registered (the publisher's ready event wakes the wait), connects to it, which maps
//!   its data segment, and acknowledges with a ready event on the credit service: the
//!   publisher sends nothing before that acknowledgement.
//! - [`Subscriber::recv`] takes the next sample if there is one, else sleeps on the data
//!   listener. Dropping the [`ReceivedMessage`] releases the sample and then notifies one
//!   credit.
//! - Liveness as on the publisher side: a dead publisher gives
//!   [`TransportError::PeerDied`] (after the messages it had already sent); a publisher that
//!   left cleanly gives `Ok(None)` once its queue is drained.

use std::rc::Rc;
use std::time::Duration;

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{CallbackProgression, EventId, PortFactory, ipc};
use iceoryx2::sample::Sample;

use super::run::RunPaths;
use super::services::{
    Block64, EV_CLOSED, EV_CREDIT, EV_READY, EdgeServices, MessageLen, block_bytes, open_edge,
};
use crate::transport::message::RecvInner;
use crate::transport::policy::{Waiter, WakeCheck};
use crate::transport::{EdgeConfig, ReceivedMessage, Subscriber, TransportError, WaitPolicy};

/// Receiving end of a shared-memory edge. Not `Send`: create it on the thread that uses it.
pub struct ShmSubscriber {
    edge: String,
    wait: WaitPolicy,
    subscriber: Option<IoxSubscriber<ipc::Service, [Block64], MessageLen>>,
    credit_notifier: Rc<Notifier<ipc::Service>>,
    data_listener: Listener<ipc::Service>,
    services: EdgeServices,
    connected: bool,
    publisher_closed: bool,
    finished: bool,
    failed: Option<TransportError>,
}

/// A received shared-memory sample and the notifier that returns its credit.
pub(crate) struct ShmReceived {
    sample: Sample<ipc::Service, [Block64], MessageLen>,
    credit: Rc<Notifier<ipc::Service>>,
}

impl ShmReceived {
    /// The message bytes: the length from the user header, clamped to the chunk (a wrong
    /// length is then caught by the message parser).
    pub(crate) fn bytes(&self) -> &[u8] {
        block_bytes(self.sample.payload(), self.sample.user_header().len)
    }

    /// Releases the sample to the publisher, then returns the credit.
    pub(crate) fn release(self) {
        let ShmReceived { sample, credit } = self;
        drop(sample);
        // The publisher may be gone; then there is nobody to notify.
        let _ = credit.notify_with_custom_event_id(EventId::new(EV_CREDIT));
    }
}

impl ShmSubscriber {
    /// Creates the receiving end of `edge` in run `run` and announces it to the publisher.
    pub fn create(
        run: &RunPaths,
        edge: &str,
        config: &EdgeConfig,
    ) -> Result<ShmSubscriber, TransportError> {
        config.validate(edge)?;
        let services = open_edge(run, edge, "sub", config.depth, &config.wait)?;
        let err = |op: &'static str, detail: String| TransportError::Iceoryx {
            edge: edge.to_owned(),
            op,
            detail,
        };
        let data_listener = services
            .data
            .listener_builder()
            .create()
            .map_err(|e| err("data listener creation", format!("{e:?}")))?;
        let credit_notifier = services
            .credit
            .notifier_builder()
            .default_event_id(EventId::new(EV_CREDIT))
            .create()
            .map_err(|e| err("credit notifier creation", format!("{e:?}")))?;
        let subscriber = services
            .pubsub
            .subscriber_builder()
            .buffer_size(config.depth)
            .create()
            .map_err(|e| err("subscriber creation", format!("{e:?}")))?;
        Ok(ShmSubscriber {
            edge: edge.to_owned(),
            wait: config.wait.clone(),
            subscriber: Some(subscriber),
            credit_notifier: Rc::new(credit_notifier),
            data_listener,
            services,
            connected: false,
            publisher_closed: false,
            finished: false,
            failed: None,
        })
    }

    fn iox_err(&self, op: &'static str, detail: impl std::fmt::Debug) -> TransportError {
        TransportError::Iceoryx {
            edge: self.edge.clone(),
            op,
            detail: format!("{detail:?}"),
        }
    }

    fn subscriber(
        &self,
    ) -> Result<&IoxSubscriber<ipc::Service, [Block64], MessageLen>, TransportError> {
        self.subscriber
            .as_ref()
            .ok_or_else(|| self.iox_err("subscriber", "already dropped"))
    }

    /// Waits up to `slice` for events from the publisher; returns how many arrived.
    fn wait_events(&mut self, slice: Duration) -> Result<u64, TransportError> {
        let mut closed = false;
        let n = self
            .data_listener
            .timed_wait(|a| closed |= a.id.as_value() == EV_CLOSED, slice)
            .map_err(|e| self.iox_err("data listener wait", e))?;
        self.publisher_closed |= closed;
        Ok(n)
    }

    /// Node-monitor check of the publisher; a death found is remembered (later calls
    /// return the same error instead of a clean end).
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
        if dead.is_empty() {
            return Ok(());
        }
        let mut detail = format!(
            "its node {} was found dead by the iceoryx2 node monitor",
            dead[0].id().value()
        );
        for view in dead {
            if let Err(e) = view.blocking_remove_stale_resources(Duration::from_secs(2)) {
                detail.push_str(&format!("; removing its stale resources failed: {e:?}"));
            }
        }
        let e = TransportError::PeerDied {
            edge: self.edge.clone(),
            peer: "publisher",
            detail,
        };
        self.failed = Some(e.clone());
        Err(e)
    }

    fn publisher_present(&self) -> bool {
        self.services.pubsub.dynamic_config().number_of_publishers() >= 1
    }
}

impl Subscriber for ShmSubscriber {
    fn edge(&self) -> &str {
        &self.edge
    }

    fn connect(&mut self) -> Result<(), TransportError> {
        if self.connected {
            return Ok(());
        }
        let waiter = Waiter::new(&self.wait);
        loop {
            if self.publisher_present() && self.subscriber()?.update_connections().is_ok() {
                // Connected to the publisher's data segment: acknowledge, so it may send.
                self.credit_notifier
                    .notify_with_custom_event_id(EventId::new(EV_READY))
                    .map_err(|e| self.iox_err("ready notify", e))?;
                break;
            }
            if self.publisher_closed {
                // It came and went without sending anything: recv reports the end.
                break;
            }
            if let WakeCheck::Stop(e) =
                waiter.check(&self.edge, "a publisher to connect (ready handshake)")
            {
                return Err(e);
            }
            self.wait_events(waiter.slice())?;
        }
        self.connected = true;
        Ok(())
    }

    fn recv(&mut self) -> Result<Option<ReceivedMessage>, TransportError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        if self.finished {
            return Ok(None);
        }
        self.connect()?;
        let waiter = Waiter::new(&self.wait);
        loop {
            if let Some(sample) = self
                .subscriber()?
                .receive()
                .map_err(|e| self.iox_err("receive", e))?
            {
                let credit = Rc::clone(&self.credit_notifier);
                return Ok(Some(ReceivedMessage {
                    inner: Some(RecvInner::Shm(ShmReceived { sample, credit })),
                }));
            }
            if self.publisher_closed || !self.publisher_present() {
                // The publisher left cleanly; take what it sent before it went.
                if let Some(sample) = self
                    .subscriber()?
                    .receive()
                    .map_err(|e| self.iox_err("receive", e))?
                {
                    let credit = Rc::clone(&self.credit_notifier);
                    return Ok(Some(ReceivedMessage {
                        inner: Some(RecvInner::Shm(ShmReceived { sample, credit })),
                    }));
                }
                if !self.publisher_present() {
                    self.finished = true;
                    return Ok(None);
                }
            }
            if let WakeCheck::Stop(e) = waiter.check(&self.edge, "the next message") {
                return Err(e);
            }
            if self.wait_events(waiter.slice())? == 0 {
                self.check_peer()?;
            }
        }
    }
}

impl Drop for ShmSubscriber {
    fn drop(&mut self) {
        self.subscriber = None;
        let _ = self
            .credit_notifier
            .notify_with_custom_event_id(EventId::new(EV_CLOSED));
    }
}
