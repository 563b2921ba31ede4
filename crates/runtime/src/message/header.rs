//! The fixed `#[repr(C)]` message header and its tensor descriptor table: the wire format's
//! first [`HEADER_LEN`](super::HEADER_LEN) bytes, and the flag bits.
//!
//! All fields are plain integers or byte arrays (no padding, every bit pattern valid), so a
//! header can be copied out of untrusted bytes with an unaligned read and then validated
//! field by field (see [`super::view`]).

#[cfg(target_endian = "big")]
compile_error!(
    "the proood message format is defined as little-endian; big-endian hosts are not supported"
);

/// One tensor slot of the header. Unused slots (index >= `n_tensors`) are all zero.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorDescriptor {
    /// UTF-8 name, 1..=31 bytes, the rest NUL.
    pub name: [u8; 32],
    /// [`DType`](super::DType) code.
    pub dtype: u8,
    /// Number of dimensions, 0..=6 (0: a scalar of one element).
    pub ndim: u8,
    /// Zero.
    pub reserved: [u8; 6],
    /// Dimensions; entries at index >= `ndim` are zero.
    pub shape: [u64; 6],
    /// Byte offset of the tensor from the message start, a multiple of 64, >= `HEADER_LEN`.
    pub offset: u64,
    /// Byte length: product of `shape` times the dtype size.
    pub len: u64,
}

/// The message header.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MessageHeader {
    /// [`MAGIC`](super::MAGIC).
    pub magic: [u8; 8],
    /// [`FORMAT_VERSION`](super::FORMAT_VERSION).
    pub version: u32,
    /// [`HEADER_LEN`](super::HEADER_LEN).
    pub header_len: u32,
    /// Length of the whole message in bytes (header, tensors and padding).
    pub total_len: u64,
    /// Index of the sequence the frame belongs to.
    pub sequence: u64,
    /// Index of the frame within its sequence.
    pub frame: u64,
    /// [`Flags`] bits.
    pub flags: u32,
    /// Number of used tensor slots, 0..=16.
    pub n_tensors: u32,
    /// Bytes of `reason` in use (only with [`Flags::FRAME_FAILED`]).
    pub reason_len: u32,
    /// Zero.
    pub reserved: u32,
    /// UTF-8 failure reason, zero after `reason_len`.
    pub reason: [u8; 200],
    /// Tensor descriptor table.
    pub tensors: [TensorDescriptor; 16],
}

const _: () = assert!(core::mem::size_of::<TensorDescriptor>() == 104);
const _: () = assert!(core::mem::offset_of!(MessageHeader, reason) == 56);
const _: () = assert!(core::mem::offset_of!(MessageHeader, tensors) == 256);

impl TensorDescriptor {
    /// An unused slot.
    pub const EMPTY: TensorDescriptor = TensorDescriptor {
        name: [0; 32],
        dtype: 0,
        ndim: 0,
        reserved: [0; 6],
        shape: [0; 6],
        offset: 0,
        len: 0,
    };
}

impl MessageHeader {
    /// An all-zero header (not valid until filled).
    pub(crate) const ZERO: MessageHeader = MessageHeader {
        magic: [0; 8],
        version: 0,
        header_len: 0,
        total_len: 0,
        sequence: 0,
        frame: 0,
        flags: 0,
        n_tensors: 0,
        reason_len: 0,
        reserved: 0,
        reason: [0; 200],
        tensors: [TensorDescriptor::EMPTY; 16],
    };

    /// Copies the header out of the first bytes of `bytes`; `None` if there are fewer than
    /// `HEADER_LEN` bytes. Performs no validation.
    pub(crate) fn read_from(bytes: &[u8]) -> Option<MessageHeader> {
        if bytes.len() < core::mem::size_of::<MessageHeader>() {
            return None;
        }
        // SAFETY: enough bytes (checked above); `MessageHeader` is `repr(C)` made only of
        // integers and integer arrays without padding, so every bit pattern is a valid
        // value; `read_unaligned` imposes no alignment requirement.
        Some(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<MessageHeader>()) })
    }

    /// Writes the header into the first `HEADER_LEN` bytes of `bytes`; false if too short.
    pub(crate) fn write_to(&self, bytes: &mut [u8]) -> bool {
        if bytes.len() < core::mem::size_of::<MessageHeader>() {
            return false;
        }
        // SAFETY: enough bytes (checked above), exclusive borrow, no alignment requirement.
        unsafe { core::ptr::write_unaligned(bytes.as_mut_ptr().cast::<MessageHeader>(), *self) };
        true
    }
}

/// Flag bits of a message.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct Flags(pub u32);

impl Flags {
    /// No flag: an ordinary frame.
    pub const NONE: Flags = Flags(0);
    /// The stream ends; the message carries no tensors and is the last one on the edge.
    pub const END_OF_STREAM: Flags = Flags(1);
    /// The frame failed upstream; the message carries no tensors, only a reason.
    pub const FRAME_FAILED: Flags = Flags(2);
    /// The last frame of its sequence (more sequences may follow in the same stream).
    pub const END_OF_SEQUENCE: Flags = Flags(4);
    /// Every bit defined by format version 1; others are rejected.
    pub const KNOWN: Flags = Flags(7);

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: Flags) -> bool {
        self.0 & other.0 == other.0
    }

    /// The union of both flag sets.
    pub const fn union(self, other: Flags) -> Flags {
        Flags(self.0 | other.0)
    }
}

impl core::ops::BitOr for Flags {
    type Output = Flags;
    fn bitor(self, rhs: Flags) -> Flags {
        self.union(rhs)
    }
}
