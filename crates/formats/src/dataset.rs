//! Dataset descriptors (`datasets/*.toml`): the class list with tail flags, colours, the
//! learning map and its inverse, the OOD ids, the grid and the file layout. Class names, ids,
//! tail sets and colours come from these files, never from constants in code.
//!
//! The ground-truth ids a dataset's label files may hold are exactly its classes 0..K-1, the
//! ignore id and the OOD ids it declares (`[ood] label_ids`, by default the OOD id alone);
//! the readers refuse any other ([`Dataset::check_gt`]). At evaluation every id of `[ood]
//! positive_range` counts as OOD (REFERENCE.md section 5), but a reader never lets through
//! an id the dataset does not declare.
//!
//! A descriptor may `extends = "<name>"` another (a built-in name or a sibling file): tables
//! merge key by key, arrays and values of the child replace the parent's. Unknown keys are
//! errors naming the key.

use crate::atomic::read_text;
use crate::grid::GridSpec;
use crate::{FormatError, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The descriptors shipped with the tool (also present as files under `datasets/`).
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "semantic-kitti",
        include_str!("../../../datasets/semantic-kitti.toml"),
    ),
    (
        "kitti-360",
        include_str!("../../../datasets/kitti-360.toml"),
    ),
    (
        "vaa-kitti",
        include_str!("../../../datasets/vaa-kitti.toml"),
    ),
    (
        "vaa-kitti-360",
        include_str!("../../../datasets/vaa-kitti-360.toml"),
    ),
    ("vaa-stu", include_str!("../../../datasets/vaa-stu.toml")),
    (
        "synthetic",
        include_str!("../../../datasets/synthetic.toml"),
    ),
];

/// One training class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassInfo {
    /// Training id (0 = empty).
    pub id: u8,
    /// Name, e.g. "car".
    pub name: String,
    /// Percent of occupied voxels in the real dataset, where known.
    #[serde(default)]
    pub share: Option<f64>,
    /// A tail (rare) class.
    #[serde(default)]
    pub tail: bool,
    /// An instance (thing) class: OccOoD's anomaly score (ASS) scores it with the logit cue,
    /// the other non-empty classes with the entropy.
    #[serde(default)]
    pub instance: bool,
    /// A ground class: the depth-conflict rule looks just above the highest voxel of its column
    /// predicted as one of these.
    #[serde(default)]
    pub ground: bool,
}

/// The out-of-distribution labelling of an OOD benchmark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodSpec {
    /// The OOD training id (20 in the VAA sets): the seeds of the AuPRC_r dilation.
    pub id: u8,
    /// Ground-truth ids counted as OOD at evaluation (AuROC positives, left out of SSC and
    /// of our ECE), inclusive.
    pub positive_range: [u8; 2],
    /// The OOD ids this dataset's ground truth really holds, each in `positive_range` and
    /// `id` among them; a label file holding another id outside the classes and the ignore id
    /// is an error. Absent in a descriptor: `[id]`; resolved descriptors always list them.
    #[serde(default)]
    pub label_ids: Vec<u8>,
    /// RGB colour of OOD voxels in pictures.
    #[serde(default = "default_ood_color")]
    pub color: [u8; 3],
}

fn default_ood_color() -> [u8; 3] {
    [255, 0, 255]
}

impl OodSpec {
    /// True when the dataset declares `id` as an OOD id of its ground truth.
    pub fn declares(&self, id: u8) -> bool {
        if self.label_ids.is_empty() {
            id == self.id
        } else {
            self.label_ids.contains(&id)
        }
    }
}

