//! Test and measurement peer for proood-runtime: one OS process playing one role on
//! shared-memory edges, so the integration tests (via `CARGO_BIN_EXE_proood-runtime-testpeer`)
//! and the throughput measurement run real separate processes.
//!
//! ```text
//! proood-runtime-testpeer produce  --run R --out E --frames N --len BYTES [--depth D] [--record-times] [--fail F,F]
//! proood-runtime-testpeer forward  --run R --in E --out E2 --len BYTES [--depth D]
//! proood-runtime-testpeer consume  --run R --in E [--depth D] [--hold-ms MS] [--record-times]
//!                                  [--stall-after N] [--digest] [--expect-failed F,F]
//! proood-runtime-testpeer idle-subscriber --run R --in E      (connects, then waits forever)
//! proood-runtime-testpeer bench-produce --run R --out E --frames N --len BYTES
//! proood-runtime-testpeer bench-consume --run R --in E
//! proood-runtime-testpeer bench [--mib 1,16,128] [--total-gib G] [--idle-s S]   (spawns the roles above)
//! proood-runtime-testpeer cleanup --run R                 (removes the run's iceoryx2 resources)
//! common: --timeout-s S (watchdog, default 60)  --check-ms MS (wake interval, default 100)
//!         --report PATH (JSON report)  --grow (PowerOfTwo shared memory instead of a fixed pool)
//! ```
//!
//! Every role prints `READY` once its endpoints exist (the tests order process starts with
//! it) and `CONNECTED` after the handshake where that is a separate step.

use std::collections::HashMap;
use std::io::Write as _;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use proood_runtime::message::{FrameMeta, MessageView, MessageWriter};
use proood_runtime::stage::{OutputPlan, Plan, StageProfile};
use proood_runtime::testkit::{Forward, SyntheticSource, VerifyReport, VerifySink, now_ns};
use proood_runtime::transport::shm::{RunPaths, ShmPublisher, ShmSubscriber, cleanup_run};
use proood_runtime::{EdgeConfig, Publisher, Stage, StageError, Subscriber, run_stage};

/// The JSON report of one role.
#[derive(serde::Serialize, serde::Deserialize, Default, Debug)]
struct Report {
    role: String,
    profile: Option<StageProfile>,
    verify: Option<VerifyReport>,
    plan_times_ns: Vec<u64>,
    backpressure_handler_calls: u64,
    error: Option<String>,
}

struct Args(HashMap<String, String>);

impl Args {
    fn parse(rest: &[String]) -> Result<Args, String> {
        let mut map = HashMap::new();
        let mut it = rest.iter();
        while let Some(k) = it.next() {
            let key = k.strip_prefix("--").ok_or_else(|| format!("expected --option, got {k:?}"))?;
            let flag = matches!(key, "record-times" | "digest" | "grow");
            let value = if flag { "1".to_owned() } else { it.next().ok_or_else(|| format!("--{key} needs a value"))?.clone() };
            map.insert(key.to_owned(), value);
        }
        Ok(Args(map))
    }
    fn str(&self, k: &str) -> Result<&str, String> {
        self.0.get(k).map(String::as_str).ok_or_else(|| format!("missing --{k}"))
    }
    fn num(&self, k: &str, default: Option<u64>) -> Result<u64, String> {
        match self.0.get(k) {
            Some(v) => v.parse().map_err(|_| format!("--{k}: {v:?} is not a number")),
            None => default.ok_or_else(|| format!("missing --{k}")),
        }
    }
    fn list(&self, k: &str) -> Result<Vec<u64>, String> {
        match self.0.get(k) {
            Some(v) => v.split(',').map(|x| x.parse().map_err(|_| format!("--{k}: bad list {v:?}"))).collect(),
            None => Ok(Vec::new()),
        }
    }
    fn flag(&self, k: &str) -> bool {
        self.0.contains_key(k)
    }
    fn edge_config(&self, max_len: u64) -> Result<EdgeConfig, String> {
        let mut c = EdgeConfig::new(self.num("depth", Some(4))? as usize, max_len as usize);
        c.wait.timeout = Some(Duration::from_secs(self.num("timeout-s", Some(60))?));
        c.wait.check_interval = Duration::from_millis(self.num("check-ms", Some(100))?);
        Ok(c)
    }
}

