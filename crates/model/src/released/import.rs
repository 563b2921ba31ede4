//! `proood model import`'s checks and conversion: a released (mmcv) checkpoint, read into a
//! plain safetensors file by `read_pth.py` (torch.load with `weights_only=True`, run by the
//! command with the project's Python), becomes this product's checkpoint of the released
//! network ([`super::checkpoint`]).
//!
//! Strict: every tensor the inference forward reads must be there with its dtype and shape;
//! every key the released checkpoints store but no forward reads ([`super::unused_keys`]) must
//! be there with its shape too, and each batch norm's `num_batches_tracked` counter; any other
//! key is unexpected. All problems are listed by name with both shapes, and nothing is written
//! then. The converted file keeps the inference tensors only, under their released names.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use tch::Kind;

use super::checkpoint::{KEY_SOURCE_FILE, KEY_SOURCE_META, KEY_SOURCE_SHA256, Source};
use super::config::ReleasedConfig;
use super::unused_keys::{UNUSED, shape};
use crate::checkpoint::{
    FORMAT, KEY_CONFIG, KEY_FORMAT, KEY_NETWORK, NETWORK_RELEASED_SGN, Stored, read_file,
    write_file,
};
use crate::error::{ModelError, Result};

/// One tensor the network expects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExpectedTensor {
    /// Its released key.
    pub name: String,
    /// Its dtype.
    pub kind: Kind,
    /// Its shape.
    pub shape: Vec<i64>,
}

/// What an import kept and left out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportSummary {
    /// Tensors written (those the inference forward reads).
    pub kept: usize,
    /// Stored-but-unused tensors checked and left out.
    pub unused: usize,
    /// `num_batches_tracked` counters checked and left out.
    pub counters: usize,
    /// Values in the written tensors.
    pub values: i64,
}

/// The most problems listed by name; the rest are counted.
const MAX_LISTED: usize = 40;

fn describe(kind: Kind, shape: &[i64]) -> String {
    format!(
        "{} {shape:?}",
        match kind {
            Kind::Float => "float32",
            Kind::Int64 => "int64",
            Kind::Bool => "bool",
            k => return format!("{k:?} {shape:?}"),
        }
    )
}

/// Checks `raw` (the released checkpoint as written by `read_pth.py`) against the network of
/// `config`, whose inference tensors are `inference`, and writes the converted checkpoint to
/// `out` (atomically; nothing when any check fails). `source` says where `raw` came from.
pub fn import(
    raw: &Path,
    config: &ReleasedConfig,
    inference: &[ExpectedTensor],
    source: &Source,
    out: &Path,
) -> Result<ImportSummary> {
    let (meta, tensors) = read_file(raw)?;
    let k = config.num_classes;
    let mut expected: BTreeMap<String, (Kind, Vec<i64>, bool)> = BTreeMap::new();
    for t in inference {
        expected.insert(t.name.clone(), (t.kind, t.shape.clone(), true));
    }
    for (name, dims) in UNUSED {
        expected.insert((*name).to_owned(), (Kind::Float, shape(dims, k), false));
    }
    let norms: Vec<String> = expected
        .keys()
        .filter_map(|n| n.strip_suffix(".running_mean").map(str::to_owned))
        .collect();
    for base in norms {
        expected.insert(
            format!("{base}.num_batches_tracked"),
            (Kind::Int64, Vec::new(), false),
        );
    }
    let mut problems = Vec::new();
    for (name, (kind, shape, _)) in &expected {
        match tensors.get(name) {
            None => problems.push(format!("missing: {name} ({})", describe(*kind, shape))),
            Some(st) if st.kind != *kind || st.shape != *shape => problems.push(format!(
                "mis-shaped: {name}: the file has {}, {} needs {}",
                describe(st.kind, &st.shape),
                config.name,
                describe(*kind, shape)
            )),
            Some(_) => {}
        }
    }
    let known: BTreeSet<&String> = expected.keys().collect();
    for (name, st) in &tensors {
        if !known.contains(name) {
            problems.push(format!(
                "unexpected: {name} ({})",
                describe(st.kind, &st.shape)
            ));
        }
    }
    if !problems.is_empty() {
        let total = problems.len();
        // Mis-shaped first, then unexpected, then missing (stable within each).
        problems.sort_by_key(|p| {
            if p.starts_with("mis-shaped") {
                0
            } else if p.starts_with("unexpected") {
                1
            } else {
                2
            }
        });
        if let Some(hint) = class_hint(&tensors, config) {
            problems.insert(0, hint);
        }
        if let Some(foreign) = foreign_hint(&tensors, inference, config) {
            problems.insert(0, foreign);
        }
        if total > MAX_LISTED {
            problems.truncate(MAX_LISTED);
            problems.push(format!("... and {} more", total - MAX_LISTED));
        }
        return Err(ModelError::Import {
            path: source_path(raw, source),
            config: config.name.clone(),
            problems,
        });
    }
    let kept: Vec<(String, Stored)> = expected
        .iter()
        .filter(|(_, (_, _, used))| *used)
        .map(|(n, _)| (n.clone(), tensors[n].clone()))
        .collect();
    let values = kept
        .iter()
        .map(|(_, s)| s.shape.iter().product::<i64>())
        .sum();
    let mut out_meta = HashMap::new();
    out_meta.insert(KEY_FORMAT.to_owned(), FORMAT.to_owned());
    out_meta.insert(KEY_NETWORK.to_owned(), NETWORK_RELEASED_SGN.to_owned());
    out_meta.insert(KEY_CONFIG.to_owned(), config.to_json());
    out_meta.insert(KEY_SOURCE_FILE.to_owned(), source.file.clone());
    out_meta.insert(KEY_SOURCE_SHA256.to_owned(), source.sha256.clone());
    out_meta.insert(
        KEY_SOURCE_META.to_owned(),
        meta.get(KEY_SOURCE_META)
            .cloned()
            .unwrap_or_else(|| source.meta.clone()),
    );
    write_file(out, &kept, out_meta)?;
    let unused = UNUSED.len();
    Ok(ImportSummary {
        kept: kept.len(),
        unused,
        counters: expected.len() - kept.len() - unused,
        values,
    })
}

