//! parse -> resolve: `pipeline.toml` plus command-line [`Overrides`] into a
//! [`ResolvedPipeline`], checking everything that can be checked before a process starts:
//! unknown keys, values, that every file and folder exists, that the checkpoint's grid and
//! classes fit the dataset, that every sequence has images (and depth maps unless a depth
//! model is given), and that the edges' shared memory fits `/dev/shm`. The first problem
//! found is returned as one error naming the key and the fix.

use std::path::{Path, PathBuf};

use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_model::{Checkpoint, ScoreMethod};

use crate::error::PipelineError;
use crate::file::PipelineFile;
use crate::overrides::{Overrides, shard_from};
use crate::resolved::{
    EdgePlan, McapOutput, ModelFacts, OnFrameError, ResolvedPipeline, SequencePlan, Shard, StageName, StageSettings, Transport,
    edge_name,
};
use crate::resume::{Fingerprint, frame_complete};
use crate::schema::{Shapes, max_message_len};

/// Where a value came from, for error messages.
#[derive(Clone)]
struct Src {
    origin: String,
    key: String,
}

impl Src {
    fn err(&self, value: impl std::fmt::Display, problem: impl Into<String>, fix: impl Into<String>) -> PipelineError {
        PipelineError::key(&self.origin, &self.key, value, problem, fix)
    }
}

/// Parses `pipeline.toml` text (`path` names it in errors).
pub fn parse(text: &str, path: &Path) -> Result<PipelineFile, PipelineError> {
    toml::from_str(text).map_err(|e| PipelineError::Toml {
        path: path.to_owned(),
        detail: format!(
            "{}Fix: correct the key or value above; every key is documented in the default pipeline.toml",
            e.to_string().trim_end().to_owned() + "\n"
        ),
    })
}

/// Reads and parses a `pipeline.toml`.
pub fn read(path: &Path) -> Result<PipelineFile, PipelineError> {
    let text = std::fs::read_to_string(path).map_err(|e| PipelineError::Io { path: path.to_owned(), source: e })?;
    parse(&text, path)
}

