//! The reference interpreter and scripts (`scripts/reference/` of the workspace). Included by
//! path from the tests of other packages too, so it depends on nothing but std.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// `$PROOOD_PYTHON`, else `python3` on PATH.
pub fn python() -> String {
    std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// The reference scripts' folder (`scripts/reference` of the workspace).
pub fn reference_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|d| d.join("scripts/reference"))
        .find(|d| d.is_dir())
        .expect("scripts/reference above the package")
}

/// Runs a reference script; a missing interpreter, package or failing script is a test failure.
pub fn run_reference(script: &str, args: &[&str]) {
    let py = python();
    let path = reference_dir().join(script);
    let out = Command::new(&py).arg(&path).args(args).output().unwrap_or_else(|e| {
        panic!("cannot run the reference interpreter `{py}` ({e}); set PROOOD_PYTHON to a python3 with numpy (source scripts/env.sh)")
    });
    assert!(
        out.status.success(),
        "reference script {} failed with {}:\n{}\n(set PROOOD_PYTHON to a python3 with numpy: source scripts/env.sh)",
        path.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs the reference interpreter with `args`; a failure is a test failure with its stderr.
pub fn run_python(args: &[&str]) {
    let py = python();
    let out = Command::new(&py)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{py}` ({e}); source scripts/env.sh"));
    assert!(
        out.status.success(),
        "`{py} {}` failed:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}
