//! Running the stages as OS processes (`transport = "shm"`) and supervising them.
//!
//! 1. Spawn `proood stage <name> --replica K` for each stage replica, each in its own process group (a Ctrl-C
//!    at the terminal reaches only the orchestrator, which then stops the stages in order)
//!    and with a parent-death signal (SIGKILL), so no stage outlives a killed orchestrator.
//! 2. Wait until every stage is ready (model loaded, edges created), then send the start
//!    signal to all at once.
//! 3. Follow the events on the stages' stdout, and poll every stage for its exit every
//!    50 ms. When a stage exits with an error or is killed, wait a moment for its neighbours
//!    to notice, stop every remaining stage (SIGTERM, then SIGKILL after 3 s), and name the
//!    stage that caused it (killed by a signal > failed itself > failed because of a
//!    neighbour), with its exit status or signal, its last finished frame and its last
//!    messages.
//! 4. Always: reap every child and remove the run's iceoryx2 resources (`cleanup_run`).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender, unbounded};
use proood_runtime::transport::shm::{RunPaths, cleanup_run};

use crate::child::{EXIT_NEIGHBOUR_FAILED, EXIT_NO_START, EXIT_STAGE_FAILED};
use crate::error::PipelineError;
use crate::monitor::Monitor;
use crate::observe::{Event, StageReport, now_ns};
use crate::signals::Interrupt;
use proood_config::{ResolvedPipeline, StageInstance};

/// Lines of a stage's stderr kept for error messages.
const TAIL_LINES: usize = 12;
/// How often exits are polled.
const POLL: Duration = Duration::from_millis(50);
/// After the first failure: how long the neighbours get to report theirs.
const SETTLE: Duration = Duration::from_millis(400);
/// How long a stage gets to exit after SIGTERM.
const TERM_GRACE: Duration = Duration::from_secs(3);
/// How long the reports of stages that exited successfully may take to arrive through their
/// stdout readers.
const REPORT_GRACE: Duration = Duration::from_secs(10);

/// What a finished run gives back.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Every stage's report, in stream order.
    pub reports: Vec<StageReport>,
    /// From the start signal to the last stage's exit, seconds.
    pub wall_s: f64,
    /// When streaming started, ns since the epoch.
    pub started_ns: u64,
}

enum Msg {
    Event(usize, Event),
    Closed,
}

struct Proc {
    name: StageInstance,
    child: Child,
    stdin: Option<ChildStdin>,
    tail: Arc<Mutex<VecDeque<String>>>,
    status: Option<ExitStatus>,
    exited_at: Option<Instant>,
    stopped_by_us: bool,
}

impl Proc {
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none()
            && let Ok(Some(s)) = self.child.try_wait()
        {
            self.status = Some(s);
            self.exited_at = Some(Instant::now());
        }
        self.status
    }

    fn signal(&self, sig: i32) {
        if self.status.is_none() {
            // SAFETY: plain kill(2) of our own child's pid.
            unsafe {
                libc::kill(self.child.id() as i32, sig);
            }
        }
    }

    fn tail(&self) -> Vec<String> {
        self.tail
            .lock()
            .map(|t| t.iter().cloned().collect())
            .unwrap_or_default()
    }
}

/// The name of a signal number.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGILL => "SIGILL",
        libc::SIGHUP => "SIGHUP",
        libc::SIGPIPE => "SIGPIPE",
        _ => "signal",
    }
}

/// "exited with status 2" / "was killed by signal 9 (SIGKILL)".
pub fn describe_status(s: &ExitStatus) -> String {
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(sig)) => format!("was killed by signal {sig} ({})", signal_name(sig)),
        _ => "ended".to_owned(),
    }
}

fn spawn(
    cfg_file: &Path,
    exe: &Path,
    run_id: &str,
    name: StageInstance,
    tx: &Sender<Msg>,
    index: usize,
) -> Result<Proc, PipelineError> {
    let mut cmd = Command::new(exe);
    cmd.arg("stage")
        .arg(name.name.as_str())
        .arg("--replica")
        .arg(name.replica.to_string())
        .arg("--run-id")
        .arg(run_id)
        .arg("--config")
        .arg(cfg_file)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(|e| {
        PipelineError::Run(format!(
            "could not start stage {name} ({}): {e}",
            exe.display()
        ))
    })?;
    let tail = Arc::new(Mutex::new(VecDeque::new()));
    if let Some(out) = child.stdout.take() {
        let tx = tx.clone();
        let tail = Arc::clone(&tail);
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                match Event::from_line(&line) {
                    Some(e) => {
                        let _ = tx.send(Msg::Event(index, e));
                    }
                    None => push_tail(&tail, line),
                }
            }
            let _ = tx.send(Msg::Closed);
        });
    }
    if let Some(err) = child.stderr.take() {
        let tail = Arc::clone(&tail);
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                push_tail(&tail, line);
            }
        });
    }
    let stdin = child.stdin.take();
    Ok(Proc {
        name,
        child,
        stdin,
        tail,
        status: None,
        exited_at: None,
        stopped_by_us: false,
    })
}

