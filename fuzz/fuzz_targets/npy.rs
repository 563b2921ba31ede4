//! Fuzz target: `.npy` headers and bodies (`NpyFile::from_bytes`, the same checks as a
//! mapped file), then every conversion the readers use: to f32, to label ids (u8), and as
//! a depth map. Never a panic; a parsed file's body has exactly shape x itemsize bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::depth::depth_from_npy;
use proood_formats::npy::NpyFile;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(f) = NpyFile::from_bytes(data.to_vec(), Path::new("fuzz/000000.npy")) else { return };
    let numel: usize = f.shape().iter().product();
    assert_eq!(f.len(), numel);
    assert_eq!(f.data_bytes().len(), numel * f.dtype().size());
    let _ = f.to_f32();
    let _ = f.to_labels_u8();
    if f.shape().len() == 2 {
        let _ = depth_from_npy(&f, None);
        let _ = depth_from_npy(&f, Some((f.shape()[1] as u32, f.shape()[0] as u32)));
    }
});
