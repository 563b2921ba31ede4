//! The stages called in line, one frame at a time, in one thread (`transport =
//! "sequential"`, what `proood infer` runs): the same stage values, the same stage loop (one
//! [`StageRunner`] per stage) and the same message bytes as the process and thread runs, over
//! in-process edges that never hold more than one message. So `proood infer` equals
//! `proood run` byte for byte by construction, at the same libtorch thread count.
//!
//! Each frame goes from decode to metrics before the next one is decoded (decode's own pool
//! still prefetches PNGs ahead). A stage that fails stops the run at once, naming it.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

use proood_config::{ResolvedPipeline, StageName};
use proood_runtime::stage::{Flow, StageRunner};
use proood_runtime::transport::inproc::{self, InprocPublisher, InprocSubscriber};
use proood_runtime::{Publisher, Stage, Subscriber};

use crate::child::{describe, edge_config, frame_policy};
use crate::error::PipelineError;
use crate::inproc::Factory;
use crate::monitor::Monitor;
use crate::observe::{Event, Observed, StageReport, now_ns, peak_rss_bytes, set_run_started};
use crate::signals::Interrupt;
use crate::supervise::RunOutcome;

/// One stage with its runner and edges.
struct InLine<'s> {
    name: StageName,
    stage: Observed<'s>,
    runner: Option<StageRunner>,
    input: Option<InprocSubscriber>,
    output: Option<InprocPublisher>,
    ended: bool,
}

/// Runs every stage of `cfg` in line (see the module docs).
pub fn run_in_line(
    cfg: &ResolvedPipeline,
    factory: &Factory<'_>,
    monitor: &mut Monitor,
    interrupt: &Interrupt,
    tick: &mut dyn FnMut(&Monitor),
) -> Result<RunOutcome, PipelineError> {
    let pid = std::process::id();
    let events: Rc<RefCell<Vec<(usize, Event)>>> = Rc::new(RefCell::new(Vec::new()));
    let mut publishers: Vec<Option<InprocPublisher>> =
        (0..StageName::ALL.len()).map(|_| None).collect();
    let mut subscribers: Vec<Option<InprocSubscriber>> =
        (0..StageName::ALL.len()).map(|_| None).collect();
    for e in &cfg.edges {
        let (p, s) = inproc::channel(&e.name, &edge_config(cfg, e))
            .map_err(|e| PipelineError::Run(e.to_string()))?;
        publishers[e.from.index()] = Some(p);
        subscribers[e.to.index()] = Some(s);
    }
    let policy = frame_policy(cfg);
    let mut line = Vec::new();
    for (i, name) in StageName::ALL.into_iter().enumerate() {
        let stage: Box<dyn Stage> = factory(name)
            .map_err(|m| PipelineError::Run(format!("stage `{name}` could not be set up: {m}")))?;
        let sink = Rc::clone(&events);
        let observed = Observed::new(
            name,
            stage,
            Box::new(move |e| sink.borrow_mut().push((i, e))),
        );
        monitor.on_event(i, &Event::Ready { pid });
        line.push(InLine {
            name,
            stage: observed,
            runner: Some(StageRunner::new(name.as_str(), &policy)),
            input: subscribers[i].take(),
            output: publishers[i].take(),
            ended: false,
        });
    }
    let started_ns = now_ns();
    set_run_started(started_ns);
    let started = Instant::now();
    monitor.started = Some(started);
    let fail = |monitor: &Monitor, name: StageName, m: String| {
        let last = monitor.stages[name.index()]
            .last_frame
            .map(|f| monitor.frame_id(f));
        let last = last.map_or("it had not finished any frame".to_owned(), |f| {
            format!("its last finished frame was {f}")
        });
        PipelineError::Run(format!(
            "stage `{name}` failed; {last}; the other stages were stopped\n  {name} said: {m}"
        ))
    };
    for l in &mut line {
        let runner = l
            .runner
            .as_mut()
            .ok_or_else(|| PipelineError::Run("internal: no runner".into()))?;
        runner
            .connect(
                l.input.as_mut().map(|s| s as &mut dyn Subscriber),
                l.output.as_mut().map(|p| p as &mut dyn Publisher),
            )
            .map_err(|e| PipelineError::Run(describe(cfg, &e)))?;
    }
    while !line.iter().all(|l| l.ended) {
        if let Some(sig) = interrupt.received() {
            return Err(PipelineError::Run(format!(
                "interrupted by signal {sig} ({})",
                crate::supervise::signal_name(sig)
            )));
        }
        // One message through every stage: each stage but the sink sends exactly one message
        // (a frame, a failed frame or the end of the stream) for each one it takes.
        for l in &mut line {
            if l.ended {
                continue;
            }
            let runner = l
                .runner
                .as_mut()
                .ok_or_else(|| PipelineError::Run("internal: no runner".into()))?;
            let received = match l.input.as_mut() {
                Some(inp) => Some(
                    runner
                        .receive(inp)
                        .map_err(|e| fail(monitor, l.name, describe(cfg, &e)))?,
                ),
                None => None,
            };
            let flow = runner.step(
                &mut l.stage,
                received,
                l.output.as_mut().map(|p| p as &mut dyn Publisher),
            );
            for (i, e) in events.borrow_mut().drain(..) {
                monitor.on_event(i, &e);
            }
            if flow.map_err(|e| fail(monitor, l.name, describe(cfg, &e)))? == Flow::Ended {
                l.ended = true;
            }
        }
        tick(monitor);
    }
    let wall_s = started.elapsed().as_secs_f64();
    let mut reports = Vec::new();
    for l in &mut line {
        let mut runner = l
            .runner
            .take()
            .ok_or_else(|| PipelineError::Run("internal: no runner".into()))?;
        if let Some(out) = l.output.as_mut() {
            runner
                .finish_output(out)
                .map_err(|e| PipelineError::Run(describe(cfg, &e)))?;
        }
        let report = StageReport {
            stage: l.name,
            replica: 0,
            pid,
            peak_rss_bytes: peak_rss_bytes(),
            profile: runner.into_profile(),
        };
        monitor.on_event(
            l.name.index(),
            &Event::Done {
                report: report.clone(),
            },
        );
        reports.push(report);
    }
    tick(monitor);
    Ok(RunOutcome {
        reports,
        wall_s,
        started_ns,
    })
}
