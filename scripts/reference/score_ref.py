#!/usr/bin/env python3
"""Independent float64 numpy reference of the voxel OOD scores of proood-model.

Used by crates/model/tests/scores_reference.rs: the test writes logits.npy [K, X, Y, Z],
features.npy [C, X, Y, Z] and prototypes.npy [K-1, C] (float32) into a directory, runs

    score_ref.py DIR TAU_CONF

and compares with the Rust/tch results. Written from the definitions (REFERENCE.md section 4,
docs/released-sgn.md section 5 and the paper's Eqs. 15-19), per class with explicit loops,
not from the Rust code.

Two forms of EchoOOD:
  released (default): the released step. Its two discrete decisions are defined on the float32
    softmax, so they are taken on a float32 softmax here (numpy): the prototype cues' class
    map argmax(softmax) (first index on ties, which float32 rounding makes where the top two
    logits are within about 3e-8) and the confident voxels 1 - (p1 - p2) < 1 - TAU_CONF
    (0.9). The logit cue and the empty mask use argmax(logits). Cosines floor each norm at
    1e-8 (torch's cosine_similarity); a flat cue (max == min) keeps its values in the global
    min-max; the local prototype cue is min-maxed per softmax class (0 for a one-voxel or flat
    class). Everything else in float64.
  scene: the project's form, everything in float64 from argmax(logits): softmax top-2 gap >
    TAU_CONF, cosines floor the product of the norms, flat cues 0, each cue min-max over the
    predicted-occupied voxels.
Outputs (float64 .npy, shape [X, Y, Z]) in DIR:
  echo_voxel, echo_classmean, echo_global, echo_local_proto, echo_local_logit_voxel,
  echo_scene_voxel, echo_scene_classmean, echo_scene_global, echo_scene_local_proto,
  echo_scene_local_logit (the paper's normalisation: each cue min-max over the predicted-occupied
  voxels, 0 at empty ones),
  msp, maxlogit, entropy, energy, ass, and msp_emin ... energy_emin (empty voxels set to the
  grid minimum taken before the assignment).
"""
import sys
from pathlib import Path

import numpy as np

COS_EPS = 1e-8


def cos(a, b):
    """Cosine of matching rows of a and b, [N, D] each, the product of the norms floored at
    1e-8 (the project's form); zero vector -> 0."""
    dot = np.sum(a * b, axis=1)
    den = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    return dot / np.maximum(den, COS_EPS)


def cos_torch(a, b):
    """torch.nn.functional.cosine_similarity (eps 1e-8): each row normalised by its own norm
    floored at 1e-8, then the dot product; zero vector -> 0."""
    na = np.maximum(np.linalg.norm(a, axis=1, keepdims=True), COS_EPS)
    nb = np.maximum(np.linalg.norm(b, axis=1, keepdims=True), COS_EPS)
    return np.sum((a / na) * (b / nb), axis=1)


def minmax(s):
    lo, hi = s.min(), s.max()
    if hi > lo:
        return (s - lo) / (hi - lo)
    return np.zeros_like(s)


def minmax_released(s):
    """The released min-max: a flat cue (max == min) is left as it is."""
    lo, hi = s.min(), s.max()
    if hi > lo:
        return (s - lo) / (hi - lo)
    return s.copy()


def minmax_occupied(s, empty):
    """Min-max over the voxels not in `empty`, written voxel by voxel; 0 at empty voxels."""
    out = np.zeros_like(s)
    vals = [s[i] for i in range(len(s)) if not empty[i]]
    if not vals:
        return out
    lo, hi = min(vals), max(vals)
    if hi > lo:
        for i in range(len(s)):
            if not empty[i]:
                out[i] = (s[i] - lo) / (hi - lo)
    return out


