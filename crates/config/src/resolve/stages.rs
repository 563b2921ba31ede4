//! `[stages.*]`: threads, device and queue depth of every stage, the decoder's prefetch and
//! the depth stage's source: its TorchScript model, or the stereo matcher's nearest depth.

use std::path::PathBuf;

use super::{Ctx, Src, absolute};
use crate::error::ConfigError;
use crate::file::DepthSource;
use crate::resolved::{DEFAULT_MIN_DEPTH, DepthSettings, StageName, StageSettings};
use proood_model::Precision;

/// `stages.depth.model`, checked to exist.
pub(crate) fn depth_model(ctx: &Ctx<'_>) -> Result<Option<PathBuf>, ConfigError> {
    let Some(p) = &ctx.file.stages.depth.model else {
        return Ok(None);
    };
    let p = absolute(&ctx.base, p);
    if !p.is_file() {
        return Err(ctx.from_file("stages.depth.model").err(p.display(), "no such file", "give a TorchScript file (torch.jit.save), or remove the key to use the precomputed depth maps or the stereo pair"));
    }
    Ok(Some(p))
}

/// `stages.depth.source` (with `model`, which means `"model"`) and `min_depth`, checked to
/// agree with each other. Each sequence's source is settled against its files by
/// [`super::dataset`].
pub(crate) fn depth_settings(
    ctx: &Ctx<'_>,
    depth_model: Option<&PathBuf>,
) -> Result<DepthSettings, ConfigError> {
    let d = &ctx.file.stages.depth;
    let source = match (d.source, depth_model) {
        (Some(DepthSource::Model), None) => {
            return Err(ctx.from_file("stages.depth.source").err(
                "\"model\"",
                "needs the TorchScript file stages.depth.model",
                "set stages.depth.model = \"PATH.pt\", or choose source = \"file\" or \"stereo\"",
            ));
        }
        (Some(s @ (DepthSource::File | DepthSource::Stereo | DepthSource::Points)), Some(m)) => {
            return Err(ctx.from_file("stages.depth.source").err(
                format!("\"{}\"", s.name()),
                format!(
                    "contradicts stages.depth.model = {} (a depth model is source \"model\")",
                    m.display()
                ),
                "remove stages.depth.model, or set source = \"model\" (or leave source out)",
            ));
        }
        (None, Some(_)) => Some(DepthSource::Model),
        (s, _) => s,
    };
    let min_depth = match d.min_depth {
        None => DEFAULT_MIN_DEPTH,
        Some(v) if !(v.is_finite() && (0.5..=100.0).contains(&v)) => {
            return Err(ctx.from_file("stages.depth.min_depth").err(
                v,
                "is not a depth in 0.5..=100 metres",
                "give the nearest depth the stereo matcher should find, e.g. 2.5",
            ));
        }
        Some(v) => {
            if let Some(s @ (DepthSource::File | DepthSource::Model | DepthSource::Points)) = source
            {
                return Err(ctx.from_file("stages.depth.min_depth").err(
                    v,
                    format!(
                        "applies to source = \"stereo\" only, and the source is \"{}\"",
                        s.name()
                    ),
                    "remove stages.depth.min_depth, or set source = \"stereo\"",
                ));
            }
            v
        }
    };
    Ok(DepthSettings { source, min_depth })
}

/// `source = "points"`: the released network only, every sequence of the run on point files,
/// and no score rule that needs a depth map (the seen space is traced along its pixels).
pub(crate) fn check_points(
    ctx: &Ctx<'_>,
    plans: &[crate::resolved::SequencePlan],
    model: &crate::resolved::ModelFacts,
    score: &proood_model::ScoreOptions,
) -> Result<(), ConfigError> {
    if !plans.iter().any(|p| p.depth == DepthSource::Points) {
        return Ok(());
    }
    let key = ctx.from_file("stages.depth.source");
    if model.network != proood_model::NetworkKind::ReleasedSgn {
        return Err(key.err(
            "\"points\"",
            format!("point files feed the released network's depth branch, and the model `{}` lifts the image with a depth map", model.name),
            "use an imported released checkpoint (`proood model import`), or a depth source (\"file\", \"stereo\", \"model\")",
        ));
    }
    if score.needs_seen() {
        return Err(key.err(
            "\"points\"",
            "`[score] unseen = \"floor\"` needs a depth map (the seen space is traced along its pixels), and point files have none",
            "set unseen = \"keep\", or a depth source (\"file\", \"stereo\")",
        ));
    }
    Ok(())
}

