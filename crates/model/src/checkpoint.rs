//! Checkpoints: one safetensors file holding every part's weights, the batch-norm statistics,
//! the prototype buffers, and the `ModelConfig` as JSON in the safetensors metadata
//! (`__metadata__`: `proood.format` = `proood-model/1`, `proood.config` = the JSON).
//!
//! Saving is atomic (a temporary file in the same directory, fsync, rename). Loading is strict
//! per selected part: every model variable under the part's prefix must be in the file with the
//! same dtype and shape, and the file may hold nothing else under that prefix (nor under an
//! unknown prefix); a file written for another config is refused with the differing fields.
//! Each part (`lift`, `refine`, `backbone`, `prototypes`) can be loaded alone, so the
//! pipeline's stages each read only their own tensors from the one file.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::backbone::Backbone;
use crate::config::ModelConfig;
use crate::error::{ModelError, Result};
use crate::heads::SscHead;
use crate::interfaces::{LiftOutput, RefineOutput};
use crate::lift::Lift;
use crate::prototypes::Prototypes;
use crate::refine::Refine;

/// Format tag stored in the metadata.
pub const FORMAT: &str = "proood-model/1";
pub(crate) const KEY_FORMAT: &str = "proood.format";
pub(crate) const KEY_CONFIG: &str = "proood.config";

/// A separately loadable part of the model (its checkpoint prefix).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Part {
    /// `lift.*`
    Lift,
    /// `refine.*`
    Refine,
    /// `backbone.*` (3D network, SSC head, tail head)
    Backbone,
    /// `prototypes.*` (buffers)
    Prototypes,
}

impl Part {
    /// All parts.
    pub const ALL: [Part; 4] = [Part::Lift, Part::Refine, Part::Backbone, Part::Prototypes];

    /// The tensor-name prefix (without the dot).
    pub fn prefix(self) -> &'static str {
        match self {
            Part::Lift => "lift",
            Part::Refine => "refine",
            Part::Backbone => "backbone",
            Part::Prototypes => "prototypes",
        }
    }

    fn of_name(name: &str) -> Option<Part> {
        let head = name.split('.').next()?;
        Part::ALL.into_iter().find(|p| p.prefix() == head)
    }
}

impl std::str::FromStr for Part {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Part> {
        Part::ALL
            .into_iter()
            .find(|p| p.prefix() == s)
            .ok_or_else(|| ModelError::Input {
                name: "part".into(),
                reason: format!("unknown part `{s}`; valid: lift, refine, backbone, prototypes"),
            })
    }
}

fn dtype_of(kind: Kind) -> Option<Dtype> {
    Some(match kind {
        Kind::Float => Dtype::F32,
        Kind::Double => Dtype::F64,
        Kind::Half => Dtype::F16,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Int64 => Dtype::I64,
        Kind::Int => Dtype::I32,
        Kind::Uint8 => Dtype::U8,
        Kind::Int8 => Dtype::I8,
        Kind::Bool => Dtype::BOOL,
        _ => return None,
    })
}

fn kind_of(dtype: Dtype) -> Option<Kind> {
    Some(match dtype {
        Dtype::F32 => Kind::Float,
        Dtype::F64 => Kind::Double,
        Dtype::F16 => Kind::Half,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::I64 => Kind::Int64,
        Dtype::I32 => Kind::Int,
        Dtype::U8 => Kind::Uint8,
        Dtype::I8 => Kind::Int8,
        Dtype::BOOL => Kind::Bool,
        _ => return None,
    })
}

