#!/usr/bin/env python3
"""Independent end-to-end reference of `proood eval`: reads a KITTI-layout ground-truth folder
and a prediction folder straight from the files with numpy, maps raw ids with the learning map
read from the dataset descriptor TOML (tomllib), and computes the metrics with the functions of
metrics_ref.py (numpy / scipy / scikit-learn). Used by tests/eval_cli.rs.

usage: eval_ref.py GT_DIR PRED_DIR DESCRIPTOR_TOML [DESCRIPTOR_DIR]
Prints {"ssc": ..., "ood": ..., "frames": n} as JSON.
"""

import glob
import os
import sys
import tomllib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numpy as np  # noqa: E402
import metrics_ref  # noqa: E402


def load_descriptor(path, builtin_dir):
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    parent = d.get("extends")
    if parent is None:
        return d
    parent_path = os.path.join(builtin_dir, parent + ".toml")
    base = load_descriptor(parent_path, builtin_dir)
    for key, value in d.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return base


def main():
    gt_dir, pred_dir, descriptor = sys.argv[1:4]
    builtin_dir = sys.argv[4] if len(sys.argv) > 4 else os.path.join(os.path.dirname(__file__), "..", "..", "datasets")
    d = load_descriptor(descriptor, builtin_dir)
    dims = tuple(d["grid"]["dims"])
    n = int(np.prod(dims))
    names = [c["name"] for c in d["classes"]]
    tail = [c["id"] for c in d["classes"] if c.get("tail")]
    k = len(names)
    lo, hi = d["ood"]["positive_range"]
    ood_id = d["ood"]["id"]
    lut = np.full(65536, 255, dtype=np.int64)
    for raw, train in d["labels"]["learning_map"]:
        lut[raw] = 255 if (train == 0 and raw != 0) else train
    for raw, train in d["labels"].get("extra_learning_map", []):
        lut[raw] = train
    gts, preds, scores = [], [], []
    for pred_file in sorted(glob.glob(os.path.join(pred_dir, "sequences", "*", "predictions", "*.label"))):
        seq = pred_file.split(os.sep)[-3]
        frame = os.path.basename(pred_file)[:-len(".label")]
        gt = np.load(os.path.join(gt_dir, "labels", seq, frame + "_1_1.npy")).astype(np.int64).ravel()
        pred = lut[np.fromfile(pred_file, dtype="<u2").astype(np.int64)]
        s = np.load(os.path.join(pred_dir, "sequences", seq, "ood", frame + ".npy")).astype(np.float32).ravel()
        assert gt.size == n and pred.size == n and s.size == n
        gts.append(gt.astype(np.uint8))
        preds.append(pred.astype(np.uint8))
        scores.append(s)
    radii = []
    for m in (0.8, 1.0, 1.2):
        r = max(1, int(np.floor(m / d["grid"]["voxel_size"] + 0.5)))
        radii.append(max(r, radii[-1] + 1) if radii else r)
    out = {
        "ssc": metrics_ref.ssc_metrics(gts, preds, k, names, tail, lo, hi),
        "ood": metrics_ref.ood_metrics(gts, scores, dims, ood_id, lo, hi, radii, d["grid"]["voxel_size"]),
        "frames": len(gts),
    }
    import json
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
