//! Fuzz target: `calib.txt` text (`Calib::parse`). Never a panic; a parsed calibration
//! written back (`to_text`) parses to the same matrices.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::calib::Calib;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let path = Path::new("fuzz/calib.txt");
    if let Ok(c) = Calib::parse(text, path) {
        let again = Calib::parse(&c.to_text(), path).expect("a written calibration parses");
        // NaN never equals itself: compare the text forms.
        assert_eq!(again.to_text(), c.to_text(), "to_text / parse round trip");
        let _ = c.cam2_from_velo();
        let _ = c.scaled_to((1226, 370), (613, 185));
    }
});
