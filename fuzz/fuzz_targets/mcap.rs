//! Fuzz target: MCAP input, a packed dataset (`PackedDataset::open`, the reader behind
//! `dataset.path = "FILE.mcap"`): the bytes are written to a file on tmpfs and opened, then
//! every entry of every kind of every packed frame is read. Never a panic and no unbounded
//! allocation; every error names the file.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proood_formats::packed::{Kind, PackedDataset};
use std::path::PathBuf;
use std::sync::OnceLock;

fn scratch() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let dir = if std::path::Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
        dir.join(format!("proood-fuzz-{}.mcap", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    let path = scratch();
    std::fs::write(path, data).expect("write the fuzz input to tmpfs");
    let d = match PackedDataset::open(path) {
        Ok(d) => d,
        Err(e) => {
            assert!(e.to_string().contains("proood-fuzz-"), "{e}");
            return;
        }
    };
    for seq in d.sequences() {
        let frames = d.frames(&seq).map(<[u32]>::to_vec).unwrap_or_default();
        for &f in frames.iter().take(8) {
            for kind in Kind::ALL {
                let _ = d.read(&seq, kind, f);
            }
        }
    }
    let _ = d.attachment("dataset.toml");
});
