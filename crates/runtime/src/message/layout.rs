//! Producer side of the message format: [`MessageLayout`] plans where each tensor goes and
//! how long the message is, *before* any memory is loaned; [`MessageWriter`] then writes the
//! header into the loaned buffer and hands out each tensor's bytes for writing in place.
//!
//! There is no intermediate buffer: the producer loans exactly
//! [`MessageLayout::total_len`] bytes from the transport and fills them. The writer zeroes the
//! padding between tensors, so two producers that write the same tensor bytes produce
//! byte-identical messages on either transport.

use super::dtype::{Element, cast_slice_mut};
use super::header::{Flags, MessageHeader, TensorDescriptor};
use super::{
    ALIGN, DType, FORMAT_VERSION, HEADER_LEN, LayoutError, MAGIC, MAX_DIMS, MAX_NAME_LEN,
    MAX_REASON_LEN, MAX_TENSORS, align_up,
};

/// Name, dtype and shape of one output tensor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// Name, 1..=31 UTF-8 bytes without NUL, unique within the message.
    pub name: String,
    /// Element type.
    pub dtype: DType,
    /// Dimensions (at most 6; empty for a scalar).
    pub shape: Vec<u64>,
}

impl TensorSpec {
    /// A spec from borrowed parts.
    pub fn new(name: &str, dtype: DType, shape: &[u64]) -> TensorSpec {
        TensorSpec {
            name: name.to_owned(),
            dtype,
            shape: shape.to_vec(),
        }
    }
}

/// Per-frame header values: which frame, and what kind of message.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FrameMeta {
    /// Sequence index.
    pub sequence: u64,
    /// Frame index within the sequence.
    pub frame: u64,
    /// Flag bits.
    pub flags: Flags,
    /// Failure reason (only written with [`Flags::FRAME_FAILED`]; cut to 200 bytes at a
    /// character boundary).
    pub reason: Option<String>,
}

impl FrameMeta {
    /// An ordinary data frame.
    pub fn frame(sequence: u64, frame: u64) -> FrameMeta {
        FrameMeta {
            sequence,
            frame,
            flags: Flags::NONE,
            reason: None,
        }
    }

    /// The end-of-stream marker.
    pub fn end_of_stream(sequence: u64, frame: u64) -> FrameMeta {
        FrameMeta {
            sequence,
            frame,
            flags: Flags::END_OF_STREAM,
            reason: None,
        }
    }

    /// A failed frame with its reason.
    pub fn failed(sequence: u64, frame: u64, reason: &str) -> FrameMeta {
        FrameMeta {
            sequence,
            frame,
            flags: Flags::FRAME_FAILED,
            reason: Some(reason.to_owned()),
        }
    }
}

/// One planned tensor: spec plus placement.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Placed {
    spec: TensorSpec,
    offset: usize,
    len: usize,
}

/// Where every tensor of a message goes, and the message length.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MessageLayout {
    tensors: Vec<Placed>,
    total_len: usize,
}

impl MessageLayout {
    /// Plans a message with these tensors, in order: the first at `HEADER_LEN`, each next one
    /// at the following multiple of 64. Validates names, dims and sizes.
    pub fn new(specs: &[TensorSpec]) -> Result<MessageLayout, LayoutError> {
        if specs.len() > MAX_TENSORS {
            return Err(LayoutError::TooManyTensors {
                count: specs.len(),
                max: MAX_TENSORS,
            });
        }
        let mut tensors = Vec::with_capacity(specs.len());
        let mut cursor = HEADER_LEN as u64;
        for (i, spec) in specs.iter().enumerate() {
            check_name(&spec.name)?;
            if specs[..i].iter().any(|s| s.name == spec.name) {
                return Err(LayoutError::DuplicateName {
                    name: spec.name.clone(),
                });
            }
            if spec.shape.len() > MAX_DIMS {
                return Err(LayoutError::TooManyDims {
                    name: spec.name.clone(),
                    ndim: spec.shape.len(),
                    max: MAX_DIMS,
                });
            }
            let too_large = || LayoutError::TooLarge {
                name: spec.name.clone(),
                shape: spec.shape.clone(),
                dtype: spec.dtype,
            };
            let len = spec
                .shape
                .iter()
                .try_fold(spec.dtype.size() as u64, |acc, &d| acc.checked_mul(d))
                .ok_or_else(too_large)?;
            let offset = align_up(cursor).ok_or_else(too_large)?;
            let end = offset.checked_add(len).ok_or_else(too_large)?;
            // Every byte must be addressable and sliceable (isize::MAX bounds a slice).
            if end > isize::MAX as u64 {
                return Err(too_large());
            }
            tensors.push(Placed {
                spec: spec.clone(),
                offset: offset as usize,
                len: len as usize,
            });
            cursor = end;
        }
        Ok(MessageLayout {
            tensors,
            total_len: cursor as usize,
        })
    }

