//! The binary as a user installs it: copied out of the build tree (as `cargo install` does)
//! and run from a folder that is not the repository. The shipped model and the default
//! `pipeline.toml` come from the binary itself; the relative paths of a given
//! `pipeline.toml` are relative to that file, not to the working folder.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary copied to `<tmp>/bin/proood`, run from `<tmp>/elsewhere` with its model cache
/// under `<tmp>/cache`.
struct Installed {
    tmp: tempfile::TempDir,
}

impl Installed {
    fn new() -> Installed {
        let tmp = tempfile::tempdir().expect("temp dir");
        for d in ["bin", "elsewhere", "cache"] {
            std::fs::create_dir(tmp.path().join(d)).expect("create folder");
        }
        std::fs::copy(env!("CARGO_BIN_EXE_proood"), tmp.path().join("bin/proood"))
            .expect("copy the binary");
        Installed { tmp }
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.tmp.path().join(rel)
    }

    fn run(&self, args: &[&str]) -> Output {
        let out = Command::new(self.path("bin/proood"))
            .args(args)
            .current_dir(self.path("elsewhere"))
            .env("PROOOD_CACHE", self.path("cache"))
            .env_remove("XDG_CACHE_HOME")
            // libtorch is found through the binary's run path, as for `cargo install`.
            .env_remove("LD_LIBRARY_PATH")
            .output()
            .expect("spawn the copied proood");
        assert!(
            out.status.success(),
            "proood {} failed ({}):\n{}\n{}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }
}

fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("report.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", out.join("report.json").display()));
    serde_json::from_str(&text).expect("report.json is JSON")
}

#[test]
fn a_copied_binary_runs_the_shipped_model_from_any_folder_and_reads_paths_relative_to_its_pipeline_toml()
 {
    let b = Installed::new();
    let data = b.path("data");
    b.run(&[
        "synth",
        "--out",
        data.to_str().unwrap(),
        "--sequences",
        "07",
        "--ood-sequences",
        "07",
        "--frames",
        "1",
    ]);

    // No pipeline.toml, no --model: the built-in defaults and the shipped checkpoint.
    let out = b.path("out-default");
    b.run(&[
        "run",
        "--data",
        data.to_str().unwrap(),
        "--sequences",
        "07",
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = report(&out);
    assert_eq!(r["run"]["model"], "tiny (shipped)");
    assert_eq!(r["run"]["frames_written"], 1);
    assert!(out.join("sequences/07/predictions/000000.label").is_file());
    assert!(out.join("sequences/07/ood/000000.npy").is_file());
    let cached: Vec<_> = std::fs::read_dir(b.path("cache/models"))
        .expect("the shipped model's cache folder")
        .collect();
    assert_eq!(cached.len(), 1, "one cached copy of the shipped checkpoint");
    let shipped_default = b.run(&["run", "--print-config"]);
    assert!(
        String::from_utf8_lossy(&shipped_default.stdout).contains("[stages.depth]"),
        "the default pipeline.toml is built in"
    );

    // A pipeline.toml in another folder, with every path relative to itself.
    let cfg = b.path("config");
    std::fs::create_dir_all(cfg.join("weights")).unwrap();
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/tiny.safetensors"),
        cfg.join("weights/tiny.safetensors"),
    )
    .unwrap();
    std::fs::write(
        cfg.join("pipeline.toml"),
        "[run]\nout = \"../out-config\"\ntransport = \"sequential\"\n\n[dataset]\npath = \"../data\"\nsequences = [\"07\"]\n\n[model]\ncheckpoint = \"weights/tiny.safetensors\"\n",
    )
    .unwrap();
    b.run(&["run", "../config/pipeline.toml"]);
    let r = report(&b.path("out-config"));
    assert_eq!(r["run"]["frames_written"], 1);
    let model = r["run"]["model"].as_str().unwrap_or_default();
    assert!(
        model.ends_with("config/weights/tiny.safetensors"),
        "the checkpoint named relative to pipeline.toml: {model}"
    );
    // Same model, same frame: the same bytes as the default run.
    for f in ["predictions/000000.label", "ood/000000.npy"] {
        let a = std::fs::read(out.join("sequences/07").join(f)).unwrap();
        let c = std::fs::read(b.path("out-config/sequences/07").join(f)).unwrap();
        assert!(
            a == c,
            "{f} differs between the shipped model and its copy named in pipeline.toml"
        );
    }
}
