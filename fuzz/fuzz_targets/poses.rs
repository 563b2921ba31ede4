//! Fuzz target: `poses.txt` text (`parse_poses`): never a panic, one pose per non-empty
//! line when it parses.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::poses::parse_poses;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(poses) = parse_poses(text, Path::new("fuzz/poses.txt")) {
        assert!(poses.len() <= text.lines().count());
    }
});
