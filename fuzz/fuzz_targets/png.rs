//! Fuzz target: PNG input of the decode path (`decode_png`, which `proood infer` and the
//! decode stage use for every camera image). Never a panic, and no unbounded allocation (a
//! header may claim any size); a decoded image has width x height pixels, and one of up to
//! `ROUND_TRIP_PIXELS` encodes back to a PNG that decodes to the same pixels (the encoder
//! is the same code at any size, and encoding large images took half of all fuzzing time).
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::image::{decode_png, encode_png};
use std::path::Path;

/// The largest image whose encode / decode round trip is checked.
const ROUND_TRIP_PIXELS: usize = 1 << 16;

fuzz_target!(|data: &[u8]| {
    let Ok(img) = decode_png(data, Path::new("fuzz/000000.png")) else { return };
    let pixels = img.width as usize * img.height as usize;
    assert_eq!(img.data.len(), pixels * 3);
    if pixels > ROUND_TRIP_PIXELS {
        return;
    }
    if let Ok(bytes) = encode_png(&img) {
        let back = decode_png(&bytes, Path::new("fuzz/encoded.png")).expect("an encoded PNG decodes");
        assert_eq!((back.width, back.height), (img.width, img.height));
        assert!(back.data == img.data, "encode / decode round trip");
    }
});
