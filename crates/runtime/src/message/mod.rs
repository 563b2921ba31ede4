//! The frame message: one message per frame per pipeline edge, the same bytes on both
//! transports (shared memory and in-process).
//!
//! Wire layout (native little-endian; every offset counted from the first byte of the
//! message, which must be 64-byte aligned):
//!
//! ```text
//! 0     MessageHeader (#[repr(C)], HEADER_LEN = 1920 bytes, a multiple of 64)
//!         magic "PROOODFM", format version, header length, total length,
//!         sequence index, frame index, flags, tensor count, failure reason (<= 200 B UTF-8),
//!         16 TensorDescriptor slots: name (<= 31 B UTF-8, NUL padded), dtype, ndim,
//!         shape (<= 6 dims), byte offset, byte length
//! 1920  tensor 0 bytes, then zero padding up to the next multiple of 64
//! ...   tensor 1 bytes (offset a multiple of 64), ...
//! ```
//!
//! Because the message start and every tensor offset are multiples of 64, every tensor's
//! bytes are 64-byte aligned in memory: a consumer can wrap them in place (tch
//! `Tensor::from_blob`) or view them as `&[f32]` etc. without copying.
//!
//! - `layout`: [`MessageLayout`] computes offsets and the total size from tensor specs, and
//!   [`MessageWriter`] lets a producer write each tensor in place into a loaned buffer.
//! - `view`: [`MessageView`] validates untrusted bytes completely (never panics) and hands
//!   out [`TensorView`]s that borrow the message bytes.

mod dtype;
mod error;
mod header;
mod layout;
mod view;

#[cfg(test)]
mod tests;

pub use dtype::{DType, Element};
pub use error::{LayoutError, MissingTensor, ParseError};
pub use header::{Flags, MessageHeader, TensorDescriptor};
pub use layout::{FrameMeta, MessageLayout, MessageWriter, TensorSpec};
pub use view::{MessageView, TensorView};

/// The eight magic bytes every message starts with.
pub const MAGIC: [u8; 8] = *b"PROOODFM";
/// The message format version this crate writes and accepts.
pub const FORMAT_VERSION: u32 = 1;
/// Alignment of the message start and of every tensor's bytes.
pub const ALIGN: usize = 64;
/// Most tensors one message can carry.
pub const MAX_TENSORS: usize = 16;
/// Most dimensions one tensor can have.
pub const MAX_DIMS: usize = 6;
/// Longest tensor name, in UTF-8 bytes (the descriptor field is 32 bytes, NUL padded).
pub const MAX_NAME_LEN: usize = 31;
/// Longest failure reason, in UTF-8 bytes.
pub const MAX_REASON_LEN: usize = 200;
/// Size of [`MessageHeader`]: the offset of the first tensor.
pub const HEADER_LEN: usize = core::mem::size_of::<MessageHeader>();

const _: () = assert!(HEADER_LEN == 1920);
const _: () = assert!(HEADER_LEN.is_multiple_of(ALIGN));

/// Views a tensor slot's bytes as `[T]`; `None` if the length or alignment does not fit
/// (every slot of a message is 64-byte aligned).
pub fn cast_mut<T: Element>(bytes: &mut [u8]) -> Option<&mut [T]> {
    dtype::cast_slice_mut(bytes)
}

/// Rounds `n` up to the next multiple of [`ALIGN`]; `None` on overflow.
pub(crate) fn align_up(n: u64) -> Option<u64> {
    let a = ALIGN as u64;
    n.checked_add(a - 1).map(|v| v / a * a)
}
