//! `bench.json` and `bench.md`: the machine, the load before and after, and per section its
//! figures (value, baseline, ratio, goal) and notes. The JSON schema is versioned
//! (`schema = "proood-bench/1"`) so tools and tests can check it.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, io};
use crate::stats::{Better, Figure};

/// Schema id written into every `bench.json`.
pub const SCHEMA: &str = "proood-bench/1";

/// The machine a run measured on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// `model name` of /proc/cpuinfo.
    pub cpu: String,
    /// Logical CPUs the process may use.
    pub cpus: usize,
    /// MemTotal of /proc/meminfo, GiB.
    pub memory_gib: f64,
    /// Free bytes of /dev/shm at the start (0 when absent).
    pub dev_shm_free_gib: f64,
}

impl Machine {
    /// Reads the machine's description from /proc (fields left empty or 0 when absent).
    pub fn detect() -> Machine {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find_map(|l| {
                l.strip_prefix("model name")
                    .and_then(|r| r.split_once(':'))
                    .map(|(_, v)| v.trim().to_owned())
            })
            .unwrap_or_default();
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
        let kib = meminfo
            .lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .unwrap_or(0.0);
        Machine {
            cpu,
            cpus: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            memory_gib: kib / (1u64 << 20) as f64,
            dev_shm_free_gib: crate::sys::free_bytes("/dev/shm")
                .map_or(0.0, |b| b as f64 / (1u64 << 30) as f64),
        }
    }
}

/// One section (`transport`, `pipeline`, ...).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Section {
    /// Section name as given on the command line.
    pub name: String,
    /// One line on what it measures and against what.
    pub title: String,
    /// The figures.
    pub figures: Vec<Figure>,
    /// Settings, checks and what limits the figures.
    pub notes: Vec<String>,
    /// Extra machine-readable values (e.g. the metrics of both implementations).
    pub extra: serde_json::Value,
    /// Seconds the section took.
    pub elapsed_s: f64,
    /// 1-minute load average before and after the section.
    pub load: [f64; 2],
}

impl Section {
    /// An empty section.
    pub fn new(name: &str, title: &str) -> Section {
        Section {
            name: name.to_owned(),
            title: title.to_owned(),
            figures: Vec::new(),
            notes: Vec::new(),
            extra: serde_json::Value::Null,
            elapsed_s: 0.0,
            load: [0.0; 2],
        }
    }

    /// Adds a figure (a `None` from [`Figure::new`] becomes a note that it was not measurable).
    pub fn push(&mut self, name: &str, figure: Option<Figure>) {
        match figure {
            Some(f) => self.figures.push(f),
            None => self.notes.push(format!("{name}: no finite measurement")),
        }
    }
}

/// A whole `proood bench` run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// proood version.
    pub version: String,
    /// Seconds since the Unix epoch at the start.
    pub started_unix_s: u64,
    /// Whether `--quick` sizes were used (checks that the machinery works, not figures).
    pub quick: bool,
    /// The machine.
    pub machine: Machine,
    /// /proc/loadavg (1, 5, 15 min) before the first section.
    pub load_before: [f64; 3],
    /// The same after the last section.
    pub load_after: [f64; 3],
    /// The sections run, in order.
    pub sections: Vec<Section>,
}

impl BenchReport {
    /// The Markdown rendering (one table per section).
    pub fn to_markdown(&self) -> String {
        let l = |a: [f64; 3]| format!("{:.2} {:.2} {:.2}", a[0], a[1], a[2]);
        let mut s = format!(
            "# proood bench{}\n\nMachine: {} ({} CPUs, {:.1} GiB RAM, {:.1} GiB free /dev/shm). Load average before {}, after {}.\n\
             Each value is min / median / max over repetitions; ratio = value / baseline (baseline measured in the same run).\n",
            if self.quick {
                " (--quick: machinery check, not figures)"
            } else {
                ""
            },
            self.machine.cpu,
            self.machine.cpus,
            self.machine.memory_gib,
            self.machine.dev_shm_free_gib,
            l(self.load_before),
            l(self.load_after)
        );
        for sec in &self.sections {
            let _ = write!(
                s,
                "\n## {}\n\n{} ({:.1} s; load {:.2} -> {:.2})\n\n| figure | value (min / median / max) | baseline | baseline value | ratio (min / median / max) | goal |\n|---|---|---|---|---|---|\n",
                sec.name, sec.title, sec.elapsed_s, sec.load[0], sec.load[1]
            );
            for f in &sec.figures {
                let v = |x: &crate::stats::Summary| {
                    format!("{} / {} / {}", num(x.min), num(x.median), num(x.max))
                };
                let arrow = match f.better {
                    Better::Higher => "higher is better",
                    Better::Lower => "lower is better",
                };
                let (bn, bv, r) = match &f.baseline {
                    Some(b) => (
                        b.name.clone(),
                        format!("{} {}", num(b.value.median), f.unit),
                        v(&b.ratio),
                    ),
                    None => ("-".into(), "-".into(), "-".into()),
                };
                let goal = match &f.goal {
                    Some(g) => format!("{} ({})", g.text, if g.met { "met" } else { "NOT met" }),
                    None => "-".into(),
                };
                let _ = writeln!(
                    s,
                    "| {} | {} {} ({arrow}, n={}) | {bn} | {bv} | {r} | {goal} |",
                    f.name,
                    v(&f.value),
                    f.unit,
                    f.value.n
                );
            }
            for n in &sec.notes {
                let _ = writeln!(s, "\n- {n}");
            }
        }
        s
    }

    /// Writes `bench.json` and `bench.md` into `dir` (created when missing).
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let json =
            serde_json::to_string_pretty(self).map_err(|e| crate::error::BenchError::Json {
                path: dir.join("bench.json"),
                field: "(whole report)".into(),
                problem: e.to_string(),
            })?;
        let j = dir.join("bench.json");
        std::fs::write(&j, json).map_err(io(&j))?;
        let m = dir.join("bench.md");
        std::fs::write(&m, self.to_markdown()).map_err(io(&m))?;
        Ok(())
    }
}

/// A number with 3 significant digits (plain notation for ordinary magnitudes).
fn num(x: f64) -> String {
    let a = x.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 {
        format!("{x:.0}")
    } else if a >= 100.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else if a >= 0.001 {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}
