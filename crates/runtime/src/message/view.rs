//! Consumer side of the message format: [`MessageView::parse`] validates untrusted bytes
//! completely and then hands out [`TensorView`]s that borrow them in place.
//!
//! The parser never panics and never reads out of bounds, whatever the input: every check
//! uses checked arithmetic and `get`, and it returns a [`ParseError`] naming the field.
//! Checks, in order: length >= header, 64-byte aligned start, magic, version, header_len,
//! total_len == bytes received, flags, reserved fields, reason, tensor count, and for every
//! slot: name (1..=31 bytes, UTF-8, NUL padded, unique), dtype, ndim, dims past ndim zero,
//! shape x dtype size == len (no overflow), offset multiple of 64, bytes inside
//! `HEADER_LEN..total_len`, no two tensors overlapping, bool bytes 0/1; unused slots zero.

use super::dtype::{Element, cast_slice};
use super::header::{Flags, MessageHeader, TensorDescriptor};
use super::{
    ALIGN, DType, FORMAT_VERSION, HEADER_LEN, MAGIC, MAX_DIMS, MAX_REASON_LEN, MAX_TENSORS,
    MissingTensor, ParseError,
};

/// One tensor of a validated message, borrowing the message bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorView<'a> {
    name: &'a str,
    dtype: DType,
    ndim: usize,
    shape: [u64; MAX_DIMS],
    bytes: &'a [u8],
}

impl<'a> TensorView<'a> {
    /// Name.
    pub fn name(&self) -> &'a str {
        self.name
    }

    /// Element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Dimensions (empty for a scalar).
    pub fn shape(&self) -> &[u64] {
        &self.shape[..self.ndim]
    }

    /// Number of elements.
    pub fn numel(&self) -> u64 {
        // Cannot overflow: validated against the byte length.
        self.shape().iter().product()
    }

    /// The tensor's bytes, 64-byte aligned, `numel * dtype.size()` long.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The elements as `&[T]`, if `T` matches the dtype (`u16` for U16/F16, `u8` for
    /// U8/Bool).
    pub fn as_slice<T: Element>(&self) -> Option<&'a [T]> {
        if T::matches(self.dtype) {
            cast_slice::<T>(self.bytes)
        } else {
            None
        }
    }
}

/// A validated message over borrowed bytes.
#[derive(Clone, Debug)]
pub struct MessageView<'a> {
    bytes: &'a [u8],
    sequence: u64,
    frame: u64,
    flags: Flags,
    reason: Option<&'a str>,
    count: usize,
    tensors: [Option<TensorView<'a>>; MAX_TENSORS],
}

