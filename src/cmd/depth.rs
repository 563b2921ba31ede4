//! `proood depth`: the depth maps of KITTI-layout sequences from their stereo pairs
//! (`image_2` + `image_3`, P2 / P3 of `calib.txt`), written once into the
//! `depth/sequences/<seq>/<frame>.npy` layout (float32 metres, 0 = no depth) so that every
//! later run reads them instead of matching again. The maps are the depth stage's own:
//! both call [`proood_stage_depth::StereoDepth::depth`] with the same settings, and its
//! result does not depend on the thread count, so a run on these files writes the same
//! outputs, byte for byte, as a run that matches the pair itself.
//!
//! Before anything is written every sequence is opened and its first frame checked (right
//! image, P3); existing maps are refused unless `--overwrite`. Every map is written
//! atomically (a temporary sibling renamed into place), so a stopped run leaves whole maps
//! only; running again with `--overwrite` redoes them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use proood_config::resolved::DEFAULT_MIN_DEPTH;
use proood_formats::dataset::Dataset;
use proood_formats::layout::KittiLayout;
use proood_formats::sequence::SequenceReader;
use proood_stage_depth::{LeftImage, StereoDepth};

/// Arguments of `proood depth`.
#[derive(Debug, clap::Args)]
pub struct DepthArgs {
    /// Dataset root in the KITTI layout (sequences/<seq>/image_2, image_3, calib.txt), or a
    /// .mcap packed by `proood mcap pack` (then give --out).
    #[arg(long)]
    pub data: PathBuf,
    /// Sequences, comma-separated, e.g. 00,08.
    #[arg(long)]
    pub sequences: String,
    /// Root to write <depth_dir>/<seq>/<frame>.npy under (default: --data, so that runs on
    /// --data find them).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Dataset descriptor, a built-in name or a .toml (default: DIR/dataset.toml when
    /// present, else semantic-kitti); names the folders.
    #[arg(long)]
    pub dataset: Option<String>,
    /// Frame range START..END (END excluded), as for `proood run`.
    #[arg(long)]
    pub frames: Option<String>,
    /// Matcher threads (default: every core); the maps are the same for any count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Nearest depth the matcher searches, metres: give the run's stages.depth.min_depth if
    /// it sets one, for the same maps.
    #[arg(long, default_value_t = DEFAULT_MIN_DEPTH)]
    pub min_depth: f64,
    /// Replace maps that exist already.
    #[arg(long)]
    pub overwrite: bool,
}

/// The descriptor: `--dataset`, else the root's `dataset.toml` (a packed dataset's attached
/// one), else `semantic-kitti`, as `proood run` chooses it.
fn descriptor(args: &DepthArgs) -> Result<Dataset> {
    let root = &args.data;
    let d = match &args.dataset {
        Some(name) => Dataset::by_name_or_path(name),
        None if root.join("dataset.toml").is_file() => {
            Dataset::from_file(&root.join("dataset.toml"))
        }
        None if proood_formats::packed::is_packed(root)
            && matches!(proood_formats::packed::descriptor_text(root), Ok(Some(_))) =>
        {
            Dataset::from_packed(root)
        }
        None => Dataset::builtin("semantic-kitti"),
    };
    d.context("--dataset: give a built-in descriptor (semantic-kitti, kitti-360, synthetic, ...) or a descriptor .toml")
}

