//! `[dataset]`: the dataset root (a folder or a packed `.mcap`), its descriptor, the
//! sequences and the frames of the run (the range, then the shard's share), and a check that
//! every sequence can be read and has depth maps when no depth model computes them.

use std::path::{Path, PathBuf};

use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;

use super::{Ctx, Src, absolute};
use crate::error::ConfigError;
use crate::resolved::{SequencePlan, Shard};

/// The resolved `[dataset]` section.
pub(crate) struct DatasetPart {
    pub root: PathBuf,
    pub descriptor: String,
    pub dataset: Dataset,
    pub readers: Vec<SequenceReader>,
    pub plans: Vec<SequencePlan>,
}

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    shard: Option<Shard>,
    depth_model: bool,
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
    if let Some(Shard { index, count }) = shard {
        let n = all.len();
        let (a, b) = (
            index as usize * n / count as usize,
            (index as usize + 1) * n / count as usize,
        );
        all = all[a..b].to_vec();
    }

    let mut plans = Vec::new();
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
        if !depth_model && !selected.is_empty() && !r.has_depth(probe) {
            return Err(seq_src.err(
                r.name(),
                format!("no precomputed depth map {}", r.depth_path(probe).display()),
                "compute the depth maps (depth/sequences/<seq>/<frame>.npy, float32 metres), or set stages.depth.model to a TorchScript depth model",
            ));
        }
        plans.push(SequencePlan {
            name: r.name().to_owned(),
            image_size: (image.width, image.height),
            todo: selected.clone(),
            selected,
        });
    }
    Ok(DatasetPart {
        root,
        descriptor,
        dataset,
        readers,
        plans,
    })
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

/// `"START..END"` with either side optional.
pub(crate) fn parse_range(s: &str) -> Option<(Option<u32>, Option<u32>)> {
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
