//! Accuracy and speed of the depth stage's stereo source on a sequence that also has
//! precomputed (for the synthetic set: ground-truth) depth maps:
//! `cargo run --release -p proood-stage-depth --example stereo_eval -- DATA SEQ [FRAMES] [THREADS]`
//! (FRAMES `START..END`, default every frame; THREADS default 2).
//!
//! Every frame goes through [`StereoDepth::depth`], the function the depth stage and
//! `proood depth` call, with the default nearest depth; its seconds include decoding the
//! right image's PNG (the left image is decoded beforehand, as the decode stage does), and
//! its CPU seconds (all threads) say what it costs on a machine others share. Per
//! band of reference depth: the reference pixels, the share of them with a stereo depth,
//! and over those pixels abs-rel (mean |z - z*| / z*), RMSE and the share within 1.25 x
//! (max(z / z*, z* / z) < 1.25). Reference depths of 0 or beyond 80 m are not counted.

use std::time::Instant;

use proood_config::resolved::DEFAULT_MIN_DEPTH;
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_stage_depth::{LeftImage, StereoDepth};

/// User + system CPU seconds of this process (all threads) from `/proc/self/stat`, in
/// clock ticks of 10 ms; 0 where the file cannot be read (not Linux).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let Some((_, rest)) = stat.rsplit_once(')') else {
        return 0.0;
    };
    // After the command's ')': state is field 3, utime and stime are fields 14 and 15.
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (tick(11) + tick(12)) / 100.0
}

/// Upper edges of the distance bands, metres (the last band ends at the matcher's 80 m).
const BANDS: [f32; 4] = [10.0, 20.0, 40.0, 80.0];

/// Sums over the pixels of one band.
#[derive(Default, Clone, Copy)]
struct Band {
    reference: u64,
    matched: u64,
    abs_rel: f64,
    squared: f64,
    within: u64,
}

impl Band {
    fn add(&mut self, z: f32, truth: f32) {
        self.reference += 1;
        if z > 0.0 {
            let (z, t) = (f64::from(z), f64::from(truth));
            self.matched += 1;
            self.abs_rel += (z - t).abs() / t;
            self.squared += (z - t) * (z - t);
            self.within += u64::from((z / t).max(t / z) < 1.25);
        }
    }

    fn merge(&mut self, o: &Band) {
        self.reference += o.reference;
        self.matched += o.matched;
        self.abs_rel += o.abs_rel;
        self.squared += o.squared;
        self.within += o.within;
    }

    fn row(&self, name: &str) -> String {
        let m = self.matched.max(1) as f64;
        format!(
            "| {name} | {} | {:.1} % | {:.3} | {:.2} | {:.1} % |",
            self.reference,
            100.0 * self.matched as f64 / self.reference.max(1) as f64,
            self.abs_rel / m,
            (self.squared / m).sqrt(),
            100.0 * self.within as f64 / m
        )
    }
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: stereo_eval DATA SEQ [START..END] [THREADS]";
    let (Some(data), Some(seq)) = (args.first(), args.get(1)) else {
        return Err(usage.into());
    };
    let range = match args.get(2) {
        None => (None, None),
        Some(r) => proood_config::resolve::parse_range(r)
            .ok_or(format!("frames {r:?}: give START..END; {usage}"))?,
    };
    let threads: usize = args
        .get(3)
        .map_or(Ok(2), |t| t.parse())
        .map_err(|e| format!("threads: {e}; {usage}"))?;
    let root = std::path::Path::new(data);
    let dataset = if root.join("dataset.toml").is_file() {
        Dataset::from_file(&root.join("dataset.toml"))
    } else {
        Dataset::builtin("semantic-kitti")
    }
    .map_err(|e| e.to_string())?;
    let reader = SequenceReader::open(root, &dataset, seq).map_err(|e| e.to_string())?;
    let frames: Vec<u32> = reader
        .frames()
        .iter()
        .copied()
        .filter(|f| range.0.is_none_or(|a| *f >= a) && range.1.is_none_or(|b| *f < b))
        .collect();
    let mut stereo = StereoDepth::new(threads, DEFAULT_MIN_DEPTH)?;

    let mut bands = [Band::default(); BANDS.len()];
    let mut seconds = Vec::new();
    let mut cpu = 0.0;
    let mut size = (0, 0);
    for &f in &frames {
        let left = reader.image(f).map_err(|e| e.to_string())?;
        size = (left.width, left.height);
        let (started, cpu0) = (Instant::now(), cpu_seconds());
        let depth = stereo.depth(
            &reader,
            f,
            LeftImage::Interleaved(&left.data, left.width, left.height),
        )?;
        seconds.push(started.elapsed().as_secs_f64());
        cpu += cpu_seconds() - cpu0;
        let truth = reader.depth(f, size).map_err(|e| e.to_string())?.data;
        for (z, t) in depth.iter().zip(&truth) {
            if let Some(b) = BANDS.iter().position(|edge| *t > 0.0 && *t < *edge) {
                bands[b].add(*z, *t);
            }
        }
    }
    let Some(first) = seconds.first().copied() else {
        return Err(format!("sequence {seq}: no frame in the range"));
    };
    let mut warm = seconds[1.min(seconds.len() - 1)..].to_vec();
    warm.sort_by(f64::total_cmp);
    let mean = warm.iter().sum::<f64>() / warm.len() as f64;
    println!(
        "sequence {seq}, {} frames of {}x{}, {threads} threads: {:.3} s a frame (mean after the first; min {:.3}, median {:.3}, max {:.3}; first {first:.3}); {:.3} CPU s a frame",
        frames.len(),
        size.0,
        size.1,
        mean,
        warm[0],
        warm[warm.len() / 2],
        warm[warm.len() - 1],
        cpu / frames.len() as f64
    );
    println!(
        "\n| reference depth | pixels | with stereo depth | abs-rel | RMSE m | within 1.25 x |\n|---|---:|---:|---:|---:|---:|"
    );
    let mut all = Band::default();
    let mut low = 0.0;
    for (b, edge) in bands.iter().zip(BANDS) {
        println!("{}", b.row(&format!("{low:.0}-{edge:.0} m")));
        all.merge(b);
        low = edge;
    }
    println!("{}", all.row("0-80 m"));
    Ok(())
}