/// Where a frame's files live, relative to the dataset root.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayoutSpec {
    /// `sequences`
    pub sequences_dir: String,
    /// `image_2` (SemanticKITTI) or `image` (VAA sets), under `sequences/<seq>/`.
    pub image_dir: String,
    /// The right camera of the stereo pair, `image_3`, under `sequences/<seq>/` (read only
    /// when the depth stage matches the pair). Default `image_3`.
    #[serde(default = "default_right_image_dir")]
    pub right_image_dir: String,
    /// `voxels`, under `sequences/<seq>/`.
    pub voxels_dir: String,
    /// `labels` (preprocessed `<frame>_1_1.npy`), under the root.
    pub labels_dir: String,
    /// `depth/sequences` (`<seq>/<frame>.npy`), under the root.
    pub depth_dir: String,
    /// The released pseudo-LiDAR point files (`<seq>/<frame>.bin`, float32 x 4 a point), under
    /// the root, e.g. `sequences_msnet3d_lidar/sequences`; read only with `[stages.depth]
    /// source = "points"`. Default: none.
    #[serde(default)]
    pub points_dir: Option<String>,
    /// The images' usual size (width, height).
    pub image_size: [u32; 2],
}

fn default_right_image_dir() -> String {
    "image_3".to_owned()
}

/// The dataset's splits.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    /// Training sequences.
    #[serde(default)]
    pub train: Vec<String>,
    /// Validation sequences.
    #[serde(default)]
    pub val: Vec<String>,
    /// Test sequences.
    #[serde(default)]
    pub test: Vec<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDescriptor {
    #[serde(default)]
    extends: Option<String>,
    name: String,
    #[serde(default)]
    description: String,
    grid: GridSpec,
    labels: RawLabels,
    classes: Vec<ClassInfo>,
    #[serde(default)]
    ood: Option<OodSpec>,
    layout: LayoutSpec,
    #[serde(default)]
    splits: Splits,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLabels {
    ignore_id: u8,
    learning_map: Vec<[u32; 2]>,
    learning_map_inv: Vec<[u32; 2]>,
    color_map_bgr: Vec<[u32; 4]>,
    #[serde(default)]
    extra_learning_map: Vec<[u32; 2]>,
}

/// A resolved dataset descriptor.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Name, e.g. "semantic-kitti".
    pub name: String,
    /// One line about it.
    pub description: String,
    /// The label grid.
    pub grid: GridSpec,
    /// The ignore id (255).
    pub ignore_id: u8,
    /// Training classes in id order, 0 = empty.
    pub classes: Vec<ClassInfo>,
    /// OOD labelling, for OOD benchmarks.
    pub ood: Option<OodSpec>,
    /// File layout.
    pub layout: LayoutSpec,
    /// Splits.
    pub splits: Splits,
    /// raw id -> training id (`None`: not in the map).
    to_train: BTreeMap<u16, u8>,
    /// training id -> raw id.
    to_raw: Vec<u16>,
    /// raw id -> BGR.
    colors_bgr: BTreeMap<u16, [u8; 3]>,
}

impl Dataset {
    /// A built-in descriptor by name (see [`BUILTIN`]).
    pub fn builtin(name: &str) -> Result<Dataset> {
        let text = builtin_text(name).ok_or_else(|| {
            FormatError::Invalid(format!(
                "unknown dataset '{name}'; built-in datasets: {} (or give the path of a descriptor .toml)",
                BUILTIN.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
            ))
        })?;
        let origin = PathBuf::from(format!("datasets/{name}.toml"));
        Self::from_value(resolve(parse(text, &origin)?, None, &origin, 0)?, &origin)
    }

    /// A descriptor file; `extends` may name a built-in or a file beside it.
    pub fn from_file(path: &Path) -> Result<Dataset> {
        let text = read_text(path)?;
        Self::from_value(resolve(parse(&text, path)?, path.parent(), path, 0)?, path)
    }

    /// The descriptor attached to a packed `.mcap` dataset (`proood mcap pack` attaches the
    /// folder's `dataset.toml`); `extends` may name a built-in or a file beside the `.mcap`.
    pub fn from_packed(path: &Path) -> Result<Dataset> {
        let text = crate::packed::descriptor_text(path)?.ok_or_else(|| {
            FormatError::parse(path, "this packed dataset has no dataset.toml attachment; give the descriptor (--dataset NAME or FILE)")
        })?;
        let mut origin = path.as_os_str().to_owned();
        origin.push("#dataset.toml");
        let origin = PathBuf::from(origin);
        Self::from_value(
            resolve(parse(&text, &origin)?, path.parent(), &origin, 0)?,
            &origin,
        )
    }

