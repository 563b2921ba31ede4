//! Checkpoints of the released ProOOD-SGN network as this product stores them: a safetensors
//! file written by `proood model import` (see [`super::import`]) holding exactly the tensors the
//! inference forward reads, under their released names, with metadata `proood.format` =
//! `proood-model/1`, `proood.network` = `released-sgn`, `proood.config` = the
//! [`ReleasedConfig`] as JSON, and where it came from (`proood.source.file`,
//! `proood.source.sha256`, `proood.source.meta`: the released checkpoint's own `meta`, its
//! training config text included).
//!
//! Each part is loaded alone ([`ReleasedCheckpoint::build`]): every variable the part builds
//! must be in the file with its dtype and shape, and every tensor of the file under the part's
//! key prefixes must be one of its variables; a difference is an error naming the tensors.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use tch::{Device, Tensor, nn};

use super::config::ReleasedConfig;
use crate::checkpoint::{
    FORMAT, KEY_CONFIG, KEY_FORMAT, KEY_NETWORK, NETWORK_RELEASED_SGN, Stored, ck_err, copy_strict,
    read_file,
};
use crate::error::Result;

/// Metadata key: the released checkpoint's file name.
pub const KEY_SOURCE_FILE: &str = "proood.source.file";
/// Metadata key: the released checkpoint's SHA-256.
pub const KEY_SOURCE_SHA256: &str = "proood.source.sha256";
/// Metadata key: the released checkpoint's `meta` (JSON).
pub const KEY_SOURCE_META: &str = "proood.source.meta";

/// The key prefixes of each part.
pub mod prefixes {
    /// The lift part: image branch, view transform's bottleneck, depth branch.
    pub const LIFT: &[&str] = &[
        "img_backbone.",
        "img_neck.",
        "pts_bbox_head.bottleneck.",
        "pts_bbox_head.pts_header.",
    ];
    /// The refine part: SGB, the prior MLP, the auxiliary head, the prototype modules (tail
    /// mining's gate reads the output module's state).
    pub const REFINE: &[&str] = &[
        "pts_bbox_head.sgb.",
        "pts_bbox_head.mlp_prior.",
        "pts_bbox_head.aux_occ_head.",
        "pts_bbox_head.input_prototype_module.",
        "pts_bbox_head.tail_voxel_selector.",
        "pts_bbox_head.output_prototype_module.",
    ];
    /// The backbone part: SDB and the SSC header.
    pub const BACKBONE: &[&str] = &["pts_bbox_head.sdb.", "pts_bbox_head.ssc_header."];
    /// What the score stage reads: the output prototypes.
    pub const SCORING: &[&str] = &["pts_bbox_head.output_prototype_module."];
    /// The SSC header alone (the score stage runs it where its logits are consumed).
    pub const HEADER: &[&str] = &["pts_bbox_head.ssc_header."];
}

/// Where an imported checkpoint came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Source {
    /// The released file's name.
    pub file: String,
    /// Its SHA-256 (hex).
    pub sha256: String,
    /// Its `meta` as JSON (the training config text and versions).
    pub meta: String,
}

/// An imported released checkpoint read into memory.
pub struct ReleasedCheckpoint {
    path: PathBuf,
    config: ReleasedConfig,
    source: Source,
    tensors: BTreeMap<String, Stored>,
}

impl std::fmt::Debug for ReleasedCheckpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReleasedCheckpoint")
            .field("path", &self.path)
            .field("config", &self.config.name)
            .field("tensors", &self.tensors.len())
            .finish()
    }
}

/// A part built on its own var store and loaded (the store must outlive the part's use).
#[derive(Debug)]
pub struct LoadedReleased<P> {
    /// The variables.
    pub vs: nn::VarStore,
    /// The part.
    pub part: P,
}

impl<P> LoadedReleased<P> {
    /// The part computing in `precision`: for bf16 every float variable (weights, norms'
    /// statistics, prototype buffers) is cast in place, and the part's forward casts its
    /// inputs to the weights' kind and its outputs back to float32.
    pub fn at_precision(mut self, precision: crate::Precision) -> LoadedReleased<P> {
        match precision {
            crate::Precision::Fp32 => self.vs.float(),
            crate::Precision::Bf16 => self.vs.bfloat16(),
        }
        self
    }
}

