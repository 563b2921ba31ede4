#!/usr/bin/env python3
"""Independent reference implementation of the proood benchmark metrics (REFERENCE.md section 5).

Used by crates/metrics/tests: the Rust tests write cases as raw little-endian files plus a
`cases.json` manifest into a directory, run `python3 metrics_ref.py <dir>`, and compare the
JSON printed on stdout with what the Rust accumulators compute.

This is written from the definitions, with numpy / scipy / scikit-learn, sharing no code or
structure with the Rust crate:
  - SSC: one confusion matrix by np.bincount over all frames; GT 255 and GT OOD voxels
    (ood_range) left out; class IoU tp / (tp + fp + fn + 1e-5); geometry IoU tp / (tp + fp + fn).
  - AuROC: sklearn.metrics.roc_auc_score on the pooled undilated labels (OOD range positive,
    GT 255 dropped).
  - AuPRC_r: per frame, seeds = GT == ood_id dilated with scipy.ndimage.maximum_filter over a
    (2r+1)^3 cube (zero outside the grid); dilated voxels become positives where GT is 0 or
    255; evaluated voxels are label != 255; pooled over frames.
      standard: sklearn.metrics.average_precision_score;
      released: tie groups by np.unique, cumulative tp / fp from the highest score down,
                recall = tp / (2 * #seeds), np.trapezoid over the points (no point at recall 0).
  - ECE, ours: the released helper's first loop over np.linspace(0, 1, 16) bins, (lo, hi]
    masks, GT 255 and GT OOD voxels left out.
  - ECE, released protocol (tools/test_ece.py of the ProOOD repository, written again from
    its definition): every voxel but GT 255; bins by np.digitize(conf, edges[1:-1],
    right=True) clipped to 0..14; sem: max softmax vs argmax == GT; tail: the helper's
    ignore list (non-tail classes, 0, 255), so GT OOD voxels stay; geo: P(occupied) =
    sum softmax[1:] binned as is, accuracy = share of GT > 0 (GT OOD occupied).

Manifest: {"cases": [{"name", "dims": [X, Y, Z], "class_names": [...], "tail": [...],
           "ood_id", "ood_range": [lo, hi], "radii": [...], "voxel_size", "ece": bool,
           "frames": [{"gt": file, "pred": file, "scores": file, "probs": file or null}]}]}
gt / pred are uint8, scores and probs float32 little endian; probs laid out [K, X, Y, Z].
Output: {name: {"ssc": {...}, "ood": {...}, "ece": {...} or null, "ece_released": {...} or
null, "frames": n}}.
"""

import json
import os
import sys

try:
    import numpy as np
    from scipy import ndimage
    from sklearn.metrics import average_precision_score, roc_auc_score
except ImportError as e:  # a missing package is a test failure, with the fix
    sys.stderr.write(f"metrics_ref.py: {e}; install numpy, scipy and scikit-learn "
                     "(source scripts/env.sh sets PROOOD_PYTHON to a venv that has them)\n")
    sys.exit(2)


def load(directory, name, dtype, count):
    data = np.fromfile(os.path.join(directory, name), dtype=dtype)
    if data.size != count:
        raise SystemExit(f"{name}: {data.size} values, expected {count}")
    return data


def ssc_metrics(gts, preds, k, names, tail, lo, hi):
    cm = np.zeros((k, k), dtype=np.int64)
    for gt, pred in zip(gts, preds):
        keep = (gt != 255) & ~((gt >= lo) & (gt <= hi))
        g = gt[keep].astype(np.int64)
        p = pred[keep].astype(np.int64)
        cm += np.bincount(g * k + p, minlength=k * k).reshape(k, k)
    tp = np.diag(cm).astype(np.float64)
    fp = cm.sum(axis=0) - np.diag(cm)
    fn = cm.sum(axis=1) - np.diag(cm)
    iou = tp / (tp + fp + fn + 1e-5)
    occ_tp = cm[1:, 1:].sum()
    occ_fp = cm[0, 1:].sum()
    occ_fn = cm[1:, 0].sum()
    denom = occ_tp + occ_fp + occ_fn
    return {
        "iou": float(occ_tp / denom) if denom > 0 else 0.0,
        "miou": float(iou[1:].mean()),
        "tail_miou": float(np.mean([iou[t] for t in tail])) if tail else None,
        "per_class": {names[c]: float(iou[c]) for c in range(1, k)},
    }


def released_auprc(y, s, n_seeds):
    """Tie groups with np.unique; points after each whole group; trapezoid over recall."""
    if n_seeds == 0:
        return None
    values, inverse = np.unique(s, return_inverse=True)
    pos = np.bincount(inverse, weights=y.astype(np.float64), minlength=values.size)[::-1]
    neg = np.bincount(inverse, weights=(~y).astype(np.float64), minlength=values.size)[::-1]
    tp = np.cumsum(pos)
    fp = np.cumsum(neg)
    precision = tp / (tp + fp)
    recall = tp / (2.0 * n_seeds)
    trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 has only trapz
    return float(trapezoid(precision, recall))