    /// A built-in name, a path to a descriptor file, or a packed `.mcap` dataset (its attached
    /// descriptor).
    pub fn by_name_or_path(name_or_path: &str) -> Result<Dataset> {
        if builtin_text(name_or_path).is_some() {
            Self::builtin(name_or_path)
        } else if crate::packed::is_packed(Path::new(name_or_path)) {
            Self::from_packed(Path::new(name_or_path))
        } else if name_or_path.ends_with(".toml") || Path::new(name_or_path).exists() {
            Self::from_file(Path::new(name_or_path))
        } else {
            Self::builtin(name_or_path)
        }
    }

    fn from_value(value: toml::Value, origin: &Path) -> Result<Dataset> {
        let raw: RawDescriptor = value.try_into().map_err(|e: toml::de::Error| {
            FormatError::parse(origin, format!("invalid dataset descriptor: {e}"))
        })?;
        let bad = |m: String| FormatError::parse(origin, m);
        let _ = &raw.extends;
        for (i, c) in raw.classes.iter().enumerate() {
            if usize::from(c.id) != i {
                return Err(bad(format!(
                    "classes must be listed in id order: entry {i} has id {}",
                    c.id
                )));
            }
        }
        let k = raw.classes.len();
        if k < 2 || k > 250 {
            return Err(bad(format!("a dataset needs 2..=250 classes, found {k}")));
        }
        let ignore = raw.labels.ignore_id;
        let mut ood = raw.ood;
        if let Some(o) = &mut ood {
            let [lo, hi] = o.positive_range;
            if usize::from(lo) < k || lo > hi || (lo..=hi).contains(&ignore) {
                return Err(bad(format!(
                    "[ood] positive_range = [{lo}, {hi}] must lie above the classes (0..={}) and below the ignore id {ignore}",
                    k - 1
                )));
            }
            if !(lo..=hi).contains(&o.id) {
                return Err(bad(format!(
                    "[ood] id = {} lies outside positive_range = [{lo}, {hi}]",
                    o.id
                )));
            }
            if o.label_ids.is_empty() {
                o.label_ids.push(o.id);
            }
            o.label_ids.sort_unstable();
            o.label_ids.dedup();
            if let Some(l) = o.label_ids.iter().find(|&&l| !(lo..=hi).contains(&l)) {
                return Err(bad(format!(
                    "[ood] label_ids: {l} lies outside positive_range = [{lo}, {hi}] (an OOD id of the ground truth must count as OOD at evaluation)"
                )));
            }
            if !o.label_ids.contains(&o.id) {
                return Err(bad(format!(
                    "[ood] label_ids = {:?} must include the OOD id {} (the seeds of AuPRC_r)",
                    o.label_ids, o.id
                )));
            }
        }
        let mut to_train = BTreeMap::new();
        for &[r, t] in raw.labels.learning_map.iter() {
            let raw_id = u16::try_from(r)
                .map_err(|_| bad(format!("learning_map: raw id {r} exceeds 65535")))?;
            if t as usize >= k {
                return Err(bad(format!(
                    "learning_map: {r} -> {t}, but there are only {k} classes"
                )));
            }
            // Raw classes merged into "empty" other than raw 0 itself are ignored voxels.
            let train = if t == 0 && r != 0 { ignore } else { t as u8 };
            to_train.insert(raw_id, train);
        }
        for &[r, t] in raw.labels.extra_learning_map.iter() {
            let raw_id = u16::try_from(r)
                .map_err(|_| bad(format!("extra_learning_map: raw id {r} exceeds 65535")))?;
            let declared =
                u8::try_from(t).is_ok_and(|t| ood.as_ref().is_some_and(|o| o.declares(t)));
            if t as usize >= k && !declared {
                let ids = match &ood {
                    Some(o) => format!("[ood] label_ids = {:?}", o.label_ids),
                    None => "the descriptor has no [ood] table".to_owned(),
                };
                return Err(bad(format!(
                    "extra_learning_map: {r} -> {t} is neither a class (0..={}) nor an OOD id of the dataset ({ids})",
                    k - 1
                )));
            }
            to_train.insert(raw_id, t as u8);
        }
        let mut to_raw = vec![u16::MAX; k];
        for &[t, r] in raw.labels.learning_map_inv.iter() {
            let slot = to_raw
                .get_mut(t as usize)
                .ok_or_else(|| bad(format!("learning_map_inv: class {t} does not exist")))?;
            *slot = u16::try_from(r)
                .map_err(|_| bad(format!("learning_map_inv: raw id {r} exceeds 65535")))?;
        }
        if let Some(t) = to_raw.iter().position(|&r| r == u16::MAX) {
            return Err(bad(format!(
                "learning_map_inv has no raw id for class {t} ({})",
                raw.classes[t].name
            )));
        }
        let mut colors_bgr = BTreeMap::new();
        for &[r, b, g, rr] in raw.labels.color_map_bgr.iter() {
            let c = [b, g, rr].map(|v| v.min(255) as u8);
            colors_bgr.insert(r as u16, c);
        }
        Ok(Dataset {
            name: raw.name,
            description: raw.description,
            grid: raw.grid,
            ignore_id: ignore,
            classes: raw.classes,
            ood,
            layout: raw.layout,
            splits: raw.splits,
            to_train,
            to_raw,
            colors_bgr,
        })
    }