/// A model stage's precision: `--precision`, else its `precision`, else fp32. bf16 is the
/// released network's (the project's networks compute in float32) and not the score stage's
/// (`--precision` leaves the score stage at fp32).
fn precision(
    ctx: &Ctx<'_>,
    model: &crate::resolved::ModelFacts,
    stage: StageName,
    file: Option<Precision>,
) -> Result<Precision, ConfigError> {
    let key = format!("stages.{stage}.precision");
    if stage == StageName::Score {
        return match file {
            Some(Precision::Bf16) => Err(ctx.from_file(&key).err(
                "\"bf16\"",
                "the score stage computes EchoOOD and the metrics' inputs in float32",
                "remove stages.score.precision (bf16 applies to lift, refine and backbone)",
            )),
            _ => Ok(Precision::Fp32),
        };
    }
    let (p, src) = ctx.pick(
        &ctx.cli.precision,
        "--precision",
        &file,
        &key,
        Precision::Fp32,
    );
    if p == Precision::Bf16 && model.network != proood_model::NetworkKind::ReleasedSgn {
        return Err(src.err(
            "\"bf16\"",
            format!(
                "bf16 is implemented for the released network, and the model `{}` computes in float32",
                model.name
            ),
            "use an imported released checkpoint (`proood model import`), or precision = \"fp32\"",
        ));
    }
    Ok(p)
}

/// The most replicas of one stage.
pub const MAX_REPLICAS: usize = 64;

/// The stages that may run as several replicas: every one between the source and the sink
/// (decode reads each sequence in order; metrics accumulates the whole run).
pub const REPLICABLE: [StageName; 5] = [
    StageName::Depth,
    StageName::Lift,
    StageName::Refine,
    StageName::Backbone,
    StageName::Score,
];

/// Each stage's replicas: `--replicas STAGE=N`, else `stages.<name>.replicas`, else 1; one
/// each when the stages run in line (`sequential`, `proood infer`).
pub(crate) fn replicas(
    ctx: &Ctx<'_>,
    stages: &mut [StageSettings],
    transport: crate::resolved::Transport,
) -> Result<(), ConfigError> {
    let s = &ctx.file.stages;
    let file = |name: StageName| match name {
        StageName::Depth => s.depth.replicas,
        StageName::Lift => s.lift.replicas,
        StageName::Refine => s.refine.replicas,
        StageName::Backbone => s.backbone.replicas,
        StageName::Score => s.score.replicas,
        StageName::Decode | StageName::Metrics => None,
    };
    let mut cli: Vec<(StageName, usize)> = Vec::new();
    for value in &ctx.cli.replicas {
        cli.push(parse_replicas(ctx, value)?);
    }
    for settings in stages.iter_mut() {
        let name = settings.name;
        let key = format!("stages.{name}.replicas");
        let n = match cli.iter().rev().find(|(s, _)| *s == name) {
            Some((_, n)) => *n,
            None => match file(name) {
                Some(n) if n == 0 || n > MAX_REPLICAS => {
                    return Err(ctx.from_file(&key).err(
                        n,
                        format!("must be in 1..={MAX_REPLICAS}"),
                        "give the number of processes of the stage, e.g. 2",
                    ));
                }
                Some(n) => n,
                None => 1,
            },
        };
        settings.replicas = if transport == crate::resolved::Transport::Sequential {
            1
        } else {
            n
        };
    }
    Ok(())
}

