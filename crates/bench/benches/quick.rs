//! `cargo bench -p proood-bench`: the in-process sections of `proood bench` at `--quick`
//! sizes (metrics against the straightforward evaluation, the model parts, the memcpy and
//! sequential pass-through baselines), printed as the Markdown table. The sections that
//! start stage processes need the `proood` binary: use `proood bench` for those.

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let work = std::env::temp_dir().join(format!("proood-cargo-bench-{}", std::process::id()));
    let ctx = proood_bench::Ctx {
        exe: PathBuf::from("proood"),
        work: work.clone(),
        quick: true,
        full: false,
        model: root.join("models/tiny.safetensors"),
        passthrough: proood_bench::passthrough::PassthroughSpec {
            stages: 3,
            frame_mib: 16,
            frames: 200,
        },
    };
    let sections = vec!["metrics".to_owned(), "model".to_owned()];
    match proood_bench::run(&ctx, &sections, &mut |s| eprintln!("cargo bench: {s}")) {
        Ok(r) => println!("{}", r.to_markdown()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
    for (mib, copies) in [(1usize, 64usize), (16, 16), (128, 4)] {
        let (gbs, s) = proood_bench::transport::memcpy(mib << 20, copies);
        println!(
            "memcpy {mib} MiB: {gbs:.1} GB/s, {:.3} ms per copy",
            s * 1e3
        );
    }
    println!(
        "sequential pass-through touches, 3 stages, 16 MiB: {:.1} frames/s",
        proood_bench::passthrough::sequential_fps(3, 16 << 20, 16)
    );
    let _ = std::fs::remove_dir_all(work);
}
