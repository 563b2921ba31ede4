//! Validation of the inputs of the released network's sparse parts (the point stage's
//! occupied point-grid voxels, SGB's seeds). Coordinates: int64 `[N, 3]` (x, y, z), inside
//! the grid, strictly ascending in C order over (x, y, z), i.e. sorted lexicographically and
//! unique, as `torch.unique(dim=0)` and `nonzero` of a mask hand them over. Checking here, in
//! the caller's axis order and before any flip, lets the errors name the caller's values.
//! Features: float32 `[N, C]` on the part's device, row n = site n.

use tch::{Device, Kind, Tensor};

use crate::error::{Result, input_error, shape_error};

/// Checks `coords` (see the module docs) on `grid` [X, Y, Z] and returns them on `device`,
/// contiguous, with their flat keys `(x * Y + y) * Z + z` (both int64 `[N, 3]` / `[N]`).
/// `name` names the input in the errors; `what` says what a row is (e.g. "voxel", "seed").
pub(crate) fn sorted_unique_xyz(
    name: &str,
    what: &str,
    coords: &Tensor,
    grid: [i64; 3],
    device: Device,
) -> Result<(Tensor, Tensor)> {
    let size = coords.size();
    if size.len() != 2 || size[1] != 3 {
        return Err(shape_error(name, "[N, 3] int64 (x, y, z)", size));
    }
    if coords.kind() != Kind::Int64 {
        return Err(input_error(
            name,
            format!(
                "coordinates must be int64, found {:?} (floating-point coordinates are refused \
                 rather than rounded; convert integer kinds with .to_kind(Kind::Int64))",
                coords.kind()
            ),
        ));
    }
    let coords = coords.f_to_device(device)?.f_contiguous()?;
    let n = size[0];
    let [gx, gy, gz] = grid;
    if n > 0 {
        let lo = coords
            .f_amin(&[0_i64][..], false)?
            .f_to_device(Device::Cpu)?;
        let hi = coords
            .f_amax(&[0_i64][..], false)?
            .f_to_device(Device::Cpu)?;
        let lo: Vec<i64> = Vec::<i64>::try_from(&lo)?;
        let hi: Vec<i64> = Vec::<i64>::try_from(&hi)?;
        for a in 0..3 {
            if lo[a] < 0 || hi[a] >= grid[a] {
                let axis = ["x", "y", "z"][a];
                return Err(input_error(
                    name,
                    format!(
                        "{axis} ranges over {}..={} but the grid is {gx} x {gy} x {gz} \
                         (each {what} must lie in 0..{})",
                        lo[a], hi[a], grid[a]
                    ),
                ));
            }
        }
    }
    let keys = coords
        .f_select(1, 0)?
        .f_mul_scalar(gy)?
        .f_add(&coords.f_select(1, 1)?)?
        .f_mul_scalar(gz)?
        .f_add(&coords.f_select(1, 2)?)?;
    if n > 1 {
        let next = keys.f_narrow(0, 1, n - 1)?;
        let prev = keys.f_narrow(0, 0, n - 1)?;
        let bad = next.f_le_tensor(&prev)?;
        let first = bad.f_nonzero()?.f_to_device(Device::Cpu)?;
        if first.size()[0] > 0 {
            let i = first.f_int64_value(&[0, 0])?;
            let row = |r: i64| -> Result<Vec<i64>> {
                Ok(Vec::<i64>::try_from(
                    &coords.f_get(r)?.f_to_device(Device::Cpu)?,
                )?)
            };
            let (a, b) = (row(i)?, row(i + 1)?);
            let reason = if a == b {
                format!(
                    "duplicate {what} {a:?} at rows {i} and {} (each {what} must occur once)",
                    i + 1
                )
            } else {
                format!(
                    "rows {i} {a:?} and {} {b:?} are out of order: the {what}s must be sorted \
                     lexicographically in (x, y, z) (ascending flat index, z fastest)",
                    i + 1
                )
            };
            return Err(input_error(name, reason));
        }
    }
    Ok((coords, keys))
}

/// Checks that `features` is float32 `[rows, channels]` on `device`; `what` names a row.
pub(crate) fn site_features(
    name: &str,
    what: &str,
    features: &Tensor,
    rows: i64,
    channels: i64,
    device: Device,
) -> Result<()> {
    let size = features.size();
    if size.len() != 2 || size[0] != rows || size[1] != channels {
        return Err(shape_error(
            name,
            format!("[{rows}, {channels}] float (one row of {channels} channels per {what})"),
            size,
        ));
    }
    if !matches!(features.kind(), Kind::Float | Kind::BFloat16) {
        return Err(input_error(
            name,
            format!(
                "features must be float32 or bfloat16 (the released weights' kind), found {:?}",
                features.kind()
            ),
        ));
    }
    if features.device() != device {
        return Err(input_error(
            name,
            format!(
                "features are on {:?}, expected {device:?} (the part's device)",
                features.device()
            ),
        ));
    }
    Ok(())
}