/// One `--replicas STAGE=N`.
fn parse_replicas(ctx: &Ctx<'_>, value: &str) -> Result<(StageName, usize), ConfigError> {
    let src = ctx.from_cli("--replicas");
    let names = REPLICABLE.map(|n| n.as_str()).join(", ");
    let Some((stage, n)) = value.split_once('=') else {
        return Err(src.err(
            value,
            "is not of the form STAGE=N",
            format!("give e.g. --replicas score=2 (STAGE: {names})"),
        ));
    };
    let stage: StageName = match stage.trim().parse() {
        Ok(s) if REPLICABLE.contains(&s) => s,
        Ok(s) => {
            return Err(src.err(
                value,
                format!(
                    "the {s} stage runs as one process ({})",
                    if s == StageName::Decode {
                        "it reads each sequence in order"
                    } else {
                        "it accumulates the whole run"
                    }
                ),
                format!("replicate one of {names}"),
            ));
        }
        Err(_) => {
            return Err(src.err(
                value,
                format!("`{}` is not a stage", stage.trim()),
                format!("name one of {names}"),
            ));
        }
    };
    match n.trim().parse::<usize>() {
        Ok(n) if (1..=MAX_REPLICAS).contains(&n) => Ok((stage, n)),
        _ => Err(src.err(
            value,
            format!("N must be a number in 1..={MAX_REPLICAS}"),
            "give the number of processes of the stage, e.g. score=2",
        )),
    }
}

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    model: &crate::resolved::ModelFacts,
    depth_model: Option<PathBuf>,
    depth: DepthSettings,
) -> Result<Vec<StageSettings>, ConfigError> {
    let (s, cli) = (&ctx.file.stages, ctx.cli);
    let positive = |key: &str, v: Option<usize>, default: usize| -> Result<usize, ConfigError> {
        match v {
            Some(0) => {
                Err(ctx
                    .from_file(key)
                    .err(0, "must be at least 1", "give a positive number"))
            }
            Some(n) if n > 256 => {
                Err(ctx
                    .from_file(key)
                    .err(n, "is more than 256", "give a smaller number"))
            }
            Some(n) => Ok(n),
            None => Ok(default),
        }
    };
    let device = |key: &str, v: &Option<String>| -> Result<String, ConfigError> {
        let (d, src): (String, Src) = ctx.pick(&cli.device, "--device", v, key, "cpu".to_owned());
        crate::device::parse_device(&d).map_err(|e| match e {
            ConfigError::Key { problem, fix, .. } => src.err(format!("{d:?}"), problem, fix),
            other => other,
        })?;
        Ok(d)
    };
    let threads = |key: &str, v: Option<usize>| -> Result<usize, ConfigError> {
        match cli.threads {
            Some(0) => Err(ctx.from_cli("--threads").err(
                0,
                "must be at least 1",
                "give a positive number",
            )),
            Some(n) => Ok(n),
            None => positive(key, v, 1),
        }
    };
    let mut out = vec![
        StageSettings {
            name: StageName::Decode,
            threads: positive("stages.decode.threads", s.decode.threads, 2)?,
            device: "cpu".into(),
            precision: Precision::Fp32,
            queue_depth: 0,
            replicas: 1,
            prefetch: positive("stages.decode.prefetch", s.decode.prefetch, 4)?,
            model: None,
            depth: None,
        },
        StageSettings {
            name: StageName::Depth,
            threads: threads("stages.depth.threads", s.depth.threads)?,
            device: device("stages.depth.device", &s.depth.device)?,
            precision: Precision::Fp32,
            queue_depth: positive("stages.depth.queue_depth", s.depth.queue_depth, 2)?,
            replicas: 1,
            prefetch: 0,
            model: depth_model,
            depth: Some(depth),
        },
    ];
    for (name, sec) in [
        (StageName::Lift, &s.lift),
        (StageName::Refine, &s.refine),
        (StageName::Backbone, &s.backbone),
        (StageName::Score, &s.score),
    ] {
        out.push(StageSettings {
            name,
            threads: threads(&format!("stages.{name}.threads"), sec.threads)?,
            device: device(&format!("stages.{name}.device"), &sec.device)?,
            precision: precision(ctx, model, name, sec.precision)?,
            queue_depth: positive(&format!("stages.{name}.queue_depth"), sec.queue_depth, 2)?,
            replicas: 1,
            prefetch: 0,
            model: None,
            depth: None,
        });
    }
    out.push(StageSettings {
        name: StageName::Metrics,
        threads: 1,
        device: "cpu".into(),
        precision: Precision::Fp32,
        queue_depth: positive("stages.metrics.queue_depth", s.metrics.queue_depth, 2)?,
        replicas: 1,
        prefetch: 0,
        model: None,
        depth: None,
    });
    Ok(out)
}