fn main() {
    let argv: Vec<String> = std::env::args().collect();
    let Some(role) = argv.get(1).cloned() else {
        eprintln!("usage: proood-runtime-testpeer <role> [--option value]... (see the source header)");
        std::process::exit(2);
    };
    let args = match Args::parse(&argv[2..]) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("proood-runtime-testpeer: {e}");
            std::process::exit(2);
        }
    };
    let mut report = Report { role: role.clone(), ..Report::default() };
    let result = match role.as_str() {
        "produce" => produce(&args, &mut report),
        "forward" => forward(&args, &mut report),
        "consume" => consume(&args, &mut report),
        "idle-subscriber" => idle_subscriber(&args),
        "bench-produce" => bench_produce(&args, &mut report),
        "bench-consume" => bench_consume(&args, &mut report),
        "bench" => bench(&args),
        "cleanup" => cleanup(&args),
        other => Err(format!("unknown role {other:?}")),
    };
    if let Err(e) = &result {
        eprintln!("proood-runtime-testpeer {role}: {e}");
        report.error = Some(e.clone());
    }
    if let Ok(path) = args.str("report") {
        let json = serde_json::to_string(&report).unwrap_or_default();
        if let Err(e) = std::fs::write(path, json) {
            eprintln!("proood-runtime-testpeer: writing report {path}: {e}");
        }
    }
    std::process::exit(if result.is_ok() { 0 } else { 1 });
}

fn ready(word: &str) {
    println!("{word}");
    let _ = std::io::stdout().flush();
}

fn publisher(args: &Args, max_len: u64) -> Result<ShmPublisher, String> {
    let run = RunPaths::new(args.str("run")?).map_err(|e| e.to_string())?;
    ShmPublisher::create_with(&run, args.str("out")?, &args.edge_config(max_len)?, args.flag("grow"))
        .map_err(|e| e.to_string())
}

fn subscriber(args: &Args) -> Result<ShmSubscriber, String> {
    let run = RunPaths::new(args.str("run")?).map_err(|e| e.to_string())?;
    ShmSubscriber::create(&run, args.str("in")?, &args.edge_config(4096)?).map_err(|e| e.to_string())
}

fn produce(args: &Args, report: &mut Report) -> Result<(), String> {
    let len = args.num("len", None)?;
    let mut source = SyntheticSource::new(args.num("frames", None)?, len);
    source.fail_frames = args.list("fail")?;
    if args.flag("record-times") {
        source.plan_times_ns = Some(Vec::new());
    }
    let max = SyntheticSource::layout(len).map_err(|e| e.to_string())?.total_len() as u64;
    let out = publisher(args, max)?;
    ready("READY");
    let calls = std::rc::Rc::new(std::cell::Cell::new(0));
    let counted = CountingPublisher { inner: out, calls: calls.clone() };
    let result = run_stage(&mut source, None, Some(Box::new(counted)));
    report.plan_times_ns = source.plan_times_ns.take().unwrap_or_default();
    report.backpressure_handler_calls = calls.get();
    report.profile = Some(result.map_err(|e| e.to_string())?);
    Ok(())
}

fn forward(args: &Args, report: &mut Report) -> Result<(), String> {
    let inp = subscriber(args)?;
    // The output edge is sized for the synthetic frames it forwards.
    let max = SyntheticSource::layout(args.num("len", None)?).map_err(|e| e.to_string())?.total_len() as u64;
    let out = publisher(args, max)?;
    ready("READY");
    let mut stage = Forward;
    report.profile = Some(run_stage(&mut stage, Some(Box::new(inp)), Some(Box::new(out))).map_err(|e| e.to_string())?);
    Ok(())
}

fn consume(args: &Args, report: &mut Report) -> Result<(), String> {
    let inp = subscriber(args)?;
    ready("READY");
    let mut sink = if args.flag("digest") { VerifySink::new().with_digest() } else { VerifySink::new() };
    sink.hold = Duration::from_millis(args.num("hold-ms", Some(0))?);
    sink.record_times = args.flag("record-times");
    sink.stall_after = args.0.get("stall-after").and_then(|v| v.parse().ok());
    sink.expect_failed = args.list("expect-failed")?;
    let result = run_stage(&mut sink, Some(Box::new(inp)), None);
    report.verify = Some(sink.report.clone());
    report.profile = Some(result.map_err(|e| e.to_string())?);
    Ok(())
}

