//! Dead peers over shared memory: `kill -9` of the consumer makes the producer's next
//! blocking loan fail with `PeerDied` (not hang, not time out); `kill -9` of the producer
//! makes the consumer's recv fail the same way after the buffered frames; killing both and
//! running `cleanup_run` from a third process leaves nothing of the run in `/dev/shm` or
//! `/tmp/iceoryx2`.

mod common;

use std::time::{Duration, Instant};

use common::*;
use proood_runtime::message::FrameMeta;
use proood_runtime::testkit::{SyntheticSource, check_pattern, fill_pattern};
use proood_runtime::transport::shm::{RunPaths, ShmPublisher, ShmSubscriber, cleanup_run};
use proood_runtime::{EdgeConfig, Publisher, Subscriber, TransportError};

fn edge_config(depth: usize) -> EdgeConfig {
    let mut cfg = EdgeConfig::new(depth, 4096);
    // A watchdog far beyond the liveness check: if death were not detected the error would
    // be Timeout, and the assertions below would say so.
    cfg.wait.timeout = Some(Duration::from_secs(30));
    cfg.wait.check_interval = Duration::from_millis(100);
    cfg
}

fn send_frame(p: &mut ShmPublisher, frame: u64) -> Result<(), TransportError> {
    let layout = SyntheticSource::layout(1000).unwrap();
    let mut m = p.loan(layout.total_len())?;
    let mut w = layout
        .write(&FrameMeta::frame(0, frame), &mut m[..])
        .unwrap();
    fill_pattern(frame, w.tensor_mut(0).unwrap());
    p.send(m)
}

#[test]
fn killed_consumer_makes_the_producer_fail_and_cleanup_removes_everything() {
    let run = run_id("kill-consumer");
    let scratch = Scratch::new("kill-consumer");
    let depth = 3;
    let mut consumer = Peer::spawn(
        "consumer",
        "consume",
        &[
            "--run",
            &run,
            "--in",
            "a",
            "--depth",
            "3",
            "--stall-after",
            "5",
            "--timeout-s",
            "60",
        ],
        &scratch,
    );
    consumer.wait_for("READY");
    let paths = RunPaths::new(&run).unwrap();
    let mut p = ShmPublisher::create(&paths, "a", &edge_config(depth)).unwrap();
    // Frames 0-4 are consumed, 5 is held by the stalled consumer, 6 and 7 wait in its queue.
    for frame in 0..5 + depth as u64 {
        send_frame(&mut p, frame).unwrap();
    }
    consumer.wait_for("STALLED");
    assert_eq!(p.in_flight(), depth);
    consumer.child.kill().unwrap(); // SIGKILL
    consumer.child.wait().unwrap();
    let killed = Instant::now();

    let err = send_frame(&mut p, 8).unwrap_err();
    let noticed = killed.elapsed();
    assert!(
        matches!(
            &err,
            TransportError::PeerDied {
                peer: "subscriber",
                ..
            }
        ),
        "expected PeerDied, got {err} after {noticed:?}"
    );
    eprintln!("consumer kill -9 noticed by the blocked producer after {noticed:?}: {err}");
    // The failure is sticky.
    assert!(matches!(
        send_frame(&mut p, 8),
        Err(TransportError::PeerDied { .. })
    ));
    assert!(matches!(p.finish(), Err(TransportError::PeerDied { .. })));
    drop(p);
    assert_cleaned(&run);
}

#[test]
fn killed_producer_makes_the_consumer_fail_after_the_buffered_frames() {
    let run = run_id("kill-producer");
    let scratch = Scratch::new("kill-producer");
    let depth = 3;
    let paths = RunPaths::new(&run).unwrap();
    let mut s = ShmSubscriber::create(&paths, "a", &edge_config(depth)).unwrap();
    let producer = Peer::spawn(
        "producer",
        "produce",
        &[
            "--run",
            &run,
            "--out",
            "a",
            "--depth",
            "3",
            "--frames",
            "1000000",
            "--len",
            "1000",
            "--timeout-s",
            "60",
        ],
        &scratch,
    );
    let mut producer = producer;
    producer.wait_for("READY");
    // Take two frames; the producer then fills the queue and blocks on credits.
    for frame in 0..2 {
        let m = s.recv().unwrap().unwrap();
        let v = m.view().unwrap();
        assert_eq!(v.frame(), frame);
        assert!(check_pattern(frame, v.require("payload").unwrap().bytes()));
    }
    std::thread::sleep(Duration::from_millis(200));
    producer.child.kill().unwrap();
    producer.child.wait().unwrap();
    let killed = Instant::now();
    let mut buffered = 0;
    let err = loop {
        match s.recv() {
            Ok(Some(m)) => {
                assert!(m.view().is_ok());
                buffered += 1;
                assert!(buffered <= depth, "more frames than the queue can hold");
            }
            Ok(None) => panic!("a killed producer must not look like a clean end"),
            Err(e) => break e,
        }
    };
    assert!(
        matches!(
            &err,
            TransportError::PeerDied {
                peer: "publisher",
                ..
            }
        ),
        "got {err}"
    );
    assert!(
        matches!(s.recv(), Err(TransportError::PeerDied { .. })),
        "the failure is sticky"
    );
    eprintln!(
        "producer kill -9 noticed by the consumer after {:?} ({buffered} buffered frames delivered first): {err}",
        killed.elapsed()
    );
    drop(s);
    assert_cleaned(&run);
}

