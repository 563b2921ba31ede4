//! The SSC head at the label grid in one pass over its voxels, for float32 features on the
//! CPU (rayon over the label grid's X slabs): the trilinear upsampling of the refined
//! features (`align_corners = true`, libtorch's source indices and weights), the head's
//! optional LayerNorm and its Linear, the depth-hit term and the arg-max of the logits.
//!
//! It replaces a chain of whole-grid libtorch ops (the upsampling, a matrix product over a
//! transposed operand, a strided reduction over the classes for the arg-max), each of which
//! streams the grid through memory again. The interpolation is separable (along X, then Y,
//! then Z, each a blend of two neighbours), where libtorch blends the eight corners at once:
//! the same values but for the order of the float32 operations (within about 1e-6 relative).
//! The result does not depend on the number of threads or on the instruction set (AVX2 is
//! used where the CPU has it, with the same operations in the same order).

use rayon::prelude::*;

use crate::layers::HEAD_NORM_EPS;

/// The head's parameters as float32 slices.
pub(crate) struct HeadWeights<'a> {
    /// Linear weight [K, C].
    pub weight: &'a [f32],
    /// Linear bias [K].
    pub bias: &'a [f32],
    /// LayerNorm weight and bias over the channels, [C] each (eps `HEAD_NORM_EPS`).
    pub norm: Option<(&'a [f32], &'a [f32])>,
    /// w_hit [K], added where a voxel has a depth hit.
    pub hit_weight: Option<&'a [f32]>,
}

/// The grids of one call.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grids {
    /// Feature grid [x, y, z].
    pub feature: [usize; 3],
    /// Label grid [X, Y, Z].
    pub label: [usize; 3],
    /// C.
    pub channels: usize,
    /// K.
    pub classes: usize,
}

/// Where the outputs go: rows [N, C] (the upsampled features, one row a voxel), class-major
/// logits [K, N] and the arg-max [N], N = X * Y * Z in C order.
pub(crate) struct Outputs<'a> {
    pub rows: &'a mut [f32],
    pub logits: &'a mut [f32],
    pub classes: &'a mut [i64],
}

/// One axis of the upsampling: for every output index the two source indices and weights.
struct Axis {
    taps: Vec<(usize, usize, f32, f32)>,
}

impl Axis {
    /// libtorch's `align_corners = true` rule: source position o (I - 1) / (O - 1) in float32,
    /// its floor and the next index (the last one stays), weights 1 - lambda and lambda.
    fn new(input: usize, output: usize) -> Axis {
        let scale = if output > 1 {
            (input - 1) as f32 / (output - 1) as f32
        } else {
            0.0
        };
        let taps = (0..output)
            .map(|o| {
                let real = scale * o as f32;
                let i0 = (real.floor() as usize).min(input - 1);
                let lambda = (real - i0 as f32).clamp(0.0, 1.0);
                let i1 = i0 + usize::from(i0 + 1 < input);
                (i0, i1, 1.0 - lambda, lambda)
            })
            .collect();
        Axis { taps }
    }
}

/// `out = a x + b y`, elementwise.
#[inline(always)]
fn blend(out: &mut [f32], a: f32, x: &[f32], b: f32, y: &[f32]) {
    for ((o, x), y) in out.iter_mut().zip(x).zip(y) {
        *o = a * x + b * y;
    }
}

/// A raw pointer to the logits, written by every slab at its own disjoint columns.
#[derive(Clone, Copy)]
struct LogitsPtr(*mut f32);
// SAFETY: every task writes only the columns of its own slab (see `slab`).
unsafe impl Send for LogitsPtr {}
unsafe impl Sync for LogitsPtr {}

impl LogitsPtr {
    /// `len` values from `offset`.
    ///
    /// # Safety
    ///
    /// In bounds, and no other live slice overlaps them.
    unsafe fn slice<'a>(self, offset: usize, len: usize) -> &'a mut [f32] {
        // SAFETY: upheld by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(offset), len) }
    }
}

