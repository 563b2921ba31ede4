//! Round trip of the message format and every malformed-header case the parser must reject
//! (with the error naming the field), plus a deterministic mutation smoke-fuzz that the
//! parser never panics on.

use super::*;
use crate::AlignedBuf;

/// A valid message: "img" f32 [2,3] = 0..6, "mask" bool [4] = 1,0,1,1, "ids" u16 [] (scalar).
fn sample() -> AlignedBuf {
    let layout = MessageLayout::new(&[
        TensorSpec::new("img", DType::F32, &[2, 3]),
        TensorSpec::new("mask", DType::Bool, &[4]),
        TensorSpec::new("ids", DType::U16, &[]),
    ])
    .unwrap();
    let mut buf = AlignedBuf::zeroed(layout.total_len()).unwrap();
    let mut w = layout
        .write(&FrameMeta::frame(3, 41), &mut buf[..])
        .unwrap();
    w.tensor_as_mut::<f32>(0)
        .unwrap()
        .copy_from_slice(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    w.tensor_mut(1).unwrap().copy_from_slice(&[1, 0, 1, 1]);
    w.tensor_as_mut::<u16>(2).unwrap()[0] = 7;
    buf
}

fn header(buf: &AlignedBuf) -> MessageHeader {
    MessageHeader::read_from(buf).unwrap()
}

/// Applies `f` to the header of a fresh valid message and parses the result.
fn parse_with(f: impl FnOnce(&mut MessageHeader)) -> Result<(), ParseError> {
    let mut buf = sample();
    let mut h = header(&buf);
    f(&mut h);
    h.write_to(&mut buf);
    MessageView::parse(&buf).map(|_| ())
}

#[test]
fn round_trip_gives_back_every_field_and_byte() {
    let buf = sample();
    let v = MessageView::parse(&buf).unwrap();
    assert_eq!((v.sequence(), v.frame(), v.flags()), (3, 41, Flags::NONE));
    assert_eq!(v.len(), 3);
    let img = v.require("img").unwrap();
    assert_eq!(
        (img.dtype(), img.shape(), img.numel()),
        (DType::F32, &[2u64, 3][..], 6)
    );
    assert_eq!(
        img.as_slice::<f32>().unwrap(),
        &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    );
    assert_eq!(img.bytes().as_ptr() as usize % 64, 0);
    assert_eq!(v.require_as::<u8>("mask").unwrap(), &[1, 0, 1, 1]);
    let ids = v.tensor("ids").unwrap();
    assert_eq!(
        (ids.shape(), ids.numel(), ids.as_slice::<u16>().unwrap()),
        (&[][..], 1, &[7u16][..])
    );
    assert!(v.tensor("nope").is_none());
    assert!(matches!(
        v.require("nope"),
        Err(MissingTensor::Absent { .. })
    ));
    assert!(matches!(
        v.require_as::<f64>("img"),
        Err(MissingTensor::WrongType { .. })
    ));
    assert_eq!(
        v.tensors().map(|t| t.name()).collect::<Vec<_>>(),
        ["img", "mask", "ids"]
    );
    // Offsets: header 1920, img 24 B -> mask at 1984, 4 B -> ids at 2048, 2 B -> 2050.
    assert_eq!(buf.len(), 2050);
}

#[test]
fn control_messages_round_trip() {
    let l = MessageLayout::control();
    let mut buf = AlignedBuf::zeroed(l.total_len()).unwrap();
    l.write(&FrameMeta::failed(1, 2, "depth model: NaN"), &mut buf[..])
        .unwrap();
    let v = MessageView::parse(&buf).unwrap();
    assert!(v.is_failed() && !v.is_end_of_stream());
    assert_eq!(v.failure_reason(), Some("depth model: NaN"));
    l.write(&FrameMeta::end_of_stream(1, 3), &mut buf[..])
        .unwrap();
    let v = MessageView::parse(&buf).unwrap();
    assert!(v.is_end_of_stream() && v.is_empty());
    assert_eq!(v.failure_reason(), None);
}

#[test]
fn zero_length_tensors_are_allowed() {
    let l = MessageLayout::new(&[
        TensorSpec::new("e", DType::F32, &[0, 5]),
        TensorSpec::new("x", DType::U8, &[1]),
    ])
    .unwrap();
    let mut buf = AlignedBuf::zeroed(l.total_len()).unwrap();
    l.write(&FrameMeta::frame(0, 0), &mut buf[..]).unwrap();
    let v = MessageView::parse(&buf).unwrap();
    assert_eq!(v.require("e").unwrap().bytes().len(), 0);
}

#[test]
fn truncated_and_misaligned_buffers_are_rejected() {
    let buf = sample();
    for len in [0, 1, 100, HEADER_LEN - 1] {
        assert!(
            matches!(
                MessageView::parse(&buf[..len]),
                Err(ParseError::Truncated { .. })
            ),
            "{len}"
        );
    }
    // Cut inside the tensor area: total_len no longer matches.
    assert!(matches!(
        MessageView::parse(&buf[..buf.len() - 1]),
        Err(ParseError::TotalLen {
            declared: 2050,
            actual: 2049
        })
    ));
    // Same bytes at an odd address.
    let mut shifted = AlignedBuf::zeroed(buf.len() + 1).unwrap();
    shifted[1..].copy_from_slice(&buf);
    assert!(matches!(
        MessageView::parse(&shifted[1..]),
        Err(ParseError::MisalignedBuffer { .. })
    ));
    // Trailing garbage after the message.
    let mut longer = AlignedBuf::zeroed(buf.len() + 64).unwrap();
    longer[..buf.len()].copy_from_slice(&buf);
    assert!(matches!(
        MessageView::parse(&longer),
        Err(ParseError::TotalLen { .. })
    ));
}

#[test]
fn bad_header_fields_are_rejected() {
    assert!(matches!(
        parse_with(|h| h.magic[0] = b'X'),
        Err(ParseError::BadMagic { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.version = 2),
        Err(ParseError::UnsupportedVersion {
            found: 2,
            expected: 1
        })
    ));
    assert!(matches!(
        parse_with(|h| h.header_len = 1856),
        Err(ParseError::HeaderLen { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.total_len += 64),
        Err(ParseError::TotalLen { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.flags = 8),
        Err(ParseError::UnknownFlags { unknown: 8, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.reserved = 1),
        Err(ParseError::Reserved { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.n_tensors = 17),
        Err(ParseError::TooManyTensors { count: 17, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.flags = Flags::END_OF_STREAM.0),
        Err(ParseError::TensorsInControlMessage { .. })
    ));
}

#[test]
fn bad_failure_reasons_are_rejected() {
    let failed = |f: &dyn Fn(&mut MessageHeader)| {
        let l = MessageLayout::control();
        let mut buf = AlignedBuf::zeroed(l.total_len()).unwrap();
        l.write(&FrameMeta::failed(0, 0, "ok"), &mut buf[..])
            .unwrap();
        let mut h = header(&buf);
        f(&mut h);
        h.write_to(&mut buf);
        MessageView::parse(&buf).map(|_| ())
    };
    assert!(failed(&|_| {}).is_ok());
    assert!(matches!(
        failed(&|h| h.reason_len = 201),
        Err(ParseError::BadReason { .. })
    ));
    assert!(matches!(
        failed(&|h| h.reason[0] = 0xff),
        Err(ParseError::BadReason {
            problem: "not UTF-8",
            ..
        })
    ));
    assert!(matches!(
        failed(&|h| h.reason[150] = b'x'),
        Err(ParseError::BadReason { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.reason_len = 1),
        Err(ParseError::BadReason { .. })
    ));
}

#[test]
fn bad_tensor_names_are_rejected() {
    assert!(matches!(
        parse_with(|h| h.tensors[0].name = [0; 32]),
        Err(ParseError::BadName { slot: 0, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[1].name = [b'a'; 32]),
        Err(ParseError::BadName { slot: 1, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].name[0] = 0xc3),
        Err(ParseError::BadName {
            slot: 0,
            problem: "is not UTF-8"
        })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].name[10] = b'z'),
        Err(ParseError::BadName { slot: 0, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[2].name = h.tensors[0].name),
        Err(ParseError::DuplicateName {
            first: 0,
            second: 2,
            ..
        })
    ));
}

#[test]
fn bad_dtype_shape_and_length_are_rejected() {
    assert!(matches!(
        parse_with(|h| h.tensors[0].dtype = 0),
        Err(ParseError::UnknownDType { code: 0, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].dtype = 99),
        Err(ParseError::UnknownDType { code: 99, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].ndim = 7),
        Err(ParseError::TooManyDims { ndim: 7, .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].shape[4] = 1),
        Err(ParseError::NonZeroUnused { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].reserved[0] = 1),
        Err(ParseError::NonZeroUnused { .. })
    ));
    // Shape product x dtype size vs byte length: [2,3] f32 = 24, say [2,4].
    assert!(matches!(
        parse_with(|h| h.tensors[0].shape[1] = 4),
        Err(ParseError::LenMismatch {
            expected: 32,
            found: 24,
            ..
        })
    ));
    // Same bytes claimed as f64: 6 x 8 = 48 != 24.
    assert!(matches!(
        parse_with(|h| h.tensors[0].dtype = DType::F64.code()),
        Err(ParseError::LenMismatch { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].shape[0] = u64::MAX / 2),
        Err(ParseError::ShapeOverflow { .. })
    ));
}

#[test]
fn bad_offsets_are_rejected() {
    assert!(matches!(
        parse_with(|h| h.tensors[0].offset += 8),
        Err(ParseError::MisalignedOffset { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].offset = 0),
        Err(ParseError::OutOfBounds { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[0].offset = 1856),
        Err(ParseError::OutOfBounds { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[2].offset = 2048 + 64),
        Err(ParseError::OutOfBounds { .. })
    ));
    assert!(matches!(
        parse_with(|h| h.tensors[2].offset = u64::MAX - 63),
        Err(ParseError::OutOfBounds { .. })
    ));
    // mask (1984..1988) moved onto img (1920..1944).
    assert!(matches!(
        parse_with(|h| h.tensors[1].offset = 1920),
        Err(ParseError::Overlap { .. })
    ));
    // An unused slot that is not zero.
    assert!(matches!(
        parse_with(|h| h.tensors[5].len = 1),
        Err(ParseError::NonZeroUnused { slot: 5, .. })
    ));
}

#[test]
fn bool_bytes_other_than_0_and_1_are_rejected() {
    let mut buf = sample();
    buf[1984 + 2] = 2;
    assert!(matches!(
        MessageView::parse(&buf),
        Err(ParseError::InvalidBool {
            index: 2,
            value: 2,
            ..
        })
    ));
}

#[test]
fn mutated_messages_never_panic() {
    // Deterministic smoke fuzz: flip 1-4 random bytes (mostly in the header) of a valid
    // message, or cut it; the parser must return Ok or Err, and on Ok stay in bounds.
    let base = sample();
    let mut x: u64 = 0x1234_5678_9abc_def1;
    let mut rand = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut buf = AlignedBuf::zeroed(base.len()).unwrap();
    let mut accepted = 0;
    for i in 0..20_000 {
        buf.copy_from_slice(&base);
        let n = 1 + rand() % 4;
        for _ in 0..n {
            let at = if rand() % 8 == 0 {
                rand() as usize % base.len()
            } else {
                rand() as usize % HEADER_LEN
            };
            buf[at] = rand() as u8;
        }
        let cut = if i % 16 == 0 {
            rand() as usize % base.len()
        } else {
            base.len()
        };
        if let Ok(v) = MessageView::parse(&buf[..cut]) {
            accepted += 1;
            for t in v.tensors() {
                assert!(t.bytes().len() as u64 == t.numel() * t.dtype().size() as u64);
            }
        }
    }
    // Mutations of tensor bytes and of unused reason bytes are legal; most others are not.
    assert!(accepted > 0 && accepted < 20_000, "{accepted}");
}
