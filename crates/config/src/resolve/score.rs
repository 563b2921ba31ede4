//! `[score]` and `[metrics]`: the score options (the file's, then the flags'), and the AuPRC_r
//! radii.

use proood_formats::dataset::Dataset;
use proood_model::ScoreOptions;

use super::Ctx;
use crate::error::ConfigError;
use crate::score_flags::option_error;

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    dataset: &Dataset,
) -> Result<(ScoreOptions, Vec<f64>), ConfigError> {
    let f = &ctx.file.score;
    let d = ScoreOptions::default();
    let file = ScoreOptions {
        methods: f.methods.clone().unwrap_or(d.methods.clone()),
        logit_cue: f.logit_cue.unwrap_or(d.logit_cue),
        cue_norm: f.cue_norm.unwrap_or(d.cue_norm),
        unseen: f.unseen.unwrap_or(d.unseen),
        unseen_margin: f.unseen_margin.unwrap_or(d.unseen_margin),
        depth_conflict: f.depth_conflict.unwrap_or(d.depth_conflict),
        depth_conflict_height: f.depth_conflict_height.unwrap_or(d.depth_conflict_height),
        // The dataset's descriptor names its instance (thing) and ground classes; a descriptor
        // without the flags keeps SemanticKITTI's.
        ass_instance_classes: nonempty(dataset.instance_ids())
            .unwrap_or(d.ass_instance_classes.clone()),
        ground_classes: nonempty(dataset.ground_ids()).unwrap_or(d.ground_classes.clone()),
        ..d
    };
    let voxel = f64::from(dataset.grid.voxel_size);
    file.validate(voxel)
        .map_err(|e| option_error(&ctx.file_origin, &format!("score.{}", e.field), e))?;
    let score = ctx.cli.score.apply(&file, voxel)?;
    let radii_m = ctx
        .file
        .metrics
        .radii_m
        .clone()
        .unwrap_or_else(|| vec![0.8, 1.0, 1.2]);
    proood_metrics::RunConfig::for_dataset(dataset, &radii_m, true).map_err(|e| {
        ctx.from_file("metrics.radii_m").err(
            format!("{radii_m:?}"),
            e.to_string(),
            "give strictly increasing radii of at least one voxel",
        )
    })?;
    Ok((score, radii_m))
}

fn nonempty(ids: Vec<u8>) -> Option<Vec<i64>> {
    (!ids.is_empty()).then(|| ids.into_iter().map(i64::from).collect())
}
