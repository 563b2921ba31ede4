//! Resuming a stopped run: whether the output folder was written by the same configuration
//! ([`Fingerprint`], saved in `run_dir/.proood/fingerprint.json`). Which frames are complete
//! is the output folder's to say ([`proood_outputs::OutputLayout::is_complete`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::resolved::{ResolvedPipeline, StageName};

/// What must be equal for outputs to be resumable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// Checkpoint path.
    pub checkpoint: PathBuf,
    /// Its size in bytes.
    pub checkpoint_bytes: u64,
    /// Its modification time, ns since the epoch (0 if unknown).
    pub checkpoint_mtime_ns: u128,
    /// Dataset root.
    pub dataset_root: PathBuf,
    /// Descriptor.
    pub descriptor: String,
    /// Score methods.
    pub methods: Vec<String>,
    /// Logit cue.
    pub logit_cue: String,
    /// EchoOOD's cue normalisation; "released" in fingerprints of runs made before it.
    #[serde(default = "released_norm")]
    pub cue_norm: String,
    /// The rule for unseen voxels and its margin; `keep` in fingerprints of runs made before
    /// it (the margin is then unused).
    #[serde(default = "keep_unseen")]
    pub unseen: (String, f64),
    /// The depth-conflict rule's points and height; off in fingerprints of runs made before it.
    #[serde(default = "no_depth_conflict")]
    pub depth_conflict: (u8, f64),
    /// AuPRC_r radii.
    pub radii_m: Vec<f64>,
    /// `[outputs]` candidate threshold and smallest size (the candidates files and the
    /// object-level counts depend on them); `None` in fingerprints of runs made before them.
    #[serde(default)]
    pub candidates: Option<(f32, usize)>,
    /// Where each sequence's depth comes from (`07: stereo (min depth 2.5 m)`, `08: file`,
    /// `model <path>`); `None` in fingerprints of runs made before it (then not compared).
    #[serde(default)]
    pub depth: Option<Vec<String>>,
    /// What each model stage computes in (`lift fp32`, ...); `None` in fingerprints of runs
    /// made before it (then not compared).
    #[serde(default)]
    pub precision: Option<Vec<String>>,
}

/// Each sequence's depth source as it bears on the outputs: stereo with its nearest depth,
/// a model with its file.
fn depth_sources(cfg: &ResolvedPipeline) -> Vec<String> {
    let settings = cfg.stage(crate::resolved::StageName::Depth);
    cfg.sequences
        .iter()
        .map(|p| {
            let how = match p.depth {
                crate::DepthSource::Stereo => format!(
                    "stereo (min depth {} m)",
                    settings
                        .depth
                        .as_ref()
                        .map_or(crate::resolved::DEFAULT_MIN_DEPTH, |d| d.min_depth)
                ),
                crate::DepthSource::Model => format!(
                    "model {}",
                    settings
                        .model
                        .as_ref()
                        .map_or_else(String::new, |m| m.display().to_string())
                ),
                other => other.name().to_owned(),
            };
            format!("{}: {how}", p.name)
        })
        .collect()
}

fn released_norm() -> String {
    proood_model::CueNorm::Released.name().to_owned()
}

fn keep_unseen() -> (String, f64) {
    (
        proood_model::Unseen::Keep.name().to_owned(),
        proood_model::seen::DEFAULT_MARGIN,
    )
}

fn no_depth_conflict() -> (u8, f64) {
    (0, proood_model::score::DEFAULT_DEPTH_CONFLICT_HEIGHT)
}

/// The depth-conflict rule as it bears on the outputs: the height matters only when it is on.
fn conflict_rule(d: &(u8, f64)) -> String {
    if d.0 > 0 {
        format!("depth conflict {} points (up to {} m)", d.0, d.1)
    } else {
        "no depth conflict".to_owned()
    }
}

/// The unseen rule as it bears on the outputs: the margin matters only when flooring.
fn unseen_rule(u: &(String, f64)) -> String {
    if u.0 == proood_model::Unseen::Floor.name() {
        format!("unseen floor (margin {} m)", u.1)
    } else {
        format!("unseen {}", u.0)
    }
}

