//! End-to-end test of `proood bench`: `proood bench transport metrics --quick`
//! runs the real binary (two-process iceoryx2 transport through `proood bench-child`, the
//! metrics accumulator against the straightforward global-sort evaluation) and writes
//! `bench.json` + `bench.md`. Checked: the schema (every figure with samples, a consistent
//! min <= median <= max, a baseline and its ratio), and that the metrics of both
//! implementations agree within 1e-9 (correctness, not speed: no timing is asserted).

use std::process::Command;

fn summary_ok(v: &serde_json::Value, what: &str) {
    let (min, med, max) = (v["min"].as_f64(), v["median"].as_f64(), v["max"].as_f64());
    let (Some(min), Some(med), Some(max)) = (min, med, max) else {
        panic!("{what}: summary {v}")
    };
    assert!(
        min <= med && med <= max && min.is_finite() && max.is_finite(),
        "{what}: {v}"
    );
    assert!(v["n"].as_u64().unwrap_or(0) >= 1, "{what}: {v}");
}

#[test]
fn bench_transport_and_metrics_quick() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = Command::new(env!("CARGO_BIN_EXE_proood"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "transport", "metrics", "--quick", "--out"])
        .arg(dir.path())
        .output()
        .expect("spawn proood");
    assert!(
        out.status.success(),
        "proood bench failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.path().join("bench.json")).expect("bench.json");
    let v: serde_json::Value = serde_json::from_str(&text).expect("bench.json is JSON");
    assert_eq!(v["schema"], "proood-bench/1");
    assert_eq!(v["quick"], true);
    assert_eq!(v["load_before"].as_array().map(Vec::len), Some(3));
    assert!(v["machine"]["cpus"].as_u64().unwrap_or(0) >= 1);
    let sections = v["sections"].as_array().expect("sections");
    let names: Vec<&str> = sections.iter().filter_map(|s| s["name"].as_str()).collect();
    assert_eq!(names, ["transport", "metrics"]);
    for s in sections {
        let figures = s["figures"].as_array().expect("figures");
        assert!(!figures.is_empty(), "section {} has no figures", s["name"]);
        for f in figures {
            let name = f["name"].as_str().expect("figure name");
            assert!(!f["unit"].as_str().unwrap_or("").is_empty(), "{name}: unit");
            assert!(
                matches!(f["better"].as_str(), Some("higher" | "lower")),
                "{name}: better"
            );
            let samples = f["samples"].as_array().expect("samples");
            assert_eq!(
                samples.len() as u64,
                f["value"]["n"].as_u64().unwrap_or(0),
                "{name}"
            );
            summary_ok(&f["value"], name);
            let b = &f["baseline"];
            assert!(
                b["name"].is_string(),
                "{name}: every figure of these sections has a baseline"
            );
            summary_ok(&b["value"], name);
            summary_ok(&b["ratio"], name);
            assert!(f["value"]["median"].as_f64().unwrap() > 0.0, "{name}");
        }
    }
    // Transport: 1 and 16 MiB at --quick, throughput and latency each.
    let t = &sections[0]["figures"];
    for mib in [1, 16] {
        for kind in ["throughput", "latency"] {
            let want = format!("shm 2 processes, {mib} MiB: {kind}");
            assert!(
                t.as_array()
                    .unwrap()
                    .iter()
                    .any(|f| f["name"] == want.as_str()),
                "missing {want}"
            );
        }
    }
    // Metrics: both implementations' values, equal within the tolerance.
    let m = &sections[1]["extra"];
    assert_eq!(m["tolerance"].as_f64(), Some(1e-9));
    let (ours, reference) = (&m["proood"], &m["reference"]);
    let close = |what: &str, a: &serde_json::Value, b: &serde_json::Value| {
        let (a, b) = (
            a.as_f64().unwrap_or_else(|| panic!("{what}: {a}")),
            b.as_f64().unwrap_or_else(|| panic!("{what}: {b}")),
        );
        assert!((a - b).abs() <= 1e-9, "{what}: {a} vs {b}");
        assert!((0.0..=2.0).contains(&a), "{what}: {a}");
    };
    close("AuROC", &ours["auroc"], &reference["auroc"]);
    for r in ["0.8", "1.0", "1.2"] {
        close(
            &format!("released {r}"),
            &ours["auprc_r_released"][r],
            &reference["auprc_r_released"][r],
        );
        close(
            &format!("standard {r}"),
            &ours["auprc_r_standard"][r],
            &reference["auprc_r_standard"][r],
        );
    }
    let md = std::fs::read_to_string(dir.path().join("bench.md")).expect("bench.md");
    assert!(
        md.contains("## transport") && md.contains("## metrics") && md.contains("| figure |"),
        "{md}"
    );
}
