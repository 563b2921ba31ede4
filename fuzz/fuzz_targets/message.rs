//! Fuzz target: the transport's frame message parser (`MessageView::parse`, run on every
//! received message; the module is `crates/runtime/src/message`, included by path so the
//! fuzz build does not need iceoryx2). Two modes by the first byte: raw bytes as a message;
//! or a valid message built from tensor specs drawn from the input, then corrupted at
//! input-chosen offsets (which reaches every header check past the magic). Never a panic;
//! a message that parses hands out tensors inside its bytes; an uncorrupted one
//! round-trips.
#![no_main]

#[allow(dead_code, unused_imports)]
#[path = "../../crates/runtime/src/message/mod.rs"]
mod message;

use libfuzzer_sys::fuzz_target;
use message::{DType, FrameMeta, MessageLayout, MessageView, TensorSpec};

/// A 64-byte aligned copy of `bytes` (messages must start on a 64-byte boundary).
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Block([u8; 64]);

fn aligned(len: usize) -> Vec<Block> {
    vec![Block([0; 64]); len.div_ceil(64)]
}

fn as_bytes(blocks: &mut [Block], len: usize) -> &mut [u8] {
    // SAFETY: Block is 64 plain bytes; `len` <= 64 * blocks.len().
    unsafe { std::slice::from_raw_parts_mut(blocks.as_mut_ptr().cast::<u8>(), len) }
}

fn check(bytes: &[u8]) -> bool {
    let Ok(v) = MessageView::parse(bytes) else { return false };
    let (start, end) = (bytes.as_ptr() as usize, bytes.as_ptr() as usize + bytes.len());
    for t in v.tensors() {
        let b = t.bytes();
        assert!(b.as_ptr() as usize >= start && b.as_ptr() as usize + b.len() <= end);
        assert_eq!(b.len() as u64, t.numel() * t.dtype().size() as u64);
        let _ = v.tensor(t.name());
    }
    let _ = v.failure_reason();
    true
}

const DTYPES: [DType; 4] = [DType::U8, DType::F32, DType::U16, DType::F64];

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    if mode & 1 == 0 {
        let mut blocks = aligned(rest.len());
        let bytes = as_bytes(&mut blocks, rest.len());
        bytes.copy_from_slice(rest);
        check(bytes);
        return;
    }
    // Specs: up to 4 tensors, each 3 bytes (dtype, two small dims); then (offset, value)
    // pairs of corruptions.
    let n = (mode >> 1) as usize % 5;
    if rest.len() < 3 * n {
        return;
    }
    let (spec_bytes, edits) = rest.split_at(3 * n);
    let names = ["a", "b", "c", "d"];
    let specs: Vec<TensorSpec> = spec_bytes
        .chunks_exact(3)
        .enumerate()
        .map(|(i, c)| TensorSpec::new(names[i], DTYPES[c[0] as usize % 4], &[u64::from(c[1] % 17), u64::from(c[2] % 9)]))
        .collect();
    let Ok(layout) = MessageLayout::new(&specs) else { return };
    let len = layout.total_len();
    let mut blocks = aligned(len);
    let bytes = as_bytes(&mut blocks, len);
    let meta = if n == 0 { FrameMeta::failed(1, 2, "fuzz") } else { FrameMeta::frame(1, 2) };
    if layout.write(&meta, bytes).is_err() {
        return;
    }
    if edits.is_empty() {
        assert!(check(bytes), "a written message parses");
        return;
    }
    for e in edits.chunks_exact(3) {
        let at = usize::from(u16::from_le_bytes([e[0], e[1]])) % len;
        bytes[at] = e[2];
    }
    check(bytes);
});
