#!/usr/bin/env python3
"""Plain-PyTorch statement of the released ProOOD-SGN inference forward.

Independent reference for the Rust port (see docs/released-sgn.md). Written from the facts
of the released network (shared/REFERENCE.md sec. 7, the released configs and modules read
for facts only); no mmcv / mmdet / spconv / torch_scatter: sparse convolutions are gather
based, with submanifold semantics and the spconv >= 2.2 weight layout.

Everything runs in float32 on the CPU. The forward is a function of a state dict (the keys
of shared/released-sgn/keys_*.txt) and a `NetConfig`, so a SMALL variant with the same
weight shapes but small image and grids exists for CI (`VARIANTS`).

Tensor layouts at the interfaces (batch size is always 1 and is dropped in the outputs):
  image        [3, H, W]          RGB, normalised
  image feats  [128, h, w]        h = ceil(H/16), w = ceil(W/16)
  3-D grids    [C, X, Y, Z]       x forward, y left, z up; flattening is C order (z fastest)
  logits       [K, X, Y, Z]       at the label grid (256 x 256 x 32 at full size)
  EchoOOD map  [X, Y, Z]

Released behaviour reproduced on purpose (each marked RELEASED QUIRK below):
  * view transform ignores P2's translation column, rounds half to even;
  * zero-depth pixels of the pseudo-LiDAR all sit at the camera centre (pseudo_lidar.py);
  * a 1x1x1 sparse convolution multiplies by W.reshape(C_in, C_out) (spconv's mm path);
  * point-voxel feature "centre offset" is the offset from the voxel's corner;
  * the input/tail prototypes are zero in released checkpoints, so PGSI is skipped (its
    warm-up counter is 0) and tail mining ranks all-zero similarities, where the set of
    voxels picked is decided by the sort's tie-breaking;
  * EchoOOD takes the class map from argmax(softmax) for its prototype cues and from
    argmax(logits) for the logit cue and the empty mask.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------

SEMKITTI_CLASSES = (
    "empty", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person",
    "bicyclist", "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building",
    "fence", "vegetation", "trunk", "terrain", "pole", "traffic-sign",
)
SEMKITTI_TAIL = (
    "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
    "motorcyclist", "pole", "traffic-sign", "other-ground", "trunk",
)
KITTI360_CLASSES = (
    "empty", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "road",
    "parking", "sidewalk", "other-ground", "building", "fence", "vegetation", "terrain",
    "pole", "traffic-sign", "other-structure", "other-object",
)
KITTI360_TAIL = (
    "bicycle", "motorcycle", "truck", "other-object", "person", "pole", "traffic-sign",
)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
EMBED = 128          # channels of the lifted 3-D features
PROTO_WARMUP = 750   # prototype use starts at this step (both datasets in the release)


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Everything the forward depends on besides the weights."""

    name: str
    dataset: str                         # "semkitti" (20 classes) or "kitti360" (19)
    image_hw: Tuple[int, int]            # top-left crop of the input image
    label_grid: Tuple[int, int, int]     # (X, Y, Z) of the output grid, voxel 0.2 m
    # point-cloud range (x_lo, y_lo, z_lo, x_hi, y_hi, z_hi) as literal config numbers; the
    # point grid equals the label grid and the origin of every grid is (x_lo, y_lo, z_lo)
    point_range: Tuple[float, float, float, float, float, float]
    # "stable": ties of the tail ranking keep index order (deterministic, what a stable or
    # radix sort gives); "torch": call torch's default CPU sort exactly as released, which
    # bit-matches the released code run on the CPU with the same torch build.
    tail_tie_break: str = "stable"

    @property
    def class_names(self) -> Tuple[str, ...]:
        return SEMKITTI_CLASSES if self.dataset == "semkitti" else KITTI360_CLASSES

    @property
    def tail_names(self) -> Tuple[str, ...]:
        return SEMKITTI_TAIL if self.dataset == "semkitti" else KITTI360_TAIL

    @property
    def n_classes(self) -> int:
        return len(self.class_names)

    @property
    def tail_ratio(self) -> float:
        # share of the seed voxels that tail mining keeps
        return 0.02 if self.dataset == "semkitti" else 0.0078

    @property
    def tail_class_ids(self) -> Tuple[int, ...]:
        # class ids of the tail classes, in class-id order (not in the tail list's order)
        return tuple(i for i, n in enumerate(self.class_names) if n in self.tail_names and i > 0)

    @property
    def half_grid(self) -> Tuple[int, int, int]:
        return tuple(n // 2 for n in self.label_grid)

    @property
    def origin(self) -> Tuple[float, float, float]:
        return tuple(self.point_range[:3])

    def check(self) -> None:
        X, Y, Z = self.label_grid
        if Z != 32:
            raise ValueError("label grid Z must be 32: the depth branch uses Z as 2-D channels")
        if X % 16 or Y % 16:
            raise ValueError("label grid X and Y must be multiples of 16 (1:8 BEV, x2 pools)")
        if self.dataset not in ("semkitti", "kitti360"):
            raise ValueError(f"unknown dataset {self.dataset!r}")
        if self.tail_tie_break not in ("stable", "torch"):
            raise ValueError("tail_tie_break must be 'stable' or 'torch'")


VARIANTS: Dict[str, NetConfig] = {
    "full-semkitti": NetConfig("full-semkitti", "semkitti", (370, 1220), (256, 256, 32),
                               (0.0, -25.6, -2.0, 51.2, 25.6, 4.4)),
    "full-kitti360": NetConfig("full-kitti360", "kitti360", (376, 1408), (256, 256, 32),
                               (0.0, -25.6, -2.0, 51.2, 25.6, 4.4)),
    # CI size: same checkpoint, 12.8 m x 12.8 m x 6.4 m in front of the car at 0.2 m.
    "small-semkitti": NetConfig("small-semkitti", "semkitti", (96, 320), (64, 64, 32),
                                (0.0, -6.4, -2.0, 12.8, 6.4, 4.4)),
    "small-kitti360": NetConfig("small-kitti360", "kitti360", (96, 320), (64, 64, 32),
                                (0.0, -6.4, -2.0, 12.8, 6.4, 4.4)),
}


def variant(name: str, tail_tie_break: Optional[str] = None) -> NetConfig:
    cfg = VARIANTS[name]
    if tail_tie_break is not None:
        cfg = dataclasses.replace(cfg, tail_tie_break=tail_tie_break)
    cfg.check()
    return cfg


# --------------------------------------------------------------------------------------
# Small helpers over the state dict
# --------------------------------------------------------------------------------------

class StateDict:
    """Read-only access to the checkpoint tensors by prefix."""

    def __init__(self, sd: Dict[str, torch.Tensor], bn_recorder: Optional[dict] = None):
        self.sd = sd
        # when a dict is given, every BatchNorm uses (and records here) the statistics of
        # the tensor it sees instead of its running statistics: make_checkpoint.py uses
        # this to give seeded weights data-like running statistics; the optional entry
        # "__only__" limits the recording to keys starting with that prefix
        self.bn_recorder = bn_recorder

    def __getitem__(self, key: str) -> torch.Tensor:
        return self.sd[key]


def batch_norm(sd: StateDict, prefix: str, x: torch.Tensor, channel_dim: int = 1) -> torch.Tensor:
    """Eval-mode BatchNorm (eps 1e-5) over channel axis 1 of x ([N, C] or [N, C, ...])."""
    rec = sd.bn_recorder
    if rec is not None and prefix.startswith(rec.get("__only__", "")):
        dims = [d for d in range(x.dim()) if d != channel_dim]
        mean = x.mean(dim=dims)
        var = x.var(dim=dims, unbiased=False)
        rec[prefix] = (mean.detach().clone(), var.detach().clone())
        return F.batch_norm(x, mean, var, sd[prefix + ".weight"], sd[prefix + ".bias"],
                            False, 0.0, 1e-5)
    return F.batch_norm(x, sd[prefix + ".running_mean"], sd[prefix + ".running_var"],
                        sd[prefix + ".weight"], sd[prefix + ".bias"], False, 0.0, 1e-5)


def linear(sd: StateDict, prefix: str, x: torch.Tensor, bias: bool = True) -> torch.Tensor:
    return F.linear(x, sd[prefix + ".weight"], sd[prefix + ".bias"] if bias else None)


def layer_norm(sd: StateDict, prefix: str, x: torch.Tensor) -> torch.Tensor:
    w = sd[prefix + ".weight"]
    return F.layer_norm(x, (w.shape[0],), w, sd[prefix + ".bias"], 1e-5)


def conv3d(sd: StateDict, prefix: str, x: torch.Tensor, bias: bool = True,
           dilation=1) -> torch.Tensor:
    """Dense 3-D convolution, stride 1, 'same' padding (k // 2 * dilation per axis)."""
    w = sd[prefix + ".weight"]
    dil = (dilation,) * 3 if isinstance(dilation, int) else tuple(dilation)
    pad = tuple((k // 2) * d for k, d in zip(w.shape[2:], dil))
    return F.conv3d(x, w, sd[prefix + ".bias"] if bias else None, padding=pad, dilation=dil)


def conv2d(sd: StateDict, prefix: str, x: torch.Tensor, stride=1, padding=0,
           bias: bool = True) -> torch.Tensor:
    return F.conv2d(x, sd[prefix + ".weight"], sd[prefix + ".bias"] if bias else None,
                    stride=stride, padding=padding)


# --------------------------------------------------------------------------------------
# Image branch: mmdet ResNet-50 (pytorch style) up to layer3, one-level FPN
# --------------------------------------------------------------------------------------

def normalise_image(rgb_u8: np.ndarray, crop_hw: Tuple[int, int]) -> torch.Tensor:
    """uint8 [H0, W0, 3] RGB -> float32 [1, 3, H, W]: /255, top-left crop, ImageNet norm."""
    if rgb_u8.ndim != 3 or rgb_u8.shape[2] != 3 or rgb_u8.dtype != np.uint8:
        raise ValueError(f"image must be uint8 [H, W, 3], got {rgb_u8.dtype} {rgb_u8.shape}")
    H, W = crop_hw
    if rgb_u8.shape[0] < H or rgb_u8.shape[1] < W:
        raise ValueError(f"image {rgb_u8.shape[:2]} is smaller than the crop {crop_hw}")
    scaled = rgb_u8.astype(np.float32) / np.float32(255.0)
    crop = np.ascontiguousarray(scaled[:H, :W, :].transpose(2, 0, 1))
    t = torch.from_numpy(crop)
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32)[:, None, None]
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32)[:, None, None]
    return ((t - mean) / std).unsqueeze(0)


# blocks per stage of ResNet-50 and the stride of each stage's first block
RESNET50_STAGES = ((3, 1), (4, 2), (6, 2), (3, 2))


def bottleneck(sd: StateDict, prefix: str, x: torch.Tensor, stride: int) -> torch.Tensor:
    """mmdet 'pytorch' style bottleneck: the stride sits on the 3x3 conv (conv2)."""
    y = F.relu(batch_norm(sd, prefix + ".bn1", conv2d(sd, prefix + ".conv1", x, bias=False)))
    y = F.relu(batch_norm(sd, prefix + ".bn2",
                          conv2d(sd, prefix + ".conv2", y, stride=stride, padding=1, bias=False)))
    y = batch_norm(sd, prefix + ".bn3", conv2d(sd, prefix + ".conv3", y, bias=False))
    if (prefix + ".downsample.0.weight") in sd.sd:
        skip = batch_norm(sd, prefix + ".downsample.1",
                          conv2d(sd, prefix + ".downsample.0", x, stride=stride, bias=False))
    else:
        skip = x
    return F.relu(y + skip)


def image_backbone(sd: StateDict, img: torch.Tensor, trace: dict) -> torch.Tensor:
    """ResNet-50 stem + layer1..layer3 (out_indices=(2,)): [1,3,H,W] -> [1,1024,H/16,W/16].

    layer4 exists in the checkpoint but its output is never used, so it is not evaluated.
    BatchNorm always uses running statistics (norm_eval=True).
    """
    p = "img_backbone"
    x = conv2d(sd, p + ".conv1", img, stride=2, padding=3, bias=False)
    x = F.relu(batch_norm(sd, p + ".bn1", x))
    x = F.max_pool2d(x, kernel_size=3, stride=2, padding=1)
    for stage, (blocks, stride) in enumerate(RESNET50_STAGES[:3], start=1):
        for b in range(blocks):
            x = bottleneck(sd, f"{p}.layer{stage}.{b}", x, stride if b == 0 else 1)
    trace["layer3"] = x[0]
    return x


def image_neck(sd: StateDict, c4: torch.Tensor) -> torch.Tensor:
    """mmdet FPN with one input level and num_outs=1: lateral 1x1 then 3x3, both with bias,
    no norm, no activation, no extra levels."""
    lat = conv2d(sd, "img_neck.lateral_convs.0.conv", c4)
    return conv2d(sd, "img_neck.fpn_convs.0.conv", lat, padding=1)


# --------------------------------------------------------------------------------------
# View transform (FLoSP with the dataset's voxel projection)
# --------------------------------------------------------------------------------------

def view_transform_index(cfg: NetConfig, P2: np.ndarray, Tr: np.ndarray,
                         feat_hw: Tuple[int, int], stride: int = 16):
    """Where each voxel of the half grid reads the image feature map.

    Returns (gather_index [N] int64 into the flattened h*w map, value h*w = "no feature",
    projected pixel [N, 2] int64 as (u, v), fov mask [N] bool); N = X*Y*Z of the half grid
    in C order.

    Arithmetic as released: voxel centres in float32 (origin + 0.4 * (index + 0.5));
    cam = Tr @ [p, 1] in float64; K = P2[:3, :3] rounded to float32, then used in float64;
    pixel = round-half-to-even((K cam)[:2] / max((K cam)[2], 1e-6)).
    RELEASED QUIRK: P2's translation column (P2[:, 3]) is ignored, so camera 2's baseline
    offset is not applied: the projection is that of a camera at camera 0's centre with
    camera 2's intrinsics.
    """
    Xh, Yh, Zh = cfg.half_grid
    size = np.float32(0.4)                      # half-grid voxel, 2 x 0.2 m
    ix, iy, iz = np.meshgrid(np.arange(Xh), np.arange(Yh), np.arange(Zh), indexing="ij")
    idx = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1).astype(np.float32)
    origin = np.asarray(cfg.origin, dtype=np.float32)
    centre = origin[None, :] + size * (idx + np.float32(0.5))        # float32
    homog = np.concatenate([centre, np.ones((centre.shape[0], 1), np.float32)], axis=1)
    Tr4 = np.eye(4)
    Tr4[:3, :4] = np.asarray(Tr, dtype=np.float64).reshape(3, 4)
    point_in_cam = np.dot(Tr4, homog.T).T[:, :3]                     # float64
    K = np.asarray(P2, dtype=np.float64).reshape(3, 4)[:3, :3].astype(np.float32)
    uvw = np.dot(K, point_in_cam.T).T                               # float64
    uv = uvw[:, :2] / np.maximum(uvw[:, 2:3], np.full_like(uvw[:, 2:3], 1e-6))
    pix = np.round(uv).astype(np.int64)                              # half to even
    H, W = cfg.image_hw
    u, v, depth = pix[:, 0], pix[:, 1], point_in_cam[:, 2]
    fov = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (depth > 0)
    h, w = feat_hw
    gather = (v // stride) * w + (u // stride)
    gather = np.where(fov, gather, h * w).astype(np.int64)
    return gather, pix, fov


def lift(feat: torch.Tensor, gather: np.ndarray, half_grid) -> torch.Tensor:
    """Nearest gather of [1, C, h, w] features to the half grid: [1, C, X, Y, Z]; voxels
    outside the view get zeros."""
    _, C, h, w = feat.shape
    flat = torch.cat([feat.reshape(C, h * w), feat.new_zeros(C, 1)], dim=1)
    x3d = flat[:, torch.from_numpy(gather)]
    return x3d.reshape(1, C, *half_grid)


# --------------------------------------------------------------------------------------
# Sparse (submanifold) convolution over active sites, spconv >= 2.2 weight layout
# --------------------------------------------------------------------------------------

class ActiveSites:
    """A set of active voxels of a 3-D grid; the conv kernel axes follow `coords`' columns.

    coords: [N, 3] int64 (a0, a1, a2) with 0 <= a_i < shape[i].
    """

    def __init__(self, coords: torch.Tensor, shape: Sequence[int]):
        self.coords = coords.long()
        self.shape = tuple(int(s) for s in shape)
        self.n = self.coords.shape[0]
        self._table = None
        self._nbr = {}

    def _lookup(self) -> torch.Tensor:
        if self._table is None:
            s0, s1, s2 = self.shape
            table = torch.full((s0 * s1 * s2,), -1, dtype=torch.long)
            c = self.coords
            table[(c[:, 0] * s1 + c[:, 1]) * s2 + c[:, 2]] = torch.arange(self.n)
            self._table = table
        return self._table

    def neighbours(self, k: int) -> torch.Tensor:
        """[k^3, N] row of site index (or N = 'none') at offset (o - k//2) per axis, the
        offsets enumerated with the last axis fastest, matching the kernel's memory order."""
        if k not in self._nbr:
            s0, s1, s2 = self.shape
            table = self._lookup()
            r = k // 2
            rows = []
            for d0 in range(-r, r + 1):
                for d1 in range(-r, r + 1):
                    for d2 in range(-r, r + 1):
                        q = self.coords + torch.tensor([d0, d1, d2])
                        inside = ((q >= 0) & (q < torch.tensor(self.shape))).all(dim=1)
                        flat = (q[:, 0].clamp(0, s0 - 1) * s1 + q[:, 1].clamp(0, s1 - 1)) * s2 \
                            + q[:, 2].clamp(0, s2 - 1)
                        hit = torch.where(inside, table[flat], torch.full_like(flat, -1))
                        rows.append(torch.where(hit >= 0, hit, torch.full_like(hit, self.n)))
            self._nbr[k] = torch.stack(rows)
        return self._nbr[k]


def subm_conv(sd: StateDict, key: str, feats: torch.Tensor, sites: ActiveSites) -> torch.Tensor:
    """Submanifold sparse convolution without bias: outputs only at the input sites.

    Weight [C_out, k, k, k, C_in]; output at site p = sum over kernel offsets o of
    W[:, o, :] @ f(p + o - k//2) (cross-correlation, like a dense Conv3d with padding k//2
    whose inactive inputs are zero).
    RELEASED QUIRK (spconv's k=1 path): a 1x1x1 kernel is applied as
    feats @ W.reshape(C_in, C_out), i.e. the stored [C_out, C_in] matrix read transposed.
    """
    w = sd[key]
    c_out, k = w.shape[0], w.shape[1]
    c_in = w.shape[-1]
    if k == 1:
        return feats @ w.reshape(c_in, c_out)
    nbr = sites.neighbours(k)
    padded = torch.cat([feats, feats.new_zeros(1, c_in)], dim=0)
    wk = w.reshape(c_out, k * k * k, c_in)
    out = feats.new_zeros(sites.n, c_out)
    for o in range(k * k * k):
        out += padded[nbr[o]] @ wk[:, o, :].t()
    return out


def sparse_basic_block(sd: StateDict, p: str, feats: torch.Tensor, sites: ActiveSites):
    """SGN's sparse residual block: BN(1x1) + BN(3x3(LReLU(BN(3x3)))), then LeakyReLU 0.1."""
    skip = batch_norm(sd, p + ".layers_in.1", subm_conv(sd, p + ".layers_in.0.weight", feats, sites))
    y = batch_norm(sd, p + ".layers.1", subm_conv(sd, p + ".layers.0.weight", feats, sites))
    y = F.leaky_relu(y, 0.1)
    y = batch_norm(sd, p + ".layers.4", subm_conv(sd, p + ".layers.3.weight", y, sites))
    return F.leaky_relu(skip + y, 0.1)


def group_ids(coords: torch.Tensor, divisor: int, shape: Sequence[int]) -> Tuple[torch.Tensor, int]:
    """Group index of each site when coordinates are floor-divided by `divisor`; groups
    numbered in lexicographic order of the divided coordinates (as torch.unique sorts)."""
    q = torch.div(coords, divisor, rounding_mode="floor")
    s1 = shape[1] // divisor + 1
    s2 = shape[2] // divisor + 1
    key = (q[:, 0] * s1 + q[:, 1]) * s2 + q[:, 2]
    _, inv = torch.unique(key, return_inverse=True)
    return inv, int(inv.max().item()) + 1 if inv.numel() else 0


def segment_mean(x: torch.Tensor, inv: torch.Tensor, n: int) -> torch.Tensor:
    s = x.new_zeros(n, x.shape[1]).index_add_(0, inv, x)
    cnt = torch.bincount(inv, minlength=n).to(x.dtype).clamp(min=1)
    return s / cnt[:, None]


def segment_max(x: torch.Tensor, inv: torch.Tensor, n: int) -> torch.Tensor:
    out = x.new_full((n, x.shape[1]), -math.inf)
    return out.scatter_reduce_(0, inv[:, None].expand_as(x), x, reduce="amax", include_self=True)


def multi_scale_projection(sd: StateDict, p: str, feats: torch.Tensor, sites: ActiveSites,
                           scales=(2, 4, 6, 8)) -> torch.Tensor:
    """SGN's SGFE: per scale s, mean of the reduced features over the s^3 cell of each site,
    an FC, gated by sigmoid attention from their sum; output MLP over [reduced, fused]."""
    reduced = F.relu(linear(sd, p + ".feature_reduce", feats))
    per_scale = []
    for j, s in enumerate(scales):
        inv, n = group_ids(sites.coords, s, sites.shape)
        pooled = segment_mean(reduced, inv, n)
        per_scale.append(F.relu(linear(sd, f"{p}.fc_list.{j}.0", pooled))[inv])
    stacked = torch.stack(per_scale, dim=1)                         # [N, S, C/2]
    z = F.relu(linear(sd, p + ".fc.0", stacked.sum(dim=1), bias=False))
    gates = torch.sigmoid(torch.stack([linear(sd, f"{p}.fcs.{j}.0", z)
                                       for j in range(len(scales))], dim=1))
    fused = linear(sd, p + ".out_fc", (stacked * gates).sum(dim=1), bias=False)
    h = F.relu(linear(sd, p + ".linear_output.0", torch.cat([reduced, fused], dim=1), bias=False))
    return linear(sd, p + ".linear_output.2", h)
    # (scale_selection.* exists in the checkpoint and is never used by the forward)


# --------------------------------------------------------------------------------------
# Depth branch (SGNHeadOcc)
# --------------------------------------------------------------------------------------

def voxelise_points(cfg: NetConfig, points: torch.Tensor):
    """Keep points strictly inside the range (1e-4 margin), voxel index trunc(n (p-lo)/(hi-lo))
    in float32; returns (points kept [M,3], voxel of each point [M,3], unique voxels [V,3] in
    lexicographic (x,y,z) order, inverse [M])."""
    pr = cfg.point_range
    lo, hi = pr[:3], pr[3:]
    grid = cfg.label_grid
    keep = torch.ones(points.shape[0], dtype=torch.bool)
    for a in range(3):
        keep &= (points[:, a] > lo[a] + 0.0001) & (points[:, a] < hi[a] - 0.0001)
    pts = points[keep]
    if pts.shape[0] < 10:
        # released: 10 random points in [0, 1)^3 (nondeterministic there; seeded here)
        g = torch.Generator().manual_seed(0)
        pts = torch.ones((10, 3)) * torch.rand((10, 3), generator=g)
    vox = torch.stack([(grid[a] * (pts[:, a] - lo[a]) / (hi[a] - lo[a])).long()
                       for a in range(3)], dim=1)
    uniq, inv = torch.unique(vox, dim=0, return_inverse=True)
    return pts, vox, uniq, inv


def point_features(cfg: NetConfig, pts: torch.Tensor, vox: torch.Tensor, inv: torch.Tensor,
                   n_vox: int) -> torch.Tensor:
    """9 features per point: xyz, xyz minus its voxel's point mean, xyz minus the voxel's
    corner. RELEASED QUIRK: the last three are named a centre offset but use the corner."""
    mean = segment_mean(pts, inv, n_vox)[inv]
    pr = cfg.point_range
    rng = torch.tensor([[pr[0], pr[3]], [pr[1], pr[4]], [pr[2], pr[5]]], dtype=torch.float32)
    cell = (rng[:, 1] - rng[:, 0]) / torch.tensor(cfg.label_grid, dtype=torch.float32)
    corner = vox * cell + rng[:, 0]
    return torch.cat([pts, pts - mean, pts - corner], dim=1)


def depth_branch(sd: StateDict, cfg: NetConfig, points: torch.Tensor, trace: dict):
    """Pseudo-LiDAR points [N, 3] -> occupancy logit [1, 1, Xh, Yh, Zh] and the 8-channel
    guidance feature [1, 8, Xh, Yh, Zh]."""
    p = "pts_bbox_head.pts_header"
    X, Y, Z = cfg.label_grid
    pts, vox, uniq, inv = voxelise_points(cfg, points)
    fea = point_features(cfg, pts, vox, inv, uniq.shape[0])
    pp = p + ".voxelize.PPmodel"
    h = linear(sd, pp + ".0", fea)
    h = F.relu(layer_norm(sd, pp + ".1", h))
    h = linear(sd, pp + ".3", h)
    vfeat = segment_mean(h, inv, uniq.shape[0])                      # [V, 16]
    trace["pts_voxels"] = uniq
    trace["pts_voxel_feats"] = vfeat
    # sparse stage on the point grid; kernel axes (x, y, z) as the coordinates are (x, y, z)
    sites = ActiveSites(uniq, (X, Y, Z))
    sm = p + ".voxelize.soft_model"
    f = vfeat
    for b in range(2):
        f = sparse_basic_block(sd, f"{sm}.conv_block.spconv_layers.{b}", f, sites)
    occ_pt = torch.sigmoid(multi_scale_projection(sd, sm + ".proj_block", f, sites))  # [V,1]
    dense = torch.zeros(X * Y * Z)
    dense[(uniq[:, 0] * Y + uniq[:, 1]) * Z + uniq[:, 2]] = occ_pt[:, 0]
    dense = dense.reshape(1, X, Y, Z)
    trace["pts_soft_occ"] = dense[0]
    bev = dense.permute(0, 3, 1, 2).contiguous()                     # [1, Z, X, Y]: z = channels
    # 2-D U-Net over the BEV plane (rows = x, columns = y)
    q = p
    e1 = F.relu(conv2d(sd, q + ".Encoder_block1.2",
                       F.relu(conv2d(sd, q + ".Encoder_block1.0", bev, padding=1)), padding=1))
    e2 = F.relu(conv2d(sd, q + ".Encoder_block2.3", F.relu(conv2d(
        sd, q + ".Encoder_block2.1", F.max_pool2d(e1, 2), padding=1)), padding=1))
    e3 = F.relu(conv2d(sd, q + ".Encoder_block3.3", F.relu(conv2d(
        sd, q + ".Encoder_block3.1", F.max_pool2d(e2, 2), padding=1)), padding=1))
    e4 = F.relu(conv2d(sd, q + ".Encoder_block4.3", F.relu(conv2d(
        sd, q + ".Encoder_block4.1", F.max_pool2d(e3, 2), padding=1)), padding=1))
    o8 = conv2d(sd, q + ".conv_out_scale_1_8", e4, padding=1)        # [1, 4, X/8, Y/8]

    def deconv(key, x, stride, padding):
        return F.conv_transpose2d(x, sd[key + ".weight"], sd[key + ".bias"], stride=stride,
                                  padding=padding)

    u4 = deconv(q + ".deconv1_8", o8, 2, 2)
    u4 = F.relu(conv2d(sd, q + ".conv1_4", torch.cat([u4, e3], dim=1), padding=1))
    o4 = conv2d(sd, q + ".conv_out_scale_1_4", u4, padding=1)        # [1, 8, X/4, Y/4]
    u2 = torch.cat([deconv(q + ".deconv1_4", o4, 2, 2), e2, deconv(q + ".deconv_1_8__1_2", o8, 4, 0)],
                   dim=1)
    u2 = F.relu(conv2d(sd, q + ".conv1_2", u2, padding=1))
    o2 = conv2d(sd, q + ".conv_out_scale_1_2", u2, padding=1)        # [1, 16, Xh, Yh]
    trace["pts_bev_1_2"] = o2[0]
    # (deconv_1_8__1_1 and deconv_1_4__1_1 are in the checkpoint but unused)
    # 3-D segmentation head on [1, 1, Zh, Xh, Yh]: conv kernel axes are (z, x, y) here
    sh = q + ".seg_head_1_2"
    x = F.relu(conv3d(sd, sh + ".conv0", o2.unsqueeze(1)))
    acc = None
    for i, dil in enumerate((1, 2, 3)):
        y = F.relu(batch_norm(sd, f"{sh}.bn1.{i}", conv3d(sd, f"{sh}.conv1.{i}", x, False, dil)))
        y = batch_norm(sd, f"{sh}.bn2.{i}", conv3d(sd, f"{sh}.conv2.{i}", y, False, dil))
        acc = y if acc is None else acc + y
    x = F.relu(acc + x)
    guide = F.relu(batch_norm(sd, sh + ".guidance_layer.1", conv3d(sd, sh + ".guidance_layer.0", x)))
    logit = conv3d(sd, sh + ".conv_classes", x)
    # back to (x, y, z) axis order
    return logit.permute(0, 1, 3, 4, 2).contiguous(), guide.permute(0, 1, 3, 4, 2).contiguous()


# --------------------------------------------------------------------------------------
# 3-D parts of the head
# --------------------------------------------------------------------------------------

def sgb(sd: StateDict, cfg: NetConfig, seed_feats: torch.Tensor, seed_xyz: torch.Tensor):
    """SGB over the seed voxels. The sparse grid is addressed (z, y, x): sparse conv kernels
    [C_out, kz, ky, kx, C_in]. Returns [S, 128]."""
    p = "pts_bbox_head.sgb"
    Xh, Yh, Zh = cfg.half_grid
    zyx = seed_xyz.flip(1)
    sites = ActiveSites(zyx, (Zh, Yh, Xh))
    f1 = sparse_basic_block(sd, p + ".conv_block.spconv_layers.0", seed_feats, sites)
    proj1 = multi_scale_projection(sd, p + ".proj_block", f1, sites)
    # x2 down-sampling: max over the seeds in each 2x2x2 cell, cells in lexicographic order
    inv, n = group_ids(zyx, 2, (Zh, Yh, Xh))
    down = segment_max(proj1, inv, n)
    cell = torch.zeros(n, 3, dtype=torch.long)
    cell[inv] = torch.div(zyx, 2, rounding_mode="floor")
    sites_d = ActiveSites(cell, (Zh // 2, Yh // 2, Xh // 2))
    f2 = sparse_basic_block(sd, p + ".conv_block_down.spconv_layers.0", down, sites_d)
    proj2 = multi_scale_projection(sd, p + ".proj_block_down", f2, sites_d)
    return linear(sd, p + ".fc_out", torch.cat([seed_feats, proj1, proj2[inv]], dim=1))


def mpac(sd: StateDict, p: str, x: torch.Tensor) -> torch.Tensor:
    """SGN's MPAC block (kernels 3/5/7 along each axis, softmax-weighted, residual).

    conv_mx gives 9 maps, read as [axis a, kernel i] = channel 3a + i with a = 0, 1, 2 the
    gates of the axis-0 (X), axis-1 (Y) and axis-2 (Z) passes. The passes run in the order
    Z (conv_1x1xk, kernel along the last axis), then Y (conv_1xkx1), then X (conv_kx1x1),
    each the gated sum over the three kernels of ReLU(conv).
    """
    b, c, d0, d1, d2 = x.shape
    gate = torch.softmax(conv3d(sd, p + ".conv_mx", x, bias=False).view(b, 3, 3, d0, d1, d2), dim=2)
    y = x
    for gate_axis, name in ((2, "conv_1x1xk"), (1, "conv_1xkx1"), (0, "conv_kx1x1")):
        acc = None
        for i in range(3):
            t = F.relu(conv3d(sd, f"{p}.{name}.{i}", y)) * gate[:, gate_axis, i].unsqueeze(1)
            acc = t if acc is None else acc + t
        y = acc
    return F.relu(y + x)


def aspp(sd: StateDict, p: str, x: torch.Tensor) -> torch.Tensor:
    r = conv3d(sd, p + ".reduce", x)
    branches = [conv3d(sd, f"{p}.aspp_{d}", r, dilation=d) for d in (1, 2, 4)]
    return F.relu(conv3d(sd, p + ".fusion", torch.cat(branches, dim=1)))


def sdb(sd: StateDict, p: str, x: torch.Tensor, depth: int) -> torch.Tensor:
    x = conv3d(sd, p + ".conv_in", x)
    for i in range(depth):
        x = mpac(sd, f"{p}.diffusion.{i}", x)
    return aspp(sd, p + ".aspp", x)


# --------------------------------------------------------------------------------------
# Prototype modules (PGSI, tail mining) as released
# --------------------------------------------------------------------------------------

def prototype_state(sd: StateDict, prefix: str) -> dict:
    return {
        "prototypes": sd[prefix + ".prototypes"],
        "initialized": sd[prefix + ".prototype_initialized"].bool(),
        "quality": sd[prefix + ".prototype_quality"],
        "step": int(sd[prefix + ".prototype_step"].item()),
        "alpha": sd[prefix + ".alpha_scalar"],
    }


def prototypes_in_use(ps: dict) -> bool:
    """The released gate: warm-up done, >= 70 % initialised, mean quality of the initialised
    ones >= 0.3."""
    if ps["step"] < PROTO_WARMUP or not bool(ps["initialized"].any()):
        return False
    ratio = float(ps["initialized"].float().mean())
    quality = float(ps["quality"][ps["initialized"]].mean())
    return ratio >= 0.7 and quality >= 0.3


def pgsi(ps: dict, feats: torch.Tensor, seed_mask_flat: torch.Tensor,
         aux_logit: torch.Tensor) -> torch.Tensor:
    """Released PGSI on [1, C, X, Y, Z]: for non-seed voxels whose auxiliary argmax is not
    empty, add alpha * softmax(cos / 0.2)-weighted prototypes. RELEASED QUIRK: released
    checkpoints leave the input prototypes at step 0, so this never runs."""
    if not prototypes_in_use(ps):
        return feats
    b, c = feats.shape[:2]
    prot = ps["prototypes"][ps["initialized"]]
    flat = feats.reshape(c, -1)
    sim = F.normalize(prot, dim=1) @ F.normalize(flat, dim=0)       # [K, N]
    weights = torch.softmax(sim / 0.2, dim=0)
    add = (weights.t() @ prot)                                       # [N, C]
    where = (~seed_mask_flat) & (aux_logit.argmax(dim=1).reshape(-1) != 0)
    out = flat.t().clone()
    out[where] += ps["alpha"] * add[where]
    return out.t().reshape(feats.shape)


def tail_mining(sd: StateDict, cfg: NetConfig, ps_tail: dict, feats: torch.Tensor,
                k: int, trace: dict) -> torch.Tensor:
    """Released PGTM at inference on [1, 128, X, Y, Z]: rank voxels by their best cosine to
    the tail prototypes, take the first k, add proto_adapter(softmax(10 cos)-weighted
    prototypes) to them.

    RELEASED QUIRK: with the released (zero) tail prototypes every similarity is exactly 0,
    so the k voxels are decided by the sort's tie-breaking alone ("stable": the k lowest flat
    indices; "torch": torch's default CPU sort as released), and each picked voxel gets the
    same constant proto_adapter(0) = W2 relu(b1) + b2.
    """
    p = "pts_bbox_head.tail_voxel_selector"
    c = feats.shape[1]
    n = feats[0, 0].numel()
    tail_idx = torch.tensor([i - 1 for i in cfg.tail_class_ids], dtype=torch.long)
    prot = ps_tail["prototypes"][tail_idx]
    prot_n = F.normalize(prot, p=2, dim=1)
    flat = feats.reshape(c, n).t()                                   # [N, C]
    sim = torch.einsum("nc,kc->nk", F.normalize(flat, p=2, dim=1), prot_n)
    best = sim.max(dim=1).values
    k = min(k, n)
    if cfg.tail_tie_break == "stable":
        order = torch.sort(best, descending=True, stable=True).indices
    else:
        order = torch.sort(best, descending=True).indices
    chosen = order[:k]
    trace["tail_indices"] = chosen
    sel = flat[chosen]
    w = torch.softmax((F.normalize(sel, p=2, dim=1) @ prot_n.t()) * 10.0, dim=1)
    signal = w @ prot
    h = F.relu(linear(sd, p + ".proto_adapter.0", signal))
    residual = linear(sd, p + ".proto_adapter.2", h)
    out = flat.clone()
    out[chosen] += residual
    return out.t().reshape(feats.shape)


# --------------------------------------------------------------------------------------
# EchoOOD as released (the head's test step with ood_flag)
# --------------------------------------------------------------------------------------

def echo_ood(logits: torch.Tensor, feats: torch.Tensor, out_prototypes: torch.Tensor,
             n_classes: int) -> Dict[str, torch.Tensor]:
    """logits [K, X, Y, Z], refined features [C, X, Y, Z] at the label grid, output-module
    prototypes [K-1, C]. Returns the fused map and its three cues, each [X, Y, Z].

    * pred_sm = argmax(softmax(logits)) (prototype cues), pred_lg = argmax(logits) (logit
      cue, empty mask); both first-index on ties.
    * global: 1 - cos(x, p[pred_sm]) with a zero vector for pred_sm == 0 (uninitialised
      prototypes are used as they are); one min-max over the grid if max > min.
    * local prototype: voxels with 1 - (p1 - p2) < 0.9 of the softmax build a per-class mean
      feature (classes 1..K-1 by pred_sm; zero if none); 1 - cos(x, mean[pred_sm]); min-max
      per pred_sm class over that class's voxels (0 for a one-voxel or flat class), 0 where
      pred_sm == 0.
    * local logit: 1 - cos(l, mean(l) * 1) over the K logits of the voxel, where pred_lg > 0,
      else 0; one min-max over the grid if max > min.
    * fused = max of the three; then voxels with pred_lg == 0 get the fused grid minimum.
    """
    K = n_classes
    shape = logits.shape[1:]
    N = int(np.prod(shape))
    lg = logits.reshape(K, N)
    x = feats.reshape(feats.shape[0], N).t()                         # [N, C]
    prob = torch.softmax(lg, dim=0)
    pred_sm = prob.argmax(dim=0)
    pred_lg = torch.from_numpy(np.argmax(lg.numpy(), axis=0))

    def minmax(v: torch.Tensor) -> torch.Tensor:
        lo, hi = v.min(), v.max()
        return (v - lo) / (hi - lo) if hi > lo else v

    # global prototype cue
    table = torch.cat([torch.zeros(1, out_prototypes.shape[1]), out_prototypes], dim=0)
    g = minmax(1.0 - F.cosine_similarity(x, table[pred_sm], dim=-1))

    # local prototype cue
    top2 = torch.topk(prob, 2, dim=0).values
    unsure = (1.0 - (top2[0] - top2[1])) >= 0.9
    means = torch.zeros(K, x.shape[1])
    for c in range(1, K):
        sel = (pred_sm == c) & (~unsure)
        cnt = int(sel.sum())
        if cnt:
            means[c] = x[sel].sum(dim=0) / (torch.tensor(float(cnt)) + 1e-8)
    raw = 1.0 - F.cosine_similarity(x, means[pred_sm], dim=-1)
    loc = torch.zeros(N)
    for c in range(1, K):
        sel = pred_sm == c
        cnt = int(sel.sum())
        if cnt > 1:
            v = raw[sel]
            lo, hi = v.min(), v.max()
            if hi > lo:
                loc[sel] = (v - lo) / (hi - lo)

    # local logit cue
    mu = lg.mean(dim=0, keepdim=True)
    cue = 1.0 - F.cosine_similarity(lg, mu.expand_as(lg), dim=0)
    lgt = minmax(torch.where(pred_lg > 0, cue, torch.zeros_like(cue)))

    fused = torch.maximum(torch.maximum(lgt, g), loc)
    fused = torch.where(pred_lg == 0, fused.min(), fused)
    r = lambda t: t.reshape(shape)
    return {"echo_ood": r(fused), "echo_global": r(g), "echo_local_proto": r(loc),
            "echo_local_logit": r(lgt), "pred_softmax": r(pred_sm), "pred": r(pred_lg)}


# --------------------------------------------------------------------------------------
# The whole forward
# --------------------------------------------------------------------------------------

def seed_mask_from_logit(occ_logit: torch.Tensor) -> torch.Tensor:
    """Seeds = occupancy logit > 0; fewer than 2 seeds -> every voxel is a seed (released)."""
    m = occ_logit[0, 0] > 0
    if int(m.sum()) < 2:
        m = torch.ones_like(m)
    return m


@torch.no_grad()
def forward(sd_raw: Dict[str, torch.Tensor], cfg: NetConfig, rgb_u8: np.ndarray,
            points: np.ndarray, P2: np.ndarray, Tr: np.ndarray, heads: str = "aux",
            bn_recorder: Optional[dict] = None) -> dict:
    """Run the released inference on one frame.

    rgb_u8: uint8 [H0, W0, 3] RGB image (cropped here); points: float32 [N, >=3] pseudo-LiDAR
    in the velodyne frame (only x, y, z used); P2, Tr: 3x4 calibration matrices.
    heads: "none" skips the heads that do not reach the outputs, "aux" also evaluates the
    GroupNorm auxiliary head (input of PGSI), "all" adds the occupancy header and the sparse
    semantic header (training-only outputs).
    Returns a dict of float32 / integer tensors (the trace), see run_reference.py.
    """
    cfg.check()
    sd = StateDict(sd_raw, bn_recorder)
    hp = "pts_bbox_head"
    trace: dict = {}
    K = cfg.n_classes
    Xh, Yh, Zh = cfg.half_grid

    img = normalise_image(rgb_u8, cfg.image_hw)
    trace["image"] = img[0]
    c4 = image_backbone(sd, img, trace)
    fpn = image_neck(sd, c4)
    trace["img_feat"] = fpn[0]

    gather, pix, fov = view_transform_index(cfg, P2, Tr, fpn.shape[2:])
    trace["vt_pixel"] = torch.from_numpy(pix)
    trace["vt_fov"] = torch.from_numpy(fov)
    trace["vt_gather"] = torch.from_numpy(gather)
    x3d = lift(fpn, gather, cfg.half_grid)
    trace["x3d_view"] = x3d[0]
    x3d = conv3d(sd, hp + ".bottleneck", x3d)
    trace["x3d_bottleneck"] = x3d[0]
    if heads == "all":
        o = sdb(sd, hp + ".occ_header.0", x3d, depth=1)
        trace["occ_header_logit"] = conv3d(sd, hp + ".occ_header.1", o)[0, 0]

    pts = torch.from_numpy(np.ascontiguousarray(points[:, :3], dtype=np.float32))
    trace["points"] = pts
    occ_logit, guide = depth_branch(sd, cfg, pts, trace)
    trace["occ_logit"] = occ_logit[0, 0]
    trace["occ_guidance"] = guide[0]

    seeds = seed_mask_from_logit(occ_logit)
    seed_flat = seeds.reshape(-1)
    trace["seed_mask"] = seeds
    seed_idx = torch.nonzero(seed_flat).squeeze(1)                   # ascending flat order
    rest_idx = torch.nonzero(~seed_flat).squeeze(1)
    flat3d = x3d[0].reshape(EMBED, -1)
    seed_xyz = torch.stack([seed_idx // (Yh * Zh), (seed_idx // Zh) % Yh, seed_idx % Zh], dim=1)
    seed_out = sgb(sd, cfg, flat3d[:, seed_idx].t().contiguous(), seed_xyz)
    trace["sgb_out"] = seed_out
    if heads == "all":
        trace["sem_logit_seeds"] = linear(sd, hp + ".sem_header.mlp_head.1",
                                          layer_norm(sd, hp + ".sem_header.mlp_head.0", seed_out))
    mp = hp + ".mlp_prior"
    prior = linear(sd, mp + ".0", flat3d[:, rest_idx].t())
    prior = linear(sd, mp + ".3", F.leaky_relu(layer_norm(sd, mp + ".1", prior), 0.01))
    vox = torch.empty(Xh * Yh * Zh, EMBED)
    vox[seed_idx] = seed_out
    vox[rest_idx] = prior
    vox = vox.t().reshape(1, EMBED, Xh, Yh, Zh).contiguous()
    trace["vox_after_sgb"] = vox[0]

    # input prototypes: the released state dict holds the shared module twice; loading
    # leaves the tail selector's copy in force (it is loaded last)
    ps_in = prototype_state(sd, hp + ".tail_voxel_selector.prototype_module")
    ps_out = prototype_state(sd, hp + ".output_prototype_module")
    aux = None
    if heads in ("aux", "all") or prototypes_in_use(ps_in):
        a = conv3d(sd, hp + ".aux_occ_head.0", vox)
        a = F.relu(F.group_norm(a, 32, sd[hp + ".aux_occ_head.1.weight"],
                                sd[hp + ".aux_occ_head.1.bias"], 1e-5))
        aux = conv3d(sd, hp + ".aux_occ_head.3", a)
        trace["aux_occ_logit"] = aux[0]
    vox = pgsi(ps_in, vox, seed_flat, aux) if aux is not None else vox
    trace["pgsi_applied"] = torch.tensor(prototypes_in_use(ps_in))

    n_seed = seed_flat.sum()
    k = int((n_seed.float() * cfg.tail_ratio).long().item())
    k = max(k, int(sd[hp + ".tail_voxel_selector.min_tail_voxels"].item()))
    if prototypes_in_use(ps_out):                 # released: gated by the OUTPUT module
        vox = tail_mining(sd, cfg, ps_in, vox, k, trace)
    trace["vox_after_tail"] = vox[0]

    vox = torch.cat([vox, guide], dim=1)                             # 128 + 8 channels
    vox = sdb(sd, hp + ".sdb", vox, depth=3)
    trace["sdb_out"] = vox[0]
    full = F.interpolate(vox, scale_factor=2, mode="trilinear", align_corners=True)
    trace["feats_full"] = full[0]
    C = full.shape[1]
    X, Y, Z = cfg.label_grid
    h = full[0].reshape(C, -1).t()
    h = layer_norm(sd, hp + ".ssc_header.mlp_head.0", h)
    logits = linear(sd, hp + ".ssc_header.mlp_head.1", h).t().reshape(K, X, Y, Z).contiguous()
    trace["ssc_logits"] = logits

    # the released test step re-samples the features to 256x256x32 (align_corners=False),
    # an exact copy at full size; at the small size the label grid is used instead
    echo = echo_ood(logits, full[0], ps_out["prototypes"], K)
    trace.update(echo)
    return trace
