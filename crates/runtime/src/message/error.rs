//! Errors of the message format: building a layout / writing a message ([`LayoutError`]),
//! validating received bytes ([`ParseError`]) and looking a tensor up ([`MissingTensor`]).

use super::DType;

/// A message layout could not be built or written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    /// More tensors than the header has slots for.
    #[error(
        "message layout: {count} tensors given, at most {max} fit in one message; split the output into fewer, larger tensors"
    )]
    TooManyTensors {
        /// Tensors given.
        count: usize,
        /// [`MAX_TENSORS`](super::MAX_TENSORS).
        max: usize,
    },
    /// A tensor name is empty, too long or contains NUL.
    #[error("message layout: tensor name {name:?} is invalid: {problem}")]
    BadName {
        /// The name given.
        name: String,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// Two tensors share a name.
    #[error(
        "message layout: tensor name {name:?} is used twice; names within a message must be unique"
    )]
    DuplicateName {
        /// The repeated name.
        name: String,
    },
    /// Too many dimensions.
    #[error("message layout: tensor {name:?} has {ndim} dimensions, at most {max} are supported")]
    TooManyDims {
        /// Tensor name.
        name: String,
        /// Dimensions given.
        ndim: usize,
        /// [`MAX_DIMS`](super::MAX_DIMS).
        max: usize,
    },
    /// The byte size of the message does not fit in 64 bits / the address space.
    #[error(
        "message layout: tensor {name:?} with shape {shape:?} ({dtype}) makes the message larger than addressable memory"
    )]
    TooLarge {
        /// Tensor name.
        name: String,
        /// Its shape.
        shape: Vec<u64>,
        /// Its dtype.
        dtype: DType,
    },
    /// The buffer handed to [`MessageLayout::write`](super::MessageLayout::write) has the
    /// wrong length.
    #[error(
        "message layout: the buffer has {found} bytes, the layout needs exactly {expected}; loan the buffer with MessageLayout::total_len()"
    )]
    BufferLen {
        /// `total_len()` of the layout.
        expected: usize,
        /// Buffer length.
        found: usize,
    },
    /// The buffer does not start on a 64-byte boundary.
    #[error(
        "message layout: the buffer starts at address {addr:#x}, which is not 64-byte aligned; use a transport loan or an AlignedBuf"
    )]
    Misaligned {
        /// Start address.
        addr: usize,
    },
    /// No tensor has this name / index.
    #[error("message layout: no tensor {what} in this layout (tensors: {available:?})")]
    NoSuchTensor {
        /// The name or index asked for.
        what: String,
        /// Names in the layout.
        available: Vec<String>,
    },
    /// A typed view was asked for with a Rust type that does not match the dtype.
    #[error("message layout: tensor {name:?} is {dtype}, it cannot be written as [{requested}]")]
    WrongElement {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: DType,
        /// The Rust element type asked for.
        requested: &'static str,
    },
}

