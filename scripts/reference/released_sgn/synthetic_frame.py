#!/usr/bin/env python3
"""Synthetic KITTI-layout frame for the released-network reference: a ground plane and a
few boxes ray-cast from camera 0, an image textured by surface, the depth map and a
calib.txt with P0..P3 and Tr (numbers of a real KITTI odometry calibration, scaled to the
image size). Writes image_2/<frame>.png, depth/<frame>.npy, calib.txt.

Also a minimal PNG codec (8-bit grey/RGB/RGBA, non-interlaced) so the project's numpy +
torch environment needs no imaging library.
"""
from __future__ import annotations

import argparse
import os
import struct
import zlib

import numpy as np

# KITTI odometry sequence 00 (public calibration); intrinsics are scaled with the image
KITTI_F, KITTI_CU, KITTI_CV = 718.856, 607.1928, 185.2157
KITTI_P2_TX, KITTI_P2_TY, KITTI_P2_TZ = 45.38225, -0.1130887, 0.003779761
KITTI_P3_TX = -337.2877
KITTI_TR = np.array([
    4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
    -7.210626507448e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
    9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
]).reshape(3, 4)
SIZES = {"full": (376, 1241), "full360": (376, 1408), "small": (100, 330)}


# ------------------------------------------------------------------------------- PNG codec

