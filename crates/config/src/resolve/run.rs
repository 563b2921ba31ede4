//! `[run]`: transport, frame errors, watchdog, profile, the output folder and the shard.

use std::path::PathBuf;

use super::Ctx;
use crate::error::ConfigError;
use crate::overrides::shard_from;
use crate::resolved::{OnFrameError, Shard, Transport};

/// The resolved `[run]` section.
pub(crate) struct RunPart {
    pub transport: Transport,
    pub on_frame_error: OnFrameError,
    pub watchdog_s: u64,
    pub profile: bool,
    pub out: PathBuf,
    pub shard: Option<Shard>,
    pub run_dir: PathBuf,
}

pub(crate) fn resolve(
    ctx: &Ctx<'_>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<RunPart, ConfigError> {
    let (file, cli) = (&ctx.file.run, ctx.cli);
    let transport = cli.transport.or(file.transport).unwrap_or(Transport::Shm);
    let on_frame_error = cli
        .on_frame_error
        .or(file.on_frame_error)
        .unwrap_or(OnFrameError::Fail);
    let watchdog_s = file.watchdog_s.unwrap_or(600);
    if watchdog_s == 0 {
        return Err(ctx.from_file("run.watchdog_s").err(
            0,
            "a watchdog of 0 s fails every wait",
            "give the longest a stage may wait, e.g. 600",
        ));
    }
    let profile = cli.profile || file.profile.unwrap_or(false);
    let (out, src) = ctx.pick_path(&cli.out, "--out", &file.out, "run.out", "out/run");
    if out.exists() && !out.is_dir() {
        return Err(src.err(
            out.display(),
            "exists and is not a directory",
            "choose an output folder",
        ));
    }
    let shard = shard_from(cli.shard.as_deref(), env)?;
    let run_dir = match shard {
        Some(Shard { index, count }) => out.join(format!("shard-{index}-of-{count}")),
        None => out.clone(),
    };
    Ok(RunPart {
        transport,
        on_frame_error,
        watchdog_s,
        profile,
        out,
        shard,
        run_dir,
    })
}