    /// A message without tensors (end of stream, failed frame).
    pub fn control() -> MessageLayout {
        MessageLayout {
            tensors: Vec::new(),
            total_len: HEADER_LEN,
        }
    }

    /// Length of the whole message: the number of bytes to loan.
    pub fn total_len(&self) -> usize {
        self.total_len
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// Whether the layout has no tensors.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Spec of tensor `index`.
    pub fn spec(&self, index: usize) -> Option<&TensorSpec> {
        self.tensors.get(index).map(|p| &p.spec)
    }

    /// Byte offset and length of tensor `index` within the message.
    pub fn placement(&self, index: usize) -> Option<(usize, usize)> {
        self.tensors.get(index).map(|p| (p.offset, p.len))
    }

    /// Index of the tensor named `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.tensors.iter().position(|p| p.spec.name == name)
    }

    fn names(&self) -> Vec<String> {
        self.tensors.iter().map(|p| p.spec.name.clone()).collect()
    }

    /// The header this layout writes for `meta`.
    pub fn header(&self, meta: &FrameMeta) -> MessageHeader {
        let mut h = MessageHeader::ZERO;
        h.magic = MAGIC;
        h.version = FORMAT_VERSION;
        h.header_len = HEADER_LEN as u32;
        h.total_len = self.total_len as u64;
        h.sequence = meta.sequence;
        h.frame = meta.frame;
        h.flags = meta.flags.0;
        h.n_tensors = self.tensors.len() as u32;
        if meta.flags.contains(Flags::FRAME_FAILED) {
            let reason = truncate_utf8(meta.reason.as_deref().unwrap_or(""), MAX_REASON_LEN);
            h.reason[..reason.len()].copy_from_slice(reason.as_bytes());
            h.reason_len = reason.len() as u32;
        }
        for (slot, p) in h.tensors.iter_mut().zip(&self.tensors) {
            let mut d = TensorDescriptor::EMPTY;
            d.name[..p.spec.name.len()].copy_from_slice(p.spec.name.as_bytes());
            d.dtype = p.spec.dtype.code();
            d.ndim = p.spec.shape.len() as u8;
            d.shape[..p.spec.shape.len()].copy_from_slice(&p.spec.shape);
            d.offset = p.offset as u64;
            d.len = p.len as u64;
            *slot = d;
        }
        h
    }

    /// Writes the header for `meta` into `buf` (exactly `total_len()` bytes, 64-byte
    /// aligned), zeroes the padding between tensors, and returns a writer for the tensor
    /// bytes. The tensor bytes themselves are left as they are until written.
    pub fn write<'b>(
        &'b self,
        meta: &FrameMeta,
        buf: &'b mut [u8],
    ) -> Result<MessageWriter<'b>, LayoutError> {
        if buf.len() != self.total_len {
            return Err(LayoutError::BufferLen {
                expected: self.total_len,
                found: buf.len(),
            });
        }
        let addr = buf.as_ptr() as usize;
        if !addr.is_multiple_of(ALIGN) {
            return Err(LayoutError::Misaligned { addr });
        }
        let header = self.header(meta);
        // Cannot fail: total_len >= HEADER_LEN by construction.
        header.write_to(buf);
        let mut cursor = HEADER_LEN;
        for p in &self.tensors {
            buf[cursor..p.offset].fill(0);
            cursor = p.offset + p.len;
        }
        Ok(MessageWriter { layout: self, buf })
    }
}

fn check_name(name: &str) -> Result<(), LayoutError> {
    let problem = if name.is_empty() {
        Some("it is empty")
    } else if name.len() > MAX_NAME_LEN {
        Some("it is longer than 31 UTF-8 bytes")
    } else if name.as_bytes().contains(&0) {
        Some("it contains a NUL byte")
    } else {
        None
    };
    match problem {
        Some(problem) => Err(LayoutError::BadName {
            name: name.to_owned(),
            problem,
        }),
        None => Ok(()),
    }
}

