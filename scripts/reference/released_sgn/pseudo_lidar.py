#!/usr/bin/env python3
"""Pseudo-LiDAR as the released ProOOD preprocessing makes it, and the point-file layout.

Back-projection (released `preprocess/` scripts, read for facts):
  * every pixel (u, v) of the FULL depth map (no crop), zero depth included, row-major
    order (v outer, u inner);
  * camera-0 intrinsics from P0: x = (u - cu) d / fu + bx, y = (v - cv) d / fv + by, z = d
    with bx = P0[0,3] / -fu, by = P0[1,3] / -fv (both 0 for KITTI's P0), all in float64;
  * to the velodyne frame with the exact rigid inverse of Tr, [R^T | -R^T t], float64;
  * keep points with x >= 0 and height z < 80 (the height test, not a range test);
  * cast to float32.
  RELEASED QUIRK: zero-depth pixels all land on the camera centre (-R^T t), one voxel then
  holds every such point.
For KITTI-360 the released script uses a hard-coded camera-00 matrix and a hard-coded
camera-to-velodyne matrix (used directly, no inversion): `KITTI360_P`, `KITTI360_CAM2VELO`.

Point files (read by the released dataset loaders): raw little-endian float32, 4 values per
point [x, y, z, 1.0] (the 4th column is a constant 1 "intensity" pad), no header, one file
per frame `<frame>.bin`; the loaders reshape to [-1, 4] and keep the first three columns.
Folder layouts seen in the release:
  SemanticKITTI:   <root>/dataset/sequences_<depthmodel>_lidar/sequences/<seq>/<frame>.bin
  VAA-KITTI, STU:  <root>/sequences_<depthmodel>_lidar/sequences/<seq>/<frame>.bin
  KITTI-360:       <root>/<depthmodel>_pseudo_lidar/<seq>/<frame>.bin
with <depthmodel> "msnet3d" (stereo) or "sql" (monocular); depth maps are read from
.../sequences_<depthmodel>_depth/sequences/<seq>/<frame>.npy (float32 metres, image sized).
"""
from __future__ import annotations

import os
from typing import Dict

import numpy as np

MAX_HEIGHT = 80.0

KITTI360_P = np.array([
    552.554261, 0.0, 682.049453, 0.0,
    0.0, 552.554261, 238.769549, 0.0,
    0.0, 0.0, 1.0, 0.0,
]).reshape(3, 4)
KITTI360_CAM2VELO = np.array([
    0.04307104361, -0.08829286498, 0.995162929, 0.8043914418,
    -0.999004371, 0.007784614041, 0.04392796942, 0.2993489574,
    -0.01162548558, -0.9960641394, -0.08786966659, -0.1770225824,
]).reshape(3, 4)


def read_calib(path: str) -> Dict[str, np.ndarray]:
    """KITTI calib.txt: lines 'KEY: v1 v2 ...'; returns 3x4 float64 arrays for P0..P3, Tr
    (and whatever else parses as numbers)."""
    out: Dict[str, np.ndarray] = {}
    with open(path, "r") as f:
        for line in f:
            line = line.strip()
            if not line or ":" not in line:
                continue
            key, vals = line.split(":", 1)
            try:
                nums = np.array([float(t) for t in vals.split()], dtype=np.float64)
            except ValueError:
                continue
            out[key.strip()] = nums.reshape(3, 4) if nums.size == 12 else nums
    for k in ("P0", "P2", "Tr"):
        if k not in out:
            raise ValueError(f"{path}: calibration lacks {k}")
    return out


def kitti360_released_calib() -> Dict[str, np.ndarray]:
    """The calibration the released KITTI-360 loader uses whatever the sequence: P2 = the
    camera-00 matrix, Tr = inverse of the camera-to-velodyne matrix (3x4)."""
    c2v = np.vstack([KITTI360_CAM2VELO, [0, 0, 0, 1]])
    v2c = np.linalg.inv(c2v)[:3, :]
    return {"P0": KITTI360_P.copy(), "P2": KITTI360_P.copy(), "Tr": v2c}


def rigid_inverse(Tr: np.ndarray) -> np.ndarray:
    """[R | t] -> [R^T | -R^T t], 3x4 float64."""
    Tr = np.asarray(Tr, dtype=np.float64).reshape(3, 4)
    R, t = Tr[:, :3], Tr[:, 3]
    out = np.zeros((3, 4))
    out[:, :3] = R.T
    out[:, 3] = np.dot(-R.T, t)
    return out