impl Fingerprint {
    /// The fingerprint of a resolved pipeline.
    pub fn of(cfg: &ResolvedPipeline) -> Fingerprint {
        let meta = std::fs::metadata(&cfg.checkpoint).ok();
        let mtime = meta
            .as_ref()
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        Fingerprint {
            checkpoint: cfg.checkpoint.clone(),
            checkpoint_bytes: meta.map_or(0, |m| m.len()),
            checkpoint_mtime_ns: mtime,
            dataset_root: cfg.dataset_root.clone(),
            descriptor: cfg.descriptor.clone(),
            methods: cfg
                .score
                .methods
                .iter()
                .map(|m| m.name().to_owned())
                .collect(),
            logit_cue: cfg.score.logit_cue.name().to_owned(),
            cue_norm: cfg.score.cue_norm.name().to_owned(),
            unseen: (cfg.score.unseen.name().to_owned(), cfg.score.unseen_margin),
            depth_conflict: (cfg.score.depth_conflict, cfg.score.depth_conflict_height),
            radii_m: cfg.radii_m.clone(),
            candidates: Some((
                cfg.outputs.candidates_threshold,
                cfg.outputs.candidates_min_voxels,
            )),
            depth: Some(depth_sources(cfg)),
            precision: Some(
                cfg.stages
                    .iter()
                    .filter(|s| {
                        matches!(
                            s.name,
                            StageName::Lift | StageName::Refine | StageName::Backbone
                        )
                    })
                    .map(|s| format!("{} {}", s.name, s.precision))
                    .collect(),
            ),
        }
    }

    /// `run_dir/.proood/fingerprint.json`.
    pub fn path(cfg: &ResolvedPipeline) -> PathBuf {
        cfg.control_dir().join("fingerprint.json")
    }

    /// Writes it.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| ConfigError::Internal(format!("fingerprint: {e}")))?;
        proood_formats::atomic::write_bytes(path, text.as_bytes())?;
        Ok(())
    }

    /// Errors naming the first difference to the fingerprint saved at `path` (none saved:
    /// nothing to compare, Ok).
    pub fn check_against(&self, path: &Path) -> Result<(), ConfigError> {
        let Ok(text) = std::fs::read_to_string(path) else {
            return Ok(());
        };
        let Ok(old) = serde_json::from_str::<Fingerprint>(&text) else {
            return Ok(());
        };
        match self.difference_from(&old) {
            None => Ok(()),
            Some(d) => Err(ConfigError::key(
                "command line: ",
                "--resume",
                path.display(),
                format!(
                    "the outputs were written with {} {}, this run uses {}",
                    d.what, d.was, d.now
                ),
                "resume with the same settings, or write to a new --out (or drop --resume to recompute every frame)",
            )),
        }
    }

    /// The first setting that differs between `old` and this fingerprint, if any. Depth
    /// sources are compared for the sequences both name.
    pub fn difference_from(&self, old: &Fingerprint) -> Option<Difference> {
        let diff = |what: &str, was: String, now: String| {
            Some(Difference {
                what: what.to_owned(),
                was,
                now,
            })
        };
        if old.checkpoint != self.checkpoint
            || old.checkpoint_bytes != self.checkpoint_bytes
            || old.checkpoint_mtime_ns != self.checkpoint_mtime_ns
        {
            return diff(
                "checkpoint",
                old.checkpoint.display().to_string(),
                format!("{} (or it changed since)", self.checkpoint.display()),
            );
        }
        if old.dataset_root != self.dataset_root || old.descriptor != self.descriptor {
            return diff(
                "dataset",
                format!("{} ({})", old.dataset_root.display(), old.descriptor),
                format!("{} ({})", self.dataset_root.display(), self.descriptor),
            );
        }
        if old.methods != self.methods
            || old.logit_cue != self.logit_cue
            || old.cue_norm != self.cue_norm
            || unseen_rule(&old.unseen) != unseen_rule(&self.unseen)
            || conflict_rule(&old.depth_conflict) != conflict_rule(&self.depth_conflict)
        {
            let show = |f: &Fingerprint| {
                format!(
                    "{:?} / logit cue {} / cue norm {} / {} / {}",
                    f.methods,
                    f.logit_cue,
                    f.cue_norm,
                    unseen_rule(&f.unseen),
                    conflict_rule(&f.depth_conflict)
                )
            };
            return diff("score methods", show(old), show(self));
        }
        if old.radii_m != self.radii_m {
            return diff(
                "metrics.radii_m",
                format!("{:?}", old.radii_m),
                format!("{:?}", self.radii_m),
            );
        }
        if old.candidates != self.candidates {
            let show = |c: Option<(f32, usize)>| {
                c.map_or("no candidates".to_owned(), |(t, n)| {
                    format!("threshold {t}, min_voxels {n}")
                })
            };
            return diff(
                "outputs.candidates_threshold / candidates_min_voxels",
                show(old.candidates),
                show(self.candidates),
            );
        }
        if let (Some(was), Some(now)) = (&old.depth, &self.depth) {
            let sequence = |e: &String| e.split_once(": ").map(|(s, _)| s.to_owned());
            for w in was {
                if let Some(n) = now.iter().find(|n| sequence(n) == sequence(w))
                    && n != w
                {
                    return diff("depth", w.clone(), n.clone());
                }
            }
        }
        if let (Some(was), Some(now)) = (&old.precision, &self.precision)
            && was != now
        {
            return diff("precision", was.join(", "), now.join(", "));
        }
        None
    }
}