impl<'a> MessageView<'a> {
    /// Validates `bytes` as one complete message (see the module docs for the checks).
    /// `bytes` must start on a 64-byte boundary and be exactly the message.
    pub fn parse(bytes: &'a [u8]) -> Result<MessageView<'a>, ParseError> {
        let h = MessageHeader::read_from(bytes).ok_or(ParseError::Truncated {
            len: bytes.len(),
            need: HEADER_LEN,
        })?;
        let addr = bytes.as_ptr() as usize;
        if !addr.is_multiple_of(ALIGN) {
            return Err(ParseError::MisalignedBuffer { addr });
        }
        if h.magic != MAGIC {
            return Err(ParseError::BadMagic {
                found: h.magic,
                expected: MAGIC,
            });
        }
        if h.version != FORMAT_VERSION {
            return Err(ParseError::UnsupportedVersion {
                found: h.version,
                expected: FORMAT_VERSION,
            });
        }
        if h.header_len as usize != HEADER_LEN {
            return Err(ParseError::HeaderLen {
                found: h.header_len,
                expected: HEADER_LEN as u32,
            });
        }
        if h.total_len != bytes.len() as u64 {
            return Err(ParseError::TotalLen {
                declared: h.total_len,
                actual: bytes.len(),
            });
        }
        let flags = Flags(h.flags);
        let unknown = h.flags & !Flags::KNOWN.0;
        if unknown != 0 {
            return Err(ParseError::UnknownFlags {
                flags: h.flags,
                unknown,
            });
        }
        if h.reserved != 0 {
            return Err(ParseError::Reserved {
                field: "reserved",
                value: h.reserved as u64,
            });
        }
        let reason = parse_reason(&h, bytes, flags)?;
        if h.n_tensors as usize > MAX_TENSORS {
            return Err(ParseError::TooManyTensors {
                count: h.n_tensors,
                max: MAX_TENSORS,
            });
        }
        let count = h.n_tensors as usize;
        let control = flags.contains(Flags::END_OF_STREAM) || flags.contains(Flags::FRAME_FAILED);
        if control && count != 0 {
            return Err(ParseError::TensorsInControlMessage {
                flags: h.flags,
                count: h.n_tensors,
            });
        }
        for (slot, d) in h.tensors.iter().enumerate().skip(count) {
            if *d != TensorDescriptor::EMPTY {
                return Err(ParseError::NonZeroUnused {
                    slot,
                    field: "unused descriptor slot",
                });
            }
        }

        let mut tensors: [Option<TensorView<'a>>; MAX_TENSORS] = [None; MAX_TENSORS];
        // (offset, end, slot) of every non-empty tensor, for the overlap check.
        let mut spans: [(u64, u64, usize); MAX_TENSORS] = [(0, 0, 0); MAX_TENSORS];
        let mut n_spans = 0;
        for slot in 0..count {
            let d = &h.tensors[slot];
            let name = parse_name(bytes, slot)?;
            for (first, other) in tensors[..slot].iter().enumerate() {
                if other.is_some_and(|t| t.name == name) {
                    return Err(ParseError::DuplicateName {
                        first,
                        second: slot,
                        name: name.to_owned(),
                    });
                }
            }
            let dtype = DType::from_code(d.dtype).ok_or_else(|| ParseError::UnknownDType {
                slot,
                name: name.to_owned(),
                code: d.dtype,
            })?;
            let ndim = d.ndim as usize;
            if ndim > MAX_DIMS {
                return Err(ParseError::TooManyDims {
                    slot,
                    name: name.to_owned(),
                    ndim: d.ndim,
                    max: MAX_DIMS,
                });
            }
            if d.reserved != [0; 6] {
                return Err(ParseError::NonZeroUnused {
                    slot,
                    field: "descriptor reserved bytes",
                });
            }
            if d.shape[ndim..].iter().any(|&x| x != 0) {
                return Err(ParseError::NonZeroUnused {
                    slot,
                    field: "shape entries past ndim",
                });
            }
            let shape = &d.shape[..ndim];
            let expected = shape
                .iter()
                .try_fold(dtype.size() as u64, |acc, &x| acc.checked_mul(x))
                .ok_or_else(|| ParseError::ShapeOverflow {
                    slot,
                    name: name.to_owned(),
                    shape: shape.to_vec(),
                    dtype,
                })?;
            if expected != d.len {
                return Err(ParseError::LenMismatch {
                    name: name.to_owned(),
                    shape: shape.to_vec(),
                    dtype,
                    expected,
                    found: d.len,
                });
            }
            if d.offset % ALIGN as u64 != 0 {
                return Err(ParseError::MisalignedOffset {
                    name: name.to_owned(),
                    offset: d.offset,
                });
            }
            let out_of_bounds = || ParseError::OutOfBounds {
                name: name.to_owned(),
                offset: d.offset,
                len: d.len,
                header_len: HEADER_LEN,
                total_len: h.total_len,
            };
            let end = d.offset.checked_add(d.len).ok_or_else(out_of_bounds)?;
            if d.offset < HEADER_LEN as u64 || end > h.total_len {
                return Err(out_of_bounds());
            }
            // In bounds of `bytes` (total_len == bytes.len()), so the conversions are exact.
            let data = bytes
                .get(d.offset as usize..end as usize)
                .ok_or_else(out_of_bounds)?;
            if dtype == DType::Bool
                && let Some(index) = data.iter().position(|&b| b > 1)
            {
                return Err(ParseError::InvalidBool {
                    name: name.to_owned(),
                    index,
                    value: data[index],
                });
            }
            if d.len > 0 {
                spans[n_spans] = (d.offset, end, slot);
                n_spans += 1;
            }
            let mut shape_arr = [0u64; MAX_DIMS];
            shape_arr[..ndim].copy_from_slice(shape);
            tensors[slot] = Some(TensorView {
                name,
                dtype,
                ndim,
                shape: shape_arr,
                bytes: data,
            });
        }

        let spans = &mut spans[..n_spans];
        spans.sort_unstable();
        for pair in spans.windows(2) {
            if pair[1].0 < pair[0].1 {
                let name_of =
                    |slot: usize| tensors[slot].map(|t| t.name.to_owned()).unwrap_or_default();
                return Err(ParseError::Overlap {
                    first: name_of(pair[0].2),
                    second: name_of(pair[1].2),
                });
            }
        }

        Ok(MessageView {
            bytes,
            sequence: h.sequence,
            frame: h.frame,
            flags,
            reason,
            count,
            tensors,
        })
    }

    /// The whole message.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Sequence index.
    pub fn sequence(&self) -> u64 {
        self.sequence
    }

    /// Frame index.
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// Flag bits.
    pub fn flags(&self) -> Flags {
        self.flags
    }

    /// Whether this is the end-of-stream marker.
    pub fn is_end_of_stream(&self) -> bool {
        self.flags.contains(Flags::END_OF_STREAM)
    }

    /// Whether the frame failed upstream.
    pub fn is_failed(&self) -> bool {
        self.flags.contains(Flags::FRAME_FAILED)
    }

    /// The failure reason of a failed frame.
    pub fn failure_reason(&self) -> Option<&'a str> {
        self.reason
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether the message carries no tensors.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Every tensor, in descriptor order.
    pub fn tensors(&self) -> impl Iterator<Item = TensorView<'a>> + '_ {
        self.tensors[..self.count].iter().flatten().copied()
    }

    /// The tensor named `name`.
    pub fn tensor(&self, name: &str) -> Option<TensorView<'a>> {
        self.tensors().find(|t| t.name == name)
    }

    /// The tensor named `name`, or an error naming the frame and the tensors present.
    pub fn require(&self, name: &str) -> Result<TensorView<'a>, MissingTensor> {
        self.tensor(name).ok_or_else(|| MissingTensor::Absent {
            name: name.to_owned(),
            available: self.tensors().map(|t| t.name.to_owned()).collect(),
            sequence: self.sequence,
            frame: self.frame,
        })
    }