def softmax(l):
    z = l - l.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def softmax32(l):
    """The softmax over the classes in float32 arithmetic, [N, K]."""
    l = l.astype(np.float32)
    e = np.exp(l - l.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def entropy(l):
    p = softmax(l)
    logp = np.log(np.maximum(p, 1e-300))
    return -np.sum(np.where(p > 0, p * logp, 0.0), axis=1)


def local_logit_voxel(l, empty, cos_fn=cos):
    k = l.shape[1]
    mu = l.mean(axis=1, keepdims=True)
    s = 1.0 - cos_fn(l, np.repeat(mu, k, axis=1))
    s[empty] = 0.0
    return s


def echo(l, x, protos, tau_conf, cue, norm="released"):
    n, k = l.shape
    pred = np.argmax(l, axis=1)  # first index on ties: the logit cue and the empty mask
    empty = pred == 0
    if norm == "released":
        p32 = softmax32(l)
        cls = np.argmax(p32, axis=1)  # the prototype cues' class map
        top = np.sort(p32, axis=1)
        doubt = np.float32(1.0) - (top[:, -1] - top[:, -2])  # float32
        conf = (doubt < np.float32(1.0 - tau_conf)) & (cls > 0)
        cos_fn = cos_torch
    else:
        cls = pred
        p = softmax(l)
        ps = np.sort(p, axis=1)
        gap = ps[:, -1] - ps[:, -2]
        conf = (gap > tau_conf) & ~empty
        cos_fn = cos
    # global prototype score
    table = np.zeros((k, x.shape[1]))
    table[1:] = protos
    g_raw = 1.0 - cos_fn(x, table[cls])
    # local prototypes from confident voxels, grouped by the prototype cues' class map
    local = np.zeros((k, x.shape[1]))
    mu_cls = np.zeros((k, k))
    for c in range(1, k):
        sel = conf & (cls == c)
        if sel.any():
            local[c] = x[sel].mean(axis=0)
            mu_cls[c] = l[sel].mean(axis=0)
    raw = 1.0 - cos_fn(x, local[cls])
    if cue == "voxel":
        ll_raw = local_logit_voxel(l, empty, cos_fn)
    else:
        ll_raw = 1.0 - cos_fn(l, mu_cls[pred])
        ll_raw[empty] = 0.0
    if norm == "released":
        g = minmax_released(g_raw)
        lp = np.zeros(n)
        for c in range(1, k):
            sel = cls == c
            if sel.sum() > 1:
                lo, hi = raw[sel].min(), raw[sel].max()
                if hi > lo:
                    lp[sel] = (raw[sel] - lo) / (hi - lo)
        ll = minmax_released(ll_raw)
    else:
        g = minmax_occupied(g_raw, empty)
        lp = minmax_occupied(raw, empty)
        ll = minmax_occupied(ll_raw, empty)
    fused = np.maximum(np.maximum(g, lp), ll)
    m = fused.min()
    fused[empty] = m
    return fused, g, lp, ll


def ass(l, inst_classes=range(1, 9)):
    pred = np.argmax(l, axis=1)
    empty = pred == 0
    inst = minmax(local_logit_voxel(l, empty))
    region = minmax(entropy(l)) * 0.5
    is_inst = np.isin(pred, list(inst_classes))
    fused = np.where(is_inst, inst, region)
    floor = fused[~empty].min() if (~empty).any() else 0.0
    fused[empty] = floor
    return fused


def main():
    d = Path(sys.argv[1])
    tau_conf = float(sys.argv[2])
    logits = np.load(d / "logits.npy").astype(np.float64)
    feats = np.load(d / "features.npy").astype(np.float64)
    protos = np.load(d / "prototypes.npy").astype(np.float64)
    k = logits.shape[0]
    grid = logits.shape[1:]
    l = logits.reshape(k, -1).T
    x = feats.reshape(feats.shape[0], -1).T
    out = {}
    out["echo_voxel"], out["echo_global"], out["echo_local_proto"], out["echo_local_logit_voxel"] = echo(
        l, x, protos, tau_conf, "voxel")
    out["echo_classmean"] = echo(l, x, protos, tau_conf, "classmean")[0]
    out["echo_scene_voxel"], out["echo_scene_global"], out["echo_scene_local_proto"], out["echo_scene_local_logit"] = echo(
        l, x, protos, tau_conf, "voxel", "scene")
    out["echo_scene_classmean"] = echo(l, x, protos, tau_conf, "classmean", "scene")[0]
    p = softmax(l)
    base = {
        "msp": 1.0 - p.max(axis=1),
        "maxlogit": -l.max(axis=1),
        "entropy": entropy(l),
        "energy": -(l.max(axis=1) + np.log(np.exp(l - l.max(axis=1, keepdims=True)).sum(axis=1))),
    }
    empty = np.argmax(l, axis=1) == 0
    for name, s in base.items():
        out[name] = s
        e = s.copy()
        e[empty] = s.min()
        out[name + "_emin"] = e
    out["ass"] = ass(l)
    for name, s in out.items():
        np.save(d / f"{name}.npy", s.reshape(grid))


if __name__ == "__main__":
    main()