fn idle_subscriber(args: &Args) -> Result<(), String> {
    let mut inp = subscriber(args)?;
    ready("READY");
    inp.connect().map_err(|e| e.to_string())?;
    ready("CONNECTED");
    // Waits for a message that never comes, until the watchdog or the parent's kill.
    match inp.recv() {
        Ok(_) => Ok(()),
        Err(e) => Err(e.to_string()),
    }
}

/// Counts iceoryx2 backpressure-handler calls of the wrapped publisher after the run.
struct CountingPublisher {
    inner: ShmPublisher,
    calls: std::rc::Rc<std::cell::Cell<u64>>,
}

impl Publisher for CountingPublisher {
    fn edge(&self) -> &str {
        self.inner.edge()
    }
    fn connect(&mut self) -> Result<(), proood_runtime::TransportError> {
        self.inner.connect()
    }
    fn loan(&mut self, len: usize) -> Result<proood_runtime::LoanedMessage, proood_runtime::TransportError> {
        self.inner.loan(len)
    }
    fn send(&mut self, m: proood_runtime::LoanedMessage) -> Result<(), proood_runtime::TransportError> {
        self.inner.send(m)
    }
    fn in_flight(&self) -> usize {
        self.inner.in_flight()
    }
    fn finish(&mut self) -> Result<(), proood_runtime::TransportError> {
        let r = self.inner.finish();
        self.calls.set(self.inner.backpressure_handler_calls());
        r
    }
}

// ---- throughput measurement ----

/// Writes every payload byte of every frame (memset to the frame's byte value).
struct FillSource {
    frames: u64,
    len: u64,
    next: u64,
}

impl Stage for FillSource {
    fn name(&self) -> &str {
        "bench-fill"
    }
    fn plan(&mut self, _input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        if self.next == self.frames {
            return Ok(Plan::EndOfStream);
        }
        self.next += 1;
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(0, self.next - 1),
            layout: SyntheticSource::layout(self.len)?,
        }))
    }
    fn write(&mut self, _input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        out.tensor_mut(0)?.fill((self.next - 1) as u8);
        Ok(())
    }
}

/// Reads every payload byte (sums u64 words) and checks the sum; records when each frame
/// was done.
struct ReadSink {
    done_ns: Vec<u64>,
    bad: u64,
}

impl Stage for ReadSink {
    fn name(&self) -> &str {
        "bench-read"
    }
    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let v = input.ok_or_else(|| StageError::Fatal("no input".into()))?;
        let t = v.require("payload")?;
        let bytes = t.bytes();
        let sum = bytes
            .chunks_exact(8)
            .fold(0u64, |acc, w| acc.wrapping_add(u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]])));
        let b = v.frame() as u8 as u64;
        let expected = ((bytes.len() / 8) as u64).wrapping_mul(b * 0x0101_0101_0101_0101);
        if sum != expected {
            self.bad += 1;
        }
        self.done_ns.push(now_ns());
        Ok(Plan::Done)
    }
    fn write(&mut self, _: Option<&MessageView<'_>>, _: &mut MessageWriter<'_>) -> Result<(), StageError> {
        Err(StageError::Fatal("sink".into()))
    }
}

fn bench_produce(args: &Args, report: &mut Report) -> Result<(), String> {
    let len = args.num("len", None)?;
    let max = SyntheticSource::layout(len).map_err(|e| e.to_string())?.total_len() as u64;
    let out = publisher(args, max)?;
    ready("READY");
    let mut source = FillSource { frames: args.num("frames", None)?, len, next: 0 };
    report.profile = Some(run_stage(&mut source, None, Some(Box::new(out))).map_err(|e| e.to_string())?);
    Ok(())
}

fn bench_consume(args: &Args, report: &mut Report) -> Result<(), String> {
    let inp = subscriber(args)?;
    ready("READY");
    let mut sink = ReadSink { done_ns: Vec::new(), bad: 0 };
    let result = run_stage(&mut sink, Some(Box::new(inp)), None);
    report.plan_times_ns = sink.done_ns;
    report.verify = Some(VerifyReport { error_count: sink.bad, ..VerifyReport::default() });
    report.profile = Some(result.map_err(|e| e.to_string())?);
    Ok(())
}