/// Runs the head over the whole label grid. `features` is the feature grid in channels-last
/// order [x, y, z, C]; `hits` is 0 or 1 a label voxel [N] (the head's depth-hit input).
/// Returns whether a logit was NaN (the arg-max then follows no rule; the caller takes
/// libtorch's).
pub(crate) fn label_grid_head(
    features: &[f32],
    hits: Option<&[u8]>,
    head: &HeadWeights<'_>,
    grids: Grids,
    out: Outputs<'_>,
) -> bool {
    let [xl, yl, zl] = grids.label;
    let slab = yl * zl;
    let n = xl * slab;
    let (c, k) = (grids.channels, grids.classes);
    assert_eq!(features.len(), grids.feature.iter().product::<usize>() * c);
    assert_eq!(out.rows.len(), n * c);
    assert_eq!(out.logits.len(), n * k);
    assert_eq!(out.classes.len(), n);
    assert_eq!(head.weight.len(), k * c);
    let axes = [
        Axis::new(grids.feature[0], xl),
        Axis::new(grids.feature[1], yl),
        Axis::new(grids.feature[2], zl),
    ];
    let logits = LogitsPtr(out.logits.as_mut_ptr());
    let inputs = Inputs {
        features,
        hits,
        head,
        grids,
        axes: &axes,
    };
    out.rows
        .par_chunks_mut(slab * c)
        .zip(out.classes.par_chunks_mut(slab))
        .enumerate()
        .map(|(xi, (rows, classes))| {
            // SAFETY: slab xi writes columns xi * slab .. (xi + 1) * slab of every class row
            // of the [K, N] logits, which no other slab touches; the buffer outlives the
            // parallel loop (it is borrowed mutably by `out` for this whole function).
            let logits: Vec<&mut [f32]> = (0..k)
                .map(|class| unsafe { logits.slice(class * n + xi * slab, slab) })
                .collect();
            let out = SlabOut {
                rows,
                logits,
                classes,
            };
            slab_dispatch(&inputs, xi, out)
        })
        .reduce(|| false, |a, b| a | b)
}

/// What every slab reads.
struct Inputs<'a> {
    features: &'a [f32],
    hits: Option<&'a [u8]>,
    head: &'a HeadWeights<'a>,
    grids: Grids,
    axes: &'a [Axis; 3],
}

/// Where one slab writes: its rows [S, C], its columns of every class row of the logits, its
/// arg-max [S].
struct SlabOut<'a> {
    rows: &'a mut [f32],
    logits: Vec<&'a mut [f32]>,
    classes: &'a mut [i64],
}

