//! Label grids for training: validation of SSC labels and their downsampling to the feature
//! grid (for the auxiliary occupancy loss and L_tail, which live on the coarse grid).
//!
//! Downsampling generalises the SSC code bases' 1:2 rule (REFERENCE.md section 1) to any
//! integer factor per axis: if more than 95 % of a block is 0 or 255 the result is 0 or 255,
//! whichever is more frequent (ties -> 0); otherwise the most frequent label among 1..K-1
//! (ties -> the smallest id).

use tch::{Kind, Tensor};

use crate::error::{Result, input_error, shape_error};

/// The ignore label.
pub const IGNORE: i64 = 255;

/// Checks shape and values (0..K-1 or 255) and returns int64 labels on `device`.
pub fn prepare_labels(
    labels: &Tensor,
    grid: [i64; 3],
    classes: i64,
    device: tch::Device,
) -> Result<Tensor> {
    if labels.size() != grid {
        return Err(shape_error(
            "labels",
            format!("{grid:?} (the label grid)"),
            labels.size(),
        ));
    }
    let y = match labels.kind() {
        Kind::Int64 | Kind::Int | Kind::Int16 | Kind::Int8 | Kind::Uint8 => {
            labels.to_device(device).to_kind(Kind::Int64)
        }
        Kind::Float | Kind::Double => {
            // The released preprocessing stores labels as float32: accept integral values.
            let f = labels.to_device(device).to_kind(Kind::Double);
            let bad = f.ne_tensor(&f.round()).any().int64_value(&[]) != 0;
            if bad {
                return Err(input_error(
                    "labels",
                    "float labels must hold integral class ids",
                ));
            }
            f.to_kind(Kind::Int64)
        }
        k => {
            return Err(input_error(
                "labels",
                format!("dtype {k:?} unsupported; pass integer class ids"),
            ));
        }
    };
    let bad = y
        .lt(0)
        .logical_or(&y.ge(classes).logical_and(&y.ne(IGNORE)));
    let n_bad = bad.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
    if n_bad > 0 {
        let first = y.masked_select(&bad).get(0).int64_value(&[]);
        return Err(input_error(
            "labels",
            format!(
                "{n_bad} voxels hold ids outside 0..{} and {IGNORE} (first: {first}); map OOD ids (20..254) to 255 for training",
                classes - 1
            ),
        ));
    }
    Ok(y)
}

/// Downsamples int64 labels [X, Y, Z] by `factor` per axis (see the module doc).
pub fn downsample_labels(labels: &Tensor, factor: [i64; 3], classes: i64) -> Tensor {
    if factor == [1, 1, 1] {
        return labels.shallow_clone();
    }
    let s = labels.size();
    let (bx, by, bz) = (s[0] / factor[0], s[1] / factor[1], s[2] / factor[2]);
    let dev = labels.device();
    // Blocks: [bx, fx, by, fy, bz, fz] -> [bx, by, bz, fx*fy*fz].
    let blocks = labels
        .reshape([bx, factor[0], by, factor[1], bz, factor[2]])
        .permute([0, 2, 4, 1, 3, 5])
        .reshape([bx * by * bz, -1]);
    let per = blocks.size()[1];
    let nb = bx * by * bz;
    // Bin id: 0..K-1 for classes, K for 255.
    let bins = classes + 1;
    let bin = blocks.where_scalarother(&blocks.ne(IGNORE), classes);
    let offs = Tensor::arange(nb, (Kind::Int64, dev)).unsqueeze(1) * bins;
    let flat = (bin + offs).view([-1]);
    let ones = Tensor::ones([nb * per], (Kind::Int64, dev));
    let counts = Tensor::zeros([nb * bins], (Kind::Int64, dev))
        .index_add(0, &flat, &ones)
        .view([nb, bins]);
    let empty = counts.select(1, 0);
    let ignore = counts.select(1, classes);
    let mostly_free = (&empty + &ignore)
        .to_kind(Kind::Double)
        .gt(0.95 * per as f64);
    let free_label = Tensor::full([nb], 0i64, (Kind::Int64, dev)).where_self(
        &empty.ge_tensor(&ignore),
        &Tensor::full([nb], IGNORE, (Kind::Int64, dev)),
    );
    let occupied = counts.narrow(1, 1, classes - 1).argmax(1, false) + 1;
    free_label
        .where_self(&mostly_free, &occupied)
        .view([bx, by, bz])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_rule_hand_worked() {
        // One 2x2x2 block per case, K = 5.
        let case = |vals: [i64; 8]| {
            let t = Tensor::from_slice(&vals).view([2, 2, 2]);
            downsample_labels(&t, [2, 2, 2], 5)
                .view([-1])
                .int64_value(&[0])
        };
        assert_eq!(case([0; 8]), 0);
        assert_eq!(case([255, 255, 255, 255, 255, 0, 0, 0]), 255);
        assert_eq!(case([255, 255, 255, 255, 0, 0, 0, 0]), 0); // tie -> 0
        assert_eq!(case([0, 0, 0, 0, 0, 0, 0, 3]), 3); // 7/8 free < 95 %
        assert_eq!(case([2, 3, 3, 2, 0, 0, 255, 4]), 2); // tie 2 vs 3 -> smallest
        assert_eq!(case([4, 4, 4, 1, 1, 0, 0, 0]), 4);
    }

    #[test]
    fn rejects_ood_labels() {
        let t = Tensor::from_slice(&[0i64, 1, 20, 255]).view([1, 2, 2]);
        let e = prepare_labels(&t, [1, 2, 2], 20, tch::Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("first: 20"), "{e}");
    }
}
