//! parse -> resolve: `pipeline.toml` plus command-line [`Overrides`] into a
//! [`ResolvedPipeline`], checking everything that can be checked before a process starts:
//! unknown keys and bad values (serde, when the file is parsed), that every file and folder
//! exists, that the checkpoint's grid and classes fit the dataset, that every sequence has
//! images and a source of depth (precomputed maps, the stereo pair with P3, or a depth
//! model), and that the edges' shared memory
//! fits `/dev/shm`. The first problem found is returned as one error naming the key and the
//! fix. One module per section of the file: [`run`], [`dataset`], [`model`], [`score`],
//! [`outputs`], [`stages`].

mod dataset;
mod model;
mod outputs;
mod run;
mod score;
mod stages;

pub use dataset::parse_range;

use std::path::{Path, PathBuf};

use crate::edges::{Shapes, plan_edges};
use crate::error::ConfigError;
use crate::file::{DepthSource, PipelineFile};
use crate::fingerprint::Fingerprint;
use crate::overrides::Overrides;
use crate::resolved::{ResolvedPipeline, Transport};

/// Where a value came from, for error messages.
#[derive(Clone)]
pub(crate) struct Src {
    origin: String,
    key: String,
}

impl Src {
    pub(crate) fn err(
        &self,
        value: impl std::fmt::Display,
        problem: impl Into<String>,
        fix: impl Into<String>,
    ) -> ConfigError {
        ConfigError::key(&self.origin, &self.key, value, problem, fix)
    }
}

/// What every section resolves against: the file, the flags, the working directory and the
/// file's folder (relative paths in the file are relative to it).
pub(crate) struct Ctx<'a> {
    pub file: &'a PipelineFile,
    pub cli: &'a Overrides,
    pub cwd: PathBuf,
    pub base: PathBuf,
    pub file_origin: String,
}

impl Ctx<'_> {
    pub(crate) fn from_cli(&self, flag: &str) -> Src {
        Src {
            origin: "command line: ".into(),
            key: flag.into(),
        }
    }

    pub(crate) fn from_file(&self, key: &str) -> Src {
        Src {
            origin: self.file_origin.clone(),
            key: key.into(),
        }
    }

    /// A value from the command line, else the file, else `default`, with where it came from.
    pub(crate) fn pick<T: Clone>(
        &self,
        cli: &Option<T>,
        flag: &str,
        file: &Option<T>,
        key: &str,
        default: T,
    ) -> (T, Src) {
        match (cli, file) {
            (Some(v), _) => (v.clone(), self.from_cli(flag)),
            (None, Some(v)) => (v.clone(), self.from_file(key)),
            (None, None) => (default, self.from_file(key)),
        }
    }

    /// A path from the command line (relative to the working directory), else the file
    /// (relative to the file), else `default` (relative to the file's folder).
    pub(crate) fn pick_path(
        &self,
        cli: &Option<PathBuf>,
        flag: &str,
        file: &Option<PathBuf>,
        key: &str,
        default: &str,
    ) -> (PathBuf, Src) {
        match (cli, file) {
            (Some(v), _) => (absolute(&self.cwd, v), self.from_cli(flag)),
            (None, Some(v)) => (absolute(&self.base, v), self.from_file(key)),
            (None, None) => (
                absolute(&self.base, Path::new(default)),
                self.from_file(key),
            ),
        }
    }
}

/// Parses `pipeline.toml` text (`path` names it in errors, with the key of a value that does
/// not fit, its line and the fix).
pub fn parse(text: &str, path: &Path) -> Result<PipelineFile, ConfigError> {
    toml::from_str(text).map_err(|e| {
        // The key path of the failing value (toml's own message gives the line and column).
        let key = toml::from_str::<toml::Value>(text)
            .ok()
            .and_then(|v| serde_path_to_error::deserialize::<_, PipelineFile>(v).err())
            .map(|p| p.path().to_string())
            .filter(|k| !k.is_empty() && k != ".");
        ConfigError::Toml {
            path: path.to_owned(),
            detail: format!(
                "{}{}\nFix: correct the key or value above; every key is documented in the default pipeline.toml (`proood run --print-config`)",
                key.map(|k| format!("`{k}`: ")).unwrap_or_default(),
                e.to_string().trim_end()
            ),
        }
    })
}

/// Reads and parses a `pipeline.toml`.
pub fn read(path: &Path) -> Result<PipelineFile, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        path: path.to_owned(),
        source: e,
    })?;
    parse(&text, path)
}