impl<P> std::ops::Deref for LoadedReleased<P> {
    type Target = P;
    fn deref(&self) -> &P {
        &self.part
    }
}

/// Whether the metadata of a safetensors file says it holds the released network.
pub fn is_released(meta: &HashMap<String, String>) -> bool {
    meta.get(KEY_NETWORK)
        .is_some_and(|n| n == NETWORK_RELEASED_SGN)
}

impl ReleasedCheckpoint {
    /// Reads an imported checkpoint.
    pub fn read(path: impl AsRef<Path>) -> Result<ReleasedCheckpoint> {
        let path = path.as_ref();
        let (kv, tensors) = read_file(path)?;
        ReleasedCheckpoint::from_parts(path, kv, tensors)
    }

    /// A checkpoint of a file already read.
    pub(crate) fn from_parts(
        path: &Path,
        kv: HashMap<String, String>,
        tensors: BTreeMap<String, Stored>,
    ) -> Result<ReleasedCheckpoint> {
        if kv.get(KEY_FORMAT).map(String::as_str) != Some(FORMAT) {
            return Err(ck_err(
                path,
                format!(
                    "no `{KEY_FORMAT}` = `{FORMAT}` metadata: not a proood model checkpoint (a released .pth is imported with `proood model import`)"
                ),
            ));
        }
        if !is_released(&kv) {
            return Err(ck_err(
                path,
                format!(
                    "`{KEY_NETWORK}` is not `{NETWORK_RELEASED_SGN}`: not an imported released checkpoint"
                ),
            ));
        }
        let json = kv
            .get(KEY_CONFIG)
            .ok_or_else(|| ck_err(path, format!("no `{KEY_CONFIG}` metadata")))?;
        let config = ReleasedConfig::from_json(json)
            .map_err(|e| ck_err(path, format!("stored config: {e}")))?;
        let get = |k: &str| kv.get(k).cloned().unwrap_or_default();
        let source = Source {
            file: get(KEY_SOURCE_FILE),
            sha256: get(KEY_SOURCE_SHA256),
            meta: get(KEY_SOURCE_META),
        };
        Ok(ReleasedCheckpoint {
            path: path.to_path_buf(),
            config,
            source,
            tensors,
        })
    }

    /// The stored configuration.
    pub fn config(&self) -> &ReleasedConfig {
        &self.config
    }

    /// Where it came from.
    pub fn source(&self) -> &Source {
        &self.source
    }

    /// The file it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Names, kinds and shapes of the stored tensors.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, tch::Kind, &[i64])> {
        self.tensors
            .iter()
            .map(|(n, s)| (n.as_str(), s.kind, s.shape.as_slice()))
    }

    /// One stored tensor on `device`.
    pub fn tensor(&self, name: &str, device: Device) -> Result<Tensor> {
        let st = self
            .tensors
            .get(name)
            .ok_or_else(|| ck_err(&self.path, format!("no tensor `{name}`")))?;
        Ok(st.to_tensor()?.to_device(device))
    }

    /// Builds a part on a fresh var store with the stored config and loads its variables
    /// strictly (see the module docs); `prefixes` are the part's key prefixes.
    pub fn build<P>(
        &self,
        device: Device,
        prefixes: &[&str],
        build: impl FnOnce(&nn::Path, &ReleasedConfig) -> Result<P>,
    ) -> Result<LoadedReleased<P>> {
        let vs = nn::VarStore::new(device);
        let part = build(&vs.root(), &self.config)?;
        let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        let parts = prefixes
            .iter()
            .map(|p| p.trim_end_matches('.').to_owned())
            .collect();
        copy_strict(&self.path, &self.tensors, &vars, parts, |n| {
            prefixes.iter().any(|p| n.starts_with(p))
        })?;
        Ok(LoadedReleased { vs, part })
    }
}