/// Resolves `file` (read from `file_path`, or all defaults when `None`) with `cli` on top.
/// `env` gives environment variables (the shard of a cluster job).
pub fn resolve(
    file: &PipelineFile,
    file_path: Option<&Path>,
    cli: &Overrides,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<ResolvedPipeline, PipelineError> {
    let cwd = std::env::current_dir().map_err(|e| PipelineError::Io { path: ".".into(), source: e })?;
    let file_origin = match file_path {
        Some(p) => format!("{}: ", p.display()),
        None => "defaults: ".to_owned(),
    };
    let base = file_path.and_then(Path::parent).map(|p| if p.as_os_str().is_empty() { cwd.clone() } else { absolute(&cwd, p) }).unwrap_or_else(|| cwd.clone());
    // A value from the command line (paths relative to the working directory) or the file
    // (paths relative to the file), with where it came from.
    let from_cli = |flag: &str| Src { origin: "command line: ".into(), key: flag.into() };
    let from_file = |key: &str| Src { origin: file_origin.clone(), key: key.into() };
    let pick = |cli_v: Option<String>, flag: &str, file_v: Option<String>, key: &str, default: &str| match (cli_v, file_v) {
        (Some(v), _) => (v, from_cli(flag)),
        (None, Some(v)) => (v, from_file(key)),
        (None, None) => (default.to_owned(), from_file(key)),
    };
    let pick_path = |cli_v: &Option<PathBuf>, flag: &str, file_v: &Option<PathBuf>, key: &str, default: &str| match (cli_v, file_v) {
        (Some(v), _) => (absolute(&cwd, v), from_cli(flag)),
        (None, Some(v)) => (absolute(&base, v), from_file(key)),
        (None, None) => (absolute(&base, Path::new(default)), from_file(key)),
    };

    // [run]
    let (transport, src) = pick(cli.transport.clone(), "--transport", file.run.transport.clone(), "run.transport", "shm");
    let transport = match transport.as_str() {
        "shm" => Transport::Shm,
        "inproc" => Transport::Inproc,
        other => return Err(src.err(format!("{other:?}"), "not a transport", "use \"shm\" (stage processes) or \"inproc\" (threads)")),
    };
    let (policy, src) = pick(cli.on_frame_error.clone(), "--on-frame-error", file.run.on_frame_error.clone(), "run.on_frame_error", "fail");
    let on_frame_error = match policy.as_str() {
        "fail" => OnFrameError::Fail,
        "skip" => OnFrameError::Skip,
        other => return Err(src.err(format!("{other:?}"), "not a policy", "use \"fail\" (stop the run) or \"skip\" (record the frame and go on)")),
    };
    let watchdog_s = file.run.watchdog_s.unwrap_or(600);
    if watchdog_s == 0 {
        return Err(from_file("run.watchdog_s").err(0, "a watchdog of 0 s fails every wait", "give the longest a stage may wait, e.g. 600"));
    }
    let profile = cli.profile || file.run.profile.unwrap_or(false);
    let (out, _) = pick_path(&cli.out, "--out", &file.run.out, "run.out", "out/run");
    let shard = shard_from(cli.shard.as_deref(), env)?;
    let run_dir = match shard {
        Some(Shard { index, count }) => out.join(format!("shard-{index}-of-{count}")),
        None => out.clone(),
    };
    if out.exists() && !out.is_dir() {
        return Err(pick_path(&cli.out, "--out", &file.run.out, "run.out", "out/run").1.err(out.display(), "exists and is not a directory", "choose an output folder"));
    }

    // [dataset]
    let (dataset_root, src) = pick_path(&cli.data, "--data", &file.dataset.path, "dataset.path", "data/synthetic");
    if !dataset_root.is_dir() && !proood_formats::packed::is_packed(&dataset_root) {
        return Err(src.err(
            dataset_root.display(),
            "no such directory or .mcap file",
            "give the dataset root in the KITTI layout (sequences/<seq>/image_2/...), e.g. one written by `proood synth --out DIR`, or a .mcap written by `proood mcap pack`",
        ));
    }
    let (descriptor, dataset) = resolve_descriptor(cli, file, &dataset_root, &cwd, &base, &file_origin)?;
    let (sequences, seq_src) = match (&cli.sequences, &file.dataset.sequences) {
        (Some(v), _) => (v.clone(), from_cli("--sequences")),
        (None, Some(v)) => (v.clone(), from_file("dataset.sequences")),
        (None, None) => (vec!["07".to_owned()], from_file("dataset.sequences")),
    };
    if sequences.is_empty() {
        return Err(seq_src.err("[]", "no sequence to run", "list at least one sequence, e.g. [\"07\"]"));
    }
    if let Some(dup) = sequences.iter().enumerate().find(|(i, s)| sequences[..*i].contains(s)).map(|(_, s)| s) {
        return Err(seq_src.err(format!("{sequences:?}"), format!("sequence {dup} is listed twice"), "list each sequence once"));
    }
    let (range_text, range_src) = pick(cli.frames.clone(), "--frames", file.dataset.frames.clone(), "dataset.frames", "..");
    let range = parse_range(&range_text).ok_or_else(|| {
        range_src.err(format!("{range_text:?}"), "not a frame range", "write START..END with END excluded, either side optional, e.g. \"0..100\" or \"50..\"")
    })?;

    // [stages.depth] decides whether precomputed depth maps must exist.
    let depth_model = match &file.stages.depth.model {
        Some(p) => {
            let p = absolute(&base, p);
            if !p.is_file() {
                return Err(from_file("stages.depth.model").err(p.display(), "no such file", "give a TorchScript file (torch.jit.save), or remove the key to read precomputed depth maps"));
            }
            Some(p)
        }
        None => None,
    };

    let mut readers = Vec::new();
    for name in &sequences {
        let reader = SequenceReader::open(&dataset_root, &dataset, name).map_err(|e| {
            // The sequence exists but one of its files is bad: the fix is that file.
            let fix = if dataset_root.join("sequences").join(name).is_dir() {
                format!("repair or replace the file named above (sequence {name} cannot be read without it)")
            } else {
                format!("list sequences that exist under {}/sequences", dataset_root.display())
            };
            seq_src.err(name, e.to_string(), fix)
        })?;
        readers.push(reader);
    }

    // Frames: the range in each sequence, in stream order; then the shard's share.
    let mut all: Vec<(usize, u32)> = Vec::new();
    for (i, r) in readers.iter().enumerate() {
        all.extend(r.frames().iter().copied().filter(|f| range.0.is_none_or(|a| *f >= a) && range.1.is_none_or(|b| *f < b)).map(|f| (i, f)));
    }
    if all.is_empty() {
        return Err(range_src.err(format!("{range_text:?}"), format!("selects no frame of sequences {sequences:?}"), "widen the range (frames are numbered by their image file names)"));
    }
    if let Some(Shard { index, count }) = shard {
        let n = all.len();
        let (a, b) = (index as usize * n / count as usize, (index as usize + 1) * n / count as usize);
        all = all[a..b].to_vec();
    }

    let mut plans = Vec::new();
    for (i, r) in readers.iter().enumerate() {
        let selected: Vec<u32> = all.iter().filter(|(s, _)| *s == i).map(|(_, f)| *f).collect();
        let Some(&first) = r.frames().first() else { continue };
        let probe = selected.first().copied().unwrap_or(first);
        let image = r.image(probe)?;
        if depth_model.is_none() && !selected.is_empty() && !r.has_depth(probe) {
            return Err(seq_src.err(
                r.name(),
                format!("no precomputed depth map {}", r.depth_path(probe).display()),
                "compute the depth maps (depth/sequences/<seq>/<frame>.npy, float32 metres), or set stages.depth.model to a TorchScript depth model",
            ));
        }
        plans.push(SequencePlan { name: r.name().to_owned(), image_size: (image.width, image.height), todo: selected.clone(), selected });
    }

    // [model]
    let (checkpoint, ck_src) = pick_path(&cli.model, "--model", &file.model.checkpoint, "model.checkpoint", "models/tiny.safetensors");
    let checkpoint_display = match (&cli.model, &file.model.checkpoint) {
        (Some(p), _) | (None, Some(p)) => p.display().to_string(),
        (None, None) => "models/tiny.safetensors".to_owned(),
    };
    if !checkpoint.is_file() {
        return Err(ck_src.err(checkpoint.display(), "no such checkpoint", "train one with `proood train --out FILE`, or give the shipped models/tiny.safetensors"));
    }
    let ckpt = Checkpoint::read(&checkpoint).map_err(|e| ck_src.err(checkpoint.display(), e.to_string(), "give a checkpoint written by `proood train`"))?;
    let mc = ckpt.config();
    let grid: Vec<i64> = dataset.grid.dims.iter().map(|&d| d as i64).collect();
    if mc.label_grid.as_slice() != grid.as_slice() {
        return Err(ck_src.err(
            checkpoint.display(),
            format!("the model predicts a {:?} grid but dataset {} has {}", mc.label_grid, dataset.name, dataset.grid.dims_string()),
            "use a model trained at this grid, or the dataset it was trained for",
        ));
    }
    if mc.num_classes as usize != dataset.num_classes() {
        return Err(ck_src.err(
            checkpoint.display(),
            format!("the model has {} classes but dataset {} has {}", mc.num_classes, dataset.name, dataset.num_classes()),
            "use a model trained on this dataset's classes",
        ));
    }
    let model = ModelFacts {
        name: mc.name.clone(),
        label_grid: mc.label_grid,
        feature_grid: mc.feature_grid,
        channels: mc.feat_channels,
        classes: mc.num_classes,
        label_hits: mc.backbone.head_depth_hits,
        label_colour: mc.backbone.head_hit_colour,
    };

    // [score], [metrics]
    let (methods, m_src) = match (&cli.methods, &file.score.methods) {
        (Some(v), _) => (v.clone(), from_cli("--method")),
        (None, Some(v)) => (v.clone(), from_file("score.methods")),
        (None, None) => (vec!["echo".to_owned()], from_file("score.methods")),
    };
    if methods.is_empty() {
        return Err(m_src.err("[]", "no score method", "give at least one of echo, msp, maxlogit, entropy, energy, ass"));
    }
    let mut parsed = Vec::new();
    for m in &methods {
        let method: ScoreMethod = m.parse().map_err(|e: proood_model::ModelError| m_src.err(format!("{methods:?}"), e.to_string(), "use echo, msp, maxlogit, entropy, energy or ass"))?;
        if parsed.contains(&method) {
            return Err(m_src.err(format!("{methods:?}"), format!("{m} is listed twice"), "list each method once"));
        }
        parsed.push(method);
    }
    let methods: Vec<String> = parsed.iter().map(|m| m.name().to_owned()).collect();
    let (logit_cue, cue_src) = pick(cli.logit_cue.clone(), "--logit-cue", file.score.logit_cue.clone(), "score.logit_cue", "voxel");
    if proood_model::LogitCue::parse(&logit_cue).is_none() {
        return Err(cue_src.err(format!("{logit_cue:?}"), "not a logit cue", "use \"voxel\" (as released) or \"class-mean\" (the paper's equation)"));
    }
    let (cue_norm, norm_src) = pick(cli.cue_norm.clone(), "--cue-norm", file.score.cue_norm.clone(), "score.cue_norm", "released");
    if proood_model::CueNorm::parse(&cue_norm).is_none() {
        return Err(norm_src.err(format!("{cue_norm:?}"), "not a cue normalisation", "use \"released\" (as released) or \"scene\" (the paper's text)"));
    }
    let (unseen, unseen_src) = pick(cli.unseen.clone(), "--unseen", file.score.unseen.clone(), "score.unseen", "keep");
    if proood_model::Unseen::parse(&unseen).is_none() {
        return Err(unseen_src.err(format!("{unseen:?}"), "not a rule for unseen voxels", "use \"keep\" (scores as published) or \"floor\" (unseen voxels at the grid minimum)"));
    }
    let (unseen_margin, margin_src) = match (cli.unseen_margin, file.score.unseen_margin) {
        (Some(m), _) => (m, from_cli("--unseen-margin")),
        (None, Some(m)) => (m, from_file("score.unseen_margin")),
        (None, None) => (proood_model::seen::DEFAULT_MARGIN, from_file("score.unseen_margin")),
    };
    if !(unseen_margin.is_finite() && unseen_margin >= 0.0) {
        return Err(margin_src.err(unseen_margin, "is not a depth of at least 0 m", "give the metres behind the depth surface still counted as seen, e.g. 1.2"));
    }
    let floor_unseen = unseen == proood_model::Unseen::Floor.name();
    let (depth_conflict, conflict_src) = match (cli.depth_conflict, file.score.depth_conflict) {
        (Some(n), _) => (n, from_cli("--depth-conflict")),
        (None, Some(n)) => (n, from_file("score.depth_conflict")),
        (None, None) => (0, from_file("score.depth_conflict")),
    };
    let Ok(depth_conflict) = u8::try_from(depth_conflict) else {
        return Err(conflict_src.err(depth_conflict, "is not a count of depth points from 0 to 255", "give the depth points a voxel must hold, e.g. 5, or 0 to turn the rule off"));
    };
    let (depth_conflict_height, height_src) = match (cli.depth_conflict_height, file.score.depth_conflict_height) {
        (Some(h), _) => (h, from_cli("--depth-conflict-height")),
        (None, Some(h)) => (h, from_file("score.depth_conflict_height")),
        (None, None) => (proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT, from_file("score.depth_conflict_height")),
    };
    let voxel = f64::from(dataset.grid.voxel_size);
    if !proood_model::score::DepthConflict::height_is_valid(depth_conflict_height, voxel) {
        return Err(height_src.err(
            depth_conflict_height,
            format!("is not a height of at least one voxel ({voxel} m)"),
            "give the metres above the ground the rule looks, e.g. 0.8",
        ));
    }
    let radii_m = file.metrics.radii_m.clone().unwrap_or_else(|| vec![0.8, 1.0, 1.2]);
    check_radii(&dataset, &radii_m).map_err(|e| from_file("metrics.radii_m").err(format!("{radii_m:?}"), e, "give strictly increasing radii of at least one voxel"))?;

    // [outputs]
    let outputs = resolve_outputs(file, &file_origin)?;

    // [stages.*]
    let stages = resolve_stages(file, cli, &file_origin, depth_model)?;

    // Edges, sized for the largest frame.
    let max_image = plans.iter().fold((0, 0), |(w, h), p| (w.max(p.image_size.0), h.max(p.image_size.1)));
    let shapes = Shapes {
        image: max_image,
        label_grid: model.label_grid,
        feature_grid: model.feature_grid,
        channels: model.channels,
        classes: model.classes,
        features_to_score: parsed.iter().any(|m| m.needs_features()),
        label_hits: model.label_hits || depth_conflict > 0,
        label_colour: model.label_colour,
        seen: floor_unseen,
        hits_to_score: depth_conflict > 0,
    };
    let mut edges = Vec::new();
    for to in StageName::ALL.into_iter().skip(1) {
        let from = to.upstream().unwrap_or(StageName::Decode);
        let max = max_message_len(from, &shapes).ok_or_else(|| PipelineError::Run(format!("internal: no message size for {from}")))?;
        edges.push(EdgePlan { name: edge_name(from, to), from, to, depth: stages[to.index()].queue_depth, max_message_len: max });
    }

    let mut resolved = ResolvedPipeline {
        source: file_path.map(|p| absolute(&cwd, p)),
        out,
        run_dir,
        transport,
        on_frame_error,
        watchdog_s,
        profile,
        resume: cli.resume,
        shard,
        dataset_root,
        descriptor,
        dataset_name: dataset.name.clone(),
        grid: dataset.grid.dims,
        sequences: plans,
        checkpoint,
        checkpoint_display,
        model,
        methods,
        logit_cue,
        cue_norm,
        unseen,
        unseen_margin,
        depth_conflict,
        depth_conflict_height,
        radii_m,
        stages,
        edges,
        outputs,
        mcap: None,
    };
    resolved.mcap = resolve_mcap(cli, file, &resolved)?;
    crate::limits::check(&resolved, transport == Transport::Shm, env)?;
    if cli.resume {
        Fingerprint::of(&resolved).check_against(&Fingerprint::path(&resolved))?;
        for (plan, reader) in resolved.sequences.clone().iter().zip(&readers) {
            let todo: Vec<u32> = plan.selected.iter().copied().filter(|&f| !frame_complete(&resolved, &plan.name, f, reader.gt_source(f).is_some())).collect();
            if let Some(p) = resolved.sequences.iter_mut().find(|p| p.name == plan.name) {
                p.todo = todo;
            }
        }
    }
    Ok(resolved)
}

/// The check `proood infer` applies too (through the metrics' run config).
fn check_radii(dataset: &Dataset, radii_m: &[f64]) -> Result<(), String> {
    proood_metrics::RunConfig::for_dataset(dataset, radii_m, true).map(|_| ()).map_err(|e| e.to_string())
}

fn resolve_descriptor(
    cli: &Overrides,
    file: &PipelineFile,
    root: &Path,
    cwd: &Path,
    base: &Path,
    file_origin: &str,
) -> Result<(String, Dataset), PipelineError> {
    let (given, src, dir) = match (&cli.descriptor, &file.dataset.descriptor) {
        (Some(d), _) => (Some(d.clone()), Src { origin: "command line: ".into(), key: "--dataset".into() }, cwd),
        (None, Some(d)) => (Some(d.clone()), Src { origin: file_origin.into(), key: "dataset.descriptor".into() }, base),
        (None, None) => (None, Src { origin: file_origin.into(), key: "dataset.descriptor".into() }, base),
    };
    let name = match given {
        Some(d) if d.ends_with(".toml") || dir.join(&d).is_file() => absolute(dir, Path::new(&d)).display().to_string(),
        Some(d) => d,
        None if root.join("dataset.toml").is_file() => root.join("dataset.toml").display().to_string(),
        // A packed dataset carries the folder's dataset.toml as an attachment.
        None if proood_formats::packed::is_packed(root) && matches!(proood_formats::packed::descriptor_text(root), Ok(Some(_))) => root.display().to_string(),
        None => "semantic-kitti".to_owned(),
    };
    let dataset = Dataset::by_name_or_path(&name)
        .map_err(|e| src.err(&name, e.to_string(), "give a built-in descriptor (semantic-kitti, kitti-360, synthetic, vaa-kitti, ...) or a descriptor .toml"))?;
    Ok((name, dataset))
}

/// The MCAP recording: `--mcap FILE` (one sequence, no shards), else `[outputs] mcap = true`
/// (`OUT/mcap/<seq>.mcap`), else none.
fn resolve_mcap(cli: &Overrides, _file: &PipelineFile, cfg: &ResolvedPipeline) -> Result<Option<McapOutput>, PipelineError> {
    if let Some(p) = &cli.mcap {
        let from_cli = |key: &str| Src { origin: "command line: ".into(), key: key.into() };
        let shown = p.display().to_string();
        if cfg.sequences.len() != 1 {
            return Err(from_cli("--mcap").err(&shown, format!("records one sequence, this run has {}", cfg.sequences.len()), "run one sequence, or set [outputs] mcap = true for one file per sequence under OUT/mcap/"));
        }
        if cfg.shard.is_some() {
            return Err(from_cli("--mcap").err(&shown, "every shard would write the same file", "set [outputs] mcap = true (one file per sequence and shard under OUT/mcap/)"));
        }
        if p.is_dir() {
            return Err(from_cli("--mcap").err(&shown, "is a directory", "give the .mcap file to write"));
        }
        let abs = if p.is_absolute() { p.clone() } else { std::env::current_dir().map(|d| d.join(p)).unwrap_or_else(|_| p.clone()) };
        return Ok(Some(McapOutput::File(abs)));
    }
    if file_wants_mcap(_file) {
        return Ok(Some(McapOutput::PerSequence(cfg.out.join("mcap"))));
    }
    Ok(None)
}

/// `[outputs] mcap = true` in the file.
fn file_wants_mcap(file: &PipelineFile) -> bool {
    file.outputs.mcap.unwrap_or(false)
}

/// `[outputs]`: the candidates' threshold (finite) and minimum size (at least 1), previews.
fn resolve_outputs(file: &PipelineFile, origin: &str) -> Result<crate::resolved::OutputSettings, PipelineError> {
    let from_file = |key: &str| Src { origin: origin.to_owned(), key: key.into() };
    let o = &file.outputs;
    let d = crate::resolved::OutputSettings::default();
    let threshold = o.candidates_threshold.unwrap_or(d.candidates_threshold);
    if !threshold.is_finite() {
        return Err(from_file("outputs.candidates_threshold").err(threshold, "not a finite number", "give a score threshold such as 0.7 (see `proood calibrate`)"));
    }
    let min_voxels = o.candidates_min_voxels.unwrap_or(d.candidates_min_voxels);
    if min_voxels == 0 {
        return Err(from_file("outputs.candidates_min_voxels").err(0, "must be at least 1", "give the smallest candidate size in voxels, e.g. 8"));
    }
    Ok(crate::resolved::OutputSettings { candidates_threshold: threshold, candidates_min_voxels: min_voxels, previews: o.previews.unwrap_or(false) })
}

fn resolve_stages(file: &PipelineFile, cli: &Overrides, origin: &str, depth_model: Option<PathBuf>) -> Result<Vec<StageSettings>, PipelineError> {
    let s = &file.stages;
    let src = |key: String| Src { origin: origin.to_owned(), key };
    let positive = |key: &str, v: Option<usize>, default: usize| -> Result<usize, PipelineError> {
        match v {
            Some(0) => Err(src(key.to_owned()).err(0, "must be at least 1", "give a positive number")),
            Some(n) if n > 256 => Err(src(key.to_owned()).err(n, "is more than 256", "give a smaller number")),
            Some(n) => Ok(n),
            None => Ok(default),
        }
    };
    let device = |key: &str, v: &Option<String>| -> Result<String, PipelineError> {
        let (d, src) = match (&cli.device, v) {
            (Some(d), _) => (d.clone(), Src { origin: "command line: ".into(), key: "--device".into() }),
            (None, Some(d)) => (d.clone(), src(key.to_owned())),
            (None, None) => ("cpu".to_owned(), src(key.to_owned())),
        };
        proood_engine::parse_device(&d).map_err(|e| src.err(format!("{d:?}"), e.to_string(), "use \"cpu\", or \"cuda:N\" on a machine with a CUDA device"))?;
        Ok(d)
    };
    let threads = |key: &str, v: Option<usize>| -> Result<usize, PipelineError> {
        match cli.threads {
            Some(0) => Err(Src { origin: "command line: ".into(), key: "--threads".into() }.err(0, "must be at least 1", "give a positive number")),
            Some(n) => Ok(n),
            None => positive(key, v, 1),
        }
    };
    let mut out = Vec::new();
    out.push(StageSettings {
        name: StageName::Decode,
        threads: positive("stages.decode.threads", s.decode.threads, 2)?,
        device: "cpu".into(),
        queue_depth: 0,
        prefetch: positive("stages.decode.prefetch", s.decode.prefetch, 4)?,
        model: None,
    });
    out.push(StageSettings {
        name: StageName::Depth,
        threads: threads("stages.depth.threads", s.depth.threads)?,
        device: device("stages.depth.device", &s.depth.device)?,
        queue_depth: positive("stages.depth.queue_depth", s.depth.queue_depth, 2)?,
        prefetch: 0,
        model: depth_model,
    });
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
            queue_depth: positive(&format!("stages.{name}.queue_depth"), sec.queue_depth, 2)?,
            prefetch: 0,
            model: None,
        });
    }
    out.push(StageSettings {
        name: StageName::Metrics,
        threads: 1,
        device: "cpu".into(),
        queue_depth: positive("stages.metrics.queue_depth", s.metrics.queue_depth, 2)?,
        prefetch: 0,
        model: None,
    });
    Ok(out)
}