/// The released file's name for errors (the raw file is a temporary conversion of it).
fn source_path(raw: &Path, source: &Source) -> std::path::PathBuf {
    if source.file.is_empty() {
        raw.to_path_buf()
    } else {
        source.file.clone().into()
    }
}

/// When fewer than half of the tensors the network reads are in the file: it is another
/// network's checkpoint; its first keys say which.
fn foreign_hint(
    tensors: &BTreeMap<String, Stored>,
    inference: &[ExpectedTensor],
    config: &ReleasedConfig,
) -> Option<String> {
    let found = inference
        .iter()
        .filter(|t| tensors.contains_key(&t.name))
        .count();
    if 2 * found >= inference.len() {
        return None;
    }
    let first: Vec<&str> = tensors.keys().take(4).map(String::as_str).collect();
    Some(format!(
        "not a released ProOOD-SGN checkpoint: {found} of the {} tensors {} reads are in the file (its keys begin {})",
        inference.len(),
        config.name,
        first.join(", ")
    ))
}

/// When the file's SSC header has another class count than `config`: which preset fits.
fn class_hint(tensors: &BTreeMap<String, Stored>, config: &ReleasedConfig) -> Option<String> {
    let header = tensors.get(HEADER_WEIGHT)?;
    let k = *header.shape.first()?;
    if k == config.num_classes {
        return None;
    }
    let fits: Vec<&str> = ReleasedConfig::PRESETS
        .iter()
        .copied()
        .filter(|p| !p.ends_with("-small"))
        .filter(|p| ReleasedConfig::preset(p).is_ok_and(|c| c.num_classes == k))
        .collect();
    Some(format!(
        "the file's SSC header has {k} classes, {} has {}{}",
        config.name,
        config.num_classes,
        if fits.is_empty() {
            String::new()
        } else {
            format!(": import it with --config {}", fits.join(" or "))
        }
    ))
}

/// The released SSC header's weight: its first dimension is the class count.
const HEADER_WEIGHT: &str = "pts_bbox_head.ssc_header.mlp_head.1.weight";

/// The full-size preset whose class count equals that of the SSC header in `raw` (the
/// converted released checkpoint): `proood-sgn` (20 classes, SemanticKITTI) or
/// `proood-sgn-kitti360` (19). Reads the safetensors header only.
pub fn preset_of_raw(raw: &Path) -> Result<ReleasedConfig> {
    use std::io::Read;
    let err = |m: String| crate::checkpoint::ck_err(raw, m);
    let mut f = std::fs::File::open(raw).map_err(|e| err(format!("cannot read: {e}")))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| err(format!("not a safetensors file: {e}")))?;
    let n = u64::from_le_bytes(len);
    if n > 100 << 20 {
        return Err(err(format!("not a safetensors file: a {n}-byte header")));
    }
    let mut head = vec![0u8; n as usize];
    f.read_exact(&mut head)
        .map_err(|e| err(format!("not a safetensors file: {e}")))?;
    let json: serde_json::Value =
        serde_json::from_slice(&head).map_err(|e| err(format!("not a safetensors file: {e}")))?;
    let k = json
        .get(HEADER_WEIGHT)
        .and_then(|t| t.get("shape"))
        .and_then(|s| s.get(0))
        .and_then(serde_json::Value::as_i64)
        .ok_or_else(|| err(format!("no `{HEADER_WEIGHT}`: not a released ProOOD-SGN checkpoint (name a preset with --config to see every missing key)")))?;
    for name in ReleasedConfig::PRESETS
        .iter()
        .filter(|p| !p.ends_with("-small"))
    {
        let c = ReleasedConfig::preset(name)?;
        if c.num_classes == k {
            return Ok(c);
        }
    }
    Err(err(format!(
        "the SSC header has {k} classes; the released presets have 20 (proood-sgn) and 19 (proood-sgn-kitti360)"
    )))
}
