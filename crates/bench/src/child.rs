//! The stage processes of the transport and pass-through benchmarks, one role per process
//! (`proood bench-child <role> --option value ...`), over the runtime's iceoryx2 edges with
//! its ready handshake and credit backpressure, driven by the runtime's own stage loop
//! (`run_stage`), so what is measured is exactly what `proood run` stages use.
//!
//! ```text
//! source  --run R --out E --frames N --bytes B [--depth D]     writes every byte (memset) + a send stamp
//! forward --run R --in E --out E2 --bytes B [--depth D]         copies every byte into its output loan
//! sink    --run R --in E --report FILE [--depth D]              reads every byte, checks it, records times
//! ```
//!
//! Every message is two tensors: `payload` (u8, B bytes, every byte = frame index mod 256)
//! and `stamp` (i64: when the source began writing the frame, ns since the Unix epoch).

use std::collections::HashMap;
use std::time::Duration;

use proood_runtime::message::{
    DType, FrameMeta, MessageLayout, MessageView, MessageWriter, TensorSpec,
};
use proood_runtime::testkit::now_ns;
use proood_runtime::transport::shm::{RunPaths, ShmPublisher, ShmSubscriber};
use proood_runtime::{EdgeConfig, OutputPlan, Plan, Stage, StageError, run_stage};
use serde::{Deserialize, Serialize};

use crate::error::{BenchError, Result, io};

/// Watchdog of every blocking call of a bench child: a stuck peer ends the run with an error.
const WATCHDOG: Duration = Duration::from_secs(120);

/// What the sink writes to its `--report` file.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SinkReport {
    /// Frames received.
    pub frames: u64,
    /// Frames whose bytes were wrong.
    pub bad: u64,
    /// When each frame was fully read (ns since the Unix epoch).
    pub done_ns: Vec<u64>,
    /// The source's stamp of each frame (when it began writing it).
    pub stamp_ns: Vec<u64>,
}

/// The message layout of a `bytes`-byte frame.
pub fn layout(bytes: u64) -> std::result::Result<MessageLayout, StageError> {
    Ok(MessageLayout::new(&[
        TensorSpec::new("payload", DType::U8, &[bytes]),
        TensorSpec::new("stamp", DType::I64, &[1]),
    ])?)
}

/// Runs one role; `args` are the words after `bench-child`.
pub fn child_main(args: &[String]) -> Result<()> {
    let (role, rest) = args
        .split_first()
        .ok_or_else(|| opt("<role>", "missing: source, forward or sink"))?;
    let a = parse(rest)?;
    let run = RunPaths::new(get(&a, "run")?)?;
    let depth: usize = num(&a, "depth", Some(2))? as usize;
    let edge = |max: usize| {
        let mut c = EdgeConfig::new(depth, max);
        c.wait.timeout = Some(WATCHDOG);
        c
    };
    match role.as_str() {
        "source" => {
            let bytes = num(&a, "bytes", None)?;
            let max = layout(bytes).map_err(stage_err)?.total_len();
            let out = ShmPublisher::create(&run, get(&a, "out")?, &edge(max))?;
            ready();
            let mut s = Fill {
                frames: num(&a, "frames", None)?,
                bytes,
                next: 0,
            };
            run_stage(&mut s, None, Some(Box::new(out))).map_err(|e| child("source", e))?;
        }
        "forward" => {
            let bytes = num(&a, "bytes", None)?;
            let inp = ShmSubscriber::create(&run, get(&a, "in")?, &edge(4096))?;
            let max = layout(bytes).map_err(stage_err)?.total_len();
            let out = ShmPublisher::create(&run, get(&a, "out")?, &edge(max))?;
            ready();
            run_stage(&mut CopyForward, Some(Box::new(inp)), Some(Box::new(out)))
                .map_err(|e| child("forward", e))?;
        }
        "sink" => {
            let report = get(&a, "report")?.to_owned();
            let inp = ShmSubscriber::create(&run, get(&a, "in")?, &edge(4096))?;
            ready();
            let mut s = Read {
                report: SinkReport::default(),
            };
            run_stage(&mut s, Some(Box::new(inp)), None).map_err(|e| child("sink", e))?;
            let json = serde_json::to_string(&s.report).map_err(|e| child("sink", e))?;
            std::fs::write(&report, json).map_err(io(&report))?;
        }
        other => {
            return Err(opt(
                "<role>",
                &format!("{other:?} is not source, forward or sink"),
            ));
        }
    }
    Ok(())
}

fn ready() {
    use std::io::Write as _;
    println!("READY");
    let _ = std::io::stdout().flush();
}

fn child(role: &str, e: impl std::fmt::Display) -> BenchError {
    BenchError::Child {
        what: format!("bench-child {role}"),
        detail: e.to_string(),
    }
}

fn stage_err(e: StageError) -> BenchError {
    child("layout", e)
}

fn opt(option: &str, problem: &str) -> BenchError {
    BenchError::Option {
        option: option.to_owned(),
        problem: problem.to_owned(),
    }
}

