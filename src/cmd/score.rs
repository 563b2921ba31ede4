//! `proood score`: OOD scores of saved logits / features / prototypes (.npy in, .npy out), for
//! verification and research, through the same function as the pipeline's score stage
//! (`proood_model::score::score_frame`) and the same score flags as `proood run`. The
//! unseen-space floor takes the seen space as a file (`--seen`), the depth-conflict rule the
//! depth points per voxel (`--hits`).

use anyhow::{Context, Result, bail};
use proood_formats::npy::{DType, NpyFile, write_npy};
use proood_model::score::{ScoreInputs, score_frame};
use proood_model::{ScoreOptions, Unseen};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// Arguments of `proood score`.
#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    /// Logits [K, X, Y, Z], float32 .npy.
    #[arg(long)]
    pub logits: PathBuf,
    /// Refined features [C, X, Y, Z], float32 .npy (needed by EchoOOD and its cues).
    #[arg(long)]
    pub feats: Option<PathBuf>,
    /// Global prototypes [K-1, C], float32 .npy; a zero row = uninitialised (needed by EchoOOD).
    #[arg(long)]
    pub prototypes: Option<PathBuf>,
    /// Output score grid [X, Y, Z], float32 .npy (the first method's; with several methods
    /// the others go beside it as <out stem>-<method>.npy).
    #[arg(long)]
    pub out: PathBuf,
    /// The score options (default: EchoOOD as released, every rule off).
    #[command(flatten)]
    pub score: proood_config::ScoreFlags,
    /// The frame's seen space [X, Y, Z], bool or uint8 .npy (nonzero = seen): needed by
    /// `--unseen floor`, which puts every voxel outside it at the grid's minimum score.
    #[arg(long, value_name = "MASK.npy")]
    pub seen: Option<PathBuf>,
    /// The frame's depth points per label voxel [X, Y, Z], uint8 .npy: needed by
    /// `--depth-conflict N`.
    #[arg(long, value_name = "HITS.npy")]
    pub hits: Option<PathBuf>,
    /// The grid's voxel size, metres (for --depth-conflict-height).
    #[arg(long, default_value_t = 0.2)]
    pub voxel_size: f64,
}

/// The depth points per voxel, a uint8 grid of `shape`.
fn load_hits(path: &Path, shape: &[i64]) -> Result<Tensor> {
    let f = open_byte_grid(
        path,
        "--hits",
        &[DType::U8],
        "uint8 depth points per voxel",
        shape,
        "the logits' grid",
    )?;
    Ok(Tensor::from_slice(f.data_bytes()).view(shape))
}

/// The one-byte-per-voxel grid of `flag`'s file: one of `dtypes` (`wanted` names them in the
/// error) and of `shape`, the `grid`'s.
fn open_byte_grid(
    path: &Path,
    flag: &str,
    dtypes: &[DType],
    wanted: &str,
    shape: &[i64],
    grid: &str,
) -> Result<NpyFile> {
    let f = NpyFile::open(path)?;
    if !dtypes.contains(&f.dtype()) {
        bail!(
            "{}: {flag} must be {wanted}, found dtype {:?}",
            path.display(),
            f.dtype()
        );
    }
    let found: Vec<i64> = f.shape().iter().map(|&d| d as i64).collect();
    if found != shape {
        bail!(
            "{}: {flag} has shape {found:?}, {grid} is {shape:?}",
            path.display()
        );
    }
    Ok(f)
}

/// A bool / uint8 mask of `shape` (nonzero = true).
fn load_mask(path: &Path, shape: &[i64]) -> Result<Tensor> {
    let f = open_byte_grid(
        path,
        "--seen",
        &[DType::Bool, DType::U8],
        "a bool or uint8 mask",
        shape,
        "the score grid",
    )?;
    let bytes: Vec<bool> = f.data_bytes().iter().map(|&b| b != 0).collect();
    Ok(Tensor::from_slice(&bytes).view(shape))
}

fn load(path: &Path, ndim: usize, what: &str) -> Result<Tensor> {
    let f = NpyFile::open(path)?;
    if f.shape().len() != ndim {
        bail!(
            "{}: {what} must have {ndim} dimensions, found shape {:?}",
            path.display(),
            f.shape()
        );
    }
    let data = f
        .to_vec::<f32>()
        .with_context(|| format!("{what} must be float32"))?;
    let shape: Vec<i64> = f.shape().iter().map(|&d| d as i64).collect();
    Ok(Tensor::from_slice(&data).view(shape.as_slice()))
}

/// Computes the scores and writes them.
pub fn run(args: ScoreArgs) -> Result<()> {
    if !(args.voxel_size.is_finite() && args.voxel_size > 0.0) {
        bail!(
            "--voxel-size {}: give the grid's voxel edge in metres, e.g. 0.2",
            args.voxel_size
        );
    }
    let mut given = args.score.clone();
    // `--seen` alone means the floor, as before the flag group existed.
    if args.seen.is_some() && given.unseen.is_none() {
        given.unseen = Some(Unseen::Floor);
    }
    let opts = given.apply(&ScoreOptions::default(), args.voxel_size)?;
    let logits = load(&args.logits, 4, "--logits")?;
    let grid = logits.size()[1..].to_vec();
    let feats = args
        .feats
        .as_deref()
        .map(|p| load(p, 4, "--feats"))
        .transpose()?;
    let protos = args
        .prototypes
        .as_deref()
        .map(|p| load(p, 2, "--prototypes"))
        .transpose()?;
    if opts.needs_features() && (feats.is_none() || protos.is_none()) {
        bail!("--method {} needs --feats and --prototypes", opts.primary());
    }
    let hits = match (&args.hits, opts.needs_hits()) {
        (None, false) => None,
        (None, true) => bail!(
            "--depth-conflict {} needs --hits (the depth points per voxel)",
            opts.depth_conflict
        ),
        (Some(path), false) => bail!(
            "--hits {} needs --depth-conflict N > 0 (the depth points a voxel must hold)",
            path.display()
        ),
        (Some(path), true) => Some(load_hits(path, &grid)?),
    };
    let seen = match (&args.seen, opts.needs_seen()) {
        (None, false) => None,
        (None, true) => bail!("--unseen floor needs --seen (the frame's seen space)"),
        (Some(path), false) => bail!(
            "--seen {} with --unseen keep: drop one of them",
            path.display()
        ),
        (Some(path), true) => Some(load_mask(path, &grid)?),
    };
    let inputs = ScoreInputs {
        logits: &logits,
        classes: None,
        features: feats.as_ref(),
        prototypes: protos.as_ref(),
        hits: hits.as_ref(),
        seen: seen.as_ref(),
        voxel_size: args.voxel_size,
    };
    let scored = score_frame(&inputs, &opts)?;
    let shape: Vec<usize> = grid.iter().map(|&d| d as usize).collect();
    for (i, (method, s)) in scored.scores.iter().enumerate() {
        let path = if i == 0 {
            args.out.clone()
        } else {
            sibling(&args.out, method.name())
        };
        let data = Vec::<f32>::try_from(
            &s.to_device(tch::Device::Cpu)
                .to_kind(tch::Kind::Float)
                .contiguous()
                .view([-1]),
        )?;
        write_npy(&path, &shape, &data)?;
        eprintln!("wrote {} ({method}, shape {shape:?})", path.display());
    }
    Ok(())
}

/// `<dir>/<stem>-<method>.npy` beside `out`.
fn sibling(out: &Path, method: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map_or_else(|| "scores".into(), |s| s.to_string_lossy().into_owned());
    out.with_file_name(format!("{stem}-{method}.npy"))
}
