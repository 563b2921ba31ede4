//! Generates a synthetic dataset from the command line, for trying the generator out:
//! `cargo run --release -p proood-synth --example synth -- OUT [FRAMES] [SEED] [WxH] [X,Y,Z] [SEQ,SEQ,..]`
//! (sequence 07 of the list, if present, gets anomalies).

use proood_synth::{SynthConfig, generate};
use std::path::PathBuf;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut cfg = SynthConfig {
        out: PathBuf::from(args.first().map_or("synthetic", String::as_str)),
        ..SynthConfig::default()
    };
    if let Some(f) = args.get(1).and_then(|s| s.parse().ok()) {
        cfg.frames = f;
    }
    if let Some(s) = args.get(2).and_then(|s| s.parse().ok()) {
        cfg.seed = s;
    }
    if let Some((w, h)) = args.get(3).and_then(|s| s.split_once('x')) {
        cfg.image = (w.parse().unwrap_or(1226), h.parse().unwrap_or(370));
    }
    if let Some(g) = args.get(4) {
        let d: Vec<usize> = g.split(',').filter_map(|x| x.parse().ok()).collect();
        if d.len() == 3 {
            cfg.grid = [d[0], d[1], d[2]];
        }
    }
    if let Some(seqs) = args.get(5) {
        cfg.sequences = seqs.split(',').map(str::to_owned).collect();
        cfg.ood_sequences = cfg
            .sequences
            .iter()
            .filter(|s| *s == "07")
            .cloned()
            .collect();
    }
    let t = std::time::Instant::now();
    match generate(&cfg, &|_, _, _| {}) {
        Ok(s) => {
            println!("{s}");
            println!(
                "{} in {:.2} s",
                cfg.out.display(),
                t.elapsed().as_secs_f64()
            );
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
