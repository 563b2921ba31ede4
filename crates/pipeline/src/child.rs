//! The stage-process side of a shared-memory run (`proood stage <name> --replica K --run-id
//! ID --config FILE`): create this stage replica's lanes of its edges, say ready, wait for the start signal on stdin, run the
//! stage loop, report. Exit codes tell the orchestrator who is to blame:
//!
//! | code | meaning |
//! |---|---|
//! | 0 | the stream ended normally |
//! | 2 | this stage failed (set-up, a fatal error, or a frame with `on_frame_error = "fail"`) |
//! | 3 | a neighbour failed (its process died, closed its edge, or hung past the watchdog) |
//! | 4 | the orchestrator went away before the start signal |

use std::io::{BufRead, Write};
use std::time::Duration;

use proood_runtime::stage::{FrameErrorPolicy, RunError, RunOptions, run_stage_with};
use proood_runtime::transport::shm::{RunPaths, ShmPublisher, ShmSubscriber};
use proood_runtime::transport::{Dealer, Merger};
use proood_runtime::{EdgeConfig, Publisher, Stage, Subscriber, TransportError, WaitPolicy};

use crate::observe::{Event, Observed, StageReport, peak_rss_bytes, set_run_started};
use proood_config::edges::EdgePlan;
use proood_config::{OnFrameError, ResolvedPipeline, StageInstance};

/// Exit code: normal end.
pub const EXIT_OK: i32 = 0;
/// Exit code: this stage failed.
pub const EXIT_STAGE_FAILED: i32 = 2;
/// Exit code: a neighbouring stage failed.
pub const EXIT_NEIGHBOUR_FAILED: i32 = 3;
/// Exit code: no start signal.
pub const EXIT_NO_START: i32 = 4;

/// Ends the stage process now with `code`, skipping exit-time destructors: libtorch's
/// (with its CUDA libraries) take close to a second at exit, and everything of the stage is
/// already finished by then (edges dropped, files renamed into place, stdout flushed).
pub fn exit_now(code: i32) -> ! {
    let _ = std::io::stdout().flush();
    let _ = std::io::stderr().flush();
    // SAFETY: _exit(2) ends the process; nothing runs after it.
    unsafe { libc::_exit(code) }
}

/// Writes one protocol line to stdout.
pub fn emit(event: &Event) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{}", event.to_line());
    let _ = out.flush();
}

/// The edge settings of a run's edge.
pub fn edge_config(cfg: &ResolvedPipeline, edge: &EdgePlan) -> EdgeConfig {
    let mut c = EdgeConfig::new(edge.depth, edge.max_message_len);
    c.wait = WaitPolicy {
        timeout: Some(Duration::from_secs(cfg.watchdog_s)),
        ..WaitPolicy::default()
    };
    c
}

/// The stage loop's frame-error policy.
pub fn frame_policy(cfg: &ResolvedPipeline) -> RunOptions {
    RunOptions {
        on_frame_error: match cfg.on_frame_error {
            OnFrameError::Fail => FrameErrorPolicy::Abort,
            OnFrameError::Skip => FrameErrorPolicy::Skip,
        },
    }
}

/// Whether a loop error is a neighbour's fault rather than this stage's.
pub fn is_neighbour_failure(e: &RunError) -> bool {
    match e {
        RunError::Transport { source, .. } => matches!(
            **source,
            TransportError::PeerDied { .. }
                | TransportError::Closed { .. }
                | TransportError::Timeout { .. }
                | TransportError::Cancelled { .. }
        ),
        RunError::UnexpectedEnd { .. } => true,
        _ => false,
    }
}

/// A stage-loop error in words, with frames named "seq/NNNNNN".
pub fn describe(cfg: &ResolvedPipeline, e: &RunError) -> String {
    let id = |f: Option<(u64, u64)>| match f {
        Some((s, n)) => format!(
            "{}/{n:06}",
            cfg.sequences
                .get(s as usize)
                .map_or("?", |p| p.name.as_str())
        ),
        None => "(none)".to_owned(),
    };
    match e {
        RunError::Stage {
            frame: Some(f),
            source,
            ..
        } => format!("failed on frame {}: {source}", id(Some(*f))),
        RunError::Stage {
            frame: None,
            source,
            ..
        } => format!("failed: {source}"),
        RunError::Transport {
            last_frame, source, ..
        } => format!("{source} (after frame {})", id(*last_frame)),
        RunError::UnexpectedEnd {
            edge, last_frame, ..
        } => {
            format!(
                "the input edge '{edge}' closed without end-of-stream after frame {}: the upstream stage stopped early",
                id(*last_frame)
            )
        }
        other => other.to_string(),
    }
}

