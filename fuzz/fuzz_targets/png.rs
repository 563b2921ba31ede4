//! Fuzz target: PNG input of the decode path (`decode_png`, which `proood infer` and the
//! decode stage use for every camera image). Never a panic, and no unbounded allocation (a
//! header may claim any size); a decoded image has width x height pixels and encodes back
//! to a PNG that decodes to the same pixels.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::image::{decode_png, encode_png};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(img) = decode_png(data, Path::new("fuzz/000000.png")) else { return };
    assert_eq!(img.data.len(), img.width as usize * img.height as usize * 3);
    if let Ok(bytes) = encode_png(&img) {
        let back = decode_png(&bytes, Path::new("fuzz/encoded.png")).expect("an encoded PNG decodes");
        assert_eq!((back.width, back.height), (img.width, img.height));
        assert!(back.data == img.data, "encode / decode round trip");
    }
});