def depth_to_points(depth: np.ndarray, P0: np.ndarray, cam_to_velo: np.ndarray,
                    max_height: float = MAX_HEIGHT) -> np.ndarray:
    """Back-project a full depth map [H, W] (float32 metres) to float32 [M, 3] velodyne
    points with the released arithmetic. cam_to_velo is 3x4 (rigid_inverse(Tr) for KITTI)."""
    if depth.ndim != 2:
        raise ValueError(f"depth must be [H, W], got {depth.shape}")
    P0 = np.asarray(P0, dtype=np.float64).reshape(3, 4)
    fu, fv, cu, cv = P0[0, 0], P0[1, 1], P0[0, 2], P0[1, 2]
    bx, by = P0[0, 3] / (-fu), P0[1, 3] / (-fv)
    rows, cols = depth.shape
    u = np.tile(np.arange(cols, dtype=np.float64), rows)
    v = np.repeat(np.arange(rows, dtype=np.float64), cols)
    d = depth.reshape(-1).astype(np.float64)
    cam = np.empty((d.size, 4))
    cam[:, 0] = ((u - cu) * d) / fu + bx
    cam[:, 1] = ((v - cv) * d) / fv + by
    cam[:, 2] = d
    cam[:, 3] = 1.0
    velo = np.dot(cam, np.asarray(cam_to_velo, dtype=np.float64).reshape(3, 4).T)
    keep = (velo[:, 0] >= 0) & (velo[:, 2] < max_height)
    return velo[keep].astype(np.float32)


def depth_to_points_kitti(depth: np.ndarray, calib: Dict[str, np.ndarray]) -> np.ndarray:
    """SemanticKITTI / VAA-KITTI / STU: P0 intrinsics, inverse of Tr."""
    return depth_to_points(depth, calib["P0"], rigid_inverse(calib["Tr"]))


def depth_to_points_kitti360(depth: np.ndarray) -> np.ndarray:
    """KITTI-360 as released: hard-coded camera matrix and camera-to-velodyne matrix."""
    return depth_to_points(depth, KITTI360_P, KITTI360_CAM2VELO)


def write_point_file(path: str, points: np.ndarray) -> None:
    """Write [M, 3] points in the released layout: float32 [x, y, z, 1] per point."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    out = np.concatenate([pts, np.ones((pts.shape[0], 1), np.float32)], axis=1)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    out.astype("<f4").tofile(path)


def read_point_file(path: str) -> np.ndarray:
    """Read a released point file: [M, 3] float32 (the constant 4th column is dropped)."""
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % 4:
        raise ValueError(f"{path}: {raw.size} float32 values is not a multiple of 4")
    return np.ascontiguousarray(raw.reshape(-1, 4)[:, :3])


def released_point_path(root: str, layout: str, seq: str, frame: str,
                        depthmodel: str = "msnet3d") -> str:
    """Where the released loaders look for a frame's point file (layout: semkitti,
    vaa-kitti, kitti360)."""
    if layout == "semkitti":
        return os.path.join(root, "dataset", f"sequences_{depthmodel}_lidar", "sequences", seq,
                            frame + ".bin")
    if layout == "vaa-kitti":
        return os.path.join(root, f"sequences_{depthmodel}_lidar", "sequences", seq, frame + ".bin")
    if layout == "kitti360":
        return os.path.join(root, f"{depthmodel}_pseudo_lidar", seq, frame + ".bin")
    raise ValueError(f"unknown layout {layout!r}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="depth .npy -> released pseudo-LiDAR .bin")
    ap.add_argument("depth")
    ap.add_argument("out")
    ap.add_argument("--calib", help="KITTI calib.txt (omit with --kitti360)")
    ap.add_argument("--kitti360", action="store_true", help="use the released KITTI-360 constants")
    a = ap.parse_args()
    dm = np.load(a.depth)
    pts = depth_to_points_kitti360(dm) if a.kitti360 else depth_to_points_kitti(dm, read_calib(a.calib))
    write_point_file(a.out, pts)
    print(f"{pts.shape[0]} points -> {a.out}")
