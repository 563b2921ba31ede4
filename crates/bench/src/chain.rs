//! A chain of bench stage processes (`source -> forward... -> sink`, see [`crate::child`])
//! started from the `proood` executable, waited for, and its sink's report read back; plus
//! the steady-state rates computed from the sink's per-frame times.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use proood_runtime::testkit::now_ns;
use proood_runtime::transport::shm::cleanup_run;

use crate::child::SinkReport;
use crate::error::{BenchError, Result, io, measurement};

/// What to run.
#[derive(Clone, Debug)]
pub struct ChainSpec {
    /// Processes in the chain, >= 2 (a source, `stages - 2` forwarders, a sink).
    pub stages: usize,
    /// Payload bytes per frame.
    pub bytes: u64,
    /// Frames.
    pub frames: u64,
    /// Depth (credits) of every edge.
    pub depth: usize,
}

/// What one chain run gave.
#[derive(Clone, Debug)]
pub struct ChainRun {
    /// ns since the Unix epoch just before the first process was started.
    pub spawn_ns: u64,
    /// The sink's record.
    pub sink: SinkReport,
    /// Wall time from the first spawn to the last exit, seconds.
    pub wall_s: f64,
}

/// A child killed and reaped when dropped, so no error path leaves a stage process behind.
struct Kid(Child, String);

impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// Runs one chain; `tag` makes the iceoryx2 run id unique.
pub fn run_chain(exe: &Path, work: &Path, spec: &ChainSpec, tag: &str) -> Result<ChainRun> {
    if spec.stages < 2 {
        return Err(BenchError::Option {
            option: "--stages".into(),
            problem: format!("{} < 2 (a source and a sink at least)", spec.stages),
        });
    }
    let run = format!("bench-{}-{tag}", std::process::id());
    let report = work.join(format!("sink-{tag}.json"));
    let common = |v: &mut Vec<String>| {
        v.extend([
            "--run".into(),
            run.clone(),
            "--depth".into(),
            spec.depth.to_string(),
        ])
    };
    let mut roles: Vec<Vec<String>> = Vec::new();
    let mut v = vec![
        "source".into(),
        "--out".into(),
        "e0".into(),
        "--frames".into(),
        spec.frames.to_string(),
        "--bytes".into(),
        spec.bytes.to_string(),
    ];
    common(&mut v);
    roles.push(v);
    for i in 1..spec.stages - 1 {
        let mut v = vec![
            "forward".into(),
            "--in".into(),
            format!("e{}", i - 1),
            "--out".into(),
            format!("e{i}"),
            "--bytes".into(),
            spec.bytes.to_string(),
        ];
        common(&mut v);
        roles.push(v);
    }
    let mut v = vec![
        "sink".into(),
        "--in".into(),
        format!("e{}", spec.stages - 2),
        "--report".into(),
        report.display().to_string(),
    ];
    common(&mut v);
    roles.push(v);

    let t0 = Instant::now();
    let spawn_ns = now_ns();
    let mut kids = Vec::new();
    for r in &roles {
        let child = Command::new(exe)
            .arg("bench-child")
            .args(r)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| BenchError::Child {
                what: format!("{} bench-child {}", exe.display(), r[0]),
                detail: e.to_string(),
            })?;
        kids.push(Kid(child, r[0].clone()));
    }
    let mut failure = None;
    for k in kids.iter_mut() {
        let status = k.0.wait().map_err(|e| BenchError::Child {
            what: format!("bench-child {}", k.1),
            detail: e.to_string(),
        })?;
        if !status.success() && failure.is_none() {
            let mut err = String::new();
            if let Some(mut s) = k.0.stderr.take() {
                use std::io::Read as _;
                let _ = s.read_to_string(&mut err);
            }
            failure = Some(BenchError::Child {
                what: format!("bench-child {}", k.1),
                detail: format!("{status}: {}", err.trim()),
            });
        }
    }
    let wall_s = t0.elapsed().as_secs_f64();
    drop(kids);
    let _ = cleanup_run(&run);
    if let Some(f) = failure {
        return Err(f);
    }
    let text = std::fs::read_to_string(&report).map_err(io(&report))?;
    let sink: SinkReport = serde_json::from_str(&text).map_err(|e| BenchError::Json {
        path: report.clone(),
        field: "(sink report)".into(),
        problem: e.to_string(),
    })?;
    let _ = std::fs::remove_file(&report);
    if sink.frames != spec.frames || sink.bad != 0 {
        return Err(measurement(
            format!("chain of {} stages, {} bytes", spec.stages, spec.bytes),
            format!(
                "sink got {} of {} frames, {} with wrong bytes",
                sink.frames, spec.frames, sink.bad
            ),
        ));
    }
    Ok(ChainRun {
        spawn_ns,
        sink,
        wall_s,
    })
}

impl ChainRun {
    /// Steady-state frames per second at the sink: frames after the first `skip` (which
    /// first touch each shared-memory chunk) over the time between their completions.
    pub fn steady_fps(&self, skip: usize) -> Option<f64> {
        let t = &self.sink.done_ns;
        let first = skip.min(t.len().saturating_sub(2));
        if t.len() < 2 || t[t.len() - 1] <= t[first] {
            return None;
        }
        Some((t.len() - 1 - first) as f64 / ((t[t.len() - 1] - t[first]) as f64 / 1e9))
    }

    /// Seconds from the first spawn to the first frame done at the sink.
    pub fn first_frame_s(&self) -> Option<f64> {
        self.sink
            .done_ns
            .first()
            .map(|&d| d.saturating_sub(self.spawn_ns) as f64 / 1e9)
    }

    /// Per-frame latency (source began writing -> sink finished reading), seconds, frames
    /// after the first `skip`.
    pub fn latencies_s(&self, skip: usize) -> Vec<f64> {
        self.sink
            .done_ns
            .iter()
            .zip(&self.sink.stamp_ns)
            .skip(skip)
            .map(|(d, s)| d.saturating_sub(*s) as f64 / 1e9)
            .collect()
    }
}
