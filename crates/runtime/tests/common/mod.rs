//! Shared helpers of the integration tests: spawning `proood-runtime-testpeer` processes,
//! ordering their starts by the `READY` line they print, reading their JSON reports, and
//! watchdogs so a deadlock fails a test instead of hanging it. Every test uses its own run
//! id (test name + process id).

#![allow(dead_code)]

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use proood_runtime::AlignedBuf;
use proood_runtime::message::{FrameMeta, MessageLayout};
use proood_runtime::stage::StageProfile;
use proood_runtime::testkit::{
    FNV_OFFSET, SyntheticSource, VerifyReport, fill_pattern, fnv1a64_update,
};
use proood_runtime::transport::shm::{RunPaths, cleanup_run};

/// The helper binary, built by cargo for this package's integration tests.
pub const PEER: &str = env!("CARGO_BIN_EXE_proood-runtime-testpeer");

/// Longest any process or wait may take before the test calls it a deadlock.
pub const WATCHDOG: Duration = Duration::from_secs(120);

/// A unique run id for a test.
pub fn run_id(test: &str) -> String {
    format!("t{}-{test}", std::process::id())
}

/// A scratch directory for reports, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(test: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("proood-runtime-{}", run_id(test)));
        std::fs::create_dir_all(&dir).expect("create scratch dir");
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The JSON report a peer writes.
#[derive(serde::Deserialize, Debug, Default)]
pub struct Report {
    pub role: String,
    pub profile: Option<StageProfile>,
    pub verify: Option<VerifyReport>,
    pub plan_times_ns: Vec<u64>,
    pub backpressure_handler_calls: u64,
    pub error: Option<String>,
}

/// A running peer process.
pub struct Peer {
    pub name: String,
    pub child: Child,
    lines: Receiver<String>,
    report: PathBuf,
}

impl Peer {
    /// Spawns `role` with `args` plus `--report`.
    pub fn spawn(name: &str, role: &str, args: &[&str], scratch: &Scratch) -> Peer {
        let report = scratch.0.join(format!("{name}.json"));
        let mut child = Command::new(PEER)
            .arg(role)
            .args(args)
            .arg("--report")
            .arg(&report)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {PEER} {role}: {e}"));
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Peer {
            name: name.to_owned(),
            child,
            lines: rx,
            report,
        }
    }

    /// Blocks until the peer prints `word` (watchdog: panics after [`WATCHDOG`]).
    pub fn wait_for(&mut self, word: &str) {
        let deadline = Instant::now() + WATCHDOG;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.trim() == word => return,
                Ok(_) => {}
                Err(_) => panic!(
                    "{} did not print {word} (exited: {:?})",
                    self.name,
                    self.child.try_wait()
                ),
            }
        }
    }

    /// Waits for exit (watchdog) and reads the report.
    pub fn finish(mut self) -> (ExitStatus, Report) {
        let status = wait_child(&mut self.child, &self.name);
        let report = std::fs::read_to_string(&self.report)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or_default();
        (status, report)
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits for a child with the watchdog; kills it and panics on expiry.
pub fn wait_child(child: &mut Child, name: &str) -> ExitStatus {
    let deadline = Instant::now() + WATCHDOG;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{name} still running after {WATCHDOG:?}: deadlock?");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Asserts that a peer exited 0 and returns its report.
pub fn ok(peer: Peer) -> Report {
    let name = peer.name.clone();
    let (status, report) = peer.finish();
    assert!(
        status.success(),
        "{name} failed: {status:?}, error: {:?}",
        report.error
    );
    report
}

/// FNV-1a 64 over the messages a synthetic source sends for `frames` frames of
/// `payload_len` bytes, skipping `failed` frames: built here independently with the message
/// writer and the pattern, to compare with what arrived at the consumer.
pub fn expected_digest(frames: u64, payload_len: u64, failed: &[u64]) -> u64 {
    let layout: MessageLayout = SyntheticSource::layout(payload_len).expect("layout");
    let mut buf = AlignedBuf::zeroed(layout.total_len()).expect("alloc");
    let mut h = FNV_OFFSET;
    for f in (0..frames).filter(|f| !failed.contains(f)) {
        let mut w = layout
            .write(&FrameMeta::frame(0, f), &mut buf[..])
            .expect("write");
        fill_pattern(f, w.tensor_mut(0).expect("payload"));
        h = fnv1a64_update(h, &buf);
    }
    h
}

/// Runs the cleanup of `run` and asserts nothing of it is left in /dev/shm or
/// /tmp/iceoryx2.
pub fn assert_cleaned(run: &str) {
    let report = cleanup_run(run).expect("cleanup_run");
    let paths = RunPaths::new(run).expect("paths");
    assert_eq!(report.alive_nodes, 0, "{report:?}");
    assert!(
        paths.shm_files().is_empty(),
        "left in /dev/shm: {:?}",
        paths.shm_files()
    );
    assert!(
        !paths.root_dir.exists(),
        "left: {}",
        paths.root_dir.display()
    );
    assert!(report.root_removed);
}

/// Files of `dir` (recursively).
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}
