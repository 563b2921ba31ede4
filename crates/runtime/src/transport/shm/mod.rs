//! Shared-memory transport over iceoryx2 0.10 (`ipc` services, no broker): one publisher
//! process and one subscriber process per edge; a message is written once into a loaned
//! shared-memory chunk and read in place by the consumer.
//!
//! Resources of an edge `e` in run `r` (settings in the private `services` module):
//! publish-subscribe `proood/r/e` plus events `proood/r/e/data` and `proood/r/e/credit`,
//! and one iceoryx2 node per end (`proood/r/e/pub`, `proood/r/e/sub`). All files of a run
//! carry its prefix and root directory ([`RunPaths`]); [`cleanup_run`] removes them.
//!
//! Sizing (why the shared memory is what it is):
//! - subscriber buffer = subscriber borrowed samples = `depth`, history 0, one publisher,
//!   one subscriber, two nodes, loans up to `depth`;
//! - the publisher's pool holds exactly `depth` chunks (iceoryx2's own worst case would be
//!   `buffer + borrowed + loans` = `3 depth`, which is what it preallocates by default; the
//!   credit scheme keeps at most `depth` chunks in use, so the rest would never be touched),
//!   each of `max_message_len` bytes (rounded up to 64) plus 64 bytes of iceoryx2 chunk and
//!   user header:
//!   measured 16.78 MB of `/dev/shm` for `depth` 2 and 8 MiB frames;
//! - allocation strategy `Static` with the slice length = `max_message_len`: exactly the
//!   declared size is mapped, and a larger message is an error naming the limit.
//!   `PowerOfTwo` growth is available ([`ShmPublisher::create_with`]) but not the default:
//!   iceoryx2 0.10 maps a grown segment in the subscriber only on its first sample, so
//!   messages queued when the publisher leaves before that are lost (measured; see the
//!   test `messages_sent_before_a_clean_publisher_drop_are_still_delivered`). Throughput of
//!   the two was the same within the noise of this machine.
//!
//! The payload is a slice of 64-byte, 64-aligned blocks with the exact byte length in the
//! user header (`[u8]` with `payload_alignment(64)` would make iceoryx2 reserve 64 bytes per
//! byte); the message format needs the 64-byte alignment, and every loan checks it.

mod cleanup;
mod publisher;
mod run;
mod services;
mod subscriber;

pub use cleanup::{CleanupReport, cleanup_run};
pub use publisher::ShmPublisher;
pub use run::{DEV_SHM, ICEORYX2_TMP, RunPaths};
pub use subscriber::ShmSubscriber;

pub(crate) use subscriber::ShmReceived;

/// Shared memory an edge's services and nodes take besides their chunks (management
/// segments, event bit sets, the node records): an upper bound, so the check before a run
/// errs on the side of refusing.
pub const EDGE_OVERHEAD_BYTES: u64 = 256 * 1024;

/// The bytes of `/dev/shm` an edge of `depth` messages of at most `max_message_len` bytes
/// preallocates (see "Sizing" above): `depth` chunks of the length rounded up to 64 plus
/// 64 bytes of chunk and user header each, plus [`EDGE_OVERHEAD_BYTES`].
pub fn edge_shm_bytes(depth: usize, max_message_len: usize) -> u64 {
    let chunk = (max_message_len.max(1) as u64).div_ceil(64) * 64 + 64;
    depth as u64 * chunk + EDGE_OVERHEAD_BYTES
}

use iceoryx2::prelude::ipc;
use iceoryx2::sample_mut::SampleMut;

use services::{Block64, MessageLen, block_bytes, block_bytes_mut};

/// A loaned shared-memory chunk holding `len` message bytes.
pub(crate) struct ShmLoan {
    pub(crate) sample: SampleMut<ipc::Service, [Block64], MessageLen>,
    pub(crate) len: u64,
}

impl ShmLoan {
    pub(crate) fn bytes(&self) -> &[u8] {
        block_bytes(self.sample.payload(), self.len)
    }

    pub(crate) fn bytes_mut(&mut self) -> &mut [u8] {
        block_bytes_mut(self.sample.payload_mut(), self.len)
    }
}
