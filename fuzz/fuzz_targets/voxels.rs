//! Fuzz target: voxel files of any size against any grid (`parse_bits` for `.bin` /
//! `.invalid` / `.occluded`, `parse_label` for `.label`): the first 4 bytes pick the voxel
//! count (up to 2^20), the rest is the file. A wrong size is an error naming the expected
//! and found byte counts, never a panic; a right size parses, and packs back to the same
//! bytes (padding bits aside).
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::voxels::{pack_bits, parse_bits, parse_label};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let n = (u32::from_le_bytes([data[0], data[1], data[2], data[3]]) & 0xF_FFFF) as usize;
    let file = &data[4..];
    let path = Path::new("fuzz/000000.bin");
    match parse_bits(file, n, path) {
        Ok(bits) => {
            assert_eq!(file.len(), n.div_ceil(8));
            assert_eq!(bits.len(), n);
            let packed = pack_bits(&bits);
            assert_eq!(packed.len(), file.len());
            for (i, (a, b)) in packed.iter().zip(file).enumerate() {
                // The last byte's unused low bits are padding.
                let used = if (i + 1) * 8 > n { 0xFFu8 << ((i + 1) * 8 - n) } else { 0xFF };
                assert_eq!(a & used, b & used, "byte {i}");
            }
        }
        Err(e) => {
            assert_ne!(file.len(), n.div_ceil(8));
            assert!(e.to_string().contains(&format!("found {}", file.len())), "{e}");
        }
    }
    match parse_label(file, n, Path::new("fuzz/000000.label")) {
        Ok(ids) => assert_eq!((ids.len(), file.len()), (n, 2 * n)),
        Err(e) => assert!(e.to_string().contains("000000.label"), "{e}"),
    }
});
