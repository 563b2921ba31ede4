//! `[dataset]`: the dataset root (a folder or a packed `.mcap`), its descriptor, the
//! sequences and the frames of the run (the range, then the shard's share), and each
//! sequence's source of depth: its precomputed maps, else its stereo pair (`image_3` and a
//! P3 that makes a rectified pair with P2), checked on the first frame of the run.

use std::path::{Path, PathBuf};

use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;

use super::{Ctx, Src, absolute};
use crate::error::ConfigError;
use crate::file::DepthSource;
use crate::resolved::{DepthSettings, SequencePlan, Shard};

/// The resolved `[dataset]` section.
pub(crate) struct DatasetPart {
    pub root: PathBuf,
    pub descriptor: String,
    pub dataset: Dataset,
    pub readers: Vec<SequenceReader>,
    pub plans: Vec<SequencePlan>,
    pub notices: Vec<String>,
    pub whole_run: crate::resolved::WholeRun,
}

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    shard: Option<Shard>,
    depth: &DepthSettings,
) -> Result<DatasetPart, ConfigError> {
    let (file, cli) = (&ctx.file.dataset, ctx.cli);
    let (root, src) = ctx.pick_path(
        &cli.data,
        "--data",
        &file.path,
        "dataset.path",
        "data/synthetic",
    );
    if !root.is_dir() && !proood_formats::packed::is_packed(&root) {
        return Err(src.err(
            root.display(),
            "no such directory or .mcap file",
            "give the dataset root in the KITTI layout (sequences/<seq>/image_2/...), e.g. one written by `proood synth --out DIR`, or a .mcap written by `proood mcap pack`",
        ));
    }
    let (descriptor, dataset) = descriptor(ctx, &root)?;
    let (sequences, seq_src) = ctx.pick(
        &cli.sequences,
        "--sequences",
        &file.sequences,
        "dataset.sequences",
        vec!["07".to_owned()],
    );
    if sequences.is_empty() {
        return Err(seq_src.err(
            "[]",
            "no sequence to run",
            "list at least one sequence, e.g. [\"07\"]",
        ));
    }
    if let Some(dup) = sequences
        .iter()
        .enumerate()
        .find(|(i, s)| sequences[..*i].contains(s))
        .map(|(_, s)| s)
    {
        return Err(seq_src.err(
            format!("{sequences:?}"),
            format!("sequence {dup} is listed twice"),
            "list each sequence once",
        ));
    }
    let (range_text, range_src) = ctx.pick(
        &cli.frames,
        "--frames",
        &file.frames,
        "dataset.frames",
        "..".to_owned(),
    );
    let range = parse_range(&range_text).ok_or_else(|| {
        range_src.err(
            format!("{range_text:?}"),
            "not a frame range",
            "write START..END with END excluded, either side optional, e.g. \"0..100\" or \"50..\"",
        )
    })?;

    let mut readers = Vec::new();
    for name in &sequences {
        let reader = SequenceReader::open(&root, &dataset, name).map_err(|e| {
            // The sequence exists but one of its files is bad: the fix is that file.
            let fix = if root.join("sequences").join(name).is_dir() {
                format!("repair or replace the file named above (sequence {name} cannot be read without it)")
            } else {
                format!("list sequences that exist under {}/sequences", root.display())
            };
            seq_src.err(name, e.to_string(), fix)
        })?;
        readers.push(reader);
    }

    // Frames: the range in each sequence, in stream order; then the shard's share.
    let mut all: Vec<(usize, u32)> = Vec::new();
    for (i, r) in readers.iter().enumerate() {
        all.extend(
            r.frames()
                .iter()
                .copied()
                .filter(|f| range.0.is_none_or(|a| *f >= a) && range.1.is_none_or(|b| *f < b))
                .map(|f| (i, f)),
        );
    }
    if all.is_empty() {
        return Err(range_src.err(
            format!("{range_text:?}"),
            format!("selects no frame of sequences {sequences:?}"),
            "widen the range (frames are numbered by their image file names)",
        ));
    }
    let whole_run =
        crate::resolved::WholeRun::of(all.iter().map(|(s, f)| (readers[*s].name(), *f)));
    if let Some(Shard { index, count }) = shard {
        let n = all.len();
        let (a, b) = (
            index as usize * n / count as usize,
            (index as usize + 1) * n / count as usize,
        );
        all = all[a..b].to_vec();
    }

    let mut plans = Vec::new();
    let mut notices = Vec::new();
    for (i, r) in readers.iter().enumerate() {
        let selected: Vec<u32> = all
            .iter()
            .filter(|(s, _)| *s == i)
            .map(|(_, f)| *f)
            .collect();
        let Some(&first) = r.frames().first() else {
            continue;
        };
        let probe = selected.first().copied().unwrap_or(first);
        let image = r.image(probe)?;
        let source = if selected.is_empty() {
            depth.source.unwrap_or(DepthSource::File)
        } else {
            depth_source(
                ctx,
                &root,
                r,
                probe,
                (image.width, image.height),
                depth,
                &seq_src,
                &mut notices,
            )?
        };
        plans.push(SequencePlan {
            name: r.name().to_owned(),
            image_size: (image.width, image.height),
            todo: selected.clone(),
            selected,
            depth: source,
        });
    }
    Ok(DatasetPart {
        root,
        descriptor,
        dataset,
        readers,
        plans,
        notices,
        whole_run,
    })
}