/// A child process that is killed (and reaped) when dropped, so no error path of the bench
/// leaves peers behind.
struct Kid(Child);

impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

fn spawn(role: &str, extra: &[String]) -> Result<Kid, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    Command::new(exe)
        .arg(role)
        .args(extra)
        .stdout(Stdio::piped())
        .spawn()
        .map(Kid)
        .map_err(|e| format!("spawning {role}: {e}"))
}

/// Reads the child's stdout byte by byte (no read-ahead that could swallow a later line)
/// until a line equal to `word`.
fn wait_line(child: &mut Kid, word: &str) -> Result<(), String> {
    use std::io::Read;
    let out = child.0.stdout.as_mut().ok_or("no stdout")?;
    let mut line = Vec::new();
    let mut byte = [0u8; 1];
    loop {
        if out.read(&mut byte).map_err(|e| e.to_string())? == 0 {
            return Err(format!("child ended before printing {word}"));
        }
        if byte[0] == b'\n' {
            if line == word.as_bytes() {
                return Ok(());
            }
            line.clear();
        } else {
            line.push(byte[0]);
        }
    }
}

fn read_report(path: &std::path::Path) -> Result<Report, String> {
    let s = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&s).map_err(|e| e.to_string())
}

/// CPU seconds (user + system) a process used so far, from `/proc/<pid>/stat`.
fn cpu_seconds(pid: u32) -> Result<f64, String> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).map_err(|e| e.to_string())?;
    let after = s.rsplit_once(')').map(|(_, a)| a).ok_or("bad stat")?;
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields after "(comm)": state is index 0, utime index 11, stime index 12.
    let ticks: f64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    let hz = Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse::<f64>().ok())
        .unwrap_or(100.0);
    Ok(ticks / hz)
}

