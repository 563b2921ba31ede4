//! `proood model`: `info` (parameters and FLOPs per frame of each part of a project model
//! size, laid out like the paper's efficiency table; or what a checkpoint file holds) and
//! `import` (a released ProOOD-SGN `.pth` into this product's checkpoint).

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use proood_model::ModelConfig;
use proood_model::checkpoint::{AnyCheckpoint, NetworkKind};
use proood_model::released::{self, ReleasedConfig, Source};
use sha2::Digest;

/// Arguments of `proood model`.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(Debug, clap::Subcommand)]
enum ModelCommand {
    /// Parameters and FLOPs per frame of each part of a model config; or, given a checkpoint
    /// file, its network, config, source and tensors per part.
    Info {
        /// A preset (tiny, sgn-dense), a model config file (.toml) or a checkpoint
        /// (.safetensors), e.g. `proood model info M.safetensors`. Default: tiny.
        #[arg(value_name = "CONFIG", conflicts_with = "config")]
        what: Option<String>,
        /// The same, as a flag.
        #[arg(long)]
        config: Option<String>,
        /// Camera image WIDTHxHEIGHT the FLOPs are counted for.
        #[arg(long, default_value = "1226x370")]
        image: String,
        /// Print the model config as TOML (a file for `proood train --config`) instead.
        #[arg(long)]
        toml: bool,
    },
    /// Converts a released ProOOD-SGN checkpoint (.pth) into this product's checkpoint,
    /// checking every tensor by name, dtype and shape; nothing is written when a check fails.
    Import {
        /// The released checkpoint (.pth), read with torch.load(weights_only=True).
        #[arg(long = "from", value_name = "FILE.pth")]
        source: PathBuf,
        /// The released network's preset (proood-sgn, proood-sgn-kitti360, or a -small test
        /// variant). Default: the full-size preset whose class count the file's SSC header has.
        #[arg(long)]
        config: Option<String>,
        /// The checkpoint to write. Default: FILE with the extension .safetensors.
        #[arg(long, value_name = "M.safetensors")]
        out: Option<PathBuf>,
        /// The Python with torch that reads the .pth. Default: $PROOOD_PYTHON, else python3.
        #[arg(long)]
        python: Option<PathBuf>,
    },
}

/// Runs the subcommand.
pub fn run(args: ModelArgs) -> Result<()> {
    match args.command {
        ModelCommand::Info {
            what,
            config,
            image,
            toml,
        } => info(what.or(config).as_deref().unwrap_or("tiny"), &image, toml),
        ModelCommand::Import {
            source,
            config,
            out,
            python,
        } => import(&source, config.as_deref(), out, python),
    }
}

fn info(config: &str, image: &str, toml: bool) -> Result<()> {
    if config.ends_with(".safetensors") {
        if toml {
            bail!("--toml prints a model config; {config} is a checkpoint (drop --toml)");
        }
        return info_checkpoint(Path::new(config));
    }
    let c = ModelConfig::preset_or_file(config)?;
    if toml {
        print!("{}", c.to_toml());
        return Ok(());
    }
    let (w, h) = super::synth::parse_image(image)?;
    let s = c.summary([i64::from(h), i64::from(w)]);
    println!(
        "model `{}`: label grid {:?}, feature grid {:?}, {} channels, image {w}x{h}\n",
        c.name, c.label_grid, c.feature_grid, c.feat_channels
    );
    print!("{}", s.to_markdown());
    Ok(())
}