    /// Number of training classes K (empty included).
    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }

    /// Class names in id order.
    pub fn class_names(&self) -> Vec<String> {
        self.classes.iter().map(|c| c.name.clone()).collect()
    }

    /// Ids of the tail classes.
    pub fn tail_ids(&self) -> Vec<u8> {
        self.classes
            .iter()
            .filter(|c| c.tail)
            .map(|c| c.id)
            .collect()
    }

    /// Ids of the instance classes (OccOoD's ASS).
    pub fn instance_ids(&self) -> Vec<u8> {
        self.classes
            .iter()
            .filter(|c| c.instance)
            .map(|c| c.id)
            .collect()
    }

    /// Ids of the ground classes (the depth-conflict rule).
    pub fn ground_ids(&self) -> Vec<u8> {
        self.classes
            .iter()
            .filter(|c| c.ground)
            .map(|c| c.id)
            .collect()
    }

    /// The training id of a class name.
    pub fn class_id(&self, name: &str) -> Option<u8> {
        self.classes.iter().find(|c| c.name == name).map(|c| c.id)
    }

    /// Training id of a raw id (ignore id for raw classes merged into empty); `None` if the
    /// raw id is not in the learning map.
    pub fn try_raw_to_train(&self, raw: u16) -> Option<u8> {
        self.to_train.get(&raw).copied()
    }

    /// Training id of a raw id; raw ids outside the map become the ignore id.
    pub fn raw_to_train(&self, raw: u16) -> u8 {
        self.try_raw_to_train(raw).unwrap_or(self.ignore_id)
    }

    /// Raw id of a training id (0 for ids outside the classes).
    pub fn train_to_raw(&self, train: u8) -> u16 {
        self.to_raw.get(usize::from(train)).copied().unwrap_or(0)
    }

    /// Training-id ground truth from a `.label` grid and its `.invalid` mask: invalid voxels
    /// become the ignore id. A raw id outside the learning map is an error naming `source`,
    /// the voxel (index and x, y, z), the id and the map's raw ids; the result is checked
    /// with [`Dataset::check_gt`] like any other ground truth.
    pub fn labels_from_raw(
        &self,
        raw: &[u16],
        invalid: Option<&[bool]>,
        source: &Path,
    ) -> Result<Vec<u8>> {
        let lut = self.lut();
        let mut out = Vec::with_capacity(raw.len());
        for (i, &r) in raw.iter().enumerate() {
            // The upper 16 bits of SemanticKITTI point labels hold instance ids; voxel labels
            // carry the semantic id only, so the u16 is used as is.
            let t = lut[usize::from(r)];
            if t == NOT_MAPPED {
                return Err(FormatError::parse(
                    source,
                    format!(
                        "raw label {r} at {} is not in the {} learning map, whose raw ids are {}; fix the file, or map the id in the dataset descriptor's learning_map",
                        self.voxel_text(i),
                        self.name,
                        ranges_text(self.to_train.keys().copied())
                    ),
                ));
            }
            out.push(if invalid.is_some_and(|inv| inv[i]) {
                self.ignore_id
            } else {
                t as u8
            });
        }
        self.check_gt(&out, source)?;
        Ok(out)
    }

    /// True when `id` may appear in this dataset's ground truth: a class, the ignore id, or
    /// an OOD id the descriptor declares (`[ood] label_ids`).
    pub fn is_gt_id(&self, id: u8) -> bool {
        usize::from(id) < self.num_classes()
            || id == self.ignore_id
            || self.ood.as_ref().is_some_and(|o| o.declares(id))
    }

    /// The ground-truth ids of this dataset in words, e.g. "classes 0..=19, the ignore id
    /// 255 and the OOD id 20".
    pub fn gt_ids_text(&self) -> String {
        let classes = format!("classes 0..={}", self.num_classes() - 1);
        let ids: Vec<u8> = match &self.ood {
            Some(o) if o.label_ids.is_empty() => vec![o.id],
            Some(o) => o.label_ids.clone(),
            None => Vec::new(),
        };
        match ids.as_slice() {
            [] => format!(
                "{classes} and the ignore id {} ({} declares no OOD ids)",
                self.ignore_id, self.name
            ),
            [one] => format!(
                "{classes}, the ignore id {} and the OOD id {one}",
                self.ignore_id
            ),
            many => format!(
                "{classes}, the ignore id {} and the OOD ids {}",
                self.ignore_id,
                ranges_text(many.iter().map(|&l| u16::from(l)))
            ),
        }
    }

    /// Checks that every voxel of a ground-truth grid in training ids holds an id of this
    /// dataset ([`Dataset::is_gt_id`]); the error names `source`, the first bad voxel (index
    /// and x, y, z), its value and the valid ids.
    pub fn check_gt(&self, labels: &[u8], source: &Path) -> Result<()> {
        let mut valid = [false; 256];
        for (id, v) in valid.iter_mut().enumerate() {
            *v = self.is_gt_id(id as u8);
        }
        match labels.iter().position(|&l| !valid[usize::from(l)]) {
            None => Ok(()),
            Some(i) => Err(FormatError::parse(
                source,
                format!(
                    "label {} at {} is not a ground-truth id of dataset {}, whose ids are {}; fix the label file, or declare the id in the dataset descriptor's [ood] label_ids",
                    labels[i],
                    self.voxel_text(i),
                    self.name,
                    self.gt_ids_text()
                ),
            )),
        }
    }

    /// A voxel of this dataset's grid by its flat C-order index, for messages:
    /// "voxel 9 (x=0, y=1, z=1)".
    pub fn voxel_text(&self, index: usize) -> String {
        let [_, ny, nz] = self.grid.dims;
        if ny == 0 || nz == 0 {
            return format!("voxel {index}");
        }
        format!(
            "voxel {index} (x={}, y={}, z={})",
            index / (ny * nz),
            index / nz % ny,
            index % nz
        )
    }

    /// Raw ids for predicted training ids (for writing `.label` predictions).
    pub fn raw_from_train(&self, train: &[u8]) -> Vec<u16> {
        train.iter().map(|&t| self.train_to_raw(t)).collect()
    }

    /// RGB colour of a training id (the dataset visualiser's colour of its raw id; the OOD
    /// colour for OOD ids; black otherwise).
    pub fn class_rgb(&self, train: u8) -> [u8; 3] {
        if let Some(o) = &self.ood {
            if train >= o.positive_range[0]
                && train <= o.positive_range[1]
                && train != self.ignore_id
            {
                return o.color;
            }
        }
        if usize::from(train) >= self.num_classes() {
            return [0, 0, 0];
        }
        let bgr = self
            .colors_bgr
            .get(&self.train_to_raw(train))
            .copied()
            .unwrap_or([0, 0, 0]);
        [bgr[2], bgr[1], bgr[0]]
    }

    /// True when `id` counts as OOD at evaluation (`[ood] positive_range`, 20..=254 in the
    /// VAA sets). Which ids a label file may hold is [`Dataset::is_gt_id`].
    pub fn is_ood_id(&self, id: u8) -> bool {
        self.ood.as_ref().is_some_and(|o| {
            id >= o.positive_range[0] && id <= o.positive_range[1] && id != self.ignore_id
        })
    }

    fn lut(&self) -> Vec<u16> {
        let mut lut = vec![NOT_MAPPED; 65536];
        for (&r, &t) in &self.to_train {
            lut[usize::from(r)] = u16::from(t);
        }
        lut
    }
}