/// A setting that differs between two fingerprints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// Which (`checkpoint`, `score methods`, ...).
    pub what: String,
    /// In the older (or first) one.
    pub was: String,
    /// In this one.
    pub now: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fingerprint(candidates: Option<(f32, usize)>) -> Fingerprint {
        Fingerprint {
            checkpoint: "m.safetensors".into(),
            checkpoint_bytes: 10,
            checkpoint_mtime_ns: 7,
            dataset_root: "data".into(),
            descriptor: "synthetic".into(),
            methods: vec!["echo".into()],
            logit_cue: "voxel".into(),
            cue_norm: "released".into(),
            unseen: keep_unseen(),
            depth_conflict: no_depth_conflict(),
            radii_m: vec![0.8, 1.0, 1.2],
            candidates,
            depth: Some(vec!["07: file".into()]),
            precision: Some(vec!["lift fp32".into()]),
        }
    }

    #[test]
    fn other_candidate_settings_refuse_the_resume() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fingerprint.json");
        fingerprint(Some((0.7, 8))).save(&path).unwrap();
        assert!(fingerprint(Some((0.7, 8))).check_against(&path).is_ok());
        let e = fingerprint(Some((0.5, 8)))
            .check_against(&path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("candidates_threshold")
                && e.contains("threshold 0.7")
                && e.contains("threshold 0.5"),
            "{e}"
        );
        // A fingerprint of a run made before candidates existed has none: also refused.
        let old = serde_json::to_string(&fingerprint(None))
            .unwrap()
            .replace(",\"candidates\":null", "");
        std::fs::write(&path, old).unwrap();
        let e = fingerprint(Some((0.7, 8)))
            .check_against(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no candidates"), "{e}");
    }

    #[test]
    fn another_depth_source_or_nearest_depth_refuses_the_resume() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fingerprint.json");
        let with = |d: &str| Fingerprint {
            depth: Some(vec![d.to_owned()]),
            ..fingerprint(None)
        };
        with("07: stereo (min depth 2.5 m)").save(&path).unwrap();
        assert!(
            with("07: stereo (min depth 2.5 m)")
                .check_against(&path)
                .is_ok()
        );
        let e = with("07: stereo (min depth 4 m)")
            .check_against(&path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("min depth 2.5 m") && e.contains("min depth 4 m"),
            "{e}"
        );
        assert!(with("07: file").check_against(&path).is_err());
        // A fingerprint from before the field: nothing to compare.
        let old = serde_json::to_string(&Fingerprint {
            depth: None,
            ..fingerprint(None)
        })
        .unwrap();
        std::fs::write(&path, old.replace(",\"depth\":null", "")).unwrap();
        assert!(
            with("07: stereo (min depth 4 m)")
                .check_against(&path)
                .is_ok()
        );
    }

    #[test]
    fn another_cue_normalisation_refuses_the_resume_and_old_runs_read_as_released() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fingerprint.json");
        let released = fingerprint(Some((0.7, 8)));
        let scene = Fingerprint {
            cue_norm: "scene".into(),
            ..released.clone()
        };
        released.save(&path).unwrap();
        let e = scene.check_against(&path).unwrap_err().to_string();
        assert!(
            e.contains("cue norm released")
                && e.contains("cue norm scene")
                && e.contains("--resume"),
            "{e}"
        );
        // A run made before the setting existed used the released normalisation.
        let old = serde_json::to_string(&released)
            .unwrap()
            .replace(",\"cue_norm\":\"released\"", "");
        assert!(!old.contains("cue_norm"), "{old}");
        std::fs::write(&path, old).unwrap();
        assert!(released.check_against(&path).is_ok());
        assert!(scene.check_against(&path).is_err());
    }

    #[test]
    fn another_unseen_rule_or_margin_refuses_the_resume_and_old_runs_read_as_keep() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fingerprint.json");
        let keep = fingerprint(Some((0.7, 8)));
        let floor = Fingerprint {
            unseen: ("floor".into(), 1.2),
            ..keep.clone()
        };
        floor.save(&path).unwrap();
        let e = keep.check_against(&path).unwrap_err().to_string();
        assert!(
            e.contains("unseen floor (margin 1.2 m)") && e.contains("unseen keep"),
            "{e}"
        );
        let wider = Fingerprint {
            unseen: ("floor".into(), 2.0),
            ..keep.clone()
        };
        assert!(
            wider
                .check_against(&path)
                .unwrap_err()
                .to_string()
                .contains("margin 2 m")
        );
        // Keeping every score: the margin plays no part.
        keep.save(&path).unwrap();
        assert!(
            Fingerprint {
                unseen: ("keep".into(), 3.0),
                ..keep.clone()
            }
            .check_against(&path)
            .is_ok()
        );
        // A run made before the setting existed kept every score.
        let old = serde_json::to_string(&keep)
            .unwrap()
            .replace(",\"unseen\":[\"keep\",1.2]", "");
        assert!(!old.contains("unseen"), "{old}");
        std::fs::write(&path, old).unwrap();
        assert!(keep.check_against(&path).is_ok());
        assert!(floor.check_against(&path).is_err());
    }

    #[test]
    fn another_depth_conflict_rule_refuses_the_resume_and_old_runs_read_as_off() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fingerprint.json");
        let off = fingerprint(Some((0.7, 8)));
        let on = Fingerprint {
            depth_conflict: (5, 0.8),
            ..off.clone()
        };
        on.save(&path).unwrap();
        let e = off.check_against(&path).unwrap_err().to_string();
        assert!(
            e.contains("depth conflict 5 points (up to 0.8 m)") && e.contains("no depth conflict"),
            "{e}"
        );
        let higher = Fingerprint {
            depth_conflict: (5, 1.2),
            ..off.clone()
        };
        assert!(
            higher
                .check_against(&path)
                .unwrap_err()
                .to_string()
                .contains("up to 1.2 m")
        );
        // Off: the height plays no part.
        off.save(&path).unwrap();
        assert!(
            Fingerprint {
                depth_conflict: (0, 3.0),
                ..off.clone()
            }
            .check_against(&path)
            .is_ok()
        );
        // A run made before the rule existed had it off.
        let old = serde_json::to_string(&off)
            .unwrap()
            .replace(",\"depth_conflict\":[0,0.8]", "");
        assert!(!old.contains("depth_conflict"), "{old}");
        std::fs::write(&path, old).unwrap();
        assert!(off.check_against(&path).is_ok());
        assert!(on.check_against(&path).is_err());
    }
}
