//! Removing every iceoryx2 resource of a run, also after stage processes were killed.
//!
//! 1. iceoryx2's own mechanism: list the run's nodes (`Node::list` with the run's config);
//!    every node whose process is gone (node monitor lock released by the kernel) is a dead
//!    node, and `remove_stale_resources` removes its ports, its connections and every
//!    service it was the last user of.
//! 2. If no node of the run is alive any more, whatever is left with the run's prefix in
//!    `/dev/shm`, and the run's root directory under `/tmp/iceoryx2`, are deleted. They are
//!    the run's by construction (see [`RunPaths`]); the report lists what step 2 had to
//!    remove, which is empty when step 1 was complete.
//!
//! Nodes that are still alive are never touched; the report counts them.

use std::time::Duration;

use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::{CallbackProgression, ipc};

use super::run::RunPaths;
use crate::transport::TransportError;

/// What [`cleanup_run`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CleanupReport {
    /// The run id.
    pub run_id: String,
    /// Dead nodes whose stale resources iceoryx2 removed.
    pub dead_nodes_removed: usize,
    /// Dead nodes whose removal failed (message per node).
    pub dead_node_failures: Vec<String>,
    /// Nodes of the run still alive (their resources were left alone).
    pub alive_nodes: usize,
    /// Nodes whose state could not be determined.
    pub unknown_nodes: usize,
    /// Files iceoryx2's cleanup left behind that step 2 deleted.
    pub leftovers_removed: Vec<String>,
    /// Whether the run's root directory is gone afterwards.
    pub root_removed: bool,
}

/// Removes every iceoryx2 resource of run `run_id` whose owning process is gone (see the
/// module docs). Safe to call at any time, any number of times.
pub fn cleanup_run(run_id: &str) -> Result<CleanupReport, TransportError> {
    let paths = RunPaths::new(run_id)?;
    let mut report = CleanupReport {
        run_id: run_id.to_owned(),
        ..CleanupReport::default()
    };
    if paths.root_dir.exists() {
        let config = paths.config()?;
        let mut dead = Vec::new();
        Node::<ipc::Service>::list(&config, |state| {
            match state {
                NodeState::Alive(_) => report.alive_nodes += 1,
                NodeState::Dead(view) => dead.push(view),
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.unknown_nodes += 1,
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::Iceoryx {
            edge: run_id.to_owned(),
            op: "node list",
            detail: format!("{e:?}"),
        })?;
        for view in dead {
            let id = iceoryx2::node::NodeView::id(&view).value();
            match view.blocking_remove_stale_resources(Duration::from_secs(5)) {
                Ok(()) => report.dead_nodes_removed += 1,
                Err(e) => report.dead_node_failures.push(format!("node {id}: {e:?}")),
            }
        }
    }
    if report.alive_nodes == 0 {
        for file in paths.shm_files().into_iter().chain(paths.root_files()) {
            if std::fs::remove_file(&file).is_ok() {
                report.leftovers_removed.push(file.display().to_string());
            }
        }
        if paths.root_dir.exists() {
            std::fs::remove_dir_all(&paths.root_dir).map_err(|e| TransportError::Io {
                run: run_id.to_owned(),
                op: "remove directory",
                path: paths.root_dir.display().to_string(),
                detail: e.to_string(),
            })?;
        }
    }
    report.root_removed = !paths.root_dir.exists();
    Ok(report)
}