fn info_checkpoint(path: &Path) -> Result<()> {
    let ck = AnyCheckpoint::read(path)?;
    let f = ck.facts();
    let network = match f.kind {
        NetworkKind::Proood => "the project's ProOOD network",
        NetworkKind::ReleasedSgn => "the released ProOOD-SGN",
    };
    println!("{}: {network}, config `{}`", path.display(), f.name);
    println!(
        "  classes {}, label grid {:?}, feature grid {:?}, {} channels",
        f.classes, f.label_grid, f.feature_grid, f.channels
    );
    println!(
        "  voxel {} m, grid origin {:?} m",
        f.voxel_size, f.grid_origin
    );
    let mut groups: Vec<(String, usize, i64)> = Vec::new();
    let mut add = |name: &str, shape: &[i64]| {
        let group = name
            .split('.')
            .take(if name.starts_with("pts_bbox_head.") {
                2
            } else {
                1
            })
            .collect::<Vec<_>>()
            .join(".");
        let values = shape.iter().product::<i64>();
        match groups.iter_mut().find(|g| g.0 == group) {
            Some(g) => {
                g.1 += 1;
                g.2 += values;
            }
            None => groups.push((group, 1, values)),
        }
    };
    match &ck {
        AnyCheckpoint::Proood(c) => {
            for name in c.tensor_names() {
                add(name, &c.tensor_shape(name).unwrap_or_default());
            }
        }
        AnyCheckpoint::Released(c) => {
            let s = c.source();
            println!(
                "  imported from {} (SHA-256 {})",
                if s.file.is_empty() { "?" } else { &s.file },
                if s.sha256.is_empty() { "?" } else { &s.sha256 }
            );
            if let Some(versions) = source_versions(&s.meta) {
                println!("  trained with {versions}");
            }
            for (name, _, shape) in c.tensors() {
                add(name, shape);
            }
        }
    }
    println!("\n| tensors under | count | values |\n|---|---:|---:|");
    let total: i64 = groups.iter().map(|g| g.2).sum();
    for (g, n, v) in &groups {
        println!("| `{g}` | {n} | {v} |");
    }
    println!(
        "| all | {} | {total} |",
        groups.iter().map(|g| g.1).sum::<usize>()
    );
    Ok(())
}

/// The library versions a released checkpoint's `meta` records (mmcv's `mmdet3d_version`,
/// `mmcv_version`, ...), when there are any.
fn source_versions(meta: &str) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(meta).ok()?;
    let parts: Vec<String> = v
        .as_object()?
        .iter()
        .filter(|(k, _)| k.ends_with("_version"))
        .filter_map(|(k, v)| {
            v.as_str()
                .map(|s| format!("{} {s}", k.trim_end_matches("_version")))
        })
        .collect();
    (!parts.is_empty()).then(|| parts.join(", "))
}

fn import(
    source: &Path,
    preset: Option<&str>,
    out: Option<PathBuf>,
    python: Option<PathBuf>,
) -> Result<()> {
    if !source.is_file() {
        bail!(
            "{}: no such file (the released checkpoint, e.g. proood_sgn_semkitti_occ.pth)",
            source.display()
        );
    }
    let out = out.unwrap_or_else(|| source.with_extension("safetensors"));
    if out == source {
        bail!(
            "--out {} is the source itself; name another file",
            out.display()
        );
    }
    let sha256 = file_sha256(source)?;
    let work = tempfile::tempdir().context("cannot create a temporary folder")?;
    let script = work.path().join("read_pth.py");
    std::fs::write(&script, released::READ_PTH_PY).context("cannot write the reader script")?;
    let raw = work.path().join("raw.safetensors");
    let python = python
        .or_else(|| std::env::var_os("PROOOD_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| "python3".into());
    eprintln!("reading {} with {} ...", source.display(), python.display());
    let output = Command::new(&python).arg(&script).arg(source).arg(&raw).output().with_context(|| {
        format!("cannot run {} (a Python with torch reads the .pth: pass --python, or set PROOOD_PYTHON; `source scripts/env.sh` sets it to the project's venv)", python.display())
    })?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        bail!(
            "{}",
            stderr
                .trim()
                .lines()
                .last()
                .unwrap_or("the reader failed without a message")
        );
    }
    let config = match preset {
        Some(name) => ReleasedConfig::preset(name)?,
        None => {
            let c = released::preset_of_raw(&raw).map_err(|e| {
                anyhow::anyhow!("{}: {}", source.display(), strip_path(&e.to_string(), &raw))
            })?;
            eprintln!("{} classes: preset {}", c.num_classes, c.name);
            c
        }
    };
    let expected = released::inference_tensors(&config)?;
    let meta = String::new();
    let file = source
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let summary = released::import(
        &raw,
        &config,
        &expected,
        &Source {
            file,
            sha256: sha256.clone(),
            meta,
        },
        &out,
    )?;
    println!(
        "{}: {} tensors ({:.1} M values) of {} from {} (SHA-256 {sha256}); {} stored-but-unused tensors and {} batch-norm counters checked and left out",
        out.display(),
        summary.kept,
        summary.values as f64 / 1e6,
        config.name,
        source.display(),
        summary.unused,
        summary.counters
    );
    Ok(())
}

/// A message about the temporary conversion, about the source instead.
fn strip_path(message: &str, raw: &Path) -> String {
    message.replace(&format!("{}: ", raw.display()), "")
}

fn file_sha256(path: &Path) -> Result<String> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut hasher = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}