/// `base/p` unless `p` is absolute; `.` components removed.
fn absolute(base: &Path, p: &Path) -> PathBuf {
    let joined = if p.is_absolute() { p.to_owned() } else { base.join(p) };
    joined.components().filter(|c| !matches!(c, std::path::Component::CurDir)).collect()
}

/// `"START..END"` with either side optional.
fn parse_range(s: &str) -> Option<(Option<u32>, Option<u32>)> {
    let (a, b) = s.trim().split_once("..")?;
    let side = |x: &str| -> Option<Option<u32>> {
        let x = x.trim();
        if x.is_empty() { Some(None) } else { x.parse().ok().map(Some) }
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
    use super::*;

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

    #[test]
    fn unknown_keys_are_named_with_their_line() {
        let e = parse("[stages.lift]\nqueue_dept = 2\n", Path::new("p.toml")).unwrap_err().to_string();
        assert!(e.contains("queue_dept") && e.contains("line 2") && e.contains("queue_depth"), "{e}");
        let e = parse("[run]\ntransport = 3\n", Path::new("p.toml")).unwrap_err().to_string();
        assert!(e.contains("transport"), "{e}");
        assert_eq!(parse("", Path::new("p.toml")).unwrap(), PipelineFile::default());
    }

    #[test]
    fn missing_dataset_is_one_error_naming_the_key() {
        let file = parse("[dataset]\npath = \"/nonexistent/proood-data\"\n", Path::new("/tmp/p.toml")).unwrap();
        let e = resolve(&file, Some(Path::new("/tmp/p.toml")), &Overrides::default(), &|_| None).unwrap_err().to_string();
        assert!(e.contains("`dataset.path`") && e.contains("no such directory") && e.contains("Fix:"), "{e}");
        let cli = Overrides { transport: Some("tcp".into()), ..Overrides::default() };
        let e = resolve(&file, None, &cli, &|_| None).unwrap_err().to_string();
        assert!(e.contains("command line: `--transport`"), "{e}");
    }
}

#[cfg(test)]
mod shipped {
    use super::*;

    #[test]
    fn the_shipped_pipeline_toml_parses_and_spells_out_the_defaults() {
        let f = parse(include_str!("../../../pipeline.toml"), Path::new("pipeline.toml")).unwrap();
        assert_eq!(f.run.transport.as_deref(), Some("shm"));
        assert_eq!(f.run.on_frame_error.as_deref(), Some("fail"));
        assert_eq!(f.run.watchdog_s, Some(600));
        assert_eq!(f.model.checkpoint.as_deref(), Some(Path::new("models/tiny.safetensors")));
        assert_eq!(f.score.methods, Some(vec!["echo".to_owned()]));
        assert_eq!((f.score.logit_cue.as_deref(), f.score.cue_norm.as_deref()), (Some("voxel"), Some("released")));
        assert_eq!((f.score.unseen.as_deref(), f.score.unseen_margin), (Some("keep"), Some(proood_model::seen::DEFAULT_MARGIN)));
        assert_eq!(f.score.depth_conflict, Some(0));
        assert_eq!(f.score.depth_conflict_height, Some(proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT));
        assert_eq!(f.metrics.radii_m, Some(vec![0.8, 1.0, 1.2]));
        assert_eq!(f.outputs.candidates_threshold, Some(proood_labelling::DEFAULT_THRESHOLD));
        assert_eq!(f.outputs.candidates_min_voxels, Some(proood_labelling::DEFAULT_MIN_VOXELS));
        assert_eq!(f.outputs.previews, Some(false));
        let e = parse("[outputs]\ncandidate_threshold = 0.5\n", Path::new("p.toml")).unwrap_err().to_string();
        assert!(e.contains("candidate_threshold"), "{e}");
        let o = resolve_outputs(&parse("[outputs]\ncandidates_min_voxels = 0\n", Path::new("p.toml")).unwrap(), "p.toml").unwrap_err().to_string();
        assert!(o.contains("outputs.candidates_min_voxels") && o.contains("at least 1"), "{o}");
        assert_eq!(f.stages.decode.prefetch, Some(4));
        for s in [&f.stages.lift, &f.stages.refine, &f.stages.backbone, &f.stages.score] {
            assert_eq!((s.threads, s.queue_depth, s.device.as_deref()), (Some(1), Some(2), Some("cpu")));
        }
    }
}
