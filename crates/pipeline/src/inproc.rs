//! Running the stages as threads of this process over crossbeam channels
//! (`transport = "inproc"`): the same stage values, the same stage loop and the same message
//! bytes as the process run, so outputs are byte-identical; used by tests and comparisons.
//!
//! A failing stage cancels every edge (all blocked calls return at once), the other
//! threads stop, and the error names the stage that failed first on its own account (not
//! one that only saw its neighbour go). libtorch's intra-op thread count is process-wide
//! here: the caller sets it once.

use std::time::{Duration, Instant};

use crossbeam::channel::{bounded, unbounded};
use proood_runtime::stage::run_stage_with;
use proood_runtime::transport::inproc::{InprocPublisher, InprocSubscriber};
use proood_runtime::transport::lanes::inproc_lanes;
use proood_runtime::{CancelFlag, Stage};

use crate::child::{
    dealt_output, describe, edge_config, frame_policy, is_neighbour_failure, merged_input,
};
use crate::error::PipelineError;
use crate::monitor::Monitor;
use crate::observe::{Event, Observed, StageReport, now_ns, peak_rss_bytes, set_run_started};
use crate::signals::Interrupt;
use crate::supervise::RunOutcome;
use proood_config::{ResolvedPipeline, StageName};

/// Builds the stage value of a name (the same function the stage processes use).
pub type Factory<'f> = dyn Fn(StageName) -> Result<Box<dyn Stage>, String> + Sync + 'f;

/// How a stage thread ended.
enum Ended {
    Ok,
    /// Failed on its own account.
    Failed(String),
    /// Stopped because a neighbour failed or the run was cancelled.
    Neighbour(String),
}

/// Every replica's lanes of every edge, by position in `cfg.instances()`.
#[allow(clippy::type_complexity)]
fn lanes_by_instance(
    cfg: &ResolvedPipeline,
    cancel: &CancelFlag,
) -> Result<
    (
        Vec<Vec<(usize, InprocSubscriber)>>,
        Vec<Vec<(usize, InprocPublisher)>>,
    ),
    PipelineError,
> {
    let instances = cfg.instances();
    let position = |name: StageName, replica: usize| {
        instances
            .iter()
            .position(|i| i.name == name && i.replica == replica)
            .unwrap_or(0)
    };
    let mut inputs: Vec<Vec<_>> = instances.iter().map(|_| Vec::new()).collect();
    let mut outputs: Vec<Vec<_>> = instances.iter().map(|_| Vec::new()).collect();
    for e in &cfg.edges {
        let mut c = edge_config(cfg, e);
        c.wait.cancel = cancel.clone();
        let (a, b) = (cfg.replicas(e.from), cfg.replicas(e.to));
        let (publishers, subscribers) =
            inproc_lanes(&e.name, a, b, &c).map_err(|e| PipelineError::Run(e.to_string()))?;
        for (k, lanes) in publishers.into_iter().enumerate() {
            outputs[position(e.from, k)] = lanes;
        }
        for (r, lanes) in subscribers.into_iter().enumerate() {
            inputs[position(e.to, r)] = lanes;
        }
    }
    Ok((inputs, outputs))
}