struct OwnedView {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &OwnedView {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

pub(crate) fn ck_err(path: &Path, reason: impl Into<String>) -> ModelError {
    ModelError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes every variable of `vs` and `config` to `path` atomically.
pub fn save_checkpoint(path: &Path, vs: &nn::VarStore, config: &ModelConfig) -> Result<()> {
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    let mut owned = Vec::with_capacity(vars.len());
    for (name, t) in &vars {
        owned.push((name.clone(), stored_of(path, name, t)?));
    }
    let mut meta = HashMap::new();
    meta.insert(KEY_FORMAT.to_string(), FORMAT.to_string());
    meta.insert(KEY_CONFIG.to_string(), config.to_json());
    write_file(path, &owned, meta)
}

/// A tensor's bytes on the CPU, as stored.
pub(crate) fn stored_of(path: &Path, name: &str, t: &Tensor) -> Result<Stored> {
    let t = t.detach().to_device(Device::Cpu).contiguous();
    dtype_of(t.kind()).ok_or_else(|| {
        ck_err(
            path,
            format!("tensor `{name}`: dtype {:?} cannot be stored", t.kind()),
        )
    })?;
    let numel = t.numel();
    let mut data = vec![0u8; numel * t.kind().elt_size_in_bytes()];
    t.f_copy_data_u8(&mut data, numel)?;
    Ok(Stored {
        kind: t.kind(),
        shape: t.size(),
        data,
    })
}

/// Writes tensors and metadata as one safetensors file, atomically (a temporary sibling,
/// fsync, rename).
pub(crate) fn write_file(
    path: &Path,
    tensors: &[(String, Stored)],
    meta: HashMap<String, String>,
) -> Result<()> {
    let mut views = Vec::with_capacity(tensors.len());
    for (name, st) in tensors {
        let dtype = dtype_of(st.kind).ok_or_else(|| {
            ck_err(
                path,
                format!("tensor `{name}`: dtype {:?} cannot be stored", st.kind),
            )
        })?;
        views.push((
            name.as_str(),
            OwnedView {
                dtype,
                shape: st.shape.iter().map(|&d| d as usize).collect(),
                data: st.data.clone(),
            },
        ));
    }
    let bytes = safetensors::serialize(views.iter().map(|(n, v)| (*n, v)), Some(meta))
        .map_err(|e| ck_err(path, format!("cannot serialise: {e}")))?;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or_else(|| Path::new("."));
    let file_name = path
        .file_name()
        .ok_or_else(|| ck_err(path, "path has no file name"))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        file_name.to_string_lossy(),
        std::process::id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ck_err(path, format!("cannot write (via {}): {e}", tmp.display()))
    })
}

/// A safetensors file read into memory: its metadata and its tensors by name.
pub(crate) fn read_file(
    path: &Path,
) -> Result<(HashMap<String, String>, BTreeMap<String, Stored>)> {
    let bytes = std::fs::read(path).map_err(|e| ck_err(path, format!("cannot read: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| ck_err(path, format!("not a safetensors file: {e}")))?;
    let kv = meta.metadata().clone().unwrap_or_default();
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| ck_err(path, format!("corrupt tensors: {e}")))?;
    let mut tensors = BTreeMap::new();
    for (name, view) in st.iter() {
        let kind = kind_of(view.dtype()).ok_or_else(|| {
            ck_err(
                path,
                format!("tensor `{name}`: unsupported dtype {:?}", view.dtype()),
            )
        })?;
        let shape = view.shape().iter().map(|&d| d as i64).collect();
        tensors.insert(
            name.to_string(),
            Stored {
                kind,
                shape,
                data: view.data().to_vec(),
            },
        );
    }
    Ok((kv, tensors))
}

/// The network a checkpoint holds (metadata `proood.network`; absent in the project's own
/// checkpoints).
pub const KEY_NETWORK: &str = "proood.network";
/// `proood.network` of an imported released ProOOD-SGN checkpoint.
pub const NETWORK_RELEASED_SGN: &str = "released-sgn";

/// One stored tensor.
#[derive(Debug, Clone)]
pub(crate) struct Stored {
    pub(crate) kind: Kind,
    pub(crate) shape: Vec<i64>,
    pub(crate) data: Vec<u8>,
}

/// Strictly copies the stored `tensors` of `path` into `vars`: every variable must be stored,
/// with its kind and shape, and every stored tensor `in_scope` must be a variable; else an
/// error naming them (`parts`: what was being loaded). Nothing is copied on an error.
pub(crate) fn copy_strict(
    path: &Path,
    tensors: &BTreeMap<String, Stored>,
    vars: &BTreeMap<String, Tensor>,
    parts: Vec<String>,
    in_scope: impl Fn(&str) -> bool,
) -> Result<()> {
    let missing: Vec<String> = vars
        .keys()
        .filter(|n| !tensors.contains_key(*n))
        .cloned()
        .collect();
    let unexpected: Vec<String> = tensors
        .keys()
        .filter(|n| in_scope(n) && !vars.contains_key(*n))
        .cloned()
        .collect();
    if !missing.is_empty() || !unexpected.is_empty() {
        return Err(ModelError::CheckpointTensors {
            path: path.to_path_buf(),
            parts,
            missing,
            unexpected,
        });
    }
    for (name, var) in vars {
        let st = &tensors[name];
        if st.kind != var.kind() || st.shape != var.size() {
            return Err(ModelError::CheckpointTensor {
                path: path.to_path_buf(),
                name: name.clone(),
                expected: format!("{:?} {:?}", var.kind(), var.size()),
                found: format!("{:?} {:?}", st.kind, st.shape),
            });
        }
    }
    tch::no_grad(|| -> Result<()> {
        for (name, var) in vars {
            var.shallow_clone().f_copy_(&tensors[name].to_tensor()?)?;
        }
        Ok(())
    })
}

impl Stored {
    /// As a tensor on the CPU.
    pub(crate) fn to_tensor(&self) -> Result<Tensor> {
        Ok(Tensor::f_from_data_size(
            &self.data,
            &self.shape,
            self.kind,
        )?)
    }
}

/// A checkpoint read into memory.
pub struct Checkpoint {
    path: PathBuf,
    config: ModelConfig,
    tensors: BTreeMap<String, Stored>,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpoint")
            .field("path", &self.path)
            .field("tensors", &self.tensors.len())
            .finish()
    }
}

impl Checkpoint {
    /// Reads and parses a checkpoint (tensors and config).
    pub fn read(path: impl AsRef<Path>) -> Result<Checkpoint> {
        let path = path.as_ref();
        let (kv, tensors) = read_file(path)?;
        Checkpoint::from_parts(path, kv, tensors)
    }

    /// A checkpoint of a file already read ([`read_file`]).
    pub(crate) fn from_parts(
        path: &Path,
        kv: HashMap<String, String>,
        tensors: BTreeMap<String, Stored>,
    ) -> Result<Checkpoint> {
        match kv.get(KEY_FORMAT) {
            Some(f) if f == FORMAT => {}
            Some(f) => {
                return Err(ck_err(
                    path,
                    format!("format `{f}`, this build reads `{FORMAT}`"),
                ));
            }
            None => {
                return Err(ck_err(
                    path,
                    format!("no `{KEY_FORMAT}` metadata: not a proood model checkpoint"),
                ));
            }
        }
        if let Some(n) = kv.get(KEY_NETWORK) {
            return Err(ck_err(
                path,
                format!(
                    "holds the `{n}` network, not one of the project's own (tiny, sgn-dense): it runs in `proood run` / `infer`, but cannot be trained or ablated"
                ),
            ));
        }
        let json = kv
            .get(KEY_CONFIG)
            .ok_or_else(|| ck_err(path, format!("no `{KEY_CONFIG}` metadata")))?;
        let config = ModelConfig::from_json(json)
            .map_err(|e| ck_err(path, format!("stored config: {e}")))?;
        Ok(Checkpoint {
            path: path.to_path_buf(),
            config,
            tensors,
        })
    }

    /// The stored config.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The file this was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Names of all stored tensors (sorted).
    pub fn tensor_names(&self) -> Vec<&str> {
        self.tensors.keys().map(|s| s.as_str()).collect()
    }

    /// The shape of a stored tensor.
    pub fn tensor_shape(&self, name: &str) -> Option<Vec<i64>> {
        self.tensors.get(name).map(|s| s.shape.clone())
    }

    /// Errors with every differing field when `expected` is not the stored config.
    pub fn check_config(&self, expected: &ModelConfig) -> Result<()> {
        let differences = self.config.differences(expected, "checkpoint", "model");
        if differences.is_empty() {
            Ok(())
        } else {
            Err(ModelError::ConfigMismatch {
                path: self.path.clone(),
                differences,
            })
        }
    }

    /// Strictly copies the tensors of `parts` into the variables of `vs` (which must hold
    /// exactly those parts' variables).
    pub fn load_into(&self, vs: &nn::VarStore, parts: &[Part]) -> Result<()> {
        let selected: BTreeSet<Part> = parts.iter().copied().collect();
        let part_names: Vec<String> = selected.iter().map(|p| p.prefix().to_string()).collect();
        let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        let outside: Vec<&String> = vars
            .keys()
            .filter(|n| Part::of_name(n).is_none_or(|p| !selected.contains(&p)))
            .collect();
        if let Some(n) = outside.first() {
            return Err(ck_err(
                &self.path,
                format!(
                    "the model holds `{n}`, which is outside the parts being loaded {part_names:?}"
                ),
            ));
        }
        copy_strict(
            &self.path,
            &self.tensors,
            &vars,
            part_names,
            |n| match Part::of_name(n) {
                Some(p) => selected.contains(&p),
                None => true, // unknown prefixes are always unexpected
            },
        )
    }

    /// Builds something on a fresh var store from the stored config and loads `parts` into it.
    pub fn build<P>(
        &self,
        device: Device,
        parts: &[Part],
        build: impl FnOnce(&nn::Path, &ModelConfig) -> Result<P>,
    ) -> Result<LoadedPart<P>> {
        let vs = nn::VarStore::new(device);
        let part = build(&vs.root(), &self.config)?;
        self.load_into(&vs, parts)?;
        Ok(LoadedPart {
            vs,
            part,
            config: self.config.clone(),
        })
    }

    /// The `lift` part alone.
    pub fn load_lift(&self, device: Device) -> Result<LoadedPart<Lift>> {
        self.build(device, &[Part::Lift], |root, cfg| {
            Lift::new(&(root / "lift"), cfg)
        })
    }

    /// The `refine` part with the prototypes it consults.
    pub fn load_refine(&self, device: Device) -> Result<LoadedPart<RefineWithPrototypes>> {
        self.build(device, &[Part::Refine, Part::Prototypes], |root, cfg| {
            Ok(RefineWithPrototypes {
                refine: Refine::new(&(root / "refine"), cfg)?,
                prototypes: Prototypes::new(&(root / "prototypes"), cfg)?,
            })
        })
    }

    /// The `backbone` part alone.
    pub fn load_backbone(&self, device: Device) -> Result<LoadedPart<Backbone>> {
        self.build(device, &[Part::Backbone], |root, cfg| {
            Backbone::new(&(root / "backbone"), cfg)
        })
    }

    /// The SSC head alone (`backbone.ssc_head.*`, for the scoring stage: the head runs where
    /// its logits are consumed).
    pub fn load_ssc_head(&self, device: Device) -> Result<LoadedPart<SscHead>> {
        const PREFIX: &str = "backbone.ssc_head.";
        let vs = nn::VarStore::new(device);
        let part = SscHead::new_for(&(vs.root() / "backbone" / "ssc_head"), &self.config);
        let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
        copy_strict(
            &self.path,
            &self.tensors,
            &vars,
            vec![PREFIX.trim_end_matches('.').to_owned()],
            |n| n.starts_with(PREFIX),
        )?;
        Ok(LoadedPart {
            vs,
            part,
            config: self.config.clone(),
        })
    }

    /// The prototype buffers alone (for the scoring stage).
    pub fn load_prototypes(&self, device: Device) -> Result<LoadedPart<Prototypes>> {
        self.build(device, &[Part::Prototypes], |root, cfg| {
            Prototypes::new(&(root / "prototypes"), cfg)
        })
    }
}

/// A part loaded on its own var store (the store must outlive the part's use).
#[derive(Debug)]
pub struct LoadedPart<P> {
    /// The variables of the part.
    pub vs: nn::VarStore,
    /// The part.
    pub part: P,
    /// The config it was built from.
    pub config: ModelConfig,
}

impl<P> std::ops::Deref for LoadedPart<P> {
    type Target = P;
    fn deref(&self) -> &P {
        &self.part
    }
}

/// The refine stage's model: the part and the prototypes it attends to.
#[derive(Debug)]
pub struct RefineWithPrototypes {
    /// The refine part.
    pub refine: Refine,
    /// The prototype buffers (`prototypes.*`).
    pub prototypes: Prototypes,
}

impl RefineWithPrototypes {
    /// Inference forward pass with the stored prototypes.
    pub fn forward(&self, lift: &LiftOutput) -> Result<RefineOutput> {
        self.refine.forward(lift, &self.prototypes.view())
    }
}

/// Which network a checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetworkKind {
    /// The project's ProOOD network (`tiny`, `sgn-dense`, or a config of its own).
    Proood,
    /// The authors' released ProOOD-SGN, imported by `proood model import`.
    ReleasedSgn,
}

/// What the rest of the product needs to know of a checkpoint's network before loading it.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkFacts {
    /// The network.
    pub kind: NetworkKind,
    /// Its preset or config name.
    pub name: String,
    /// Label grid [X, Y, Z].
    pub label_grid: [i64; 3],
    /// Feature grid [x, y, z].
    pub feature_grid: [i64; 3],
    /// Channels of the features between lift, refine and backbone.
    pub channels: i64,
    /// Classes K.
    pub classes: i64,
    /// Whether the SSC head takes the label-grid depth hits.
    pub head_hits: bool,
    /// Edge of a label voxel, metres.
    pub voxel_size: f64,
    /// The grid's origin, metres.
    pub grid_origin: [f64; 3],
    /// The top-left crop [H, W] of the camera image the network reads, where it reads a fixed
    /// one (the released network); images must be at least this size.
    pub image_crop: Option<[i64; 2]>,
}

