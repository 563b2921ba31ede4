//! The three iceoryx2 services of one edge, opened with identical settings from both ends:
//!
//! - `proood/<run>/<edge>`: publish-subscribe of `[Block64]` (64-byte aligned blocks) with a
//!   `MessageLen` user header, lossless
//!   (`enable_safe_overflow(false)`), 1 publisher, 1 subscriber, 2 nodes, history 0,
//!   subscriber buffer = borrowed samples = depth;
//! - `proood/<run>/<edge>/data`: event, publisher -> subscriber (data sent, publisher
//!   present, publisher closed);
//! - `proood/<run>/<edge>/credit`: event, subscriber -> publisher (message released,
//!   subscriber connected = handshake acknowledgement, subscriber closed).
//!
//! Both events have one notifier, one listener, event ids 1..=3 and iceoryx2's own
//! created/dropped/dead notifications switched off (liveness is checked through the node
//! monitor instead, see the publisher and subscriber).

use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::node::node_name::NodeName;
use iceoryx2::prelude::{ServiceName, SignalHandlingMode, ZeroCopySend, ipc};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::run::{RunPaths, validate_name};
use crate::transport::{TransportError, WaitPolicy};

/// Event id on the data service: a message was sent.
pub(crate) const EV_DATA: usize = 1;
/// Event id on either service: this end is connected and ready.
pub(crate) const EV_READY: usize = 2;
/// Event id on either service: this end is closing.
pub(crate) const EV_CLOSED: usize = 3;
/// Event id on the credit service: a message was released.
pub(crate) const EV_CREDIT: usize = 1;
const EVENT_ID_MAX: usize = 3;

/// The alignment of every payload (message start).
pub(crate) const PAYLOAD_ALIGN: usize = 64;

/// The payload element: 64 bytes, 64-byte aligned. A message of `n` bytes travels as
/// `ceil(n / 64)` blocks, its exact length in the [`MessageLen`] user header.
///
/// Why not `[u8]` with `payload_alignment(64)`: iceoryx2 0.10 sizes a slice chunk as
/// `align(element size, alignment) * len`, so every *byte* would reserve 64 bytes of shared
/// memory (measured: 32.6 MB for five 100 KB chunks).
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[repr(align(64))]
#[type_name("proood::Block64")]
pub(crate) struct Block64(pub [u8; 64]);

/// iceoryx2 user header of every sample: the message length in bytes.
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("proood::MessageLen")]
pub(crate) struct MessageLen {
    pub len: u64,
}

/// Number of blocks holding `len` bytes.
pub(crate) fn blocks_for(len: usize) -> usize {
    len.div_ceil(PAYLOAD_ALIGN)
}

/// The first `len` bytes of `blocks` (clamped to what is there).
pub(crate) fn block_bytes(blocks: &[Block64], len: u64) -> &[u8] {
    let all = blocks.len() * PAYLOAD_ALIGN;
    let n = (len.min(all as u64)) as usize;
    // SAFETY: Block64 is 64 plain bytes with no padding; the slice covers `all` initialised
    // bytes and `n <= all`.
    unsafe { core::slice::from_raw_parts(blocks.as_ptr().cast::<u8>(), n) }
}

/// Mutable counterpart of [`block_bytes`].
pub(crate) fn block_bytes_mut(blocks: &mut [Block64], len: u64) -> &mut [u8] {
    let all = blocks.len() * PAYLOAD_ALIGN;
    let n = (len.min(all as u64)) as usize;
    // SAFETY: as in block_bytes, with exclusive access.
    unsafe { core::slice::from_raw_parts_mut(blocks.as_mut_ptr().cast::<u8>(), n) }
}

pub(crate) type PubSub = publish_subscribe::PortFactory<ipc::Service, [Block64], MessageLen>;
pub(crate) type Event = event::PortFactory<ipc::Service>;

