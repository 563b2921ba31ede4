//! Faults during a real `proood run`: seven stage processes
//! over shared memory on the fixture's 12-frame sequence 09, one stage slowed by the test
//! hook `PROOOD_DEBUG_STAGE_DELAY_MS` so the run is surely in the middle when the fault hits.
//! Faults: `kill -9` of each stage in turn at a random frame; SIGINT and SIGTERM to the
//! orchestrator; the output folder made read-only mid-run; the output disk full (a 1.5 MiB
//! tmpfs, mounted by the test in a user + mount namespace of its own, `unshare -rm`).
//! Each time: the run stops with a non-zero exit and a message naming the stage (or the
//! signal, or the file and the OS error); no stage process and no shared memory of the run
//! remain; every output file is complete (no temporary file, every `.label` / `.npy` whole);
//! and `--resume` completes the run with frame outputs and report metrics byte-identical to
//! `proood infer`'s uninterrupted run. The random frame comes from a seed printed by the
//! test (`PROOOD_FAULT_SEED=N` repeats a run).

mod pipeline_support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pipeline_support::*;

const SEQ: &str = "09";
const FRAMES: usize = 12;

/// `proood infer --threads 1` of sequence 09: the uninterrupted outputs.
fn reference() -> &'static Path {
    static R: OnceLock<PathBuf> = OnceLock::new();
    R.get_or_init(|| {
        let f = fixture();
        let out = scratch("faults-reference");
        infer_one_thread(&f.data, &f.model, SEQ, &out);
        out
    })
}

fn run_args(out: &Path) -> Vec<String> {
    let f = fixture();
    [
        "run",
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        SEQ,
        "--out",
        out.to_str().unwrap(),
        "--transport",
        "shm",
        "--threads",
        "1",
    ]
    .map(String::from)
    .to_vec()
}

/// A small xorshift generator seeded from `PROOOD_FAULT_SEED` or the clock (printed).
fn rng() -> impl FnMut(u64) -> u64 {
    let seed = std::env::var("PROOOD_FAULT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1)
                | 1
        });
    eprintln!("faults: PROOOD_FAULT_SEED={seed}");
    let mut s = seed;
    move |n| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s % n
    }
}

fn start(out: &Path, delay: &str) -> Child {
    Command::new(PROOOD)
        .args(run_args(out))
        .env("PROOOD_DEBUG_STAGE_DELAY_MS", delay)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn predictions(out: &Path) -> usize {
    std::fs::read_dir(out.join(format!("sequences/{SEQ}/predictions")))
        .map(|d| {
            d.filter(|e| {
                e.as_ref()
                    .is_ok_and(|e| !e.file_name().to_string_lossy().starts_with('.'))
            })
            .count()
        })
        .unwrap_or(0)
}

/// Frames complete from the earlier run: their metric contribution, written last by the
/// metrics stage after the score stage's files, exists (every frame of the fixture has GT).
fn complete_frames(out: &Path) -> usize {
    std::fs::read_dir(out.join(format!("metrics/frames/{SEQ}")))
        .map(|d| {
            d.filter(|e| {
                e.as_ref().is_ok_and(|e| {
                    e.file_name().to_string_lossy().ends_with(".state")
                        && !e.file_name().to_string_lossy().starts_with('.')
                })
            })
            .count()
        })
        .unwrap_or(0)
}

/// Waits until the run has started its stages and written `frames` predictions.
fn wait_for_frames(child: &mut Child, out: &Path, frames: usize) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !(out.join(".proood/run.json").is_file() && predictions(out) >= frames) {
        assert!(Instant::now() < deadline, "the run did not get going");
        if let Some(s) = child.try_wait().unwrap() {
            panic!(
                "the run ended ({s}) before the fault; {} predictions",
                predictions(out)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The run record: run id and stage pids.
fn run_record(out: &Path) -> (String, BTreeMap<String, u32>) {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(".proood/run.json")).unwrap())
            .unwrap();
    let pids = v["stages"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_u64().unwrap() as u32))
        .collect();
    (v["run_id"].as_str().unwrap().to_owned(), pids)
}

/// Stderr of a run that must have failed without a panic.
fn failed(out: &Output) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "the run should have failed:\n{}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("RUST_BACKTRACE"),
        "a panic instead of an error:\n{stderr}"
    );
    stderr
}

/// After a stopped run: no stage process, no shared memory, every file whole.
fn assert_clean(out: &Path, run_id: &str, pids: &BTreeMap<String, u32>, what: &str) {
    for (stage, pid) in pids {
        assert!(
            !alive(*pid),
            "{what}: stage {stage} (pid {pid}) survived the run"
        );
    }
    let left = shm_files_of(run_id);
    assert!(
        left.is_empty(),
        "{what}: shared memory left behind: {left:?}"
    );
    assert_outputs_whole(out, [64, 64, 8], what);
}

