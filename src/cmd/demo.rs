//! `proood demo`: the README's demo. Synthesises a small OOD sequence (planted anomalies,
//! a seed the shipped model never saw), runs the shipped model over it, and prints where
//! the predictions, OOD maps and report are, with the headline metrics.

use anyhow::{Context, Result, bail};
use proood_engine::infer::{InferOptions, infer};
use proood_model::{ScoreMethod, ScoreOptions};
use std::path::{Path, PathBuf};

/// Arguments of `proood demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the demo writes its dataset and outputs.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Frames of the synthetic OOD sequence.
    #[arg(long, default_value_t = 6)]
    pub frames: usize,
    /// Checkpoint (default: the shipped models/tiny.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// libtorch intra-op threads.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
}

/// The shipped checkpoint: `models/tiny.safetensors` under the working directory, else
/// beside the sources this binary was built from.
pub fn shipped_model() -> PathBuf {
    let local = PathBuf::from("models/tiny.safetensors");
    if local.is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/tiny.safetensors")
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let model = args.model.clone().unwrap_or_else(shipped_model);
    if !model.is_file() {
        bail!("the demo needs a trained checkpoint: {} does not exist (see models/README.md)", model.display());
    }
    let data = args.out.join("data");
    let outputs = args.out.join("run");
    println!("1/2 synthesising an OOD sequence with planted anomalies -> {}", data.display());
    let synth = super::synth::SynthArgs {
        out: data.clone(),
        sequences: "07".into(),
        frames: args.frames.max(1),
        ood_sequences: "07".into(),
        seed: 2026,
        grid: "256,256,32".into(),
        image: "1226x370".into(),
        gt_every: 1,
    };
    super::synth::run(synth)?;
    println!("2/2 running {} over it -> {}", model.display(), outputs.display());
    let dataset = super::eval::resolve_dataset(None, &data)?;
    let opts = InferOptions {
        data: data.clone(),
        dataset,
        sequences: vec!["07".into()],
        model: model.clone(),
        out: outputs.clone(),
        method: ScoreMethod::Echo,
        score: ScoreOptions::default(),
        device: tch::Device::Cpu,
        threads: args.threads.max(1),
        radii_m: vec![0.8, 1.0, 1.2],
    };
    let (metrics, info) = infer(&opts, &|_, done, total| eprint!("\r  frame {done}/{total}   "))
        .with_context(|| format!("running {} on {}", model.display(), data.display()))?;
    eprintln!();
    println!("\n{} frames in {:.1} s ({:.2} fps)", info.frames_written, info.seconds, info.fps);
    if let Some(m) = &metrics {
        let f = |v: Option<f64>| v.map(|x| format!("{:.2}", 100.0 * x)).unwrap_or_else(|| "n/a".into());
        println!("SSC: IoU {:.2}  mIoU {:.2}  tail mIoU {}", 100.0 * m.ssc.iou, 100.0 * m.ssc.miou, f(m.ssc.tail_miou));
        let r = &m.ood.auprc_r_standard;
        println!(
            "OOD (EchoOOD): AuROC {}  AuPRC_r 0.8/1.0/1.2 m (standard) {} / {} / {}",
            f(m.ood.auroc),
            f(r.get("0.8").copied().flatten()),
            f(r.get("1.0").copied().flatten()),
            f(r.get("1.2").copied().flatten())
        );
    }
    println!("\noutputs:");
    println!("  predictions  {}/sequences/07/predictions/<frame>.label", outputs.display());
    println!("  OOD maps     {}/sequences/07/ood/<frame>.npy", outputs.display());
    println!("  report       {}/report.json, {}/report.md", outputs.display(), outputs.display());
    println!("  camera images of the input: {}/sequences/07/image_2/", data.display());
    Ok(())
}
