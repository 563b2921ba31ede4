//! The run's clock: nanoseconds since the Unix epoch, and when the run started streaming (the
//! orchestrator's start signal, recorded in every stage process), from which the sink reports
//! the run's wall time.

use std::sync::OnceLock;
use std::time::{SystemTime, UNIX_EPOCH};

/// Nanoseconds since the Unix epoch.
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

static RUN_STARTED_NS: OnceLock<u64> = OnceLock::new();

/// Records when the run started streaming.
pub fn set_run_started(ns: u64) {
    let _ = RUN_STARTED_NS.set(ns);
}

/// When the run started streaming (ns since the epoch), if known.
pub fn run_started_ns() -> Option<u64> {
    RUN_STARTED_NS.get().copied()
}