/// `--resume` completes the run: the frame files and the report metrics equal the
/// uninterrupted run's, and the report says it is complete.
fn resume_completes(out: &Path, what: &str) {
    let kept = complete_frames(out);
    let args = [run_args(out), vec!["--resume".into()]].concat();
    let o = proood_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let stdout = String::from_utf8_lossy(&o.stdout);
    if kept > 0 {
        assert!(
            stdout.contains(&format!(
                "{kept} frames were complete from an earlier run and kept"
            )),
            "{what}: {stdout}"
        );
    }
    assert_same_files(
        &frame_outputs(reference()),
        &frame_outputs(out),
        &format!("{what}: resumed run vs infer"),
    );
    assert_eq!(
        report_metrics(out),
        report_metrics(reference()),
        "{what}: resumed report metrics"
    );
    let run = report_run(out);
    assert_eq!(run["frames_written"], FRAMES, "{what}: {run}");
    assert_eq!(run["complete"], true, "{what}: {run}");
    assert_outputs_whole(out, [64, 64, 8], what);
}

#[test]
fn kill_9_of_each_stage_at_a_random_frame_then_resume() {
    let _turn = serial();
    let mut rand = rng();
    let dir = scratch("faults-kill");
    for stage in [
        "decode", "depth", "lift", "refine", "backbone", "score", "metrics",
    ] {
        let out = dir.join(stage);
        // Kill after 1..=5 written frames. The stage to be killed is the slowed one, so it
        // is surely still running (an unslowed stage upstream of a slow one could have
        // handed all 12 frames into the queues and ended).
        let after = 1 + rand(5) as usize;
        let mut child = start(&out, &format!("{stage}=200"));
        wait_for_frames(&mut child, &out, after);
        let (run_id, pids) = run_record(&out);
        assert!(
            Command::new("kill")
                .args(["-9", &pids[stage].to_string()])
                .status()
                .unwrap()
                .success()
        );
        let started = Instant::now();
        let o = child.wait_with_output().unwrap();
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "{stage}: stopping took {:?}",
            started.elapsed()
        );
        let stderr = failed(&o);
        let what = format!("kill -9 {stage} after {after} frames");
        assert!(
            stderr.contains(&format!("stage `{stage}`")) && stderr.contains("signal 9 (SIGKILL)"),
            "{what}:\n{stderr}"
        );
        assert!(
            stderr.contains("--resume"),
            "{what}: says how to resume:\n{stderr}"
        );
        assert_clean(&out, &run_id, &pids, &what);
        assert!(predictions(&out) < FRAMES, "{what}: the run had finished");
        let partial = report_run(&out);
        assert_eq!(partial["complete"], false, "{what}: {partial}");
        resume_completes(&out, &what);
    }
}