/// The longest prefix of `s` of at most `max` bytes that ends on a character boundary.
pub(crate) fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// Writes the tensors of one message in place. Obtained from [`MessageLayout::write`].
///
/// The producer must write every byte of every tensor: bytes of a loaned buffer that are not
/// written keep whatever an earlier message left there.
pub struct MessageWriter<'b> {
    layout: &'b MessageLayout,
    buf: &'b mut [u8],
}

impl<'b> MessageWriter<'b> {
    /// The layout being written.
    pub fn layout(&self) -> &MessageLayout {
        self.layout
    }

    /// Bytes of tensor `index`.
    pub fn tensor_mut(&mut self, index: usize) -> Result<&mut [u8], LayoutError> {
        let (offset, len) =
            self.layout
                .placement(index)
                .ok_or_else(|| LayoutError::NoSuchTensor {
                    what: format!("#{index}"),
                    available: self.layout.names(),
                })?;
        Ok(&mut self.buf[offset..offset + len])
    }

    /// Bytes of the tensor named `name`.
    pub fn tensor_by_name_mut(&mut self, name: &str) -> Result<&mut [u8], LayoutError> {
        let index = self
            .layout
            .index_of(name)
            .ok_or_else(|| LayoutError::NoSuchTensor {
                what: format!("{name:?}"),
                available: self.layout.names(),
            })?;
        self.tensor_mut(index)
    }

    /// Tensor `index` as a typed slice (`f32` for F32, `u16` for U16/F16, `u8` for U8/Bool...).
    pub fn tensor_as_mut<T: Element>(&mut self, index: usize) -> Result<&mut [T], LayoutError> {
        let spec = self
            .layout
            .spec(index)
            .ok_or_else(|| LayoutError::NoSuchTensor {
                what: format!("#{index}"),
                available: self.layout.names(),
            })?;
        if !T::matches(spec.dtype) {
            return Err(LayoutError::WrongElement {
                name: spec.name.clone(),
                dtype: spec.dtype,
                requested: T::NAME,
            });
        }
        let (name, dtype) = (spec.name.clone(), spec.dtype);
        let bytes = self.tensor_mut(index)?;
        // Offsets are multiples of 64 and the buffer is 64-aligned, so this cannot fail.
        cast_slice_mut::<T>(bytes).ok_or(LayoutError::WrongElement {
            name,
            dtype,
            requested: T::NAME,
        })
    }

