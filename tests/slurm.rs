//! A sharded run on a real Slurm cluster: the test starts `munged`, `slurmctld` and `slurmd`
//! on this machine with a generated `slurm.conf` in a temporary folder (its own munge socket
//! and ports, so nothing of the machine's own set-up is touched), queues runs with
//! `proood slurm submit`, and stops every daemon it started by pid. The packages come from
//! Debian (`slurmctld slurmd slurm-client munge`); `scripts/test` installs them when missing.
//!
//! Checked: three shards over two sequences merged by the merge job give the single-process
//! run's metrics and every frame file byte for byte; a shard cancelled (`scancel`) in the
//! middle is seen as failed by `proood status`, its merge job is dropped by Slurm, and
//! `proood slurm resume` queues that shard again with `--resume` and a new merge job, whose
//! report and files still equal the single run's.

mod pipeline_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use pipeline_support::*;

/// A program of the Slurm or munge packages, from PATH or the sbin folders.
fn program(name: &str) -> PathBuf {
    let dirs = std::env::var("PATH").unwrap_or_default();
    std::env::split_paths(&dirs)
        .chain([PathBuf::from("/usr/sbin"), PathBuf::from("/sbin")])
        .map(|d| d.join(name))
        .find(|p| p.is_file())
        .unwrap_or_else(|| {
            panic!("{name} not found: install Debian's slurmctld slurmd slurm-client munge (scripts/test does it when missing)")
        })
}

/// munged, slurmctld and slurmd of this test, stopped by pid on drop.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    /// The user the daemons and jobs run as.
    user: String,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        std::fs::create_dir_all(dir.join("state")).unwrap();
        std::fs::create_dir_all(dir.join("spool")).unwrap();
        let key = dir.join("munge.key");
        let bytes: Vec<u8> = (0..1024u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 ^ std::process::id() as u8)
            .collect();
        std::fs::write(&key, bytes).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o400)).unwrap();
        let socket = dir.join("munge.sock");
        let status = Command::new(program("munged"))
            .arg("--force")
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--pid-file={}", dir.join("munged.pid").display()))
            .arg(format!("--log-file={}", dir.join("munged.log").display()))
            .arg(format!("--seed-file={}", dir.join("munged.seed").display()))
            .status()
            .unwrap();
        assert!(status.success(), "munged did not start");
        let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_owned();
        let user = String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_owned();
        let cpus = std::thread::available_parallelism().unwrap().get();
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap();
        let total_mib: u64 = meminfo
            .lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .unwrap()
            / 1024;
        // Ports of this test run only.
        let port = 20_000 + (std::process::id() % 10_000) * 2;
        let d = dir.display();
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=proood-test\nSlurmctldHost={host}\nSlurmUser={user}\nSlurmdUser={user}\n\
                 AuthType=auth/munge\nAuthInfo=socket={d}/munge.sock\nCredType=cred/munge\n\
                 StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
                 SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\n\
                 SlurmctldPort={port}\nSlurmdPort={}\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core_Memory\n\
                 ReturnToService=2\nJobAcctGatherType=jobacct_gather/none\nMpiDefault=none\n\
                 NodeName={host} CPUs={cpus} RealMemory={}\n\
                 PartitionName=main Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
                port + 1,
                total_mib.saturating_sub(1024)
            ),
        )
        .unwrap();
        let cluster = Cluster {
            dir: dir.to_owned(),
            conf,
            user,
        };
        for daemon in ["slurmctld", "slurmd"] {
            let status = Command::new(program(daemon))
                .arg("-f")
                .arg(&cluster.conf)
                .status()
                .unwrap();
            assert!(
                status.success(),
                "{daemon} did not start: {}",
                cluster.log(daemon)
            );
        }
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let out = cluster
                .client("sinfo")
                .args(["-h", "-o", "%T"])
                .output()
                .unwrap();
            let state = String::from_utf8_lossy(&out.stdout).trim().to_owned();
            if state == "idle" {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the node did not become idle ({state:?}):\n{}\n{}",
                cluster.log("slurmctld"),
                cluster.log("slurmd")
            );
            std::thread::sleep(Duration::from_millis(300));
        }
        cluster
    }

    fn log(&self, daemon: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{daemon}.log"))).unwrap_or_default()
    }

    /// A Slurm client command (or `proood`) talking to this cluster.
    fn client(&self, program_name: &str) -> Command {
        let mut c = Command::new(if program_name == "proood" {
            PathBuf::from(PROOOD)
        } else {
            program(program_name)
        });
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Whether Slurm still has `job` (or an array task of it) queued or running.
    fn queued(&self, job: &str) -> bool {
        let out = self
            .client("squeue")
            .args(["-h", "-r", "-j", job])
            .output()
            .unwrap();
        !String::from_utf8_lossy(&out.stdout).trim().is_empty()
    }

    fn wait_gone(&self, job: &str, what: &str, out: &Path) {
        let deadline = Instant::now() + Duration::from_secs(600);
        while self.queued(job) {
            assert!(
                Instant::now() < deadline,
                "{what} (job {job}) did not finish; status:\n{}",
                status_text(self, out)
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.client("scancel").args(["--user", &self.user]).status();
        for daemon in ["slurmd", "slurmctld", "munged"] {
            let Ok(pid) = std::fs::read_to_string(self.dir.join(format!("{daemon}.pid"))) else {
                continue;
            };
            let Ok(pid) = pid.trim().parse::<u32>() else {
                continue;
            };
            let kill = |signal: &str| {
                let _ = Command::new("kill")
                    .args([signal, &pid.to_string()])
                    .status();
            };
            kill("-TERM");
            let deadline = Instant::now() + Duration::from_secs(10);
            while alive(pid) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(100));
            }
            if alive(pid) {
                kill("-KILL");
            }
        }
    }
}