def ood_metrics(gts, scores, dims, ood_id, lo, hi, radii, voxel_size):
    roc_y, roc_s = [], []
    pr_y = {r: [] for r in radii}
    pr_s = {r: [] for r in radii}
    n_seeds = 0
    for gt, s in zip(gts, scores):
        keep = gt != 255
        roc_y.append((gt[keep] >= lo) & (gt[keep] <= hi))
        roc_s.append(s[keep])
        grid = gt.reshape(dims)
        seeds = grid == ood_id
        n_seeds += int(seeds.sum())
        for r in radii:
            dil = ndimage.maximum_filter(seeds.astype(np.uint8), size=2 * r + 1, mode="constant", cval=0) > 0
            label = grid.copy()
            label[dil & ((grid == 0) | (grid == 255))] = ood_id
            label = label.ravel()
            ev = label != 255
            pr_y[r].append(label[ev] == ood_id)
            pr_s[r].append(s[ev])
    y = np.concatenate(roc_y)
    s = np.concatenate(roc_s)
    auroc = float(roc_auc_score(y, s)) if 0 < y.sum() < y.size else None
    released, standard, dilated = {}, {}, {}
    for r in radii:
        name = f"{r * voxel_size:.1f}"
        yr = np.concatenate(pr_y[r])
        sr = np.concatenate(pr_s[r])
        standard[name] = float(average_precision_score(yr, sr)) if yr.any() else None
        released[name] = released_auprc(yr, sr, n_seeds)
        dilated[name] = int(yr.sum())
    return {
        "auroc": auroc,
        "auprc_r_released": released,
        "auprc_r_standard": standard,
        "voxels": int(y.size),
        "positives": int(y.sum()),
        "seeds": n_seeds,
        "dilated_positives": dilated,
    }


def ece_value(conf, correct, n_bins=15):
    """The released helper: ECE = sum over (lo, hi] bins of |acc - conf| * (share of voxels)."""
    if conf.size == 0:
        return None
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    ece = 0.0
    for lo_e, hi_e in zip(edges[:-1], edges[1:]):
        in_bin = (conf > lo_e) & (conf <= hi_e)
        share = in_bin.mean()
        if share > 0:
            ece += abs(correct[in_bin].mean() - conf[in_bin].mean()) * share
    return float(ece)


def ece_metrics(gts, probs, k, tail, lo, hi):
    confs, corrects, tails, geo_confs, geo_corrects = [], [], [], [], []
    for gt, p in zip(gts, probs):
        p = p.reshape(k, -1)
        keep = (gt != 255) & ~((gt >= lo) & (gt <= hi))
        g = gt[keep]
        pk = p[:, keep]
        conf = pk.max(axis=0).astype(np.float64)
        pred = pk.argmax(axis=0)
        confs.append(conf)
        corrects.append((pred == g).astype(np.float64))
        tails.append(np.isin(g, tail))
        p_occ = np.clip(pk[1:].astype(np.float64).sum(axis=0), 0.0, 1.0)
        geo_confs.append(np.maximum(p_occ, 1.0 - p_occ))
        geo_corrects.append(((p_occ > 0.5) == (g != 0)).astype(np.float64))
    conf = np.concatenate(confs)
    correct = np.concatenate(corrects)
    is_tail = np.concatenate(tails)
    return {
        "sem": ece_value(conf, correct),
        "tail": ece_value(conf[is_tail], correct[is_tail]),
        "geo": ece_value(np.concatenate(geo_confs), np.concatenate(geo_corrects)),
    }


def released_ece(conf, acc_value, n_bins=15):
    """sum_m |B_m| * |mean(acc_value) - mean(conf)| over B_m / N, with the helper's binning."""
    if conf.size == 0:
        return None
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, n_bins - 1)
    total = 0.0
    for m in range(n_bins):
        in_bin = idx == m
        count = int(in_bin.sum())
        if count:
            total += count * abs(acc_value[in_bin].mean() - conf[in_bin].mean())
    return float(total / conf.size)


def ece_released_metrics(gts, probs, k, tail):
    confs, corrects, tails, occs, occupied = [], [], [], [], []
    for gt, p in zip(gts, probs):
        p = p.reshape(k, -1).astype(np.float64)
        keep = gt != 255
        g = gt[keep].astype(np.int64)
        pk = p[:, keep]
        confs.append(pk.max(axis=0))
        corrects.append((pk.argmax(axis=0) == g).astype(np.float64))
        # The helper's ignore list for the tail figure names the other classes, 0 and 255;
        # every id it does not name (the tail classes, the OOD ids) stays.
        others = [c for c in range(k) if c not in tail]
        tails.append(~np.isin(g, others))
        occs.append(pk[1:].sum(axis=0))
        occupied.append((g > 0).astype(np.float64))
    conf = np.concatenate(confs)
    correct = np.concatenate(corrects)
    is_tail = np.concatenate(tails)
    return {
        "sem": released_ece(conf, correct),
        "tail": released_ece(conf[is_tail], correct[is_tail]),
        "geo": released_ece(np.concatenate(occs), np.concatenate(occupied)),
    }


def run_case(directory, case):
    dims = tuple(case["dims"])
    n = int(np.prod(dims))
    k = len(case["class_names"])
    lo, hi = case["ood_range"]
    gts, preds, scores, probs = [], [], [], []
    for f in case["frames"]:
        gts.append(load(directory, f["gt"], np.uint8, n))
        preds.append(load(directory, f["pred"], np.uint8, n))
        scores.append(load(directory, f["scores"], "<f4", n))
        if case["ece"]:
            probs.append(load(directory, f["probs"], "<f4", k * n))
    return {
        "ssc": ssc_metrics(gts, preds, k, case["class_names"], case["tail"], lo, hi),
        "ood": ood_metrics(gts, scores, dims, case["ood_id"], lo, hi, case["radii"], case["voxel_size"]),
        "ece": ece_metrics(gts, probs, k, case["tail"], lo, hi) if case["ece"] else None,
        "ece_released": ece_released_metrics(gts, probs, k, case["tail"]) if case["ece"] else None,
        "frames": len(case["frames"]),
    }


def main():
    if len(sys.argv) != 2:
        raise SystemExit("usage: metrics_ref.py <dir with cases.json>")
    directory = sys.argv[1]
    with open(os.path.join(directory, "cases.json")) as fh:
        manifest = json.load(fh)
    out = {case["name"]: run_case(directory, case) for case in manifest["cases"]}
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
