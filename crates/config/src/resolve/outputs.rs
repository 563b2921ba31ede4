//! `[outputs]`: the OOD candidates' threshold and size, previews, and the MCAP recording.

use std::path::Path;

use super::Ctx;
use crate::error::ConfigError;
use crate::resolved::{McapOutput, OutputSettings, Shard};

pub(crate) fn resolve(ctx: &Ctx<'_>) -> Result<OutputSettings, ConfigError> {
    let (o, cli) = (&ctx.file.outputs, ctx.cli);
    let d = OutputSettings::default();
    let (threshold, src) = ctx.pick(
        &cli.candidates_threshold,
        "--candidates-threshold",
        &o.candidates_threshold,
        "outputs.candidates_threshold",
        d.candidates_threshold,
    );
    if !threshold.is_finite() {
        return Err(src.err(
            threshold,
            "not a finite number",
            "give a score threshold such as 0.7 (see `proood calibrate`)",
        ));
    }
    let (min_voxels, src) = ctx.pick(
        &cli.candidates_min_voxels,
        "--candidates-min-voxels",
        &o.candidates_min_voxels,
        "outputs.candidates_min_voxels",
        d.candidates_min_voxels,
    );
    if min_voxels == 0 {
        return Err(src.err(
            0,
            "must be at least 1",
            "give the smallest candidate size in voxels, e.g. 8",
        ));
    }
    Ok(OutputSettings {
        candidates_threshold: threshold,
        candidates_min_voxels: min_voxels,
        previews: cli.previews || o.previews.unwrap_or(false),
    })
}

/// The MCAP recording: `--mcap FILE` (one sequence, no shards), else `[outputs] mcap = true`
/// (`OUT/mcap/<seq>.mcap`), else none.
pub(crate) fn mcap(
    ctx: &Ctx<'_>,
    sequences: usize,
    shard: Option<Shard>,
    out: &Path,
) -> Result<Option<McapOutput>, ConfigError> {
    if let Some(p) = &ctx.cli.mcap {
        let src = ctx.from_cli("--mcap");
        let shown = p.display().to_string();
        if sequences != 1 {
            return Err(src.err(&shown, format!("records one sequence, this run has {sequences}"), "run one sequence, or set [outputs] mcap = true for one file per sequence under OUT/mcap/"));
        }
        if shard.is_some() {
            return Err(src.err(
                &shown,
                "every shard would write the same file",
                "set [outputs] mcap = true (one file per sequence and shard under OUT/mcap/)",
            ));
        }
        if p.is_dir() {
            return Err(src.err(&shown, "is a directory", "give the .mcap file to write"));
        }
        return Ok(Some(McapOutput::File(super::absolute(&ctx.cwd, p))));
    }
    if ctx.file.outputs.mcap.unwrap_or(false) {
        return Ok(Some(McapOutput::PerSequence(out.join("mcap"))));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overrides::Overrides;
    use std::path::PathBuf;

    #[test]
    fn a_candidate_size_of_zero_is_refused_by_key() {
        let file = crate::resolve::parse(
            "[outputs]\ncandidates_min_voxels = 0\n",
            Path::new("p.toml"),
        )
        .unwrap();
        let cli = Overrides::default();
        let ctx = Ctx {
            file: &file,
            cli: &cli,
            cwd: PathBuf::from("/"),
            base: PathBuf::from("/"),
            file_origin: "p.toml: ".into(),
        };
        let e = resolve(&ctx).unwrap_err().to_string();
        assert!(
            e.contains("outputs.candidates_min_voxels") && e.contains("at least 1"),
            "{e}"
        );
    }
}
