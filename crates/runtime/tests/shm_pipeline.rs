//! Producer -> forwarder -> consumer as three real OS processes over iceoryx2 shared memory:
//! every frame arrives exactly once, in order, with every byte as sent, whichever process
//! starts first; a slow consumer holds the producer back (never more than `depth` frames in
//! flight) without any drop; the files of a run are private to the user.

mod common;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::time::Duration;

use common::*;
use proood_runtime::transport::shm::{RunPaths, ShmPublisher};
use proood_runtime::{EdgeConfig, Publisher};

/// Which process starts first; each next one starts after the previous printed READY.
#[derive(Clone, Copy)]
enum Order {
    ConsumerFirst,
    ProducerFirst,
}

struct Pipeline<'a> {
    test: &'a str,
    frames: u64,
    len: u64,
    depth: u64,
    fail: &'a [u64],
    digest: bool,
}

fn three_processes(p: &Pipeline<'_>, order: Order) {
    let run = run_id(p.test);
    let scratch = Scratch::new(p.test);
    let depth = p.depth.to_string();
    let (frames, len) = (p.frames.to_string(), p.len.to_string());
    let fail = p
        .fail
        .iter()
        .map(|f| f.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let common = [
        "--run",
        run.as_str(),
        "--depth",
        depth.as_str(),
        "--timeout-s",
        "60",
    ];
    let mut prod_args = vec![
        "--out",
        "a",
        "--frames",
        frames.as_str(),
        "--len",
        len.as_str(),
    ];
    let mut cons_args = vec!["--in", "b"];
    if !fail.is_empty() {
        prod_args.extend(["--fail", fail.as_str()]);
        cons_args.extend(["--expect-failed", fail.as_str()]);
    }
    if p.digest {
        cons_args.push("--digest");
    }
    let spawn = |name: &str, role: &str, args: &[&str]| {
        let all: Vec<&str> = args.iter().chain(common.iter()).copied().collect();
        let mut peer = Peer::spawn(name, role, &all, &scratch);
        peer.wait_for("READY");
        peer
    };
    let (producer, forwarder, consumer) = match order {
        Order::ConsumerFirst => {
            let c = spawn("consumer", "consume", &cons_args);
            let f = spawn(
                "forwarder",
                "forward",
                &["--in", "a", "--out", "b", "--len", len.as_str()],
            );
            let p = spawn("producer", "produce", &prod_args);
            (p, f, c)
        }
        Order::ProducerFirst => {
            let p = spawn("producer", "produce", &prod_args);
            let f = spawn(
                "forwarder",
                "forward",
                &["--in", "a", "--out", "b", "--len", len.as_str()],
            );
            let c = spawn("consumer", "consume", &cons_args);
            (p, f, c)
        }
    };
    let (prod, fwd, cons) = (ok(producer), ok(forwarder), ok(consumer));

    let good = p.frames - p.fail.len() as u64;
    let verify = cons.verify.expect("consumer verify report");
    assert_eq!(verify.error_count, 0, "{:?}", verify.errors);
    assert_eq!(verify.frames_seen, good);
    assert_eq!(verify.frames_ok, good);
    let (pp, fp, cp) = (
        prod.profile.unwrap(),
        fwd.profile.unwrap(),
        cons.profile.unwrap(),
    );
    assert_eq!(pp.frames, good);
    assert_eq!(pp.frames_failed, p.fail.len() as u64);
    assert_eq!(fp.frames, good);
    assert_eq!(fp.frames_failed_upstream, p.fail.len() as u64);
    assert_eq!(cp.frames_failed_upstream, p.fail.len() as u64);
    // Every message sent was received: frames + failures + end of stream, on both edges.
    assert_eq!(pp.messages_out, p.frames + 1);
    assert_eq!(fp.messages_in, p.frames + 1);
    assert_eq!(fp.messages_out, p.frames + 1);
    assert_eq!(cp.messages_in, p.frames + 1);
    assert_eq!(fp.bytes_in, pp.bytes_out);
    assert_eq!(cp.bytes_in, fp.bytes_out);
    // The credit scheme kept iceoryx2's queue from ever being full.
    assert_eq!(prod.backpressure_handler_calls, 0);
    if p.digest {
        assert_eq!(
            verify.digest,
            Some(expected_digest(p.frames, p.len, p.fail))
        );
    }
    assert_cleaned(&run);
}

#[test]
fn small_frames_consumer_first() {
    let p = Pipeline {
        test: "small-cf",
        frames: 5000,
        len: 256,
        depth: 4,
        fail: &[],
        digest: true,
    };
    three_processes(&p, Order::ConsumerFirst);
}

#[test]
fn small_frames_producer_first_with_failed_frames() {
    let p = Pipeline {
        test: "small-pf",
        frames: 5000,
        len: 256,
        depth: 4,
        fail: &[10, 4321],
        digest: true,
    };
    three_processes(&p, Order::ProducerFirst);
}

#[test]
fn large_frames_consumer_first() {
    let p = Pipeline {
        test: "large-cf",
        frames: 200,
        len: 8 << 20,
        depth: 2,
        fail: &[],
        digest: false,
    };
    three_processes(&p, Order::ConsumerFirst);
}

#[test]
fn large_frames_producer_first() {
    let p = Pipeline {
        test: "large-pf",
        frames: 200,
        len: 8 << 20,
        depth: 2,
        fail: &[],
        digest: false,
    };
    three_processes(&p, Order::ProducerFirst);
}

#[test]
fn slow_consumer_blocks_the_producer_at_depth() {
    let run = run_id("slow");
    let scratch = Scratch::new("slow");
    let (frames, depth) = (40u64, 3usize);
    let d = depth.to_string();
    let common = [
        "--run",
        run.as_str(),
        "--depth",
        d.as_str(),
        "--timeout-s",
        "60",
        "--record-times",
    ];
    let mut c = Peer::spawn(
        "consumer",
        "consume",
        &[&["--in", "a", "--hold-ms", "15"], &common[..]].concat(),
        &scratch,
    );
    c.wait_for("READY");
    let p = Peer::spawn(
        "producer",
        "produce",
        &[
            &["--out", "a", "--frames", "40", "--len", "1000"],
            &common[..],
        ]
        .concat(),
        &scratch,
    );
    let (prod, cons) = (ok(p), ok(c));
    let verify = cons.verify.unwrap();
    assert_eq!((verify.frames_ok, verify.error_count), (frames, 0));
    let released = &verify.release_times_ns; // consumer done with frame k (before release)
    let planned = &prod.plan_times_ns; // producer starts planning frame k (after send k-1)
    assert_eq!(released.len(), frames as usize);
    assert_eq!(planned.len(), frames as usize + 1); // + the plan that ended the stream
    // Loan k succeeds only after frame k - depth was released, and plan k+1 comes after it:
    // the producer was never more than `depth` frames ahead of the consumer.
    for k in depth..frames as usize {
        assert!(
            released[k - depth] < planned[k + 1],
            "frame {k}: producer ran ahead of the consumer"
        );
    }
    // And it did run exactly `depth` ahead (so the bound is what held it back).
    let tight = (depth..frames as usize)
        .filter(|&k| planned[k + 1] < released[k - depth + 1])
        .count();
    assert!(
        tight > (frames as usize) / 2,
        "producer was held back by less than depth: {tight}"
    );
    let pp = prod.profile.unwrap();
    assert!(
        pp.wait_output_s > 0.25,
        "producer should have waited for credits: {pp:?}"
    );
    assert_eq!(prod.backpressure_handler_calls, 0);
    assert_cleaned(&run);
}

#[test]
fn shared_memory_files_are_private_to_the_user() {
    let run = run_id("perm");
    let scratch = Scratch::new("perm");
    let mut s = Peer::spawn(
        "subscriber",
        "idle-subscriber",
        &["--run", &run, "--in", "e", "--timeout-s", "60"],
        &scratch,
    );
    s.wait_for("READY");
    let paths = RunPaths::new(&run).unwrap();
    let mut cfg = EdgeConfig::new(2, 4096);
    cfg.wait.timeout = Some(Duration::from_secs(60));
    let mut p = ShmPublisher::create(&paths, "e", &cfg).unwrap();
    p.connect().unwrap();
    s.wait_for("CONNECTED");

    let shm = paths.shm_files();
    assert!(
        shm.len() >= 5,
        "expected data segment, connection, dynamic configs: {shm:?}"
    );
    for f in &shm {
        let mode = std::fs::metadata(f).unwrap().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{} has mode {mode:o}", f.display());
    }
    let root_mode = std::fs::metadata(&paths.root_dir)
        .unwrap()
        .permissions()
        .mode()
        & 0o777;
    assert_eq!(root_mode, 0o700, "run root {}", paths.root_dir.display());
    let files = files_under(&paths.root_dir);
    assert!(!files.is_empty());
    for f in &files {
        let mode = std::fs::metadata(f).unwrap().mode() & 0o777;
        assert_eq!(mode & 0o007, 0, "{} has mode {mode:o}", f.display());
    }
    drop(s);
    drop(p);
    assert_cleaned(&run);
}

#[test]
fn a_waiting_subscriber_sleeps() {
    let run = run_id("idle");
    let scratch = Scratch::new("idle");
    let mut s = Peer::spawn(
        "subscriber",
        "idle-subscriber",
        &["--run", &run, "--in", "e", "--timeout-s", "60"],
        &scratch,
    );
    s.wait_for("READY");
    let paths = RunPaths::new(&run).unwrap();
    let mut cfg = EdgeConfig::new(2, 4096);
    cfg.wait.timeout = Some(Duration::from_secs(60));
    let mut p = ShmPublisher::create(&paths, "e", &cfg).unwrap();
    p.connect().unwrap();
    s.wait_for("CONNECTED");
    let cpu = |pid: u32| -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        let f: Vec<&str> = stat
            .rsplit_once(')')
            .unwrap()
            .1
            .split_whitespace()
            .collect();
        // utime + stime in clock ticks (100 per second on Linux).
        (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
    };
    let before = cpu(s.child.id());
    std::thread::sleep(Duration::from_secs(1));
    let used = cpu(s.child.id()) - before;
    // A spinning waiter would use ~1 CPU-second here; an event wait uses ~0.
    assert!(used < 0.2, "idle subscriber used {used} CPU-s in 1 s");
    drop(s);
    drop(p);
    assert_cleaned(&run);
}
