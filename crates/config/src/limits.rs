//! Resource limits of a run, checked at resolve time (before any process starts), each
//! with an error naming the key, the value and the fix:
//!
//! | limit | value | why |
//! |---|---|---|
//! | queue depth of a stage (`stages.<name>.queue_depth`) | 1 ..= [`MAX_QUEUE_DEPTH`] (64) | every queued frame is preallocated shared memory; deeper queues only add latency |
//! | largest message of an edge (one frame's tensors) | [`MAX_MESSAGE_BYTES`] (1 GiB) | one preallocated chunk per queued frame; a frame this large is a wrong grid, image or channel count |
//! | shared memory of a run (all edges) | [`MAX_RUN_SHM_BYTES`] (16 GiB) | what a run may pin in RAM-backed `/dev/shm` |
//! | free space of `/dev/shm` (`statvfs`) | >= what the run's edges preallocate | else the first loan of a full `/dev/shm` ends a stage with SIGBUS mid-run |
//!
//! The bytes an edge preallocates are the runtime's ([`edge_shm_bytes`]): `depth` chunks of
//! the edge's largest message plus headers, once per lane between replicas
//! ([`ResolvedPipeline::shm_bytes`](crate::ResolvedPipeline::shm_bytes)). Test hook: `PROOOD_DEBUG_DEV_SHM_FREE_BYTES=N`
//! makes the check believe `/dev/shm` has `N` bytes free (a real `/dev/shm` cannot be
//! shrunk by a test).

use std::path::Path;

use proood_runtime::transport::shm::DEV_SHM;
#[cfg(doc)]
use proood_runtime::transport::shm::edge_shm_bytes;

use crate::error::ConfigError;
use crate::resolved::ResolvedPipeline;

/// Largest queue depth of a stage.
pub const MAX_QUEUE_DEPTH: usize = 64;
/// Largest message one edge may carry (one frame), bytes.
pub const MAX_MESSAGE_BYTES: u64 = 1 << 30;
/// Largest shared memory of all edges of a run together, bytes.
pub const MAX_RUN_SHM_BYTES: u64 = 16 << 30;
/// Test hook: pretend `/dev/shm` has this many bytes free.
pub const FREE_BYTES_HOOK: &str = "PROOOD_DEBUG_DEV_SHM_FREE_BYTES";

fn mb(bytes: u64) -> String {
    format!("{:.1} MB", bytes as f64 / 1e6)
}

/// Checks the queue depths and edge sizes of `cfg` (any transport), and for `shm` the
/// shared memory of the run against the limit and the free space of `/dev/shm`.
pub fn check(
    cfg: &ResolvedPipeline,
    shm: bool,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<(), ConfigError> {
    for s in &cfg.stages {
        if s.queue_depth > MAX_QUEUE_DEPTH {
            return Err(ConfigError::key(
                "",
                &format!("stages.{}.queue_depth", s.name),
                s.queue_depth,
                format!("more than the limit of {MAX_QUEUE_DEPTH} queued frames"),
                format!("use 1..={MAX_QUEUE_DEPTH} (2 lets neighbours work in parallel)"),
            ));
        }
    }
    for e in &cfg.edges {
        if e.max_message_len as u64 > MAX_MESSAGE_BYTES {
            return Err(ConfigError::key(
                "",
                &format!("edge {}", e.name),
                mb(e.max_message_len as u64),
                format!(
                    "one frame's message would exceed the limit of {} per frame",
                    mb(MAX_MESSAGE_BYTES)
                ),
                "check the image size of the dataset and the checkpoint's grids and channels (a frame this large is a wrong configuration), or use --transport inproc",
            ));
        }
    }
    if !shm {
        return Ok(());
    }
    let need = cfg.shm_bytes();
    let per_edge = || {
        cfg.edges
            .iter()
            .map(|e| match cfg.lanes(e).len() {
                1 => format!("{} {} x {}", e.name, e.depth, mb(e.max_message_len as u64)),
                n => format!(
                    "{} {n} lanes x {} x {}",
                    e.name,
                    e.depth,
                    mb(e.max_message_len as u64)
                ),
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    if need > MAX_RUN_SHM_BYTES {
        return Err(ConfigError::key(
            "",
            "stages.*.queue_depth",
            per_edge(),
            format!(
                "the queues need {} of shared memory, more than the limit of {} per run",
                mb(need),
                mb(MAX_RUN_SHM_BYTES)
            ),
            "lower the queue depths or the replicas, or use --transport inproc",
        ));
    }
    let free = match env(FREE_BYTES_HOOK).and_then(|v| v.trim().parse::<u64>().ok()) {
        Some(pretend) => Some(pretend),
        None => free_bytes(Path::new(DEV_SHM)),
    };
    let Some(free) = free else { return Ok(()) };
    if need > free {
        return Err(ConfigError::key(
            "",
            "stages.*.queue_depth",
            per_edge(),
            format!(
                "the queues need {} of shared memory but {DEV_SHM} has {} free",
                mb(need),
                mb(free)
            ),
            "lower the queue depths, or enlarge /dev/shm (e.g. docker --shm-size, or mount -o remount,size=... /dev/shm), or use --transport inproc",
        ));
    }
    Ok(())
}

/// Free bytes of the file system at `path` (`statvfs`), `None` when it cannot be asked.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: a zeroed statvfs is a valid out-value.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path, `s` a valid out-pointer.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut s) };
    (rc == 0).then(|| s.f_bavail as u64 * s.f_frsize as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proood_runtime::transport::shm::edge_shm_bytes;

    #[test]
    fn edge_bytes_are_depth_chunks_plus_overhead() {
        // 2 x (8 MiB + 64) + the fixed part: the "measured 16.78 MB" of the runtime's docs.
        let b = edge_shm_bytes(2, 8 << 20);
        assert_eq!(
            b,
            2 * ((8 << 20) + 64) + proood_runtime::transport::shm::EDGE_OVERHEAD_BYTES
        );
        // Rounded up to 64-byte blocks.
        assert_eq!(edge_shm_bytes(1, 65) - edge_shm_bytes(1, 64), 64);
    }

    #[test]
    fn free_space_of_a_real_file_system() {
        assert!(free_bytes(Path::new("/")).is_some());
        assert!(free_bytes(Path::new("/no/such/dir")).is_none());
    }
}
