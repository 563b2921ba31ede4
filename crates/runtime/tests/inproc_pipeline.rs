//! The same stages as the shared-memory tests (synthetic source -> forward -> verifying
//! sink), as threads of this process over the in-process transport: same frames, same
//! bytes (digest equal to the independently built one, which the shared-memory test also
//! matches), same backpressure bound; plus the stage loop's handling of failed frames and of
//! an upstream that stops without end-of-stream.

mod common;

use std::time::Duration;

use common::expected_digest;
use proood_runtime::stage::{RunError, StageProfile};
use proood_runtime::testkit::{Forward, SyntheticSource, VerifyReport, VerifySink};
use proood_runtime::transport::inproc::{self, InprocPublisher, InprocSubscriber};
use proood_runtime::{EdgeConfig, Publisher, Stage, run_stage};

fn edge(name: &str, depth: usize) -> (InprocPublisher, InprocSubscriber) {
    let mut cfg = EdgeConfig::new(depth, 0);
    cfg.wait.timeout = Some(Duration::from_secs(60)); // watchdog against deadlocks
    inproc::channel(name, &cfg).unwrap()
}

struct Outcome {
    source: StageProfile,
    forward: StageProfile,
    sink: StageProfile,
    verify: VerifyReport,
}

fn three_threads(mut source: SyntheticSource, mut sink: VerifySink, depth: usize) -> Outcome {
    let (a_tx, a_rx) = edge("a", depth);
    let (b_tx, b_rx) = edge("b", depth);
    std::thread::scope(|s| {
        let src = s.spawn(move || run_stage(&mut source, None, Some(Box::new(a_tx))).unwrap());
        let fwd = s.spawn(move || {
            run_stage(&mut Forward, Some(Box::new(a_rx)), Some(Box::new(b_tx))).unwrap()
        });
        let snk = s.spawn(move || {
            let p = run_stage(&mut sink, Some(Box::new(b_rx)), None).unwrap();
            (p, sink.report)
        });
        let source = src.join().unwrap();
        let forward = fwd.join().unwrap();
        let (sink, verify) = snk.join().unwrap();
        Outcome {
            source,
            forward,
            sink,
            verify,
        }
    })
}

#[test]
fn small_frames_arrive_once_in_order_with_the_same_bytes_as_over_shm() {
    let failed = [10, 4321];
    let mut source = SyntheticSource::new(5000, 256);
    source.fail_frames = failed.to_vec();
    let mut sink = VerifySink::new().with_digest();
    sink.expect_failed = failed.to_vec();
    let o = three_threads(source, sink, 4);
    assert_eq!(o.verify.error_count, 0, "{:?}", o.verify.errors);
    assert_eq!((o.verify.frames_ok, o.verify.frames_seen), (4998, 4998));
    assert_eq!(o.verify.digest, Some(expected_digest(5000, 256, &failed)));
    assert_eq!(
        (
            o.source.frames,
            o.source.frames_failed,
            o.source.messages_out
        ),
        (4998, 2, 5001)
    );
    assert_eq!(
        (o.forward.frames, o.forward.frames_failed_upstream),
        (4998, 2)
    );
    assert_eq!(
        (o.sink.messages_in, o.sink.frames_failed_upstream),
        (5001, 2)
    );
    assert_eq!(o.sink.bytes_in, o.source.bytes_out);
}

#[test]
fn large_frames_arrive_intact() {
    let o = three_threads(SyntheticSource::new(200, 8 << 20), VerifySink::new(), 2);
    assert_eq!(o.verify.error_count, 0, "{:?}", o.verify.errors);
    assert_eq!(o.verify.frames_ok, 200);
    assert_eq!(o.forward.frames, 200);
}

#[test]
fn slow_consumer_blocks_the_producer_at_depth() {
    let (frames, depth) = (40usize, 3usize);
    let mut source = SyntheticSource::new(frames as u64, 1000);
    source.plan_times_ns = Some(Vec::new());
    let mut sink = VerifySink::new();
    sink.hold = Duration::from_millis(15);
    sink.record_times = true;
    let (tx, rx) = edge("a", depth);
    let (prod, planned, verify) = std::thread::scope(|s| {
        let src = s.spawn(move || {
            let p = run_stage(&mut source, None, Some(Box::new(tx))).unwrap();
            (p, source.plan_times_ns.take().unwrap())
        });
        let snk = s.spawn(move || {
            run_stage(&mut sink, Some(Box::new(rx)), None).unwrap();
            sink.report
        });
        let (p, t) = src.join().unwrap();
        (p, t, snk.join().unwrap())
    });
    assert_eq!(verify.frames_ok, frames as u64);
    let released = &verify.release_times_ns;
    for k in depth..frames {
        assert!(
            released[k - depth] < planned[k + 1],
            "frame {k}: producer ran ahead"
        );
    }
    let tight = (depth..frames)
        .filter(|&k| planned[k + 1] < released[k - depth + 1])
        .count();
    assert!(tight > frames / 2, "held back by less than depth: {tight}");
    assert!(prod.wait_output_s > 0.25, "{prod:?}");
}

/// A source that stops after `n` frames without sending end-of-stream (its publisher is
/// simply dropped, as when a stage thread dies).
fn send_without_end(n: u64, mut p: InprocPublisher) {
    let mut source = SyntheticSource::new(n, 64);
    for _ in 0..n {
        let Ok(proood_runtime::Plan::Send(plan)) = source.plan(None) else {
            panic!("plan")
        };
        let mut m = p.loan(plan.layout.total_len()).unwrap();
        let mut w = plan.layout.write(&plan.meta, &mut m[..]).unwrap();
        source.write(None, &mut w).unwrap();
        p.send(m).unwrap();
    }
}

#[test]
fn upstream_ending_without_end_of_stream_is_an_error_naming_the_last_frame() {
    let (tx, rx) = edge("a", 2);
    let t = std::thread::spawn(move || send_without_end(3, tx));
    let mut sink = VerifySink::new();
    let err = run_stage(&mut sink, Some(Box::new(rx)), None).unwrap_err();
    t.join().unwrap();
    assert_eq!(sink.report.frames_ok, 3);
    match err {
        RunError::UnexpectedEnd {
            stage,
            edge,
            last_frame,
        } => {
            assert_eq!(
                (stage.as_str(), edge.as_str(), last_frame),
                ("verify-sink", "a", Some((0, 2)))
            );
        }
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn a_stage_with_an_output_must_send_one_message_per_frame() {
    // VerifySink answers Done; with an output edge that is a protocol error.
    let (a_tx, a_rx) = edge("a", 2);
    let (b_tx, _b_rx) = edge("b", 2);
    let t = std::thread::spawn(move || {
        let mut src = SyntheticSource::new(2, 64);
        // The consumer stops after the error, so the source may fail too; ignore it.
        let _ = run_stage(&mut src, None, Some(Box::new(a_tx)));
    });
    let err = run_stage(
        &mut VerifySink::new(),
        Some(Box::new(a_rx)),
        Some(Box::new(b_tx)),
    )
    .unwrap_err();
    assert!(matches!(err, RunError::Protocol { .. }), "{err}");
    t.join().unwrap();
}
