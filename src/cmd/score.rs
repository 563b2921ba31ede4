//! `proood score`: one OOD score of saved logits / features / prototypes (.npy in, .npy out),
//! for verification and research; the pipeline's score stage calls the same code.

use anyhow::{Context, Result, bail};
use proood_formats::npy::{NpyFile, write_npy};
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
    let s = proood_model::score::score(method, &logits, feats.as_ref(), protos.as_ref(), &opts)?;
    let shape: Vec<usize> = s.size().iter().map(|&d| d as usize).collect();
    let data = proood_engine::infer::to_f32_vec(&s)?;
    write_npy(&args.out, &shape, &data)?;
    eprintln!("wrote {} ({method}, shape {shape:?})", args.out.display());
    Ok(())
}