    /// The bytes of every tensor at once, as disjoint slices in layout order (to fill them
    /// from several threads, or several at a time).
    pub fn tensors_mut(&mut self) -> Vec<&mut [u8]> {
        let mut out = Vec::with_capacity(self.layout.len());
        let mut rest: &mut [u8] = &mut self.buf[..];
        let mut consumed = 0;
        for p in &self.layout.tensors {
            let tail = core::mem::take(&mut rest);
            let (_, tail) = tail.split_at_mut(p.offset - consumed);
            let (tensor, tail) = tail.split_at_mut(p.len);
            out.push(tensor);
            rest = tail;
            consumed = p.offset + p.len;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::AlignedBuf;

    #[test]
    fn offsets_are_64_aligned_and_hand_computed() {
        // header 1920; a: 3 x f32 = 12 B at 1920; b: 2x5 u16 = 20 B at 1984 (1932 -> 1984);
        // c: scalar f64 = 8 B at 2048 (2004 -> 2048); total 2056.
        let l = MessageLayout::new(&[
            TensorSpec::new("a", DType::F32, &[3]),
            TensorSpec::new("b", DType::U16, &[2, 5]),
            TensorSpec::new("c", DType::F64, &[]),
        ])
        .unwrap();
        assert_eq!(l.placement(0), Some((1920, 12)));
        assert_eq!(l.placement(1), Some((1984, 20)));
        assert_eq!(l.placement(2), Some((2048, 8)));
        assert_eq!(l.total_len(), 2056);
        assert_eq!(MessageLayout::control().total_len(), 1920);
    }

    #[test]
    fn invalid_specs_are_rejected_with_the_name() {
        let bad = |specs: &[TensorSpec]| MessageLayout::new(specs).unwrap_err();
        assert!(matches!(
            bad(&[TensorSpec::new("", DType::U8, &[1])]),
            LayoutError::BadName { .. }
        ));
        let long = "x".repeat(32);
        assert!(matches!(
            bad(&[TensorSpec::new(&long, DType::U8, &[1])]),
            LayoutError::BadName { .. }
        ));
        assert!(matches!(
            bad(&[TensorSpec::new("a\0", DType::U8, &[1])]),
            LayoutError::BadName { .. }
        ));
        assert!(matches!(
            bad(&[
                TensorSpec::new("a", DType::U8, &[1]),
                TensorSpec::new("a", DType::U8, &[1])
            ]),
            LayoutError::DuplicateName { .. }
        ));
        assert!(matches!(
            bad(&[TensorSpec::new("a", DType::U8, &[1; 7])]),
            LayoutError::TooManyDims { .. }
        ));
        assert!(matches!(
            bad(&[TensorSpec::new("a", DType::F64, &[u64::MAX / 4, 8])]),
            LayoutError::TooLarge { .. }
        ));
        let many: Vec<_> = (0..17)
            .map(|i| TensorSpec::new(&format!("t{i}"), DType::U8, &[1]))
            .collect();
        assert!(matches!(
            bad(&many),
            LayoutError::TooManyTensors { count: 17, .. }
        ));
        // 31 bytes of multi-byte characters is fine.
        assert!(MessageLayout::new(&[TensorSpec::new(&"é".repeat(15), DType::U8, &[1])]).is_ok());
    }

    #[test]
    fn write_checks_the_buffer_and_zeroes_padding() {
        let l = MessageLayout::new(&[
            TensorSpec::new("a", DType::U8, &[3]),
            TensorSpec::new("b", DType::U8, &[2]),
        ])
        .unwrap();
        let mut buf = AlignedBuf::zeroed(l.total_len() + 1).unwrap();
        assert!(matches!(
            l.write(&FrameMeta::frame(0, 0), &mut buf[..]),
            Err(LayoutError::BufferLen {
                expected: 1986,
                found: 1987
            })
        ));
        assert!(matches!(
            l.write(&FrameMeta::frame(0, 0), &mut buf[1..]),
            Err(LayoutError::BufferLen { .. }) | Err(LayoutError::Misaligned { .. })
        ));
        buf.fill(0xAA);
        buf.truncate(l.total_len());
        let mut w = l.write(&FrameMeta::frame(1, 2), &mut buf[..]).unwrap();
        w.tensor_mut(0).unwrap().copy_from_slice(&[1, 2, 3]);
        w.tensor_by_name_mut("b").unwrap().copy_from_slice(&[4, 5]);
        assert!(w.tensor_by_name_mut("zz").is_err());
        assert!(&buf[1923..1984].iter().all(|&b| b == 0), "padding zeroed");
        assert_eq!(&buf[1920..1923], &[1, 2, 3]);
        assert_eq!(&buf[1984..1986], &[4, 5]);
    }

    #[test]
    fn tensors_mut_gives_disjoint_slices_in_order() {
        let l = MessageLayout::new(&[
            TensorSpec::new("a", DType::F32, &[2]),
            TensorSpec::new("b", DType::I64, &[3]),
        ])
        .unwrap();
        let mut buf = AlignedBuf::zeroed(l.total_len()).unwrap();
        let mut w = l.write(&FrameMeta::frame(0, 0), &mut buf[..]).unwrap();
        let ts = w.tensors_mut();
        assert_eq!(ts.iter().map(|t| t.len()).collect::<Vec<_>>(), vec![8, 24]);
        let f = w.tensor_as_mut::<f32>(0).unwrap();
        f.copy_from_slice(&[1.5, -2.0]);
        assert!(w.tensor_as_mut::<f32>(1).is_err());
        assert_eq!(w.tensor_as_mut::<i64>(1).unwrap().len(), 3);
    }

    #[test]
    fn reason_is_cut_at_a_char_boundary() {
        let reason = "ü".repeat(150); // 300 bytes
        let h = MessageLayout::control().header(&FrameMeta::failed(0, 0, &reason));
        assert_eq!(h.reason_len, 200);
        let h =
            MessageLayout::control().header(&FrameMeta::failed(0, 0, &("a".to_owned() + &reason)));
        assert_eq!(h.reason_len, 199);
        assert!(core::str::from_utf8(&h.reason[..199]).is_ok());
    }
}
