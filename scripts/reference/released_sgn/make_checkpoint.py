#!/usr/bin/env python3
"""Seeded stand-in for the released ProOOD-SGN checkpoints (mmcv format).

Writes {'meta': {'config': <text>, ...}, 'state_dict': OrderedDict} with exactly the keys,
shapes and dtypes of the released checkpoints (shared/released-sgn/keys_*.txt), in the
released order (pts_bbox_head.*, img_backbone.*, img_neck.*; `--key-order file` gives the
order of the keys listing, img_* first).

Weights: fixed seed, kaiming-like scales; BatchNorm running statistics are measured on a
synthetic frame (then perturbed by a few percent) so activations stay near unit scale; the
occupancy logit bias is set so that a realistic share of voxels become seeds; output
prototypes are per-class mean features of that frame plus noise, initialised, quality > 0,
step past the warm-up; the input / tail prototypes are zero with step 0, as released
training leaves them.

  make_checkpoint.py OUT.pth [--classes 20|19] [--seed 0] [--calib-variant small|full]
  make_checkpoint.py --corrupt MODE SRC.pth DST.pth     (negative tests, see corrupt())
  make_checkpoint.py --check-keys shared/released-sgn/keys_semkitti.txt
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from typing import List, Tuple

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import network as net            # noqa: E402
import pseudo_lidar as pl        # noqa: E402
import synthetic_frame as sf     # noqa: E402

F32, I64, BOOL = torch.float32, torch.int64, torch.bool
SEED_SHARE = 0.06   # target seeds / point-grid voxels holding points (calibration frame)
EMPTY_SHARE = 0.8   # target share of voxels predicted empty (calibration frame)


# --------------------------------------------------------------------------------------
# Key specification (names, shapes, dtypes) in released order
# --------------------------------------------------------------------------------------

class Spec:
    def __init__(self):
        self.items: List[Tuple[str, tuple, torch.dtype]] = []

    def add(self, name, shape, dtype=F32):
        self.items.append((name, tuple(shape), dtype))

    def bn(self, p, c):
        for s in ("weight", "bias", "running_mean", "running_var"):
            self.add(f"{p}.{s}", (c,))
        self.add(p + ".num_batches_tracked", (), I64)

    def lin(self, p, o, i, bias=True):
        self.add(p + ".weight", (o, i))
        if bias:
            self.add(p + ".bias", (o,))

    def conv(self, p, o, i, k, bias=True):
        k = (k,) * 3 if isinstance(k, int) else tuple(k)
        self.add(p + ".weight", (o, i) + k)
        if bias:
            self.add(p + ".bias", (o,))

    def conv2(self, p, o, i, k, bias=True):
        self.add(p + ".weight", (o, i, k, k))
        if bias:
            self.add(p + ".bias", (o,))

    def norm(self, p, c):
        self.add(p + ".weight", (c,))
        self.add(p + ".bias", (c,))


def _proto(s: Spec, p, k, dim):
    s.add(p + ".alpha_scalar", ())
    s.add(p + ".prototypes", (k, dim))
    s.add(p + ".prototype_initialized", (k,), BOOL)
    s.add(p + ".prototype_quality", (k,))
    s.add(p + ".prototype_step", (), I64)
    s.lin(p + ".prototype_proj.0", 64, dim)


def _sparse_block(s: Spec, p, c):
    s.add(p + ".layers_in.0.weight", (c, 1, 1, 1, c))
    s.bn(p + ".layers_in.1", c)
    s.add(p + ".layers.0.weight", (c, 3, 3, 3, c))
    s.bn(p + ".layers.1", c)
    s.add(p + ".layers.3.weight", (c, 3, 3, 3, c))
    s.bn(p + ".layers.4", c)


def _sgfe(s: Spec, p, c_in, c_out, r):
    s.lin(p + ".feature_reduce", r, c_in)
    for j in range(4):
        s.lin(f"{p}.fc_list.{j}.0", r // 2, r)
    for j in range(4):
        s.lin(f"{p}.fcs.{j}.0", r // 2, r // 2)
    s.lin(p + ".scale_selection.0", r, 4 * r // 2)
    s.lin(p + ".fc.0", r // 2, r // 2, bias=False)
    s.lin(p + ".out_fc", r, r // 2, bias=False)
    s.lin(p + ".linear_output.0", r, 2 * r, bias=False)
    s.lin(p + ".linear_output.2", c_out, r)


def _sdb(s: Spec, p, c_in, c, depth):
    s.conv(p + ".conv_in", c, c_in, 3)
    for d in range(depth):
        q = f"{p}.diffusion.{d}"
        s.conv(q + ".conv_mx", 9, c, 1, bias=False)
        for name, shape in (("conv_1x1xk", lambda k: (1, 1, k)), ("conv_1xkx1", lambda k: (1, k, 1)),
                            ("conv_kx1x1", lambda k: (k, 1, 1))):
            for i, k in enumerate((3, 5, 7)):
                s.conv(f"{q}.{name}.{i}", c, c, shape(k))
    s.conv(p + ".aspp.reduce", c // 2, c, 1)
    for d in (1, 2, 4):
        s.conv(f"{p}.aspp.aspp_{d}", c // 2, c // 2, 3)
    s.conv(p + ".aspp.fusion", c, 3 * (c // 2), 1)


def head_spec(n_classes: int) -> Spec:
    s = Spec()
    K, P = n_classes, "pts_bbox_head"
    _proto(s, P + ".input_prototype_module", K - 1, 128)
    _proto(s, P + ".output_prototype_module", K - 1, 64)
    t = P + ".tail_voxel_selector"
    s.add(t + ".min_tail_voxels", (), I64)
    _proto(s, t + ".prototype_module", K - 1, 128)
    s.norm(t + ".tail_mlp.0", 64)
    s.lin(t + ".tail_mlp.1", K, 64)
    s.lin(t + ".proto_adapter.0", 32, 128)
    s.lin(t + ".proto_adapter.2", 128, 32)
    s.conv(P + ".aux_occ_head.0", 64, 128, 3)
    s.norm(P + ".aux_occ_head.1", 64)
    s.conv(P + ".aux_occ_head.3", K, 64, 1)
    s.conv(P + ".bottleneck", 128, 128, 3)
    for blk in ("conv_block", "proj_block", "conv_block_down", "proj_block_down"):
        if blk.startswith("conv"):
            _sparse_block(s, f"{P}.sgb.{blk}.spconv_layers.0", 128)
        else:
            _sgfe(s, f"{P}.sgb.{blk}", 128, 128, 128)
    s.lin(P + ".sgb.fc_out", 128, 384)
    s.lin(P + ".mlp_prior.0", 64, 128)
    s.norm(P + ".mlp_prior.1", 64)
    s.lin(P + ".mlp_prior.3", 128, 64)
    _sdb(s, P + ".sdb", 136, 64, 3)
    _sdb(s, P + ".occ_header.0", 128, 64, 1)
    s.conv(P + ".occ_header.1", 1, 64, 3)
    s.norm(P + ".sem_header.mlp_head.0", 128)
    s.lin(P + ".sem_header.mlp_head.1", K, 128)
    s.norm(P + ".ssc_header.mlp_head.0", 64)
    s.lin(P + ".ssc_header.mlp_head.1", K, 64)
    h = P + ".pts_header"
    s.lin(h + ".voxelize.PPmodel.0", 16, 9)
    s.norm(h + ".voxelize.PPmodel.1", 16)
    s.lin(h + ".voxelize.PPmodel.3", 16, 16)
    for b in range(2):
        _sparse_block(s, f"{h}.voxelize.soft_model.conv_block.spconv_layers.{b}", 16)
    _sgfe(s, h + ".voxelize.soft_model.proj_block", 16, 1, 16)
    for name, o, i in (("Encoder_block1.0", 32, 32), ("Encoder_block1.2", 32, 32),
                       ("Encoder_block2.1", 48, 32), ("Encoder_block2.3", 48, 48),
                       ("Encoder_block3.1", 64, 48), ("Encoder_block3.3", 64, 64),
                       ("Encoder_block4.1", 80, 64), ("Encoder_block4.3", 80, 80),
                       ("conv_out_scale_1_8", 4, 80)):
        s.conv2(f"{h}.{name}", o, i, 3)
    s.conv2(h + ".deconv_1_8__1_2", 4, 4, 4)
    s.conv2(h + ".deconv_1_8__1_1", 4, 4, 8)
    s.conv2(h + ".deconv1_8", 4, 4, 6)
    s.conv2(h + ".conv1_4", 64, 68, 3)
    s.conv2(h + ".conv_out_scale_1_4", 8, 64, 3)
    s.conv2(h + ".deconv_1_4__1_1", 8, 8, 4)
    s.conv2(h + ".deconv1_4", 8, 8, 6)
    s.conv2(h + ".conv1_2", 48, 60, 3)
    s.conv2(h + ".conv_out_scale_1_2", 16, 48, 3)
    g = h + ".seg_head_1_2"
    s.conv(g + ".conv0", 8, 1, 3)
    for i in range(3):
        s.conv(f"{g}.conv1.{i}", 8, 8, 3, bias=False)
    for i in range(3):
        s.bn(f"{g}.bn1.{i}", 8)
    for i in range(3):
        s.conv(f"{g}.conv2.{i}", 8, 8, 3, bias=False)
    for i in range(3):
        s.bn(f"{g}.bn2.{i}", 8)
    s.conv(g + ".guidance_layer.0", 8, 8, 3)
    s.bn(g + ".guidance_layer.1", 8)
    s.conv(g + ".conv_classes", 1, 8, 3)
    return s


def image_spec() -> Spec:
    s = Spec()
    s.conv2("img_backbone.conv1", 64, 3, 7, bias=False)
    s.bn("img_backbone.bn1", 64)
    inplanes = 64
    for li, (blocks, _) in enumerate(net.RESNET50_STAGES, start=1):
        planes = 64 * 2 ** (li - 1)
        for b in range(blocks):
            p = f"img_backbone.layer{li}.{b}"
            s.conv2(p + ".conv1", planes, inplanes, 1, bias=False)
            s.bn(p + ".bn1", planes)
            s.conv2(p + ".conv2", planes, planes, 3, bias=False)
            s.bn(p + ".bn2", planes)
            s.conv2(p + ".conv3", planes * 4, planes, 1, bias=False)
            s.bn(p + ".bn3", planes * 4)
            if b == 0:
                s.conv2(p + ".downsample.0", planes * 4, inplanes, 1, bias=False)
                s.bn(p + ".downsample.1", planes * 4)
            inplanes = planes * 4
    s.conv2("img_neck.lateral_convs.0.conv", 128, 1024, 1)
    s.conv2("img_neck.fpn_convs.0.conv", 128, 128, 3)
    return s


def checkpoint_spec(n_classes: int, order: str = "released") -> List[Tuple[str, tuple, torch.dtype]]:
    head, img = head_spec(n_classes).items, image_spec().items
    return head + img if order == "released" else img + head


def check_keys_file(path: str) -> None:
    """Compare the spec with a keys listing (line: 'name (shape) dtype', in its order)."""
    lines = [l.strip() for l in open(path) if l.strip()]
    n_cls = 19 if "kitti360" in os.path.basename(path) else 20
    mine = [f"{n} {s} {str(d).replace('torch.', '')}" for n, s, d in checkpoint_spec(n_cls, "file")]
    if mine != lines:
        for i, (a, b) in enumerate(zip(mine, lines)):
            if a != b:
                raise SystemExit(f"{path}: line {i + 1} differs: spec {a!r} file {b!r}")
        raise SystemExit(f"{path}: {len(lines)} lines, spec has {len(mine)}")
    print(f"{path}: all {len(lines)} keys, shapes and dtypes match (file order = img_* first)")


def validate_state_dict(sd, n_classes: int) -> List[str]:
    """Strict check against the spec; returns a list of problems (empty when fine)."""
    problems = []
    spec = {n: (s, d) for n, s, d in checkpoint_spec(n_classes)}
    for n in spec:
        if n not in sd:
            problems.append(f"missing key {n}")
    for n, t in sd.items():
        if n not in spec:
            problems.append(f"unexpected key {n}")
            continue
        s, d = spec[n]
        if not isinstance(t, torch.Tensor):
            problems.append(f"{n}: not a tensor ({type(t).__name__})")
        elif tuple(t.shape) != s or t.dtype != d:
            problems.append(f"{n}: expected {s} {d}, found {tuple(t.shape)} {t.dtype}")
    return problems


# --------------------------------------------------------------------------------------
# Seeded initialisation
# --------------------------------------------------------------------------------------

def init_tensor(name: str, shape, dtype, g: torch.Generator) -> torch.Tensor:
    def U(lo, hi):
        return lo + (hi - lo) * torch.rand(shape, generator=g)

    if dtype == I64:
        if name.endswith("num_batches_tracked"):
            return torch.tensor(183920, dtype=I64)
        return torch.tensor(0, dtype=I64)          # steps / counters, set later
    if dtype == BOOL:
        return torch.zeros(shape, dtype=BOOL)
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "running_mean":
        return torch.zeros(shape)
    if leaf == "running_var":
        return torch.ones(shape)
    if leaf == "alpha_scalar":
        return torch.tensor(0.2)
    if leaf in ("prototypes", "prototype_quality"):
        return torch.zeros(shape)
    if leaf == "bias":
        return U(-0.1, 0.1)
    if len(shape) == 1:                            # norm weights
        return U(0.8, 1.2)
    if len(shape) == 5 and name.split(".")[-2] in ("0", "3") and "layers" in name:
        fan_in = int(np.prod(shape[1:]))           # sparse conv [C_out, k, k, k, C_in]
    elif "deconv" in name:
        fan_in = shape[0] * shape[2] * shape[3] // 4   # transposed conv, stride-overlap aware
    else:
        fan_in = int(np.prod(shape[1:]))
    std = (2.0 / fan_in) ** 0.5
    if name.endswith("bn3.weight"):
        return U(0.2, 0.4)
    return torch.randn(shape, generator=g) * std


def seeded_state_dict(n_classes: int, seed: int, order: str = "released"):
    g = torch.Generator().manual_seed(seed)
    sd = collections.OrderedDict()
    for name, shape, dtype in checkpoint_spec(n_classes, order):
        sd[name] = init_tensor(name, shape, dtype, g).to(dtype).reshape(shape)
    # the last BN of each ResNet block and of the sparse blocks starts small so residual
    # sums grow slowly
    for name in sd:
        if name.endswith("layers.4.weight"):
            sd[name] = sd[name] * 0.5
    sd["pts_bbox_head.tail_voxel_selector.min_tail_voxels"] = torch.tensor(10, dtype=I64)
    return sd


def calibrate(sd, cfg: net.NetConfig, frame_dir: str, g: torch.Generator, log,
              seed_share: float = SEED_SHARE, active_input: bool = False):
    """Data-dependent part of the initialisation on one synthetic frame."""
    size = "small" if cfg.name.startswith("small") else ("full360" if cfg.dataset == "kitti360" else "full")
    paths = sf.write_frame(frame_dir, size)
    rgb = sf.read_image(paths["image"])
    calib = pl.read_calib(paths["calib"])
    pts = pl.depth_to_points_kitti(np.load(paths["depth"]), calib)

    def run(recorder=None, heads="none"):
        return net.forward(sd, cfg, rgb, pts, calib["P2"], calib["Tr"], heads=heads,
                           bn_recorder=recorder)

    def store(rec):
        for prefix, stats in rec.items():
            if prefix.startswith("__"):
                continue
            mean, var = stats
            std = var.clamp(min=1e-6).sqrt()
            noise = torch.randn(mean.shape, generator=g)
            sd[prefix + ".running_mean"] = (mean + 0.05 * std * noise).float()
            sd[prefix + ".running_var"] = (var * (1.0 + 0.1 * (torch.rand(var.shape, generator=g) - 0.5))
                                           + 1e-4).float()

    # 1) every BatchNorm measures its input (seeds: whatever the untuned bias gives)
    rec = {}
    run(rec)
    store(rec)
    # 2) occupancy bias -> a realistic seed share
    t = run()
    occ = t["occ_logit"]
    n_pts_vox = int(t["pts_voxels"].shape[0])
    target = max(10, min(occ.numel() - 1, int(round(seed_share * n_pts_vox))))
    thr = torch.sort(occ.reshape(-1), descending=True).values[target - 1]
    key = "pts_bbox_head.pts_header.seg_head_1_2.conv_classes.bias"
    below = torch.sort(occ.reshape(-1), descending=True).values[target]
    sd[key] = sd[key] - 0.5 * (thr + below)
    # 3) SGB BatchNorms measured again with the final seeds
    rec = {"__only__": "pts_bbox_head.sgb."}
    run(rec)
    store(rec)
    # 3b) SGB output on the scale of the prior MLP's output (as a trained model has them;
    #     untuned, the seed features come out ~100x larger and amplify float noise)
    t = run()
    seeds = t["seed_mask"].reshape(-1)
    v = t["vox_after_sgb"].reshape(128, -1)
    ratio = float(v[:, ~seeds].std() / v[:, seeds].std().clamp(min=1e-12)) if bool((~seeds).any()) else 1.0
    for leaf in ("weight", "bias"):
        sd["pts_bbox_head.sgb.fc_out." + leaf] = sd["pts_bbox_head.sgb.fc_out." + leaf] * ratio
    # 4) SSC bias of "empty" so that most voxels are predicted empty, as in a real scene
    t = run()
    lg = t["ssc_logits"].reshape(cfg.n_classes, -1)
    margin = lg[0] - lg[1:].max(dim=0).values
    key = "pts_bbox_head.ssc_header.mlp_head.1.bias"
    sd[key] = sd[key].clone()
    sd[key][0] -= float(torch.quantile(margin, 1.0 - EMPTY_SHARE))
    # 5) output prototypes: per-class mean refined feature + noise
    t = run()
    feats, pred = t["feats_full"], t["pred"]
    C = feats.shape[0]
    flat = feats.reshape(C, -1).t()
    protos = torch.zeros(cfg.n_classes - 1, C)
    for c in range(1, cfg.n_classes):
        sel = pred.reshape(-1) == c
        base = flat[sel].mean(0) if int(sel.sum()) > 0 else flat.mean(0)
        protos[c - 1] = base * (1.0 + 0.3 * torch.randn(C, generator=g)) + 0.05 * torch.randn(C, generator=g)
    P = "pts_bbox_head.output_prototype_module"
    sd[P + ".prototypes"] = protos
    sd[P + ".prototype_initialized"] = torch.ones(cfg.n_classes - 1, dtype=BOOL)
    sd[P + ".prototype_quality"] = 1.0 + 4.0 * torch.rand(cfg.n_classes - 1, generator=g)
    sd[P + ".prototype_step"] = torch.tensor(183920, dtype=I64)
    # input / tail prototypes as released training leaves them: zero, step 0
    for p in ("pts_bbox_head.input_prototype_module", "pts_bbox_head.tail_voxel_selector.prototype_module"):
        sd[p + ".prototypes"] = torch.zeros(cfg.n_classes - 1, 128)
        sd[p + ".prototype_initialized"] = torch.zeros(cfg.n_classes - 1, dtype=BOOL)
        sd[p + ".prototype_quality"] = torch.zeros(cfg.n_classes - 1)
        sd[p + ".prototype_step"] = torch.tensor(0, dtype=I64)
    if active_input:
        # NOT as released: input / tail prototypes in use (per-class mean of the lifted
        # 128-d features + noise), to exercise PGSI and tail mining with real similarities
        t = run()
        f128 = t["vox_after_sgb"].reshape(128, -1).t()
        p128 = torch.zeros(cfg.n_classes - 1, 128)
        for c in range(1, cfg.n_classes):
            base = f128.mean(0)
            p128[c - 1] = base * (1.0 + 0.5 * torch.randn(128, generator=g)) + 0.1 * torch.randn(128, generator=g)
        p = "pts_bbox_head.input_prototype_module"
        sd[p + ".prototypes"] = p128
        sd[p + ".prototype_initialized"] = torch.ones(cfg.n_classes - 1, dtype=BOOL)
        sd[p + ".prototype_quality"] = 1.0 + torch.rand(cfg.n_classes - 1, generator=g)
        sd[p + ".prototype_step"] = torch.tensor(183920, dtype=I64)
        for leaf in ("prototypes", "prototype_initialized", "prototype_quality", "prototype_step"):
            sd["pts_bbox_head.tail_voxel_selector.prototype_module." + leaf] = sd[p + "." + leaf].clone()
    # the two copies of the shared module are the same tensors' values
    for leaf in ("alpha_scalar", "prototype_proj.0.weight", "prototype_proj.0.bias"):
        sd["pts_bbox_head.tail_voxel_selector.prototype_module." + leaf] = \
            sd["pts_bbox_head.input_prototype_module." + leaf].clone()
    t = run(heads="aux")
    report(t, cfg, log)
    return t


def report(t, cfg, log):
    seeds = int(t["seed_mask"].sum())
    n_half = t["seed_mask"].numel()
    n_pts_vox = int(t["pts_voxels"].shape[0])
    X, Y, Z = cfg.label_grid
    pv = t["pts_voxels"]
    half_with_pts = torch.zeros(n_half, dtype=torch.bool)
    Xh, Yh, Zh = cfg.half_grid
    half_with_pts[((pv[:, 0] // 2) * Yh + pv[:, 1] // 2) * Zh + pv[:, 2] // 2] = True
    on_pts = int((t["seed_mask"].reshape(-1) & half_with_pts).sum())
    occ = t["occ_logit"].reshape(-1)
    near = int((occ.abs() < 1e-4).sum())
    pred = t["pred"]
    log(f"[{cfg.name}] seeds {seeds} = {100 * seeds / n_pts_vox:.2f} % of the {n_pts_vox} point-grid "
        f"voxels holding points, {100 * seeds / n_half:.2f} % of the half grid; "
        f"{100 * on_pts / max(seeds, 1):.1f} % of seeds hold points; |occ logit| < 1e-4: {near}")
    counts = torch.bincount(pred.reshape(-1), minlength=cfg.n_classes)
    log(f"[{cfg.name}] predicted class shares (%): " +
        " ".join(f"{c}:{100 * float(n) / pred.numel():.1f}" for c, n in enumerate(counts) if n))
    e = t["echo_ood"]
    log(f"[{cfg.name}] EchoOOD min {float(e.min()):.4f} max {float(e.max()):.4f} "
        f"mean {float(e.mean()):.4f}; logits std {float(t['ssc_logits'].std()):.3f}")


def config_text(n_classes: int, seed: int) -> str:
    ds = "kitti360" if n_classes == 19 else "semantickitti"
    return (
        "# seeded stand-in written by scripts/reference/released_sgn/make_checkpoint.py\n"
        f"# seed = {seed}; NOT trained weights\n"
        "model = dict(type='ProOOD',\n"
        "    img_backbone=dict(type='ResNet', depth=50, num_stages=4, out_indices=(2,),\n"
        "        frozen_stages=1, norm_cfg=dict(type='BN', requires_grad=False), norm_eval=True,\n"
        "        style='pytorch'),\n"
        "    img_neck=dict(type='FPN', in_channels=[1024], out_channels=128, start_level=0,\n"
        "        add_extra_convs='on_output', num_outs=1, relu_before_extra_convs=True),\n"
        "    pts_bbox_head=dict(type='ProOODHead', bev_h=128, bev_w=128, bev_z=16, embed_dims=128,\n"
        "        scale_2d_list=[16], ood_flag=True, dataset='" + ds + "',\n"
        "        pts_header_dict=dict(type='SGNHeadOcc',\n"
        "            point_cloud_range=[0, -25.6, -2.0, 51.2, 25.6, 4.4],\n"
        "            spatial_shape=[256, 256, 32], guidance=True, nbr_classes=1)))\n"
    )


def build(out: str, n_classes: int, seed: int, calib_variant: str, order: str, log=print,
          seed_share: float = SEED_SHARE, active_input: bool = False):
    t0 = time.time()
    ds = "semkitti" if n_classes == 20 else "kitti360"
    cfg = net.variant(f"{calib_variant}-{ds}")
    g = torch.Generator().manual_seed(seed + 1)
    sd = seeded_state_dict(n_classes, seed, "released")
    with tempfile.TemporaryDirectory() as tmp:
        calibrate(sd, cfg, tmp, g, log, seed_share, active_input)
    spec = checkpoint_spec(n_classes, order)
    ordered = collections.OrderedDict((n, sd[n].contiguous()) for n, _, _ in spec)
    problems = validate_state_dict(ordered, n_classes)
    if problems:
        raise SystemExit("internal error: " + "; ".join(problems[:5]))
    ckpt = {"meta": {"config": config_text(n_classes, seed), "mmcv_version": "1.4.0",
                     "epoch": 48, "iter": 183920, "CLASSES": list(cfg.class_names),
                     "seeded_stand_in": True, "seed": seed, "seed_share_target": seed_share,
                     "active_input_prototypes": active_input},
            "state_dict": ordered}
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    torch.save(ckpt, out)
    n_vals = sum(int(np.prod(s)) for _, s, _ in spec)
    log(f"wrote {out}: {len(spec)} tensors, {n_vals} values, {n_classes} classes, "
        f"{time.time() - t0:.1f} s")


# --------------------------------------------------------------------------------------
# Deliberately broken checkpoints for negative tests
# --------------------------------------------------------------------------------------

CORRUPT_MODES = ("drop-key", "extra-key", "wrong-shape", "wrong-dtype", "truncated-file",
                 "no-state-dict", "wrong-classes")


def corrupt(src: str, dst: str, mode: str, key: str = "pts_bbox_head.sdb.conv_in.weight"):
    """drop-key: remove `key`; extra-key: add 'pts_bbox_head.unexpected.weight';
    wrong-shape: `key` with its first dimension + 1; wrong-dtype: `key` as float64;
    truncated-file: the first half of the file's bytes; no-state-dict: a dict without
    'state_dict'; wrong-classes: the SSC header of a 21-class model."""
    if mode == "truncated-file":
        data = open(src, "rb").read()
        open(dst, "wb").write(data[: len(data) // 2])
        return
    ck = torch.load(src, map_location="cpu", weights_only=True)
    sd = ck["state_dict"]
    if mode == "drop-key":
        del sd[key]
    elif mode == "extra-key":
        sd["pts_bbox_head.unexpected.weight"] = torch.zeros(3)
    elif mode == "wrong-shape":
        t = sd[key]
        sd[key] = torch.zeros((t.shape[0] + 1,) + tuple(t.shape[1:]), dtype=t.dtype)
    elif mode == "wrong-dtype":
        sd[key] = sd[key].double()
    elif mode == "no-state-dict":
        ck = {"meta": ck["meta"], "weights": sd}
    elif mode == "wrong-classes":
        p = "pts_bbox_head.ssc_header.mlp_head.1"
        sd[p + ".weight"] = torch.zeros(21, 64)
        sd[p + ".bias"] = torch.zeros(21)
    else:
        raise SystemExit(f"unknown corrupt mode {mode!r}; one of {CORRUPT_MODES}")
    torch.save(ck, dst)


def main():
    ap = argparse.ArgumentParser(description="seeded ProOOD-SGN checkpoint in the released layout")
    ap.add_argument("out", nargs="?")
    ap.add_argument("--classes", type=int, choices=(20, 19), default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calib-variant", choices=("small", "full"), default="small",
                    help="grid size of the calibration frame (small is fast)")
    ap.add_argument("--key-order", choices=("released", "file"), default="released")
    ap.add_argument("--corrupt", nargs=3, metavar=("MODE", "SRC", "DST"))
    ap.add_argument("--corrupt-key", default="pts_bbox_head.sdb.conv_in.weight")
    ap.add_argument("--check-keys", metavar="KEYS_TXT")
    ap.add_argument("--seed-share", type=float, default=SEED_SHARE,
                    help="target seeds / point-grid voxels holding points (default 0.06)")
    ap.add_argument("--active-input-prototypes", action="store_true",
                    help="NOT as released: non-zero input/tail prototypes past warm-up, so PGSI "
                         "and tail mining act (tests of those code paths)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if a.check_keys:
        check_keys_file(a.check_keys)
        return
    if a.corrupt:
        corrupt(a.corrupt[1], a.corrupt[2], a.corrupt[0], a.corrupt_key)
        print(f"wrote {a.corrupt[2]} ({a.corrupt[0]})")
        return
    if not a.out:
        ap.error("OUT.pth is required")
    build(a.out, a.classes, a.seed, a.calib_variant, a.key_order, seed_share=a.seed_share,
          active_input=a.active_input_prototypes)


if __name__ == "__main__":
    main()