/// The input of stage replica `me` over its lanes `(upstream replica, subscriber)`: the one
/// subscriber itself when neither end is replicated, else a [`Merger`] that takes the
/// messages back in stream order.
pub fn merged_input<S: Subscriber + 'static>(
    cfg: &ResolvedPipeline,
    me: StageInstance,
    mut lanes: Vec<(usize, S)>,
) -> Result<Option<Box<dyn Subscriber>>, TransportError> {
    let Some(edge) = cfg.input_edge(me.name) else {
        return Ok(None);
    };
    let upstream = cfg.replicas(edge.from);
    if upstream == 1 && me.replicas == 1 && lanes.len() == 1 {
        return Ok(lanes.pop().map(|(_, s)| Box::new(s) as Box<dyn Subscriber>));
    }
    Ok(Some(Box::new(Merger::new(
        &edge.name,
        me.replica(),
        upstream,
        lanes,
    )?)))
}

/// The output of stage replica `me` over its lanes `(downstream replica, publisher)`: the one
/// publisher itself when neither end is replicated, else a [`Dealer`] that deals the frames
/// round-robin.
pub fn dealt_output<P: Publisher + 'static>(
    cfg: &ResolvedPipeline,
    me: StageInstance,
    mut lanes: Vec<(usize, P)>,
) -> Result<Option<Box<dyn Publisher>>, TransportError> {
    let Some(edge) = cfg.output_edge(me.name) else {
        return Ok(None);
    };
    let downstream = cfg.replicas(edge.to);
    if downstream == 1 && me.replicas == 1 && lanes.len() == 1 {
        return Ok(lanes.pop().map(|(_, p)| Box::new(p) as Box<dyn Publisher>));
    }
    Ok(Some(Box::new(Dealer::new(
        &edge.name,
        me.replica(),
        downstream,
        lanes,
    )?)))
}

/// Opens this replica's lanes of its input and output edges in shared memory.
fn shm_edges(
    cfg: &ResolvedPipeline,
    me: StageInstance,
    paths: &RunPaths,
) -> Result<(Option<Box<dyn Subscriber>>, Option<Box<dyn Publisher>>), TransportError> {
    let mut inputs = Vec::new();
    if let Some(edge) = cfg.input_edge(me.name) {
        for (k, r, lane) in cfg.lanes(edge) {
            if r == me.replica {
                inputs.push((
                    k,
                    ShmSubscriber::create(paths, &lane, &edge_config(cfg, edge))?,
                ));
            }
        }
    }
    let mut outputs = Vec::new();
    if let Some(edge) = cfg.output_edge(me.name) {
        for (k, r, lane) in cfg.lanes(edge) {
            if k == me.replica {
                outputs.push((
                    r,
                    ShmPublisher::create(paths, &lane, &edge_config(cfg, edge))?,
                ));
            }
        }
    }
    Ok((
        merged_input(cfg, me, inputs)?,
        dealt_output(cfg, me, outputs)?,
    ))
}

/// Runs `stage` as the stage replica `me` of run `run_id` and returns the exit code (see the
/// module docs). Every outcome is also reported as an [`Event`] on stdout.
pub fn run(
    cfg: &ResolvedPipeline,
    me: StageInstance,
    run_id: &str,
    stage: Box<dyn Stage + '_>,
) -> i32 {
    let fail = |message: String, code: i32| {
        eprintln!("proood stage {me}: {message}");
        emit(&Event::Error { message });
        code
    };
    let paths = match RunPaths::new(run_id) {
        Ok(p) => p,
        Err(e) => return fail(e.to_string(), EXIT_STAGE_FAILED),
    };
    let (input, output) = match shm_edges(cfg, me, &paths) {
        Ok(ends) => ends,
        Err(e) => return fail(e.to_string(), EXIT_STAGE_FAILED),
    };
    let pid = std::process::id();
    emit(&Event::Ready { pid });
    let mut line = String::new();
    match std::io::stdin().lock().read_line(&mut line) {
        Ok(n) if n > 0 && line.starts_with("go") => {
            let ns = line
                .split_whitespace()
                .nth(1)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(crate::observe::now_ns);
            set_run_started(ns);
        }
        _ => {
            return fail(
                "the orchestrator went away before starting the run".into(),
                EXIT_NO_START,
            );
        }
    }
    let mut observed = Observed::new(me.name, stage, Box::new(|e| emit(&e)));
    match run_stage_with(&mut observed, input, output, &frame_policy(cfg)) {
        Ok(profile) => {
            emit(&Event::Done {
                report: StageReport {
                    stage: me.name,
                    replica: me.replica,
                    pid,
                    peak_rss_bytes: peak_rss_bytes(),
                    profile,
                },
            });
            EXIT_OK
        }
        Err(e) => {
            let code = if is_neighbour_failure(&e) {
                EXIT_NEIGHBOUR_FAILED
            } else {
                EXIT_STAGE_FAILED
            };
            fail(describe(cfg, &e), code)
        }
    }
}