const NOT_MAPPED: u16 = u16::MAX;

/// Ascending ids as "0-2, 10, 11, 13": runs of three or more as ranges.
fn ranges_text(ids: impl IntoIterator<Item = u16>) -> String {
    let mut ids: Vec<u16> = ids.into_iter().collect();
    ids.sort_unstable();
    ids.dedup();
    let mut parts = Vec::new();
    let mut i = 0;
    while i < ids.len() {
        let mut j = i;
        while j + 1 < ids.len() && ids[j + 1] == ids[j] + 1 {
            j += 1;
        }
        if j >= i + 2 {
            parts.push(format!("{}-{}", ids[i], ids[j]));
        } else {
            parts.extend(ids[i..=j].iter().map(u16::to_string));
        }
        i = j + 1;
    }
    parts.join(", ")
}

fn builtin_text(name: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

fn parse(text: &str, origin: &Path) -> Result<toml::Value> {
    text.parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| FormatError::parse(origin, format!("invalid TOML: {e}")))
}

/// Resolves `extends` chains by deep-merging tables (child wins).
fn resolve(
    value: toml::Value,
    dir: Option<&Path>,
    origin: &Path,
    depth: usize,
) -> Result<toml::Value> {
    if depth > 8 {
        return Err(FormatError::parse(
            origin,
            "`extends` chain is longer than 8 (a cycle?)",
        ));
    }
    let Some(parent) = value
        .get("extends")
        .and_then(|v| v.as_str())
        .map(str::to_owned)
    else {
        return Ok(value);
    };
    let (parent_value, parent_dir) = if let Some(text) = builtin_text(&parent) {
        (parse(text, Path::new(&parent))?, None)
    } else {
        let p = dir
            .map(|d| d.join(&parent))
            .unwrap_or_else(|| PathBuf::from(&parent));
        let p = if p.extension().is_none() {
            p.with_extension("toml")
        } else {
            p
        };
        let text = read_text(&p).map_err(|_| {
            FormatError::parse(
                origin,
                format!(
                    "`extends = \"{parent}\"`: no built-in dataset of that name and no file {}",
                    p.display()
                ),
            )
        })?;
        (parse(&text, &p)?, p.parent().map(Path::to_owned))
    };
    let mut base = resolve(
        parent_value,
        parent_dir.as_deref().or(dir),
        origin,
        depth + 1,
    )?;
    merge(&mut base, value);
    if let Some(t) = base.as_table_mut() {
        t.remove("extends");
    }
    Ok(base)
}