/// SIGINT or SIGTERM to the orchestrator: the stages stop, the frames in flight are
/// abandoned, a partial report is written, the message says how to resume.
fn interrupt(sig: &str, number: i32, name: &str) {
    let _turn = serial();
    let mut rand = rng();
    let out = scratch(&format!("faults-{name}"));
    let after = 1 + rand(4) as usize;
    let mut child = start(&out, "score=200");
    wait_for_frames(&mut child, &out, after);
    let (run_id, pids) = run_record(&out);
    assert!(
        Command::new("kill")
            .args([sig, &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    let o = child.wait_with_output().unwrap();
    let stderr = failed(&o);
    let what = format!("{name} after {after} frames");
    assert!(
        stderr.contains(&format!("interrupted by signal {number} ({name})")),
        "{what}:\n{stderr}"
    );
    assert!(
        stderr.contains("frames in flight abandoned") && stderr.contains("--resume"),
        "{what}:\n{stderr}"
    );
    assert!(stderr.contains("partial report"), "{what}:\n{stderr}");
    assert_clean(&out, &run_id, &pids, &what);
    let written = predictions(&out);
    assert!(
        (after..FRAMES).contains(&written),
        "{what}: {written} frames"
    );
    let run = report_run(&out);
    assert_eq!(run["complete"], false, "{what}: {run}");
    // Complete frames (prediction, OOD map and metric contribution): at most the predictions.
    let complete = run["frames_written"].as_u64().unwrap() as usize;
    assert!(
        complete <= written,
        "{what}: the partial report counts {complete} complete frames of {written} predictions"
    );
    assert!(
        run["stopped"].as_str().unwrap().contains(name),
        "{what}: {run}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.starts_with("> **Partial report.**")
            && md.contains(&format!("after {complete} of {FRAMES} frames")),
        "{md}"
    );
    assert!(
        !out.join("metrics.state").exists(),
        "{what}: metrics.state is for complete runs only"
    );
    resume_completes(&out, &what);
}

#[test]
fn sigint_to_the_orchestrator_stops_gracefully_with_a_partial_report() {
    interrupt("-INT", 2, "SIGINT");
}

#[test]
fn sigterm_to_the_orchestrator_stops_gracefully_with_a_partial_report() {
    interrupt("-TERM", 15, "SIGTERM");
}

/// Runs `script` (sh) in a user + mount namespace of its own; fails the test with the
/// reason when this system does not allow one.
fn in_namespace(script: &str) -> Output {
    let probe = Command::new("unshare").args(["-rm", "true"]).output();
    match probe {
        Ok(p) if p.status.success() => {}
        Ok(p) => panic!(
            "this test needs `unshare -rm` (user + mount namespaces): {}",
            String::from_utf8_lossy(&p.stderr)
        ),
        Err(e) => panic!("this test needs util-linux `unshare` on PATH: {e}"),
    }
    Command::new("unshare")
        .args(["-rm", "sh", "-c", script])
        .output()
        .unwrap()
}

/// The `proood run` command line, shell-quoted, for the namespace scripts.
fn shell_run(out: &Path, delay: &str) -> String {
    let args: Vec<String> = run_args(out).iter().map(|a| format!("'{a}'")).collect();
    format!(
        "PROOOD_DEBUG_STAGE_DELAY_MS={delay} '{PROOOD}' {}",
        args.join(" ")
    )
}

/// Runs `script` in a user + mount namespace; the `proood run` inside it (stdout, stderr and
/// exit code in `dir/run.*`) must have failed (`why`) without a panic, naming a file under
/// `out` with the OS error `os_error`, the stage and how to resume.
fn run_failed_in_namespace(script: &str, dir: &Path, out: &Path, why: &str, os_error: &str) {
    let ns = in_namespace(script);
    assert!(
        ns.status.success(),
        "namespace script failed ({}): {}",
        ns.status,
        String::from_utf8_lossy(&ns.stderr)
    );
    let rc: i32 = std::fs::read_to_string(dir.join("run.rc"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let stderr = std::fs::read_to_string(dir.join("run.stderr")).unwrap();
    assert_ne!(rc, 0, "{why}:\n{stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("RUST_BACKTRACE"),
        "{stderr}"
    );
    assert!(
        stderr.contains(os_error) && stderr.contains(out.to_str().unwrap()),
        "names the file and the problem:\n{stderr}"
    );
    assert!(
        stderr.contains("stage `") && stderr.contains("--resume"),
        "{stderr}"
    );
}

#[test]
fn read_only_output_folder_mid_run_stops_cleanly_and_resume_completes() {
    let _turn = serial();
    let dir = scratch("faults-readonly");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let o = dir.join("run");
    let script = format!(
        "set -u\nmount --bind '{out}' '{out}' || exit 90\n{run} >'{o}.stdout' 2>'{o}.stderr' &\npid=$!\n\
         n=0; while [ \"$(ls '{out}/sequences/{SEQ}/predictions' 2>/dev/null | wc -l)\" -lt 2 ]; do sleep 0.02; n=$((n+1)); [ $n -gt 6000 ] && exit 91; done\n\
         ok=0; for i in $(seq 1 500); do if mount -o remount,bind,ro '{out}' 2>/dev/null; then ok=1; break; fi; sleep 0.01; done; [ $ok = 1 ] || exit 92\nwait $pid\necho $? > '{o}.rc'\n",
        out = out.display(),
        o = o.display(),
        run = shell_run(&out, "score=200"),
    );
    run_failed_in_namespace(
        &script,
        &dir,
        &out,
        "a read-only output folder must fail the run",
        "Read-only file system",
    );
    let (run_id, pids) = run_record(&out);
    assert_clean(&out, &run_id, &pids, "read-only output");
    resume_completes(&out, "read-only output");
}

#[test]
fn full_output_disk_stops_cleanly_and_resume_completes() {
    let _turn = serial();
    let dir = scratch("faults-full");
    let (out, stash) = (dir.join("out"), dir.join("stash"));
    std::fs::create_dir_all(&out).unwrap();
    std::fs::create_dir_all(&stash).unwrap();
    let o = dir.join("run");
    // 1.5 MiB hold the control files and a few frames (a frame is a 64 KiB .label, a
    // 128 KiB .npy and its metric state), not twelve.
    let script = format!(
        "set -u\nmount -t tmpfs -o size=1536k tmpfs '{out}' || exit 90\n{run} >'{o}.stdout' 2>'{o}.stderr'\necho $? > '{o}.rc'\n\
         cp -a '{out}/.' '{stash}/' || exit 91\numount '{out}' || exit 92\ncp -a '{stash}/.' '{out}/' || exit 93\n",
        out = out.display(),
        stash = stash.display(),
        o = o.display(),
        run = shell_run(&out, "score=50"),
    );
    run_failed_in_namespace(
        &script,
        &dir,
        &out,
        "a full disk must fail the run",
        "No space left on device",
    );
    let written = predictions(&out);
    assert!((1..FRAMES).contains(&written), "{written} frames fit");
    let (run_id, pids) = run_record(&out);
    assert_clean(&out, &run_id, &pids, "full disk");
    resume_completes(&out, "full disk");
}
