//! What ships inside the `proood` binary, so that an installed or copied binary runs with no
//! repository beside it: the shipped `tiny` checkpoint (used when no checkpoint is given) and
//! the default `pipeline.toml` (`proood run --print-config` shows it).
//!
//! The checkpoint is written once to the cache (`$PROOOD_CACHE`, else
//! `$XDG_CACHE_HOME/proood`, else `~/.cache/proood`) under a name holding its SHA-256, and read
//! from there like any checkpoint: the model stages map the file, and the run's fingerprint
//! and MCAP metadata name a real path.

use std::path::{Path, PathBuf};

use sha2::Digest;

use crate::error::ConfigError;

/// The shipped checkpoint's bytes (`models/tiny.safetensors`).
pub const TINY_CHECKPOINT: &[u8] = include_bytes!("../../../models/tiny.safetensors");

/// The default `pipeline.toml`, as in the repository.
pub const DEFAULT_PIPELINE_TOML: &str = include_str!("../../../pipeline.toml");

/// How the shipped checkpoint is named in reports.
pub const TINY_DISPLAY: &str = "tiny (shipped)";

/// The folder the shipped checkpoint is written to.
pub fn cache_dir(env: &dyn Fn(&str) -> Option<String>) -> Option<PathBuf> {
    if let Some(d) = env("PROOOD_CACHE").filter(|d| !d.is_empty()) {
        return Some(PathBuf::from(d));
    }
    if let Some(d) = env("XDG_CACHE_HOME").filter(|d| !d.is_empty()) {
        return Some(Path::new(&d).join("proood"));
    }
    env("HOME")
        .filter(|d| !d.is_empty())
        .map(|h| Path::new(&h).join(".cache").join("proood"))
}

/// The shipped checkpoint as a file: `<cache>/models/tiny-<sha256 prefix>.safetensors`,
/// written (atomically) on first use.
pub fn tiny_checkpoint(env: &dyn Fn(&str) -> Option<String>) -> Result<PathBuf, ConfigError> {
    let dir = cache_dir(env).ok_or_else(|| {
        ConfigError::key("defaults: ", "model.checkpoint", TINY_DISPLAY, "no cache folder to write the shipped checkpoint to (neither PROOOD_CACHE, XDG_CACHE_HOME nor HOME is set)", "set PROOOD_CACHE to a writable folder, or give --model FILE")
    })?;
    let digest: String = sha2::Sha256::digest(TINY_CHECKPOINT)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let path = dir
        .join("models")
        .join(format!("tiny-{}.safetensors", &digest[..16]));
    if std::fs::metadata(&path)
        .map(|m| m.len() == TINY_CHECKPOINT.len() as u64)
        .unwrap_or(false)
    {
        return Ok(path);
    }
    let parent = path.parent().unwrap_or(&dir).to_owned();
    std::fs::create_dir_all(&parent).map_err(|e| ConfigError::Io {
        path: parent.clone(),
        source: e,
    })?;
    proood_formats::atomic::write_bytes(&path, TINY_CHECKPOINT)?;
    Ok(path)
}