fn merge(base: &mut toml::Value, child: toml::Value) {
    match (base, child) {
        (toml::Value::Table(b), toml::Value::Table(c)) => {
            for (k, v) in c {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_table() && v.is_table() => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, c) => *b = c,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_resolves() {
        for (name, _) in BUILTIN {
            let d = Dataset::builtin(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(&d.name, name);
            assert_eq!(d.grid, GridSpec::semantic_kitti());
        }
    }

    #[test]
    fn semantic_kitti_facts() {
        let d = Dataset::builtin("semantic-kitti").unwrap();
        assert_eq!(d.num_classes(), 20);
        assert_eq!(d.tail_ids(), vec![2, 3, 4, 5, 6, 7, 8, 12, 16, 18, 19]);
        assert_eq!(
            d.instance_ids(),
            (1..=8).collect::<Vec<u8>>(),
            "OccOoD's SemanticKITTI instance classes"
        );
        assert_eq!(d.ground_ids(), vec![9, 10, 11, 12, 17]);
        assert_eq!(d.raw_to_train(10), 1);
        assert_eq!(d.raw_to_train(252), 1, "moving car is car");
        assert_eq!(d.raw_to_train(0), 0);
        assert_eq!(d.raw_to_train(1), 255, "outlier is ignored");
        assert_eq!(d.raw_to_train(52), 255, "other-structure is ignored");
        assert_eq!(d.raw_to_train(99), 255);
        assert_eq!(d.train_to_raw(19), 81);
        for t in 1..20u8 {
            assert_eq!(d.raw_to_train(d.train_to_raw(t)), t, "inverse map of {t}");
        }
        assert_eq!(d.class_rgb(1), [100, 150, 245], "car: BGR 245,150,100");
        assert!(d.ood.is_none());
        assert_eq!(Dataset::builtin("kitti-360").unwrap().tail_ids().len(), 7);
        assert_eq!(
            Dataset::builtin("kitti-360").unwrap().instance_ids(),
            (1..=6).collect::<Vec<u8>>(),
            "OccOoD's KITTI-360 instance classes"
        );
        assert_eq!(
            Dataset::builtin("kitti-360").unwrap().ground_ids(),
            vec![7, 8, 9, 10, 14]
        );
        assert_eq!(
            Dataset::builtin("vaa-kitti-360").unwrap().instance_ids(),
            (1..=6).collect::<Vec<u8>>()
        );
        assert_eq!(Dataset::builtin("kitti-360").unwrap().num_classes(), 19);
    }

    #[test]
    fn synthetic_maps_anomalies_to_20() {
        let d = Dataset::builtin("synthetic").unwrap();
        assert_eq!(d.raw_to_train(2), 20);
        assert!(d.is_ood_id(20) && !d.is_ood_id(19) && !d.is_ood_id(255));
        let raw = [0u16, 10, 2, 1, 40];
        let inv = [false, false, false, false, true];
        assert_eq!(
            d.labels_from_raw(&raw, Some(&inv), Path::new("x.label"))
                .unwrap(),
            vec![0, 1, 20, 255, 255]
        );
        let e = d
            .labels_from_raw(&[0, 777], None, Path::new("seq/000000.label"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("777") && e.contains("voxel 1") && e.contains("000000.label"),
            "{e}"
        );
        assert_eq!(
            Dataset::builtin("vaa-kitti").unwrap().layout.image_dir,
            "image"
        );
    }

    #[test]
    fn ground_truth_ids_are_the_ones_the_descriptor_declares() {
        let d = Dataset::builtin("synthetic").unwrap();
        assert_eq!(d.ood.as_ref().unwrap().label_ids, vec![20]);
        assert!([0, 1, 19, 20, 255].iter().all(|&id| d.is_gt_id(id)));
        assert!([21, 77, 254].iter().all(|&id| !d.is_gt_id(id)));
        assert!(d.is_ood_id(77), "77 still counts as OOD at evaluation");
        for name in ["vaa-kitti", "vaa-kitti-360", "vaa-stu"] {
            assert_eq!(
                Dataset::builtin(name).unwrap().ood.unwrap().label_ids,
                vec![20],
                "{name}"
            );
        }
        let kitti = Dataset::builtin("semantic-kitti").unwrap();
        assert!(!kitti.is_gt_id(20) && kitti.is_gt_id(19) && kitti.is_gt_id(255));
        let k360 = Dataset::builtin("kitti-360").unwrap();
        assert!(k360.is_gt_id(18) && !k360.is_gt_id(19));
        let mut small = d.clone();
        small.grid.dims = [2, 2, 2];
        small
            .check_gt(&[0, 1, 19, 20, 255, 0, 0, 0], Path::new("l.npy"))
            .unwrap();
        let e = small
            .check_gt(&[0, 0, 0, 0, 0, 0, 0, 77], Path::new("l.npy"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("l.npy: label 77 at voxel 7 (x=1, y=1, z=1) is not a ground-truth id of dataset synthetic, whose ids are classes 0..=19, the ignore id 255 and the OOD id 20"),
            "{e}"
        );
        assert!(e.contains("[ood] label_ids"), "the fix: {e}");

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("mine.toml");
        let write = |ood: &str| {
            std::fs::write(
                &p,
                format!("extends = \"vaa-kitti\"\nname = \"mine\"\n{ood}"),
            )
            .unwrap()
        };
        write("[ood]\nlabel_ids = [21, 20]\n");
        let mine = Dataset::from_file(&p).unwrap();
        assert_eq!(mine.ood.as_ref().unwrap().label_ids, vec![20, 21]);
        assert!(mine.is_gt_id(21) && !mine.is_gt_id(22));
        assert!(
            mine.gt_ids_text().ends_with("the OOD ids 20, 21"),
            "{}",
            mine.gt_ids_text()
        );
        for (ood, says) in [
            (
                "[ood]\nlabel_ids = [19, 20]\n",
                "[ood] label_ids: 19 lies outside positive_range = [20, 254]",
            ),
            (
                "[ood]\nlabel_ids = [21]\n",
                "[ood] label_ids = [21] must include the OOD id 20",
            ),
            ("[ood]\nlabel_id = [20]\n", "label_id"),
            (
                "[ood]\npositive_range = [19, 254]\n",
                "[ood] positive_range = [19, 254] must lie above the classes (0..=19)",
            ),
            (
                "[labels]\nextra_learning_map = [[2, 77]]\n",
                "extra_learning_map: 2 -> 77 is neither a class (0..=19) nor an OOD id of the dataset ([ood] label_ids = [20])",
            ),
        ] {
            write(ood);
            let e = Dataset::from_file(&p).unwrap_err().to_string();
            assert!(e.contains("mine.toml") && e.contains(says), "{ood}: {e}");
        }
        assert_eq!(
            ranges_text([0u16, 1, 2, 10, 11, 13, 30, 31, 32, 99]),
            "0-2, 10, 11, 13, 30-32, 99"
        );
    }

    #[test]
    fn descriptor_errors_name_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("mine.toml");
        std::fs::write(
            &p,
            "extends = \"semantic-kitti\"\nname = \"mine\"\n[layout]\nimage_dri = \"x\"\n",
        )
        .unwrap();
        let e = Dataset::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("mine.toml") && e.contains("image_dri"), "{e}");
        std::fs::write(
            &p,
            "extends = \"semantic-kitti\"\nname = \"mine\"\n[layout]\nimage_dir = \"img\"\n",
        )
        .unwrap();
        let d = Dataset::from_file(&p).unwrap();
        assert_eq!(
            (
                d.name.as_str(),
                d.layout.image_dir.as_str(),
                d.num_classes()
            ),
            ("mine", "img", 20)
        );
        assert!(
            Dataset::builtin("nope")
                .unwrap_err()
                .to_string()
                .contains("semantic-kitti")
        );
    }
}