/// A checkpoint of either network.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // one per stage process, read once: its size does not matter
pub enum AnyCheckpoint {
    /// The project's network.
    Proood(Checkpoint),
    /// The released ProOOD-SGN.
    Released(crate::released::ReleasedCheckpoint),
}

impl AnyCheckpoint {
    /// Reads a checkpoint of either network (by its `proood.network` metadata).
    pub fn read(path: impl AsRef<Path>) -> Result<AnyCheckpoint> {
        let path = path.as_ref();
        let (kv, tensors) = read_file(path)?;
        if crate::released::checkpoint::is_released(&kv) {
            Ok(AnyCheckpoint::Released(
                crate::released::ReleasedCheckpoint::from_parts(path, kv, tensors)?,
            ))
        } else {
            Ok(AnyCheckpoint::Proood(Checkpoint::from_parts(
                path, kv, tensors,
            )?))
        }
    }

    /// The facts of its network.
    pub fn facts(&self) -> NetworkFacts {
        match self {
            AnyCheckpoint::Proood(c) => {
                let m = c.config();
                NetworkFacts {
                    kind: NetworkKind::Proood,
                    name: m.name.clone(),
                    label_grid: m.label_grid,
                    feature_grid: m.feature_grid,
                    channels: m.feat_channels,
                    classes: m.num_classes,
                    head_hits: m.backbone.head_depth_hits,
                    voxel_size: m.voxel_size,
                    grid_origin: m.grid_origin,
                    image_crop: None,
                }
            }
            AnyCheckpoint::Released(c) => {
                let r = c.config();
                NetworkFacts {
                    kind: NetworkKind::ReleasedSgn,
                    name: r.name.clone(),
                    label_grid: r.label_grid,
                    feature_grid: r.feature_grid(),
                    channels: crate::released::config::EMBED,
                    classes: r.num_classes,
                    head_hits: false,
                    voxel_size: r.voxel_size,
                    grid_origin: r.grid_origin(),
                    image_crop: Some(r.image_crop),
                }
            }
        }
    }
}
