#!/usr/bin/env python3
"""Run the plain-PyTorch reference of the released ProOOD-SGN on one frame.

  run_reference.py --checkpoint CKPT.pth --image IMG.png|IMG.npy
                   (--depth DEPTH.npy | --points FRAME.bin) --calib calib.txt
                   --variant small|full [--dataset semkitti|kitti360] --out OUT_DIR
                   [--tail-tie-break stable|torch] [--heads none|aux|all] [--skip-large]

Inputs: image uint8 RGB (PNG or .npy [H, W, 3]); either a depth map (float32 [H, W], metres,
back-projected here with the released pseudo-LiDAR arithmetic) or a released point file
(float32 [x, y, z, 1] per point); a KITTI calib.txt (P0..P3, Tr). For kitti360,
`--calib released-kitti360` uses the loader's hard-coded matrices.

Outputs in OUT_DIR (.npy, batch axis dropped) and manifest.json (name -> shape, dtype, what):
  ssc_logits [K, X, Y, Z] f32, echo_ood [X, Y, Z] f32, pred [X, Y, Z] u8 = argmax(logits),
  and the intermediates listed in MANIFEST_DOC.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import network as net            # noqa: E402
import pseudo_lidar as pl        # noqa: E402
import synthetic_frame as sf     # noqa: E402
from make_checkpoint import validate_state_dict  # noqa: E402

# name -> (what it is, layout); written in this order; "large" ones are skipped by --skip-large
MANIFEST_DOC = {
    "ssc_logits": ("SSC logits after LayerNorm + Linear", "[K, X, Y, Z]"),
    "echo_ood": ("fused EchoOOD score as released", "[X, Y, Z]"),
    "pred": ("argmax over K of ssc_logits (first index on ties)", "[X, Y, Z]"),
    "pred_softmax": ("argmax of softmax(ssc_logits), used by the prototype cues", "[X, Y, Z]"),
    "echo_global": ("global prototype cue, min-max normalised", "[X, Y, Z]"),
    "echo_local_proto": ("local prototype cue, per-class min-max", "[X, Y, Z]"),
    "echo_local_logit": ("local logit cue, min-max normalised", "[X, Y, Z]"),
    "image": ("normalised, cropped image", "[3, H, W]"),
    "layer3": ("ResNet-50 layer3 output", "[1024, h, w]"),
    "img_feat": ("FPN output (stride 16)", "[128, h, w]"),
    "vt_pixel": ("projected pixel (u, v) of each half-grid voxel centre", "[Nh, 2]"),
    "vt_fov": ("voxel centre inside the crop with positive depth", "[Nh]"),
    "vt_gather": ("flat index (v//16)*w + u//16 into img_feat, h*w = zeros", "[Nh]"),
    "x3d_view": ("view-transformed features", "[128, Xh, Yh, Zh]"),
    "x3d_bottleneck": ("after the 3x3x3 bottleneck conv", "[128, Xh, Yh, Zh]"),
    "points": ("pseudo-LiDAR points fed to the depth branch", "[N, 3]"),
    "pts_voxels": ("point-grid voxels holding points, lexicographic (x, y, z)", "[V, 3]"),
    "pts_voxel_feats": ("per-voxel mean of the point MLP output", "[V, 16]"),
    "pts_soft_occ": ("sigmoid occupancy of the sparse stage, 0 off the sites", "[X, Y, Z]"),
    "pts_bev_1_2": ("2-D U-Net output, channels = half-grid z", "[16, Xh, Yh]"),
    "occ_logit": ("depth-branch occupancy logit (seed = > 0)", "[Xh, Yh, Zh]"),
    "occ_guidance": ("8-channel guidance feature concatenated before SDB", "[8, Xh, Yh, Zh]"),
    "seed_mask": ("seed voxels", "[Xh, Yh, Zh]"),
    "sgb_out": ("SGB output at the seeds, seeds in ascending flat index order", "[S, 128]"),
    "vox_after_sgb": ("SGB at seeds, prior MLP elsewhere", "[128, Xh, Yh, Zh]"),
    "aux_occ_logit": ("GroupNorm auxiliary head (feeds PGSI only)", "[K, Xh, Yh, Zh]"),
    "tail_indices": ("flat half-grid indices picked by tail mining, rank order", "[k]"),
    "vox_after_tail": ("after PGSI (no-op as released) and tail mining", "[128, Xh, Yh, Zh]"),
    "sdb_out": ("SDB output", "[64, Xh, Yh, Zh]"),
    "feats_full": ("x2 trilinear (align_corners) upsampling, header input", "[64, X, Y, Z]"),
    "occ_header_logit": ("occupancy header (training only; --heads all)", "[Xh, Yh, Zh]"),
    "sem_logit_seeds": ("sparse semantic header at the seeds (--heads all)", "[S, K]"),
}
LARGE = {"feats_full", "layer3"}


def load_checkpoint(path: str):
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
        raise SystemExit(f"{path}: cannot read checkpoint: {e}")
    if not isinstance(ck, dict) or "state_dict" not in ck:
        raise SystemExit(f"{path}: not an mmcv checkpoint (no 'state_dict')")
    sd = ck["state_dict"]
    key = "pts_bbox_head.ssc_header.mlp_head.1.weight"
    if key not in sd:
        raise SystemExit(f"{path}: missing key {key}")
    n_classes = int(sd[key].shape[0])
    if n_classes not in (19, 20):
        raise SystemExit(f"{path}: {n_classes} classes; the released models have 20 or 19")
    problems = validate_state_dict(sd, n_classes)
    if problems:
        raise SystemExit(f"{path}: strict load failed ({len(problems)} problems): " +
                         "; ".join(problems[:8]))
    a = sd["pts_bbox_head.input_prototype_module.prototypes"]
    b = sd["pts_bbox_head.tail_voxel_selector.prototype_module.prototypes"]
    if not torch.equal(a, b):
        print("warning: the two copies of the shared input prototype module differ; the "
              "tail selector's copy is used (it is the one the released loading leaves)",
              file=sys.stderr)
    return sd, n_classes, ck.get("meta", {})


def main(argv=None):
    ap = argparse.ArgumentParser(description="released ProOOD-SGN reference forward")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--image", required=True)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--depth")
    g.add_argument("--points", help="released point file (.bin, float32 x 4 per point)")
    ap.add_argument("--calib", required=True, help="calib.txt or 'released-kitti360'")
    ap.add_argument("--variant", choices=("small", "full"), default="small")
    ap.add_argument("--dataset", choices=("semkitti", "kitti360"),
                    help="default: from the checkpoint's class count")
    ap.add_argument("--out", required=True)
    ap.add_argument("--tail-tie-break", choices=("stable", "torch"), default="stable")
    ap.add_argument("--heads", choices=("none", "aux", "all"), default="aux")
    ap.add_argument("--skip-large", action="store_true", help="do not write feats_full, layer3")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    t0 = time.time()
    sd, n_classes, meta = load_checkpoint(a.checkpoint)
    dataset = a.dataset or ("semkitti" if n_classes == 20 else "kitti360")
    cfg = net.variant(f"{a.variant}-{dataset}", a.tail_tie_break)
    if cfg.n_classes != n_classes:
        raise SystemExit(f"checkpoint has {n_classes} classes, {dataset} needs {cfg.n_classes}")
    rgb = sf.read_image(a.image)
    if a.calib == "released-kitti360":
        calib = pl.kitti360_released_calib()
    else:
        calib = pl.read_calib(a.calib)
    if a.points:
        pts = pl.read_point_file(a.points)
    else:
        depth = np.load(a.depth)
        if depth.dtype != np.float32:
            raise SystemExit(f"{a.depth}: depth must be float32, got {depth.dtype}")
        if a.calib == "released-kitti360":
            pts = pl.depth_to_points_kitti360(depth)
        else:
            pts = pl.depth_to_points_kitti(depth, calib)
    t_in = time.time()
    trace = net.forward(sd, cfg, rgb, pts, calib["P2"], calib["Tr"], heads=a.heads)
    t_fw = time.time()

    os.makedirs(a.out, exist_ok=True)
    manifest = {"files": {}, "config": {
        "variant": cfg.name, "dataset": cfg.dataset, "n_classes": cfg.n_classes,
        "image_hw": cfg.image_hw, "label_grid": cfg.label_grid, "half_grid": cfg.half_grid,
        "point_range": cfg.point_range, "tail_tie_break": cfg.tail_tie_break,
        "tail_ratio": cfg.tail_ratio, "tail_class_ids": cfg.tail_class_ids, "heads": a.heads,
        "checkpoint": os.path.abspath(a.checkpoint), "image": os.path.abspath(a.image),
        "depth": a.depth and os.path.abspath(a.depth), "points_file": a.points,
        "calib": a.calib, "seeded_stand_in": bool(meta.get("seeded_stand_in", False)),
        "pgsi_applied": bool(trace["pgsi_applied"]),
    }}
    for name, (what, layout) in MANIFEST_DOC.items():
        if name not in trace or (a.skip_large and name in LARGE):
            continue
        arr = trace[name]
        arr = arr.numpy() if isinstance(arr, torch.Tensor) else np.asarray(arr)
        if name == "pred":
            arr = arr.astype(np.uint8)
        elif name == "pred_softmax":
            arr = arr.astype(np.uint8)
        elif arr.dtype == np.int64 and name in ("pts_voxels",):
            arr = arr.astype(np.int32)
        np.save(os.path.join(a.out, name + ".npy"), np.ascontiguousarray(arr))
        manifest["files"][name] = {"file": name + ".npy", "shape": list(arr.shape),
                                   "dtype": str(arr.dtype), "layout": layout, "what": what}
    seeds = int(trace["seed_mask"].sum())
    manifest["summary"] = {
        "seeds": seeds, "points": int(trace["points"].shape[0]),
        "tail_picked": int(trace["tail_indices"].numel()) if "tail_indices" in trace else 0,
        "empty_share": float((trace["pred"] == 0).float().mean()),
        "seconds_inputs": round(t_in - t0, 3), "seconds_forward": round(t_fw - t_in, 3),
    }
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    print(f"{cfg.name}: {manifest['summary']['points']} points, {seeds} seeds, "
          f"load+inputs {t_in - t0:.1f} s, forward {t_fw - t_in:.1f} s, "
          f"write {time.time() - t_fw:.1f} s -> {a.out}")


if __name__ == "__main__":
    main()
