//! The score flags, declared once and shared by every command that scores (`proood run`,
//! `infer`, `demo`, `score`, `ablate`): each flag, when given, replaces one field of the
//! [`ScoreOptions`] the command starts from (`pipeline.toml`'s `[score]`, or the command's own
//! defaults, e.g. the demo's).

use proood_model::{CueNorm, LogitCue, ScoreMethod, ScoreOptionError, ScoreOptions, Unseen};

use crate::error::ConfigError;

/// The score flags (see the module docs).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ScoreFlags {
    /// OOD score(s), comma-separated; the first is written to ood/ and evaluated, the others
    /// to ood-<method>/ [possible values: echo, echo-global, echo-local-proto,
    /// echo-local-logit, msp, maxlogit, entropy, energy, ass].
    #[arg(
        long = "method",
        value_delimiter = ',',
        value_name = "METHOD[,METHOD...]"
    )]
    pub methods: Option<Vec<ScoreMethod>>,
    /// EchoOOD's local logit cue: voxel (as released) or class-mean (the paper's equation).
    #[arg(long, value_enum)]
    pub logit_cue: Option<LogitCue>,
    /// EchoOOD's cue normalisation: released, or scene (the paper's text: each cue min-max over
    /// the frame's predicted-occupied voxels).
    #[arg(long, value_enum)]
    pub cue_norm: Option<CueNorm>,
    /// Voxels the camera did not see in the frame (outside the image, or deeper than
    /// --unseen-margin behind the depth surface): keep their scores (as published) or floor
    /// them to the grid's minimum.
    #[arg(long, value_enum)]
    pub unseen: Option<Unseen>,
    /// Metres behind the depth surface still counted as seen.
    #[arg(long, value_name = "METRES")]
    pub unseen_margin: Option<f64>,
    /// Score a voxel the network predicts empty as occupied (by its best non-empty class) when
    /// the depth map puts at least this many points in it and it stands just above the ground
    /// predicted in its column: objects the network missed. 0: off (as published).
    #[arg(long, value_name = "POINTS")]
    pub depth_conflict: Option<u8>,
    /// The depth-conflict rule's highest voxel above the column's ground, metres.
    #[arg(long, value_name = "METRES")]
    pub depth_conflict_height: Option<f64>,
}

impl ScoreFlags {
    /// The flag that sets a field of [`ScoreOptions`].
    fn flag_of(field: &str) -> &'static str {
        match field {
            "methods" => "--method",
            "logit_cue" => "--logit-cue",
            "cue_norm" => "--cue-norm",
            "unseen" => "--unseen",
            "unseen_margin" => "--unseen-margin",
            "depth_conflict" => "--depth-conflict",
            "depth_conflict_height" => "--depth-conflict-height",
            _ => "--method",
        }
    }

    /// `base` with every given flag applied, checked on a grid of `voxel_size` metres. `base`
    /// must be valid already, so an error names the flag that made it invalid.
    pub fn apply(&self, base: &ScoreOptions, voxel_size: f64) -> Result<ScoreOptions, ConfigError> {
        let mut o = base.clone();
        if let Some(m) = &self.methods {
            o.methods = m.clone();
        }
        if let Some(v) = self.logit_cue {
            o.logit_cue = v;
        }
        if let Some(v) = self.cue_norm {
            o.cue_norm = v;
        }
        if let Some(v) = self.unseen {
            o.unseen = v;
        }
        if let Some(v) = self.unseen_margin {
            o.unseen_margin = v;
        }
        if let Some(v) = self.depth_conflict {
            o.depth_conflict = v;
        }
        if let Some(v) = self.depth_conflict_height {
            o.depth_conflict_height = v;
        }
        o.validate(voxel_size)
            .map_err(|e| option_error("command line: ", Self::flag_of(e.field), e))?;
        Ok(o)
    }

    /// Flags that set every field to its value in `o` (for a command that computes its
    /// options itself and passes them on, as the demo does).
    pub fn of(o: &ScoreOptions) -> ScoreFlags {
        ScoreFlags {
            methods: Some(o.methods.clone()),
            logit_cue: Some(o.logit_cue),
            cue_norm: Some(o.cue_norm),
            unseen: Some(o.unseen),
            unseen_margin: Some(o.unseen_margin),
            depth_conflict: Some(o.depth_conflict),
            depth_conflict_height: Some(o.depth_conflict_height),
        }
    }

    /// Whether no flag is given.
    pub fn is_empty(&self) -> bool {
        *self == ScoreFlags::default()
    }
}

/// A [`ScoreOptionError`] as a key error of `origin` (`"command line: "`, a file) and `key`.
pub fn option_error(origin: &str, key: &str, e: ScoreOptionError) -> ConfigError {
    ConfigError::key(origin, key, e.value, e.problem, e.fix)
}