/// Runs every stage replica of `cfg` as a thread (see the module docs).
pub fn run_threads(
    cfg: &ResolvedPipeline,
    factory: &Factory<'_>,
    monitor: &mut Monitor,
    interrupt: &Interrupt,
    tick: &mut dyn FnMut(&Monitor),
) -> Result<RunOutcome, PipelineError> {
    let cancel = CancelFlag::new();
    let instances = cfg.instances();
    let (mut inputs, mut outputs) = lanes_by_instance(cfg, &cancel)?;
    let (events, incoming) = unbounded::<(usize, Event)>();
    let pid = std::process::id();
    let policy = frame_policy(cfg);
    std::thread::scope(|scope| {
        let mut go = Vec::new();
        let mut handles = Vec::new();
        for (i, me) in instances.iter().copied().enumerate() {
            let name = me.name;
            let (go_tx, go_rx) = bounded::<u64>(1);
            go.push(go_tx);
            let input = std::mem::take(&mut inputs[i]);
            let output = std::mem::take(&mut outputs[i]);
            let events = events.clone();
            let policy = policy.clone();
            let handle = std::thread::Builder::new()
                .name(format!("stage-{me}"))
                .spawn_scoped(scope, move || {
                    let send = |e: Event| {
                        let _ = events.send((i, e));
                    };
                    let stage = match factory(name) {
                        Ok(s) => s,
                        Err(m) => {
                            send(Event::Error { message: m.clone() });
                            return Ended::Failed(m);
                        }
                    };
                    send(Event::Ready { pid });
                    let Ok(ns) = go_rx.recv() else {
                        return Ended::Neighbour("not started".into());
                    };
                    set_run_started(ns);
                    let sink = events.clone();
                    let mut observed = Observed::new(
                        name,
                        stage,
                        Box::new(move |e| {
                            let _ = sink.send((i, e));
                        }),
                    );
                    let ends = merged_input(cfg, me, input)
                        .and_then(|i| Ok((i, dealt_output(cfg, me, output)?)));
                    let (input, output) = match ends {
                        Ok(ends) => ends,
                        Err(e) => {
                            let message = e.to_string();
                            send(Event::Error {
                                message: message.clone(),
                            });
                            return Ended::Failed(message);
                        }
                    };
                    match run_stage_with(&mut observed, input, output, &policy) {
                        Ok(profile) => {
                            send(Event::Done {
                                report: StageReport {
                                    stage: name,
                                    replica: me.replica,
                                    pid,
                                    peak_rss_bytes: peak_rss_bytes(),
                                    profile,
                                },
                            });
                            Ended::Ok
                        }
                        Err(e) => {
                            let message = describe(cfg, &e);
                            send(Event::Error {
                                message: message.clone(),
                            });
                            if is_neighbour_failure(&e) {
                                Ended::Neighbour(message)
                            } else {
                                Ended::Failed(message)
                            }
                        }
                    }
                });
            match handle {
                Ok(h) => handles.push((me, h)),
                Err(e) => {
                    cancel.cancel();
                    return Err(PipelineError::Run(format!(
                        "could not start the thread of stage {name}: {e}"
                    )));
                }
            }
        }
        drop(events);

        let mut failure: Option<String> = None;
        // Set-up, then the start signal.
        let ready_by = Instant::now() + Duration::from_secs(cfg.watchdog_s);
        while !monitor.stages.iter().all(|s| s.ready) {
            if let Ok((i, e)) = incoming.recv_timeout(Duration::from_millis(50)) {
                monitor.on_event(i, &e);
            }
            if handles.iter().any(|(_, h)| h.is_finished())
                || interrupt.received().is_some()
                || Instant::now() > ready_by
            {
                failure = Some("set-up failed".into());
                break;
            }
        }
        let started_ns = now_ns();
        let started = Instant::now();
        monitor.started = Some(started);
        if failure.is_none() {
            for g in &go {
                let _ = g.send(started_ns);
            }
        }
        drop(go);
        if failure.is_some() {
            cancel.cancel();
        }
        // Streaming.
        while !handles.iter().all(|(_, h)| h.is_finished()) {
            if let Ok((i, e)) = incoming.recv_timeout(Duration::from_millis(50)) {
                let is_error = matches!(e, Event::Error { .. });
                monitor.on_event(i, &e);
                if is_error {
                    cancel.cancel();
                }
            }
            tick(monitor);
            if let Some(sig) = interrupt.received() {
                failure.get_or_insert(format!(
                    "interrupted by signal {sig} ({})",
                    crate::supervise::signal_name(sig)
                ));
                cancel.cancel();
            }
        }
        while let Ok((i, e)) = incoming.try_recv() {
            monitor.on_event(i, &e);
        }
        let wall_s = started.elapsed().as_secs_f64();
        let mut own: Option<String> = None;
        let mut neighbour: Option<String> = None;
        for (i, (name, h)) in handles.into_iter().enumerate() {
            let last = monitor.stages[i].last_frame.map(|f| monitor.frame_id(f));
            let last = last.map_or("it had not finished any frame".to_owned(), |f| {
                format!("its last finished frame was {f}")
            });
            match h.join() {
                Ok(Ended::Ok) => {}
                Ok(Ended::Failed(m)) => {
                    own.get_or_insert(format!("stage `{name}` (thread) failed; {last}; the other stages were stopped\n  {name} said: {m}"));
                }
                Ok(Ended::Neighbour(m)) => {
                    neighbour
                        .get_or_insert(format!("stage `{name}` (thread) stopped; {last}: {m}"));
                }
                Err(p) => {
                    let what = p
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    own.get_or_insert(format!("stage `{name}` (thread) panicked; {last}: {what}"));
                }
            }
        }
        let interrupted = failure
            .as_ref()
            .filter(|m| m.starts_with("interrupted"))
            .cloned();
        if let Some(m) = interrupted.or(own).or(failure).or(neighbour) {
            return Err(PipelineError::Run(m));
        }
        let mut reports = Vec::new();
        for (name, s) in instances.iter().zip(&monitor.stages) {
            reports.push(s.report.clone().ok_or_else(|| {
                PipelineError::Run(format!("stage {name} ended without its report"))
            })?);
        }
        Ok(RunOutcome {
            reports,
            wall_s,
            started_ns,
        })
    })
}