#[test]
fn cleanup_after_killing_every_process_of_a_run() {
    let run = run_id("kill-all");
    let scratch = Scratch::new("kill-all");
    let common = ["--run", run.as_str(), "--depth", "2", "--timeout-s", "60"];
    let mut c = Peer::spawn(
        "consumer",
        "consume",
        &[&["--in", "a", "--hold-ms", "50"], &common[..]].concat(),
        &scratch,
    );
    c.wait_for("READY");
    let mut p = Peer::spawn(
        "producer",
        "produce",
        &[
            &["--out", "a", "--frames", "1000000", "--len", "65536"],
            &common[..],
        ]
        .concat(),
        &scratch,
    );
    p.wait_for("READY");
    std::thread::sleep(Duration::from_millis(300));
    let paths = RunPaths::new(&run).unwrap();
    assert!(!paths.shm_files().is_empty());
    for peer in [&mut c, &mut p] {
        peer.child.kill().unwrap();
        peer.child.wait().unwrap();
    }
    let report = cleanup_run(&run).unwrap();
    assert_eq!(report.alive_nodes, 0);
    assert_eq!(report.dead_nodes_removed, 2, "{report:?}");
    assert!(report.dead_node_failures.is_empty(), "{report:?}");
    eprintln!("cleanup after kill -9 of both peers: {report:?}");
    assert!(paths.shm_files().is_empty(), "{:?}", paths.shm_files());
    assert!(!paths.root_dir.exists());
    // Idempotent.
    assert_cleaned(&run);
}

#[test]
fn watchdog_and_cancel_end_a_wait_for_a_publisher_that_never_comes() {
    let run = run_id("watchdog");
    let paths = RunPaths::new(&run).unwrap();
    let mut cfg = edge_config(2);
    cfg.wait.timeout = Some(Duration::from_millis(300));
    let mut s = ShmSubscriber::create(&paths, "a", &cfg).unwrap();
    assert!(matches!(s.recv(), Err(TransportError::Timeout { .. })));

    let mut cfg = edge_config(2);
    let cancel = cfg.wait.cancel.clone();
    cfg.wait.timeout = None;
    let mut s2 = ShmSubscriber::create(&paths, "b", &cfg).unwrap();
    let t = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(200));
        cancel.cancel();
    });
    assert!(matches!(s2.recv(), Err(TransportError::Cancelled { .. })));
    t.join().unwrap();
    drop((s, s2));
    assert_cleaned(&run);
}

#[test]
fn messages_sent_before_a_clean_publisher_drop_are_still_delivered() {
    for growable in [false, true] {
        let run = run_id(if growable {
            "clean-drop-grow"
        } else {
            "clean-drop"
        });
        let paths = RunPaths::new(&run).unwrap();
        let mut s = ShmSubscriber::create(&paths, "a", &edge_config(4)).unwrap();
        let p_paths = paths.clone();
        // Sends three frames and drops the publisher without finish() and without
        // end-of-stream, before the subscriber received anything.
        let t = std::thread::spawn(move || {
            let mut p =
                ShmPublisher::create_with(&p_paths, "a", &edge_config(4), growable).unwrap();
            for frame in 0..3 {
                send_frame(&mut p, frame).unwrap();
            }
        });
        s.connect().unwrap();
        t.join().unwrap();
        let mut got = 0;
        while let Some(m) = s.recv().unwrap() {
            let v = m.view().unwrap();
            assert_eq!(v.frame(), got);
            assert!(check_pattern(got, v.require("payload").unwrap().bytes()));
            got += 1;
        }
        if growable {
            // iceoryx2 0.10 limitation (see shm module docs): the grown segment was never
            // mapped by the subscriber, its chunks are lost. This documents why the fixed
            // pool is the default; if this starts to deliver, the caveat can go.
            assert!(got <= 3, "{got}");
            eprintln!("growable segment: {got} of 3 frames delivered after the publisher left");
        } else {
            assert_eq!(
                got, 3,
                "fixed pool: every frame sent before the drop arrives"
            );
        }
        drop(s);
        assert_cleaned(&run);
    }
}

#[test]
fn a_message_larger_than_the_fixed_pool_is_a_clear_error() {
    let run = run_id("too-large");
    let paths = RunPaths::new(&run).unwrap();
    let cfg = edge_config(2); // max_message_len 4096
    let mut s = ShmSubscriber::create(&paths, "a", &cfg).unwrap();
    let mut p = ShmPublisher::create(&paths, "a", &cfg).unwrap();
    s.connect().unwrap(); // acknowledges the publisher, which then connects in its loan
    let err = p
        .loan(4097)
        .err()
        .expect("a loan above max_message_len must fail");
    assert!(
        matches!(&err, TransportError::OutOfMemory { len: 4097, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("max_message_len"), "{err}");
    // The edge still works for messages that fit, and the fixed pool hands out aligned
    // memory of exactly the requested length.
    let m = p.loan(4096).unwrap();
    assert_eq!((m.len(), m.as_ptr() as usize % 64), (4096, 0));
    drop((m, p, s));
    assert_cleaned(&run);
}