    /// The tensor named `name` as `&[T]`, or an error if absent or of another dtype.
    pub fn require_as<T: Element>(&self, name: &str) -> Result<&'a [T], MissingTensor> {
        let t = self.require(name)?;
        t.as_slice::<T>().ok_or_else(|| MissingTensor::WrongType {
            name: name.to_owned(),
            expected: T::NAME.to_owned(),
            found: t.dtype,
            sequence: self.sequence,
            frame: self.frame,
        })
    }
}

fn parse_reason<'a>(
    h: &MessageHeader,
    bytes: &'a [u8],
    flags: Flags,
) -> Result<Option<&'a str>, ParseError> {
    let reason_len = h.reason_len;
    let bad = |problem| ParseError::BadReason {
        reason_len,
        problem,
    };
    if reason_len as usize > MAX_REASON_LEN {
        return Err(bad("longer than 200 bytes"));
    }
    let n = reason_len as usize;
    if h.reason[n..].iter().any(|&b| b != 0) {
        return Err(bad("bytes after reason_len are not zero"));
    }
    if !flags.contains(Flags::FRAME_FAILED) {
        if n != 0 {
            return Err(bad("a reason is only allowed on a FRAME_FAILED message"));
        }
        return Ok(None);
    }
    let start = core::mem::offset_of!(MessageHeader, reason);
    let raw = bytes
        .get(start..start + n)
        .ok_or(bad("outside the header"))?;
    let s = core::str::from_utf8(raw).map_err(|_| bad("not UTF-8"))?;
    Ok(Some(s))
}

/// The name of descriptor `slot`, borrowed from `bytes` (which holds a whole header).
fn parse_name(bytes: &[u8], slot: usize) -> Result<&str, ParseError> {
    let start = core::mem::offset_of!(MessageHeader, tensors)
        + slot * core::mem::size_of::<TensorDescriptor>()
        + core::mem::offset_of!(TensorDescriptor, name);
    let field = bytes.get(start..start + 32).ok_or(ParseError::BadName {
        slot,
        problem: "outside the header",
    })?;
    let n = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    if n == 0 {
        return Err(ParseError::BadName {
            slot,
            problem: "is empty",
        });
    }
    if n == field.len() {
        return Err(ParseError::BadName {
            slot,
            problem: "is not NUL terminated within 32 bytes (longer than 31 bytes)",
        });
    }
    if field[n..].iter().any(|&b| b != 0) {
        return Err(ParseError::BadName {
            slot,
            problem: "has non-zero bytes after its NUL terminator",
        });
    }
    core::str::from_utf8(&field[..n]).map_err(|_| ParseError::BadName {
        slot,
        problem: "is not UTF-8",
    })
}