fn push_tail(tail: &Mutex<VecDeque<String>>, line: String) {
    if let Ok(mut t) = tail.lock() {
        if t.len() == TAIL_LINES {
            t.pop_front();
        }
        t.push_back(line);
    }
}

/// Runs every stage of `cfg` as a process of `exe` and supervises them (see the module
/// docs). `config_file` is the saved `cfg`; `tick` is called after events and every poll.
pub fn run_processes(
    cfg: &ResolvedPipeline,
    config_file: &Path,
    exe: &Path,
    run_id: &str,
    monitor: &mut Monitor,
    interrupt: &Interrupt,
    tick: &mut dyn FnMut(&Monitor),
) -> Result<RunOutcome, PipelineError> {
    let (tx, rx) = unbounded();
    let mut procs = Vec::new();
    let mut result = Ok(());
    for (i, name) in cfg.instances().into_iter().enumerate() {
        match spawn(config_file, exe, run_id, name, &tx, i) {
            Ok(p) => procs.push(p),
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    drop(tx);
    let outcome =
        result.and_then(|()| supervise(cfg, &mut procs, &rx, run_id, monitor, interrupt, tick));
    // Whatever happened: no stage may outlive the run.
    stop_all(&mut procs, &rx, monitor);
    let cleaned = cleanup(run_id);
    match (outcome, cleaned) {
        (Ok(o), Ok(())) => Ok(o),
        (Ok(_), Err(e)) => Err(e),
        (Err(e), _) => Err(e),
    }
}

fn drain(rx: &Receiver<Msg>, monitor: &mut Monitor, wait: Duration) {
    let mut first = true;
    loop {
        let msg = if first {
            rx.recv_timeout(wait).ok()
        } else {
            rx.try_recv().ok()
        };
        first = false;
        match msg {
            Some(Msg::Event(i, e)) => monitor.on_event(i, &e),
            Some(Msg::Closed) => {}
            None => return,
        }
    }
}

fn supervise(
    cfg: &ResolvedPipeline,
    procs: &mut [Proc],
    rx: &Receiver<Msg>,
    run_id: &str,
    monitor: &mut Monitor,
    interrupt: &Interrupt,
    tick: &mut dyn FnMut(&Monitor),
) -> Result<RunOutcome, PipelineError> {
    // Set-up: every stage loads its part of the model and creates its edges.
    let ready_by = Instant::now() + Duration::from_secs(cfg.watchdog_s);
    while !monitor.stages.iter().all(|s| s.ready) {
        drain(rx, monitor, POLL);
        check(procs, monitor, interrupt, rx)?;
        if Instant::now() > ready_by {
            let waiting: Vec<String> = procs
                .iter()
                .zip(&monitor.stages)
                .filter(|(_, s)| !s.ready)
                .map(|(p, _)| p.name.to_string())
                .collect();
            return Err(PipelineError::Run(format!(
                "stage(s) {} did not get ready within run.watchdog_s = {} s",
                waiting.join(", "),
                cfg.watchdog_s
            )));
        }
    }
    write_run_record(cfg, run_id, procs);
    let started_ns = now_ns();
    let started = Instant::now();
    monitor.started = Some(started);
    for p in procs.iter_mut() {
        if let Some(stdin) = p.stdin.as_mut() {
            let _ = writeln!(stdin, "go {started_ns}");
            let _ = stdin.flush();
        }
    }
    loop {
        drain(rx, monitor, POLL);
        tick(monitor);
        check(procs, monitor, interrupt, rx)?;
        if procs.iter().all(|p| p.status.is_some_and(|s| s.success())) {
            break;
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    // A stage's last lines (its report) can still be in its stdout pipe, not yet forwarded by
    // the reader thread, when the process has already exited (seen on a loaded machine): wait
    // for them a moment before calling a report missing.
    let reports_by = Instant::now() + REPORT_GRACE;
    loop {
        drain(rx, monitor, POLL);
        if monitor.stages.iter().all(|s| s.report.is_some()) || Instant::now() > reports_by {
            break;
        }
    }
    let mut reports = Vec::new();
    for (p, s) in procs.iter().zip(&monitor.stages) {
        match &s.report {
            Some(r) => reports.push(r.clone()),
            None => {
                return Err(PipelineError::Run(format!(
                    "stage {} exited without its report",
                    p.name
                )));
            }
        }
    }
    Ok(RunOutcome {
        reports,
        wall_s,
        started_ns,
    })
}

/// Polls every stage; on the first failure (or an interrupt) stops the run with the error.
fn check(
    procs: &mut [Proc],
    monitor: &mut Monitor,
    interrupt: &Interrupt,
    rx: &Receiver<Msg>,
) -> Result<(), PipelineError> {
    if let Some(sig) = interrupt.received() {
        return Err(PipelineError::Run(format!(
            "interrupted by signal {sig} ({}); the stages were stopped, the frames in flight abandoned (none of their files is left half-written) and the run's shared memory removed",
            signal_name(sig)
        )));
    }
    let failed = procs
        .iter_mut()
        .any(|p| p.poll().is_some_and(|s| !s.success()));
    if !failed {
        return Ok(());
    }
    // Give the neighbours a moment to notice and report, then find the cause.
    let settle = Instant::now() + SETTLE;
    while Instant::now() < settle {
        drain(rx, monitor, POLL);
        for p in procs.iter_mut() {
            p.poll();
        }
    }
    Err(PipelineError::Run(blame(procs, monitor)))
}

/// The message naming the stage that caused a failure.
fn blame(procs: &[Proc], monitor: &Monitor) -> String {
    let rank = |s: &ExitStatus| match (s.code(), s.signal()) {
        (None, Some(_)) => 0,
        (Some(EXIT_STAGE_FAILED), _) => 1,
        (Some(EXIT_NEIGHBOUR_FAILED), _) | (Some(EXIT_NO_START), _) => 3,
        _ => 2,
    };
    let culprit = procs
        .iter()
        .zip(&monitor.stages)
        .filter_map(|(p, state)| {
            p.status
                .filter(|s| !s.success() && !p.stopped_by_us)
                .map(|s| (p, state, s))
        })
        .min_by_key(|(p, _, s)| (rank(s), p.exited_at));
    let Some((p, state, status)) = culprit else {
        return "a stage failed".to_owned();
    };
    let last = match state.last_frame {
        Some(f) => format!("its last finished frame was {}", monitor.frame_id(f)),
        None => "it had not finished any frame".to_owned(),
    };
    let mut msg = format!(
        "stage `{}` (pid {}) {}; {last}; the other stages were stopped and the run's shared memory removed",
        p.name,
        p.child.id(),
        describe_status(&status)
    );
    if let Some(e) = &state.error {
        msg.push_str(&format!("\n  {} said: {e}", p.name));
    } else {
        let tail = p.tail();
        if !tail.is_empty() {
            msg.push_str(&format!(
                "\n  last output of {}:\n    {}",
                p.name,
                tail.join("\n    ")
            ));
        }
    }
    msg
}

/// Stops every stage still running (SIGTERM, then SIGKILL) and reaps all.
fn stop_all(procs: &mut [Proc], rx: &Receiver<Msg>, monitor: &mut Monitor) {
    for p in procs.iter_mut() {
        p.stdin = None;
        if p.poll().is_none() {
            p.stopped_by_us = true;
            p.signal(libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + TERM_GRACE;
    while procs.iter_mut().any(|p| p.poll().is_none()) && Instant::now() < deadline {
        drain(rx, monitor, POLL);
    }
    for p in procs.iter_mut() {
        if p.poll().is_none() {
            p.signal(libc::SIGKILL);
            if let Ok(s) = p.child.wait() {
                p.status = Some(s);
            }
        }
    }
    drain(rx, monitor, Duration::ZERO);
}

/// Removes the run's iceoryx2 resources and checks that nothing is left in /dev/shm.
pub fn cleanup(run_id: &str) -> Result<(), PipelineError> {
    let report = cleanup_run(run_id)
        .map_err(|e| PipelineError::Run(format!("removing the run's shared memory: {e}")))?;
    let left = RunPaths::new(run_id)
        .map(|p| p.shm_files())
        .unwrap_or_default();
    if !left.is_empty() || report.alive_nodes > 0 {
        return Err(PipelineError::Run(format!(
            "the run's shared memory could not be removed completely ({} live node(s), left: {:?}); remove them by hand",
            report.alive_nodes, left
        )));
    }
    Ok(())
}

/// `run_dir/.proood/run.json`: run id and process ids, for operators and fault tests.
fn write_run_record(cfg: &ResolvedPipeline, run_id: &str, procs: &[Proc]) {
    let stages: serde_json::Map<String, serde_json::Value> = procs
        .iter()
        .map(|p| (p.name.to_string(), serde_json::json!(p.child.id())))
        .collect();
    let record = serde_json::json!({ "run_id": run_id, "orchestrator_pid": std::process::id(), "stages": stages });
    let _ = proood_formats::atomic::write_bytes(
        &cfg.control_dir().join("run.json"),
        record.to_string().as_bytes(),
    );
}