def write_png(path: str, img: np.ndarray) -> None:
    """uint8 [H, W, 3] or [H, W] -> PNG (filter 0 on every row)."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    h, w = img.shape[:2]
    ctype = 2 if img.ndim == 3 else 0
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, ctype, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))


def read_png(path: str) -> np.ndarray:
    """PNG -> uint8 [H, W, 3] RGB (grey is replicated, alpha dropped)."""
    try:  # use Pillow where it exists
        from PIL import Image
        return np.array(Image.open(path).convert("RGB"), dtype=np.uint8)
    except ImportError:
        pass
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if tag == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
    w, h, depth, ctype, _, _, interlace = hdr
    if depth != 8 or interlace != 0 or ctype not in (0, 2, 4, 6):
        raise ValueError(f"{path}: only 8-bit non-interlaced grey/RGB(A) PNG is supported")
    ch = {0: 1, 2: 3, 4: 2, 6: 4}[ctype]
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8)
    stride = w * ch
    raw = raw.reshape(h, stride + 1)
    out = np.zeros((h, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for r in range(h):
        ft, line = raw[r, 0], raw[r, 1:].astype(np.int32)
        if ft == 0:
            cur = line
        elif ft == 1:
            cur = np.cumsum(line.reshape(w, ch), axis=0).reshape(-1) & 255
        elif ft == 2:
            cur = (line + prev) & 255
        else:
            ln, pv = line.tolist(), prev.tolist()
            cl = [0] * stride
            for i in range(stride):
                a = cl[i - ch] if i >= ch else 0
                b = pv[i]
                if ft == 3:
                    pred = (a + b) >> 1
                else:
                    c = pv[i - ch] if i >= ch else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cl[i] = (ln[i] + pred) & 255
            cur = np.array(cl, dtype=np.int32)
        out[r] = cur
        prev = cur
    img = out.astype(np.uint8).reshape(h, w, ch)
    if ch == 1 or ch == 2:
        img = np.repeat(img[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def read_image(path: str) -> np.ndarray:
    """.png or .npy (uint8 [H, W, 3] RGB) -> uint8 [H, W, 3]."""
    if path.endswith(".npy"):
        img = np.load(path)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"{path}: expected uint8 [H, W, 3], got {img.dtype} {img.shape}")
        return img
    return read_png(path)


# --------------------------------------------------------------------------- synthetic scene

def calibration(size: str):
    """P0..P3 (3x4) and Tr for an image of SIZES[size], intrinsics scaled from KITTI."""
    h, w = SIZES[size]
    s = w / 1241.0
    f, cu, cv = KITTI_F * s, KITTI_CU * s, KITTI_CV * (h / 376.0)
    K = np.array([[f, 0, cu], [0, f, cv], [0, 0, 1.0]])
    P = {}
    for name, t in (("P0", (0, 0, 0)), ("P1", (-386.1448 * s, 0, 0)),
                    ("P2", (KITTI_P2_TX * s, KITTI_P2_TY * s, KITTI_P2_TZ)),
                    ("P3", (KITTI_P3_TX * s, 2.369057 * s, 0.004915215))):
        m = np.zeros((3, 4))
        m[:, :3] = K
        m[:, 3] = t
        P[name] = m
    P["Tr"] = KITTI_TR.copy()
    return P


def write_calib(path: str, calib) -> None:
    with open(path, "w") as f:
        for k in ("P0", "P1", "P2", "P3", "Tr"):
            f.write(k + ": " + " ".join(f"{v:.12e}" for v in calib[k].reshape(-1)) + "\n")


def render(size: str, seed: int = 0):
    """Depth (float32 [H, W], metres along camera 0's optical axis, 0 = no return) and an
    RGB image (uint8) of a ground plane plus boxes."""
    rng = np.random.default_rng(seed)
    h, w = SIZES[size]
    cal = calibration(size)
    K = cal["P0"][:, :3]
    Tr = cal["Tr"]
    R, t = Tr[:, :3], Tr[:, 3]
    cam_centre_velo = -R.T @ t
    u, v = np.meshgrid(np.arange(w) + 0.0, np.arange(h) + 0.0)
    ray_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    ray = ray_cam @ R                                  # velodyne direction per unit depth
    big = size.startswith("full")
    far = 75.0 if big else 18.0
    depth = np.full((h, w), np.inf)
    surf = np.zeros((h, w), dtype=np.int32)
    # ground at z = -1.73 m in the velodyne frame
    with np.errstate(divide="ignore", invalid="ignore"):
        dg = (-1.73 - cam_centre_velo[2]) / ray[..., 2]
    ok = (dg > 0) & np.isfinite(dg)
    depth = np.where(ok, dg, depth)
    surf[ok] = 1
    # boxes (x0, x1, y0, y1, z0, z1) in velodyne metres
    scale = 1.0 if big else 0.25
    boxes = []
    for _ in range(10 if big else 6):
        cx = rng.uniform(4, 45) * scale + (1.0 if size == "small" else 0.0)
        cy = rng.uniform(-20, 20) * scale
        sx, sy, sz = rng.uniform(1.5, 6) * scale, rng.uniform(1, 4) * scale, rng.uniform(1.0, 4.5)
        boxes.append((cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2, -1.73, -1.73 + sz))
    for bi, (x0, x1, y0, y1, z0, z1) in enumerate(boxes):
        tmin = np.zeros((h, w))
        tmax = np.full((h, w), np.inf)
        for a, (lo, hi) in enumerate(((x0, x1), (y0, y1), (z0, z1))):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = (lo - cam_centre_velo[a]) / ray[..., a]
                tb = (hi - cam_centre_velo[a]) / ray[..., a]
            t0, t1 = np.minimum(ta, tb), np.maximum(ta, tb)
            t0 = np.nan_to_num(t0, nan=-np.inf)
            t1 = np.nan_to_num(t1, nan=np.inf)
            tmin, tmax = np.maximum(tmin, t0), np.minimum(tmax, t1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < depth)
        depth = np.where(hit, tmin, depth)
        surf[hit] = 2 + bi
    depth[depth > far] = np.inf
    # a far wall (x = const) under the top quarter of the image, so that only a band of
    # sky keeps depth 0
    x_wall = 0.9 * far
    with np.errstate(divide="ignore", invalid="ignore"):
        dw = (x_wall - cam_centre_velo[0]) / ray[..., 0]
    wall = (~np.isfinite(depth)) & (v >= 0.25 * h) & (dw > 0)
    depth = np.where(wall, dw, depth)
    surf[wall] = 1 + len(boxes) + 1
    sky = ~np.isfinite(depth)
    depth = np.where(sky, 0.0, depth).astype(np.float32)   # no return -> 0 (camera centre)
    surf[sky] = 0
    palette = rng.integers(30, 230, size=(3 + len(boxes), 3))
    palette[0] = (135, 175, 230)
    palette[1] = (110, 110, 110)
    img = palette[surf].astype(np.float64)
    img += rng.normal(0, 12, size=img.shape)
    img *= (1.0 - 0.3 * (v / h))[..., None]
    return depth, np.clip(img, 0, 255).astype(np.uint8), cal


def write_frame(out_dir: str, size: str = "small", seed: int = 0, frame: str = "000000"):
    depth, img, cal = render(size, seed)
    os.makedirs(os.path.join(out_dir, "image_2"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "depth"), exist_ok=True)
    write_png(os.path.join(out_dir, "image_2", frame + ".png"), img)
    np.save(os.path.join(out_dir, "depth", frame + ".npy"), depth)
    write_calib(os.path.join(out_dir, "calib.txt"), cal)
    return {"image": os.path.join(out_dir, "image_2", frame + ".png"),
            "depth": os.path.join(out_dir, "depth", frame + ".npy"),
            "calib": os.path.join(out_dir, "calib.txt")}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--size", choices=sorted(SIZES), default="small")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame", default="000000")
    a = ap.parse_args()
    paths = write_frame(a.out_dir, a.size, a.seed, a.frame)
    print("\n".join(f"{k}: {v}" for k, v in paths.items()))