/// The node and services of one edge end.
pub(crate) struct EdgeServices {
    pub pubsub: PubSub,
    pub data: Event,
    pub credit: Event,
    // Declared last: dropped after the services.
    pub node: Node<ipc::Service>,
}

/// Creates this end's node (named `proood/<run>/<edge>/<role>`) and opens or creates the
/// edge's services, retrying while another process is creating them at the same moment.
pub(crate) fn open_edge(
    run: &RunPaths,
    edge: &str,
    role: &str,
    depth: usize,
    wait: &WaitPolicy,
) -> Result<EdgeServices, TransportError> {
    validate_name("edge name", edge)?;
    let config = run.config()?;
    let err = |op: &'static str, detail: String| TransportError::Iceoryx {
        edge: edge.to_owned(),
        op,
        detail,
    };
    let node_name = NodeName::new(&format!("proood/{}/{edge}/{role}", run.run_id))
        .map_err(|e| err("node name", format!("{e:?}")))?;
    let node = iceoryx2::prelude::NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        // Keep the default signal behaviour: SIGTERM/SIGINT terminate the stage process.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("node creation", format!("{e:?}")))?;
    run.restrict_global_segment();

    let base = format!("proood/{}/{edge}", run.run_id);
    let name = |suffix: &str| {
        ServiceName::new(&format!("{base}{suffix}"))
            .map_err(|e| err("service name", format!("{e:?}")))
    };
    let pubsub_name = name("")?;
    let data_name = name("/data")?;
    let credit_name = name("/credit")?;

    // Creation races (both ends starting together) resolve within iceoryx2's creation
    // timeout; retry a bounded time, but fail at once on a settings mismatch.
    let deadline = Instant::now()
        + wait
            .timeout
            .unwrap_or(Duration::from_secs(60))
            .min(Duration::from_secs(30));
    let pubsub = retry(edge, "publish-subscribe service", deadline, wait, || {
        node.service_builder(&pubsub_name)
            .publish_subscribe::<[Block64]>()
            .user_header::<MessageLen>()
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(depth)
            .subscriber_max_borrowed_samples(depth)
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .open_or_create()
    })?;
    let event = |service_name: &ServiceName, what: &'static str| {
        retry(edge, what, deadline, wait, || {
            node.service_builder(service_name)
                .event()
                .max_notifiers(1)
                .max_listeners(1)
                .max_nodes(2)
                .event_id_max_value(EVENT_ID_MAX)
                .disable_notifier_created_event()
                .disable_notifier_dropped_event()
                .disable_notifier_dead_event()
                .open_or_create()
        })
    };
    let data = event(&data_name, "data event service")?;
    let credit = event(&credit_name, "credit event service")?;
    Ok(EdgeServices {
        pubsub,
        data,
        credit,
        node,
    })
}

fn retry<T, E: std::fmt::Debug>(
    edge: &str,
    what: &'static str,
    deadline: Instant,
    wait: &WaitPolicy,
    mut f: impl FnMut() -> Result<T, E>,
) -> Result<T, TransportError> {
    loop {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let detail = format!("{e:?}");
                let permanent = [
                    "Incompatible",
                    "DoesNotSupport",
                    "InsufficientPermissions",
                    "VersionMismatch",
                ]
                .iter()
                .any(|p| detail.contains(p));
                if permanent {
                    return Err(TransportError::InvalidConfig {
                        edge: edge.to_owned(),
                        problem: format!(
                            "the {what} exists with other settings ({detail}); both ends of an edge must use the same depth, and the run id must not be reused by a different pipeline"
                        ),
                    });
                }
                if wait.cancel.is_cancelled() {
                    return Err(TransportError::Cancelled {
                        edge: edge.to_owned(),
                    });
                }
                if Instant::now() >= deadline {
                    return Err(TransportError::Iceoryx {
                        edge: edge.to_owned(),
                        op: what,
                        detail,
                    });
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}
