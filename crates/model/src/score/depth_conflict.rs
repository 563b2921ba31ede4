//! The depth-conflict rule (a product addition, not the paper's method): a voxel the SSC head
//! predicts empty, although the depth map puts several points in it and it stands just above
//! the ground the head predicts in its column, is scored as occupied.
//!
//! EchoOOD gives every predicted-empty voxel the grid minimum (Eq. 19 and the released code), so
//! an object the network misses can never light up, however clearly the depth map sees it. On
//! the synthetic benchmark those are mostly the low anomalies near the camera: their label
//! voxels share the 0.4 m feature voxels of the road under them. The rule hands such voxels to
//! the scores with their best non-empty class (the empty logit set just below it), so EchoOOD
//! judges their features like any other occupied voxel's. The predictions written out are the
//! network's own; only the scores see the rule.
//!
//! "Just above the ground": 1 to `max_height` metres (in whole voxels) over the highest voxel of
//! the column predicted as a ground class (road, parking, sidewalk, other-ground, terrain).
//! Depth points on a facade, in a tree or in free space far above the ground are left alone:
//! those are the depth map's noise more often than a missed object.

use tch::{Kind, Tensor};

use crate::error::{Result, input_error, shape_error};

/// The SemanticKITTI training ids of the ground classes: road, parking, sidewalk,
/// other-ground, terrain.
pub const SEMANTIC_KITTI_GROUND: [i64; 5] = [9, 10, 11, 12, 17];

/// Gap by which the empty logit of a conflicting voxel is set below its best non-empty logit.
const EMPTY_GAP: f64 = 1e-3;

/// The rule's settings (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthConflict {
    /// Depth points a voxel must hold; 0 turns the rule off.
    pub min_points: u8,
    /// Highest voxel above the column's top ground voxel that the rule takes, in voxels (>= 1).
    pub max_voxels: i64,
    /// Class ids that count as ground.
    pub ground_classes: Vec<i64>,
}

impl DepthConflict {
    /// Whether the rule changes anything.
    pub fn is_on(&self) -> bool {
        self.min_points > 0 && self.max_voxels > 0
    }

    /// Whether `height_m` (the rule's highest voxel above the ground, metres) reaches at least
    /// one voxel of `voxel_size` metres: what every caller that takes the height checks.
    pub fn height_is_valid(height_m: f64, voxel_size: f64) -> bool {
        height_m.is_finite() && height_m >= voxel_size - 1e-6
    }
}

/// The voxels the rule takes (bool [X, Y, Z]): predicted empty in `pred` (the predicted
/// classes, int64 [X, Y, Z], [`super::predicted_classes`] of the logits), at least `min_points`
/// in `hits` (points per voxel, uint8 [X, Y, Z]) and 1 to `max_voxels` voxels above the highest
/// predicted ground voxel of their column.
pub fn conflicting_voxels(pred: &Tensor, hits: &Tensor, rule: &DepthConflict) -> Result<Tensor> {
    let s = pred.size();
    if s.len() != 3 {
        return Err(shape_error("predicted classes", "[X, Y, Z]", s));
    }
    if hits.size() != s {
        return Err(shape_error(
            "label_hits",
            format!("{s:?} (the logits' grid)"),
            hits.size(),
        ));
    }
    if hits.kind() != Kind::Uint8 {
        return Err(input_error(
            "label_hits",
            format!("uint8 points per voxel expected, got {:?}", hits.kind()),
        ));
    }
    let device = pred.device();
    let hits = hits.to_device(device);
    if !rule.is_on() {
        return Ok(Tensor::zeros(&s, (Kind::Bool, device)));
    }
    let mut ground = Tensor::zeros(&s, (Kind::Bool, device));
    for &c in &rule.ground_classes {
        ground = ground.logical_or(&pred.eq(c));
    }
    let z = Tensor::arange(s[2], (Kind::Int64, device)).view([1, 1, s[2]]);
    // The highest ground voxel of each column, -1 where the column has none.
    let top = z
        .where_self(&ground, &Tensor::from(-1i64).to_device(device))
        .amax([2], true);
    let above = &z - &top;
    Ok(pred
        .eq(0)
        .logical_and(&hits.ge(i64::from(rule.min_points)))
        .logical_and(&top.ge(0))
        .logical_and(&above.ge(1))
        .logical_and(&above.le(rule.max_voxels)))
}