/// Received bytes are not a valid message. Every field names the offending tensor slot or
/// header field and the values found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// Fewer bytes than a header.
    #[error("message: {len} bytes is shorter than the {need}-byte header (truncated message?)")]
    Truncated {
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        need: usize,
    },
    /// The buffer start is not 64-byte aligned.
    #[error(
        "message: buffer starts at {addr:#x}, not 64-byte aligned; messages must be parsed in place from a transport sample or an AlignedBuf"
    )]
    MisalignedBuffer {
        /// Start address.
        addr: usize,
    },
    /// Wrong magic bytes.
    #[error(
        "message: magic bytes are {found:?}, expected {expected:?} (not a proood frame message)"
    )]
    BadMagic {
        /// Found.
        found: [u8; 8],
        /// [`MAGIC`](super::MAGIC).
        expected: [u8; 8],
    },
    /// Unknown format version.
    #[error(
        "message: format version {found}, this build reads version {expected}; run every stage from the same build"
    )]
    UnsupportedVersion {
        /// Found.
        found: u32,
        /// [`FORMAT_VERSION`](super::FORMAT_VERSION).
        expected: u32,
    },
    /// `header_len` field disagrees with this build.
    #[error("message: header_len field is {found}, expected {expected}")]
    HeaderLen {
        /// Found.
        found: u32,
        /// Expected.
        expected: u32,
    },
    /// `total_len` disagrees with the number of bytes received.
    #[error("message: total_len field says {declared} bytes, {actual} bytes were received")]
    TotalLen {
        /// Header field.
        declared: u64,
        /// Bytes received.
        actual: usize,
    },
    /// Undefined flag bits.
    #[error("message: flags {flags:#x} contain undefined bits {unknown:#x}")]
    UnknownFlags {
        /// Flags field.
        flags: u32,
        /// Undefined bits.
        unknown: u32,
    },
    /// A reserved header field is not zero.
    #[error("message: reserved field {field} is {value:#x}, must be 0")]
    Reserved {
        /// Field name.
        field: &'static str,
        /// Value found.
        value: u64,
    },
    /// Problem with the failure reason field.
    #[error("message: failure reason invalid: {problem} (reason_len {reason_len})")]
    BadReason {
        /// reason_len field.
        reason_len: u32,
        /// What is wrong.
        problem: &'static str,
    },
    /// More tensors than slots.
    #[error("message: n_tensors is {count}, at most {max}")]
    TooManyTensors {
        /// Field value.
        count: u32,
        /// [`MAX_TENSORS`](super::MAX_TENSORS).
        max: usize,
    },
    /// A control message (end of stream / failed frame) carries tensors.
    #[error(
        "message: flags {flags:#x} mark a control message, which must carry no tensors, but n_tensors is {count}"
    )]
    TensorsInControlMessage {
        /// Flags.
        flags: u32,
        /// n_tensors.
        count: u32,
    },
    /// Tensor name empty, not UTF-8, not NUL padded.
    #[error("message: tensor slot {slot}: name {problem}")]
    BadName {
        /// Descriptor slot.
        slot: usize,
        /// What is wrong.
        problem: &'static str,
    },
    /// Two tensors share a name.
    #[error("message: tensor slots {first} and {second} are both named {name:?}")]
    DuplicateName {
        /// First slot.
        first: usize,
        /// Second slot.
        second: usize,
        /// The name.
        name: String,
    },
    /// Unknown dtype code.
    #[error("message: tensor slot {slot} ({name:?}): unknown dtype code {code}")]
    UnknownDType {
        /// Slot.
        slot: usize,
        /// Name.
        name: String,
        /// Code found.
        code: u8,
    },
    /// Too many dimensions.
    #[error("message: tensor slot {slot} ({name:?}): ndim {ndim} exceeds {max}")]
    TooManyDims {
        /// Slot.
        slot: usize,
        /// Name.
        name: String,
        /// Field value.
        ndim: u8,
        /// [`MAX_DIMS`](super::MAX_DIMS).
        max: usize,
    },
    /// Shape product times element size overflows.
    #[error("message: tensor slot {slot} ({name:?}): shape {shape:?} x {dtype} overflows 64 bits")]
    ShapeOverflow {
        /// Slot.
        slot: usize,
        /// Name.
        name: String,
        /// Shape.
        shape: Vec<u64>,
        /// Dtype.
        dtype: DType,
    },
    /// Byte length disagrees with shape and dtype.
    #[error(
        "message: tensor {name:?}: shape {shape:?} of {dtype} needs {expected} bytes, descriptor says {found}"
    )]
    LenMismatch {
        /// Name.
        name: String,
        /// Shape.
        shape: Vec<u64>,
        /// Dtype.
        dtype: DType,
        /// Bytes implied by shape x dtype.
        expected: u64,
        /// len field.
        found: u64,
    },
    /// Offset is not a multiple of 64.
    #[error("message: tensor {name:?}: offset {offset} is not a multiple of 64")]
    MisalignedOffset {
        /// Name.
        name: String,
        /// Offset.
        offset: u64,
    },
    /// Tensor bytes lie inside the header or past the end of the message.
    #[error(
        "message: tensor {name:?}: bytes {offset}..{offset}+{len} are outside the tensor area {header_len}..{total_len}"
    )]
    OutOfBounds {
        /// Name.
        name: String,
        /// Offset.
        offset: u64,
        /// Length.
        len: u64,
        /// Header length.
        header_len: usize,
        /// Message length.
        total_len: u64,
    },
    /// Two tensors share bytes.
    #[error("message: tensors {first:?} and {second:?} overlap")]
    Overlap {
        /// One tensor.
        first: String,
        /// The other.
        second: String,
    },
    /// A descriptor field that must be zero is not (reserved bytes, dims past ndim, unused
    /// slots).
    #[error("message: tensor slot {slot}: {field} must be zero")]
    NonZeroUnused {
        /// Slot.
        slot: usize,
        /// Field.
        field: &'static str,
    },
    /// A bool tensor holds a byte other than 0 or 1.
    #[error("message: bool tensor {name:?}: byte {index} is {value}, must be 0 or 1")]
    InvalidBool {
        /// Name.
        name: String,
        /// Element index.
        index: usize,
        /// Value.
        value: u8,
    },
}

/// [`MessageView::require`](super::MessageView::require) found no tensor of that name, or
/// one of another dtype.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MissingTensor {
    /// No such name.
    #[error(
        "frame {sequence}/{frame}: no tensor {name:?} in the message (it has {available:?}); does the upstream stage produce it?"
    )]
    Absent {
        /// Name asked for.
        name: String,
        /// Names present.
        available: Vec<String>,
        /// Sequence index of the message.
        sequence: u64,
        /// Frame index of the message.
        frame: u64,
    },
    /// The tensor exists with another dtype or element type.
    #[error("frame {sequence}/{frame}: tensor {name:?} is {found}, expected {expected}")]
    WrongType {
        /// Name.
        name: String,
        /// Expected type.
        expected: String,
        /// Found dtype.
        found: DType,
        /// Sequence index.
        sequence: u64,
        /// Frame index.
        frame: u64,
    },
}
