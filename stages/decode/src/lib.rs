//! Stage `decode`, the source of the pipeline: every frame of the run in order, with its
//! camera image, the projection P2 @ [Tr; 0 0 0 1] from the sequence's calibration, and its
//! ground truth when the dataset has it.
//!
//! PNG decoding (and ground-truth reading) runs on a pool of `stages.decode.threads` rayon
//! threads, `stages.decode.prefetch` frames ahead of the frame being sent; frames still leave
//! in order. The image is written once, straight into the loaned message, as C x H x W bytes
//! (the layout the model takes); the ground truth is copied once from the file's buffer.
//!
//! Out: `image` u8 [3, H, W], `image_from_velo` f64 [3, 4], `calib` f64 [3, 3, 4] (P0, P2,
//! Tr), `gt` u8 [X, Y, Z] (if present).

use std::collections::VecDeque;
use std::sync::Arc;

use crossbeam::channel::{Receiver, bounded};
use proood_config::edges::{CALIB, GT, IMAGE, IMAGE_FROM_VELO};
use proood_config::{ResolvedPipeline, StageName};
use proood_formats::calib::Calib;
use proood_formats::image::RgbImage;
use proood_formats::sequence::SequenceReader;
use proood_runtime::message::{DType, FrameMeta};
use proood_runtime::{Outgoing, Source, SourceStage, StageError};

/// The decode stage.
pub struct Decode {
    readers: Vec<Arc<SequenceReader>>,
    image_sizes: Vec<(u32, u32)>,
    grid: [usize; 3],
    todo: VecDeque<(usize, u32)>,
    prefetched: VecDeque<Prefetch>,
    prefetch: usize,
    pool: rayon::ThreadPool,
    position: Option<(u64, u64)>,
}

/// A frame being decoded on the pool.
struct Prefetch {
    sequence: usize,
    frame: u32,
    result: Receiver<Result<Decoded, String>>,
}

/// A decoded frame.
struct Decoded {
    image: RgbImage,
    gt: Option<Vec<u8>>,
    image_from_velo: [f64; 12],
    /// P0, P2, Tr row-major.
    calib: [f64; 36],
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

impl Decode {
    /// Opens every sequence of the run and starts the decoding pool.
    pub fn new(cfg: &ResolvedPipeline) -> Result<Decode, StageError> {
        let dataset = cfg.dataset().map_err(fatal)?;
        let mut readers = Vec::new();
        for s in &cfg.sequences {
            readers.push(Arc::new(
                SequenceReader::open(&cfg.dataset_root, &dataset, &s.name).map_err(fatal)?,
            ));
        }
        let settings = cfg.stage(StageName::Decode);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(settings.threads)
            .thread_name(|i| format!("decode-{i}"))
            .build()
            .map_err(fatal)?;
        let todo = cfg
            .sequences
            .iter()
            .enumerate()
            .flat_map(|(i, s)| s.todo.iter().map(move |&f| (i, f)))
            .collect();
        Ok(Decode {
            readers,
            image_sizes: cfg.sequences.iter().map(|s| s.image_size).collect(),
            grid: cfg.grid,
            todo,
            prefetched: VecDeque::new(),
            prefetch: settings.prefetch,
            pool,
            position: None,
        })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<SourceStage<Decode>, StageError> {
        Ok(SourceStage::new(
            Decode::new(cfg)?,
            cfg.edge_out(StageName::Decode).map_err(fatal)?.contract(),
        ))
    }

    /// Keeps `prefetch` frames decoding ahead.
    fn refill(&mut self) {
        while self.prefetched.len() < self.prefetch.max(1) {
            let Some((sequence, frame)) = self.todo.pop_front() else {
                return;
            };
            let (tx, rx) = bounded(1);
            let reader = Arc::clone(&self.readers[sequence]);
            self.pool.spawn(move || {
                let _ = tx.send(read_frame(&reader, frame));
            });
            self.prefetched.push_back(Prefetch {
                sequence,
                frame,
                result: rx,
            });
        }
    }
}

/// P2 @ [Tr; 0 0 0 1] of a sequence's calibration, row-major (the model's own product, so the
/// lift stage sees exactly what a single-process run computes).
fn image_from_velo(calib: &Calib) -> [f64; 12] {
    let rows = |m: &proood_formats::calib::Mat34| {
        [
            [m[0], m[1], m[2], m[3]],
            [m[4], m[5], m[6], m[7]],
            [m[8], m[9], m[10], m[11]],
        ]
    };
    let m = proood_model::ImageFromVelo::from_p_tr(rows(&calib.p[2]), rows(&calib.tr)).0;
    let mut out = [0.0; 12];
    for (i, v) in m.iter().flatten().enumerate() {
        out[i] = *v;
    }
    out
}

/// Reads one frame's files (on a pool thread).
fn read_frame(reader: &SequenceReader, frame: u32) -> Result<Decoded, String> {
    let image = reader.image(frame).map_err(|e| e.to_string())?;
    let gt = reader.gt(frame).map_err(|e| e.to_string())?;
    let c = reader.calib();
    let mut calib = [0.0; 36];
    for (i, m) in [&c.p[0], &c.p[2], &c.tr].into_iter().enumerate() {
        calib[12 * i..12 * (i + 1)].copy_from_slice(&m[..]);
    }
    Ok(Decoded {
        image,
        gt,
        image_from_velo: image_from_velo(c),
        calib,
    })
}

impl Source for Decode {
    fn name(&self) -> &str {
        "decode"
    }