/// The source of sequence `r`'s depth maps, checked on frame `probe`: the configured one, or
/// (none configured) its precomputed maps, else its stereo pair (with a notice), else an
/// error saying how to get depth.
#[allow(clippy::too_many_arguments)]
fn depth_source(
    ctx: &Ctx<'_>,
    root: &Path,
    r: &SequenceReader,
    probe: u32,
    size: (u32, u32),
    depth: &DepthSettings,
    seq_src: &Src,
    notices: &mut Vec<String>,
) -> Result<DepthSource, ConfigError> {
    let key = ctx.from_file("stages.depth.source");
    let map = r.depth_path(probe);
    let (seq, root) = (r.name(), root.display());
    let compute = format!(
        "compute them once with `proood depth --data {root} --sequences {seq}` (from image_2 + image_3 and P2 / P3 of calib.txt)"
    );
    match depth.source {
        Some(DepthSource::Model) => Ok(DepthSource::Model),
        Some(DepthSource::File) => {
            if !r.has_depth(probe) {
                return Err(key.err(
                    "\"file\"",
                    format!("sequence {seq} has no precomputed depth map {}", map.display()),
                    format!("{compute}, or set source = \"stereo\" to compute them in the run"),
                ));
            }
            Ok(DepthSource::File)
        }
        Some(DepthSource::Stereo) => {
            check_stereo(r, probe, size, depth.min_depth, &key, "\"stereo\"")?;
            Ok(DepthSource::Stereo)
        }
        Some(DepthSource::Points) => {
            let Some(path) = r.points_path(probe) else {
                return Err(key.err(
                    "\"points\"",
                    format!("the dataset names no point files for sequence {seq} ([layout] points_dir of its descriptor; a packed .mcap holds none)"),
                    "set [layout] points_dir in the dataset's descriptor (e.g. \"sequences_msnet3d_lidar/sequences\"), or choose another source",
                ));
            };
            if !path.is_file() {
                return Err(key.err(
                    "\"points\"",
                    format!("sequence {seq} has no point file {}", path.display()),
                    "point [layout] points_dir at the released preprocessing's pseudo-LiDAR folder, or choose source = \"file\" or \"stereo\"",
                ));
            }
            Ok(DepthSource::Points)
        }
        None if r.has_depth(probe) => Ok(DepthSource::File),
        None if r.has_image_right(probe) => {
            check_stereo(r, probe, size, depth.min_depth, seq_src, seq)?;
            let dir = map.parent().unwrap_or(&map).display().to_string();
            notices.push(format!("depth: no precomputed depth maps under {dir}; computing them from the stereo pair (image_2 + image_3)"));
            Ok(DepthSource::Stereo)
        }
        None => Err(seq_src.err(
            seq,
            format!("no precomputed depth map {} and no right camera image {} to compute one from", map.display(), r.image_right_origin(probe).display()),
            format!(
                "add the stereo pair's right images (image_3, with P3 in calib.txt): the run then computes the maps, or {compute}; or give precomputed maps (depth/sequences/<seq>/<frame>.npy, float32 metres), or set stages.depth.model to a TorchScript depth model"
            ),
        )),
    }
}