fn parse(rest: &[String]) -> Result<HashMap<String, String>> {
    let mut map = HashMap::new();
    let mut it = rest.iter();
    while let Some(k) = it.next() {
        let key = k
            .strip_prefix("--")
            .ok_or_else(|| opt(k, "expected --option value"))?;
        let v = it.next().ok_or_else(|| opt(k, "needs a value"))?;
        map.insert(key.to_owned(), v.clone());
    }
    Ok(map)
}

fn get<'a>(a: &'a HashMap<String, String>, k: &str) -> Result<&'a str> {
    a.get(k)
        .map(String::as_str)
        .ok_or_else(|| opt(&format!("--{k}"), "missing"))
}

fn num(a: &HashMap<String, String>, k: &str, default: Option<u64>) -> Result<u64> {
    match a.get(k) {
        Some(v) => v
            .parse()
            .map_err(|_| opt(&format!("--{k}"), &format!("{v:?} is not a whole number"))),
        None => default.ok_or_else(|| opt(&format!("--{k}"), "missing")),
    }
}

/// Source: every payload byte written (memset to the frame index), stamp first.
struct Fill {
    frames: u64,
    bytes: u64,
    next: u64,
}

impl Stage for Fill {
    fn name(&self) -> &str {
        "bench-source"
    }
    fn plan(&mut self, _: Option<&MessageView<'_>>) -> std::result::Result<Plan, StageError> {
        if self.next == self.frames {
            return Ok(Plan::EndOfStream);
        }
        self.next += 1;
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(0, self.next - 1),
            layout: layout(self.bytes)?,
        }))
    }
    fn write(
        &mut self,
        _: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> std::result::Result<(), StageError> {
        let stamp = now_ns();
        out.tensor_as_mut::<i64>(1)?[0] = stamp as i64;
        out.tensor_mut(0)?.fill((self.next - 1) as u8);
        Ok(())
    }
}

/// Forwarder: the input's bytes copied into the output loan (one read + one write of each).
struct CopyForward;

impl Stage for CopyForward {
    fn name(&self) -> &str {
        "bench-forward"
    }
    fn plan(&mut self, input: Option<&MessageView<'_>>) -> std::result::Result<Plan, StageError> {
        let v = input.ok_or_else(|| StageError::Fatal("forward needs an input".into()))?;
        let bytes = v.require("payload")?.numel();
        Ok(Plan::Send(OutputPlan {
            meta: FrameMeta::frame(v.sequence(), v.frame()),
            layout: layout(bytes)?,
        }))
    }
    fn write(
        &mut self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> std::result::Result<(), StageError> {
        let v = input.ok_or_else(|| StageError::Fatal("forward needs an input".into()))?;
        out.tensor_mut(0)?
            .copy_from_slice(v.require("payload")?.bytes());
        out.tensor_mut(1)?
            .copy_from_slice(v.require("stamp")?.bytes());
        Ok(())
    }
}

/// Sink: every byte read (u64 sum) and checked against the frame index.
struct Read {
    report: SinkReport,
}

impl Stage for Read {
    fn name(&self) -> &str {
        "bench-sink"
    }
    fn plan(&mut self, input: Option<&MessageView<'_>>) -> std::result::Result<Plan, StageError> {
        let v = input.ok_or_else(|| StageError::Fatal("sink needs an input".into()))?;
        let bytes = v.require("payload")?.bytes();
        let stamp = v.require_as::<i64>("stamp")?.first().copied().unwrap_or(0) as u64;
        if !bytes_equal(bytes, v.frame() as u8) {
            self.report.bad += 1;
        }
        self.report.frames += 1;
        self.report.done_ns.push(now_ns());
        self.report.stamp_ns.push(stamp);
        Ok(Plan::Done)
    }
    fn write(
        &mut self,
        _: Option<&MessageView<'_>>,
        _: &mut MessageWriter<'_>,
    ) -> std::result::Result<(), StageError> {
        Err(StageError::Fatal("the sink sends nothing".into()))
    }
}

/// Whether every byte equals `b`: a u64-word sum compared with the expected one (reads every
/// byte once, at memory speed), then the tail bytes.
pub fn bytes_equal(bytes: &[u8], b: u8) -> bool {
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    let n = words.len() as u64;
    let sum = words.fold(0u64, |acc, w| {
        acc.wrapping_add(u64::from_le_bytes([
            w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7],
        ]))
    });
    sum == n.wrapping_mul(u64::from(b).wrapping_mul(0x0101_0101_0101_0101))
        && tail.iter().all(|&t| t == b)
}

#[cfg(test)]
mod tests {
    #[test]
    fn bytes_equal_detects_one_wrong_byte() {
        let mut v = vec![7u8; 1003];
        assert!(super::bytes_equal(&v, 7));
        v[500] = 8;
        assert!(!super::bytes_equal(&v, 7));
        v[500] = 7;
        v[1002] = 0;
        assert!(!super::bytes_equal(&v, 7));
    }
}