/// Resolves `file` (read from `file_path`, or all defaults when `None`) with `cli` on top.
/// `env` gives environment variables (the shard of a cluster job, the cache folder of the
/// shipped checkpoint).
pub fn resolve(
    file: &PipelineFile,
    file_path: Option<&Path>,
    cli: &Overrides,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<ResolvedPipeline, ConfigError> {
    let cwd = std::env::current_dir().map_err(|e| ConfigError::Io {
        path: ".".into(),
        source: e,
    })?;
    let base = file_path
        .and_then(Path::parent)
        .map(|p| {
            if p.as_os_str().is_empty() {
                cwd.clone()
            } else {
                absolute(&cwd, p)
            }
        })
        .unwrap_or_else(|| cwd.clone());
    let file_origin = match file_path {
        Some(p) => format!("{}: ", p.display()),
        None => "defaults: ".to_owned(),
    };
    let ctx = Ctx {
        file,
        cli,
        cwd,
        base,
        file_origin,
    };

    let run = run::resolve(&ctx, env)?;
    let depth_model = stages::depth_model(&ctx)?;
    let depth = stages::depth_settings(&ctx, depth_model.as_ref())?;
    let data = dataset::resolve(&ctx, run.shard, &depth)?;
    let model = model::resolve(&ctx, &data.dataset, &data.plans, env)?;
    let (score, radii_m) = score::resolve(&ctx, &data.dataset)?;
    stages::check_points(&ctx, &data.plans, &model.facts, &score)?;
    let outputs = outputs::resolve(&ctx)?;
    let mut stages = stages::resolve(&ctx, &model.facts, depth_model, depth)?;
    stages::replicas(&ctx, &mut stages, run.transport)?;
    let mcap = outputs::mcap(&ctx, data.plans.len(), run.shard, &run.out)?;

    // Edges, sized for the largest frame.
    let image = data.plans.iter().fold((0, 0), |(w, h), p| {
        (w.max(p.image_size.0), h.max(p.image_size.1))
    });
    let shapes = Shapes {
        image,
        label_grid: model.facts.label_grid,
        feature_grid: model.facts.feature_grid,
        channels: model.facts.channels,
        head_hits: model.facts.label_hits,
        depth_conflict: score.needs_hits(),
        seen: score.needs_seen(),
        mcap: mcap.is_some(),
        points: data.plans.iter().any(|p| p.depth == DepthSource::Points),
        network: model.facts.network,
    };
    let edges = plan_edges(&shapes, &|to| stages[to.index()].queue_depth);

    let mut resolved = ResolvedPipeline {
        source: file_path.map(|p| absolute(&ctx.cwd, p)),
        out: run.out,
        run_dir: run.run_dir,
        transport: run.transport,
        on_frame_error: run.on_frame_error,
        watchdog_s: run.watchdog_s,
        profile: run.profile,
        resume: cli.resume,
        shard: run.shard,
        whole_run: data.whole_run,
        dataset_root: data.root,
        descriptor: data.descriptor,
        dataset_name: data.dataset.name.clone(),
        grid: data.dataset.grid.dims,
        sequences: data.plans,
        checkpoint: model.checkpoint,
        checkpoint_display: model.display,
        model: model.facts,
        score,
        radii_m,
        stages,
        edges,
        outputs,
        mcap,
        notices: data.notices,
    };
    crate::limits::check(&resolved, resolved.transport == Transport::Shm, env)?;
    if cli.resume {
        Fingerprint::of(&resolved).check_against(&Fingerprint::path(&resolved))?;
        let todo: Vec<Vec<u32>> = resolved
            .sequences
            .iter()
            .zip(&data.readers)
            .map(|(plan, reader)| {
                plan.selected
                    .iter()
                    .copied()
                    .filter(|&f| {
                        !resolved.frame_complete(&plan.name, f, reader.gt_source(f).is_some())
                    })
                    .collect()
            })
            .collect();
        for (plan, todo) in resolved.sequences.iter_mut().zip(todo) {
            plan.todo = todo;
        }
    }
    Ok(resolved)
}

/// `base/p` unless `p` is absolute; `.` components removed.
pub(crate) fn absolute(base: &Path, p: &Path) -> PathBuf {
    let joined = if p.is_absolute() {
        p.to_owned()
    } else {
        base.join(p)
    };
    joined
        .components()
        .filter(|c| !matches!(c, std::path::Component::CurDir))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_and_bad_values_are_named_with_their_line() {
        let e = parse("[stages.lift]\nqueue_dept = 2\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("queue_dept") && e.contains("line 2") && e.contains("queue_depth"),
            "{e}"
        );
        let e = parse("[run]\ntransport = 3\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("transport"), "{e}");
        let e = parse("[run]\ntransport = \"tcp\"\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("tcp") && e.contains("shm") && e.contains("inproc"),
            "{e}"
        );
        let e = parse("[score]\nlogit_cue = \"clas-mean\"\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("clas-mean") && e.contains("class-mean") && e.contains("line 2"),
            "{e}"
        );
        let e = parse(
            "[score]\nmethods = [\"echo\", \"softmax\"]\n",
            Path::new("p.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("softmax") && e.contains("maxlogit"), "{e}");
        let e = parse("[score]\ndepth_conflict = 300\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`score.depth_conflict`") && e.contains("300"),
            "{e}"
        );
        let e = parse("[run]\non_frame_error = \"ignore\"\n", Path::new("p.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`run.on_frame_error`")
                && e.contains("ignore")
                && e.contains("skip")
                && e.contains("Fix:"),
            "{e}"
        );
        assert_eq!(
            parse("", Path::new("p.toml")).unwrap(),
            PipelineFile::default()
        );
    }

    #[test]
    fn missing_dataset_is_one_error_naming_the_key() {
        let file = parse(
            "[dataset]\npath = \"/nonexistent/proood-data\"\n",
            Path::new("/tmp/p.toml"),
        )
        .unwrap();
        let e = resolve(
            &file,
            Some(Path::new("/tmp/p.toml")),
            &Overrides::default(),
            &|_| None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`dataset.path`") && e.contains("no such directory") && e.contains("Fix:"),
            "{e}"
        );
        let cli = Overrides {
            data: Some("/nonexistent/other".into()),
            ..Overrides::default()
        };
        let e = resolve(&file, None, &cli, &|_| None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("command line: `--data`"), "{e}");
    }

    #[test]
    fn the_shipped_pipeline_toml_parses_and_spells_out_the_defaults() {
        use proood_model::{CueNorm, LogitCue, ScoreMethod, ScoreOptions, Unseen};
        let f = parse(
            crate::shipped::DEFAULT_PIPELINE_TOML,
            Path::new("pipeline.toml"),
        )
        .unwrap();
        assert_eq!(f.run.transport, Some(Transport::Shm));
        assert_eq!(f.run.on_frame_error, Some(crate::OnFrameError::Fail));
        assert_eq!(f.run.watchdog_s, Some(600));
        assert_eq!(f.model.checkpoint, None, "the shipped model, built in");
        let d = ScoreOptions::default();
        assert_eq!(f.score.methods, Some(vec![ScoreMethod::Echo]));
        assert_eq!(d.methods, vec![ScoreMethod::Echo]);
        assert_eq!(
            (f.score.logit_cue, f.score.cue_norm),
            (Some(LogitCue::Voxel), Some(CueNorm::Released))
        );
        assert_eq!(
            (f.score.unseen, f.score.unseen_margin),
            (Some(Unseen::Keep), Some(d.unseen_margin))
        );
        assert_eq!(f.score.depth_conflict, Some(d.depth_conflict));
        assert_eq!(f.score.depth_conflict_height, Some(d.depth_conflict_height));
        assert_eq!(f.metrics.radii_m, Some(vec![0.8, 1.0, 1.2]));
        assert_eq!(
            f.outputs.candidates_threshold,
            Some(proood_labelling::DEFAULT_THRESHOLD)
        );
        assert_eq!(
            f.outputs.candidates_min_voxels,
            Some(proood_labelling::DEFAULT_MIN_VOXELS)
        );
        assert_eq!(f.outputs.previews, Some(false));
        let e = parse(
            "[outputs]\ncandidate_threshold = 0.5\n",
            Path::new("p.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("candidate_threshold"), "{e}");
        assert_eq!(f.stages.decode.prefetch, Some(4));
        for s in [
            &f.stages.lift,
            &f.stages.refine,
            &f.stages.backbone,
            &f.stages.score,
        ] {
            assert_eq!(
                (s.threads, s.queue_depth, s.device.as_deref()),
                (Some(1), Some(2), Some("cpu"))
            );
        }
        for s in [&f.stages.lift, &f.stages.refine, &f.stages.backbone] {
            assert_eq!(s.precision, Some(proood_model::Precision::Fp32));
        }
        assert_eq!(
            f.stages.score.precision, None,
            "the score stage has no precision"
        );
    }
}
