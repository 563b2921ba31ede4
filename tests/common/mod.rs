//! Shared helpers of the end-to-end tests: run the real `proood` binary, the reference
//! Python interpreter, temporary directories.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `proood` binary built for these tests.
pub fn proood() -> Command {
    Command::new(env!("CARGO_BIN_EXE_proood"))
}

/// Runs `proood ARGS`, panicking with its output when it fails.
pub fn run_ok(args: &[&str]) -> Output {
    let out = proood().args(args).output().expect("spawn proood");
    assert!(
        out.status.success(),
        "proood {args:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `proood ARGS` expecting failure; returns stderr.
pub fn run_err(args: &[&str]) -> String {
    let out = proood().args(args).output().expect("spawn proood");
    assert!(
        !out.status.success(),
        "proood {args:?} should have failed:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !err.contains("panicked") && !err.contains("RUST_BACKTRACE"),
        "a panic instead of an error:\n{err}"
    );
    err
}

/// The Python of the reference computations (`PROOOD_PYTHON`, set by scripts/env.sh, else
/// `python3`); it must have numpy, scipy and scikit-learn.
pub fn python() -> Command {
    Command::new(std::env::var("PROOOD_PYTHON").unwrap_or_else(|_| "python3".into()))
}

/// A script under scripts/reference.
pub fn reference_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts/reference")
        .join(name)
}

/// Runs a reference script and parses its JSON output; a missing interpreter or package
/// fails the test with the reason.
pub fn run_reference(script: &str, args: &[&Path]) -> serde_json::Value {
    let out = python()
        .arg(reference_script(script))
        .args(args)
        .output()
        .expect("spawn the reference python (set PROOOD_PYTHON)");
    assert!(
        out.status.success(),
        "{script} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("reference JSON")
}

/// Asserts two JSON numbers (or nulls) agree to `tol`.
pub fn assert_close(what: &str, a: &serde_json::Value, b: &serde_json::Value, tol: f64) {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => assert!((x - y).abs() <= tol, "{what}: {x} vs {y}"),
        _ => assert_eq!(a.is_null(), b.is_null(), "{what}: {a} vs {b}"),
    }
}