/// Runs `proood depth`.
pub fn run(args: DepthArgs) -> Result<()> {
    if !args.data.is_dir() && !proood_formats::packed::is_packed(&args.data) {
        bail!(
            "--data {}: no such directory or .mcap file; give the dataset root in the KITTI layout (sequences/<seq>/image_2, image_3, calib.txt)",
            args.data.display()
        );
    }
    let out = match (&args.out, proood_formats::packed::is_packed(&args.data)) {
        (Some(o), _) => o.clone(),
        (None, false) => args.data.clone(),
        (None, true) => bail!(
            "--data {} is a packed .mcap, which cannot take new files: give --out DIR (then run with the maps under DIR, e.g. [layout] depth_dir of your descriptor)",
            args.data.display()
        ),
    };
    if !(args.min_depth.is_finite() && (0.5..=100.0).contains(&args.min_depth)) {
        bail!(
            "--min-depth {}: give the nearest depth to find in 0.5..=100 metres (default {DEFAULT_MIN_DEPTH})",
            args.min_depth
        );
    }
    let threads = match args.threads {
        Some(0) => bail!("--threads 0: give at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let range = match &args.frames {
        None => (None, None),
        Some(r) => proood_config::resolve::parse_range(r).with_context(|| format!("--frames {r:?}: write START..END with END excluded, either side optional, e.g. 0..100"))?,
    };
    let dataset = descriptor(&args)?;
    let sequences = super::parse_list(&args.sequences);
    if sequences.is_empty() {
        bail!("--sequences is empty; give e.g. --sequences 00,08");
    }
    let layout = KittiLayout::new(&out, &dataset);

    // Everything checked before the first map is written.
    let mut work: Vec<(SequenceReader, Vec<u32>)> = Vec::new();
    let mut existing: Vec<PathBuf> = Vec::new();
    for seq in &sequences {
        let reader = SequenceReader::open(&args.data, &dataset, seq)
            .with_context(|| format!("sequence {seq} of {}", args.data.display()))?;
        let frames: Vec<u32> = reader
            .frames()
            .iter()
            .copied()
            .filter(|f| range.0.is_none_or(|a| *f >= a) && range.1.is_none_or(|b| *f < b))
            .collect();
        let Some(&first) = frames.first() else {
            bail!(
                "--frames {:?} selects no frame of sequence {seq}",
                args.frames.as_deref().unwrap_or("..")
            )
        };
        check_pair(&reader, first, args.min_depth)?;
        existing.extend(
            frames
                .iter()
                .map(|&f| layout.depth_path(seq, f))
                .filter(|p| p.exists()),
        );
        work.push((reader, frames));
    }
    let total: usize = work.iter().map(|(_, f)| f.len()).sum();
    if let Some(first) = existing.first().filter(|_| !args.overwrite) {
        bail!(
            "{} exists ({} of the {total} maps to write exist); give --overwrite to replace them, or --out another root",
            first.display(),
            existing.len()
        );
    }

    let mut stereo = StereoDepth::new(threads, args.min_depth).map_err(anyhow::Error::msg)?;
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} depth maps, {per_sec}, ETA {eta} {msg}",
        )
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let (mut valid, mut pixels) = (0usize, 0usize);
    for (reader, frames) in &work {
        let seq = reader.name();
        bar.set_message(format!("sequence {seq}"));
        for &f in frames {
            let left = reader.image(f)?;
            let (w, h) = (left.width, left.height);
            let depth = stereo
                .depth(reader, f, LeftImage::Interleaved(&left.data, w, h))
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("sequence {seq} frame {f:06}"))?;
            valid += depth.iter().filter(|z| **z > 0.0).count();
            pixels += depth.len();
            let path = layout.depth_path(seq, f);
            proood_formats::npy::write_npy(&path, &[h as usize, w as usize], &depth)
                .with_context(|| format!("writing {}", path.display()))?;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    println!(
        "proood depth: {total} depth maps of {} in {secs:.1} s ({:.2} s a frame, {threads} threads), {:.1} % of pixels with depth",
        sequences.join(","),
        secs / total.max(1) as f64,
        100.0 * valid as f64 / pixels.max(1) as f64
    );
    println!(
        "  written under {}",
        layout
            .depth_path(&sequences[0], 0)
            .parent()
            .and_then(Path::parent)
            .unwrap_or(&out)
            .display()
    );
    Ok(())
}

/// The pair of frame `frame` can be matched: the right image exists at the left image's
/// size and P2 / P3 make a rectified pair whose range down to `min_depth` the matcher can
/// search.
fn check_pair(reader: &SequenceReader, frame: u32, min_depth: f64) -> Result<()> {
    if !reader.has_image_right(frame) {
        let folder = reader
            .image_right_origin(frame)
            .parent()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        bail!(
            "{}; `proood depth` matches the stereo pair image_2 + image_3: put the right camera's images into {folder} (KITTI odometry colour image_3, rectified like image_2, of its size)",
            reader.missing_right_image(frame)
        );
    }
    let (left, right) = (reader.image(frame)?, reader.image_right(frame)?);
    if (left.width, left.height) != (right.width, right.height) {
        bail!(
            "{}: the right image is {}x{} but the left one is {}x{}",
            reader.image_right_origin(frame).display(),
            right.width,
            right.height,
            left.width,
            left.height
        );
    }
    let rig =
        proood_stereo::StereoRig::from_projections(&reader.calib().p[2], &reader.calib().p[3])
            .map_err(|e| {
                anyhow::anyhow!(
                    "{}: {e}; give the rectified P2 and P3 of the KITTI odometry calib.txt",
                    reader.calib_origin().display()
                )
            })?;
    let levels = rig.disparities_for(min_depth);
    if levels > proood_stereo::MAX_DISPARITIES {
        bail!(
            "{}: --min-depth {min_depth} needs {levels} disparities with this rig (f {:.1} px, baseline {:.3} m), more than the matcher's {}; raise --min-depth",
            reader.calib_origin().display(),
            rig.focal,
            rig.baseline,
            proood_stereo::MAX_DISPARITIES
        );
    }
    Ok(())
}