fn bench(args: &Args) -> Result<(), String> {
    let sizes = match args.0.get("mib") {
        Some(_) => args.list("mib")?,
        None => vec![1, 16, 128],
    };
    let total_gib = args.num("total-gib", Some(4))?;
    let dir = std::env::temp_dir().join(format!("proood-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    println!("| message | frames | depth | 2-process shm GB/s (write+read every byte) | memcpy GB/s | 1-process write+read GB/s | iceoryx2 handler calls |");
    println!("|---|---|---|---|---|---|---|");
    for mib in sizes {
        let len = mib << 20;
        let frames = ((total_gib << 30) / len).clamp(8, 4000);
        let run = format!("bench-{}-{mib}", std::process::id());
        let depth = args.num("depth", Some(2))?.to_string();
        let (prep, crep) = (dir.join(format!("p{mib}.json")), dir.join(format!("c{mib}.json")));
        let common = |role_args: &[&str], report: &std::path::Path| -> Vec<String> {
            let mut v: Vec<String> = role_args.iter().map(|s| s.to_string()).collect();
            v.extend(["--run".into(), run.clone(), "--depth".into(), depth.clone()]);
            v.extend(["--report".into(), report.display().to_string()]);
            if args.flag("grow") {
                v.push("--grow".into());
            }
            v
        };
        let mut c = spawn("bench-consume", &common(&["--in", "bench"], &crep))?;
        wait_line(&mut c, "READY")?;
        let mut p = spawn(
            "bench-produce",
            &common(&["--out", "bench", "--frames", &frames.to_string(), "--len", &len.to_string()], &prep),
        )?;
        let ps = p.0.wait().map_err(|e| e.to_string())?;
        let cs = c.0.wait().map_err(|e| e.to_string())?;
        let _ = cleanup_run(&run);
        let (pr, cr) = (read_report(&prep)?, read_report(&crep)?);
        if !ps.success() || !cs.success() {
            return Err(format!("bench {mib} MiB failed: producer {:?}, consumer {:?}", pr.error, cr.error));
        }
        if cr.verify.as_ref().map(|v| v.error_count).unwrap_or(1) != 0 {
            return Err(format!("bench {mib} MiB: consumer read wrong bytes"));
        }
        // Steady state: skip the frames that first touch each shared-memory chunk (page
        // faults), then from one frame done to the last one done at the consumer.
        let t = &cr.plan_times_ns;
        if t.len() < 4 {
            return Err(format!("bench {mib} MiB: only {} frames timed", t.len()));
        }
        let first = (args.num("depth", Some(2))? as usize + 1).min(t.len() - 2);
        let span = (t[t.len() - 1] - t[first]) as f64 / 1e9;
        let shm_gbs = (t.len() - 1 - first) as f64 * len as f64 / span / 1e9;

        // Baselines in this process, same bytes.
        let mut src = vec![0u8; len as usize];
        let mut dst = vec![0u8; len as usize];
        src.fill(1);
        dst.copy_from_slice(&src);
        let reps = frames.min(64);
        let t0 = Instant::now();
        for i in 0..reps {
            src[0] = i as u8;
            dst.copy_from_slice(&src);
        }
        std::hint::black_box(&dst);
        let memcpy = reps as f64 * len as f64 / t0.elapsed().as_secs_f64() / 1e9;
        let t0 = Instant::now();
        let mut acc = 0u64;
        for i in 0..reps {
            dst.fill(i as u8);
            acc = dst.chunks_exact(8).fold(acc, |a, w| {
                a.wrapping_add(u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]))
            });
        }
        std::hint::black_box(acc);
        let one_proc = reps as f64 * len as f64 / t0.elapsed().as_secs_f64() / 1e9;
        println!(
            "| {mib} MiB | {frames} | {depth} | {shm_gbs:.1} | {memcpy:.1} | {one_proc:.1} | {} |",
            pr.backpressure_handler_calls
        );
    }

    // Idle CPU: a connected subscriber waiting for data that never comes.
    let run = format!("bench-idle-{}", std::process::id());
    let base = ["--run".to_string(), run.clone(), "--timeout-s".into(), "600".into()];
    let mut s = spawn("idle-subscriber", &[&["--in".to_string(), "idle".into()], &base[..]].concat())?;
    wait_line(&mut s, "READY")?;
    let runp = RunPaths::new(&run).map_err(|e| e.to_string())?;
    let mut cfg = EdgeConfig::new(2, 4096);
    cfg.wait.timeout = Some(Duration::from_secs(600));
    let mut p = ShmPublisher::create(&runp, "idle", &cfg).map_err(|e| e.to_string())?;
    p.connect().map_err(|e| e.to_string())?;
    wait_line(&mut s, "CONNECTED")?;
    let secs = args.num("idle-s", Some(5))? as f64;
    let c0 = cpu_seconds(s.0.id())?;
    std::thread::sleep(Duration::from_secs_f64(secs));
    let c1 = cpu_seconds(s.0.id())?;
    println!(
        "\nidle subscriber (blocked in recv, check interval 100 ms): {:.3} CPU-s over {secs} s = {:.2} % of one core",
        c1 - c0,
        (c1 - c0) / secs * 100.0
    );
    drop(s);
    drop(p);
    let _ = cleanup_run(&run);

    // Blocked producer: the consumer stalls on its first frame, the producer fills the
    // queue and waits for credits.
    let run = format!("bench-blocked-{}", std::process::id());
    let base = ["--run".to_string(), run.clone(), "--timeout-s".into(), "600".into(), "--depth".into(), "2".into()];
    let mut c = spawn("consume", &[&["--in".to_string(), "e".into(), "--stall-after".into(), "0".into()], &base[..]].concat())?;
    wait_line(&mut c, "READY")?;
    let p = spawn(
        "produce",
        &[&["--out".to_string(), "e".into(), "--frames".into(), "1000000".into(), "--len".into(), "1000".into()], &base[..]].concat(),
    )?;
    wait_line(&mut c, "STALLED")?;
    std::thread::sleep(Duration::from_millis(300));
    let c0 = cpu_seconds(p.0.id())?;
    std::thread::sleep(Duration::from_secs_f64(secs));
    let c1 = cpu_seconds(p.0.id())?;
    println!(
        "producer blocked by backpressure (in loan, check interval 100 ms): {:.3} CPU-s over {secs} s = {:.2} % of one core",
        c1 - c0,
        (c1 - c0) / secs * 100.0
    );
    drop((c, p));
    let _ = cleanup_run(&run);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn cleanup(args: &Args) -> Result<(), String> {
    let report = cleanup_run(args.str("run")?).map_err(|e| e.to_string())?;
    println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    Ok(())
}
