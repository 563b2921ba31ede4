//! Fuzz target: `pipeline.toml` text into its typed sections (`PipelineFile`, unknown keys
//! rejected): never a panic, and a file that parses serialises back to TOML that parses to
//! the same sections. The module is `crates/config/src/file.rs` itself, included by path
//! (the config crate needs libtorch, which a fuzz build should not).
#![no_main]

#[allow(dead_code)]
#[path = "../../crates/config/src/file.rs"]
mod file;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(parsed) = toml::from_str::<file::PipelineFile>(text) else { return };
    let Ok(again) = toml::to_string(&parsed) else { return };
    let back: file::PipelineFile = toml::from_str(&again).expect("written pipeline.toml parses");
    assert_eq!(format!("{back:?}"), format!("{parsed:?}"), "round trip");
});
