//! Test peer for proood-runtime: one OS process playing one role on shared-memory edges, so
//! the integration tests (via `CARGO_BIN_EXE_proood-runtime-testpeer`) run real separate
//! processes. Throughput is measured by `proood bench transport` (crates/bench), the one
//! benchmark path of the transport.
//!
//! ```text
//! proood-runtime-testpeer produce  --run R --out E --frames N --len BYTES [--depth D] [--record-times] [--fail F,F]
//! proood-runtime-testpeer forward  --run R --in E --out E2 --len BYTES [--depth D]
//! proood-runtime-testpeer consume  --run R --in E [--depth D] [--hold-ms MS] [--record-times]
//!                                  [--stall-after N] [--digest] [--expect-failed F,F]
//! proood-runtime-testpeer idle-subscriber --run R --in E      (connects, then waits forever)
//! proood-runtime-testpeer cleanup --run R                 (removes the run's iceoryx2 resources)
//! common: --timeout-s S (watchdog, default 60)  --check-ms MS (wake interval, default 100)
//!         --report PATH (JSON report)  --grow (PowerOfTwo shared memory instead of a fixed pool)
//! ```
//!
//! Every role prints `READY` once its endpoints exist (the tests order process starts with
//! it) and `CONNECTED` after the handshake where that is a separate step.

use std::collections::HashMap;
use std::io::Write as _;
use std::time::Duration;

use proood_runtime::stage::StageProfile;
use proood_runtime::testkit::{Forward, SyntheticSource, VerifyReport, VerifySink};
use proood_runtime::transport::shm::{RunPaths, ShmPublisher, ShmSubscriber, cleanup_run};
use proood_runtime::{EdgeConfig, Publisher, Subscriber, run_stage};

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
            let key = k
                .strip_prefix("--")
                .ok_or_else(|| format!("expected --option, got {k:?}"))?;
            let flag = matches!(key, "record-times" | "digest" | "grow");
            let value = if flag {
                "1".to_owned()
            } else {
                it.next()
                    .ok_or_else(|| format!("--{key} needs a value"))?
                    .clone()
            };
            map.insert(key.to_owned(), value);
        }
        Ok(Args(map))
    }
    fn str(&self, k: &str) -> Result<&str, String> {
        self.0
            .get(k)
            .map(String::as_str)
            .ok_or_else(|| format!("missing --{k}"))
    }
    fn num(&self, k: &str, default: Option<u64>) -> Result<u64, String> {
        match self.0.get(k) {
            Some(v) => v
                .parse()
                .map_err(|_| format!("--{k}: {v:?} is not a number")),
            None => default.ok_or_else(|| format!("missing --{k}")),
        }
    }
    fn list(&self, k: &str) -> Result<Vec<u64>, String> {
        match self.0.get(k) {
            Some(v) => v
                .split(',')
                .map(|x| x.parse().map_err(|_| format!("--{k}: bad list {v:?}")))
                .collect(),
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
        eprintln!(
            "usage: proood-runtime-testpeer <role> [--option value]... (see the source header)"
        );
        std::process::exit(2);
    };
    let args = match Args::parse(&argv[2..]) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("proood-runtime-testpeer: {e}");
            std::process::exit(2);
        }
    };
    let mut report = Report {
        role: role.clone(),
        ..Report::default()
    };
    let result = match role.as_str() {
        "produce" => produce(&args, &mut report),
        "forward" => forward(&args, &mut report),
        "consume" => consume(&args, &mut report),
        "idle-subscriber" => idle_subscriber(&args),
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
    ShmPublisher::create_with(
        &run,
        args.str("out")?,
        &args.edge_config(max_len)?,
        args.flag("grow"),
    )
    .map_err(|e| e.to_string())
}

fn subscriber(args: &Args) -> Result<ShmSubscriber, String> {
    let run = RunPaths::new(args.str("run")?).map_err(|e| e.to_string())?;
    ShmSubscriber::create(&run, args.str("in")?, &args.edge_config(4096)?)
        .map_err(|e| e.to_string())
}

fn produce(args: &Args, report: &mut Report) -> Result<(), String> {
    let len = args.num("len", None)?;
    let mut source = SyntheticSource::new(args.num("frames", None)?, len);
    source.fail_frames = args.list("fail")?;
    if args.flag("record-times") {
        source.plan_times_ns = Some(Vec::new());
    }
    let max = SyntheticSource::layout(len)
        .map_err(|e| e.to_string())?
        .total_len() as u64;
    let out = publisher(args, max)?;
    ready("READY");
    let calls = std::rc::Rc::new(std::cell::Cell::new(0));
    let counted = CountingPublisher {
        inner: out,
        calls: calls.clone(),
    };
    let result = run_stage(&mut source, None, Some(Box::new(counted)));
    report.plan_times_ns = source.plan_times_ns.take().unwrap_or_default();
    report.backpressure_handler_calls = calls.get();
    report.profile = Some(result.map_err(|e| e.to_string())?);
    Ok(())
}

fn forward(args: &Args, report: &mut Report) -> Result<(), String> {
    let inp = subscriber(args)?;
    // The output edge is sized for the synthetic frames it forwards.
    let max = SyntheticSource::layout(args.num("len", None)?)
        .map_err(|e| e.to_string())?
        .total_len() as u64;
    let out = publisher(args, max)?;
    ready("READY");
    let mut stage = Forward;
    report.profile = Some(
        run_stage(&mut stage, Some(Box::new(inp)), Some(Box::new(out)))
            .map_err(|e| e.to_string())?,
    );
    Ok(())
}

fn consume(args: &Args, report: &mut Report) -> Result<(), String> {
    let inp = subscriber(args)?;
    ready("READY");
    let mut sink = if args.flag("digest") {
        VerifySink::new().with_digest()
    } else {
        VerifySink::new()
    };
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
    fn loan(
        &mut self,
        len: usize,
    ) -> Result<proood_runtime::LoanedMessage, proood_runtime::TransportError> {
        self.inner.loan(len)
    }
    fn send(
        &mut self,
        m: proood_runtime::LoanedMessage,
    ) -> Result<(), proood_runtime::TransportError> {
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

fn cleanup(args: &Args) -> Result<(), String> {
    let report = cleanup_run(args.str("run")?).map_err(|e| e.to_string())?;
    println!(
        "{}",
        serde_json::to_string_pretty(&report).unwrap_or_default()
    );
    Ok(())
}