/// What stereo matching needs of sequence `r`: the right image of frame `probe`, of the left
/// image's `size`, and P2 / P3 making a rectified pair whose disparity range for
/// `min_depth` the matcher can search. Errors are `src` = `value`.
fn check_stereo(
    r: &SequenceReader,
    probe: u32,
    size: (u32, u32),
    min_depth: f64,
    src: &Src,
    value: &str,
) -> Result<(), ConfigError> {
    let origin = r.image_right_origin(probe);
    let folder = origin
        .parent()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let fix_images = format!(
        "put the stereo pair's right camera images into {folder} (KITTI odometry colour image_3: rectified like image_2, of its size, one <frame>.png per left image), or choose another stages.depth.source (\"file\" with precomputed maps, or \"model\")"
    );
    if !r.has_image_right(probe) {
        return Err(src.err(value, r.missing_right_image(probe), fix_images));
    }
    let right = r
        .image_right(probe)
        .map_err(|e| src.err(value, e.to_string(), fix_images.as_str()))?;
    if (right.width, right.height) != size {
        return Err(src.err(
            value,
            format!(
                "{}: the right image is {}x{} but the left one is {}x{}",
                origin.display(),
                right.width,
                right.height,
                size.0,
                size.1
            ),
            "give the right images at the left images' size (both rectified the same way)",
        ));
    }
    let calib = r.calib_origin();
    let rig = proood_stereo::StereoRig::from_projections(&r.calib().p[2], &r.calib().p[3])
        .map_err(|e| {
            src.err(
                value,
                format!("{}: {e}", calib.display()),
                "give the rectified P2 and P3 of the KITTI odometry calib.txt of this sequence",
            )
        })?;
    let levels = rig.disparities_for(min_depth);
    if levels > proood_stereo::MAX_DISPARITIES {
        return Err(src.err(
            value,
            format!(
                "{}: stages.depth.min_depth = {min_depth} m needs {levels} disparities with this rig (f {:.1} px, baseline {:.3} m), more than the matcher's {}",
                calib.display(),
                rig.focal,
                rig.baseline,
                proood_stereo::MAX_DISPARITIES
            ),
            "raise stages.depth.min_depth",
        ));
    }
    Ok(())
}

/// The descriptor: `--dataset`, else `dataset.descriptor`, else the root's `dataset.toml`
/// (a packed dataset's attached one), else `semantic-kitti`.
fn descriptor(ctx: &Ctx<'_>, root: &Path) -> Result<(String, Dataset), ConfigError> {
    let (given, src, dir): (Option<String>, Src, &Path) =
        match (&ctx.cli.descriptor, &ctx.file.dataset.descriptor) {
            (Some(d), _) => (Some(d.clone()), ctx.from_cli("--dataset"), &ctx.cwd),
            (None, Some(d)) => (
                Some(d.clone()),
                ctx.from_file("dataset.descriptor"),
                &ctx.base,
            ),
            (None, None) => (None, ctx.from_file("dataset.descriptor"), &ctx.base),
        };
    let name = match given {
        Some(d) if d.ends_with(".toml") || dir.join(&d).is_file() => {
            absolute(dir, Path::new(&d)).display().to_string()
        }
        Some(d) => d,
        None if root.join("dataset.toml").is_file() => {
            root.join("dataset.toml").display().to_string()
        }
        // A packed dataset carries the folder's dataset.toml as an attachment.
        None if proood_formats::packed::is_packed(root)
            && matches!(proood_formats::packed::descriptor_text(root), Ok(Some(_))) =>
        {
            root.display().to_string()
        }
        None => "semantic-kitti".to_owned(),
    };
    let dataset = Dataset::by_name_or_path(&name)
        .map_err(|e| src.err(&name, e.to_string(), "give a built-in descriptor (semantic-kitti, kitti-360, synthetic, vaa-kitti, ...) or a descriptor .toml"))?;
    Ok((name, dataset))
}

/// `"START..END"` (END excluded) with either side optional; `None` when it is not a range
/// (or END <= START).
pub fn parse_range(s: &str) -> Option<(Option<u32>, Option<u32>)> {
    let (a, b) = s.trim().split_once("..")?;
    let side = |x: &str| -> Option<Option<u32>> {
        let x = x.trim();
        if x.is_empty() {
            Some(None)
        } else {
            x.parse().ok().map(Some)
        }
    };
    let (a, b) = (side(a)?, side(b)?);
    if let (Some(a), Some(b)) = (a, b)
        && b <= a
    {
        return None;
    }
    Some((a, b))
}

#[cfg(test)]
mod tests {
    use super::parse_range;

    #[test]
    fn ranges() {
        assert_eq!(parse_range(".."), Some((None, None)));
        assert_eq!(parse_range("3..7"), Some((Some(3), Some(7))));
        assert_eq!(parse_range("..7"), Some((None, Some(7))));
        assert_eq!(parse_range("3.."), Some((Some(3), None)));
        assert_eq!(parse_range("7..3"), None);
        assert_eq!(parse_range("3"), None);
        assert_eq!(parse_range("a..b"), None);
    }
}