/// [`slab`] with AVX2 where the CPU has it.
fn slab_dispatch(inp: &Inputs<'_>, xi: usize, out: SlabOut<'_>) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { slab_avx2(inp, xi, out) };
    }
    slab(inp, xi, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn slab_avx2(inp: &Inputs<'_>, xi: usize, out: SlabOut<'_>) -> bool {
    slab(inp, xi, out)
}

/// One X slab of the label grid (Y * Z voxels): the upsampled rows, the logits' columns and
/// the arg-max (first maximum: ties to the lowest class). Returns whether a logit was NaN.
#[inline(always)]
fn slab(inp: &Inputs<'_>, xi: usize, out: SlabOut<'_>) -> bool {
    let Inputs {
        features,
        hits,
        head,
        grids,
        axes,
    } = *inp;
    let SlabOut {
        rows,
        mut logits,
        classes,
    } = out;
    let [_, yf, zf] = grids.feature;
    let [_, yl, zl] = grids.label;
    let c = grids.channels;
    let s = yl * zl;
    let hits = hits.map(|h| &h[xi * s..(xi + 1) * s]);
    let plane = yf * zf * c;
    // Along X: the feature plane at this slab's position, [y, z, C].
    let (x0, x1, a, b) = axes[0].taps[xi];
    let mut px = vec![0f32; plane];
    blend(
        &mut px,
        a,
        &features[x0 * plane..(x0 + 1) * plane],
        b,
        &features[x1 * plane..(x1 + 1) * plane],
    );
    // Along Y, then Z, into the rows; the head's input, channel-major [C, S], beside them.
    let line = zf * c;
    let mut py = vec![0f32; line];
    // Rows of the head's input padded past a multiple of 4 KiB, so that the C streams the
    // scatter below writes do not alias in the L1 cache.
    let stride = s + 16;
    let mut input = vec![0f32; c * stride];
    let mut normed = vec![0f32; c];
    for (yi, &(y0, y1, a, b)) in axes[1].taps.iter().enumerate() {
        blend(
            &mut py,
            a,
            &px[y0 * line..(y0 + 1) * line],
            b,
            &px[y1 * line..(y1 + 1) * line],
        );
        for (zi, &(z0, z1, a, b)) in axes[2].taps.iter().enumerate() {
            let v = yi * zl + zi;
            let row = &mut rows[v * c..(v + 1) * c];
            blend(
                row,
                a,
                &py[z0 * c..(z0 + 1) * c],
                b,
                &py[z1 * c..(z1 + 1) * c],
            );
            let x: &[f32] = match head.norm {
                Some((gamma, beta)) => {
                    layer_norm(row, gamma, beta, &mut normed);
                    &normed
                }
                None => row,
            };
            for (ch, &value) in x.iter().enumerate() {
                input[ch * stride + v] = value;
            }
        }
    }
    // The Linear, one class row at a time over the slab's voxels; the arg-max beside.
    let mut best = vec![0f32; s];
    let mut nan = false;
    for (class, out) in logits.iter_mut().enumerate() {
        out.fill(head.bias[class]);
        for ch in 0..c {
            let w = head.weight[class * c + ch];
            for (o, x) in out.iter_mut().zip(&input[ch * stride..ch * stride + s]) {
                *o += w * x;
            }
        }
        if let (Some(hw), Some(hits)) = (head.hit_weight, hits) {
            let w = hw[class];
            for (o, &h) in out.iter_mut().zip(hits) {
                *o += w * f32::from(h);
            }
        }
        if class == 0 {
            best.copy_from_slice(out);
            classes.fill(0);
        } else {
            let cl = class as i64;
            for ((v, bst), arg) in out.iter().zip(best.iter_mut()).zip(classes.iter_mut()) {
                let gt = *v > *bst;
                *bst = if gt { *v } else { *bst };
                *arg = if gt { cl } else { *arg };
            }
        }
        nan |= out.iter().any(|v| v.is_nan());
    }
    nan
}

/// LayerNorm over one row (biased variance, eps `HEAD_NORM_EPS`, as torch's `layer_norm`).
#[inline(always)]
fn layer_norm(x: &[f32], gamma: &[f32], beta: &[f32], out: &mut [f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let rstd = 1.0 / (var + HEAD_NORM_EPS as f32).sqrt();
    for (((o, v), g), b) in out.iter_mut().zip(x).zip(gamma).zip(beta) {
        *o = (v - mean) * rstd * g + b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same bytes on one thread as on the default pool, and the interpolation's corners:
    /// at align_corners the grid's first and last voxels are the feature grid's.
    #[test]
    fn outputs_do_not_depend_on_the_thread_count() {
        let grids = Grids {
            feature: [3, 4, 2],
            label: [8, 7, 5],
            channels: 3,
            classes: 4,
        };
        let features: Vec<f32> = (0..3 * 4 * 2 * 3)
            .map(|i| ((i * 37) % 11) as f32 - 5.0)
            .collect();
        let weight: Vec<f32> = (0..12).map(|i| (i as f32 - 6.0) / 7.0).collect();
        let bias = [0.1f32, -0.2, 0.3, 0.0];
        let head = HeadWeights {
            weight: &weight,
            bias: &bias,
            norm: None,
            hit_weight: None,
        };
        let n = 8 * 7 * 5;
        let run = || {
            let (mut rows, mut logits, mut classes) =
                (vec![0f32; n * 3], vec![0f32; n * 4], vec![0i64; n]);
            let nan = label_grid_head(
                &features,
                None,
                &head,
                grids,
                Outputs {
                    rows: &mut rows,
                    logits: &mut logits,
                    classes: &mut classes,
                },
            );
            assert!(!nan);
            (rows, logits, classes)
        };
        let (many, one) = crate::thread_check::on_pool_and_one_thread(run);
        let bits = crate::thread_check::bits;
        assert_eq!(bits(&one.0), bits(&many.0));
        assert_eq!(bits(&one.1), bits(&many.1));
        assert_eq!(one.2, many.2);
        assert_eq!(&many.0[..3], &features[..3]);
        assert_eq!(&many.0[(n - 1) * 3..], &features[features.len() - 3..]);
    }
}
