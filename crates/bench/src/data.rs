//! Deterministic synthetic inputs of the metrics benchmark: ground truth, predictions and OOD
//! scores of one full-size frame, with what makes the evaluation realistic: empty voxels
//! (55 %), classes, ignored voxels (255), planted OOD objects (id 20, plus a smaller one of
//! id 21 that AuROC counts positive and AuPRC_r negative), many tied scores (30 % of empty
//! voxels at exactly 0, half of them written as -0.0; the rest quantised to 1/4096).

/// splitmix64: a small, well-mixed deterministic generator.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in 0..n.
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }
}

/// One frame of metric inputs, C order over (x, y, z).
#[derive(Clone, Debug)]
pub struct MetricsFrame {
    /// Grid [X, Y, Z].
    pub dims: [usize; 3],
    /// Ground-truth training ids.
    pub gt: Vec<u8>,
    /// Predicted ids 0..classes-1.
    pub pred: Vec<u8>,
    /// OOD scores.
    pub scores: Vec<f32>,
}

/// A frame of `dims` with `classes` classes (ids 0..classes-1; classes <= 20), seeded.
pub fn metrics_frame(dims: [usize; 3], classes: u8, seed: u64) -> MetricsFrame {
    let n = dims[0] * dims[1] * dims[2];
    let mut rng = Rng::new(seed);
    let mut gt = vec![0u8; n];
    for g in gt.iter_mut() {
        let u = rng.below(100);
        *g = if u < 55 {
            0
        } else if u < 88 {
            1 + rng.below(u64::from(classes) - 1) as u8
        } else {
            255
        };
    }
    // Planted objects: four of id 20, one of id 21 (boxes clipped to the grid).
    let boxes = [
        (20u8, [8usize, 8, 4]),
        (20, [8, 8, 4]),
        (20, [6, 10, 3]),
        (20, [4, 4, 2]),
        (21, [4, 4, 2]),
    ];
    for (id, size) in boxes {
        let o: Vec<usize> = (0..3)
            .map(|a| rng.below(dims[a].saturating_sub(size[a]).max(1) as u64) as usize)
            .collect();
        for x in o[0]..(o[0] + size[0]).min(dims[0]) {
            for y in o[1]..(o[1] + size[1]).min(dims[1]) {
                for z in o[2]..(o[2] + size[2]).min(dims[2]) {
                    gt[(x * dims[1] + y) * dims[2] + z] = id;
                }
            }
        }
    }
    let mut pred = vec![0u8; n];
    let mut scores = vec![0f32; n];
    for i in 0..n {
        let g = gt[i];
        pred[i] = if g < classes && rng.below(10) < 7 {
            g
        } else {
            rng.below(u64::from(classes)) as u8
        };
        let u = rng.unit();
        let s = if g == 20 || g == 21 {
            0.4 + 0.6 * u
        } else {
            0.7 * u
        };
        scores[i] = if g == 0 && rng.below(10) < 3 {
            if rng.below(2) == 0 { -0.0 } else { 0.0 }
        } else {
            ((s * 4096.0).floor() / 4096.0) as f32
        };
    }
    MetricsFrame {
        dims,
        gt,
        pred,
        scores,
    }
}

/// Class probabilities [classes, N] (class-major) with the predicted class at 0.6 and the
/// rest shared equally, for the ECE part of the accumulator.
pub fn probs_for(pred: &[u8], classes: usize) -> Vec<f32> {
    let n = pred.len();
    let rest = 0.4 / (classes - 1) as f32;
    let mut p = vec![rest; classes * n];
    for (i, &c) in pred.iter().enumerate() {
        p[c as usize * n + i] = 0.6;
    }
    p
}