/// `logits` [K, X, Y, Z] with the empty logit of every voxel of [`conflicting_voxels`] set
/// just below that voxel's best non-empty logit, so that its arg-max is that class; the other
/// voxels unchanged. `pred` are the logits' predicted classes ([`super::predicted_classes`]),
/// which the caller holds anyway. Returns the logits for the scores and the number of voxels
/// changed.
pub fn occupy_depth_conflicts(
    logits: &Tensor,
    pred: &Tensor,
    hits: &Tensor,
    rule: &DepthConflict,
) -> Result<(Tensor, i64)> {
    let s = logits.size();
    if s.len() != 4 || s[0] < 2 {
        return Err(shape_error("logits", "[K, X, Y, Z] with K >= 2", s));
    }
    if pred.size() != s[1..] {
        return Err(shape_error(
            "predicted classes",
            format!("{:?} (the logits' grid)", &s[1..]),
            pred.size(),
        ));
    }
    let mask = conflicting_voxels(pred, hits, rule)?;
    let n = mask.sum(Kind::Int64).int64_value(&[]);
    if n == 0 {
        return Ok((logits.shallow_clone(), 0));
    }
    let k = logits.size()[0];
    let best_occupied = logits.narrow(0, 1, k - 1).amax([0], false);
    let empty = (best_occupied - EMPTY_GAP).where_self(&mask, &logits.get(0));
    Ok((
        Tensor::cat(&[empty.unsqueeze(0), logits.narrow(0, 1, k - 1)], 0),
        n,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::score::predicted_classes;
    use tch::Device;

    const ROAD: i64 = 9;
    const CAR: i64 = 1;

    /// Logits [K = 20, 1, 2, 6] whose arg-max is `pred` (column-major over z), the best
    /// non-empty class of every empty voxel being `CAR` at 2.0 against empty at 5.0.
    fn logits_of(pred: &[[i64; 6]; 2]) -> Tensor {
        let mut v = vec![0f32; 20 * 12];
        for (y, col) in pred.iter().enumerate() {
            for (z, &c) in col.iter().enumerate() {
                let i = y * 6 + z;
                v[CAR as usize * 12 + i] = 2.0;
                v[c as usize * 12 + i] = 5.0;
            }
        }
        Tensor::from_slice(&v).view([20, 1, 2, 6])
    }

    fn rule(points: u8, max_voxels: i64) -> DepthConflict {
        DepthConflict {
            min_points: points,
            max_voxels,
            ground_classes: SEMANTIC_KITTI_GROUND.to_vec(),
        }
    }

    fn flags(t: &Tensor) -> Vec<bool> {
        Vec::<bool>::try_from(&t.view([-1])).unwrap()
    }

    #[test]
    fn only_hit_empty_voxels_just_above_the_top_ground_voxel_are_taken() {
        // Column 0: road at z 0 and 1 (the top ground voxel is z 1), empty above.
        // Column 1: no ground at all.
        let logits = logits_of(&[[ROAD, ROAD, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]]);
        let hits = Tensor::from_slice(&[9u8, 9, 9, 4, 9, 9, 9, 9, 9, 9, 9, 9]).view([1, 2, 6]);
        let m = conflicting_voxels(&predicted_classes(&logits), &hits, &rule(5, 2)).unwrap();
        // z 2 (1 above, 9 points): taken; z 3 (2 above, 4 points): too few; z 4 (3 above): too
        // high; road voxels are not empty; column 1 has no ground.
        assert_eq!(
            flags(&m),
            [
                false, false, true, false, false, false, false, false, false, false, false, false
            ]
        );
        let m = conflicting_voxels(&predicted_classes(&logits), &hits, &rule(4, 3)).unwrap();
        assert_eq!(flags(&m)[..6], [false, false, true, true, true, false]);
    }

    #[test]
    fn an_occupied_voxel_between_ground_and_hit_does_not_move_the_ground() {
        // Road at z 0, a car at z 1, empty z 2: the highest ground voxel is z 0, so z 2 is 2 above.
        let logits = logits_of(&[[ROAD, CAR, 0, 0, 0, 0], [0; 6]]);
        let hits = Tensor::full([1, 2, 6], 20, (Kind::Uint8, Device::Cpu));
        assert_eq!(
            flags(&conflicting_voxels(&predicted_classes(&logits), &hits, &rule(1, 1)).unwrap())
                [..6],
            [false; 6]
        );
        assert_eq!(
            flags(&conflicting_voxels(&predicted_classes(&logits), &hits, &rule(1, 2)).unwrap())
                [..6],
            [false, false, true, false, false, false]
        );
    }

    #[test]
    fn taken_voxels_get_their_best_occupied_class_and_nothing_else_changes() {
        let logits = logits_of(&[[ROAD, 0, 0, 0, 0, 0], [ROAD, 0, 0, 0, 0, 0]]);
        let hits = Tensor::from_slice(&[0u8, 7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]).view([1, 2, 6]);
        let (l, n) =
            occupy_depth_conflicts(&logits, &predicted_classes(&logits), &hits, &rule(5, 4))
                .unwrap();
        assert_eq!(n, 1);
        let pred = Vec::<i64>::try_from(&l.argmax(0, false).view([-1])).unwrap();
        assert_eq!(pred[..6], [ROAD, CAR, 0, 0, 0, 0]);
        assert_eq!(pred[6..], [ROAD, 0, 0, 0, 0, 0]);
        let diff = (&l - &logits).abs().view([20, -1]);
        let changed = Vec::<f32>::try_from(&diff.sum_dim_intlist(0, false, Kind::Float)).unwrap();
        assert!(
            changed
                .iter()
                .enumerate()
                .all(|(i, &d)| (i == 1) == (d > 0.0)),
            "{changed:?}"
        );
        // Only the empty logit moved, to just below the car's 2.0.
        assert!((l.double_value(&[0, 0, 0, 1]) - (2.0 - EMPTY_GAP)).abs() < 1e-6);
    }

    #[test]
    fn off_changes_nothing() {
        let logits = logits_of(&[[ROAD, 0, 0, 0, 0, 0], [0; 6]]);
        let hits = Tensor::full([1, 2, 6], 255, (Kind::Uint8, Device::Cpu));
        for r in [rule(0, 4), rule(5, 0)] {
            let (l, n) =
                occupy_depth_conflicts(&logits, &predicted_classes(&logits), &hits, &r).unwrap();
            assert_eq!(n, 0);
            assert!(l.equal(&logits));
        }
    }

    #[test]
    fn hits_or_predictions_of_another_grid_or_kind_are_refused_by_name() {
        let logits = logits_of(&[[ROAD, 0, 0, 0, 0, 0], [0; 6]]);
        let e = conflicting_voxels(
            &predicted_classes(&logits),
            &Tensor::zeros([1, 2, 5], (Kind::Uint8, Device::Cpu)),
            &rule(5, 4),
        )
        .unwrap_err();
        assert!(e.to_string().contains("label_hits"), "{e}");
        let e = conflicting_voxels(
            &predicted_classes(&logits),
            &Tensor::zeros([1, 2, 6], (Kind::Float, Device::Cpu)),
            &rule(5, 4),
        )
        .unwrap_err();
        assert!(e.to_string().contains("uint8"), "{e}");
        // Predicted classes of another grid than the logits' are refused too.
        let hits = Tensor::zeros([1, 2, 6], (Kind::Uint8, Device::Cpu));
        let e = occupy_depth_conflicts(
            &logits,
            &Tensor::zeros([1, 2, 5], (Kind::Int64, Device::Cpu)),
            &hits,
            &rule(5, 4),
        )
        .unwrap_err();
        assert!(e.to_string().contains("predicted classes"), "{e}");
    }
}
