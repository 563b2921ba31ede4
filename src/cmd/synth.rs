//! `proood synth`: write the synthetic VAA-KITTI-style benchmark.

use anyhow::{Context, Result, bail};
use proood_synth::SynthConfig;
use std::path::PathBuf;

/// Arguments of `proood synth`.
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Output dataset root (SemanticKITTI layout: sequences/, labels/, depth/).
    #[arg(long)]
    pub out: PathBuf,
    /// Sequences to generate.
    #[arg(long, default_value = "00,01,07")]
    pub sequences: String,
    /// Frames per sequence.
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Sequences that get planted anomalies (OOD id 20); the others contain none.
    #[arg(long, default_value = "07")]
    pub ood_sequences: String,
    /// Random seed: the same seed gives byte-identical files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Label grid X,Y,Z (voxel size scales to keep the 51.2 x 51.2 x 6.4 m extent).
    #[arg(long, default_value = "256,256,32")]
    pub grid: String,
    /// Camera image WIDTHxHEIGHT.
    #[arg(long, default_value = "1226x370")]
    pub image: String,
    /// Write ground truth every N-th frame (SemanticKITTI has it every 5th).
    #[arg(long, default_value_t = 1)]
    pub gt_every: usize,
    /// Also render the stereo pair's right camera (P3, 0.53 m right of camera 2) into
    /// sequences/<seq>/image_3/, for `[stages.depth] source = "stereo"` and `proood depth`.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set, value_name = "true|false")]
    pub right_camera: bool,
}

impl SynthArgs {
    /// The library configuration of these arguments.
    pub fn config(&self) -> Result<SynthConfig> {
        let sequences = super::parse_list(&self.sequences);
        if sequences.is_empty() {
            bail!("--sequences is empty; give e.g. --sequences 00,01,07");
        }
        let ood_sequences = super::parse_list(&self.ood_sequences);
        if let Some(s) = ood_sequences.iter().find(|s| !sequences.contains(s)) {
            bail!(
                "--ood-sequences names {s}, which is not in --sequences {}",
                self.sequences
            );
        }
        if self.frames == 0 {
            bail!("--frames must be at least 1");
        }
        if self.gt_every == 0 {
            bail!("--gt-every must be at least 1");
        }
        Ok(SynthConfig {
            out: self.out.clone(),
            sequences,
            ood_sequences,
            frames: self.frames,
            seed: self.seed,
            grid: parse_grid(&self.grid)?,
            image: parse_image(&self.image)?,
            gt_every: self.gt_every,
            right_camera: self.right_camera,
        })
    }
}

/// Parses "256,256,32"; each dimension even (for the 1:2 labels) and at least 8.
pub fn parse_grid(s: &str) -> Result<[usize; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let dims: Vec<usize> = parts
        .iter()
        .map(|p| p.parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(|| {
            format!("--grid {s:?}: expected three integers X,Y,Z such as 256,256,32")
        })?;
    let [x, y, z] = dims[..] else {
        bail!("--grid {s:?}: expected three integers X,Y,Z such as 256,256,32")
    };
    if [x, y, z].iter().any(|&d| d < 4 || d % 2 != 0) {
        bail!(
            "--grid {s:?}: every dimension must be even and at least 4 (the 1:2 labels halve it)"
        );
    }
    Ok([x, y, z])
}

/// Parses "1226x370".
pub fn parse_image(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--image {s:?}: expected WIDTHxHEIGHT such as 1226x370"))?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("--image {s:?}: bad width"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("--image {s:?}: bad height"))?;
    if w < 16 || h < 16 || w > 8192 || h > 8192 {
        bail!("--image {s:?}: width and height must be in 16..=8192");
    }
    Ok((w, h))
}

/// Generates the dataset and prints its summary.
pub fn run(args: SynthArgs) -> Result<()> {
    let cfg = args.config()?;
    let started = std::time::Instant::now();
    let progress = |seq: &str, done: usize, total: usize| {
        eprint!("\rsynth: sequence {seq}: frame {done}/{total}   ");
        if done == total {
            eprintln!();
        }
    };
    let summary = proood_synth::generate(&cfg, &progress)
        .with_context(|| format!("writing the synthetic dataset to {}", cfg.out.display()))?;
    write_descriptor(&cfg)?;
    println!("{summary}");
    println!(
        "wrote {} in {:.1} s",
        cfg.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Writes `OUT/dataset.toml`: the synthetic descriptor with this run's grid, so `proood eval`
/// and the pipeline read the dataset with the right grid without being told.
fn write_descriptor(cfg: &SynthConfig) -> Result<()> {
    let grid = proood_formats::grid::GridSpec::kitti_extent(cfg.grid);
    let text = format!(
        "# Written by `proood synth`: the descriptor of this dataset (the built-in `synthetic`\n\
         # one with the grid it was generated at).\n\
         extends = \"synthetic\"\nname = \"synthetic\"\n\n[grid]\ndims = [{}, {}, {}]\nvoxel_size = {}\norigin = [{:.1}, {:.1}, {:.1}]\n",
        grid.dims[0],
        grid.dims[1],
        grid.dims[2],
        grid.voxel_size,
        grid.origin[0],
        grid.origin[1],
        grid.origin[2]
    );
    proood_formats::atomic::write_bytes(&cfg.out.join("dataset.toml"), text.as_bytes())?;
    Ok(())
}