fn status_text(cluster: &Cluster, out: &Path) -> String {
    let o = cluster
        .client("proood")
        .arg("status")
        .arg(out)
        .output()
        .unwrap();
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn status_json(cluster: &Cluster, out: &Path) -> serde_json::Value {
    let o = cluster
        .client("proood")
        .args(["status", "--json"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// `proood slurm submit` of `sequences` in `shards` shards, 1 CPU and 2 GiB each; the job ids.
fn submit(
    cluster: &Cluster,
    f: &Fixture,
    sequences: &str,
    out: &Path,
    env: &[(&str, &str)],
) -> (String, String) {
    let mut c = cluster.client("proood");
    c.args(["slurm", "submit", "--data"])
        .arg(&f.data)
        .arg("--model")
        .arg(&f.model)
        .args(["--sequences", sequences, "--out"])
        .arg(out)
        .args([
            "--shards",
            "3",
            "--cpus-per-task",
            "1",
            "--mem",
            "2048",
            "--json",
            "--",
            "--threads",
            "1",
        ]);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    assert!(
        o.status.success(),
        "proood slurm submit failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["shards"], serde_json::json!([0, 1, 2]), "{v}");
    (
        v["array_job"].as_str().unwrap().to_owned(),
        v["merge_job"].as_str().unwrap().to_owned(),
    )
}

fn same_as(reference: &Path, out: &Path, what: &str) {
    assert_same_files(&frame_outputs(reference), &frame_outputs(out), what);
    assert_eq!(
        report_metrics(out),
        report_metrics(reference),
        "{what}: merged report metrics"
    );
    assert!(
        std::fs::read(out.join("metrics.state")).unwrap()
            == std::fs::read(reference.join("metrics.state")).unwrap(),
        "{what}: the merged metrics.state is the single run's, byte for byte"
    );
    assert_eq!(report_run(out)["mode"], "merge", "{what}");
    assert_eq!(report_run(out)["complete"], true, "{what}");
}

#[test]
fn a_slurm_job_array_and_its_merge_equal_one_run_even_after_a_cancelled_shard() {
    let _turn = serial();
    let f = fixture();
    let dir = scratch("slurm");
    let cluster = Cluster::start(&dir.join("cluster"));

    // Three shards over two sequences (6 frames), merged by the merge job.
    let reference = dir.join("infer");
    infer_one_thread(&f.data, &f.model, "00,07", &reference);
    let out = dir.join("out");
    let (array, merge) = submit(&cluster, f, "00,07", &out, &[]);
    cluster.wait_gone(&array, "the job array", &out);
    cluster.wait_gone(&merge, "the merge job", &out);
    assert!(
        out.join("merge.json").is_file(),
        "the merge job wrote no merge record:\n{}\n{}",
        std::fs::read_to_string(out.join("slurm/merge.out")).unwrap_or_default(),
        status_text(&cluster, &out)
    );
    same_as(&reference, &out, "three Slurm shards");
    let s = status_json(&cluster, &out);
    assert_eq!(s["complete"], true, "{s}");
    assert_eq!(s["merged"], true, "{s}");
    assert_eq!(s["frames_done"], 6, "{s}");
    for shard in s["shard_status"].as_array().unwrap() {
        assert_eq!(shard["state"], "done", "{shard}");
        assert_eq!(shard["frames_planned"], 2, "{shard}");
    }

    // A shard cancelled in the middle, then queued again by `proood slurm resume`.
    let reference = dir.join("infer-09");
    infer_one_thread(&f.data, &f.model, "00,09", &reference);
    let out = dir.join("out-cancelled");
    let slow = [("PROOOD_DEBUG_STAGE_DELAY_MS", "score=600")];
    let (array, merge) = submit(&cluster, f, "00,09", &out, &slow);
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let s = status_json(&cluster, &out);
        let shard1 = &s["shard_status"][1];
        if shard1["state"] == "running" && shard1["frames_done"].as_u64().unwrap_or(0) >= 1 {
            break;
        }
        assert!(Instant::now() < deadline, "shard 1 did not get going: {s}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let task = format!("{array}_1");
    assert!(
        cluster
            .client("scancel")
            .arg(&task)
            .status()
            .unwrap()
            .success()
    );
    cluster.wait_gone(&array, "the job array", &out);
    cluster.wait_gone(&merge, "the dropped merge job", &out);
    assert!(
        !out.join("merge.json").exists(),
        "no merge after a cancelled shard"
    );
    let s = status_json(&cluster, &out);
    let state = s["shard_status"][1]["state"].as_str().unwrap().to_owned();
    assert!(
        state == "failed" || state == "stale",
        "the cancelled shard: {s}"
    );
    assert!(
        s["shard_status"][1]["frames_done"].as_u64().unwrap() < 5,
        "shard 1 was stopped before its end: {s}"
    );
    assert_eq!(s["complete"], false);
    let o = cluster
        .client("proood")
        .args(["slurm", "resume", "--json"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        v["shards"],
        serde_json::json!([1]),
        "only the cancelled shard again: {v}"
    );
    let (array, merge) = (
        v["array_job"].as_str().unwrap().to_owned(),
        v["merge_job"].as_str().unwrap().to_owned(),
    );
    cluster.wait_gone(&array, "the resubmitted shard", &out);
    cluster.wait_gone(&merge, "the new merge job", &out);
    let log = std::fs::read_to_string(out.join("slurm/shard-1.out")).unwrap_or_default();
    assert!(
        log.contains("were complete from an earlier run and kept"),
        "the resubmitted shard resumed:\n{log}"
    );
    same_as(&reference, &out, "a cancelled and resumed Slurm shard");
    let pids: Vec<(&str, u32)> = ["slurmd", "slurmctld", "munged"]
        .into_iter()
        .map(|daemon| {
            let pid = std::fs::read_to_string(dir.join(format!("cluster/{daemon}.pid")))
                .unwrap()
                .trim()
                .parse()
                .unwrap();
            (daemon, pid)
        })
        .collect();
    drop(cluster);
    for (daemon, pid) in pids {
        assert!(!alive(pid), "{daemon} (pid {pid}) still runs");
    }
}

#[test]
fn submit_dry_run_prints_both_batch_scripts_with_the_pipelines_resources() {
    let f = fixture();
    let dir = scratch("slurm-dry-run");
    let out = dir.join("out");
    let o = proood_ok(&[
        "slurm",
        "submit",
        "--data",
        f.data.to_str().unwrap(),
        "--model",
        f.model.to_str().unwrap(),
        "--sequences",
        "00,07",
        "--out",
        out.to_str().unwrap(),
        "--shards",
        "2",
        "--partition",
        "gpu",
        "--dry-run",
        "--",
        "--replicas",
        "score=2",
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in [
        "#SBATCH --array=0-1",
        // Every stage replica's threads: decode 2, depth, lift, refine, backbone, 2 x score, metrics.
        "#SBATCH --cpus-per-task=9",
        "#SBATCH --partition=gpu",
        "--shard \"${SLURM_ARRAY_TASK_ID}/2\" --resume",
        "--replicas score=2",
        "#SBATCH --job-name=proood-merge",
        &format!(" merge {}", out.display()),
    ] {
        assert!(text.contains(needle), "no {needle:?} in\n{text}");
    }
    assert!(!text.contains("--gres"), "no GPU stage: {text}");
    assert!(!out.exists(), "a dry run queues and writes nothing");
    // A run that cannot resolve is refused before anything is queued.
    let o = proood(&[
        "slurm",
        "submit",
        "--data",
        "/no/such/data",
        "--out",
        out.to_str().unwrap(),
        "--shards",
        "2",
        "--dry-run",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/such/data"));
}
