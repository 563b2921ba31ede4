//! `proood score`: one OOD score of saved logits / features / prototypes (.npy in, .npy out),
//! for verification and research; the pipeline's score stage calls the same code. `--seen`
//! applies the unseen-space floor of `--unseen floor` with a mask given as a file, `--hits`
//! the depth-conflict rule of `--depth-conflict N` with the depth points per voxel as a file.

use anyhow::{Context, Result, bail};
use proood_formats::npy::{DType, NpyFile, write_npy};
use proood_model::ScoreMethod;
use std::path::{Path, PathBuf};
use tch::Tensor;

/// Arguments of `proood score`.
#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    /// Logits [K, X, Y, Z], float32 .npy.
    #[arg(long)]
    pub logits: PathBuf,
    /// Refined features [C, X, Y, Z], float32 .npy (needed by echo).
    #[arg(long)]
    pub feats: Option<PathBuf>,
    /// Global prototypes [K-1, C], float32 .npy; a zero row = uninitialised (needed by echo).
    #[arg(long)]
    pub prototypes: Option<PathBuf>,
    /// Output score grid [X, Y, Z], float32 .npy.
    #[arg(long)]
    pub out: PathBuf,
    /// echo, msp, maxlogit, entropy, energy or ass.
    #[arg(long, default_value = "echo")]
    pub method: String,
    /// EchoOOD's form.
    #[command(flatten)]
    pub echo: super::infer::EchoArgs,
    /// The frame's seen space [X, Y, Z], bool or uint8 .npy (nonzero = seen): voxels outside it
    /// are floored to the grid's minimum score, as `--unseen floor` does in `proood infer`.
    #[arg(long, value_name = "MASK.npy")]
    pub seen: Option<PathBuf>,
    /// The frame's depth points per label voxel [X, Y, Z], uint8 .npy: with --depth-conflict N,
    /// predicted-empty voxels holding N or more just above the predicted ground are scored as
    /// occupied, as in `proood infer --depth-conflict N`.
    #[arg(long, value_name = "HITS.npy")]
    pub hits: Option<PathBuf>,
    /// The depth-conflict rule's depth points (needs --hits); 0: off.
    #[arg(long, default_value_t = 0)]
    pub depth_conflict: u8,
    /// The rule's highest voxel above the column's ground, metres.
    #[arg(long, default_value_t = proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT)]
    pub depth_conflict_height: f64,
    /// The grid's voxel size, metres (for --depth-conflict-height).
    #[arg(long, default_value_t = 0.2)]
    pub voxel_size: f64,
}

/// The depth points per voxel, a uint8 grid of `shape`.
fn load_hits(path: &Path, shape: &[i64]) -> Result<Tensor> {
    let f = open_byte_grid(path, "--hits", &[DType::U8], "uint8 depth points per voxel", shape, "the logits' grid")?;
    Ok(Tensor::from_slice(f.data_bytes()).view(shape))
}

/// The one-byte-per-voxel grid of `flag`'s file: one of `dtypes` (`wanted` names them in the
/// error) and of `shape`, the `grid`'s.
fn open_byte_grid(path: &Path, flag: &str, dtypes: &[DType], wanted: &str, shape: &[i64], grid: &str) -> Result<NpyFile> {
    let f = NpyFile::open(path)?;
    if !dtypes.contains(&f.dtype()) {
        bail!("{}: {flag} must be {wanted}, found dtype {:?}", path.display(), f.dtype());
    }
    let found: Vec<i64> = f.shape().iter().map(|&d| d as i64).collect();
    if found != shape {
        bail!("{}: {flag} has shape {found:?}, {grid} is {shape:?}", path.display());
    }
    Ok(f)
}

/// A bool / uint8 mask of `shape` (nonzero = true).
fn load_mask(path: &Path, shape: &[i64]) -> Result<Tensor> {
    let f = open_byte_grid(path, "--seen", &[DType::Bool, DType::U8], "a bool or uint8 mask", shape, "the score grid")?;
    let bytes: Vec<bool> = f.data_bytes().iter().map(|&b| b != 0).collect();
    Ok(Tensor::from_slice(&bytes).view(shape))
}

fn load(path: &Path, ndim: usize, what: &str) -> Result<Tensor> {
    let f = NpyFile::open(path)?;
    if f.shape().len() != ndim {
        bail!("{}: {what} must have {ndim} dimensions, found shape {:?}", path.display(), f.shape());
    }
    let data = f.to_vec::<f32>().with_context(|| format!("{what} must be float32"))?;
    let shape: Vec<i64> = f.shape().iter().map(|&d| d as i64).collect();
    Ok(Tensor::from_slice(&data).view(shape.as_slice()))
}

/// Computes the score and writes it.
pub fn run(args: ScoreArgs) -> Result<()> {
    let method: ScoreMethod = args.method.parse()?;
    let opts = args.echo.score_options()?;
    let logits = load(&args.logits, 4, "--logits")?;
    let feats = args.feats.as_deref().map(|p| load(p, 4, "--feats")).transpose()?;
    let protos = args.prototypes.as_deref().map(|p| load(p, 2, "--prototypes")).transpose()?;
    if method.needs_features() && (feats.is_none() || protos.is_none()) {
        bail!("--method {method} needs --feats and --prototypes");
    }
    let logits = match (&args.hits, args.depth_conflict) {
        (None, 0) => logits,
        (None, _) => bail!("--depth-conflict {} needs --hits (the depth points per voxel)", args.depth_conflict),
        (Some(path), n) => {
            if n == 0 {
                bail!("--hits {} needs --depth-conflict N > 0 (the depth points a voxel must hold)", path.display());
            }
            if !(args.voxel_size > 0.0 && proood_model::score::DepthConflict::height_is_valid(args.depth_conflict_height, args.voxel_size)) {
                bail!("--depth-conflict-height {} and --voxel-size {}: give a voxel size > 0 and a height of at least one voxel", args.depth_conflict_height, args.voxel_size);
            }
            let opts = proood_model::ScoreOptions { depth_conflict: n, depth_conflict_height: args.depth_conflict_height, ..opts.clone() };
            let hits = load_hits(path, &logits.size()[1..])?;
            proood_model::score::occupy_depth_conflicts(&logits, &proood_model::score::predicted_classes(&logits), &hits, &opts.depth_conflict_rule(args.voxel_size))?.0
        }
    };
    let mut s = proood_model::score::score(method, &logits, feats.as_ref(), protos.as_ref(), &opts)?;
    if let Some(path) = &args.seen {
        s = proood_model::score::floor_unseen(&s, &load_mask(path, &s.size())?)?;
    }
    let shape: Vec<usize> = s.size().iter().map(|&d| d as usize).collect();
    let data = proood_engine::infer::to_f32_vec(&s)?;
    write_npy(&args.out, &shape, &data)?;
    eprintln!("wrote {} ({method}, shape {shape:?})", args.out.display());
    Ok(())
}