    fn next(&mut self) -> Result<Option<(FrameMeta, Outgoing<'static>)>, StageError> {
        self.refill();
        let Some(next) = self.prefetched.pop_front() else {
            return Ok(None);
        };
        let (sequence, frame_no) = (next.sequence as u64, u64::from(next.frame));
        self.position = Some((sequence, frame_no));
        let d = next
            .result
            .recv()
            .map_err(|_| fatal("a decoding thread died"))?
            .map_err(failed)?;
        let (w, h) = (d.image.width, d.image.height);
        if (w, h) != self.image_sizes[next.sequence] {
            let (ew, eh) = self.image_sizes[next.sequence];
            return Err(failed(format!(
                "{}: image is {w}x{h}, but this sequence's images are {ew}x{eh} (its first frame)",
                self.readers[next.sequence]
                    .image_origin(next.frame)
                    .display()
            )));
        }
        let image = d.image;
        let mut out = Outgoing::new()
            .fill(
                IMAGE,
                DType::U8,
                &[3, u64::from(h), u64::from(w)],
                move |chw| {
                    // H x W x 3 (PNG order) -> 3 x H x W, written in place.
                    let plane = image.width as usize * image.height as usize;
                    for (p, rgb) in image.data.chunks_exact(3).enumerate() {
                        chw[p] = rgb[0];
                        chw[plane + p] = rgb[1];
                        chw[2 * plane + p] = rgb[2];
                    }
                    Ok(())
                },
            )
            .values(
                IMAGE_FROM_VELO,
                DType::F64,
                &[3, 4],
                d.image_from_velo.to_vec(),
            )
            .values(CALIB, DType::F64, &[3, 3, 4], d.calib.to_vec());
        if let Some(gt) = d.gt {
            let [x, y, z] = self.grid;
            if gt.len() != x * y * z {
                return Err(failed(format!(
                    "ground truth has {} voxels, the grid {x}x{y}x{z} has {}",
                    gt.len(),
                    x * y * z
                )));
            }
            out = out.values(GT, DType::U8, &[x as u64, y as u64, z as u64], gt);
        }
        Ok(Some((FrameMeta::frame(sequence, frame_no), out)))
    }

    fn position(&self) -> Option<(u64, u64)> {
        self.position
    }
}
