#!/usr/bin/env bash
# scripts/gpu-check.sh: one short GPU run (under 10 minutes) of the proood pipeline with
# device = "cuda": builds proood against the machine's libtorch, writes a few synthetic
# full-size frames, runs the `tiny`, `sgn-dense` and released `proood-sgn` networks through
# `proood run --device cuda` (the released one at fp32 and at `--precision bf16`) and prints
# fps and per-stage busy time (profile.json), the GPU memory used (peak of nvidia-smi
# samples) and the run's IoU / mIoU / AuROC / AuPRC_r (report.json) per model, then how far
# bf16's metrics and maps are from fp32's.
#
#   scripts/gpu-check.sh [FRAMES]        (default 16 frames; output under out/gpu-check/)
#
# libtorch: a torch with CUDA already installed for `python3` (the GPU machines carry their
# own; its version may differ from the 2.15 tch 0.27 is made for, so the version check is
# bypassed), else the project's venv from scripts/env.sh. The `sgn-dense` checkpoint is made by
# one training step on the synthetic frames, the `proood-sgn` one is the seeded stand-in of the
# released checkpoint (scripts/reference/released_sgn/make_checkpoint.py) imported with
# `proood model import`: fps and memory only, never accuracy.
# Without an NVIDIA GPU it stops at once with exit code 2 and says why.
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES="${1:-16}"
OUT="out/gpu-check"
fail() { echo "gpu-check: error: $*" >&2; exit 2; }

command -v nvidia-smi >/dev/null 2>&1 || fail "nvidia-smi not found: this script needs a machine with an NVIDIA GPU and its driver"
GPU="$(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null | head -1)" \
    || fail "nvidia-smi found no usable GPU"
[ -n "$GPU" ] || fail "nvidia-smi lists no GPU"
echo "gpu-check: GPU: $GPU"

# libtorch with CUDA.
if python3 -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' 2>/dev/null; then
    export LIBTORCH_USE_PYTORCH=1 LIBTORCH_BYPASS_VERSION_CHECK=1
    echo "gpu-check: libtorch from python3: torch $(python3 -c 'import torch; print(torch.__version__, "CUDA", torch.version.cuda)')"
else
    # shellcheck disable=SC1091
    source scripts/env.sh || fail "no CUDA torch for python3 and scripts/env.sh could not set up the venv"
    python3 -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' \
        || fail "torch $(python3 -c 'import torch; print(torch.__version__)') sees no CUDA device"
fi
export PROOOD_PYTHON="${PROOOD_PYTHON:-$(command -v python3)}"

mkdir -p "$(dirname "$OUT")"
echo "gpu-check: building (release) ..."
timeout 420 cargo build --release -j"$(nproc)" --bin proood >"$OUT.build.log" 2>&1 || { tail -30 "$OUT.build.log" >&2; fail "cargo build failed (log: $OUT.build.log)"; }
BIN="${CARGO_TARGET_DIR:-target}/release/proood"
rm -rf "$OUT"; mkdir -p "$OUT"

timeout 120 "$BIN" synth --out "$OUT/data" --sequences 07 --ood-sequences 07 --frames "$FRAMES" >/dev/null \
    || fail "proood synth failed"
timeout 120 "$BIN" train --data "$OUT/data" --sequences 07 --config sgn-dense --out "$OUT/sgn-dense.safetensors" --steps 1 --device cuda >"$OUT/sgn-dense-train.log" 2>&1 \
    || { tail -20 "$OUT/sgn-dense-train.log" >&2; fail "making the sgn-dense checkpoint (1 training step on cuda) failed"; }
timeout 180 "$PROOOD_PYTHON" scripts/reference/released_sgn/make_checkpoint.py "$OUT/proood_sgn_seeded.pth" \
    --calib-variant small --threads "$(nproc)" >"$OUT/proood-sgn-make.log" 2>&1 \
    || { tail -20 "$OUT/proood-sgn-make.log" >&2; fail "making the seeded released checkpoint failed (needs numpy beside torch)"; }
timeout 120 "$BIN" model import --from "$OUT/proood_sgn_seeded.pth" --out "$OUT/proood-sgn.safetensors" >"$OUT/proood-sgn-import.log" 2>&1 \
    || { tail -20 "$OUT/proood-sgn-import.log" >&2; fail "proood model import of the seeded released checkpoint failed"; }

run_model() { # NAME CHECKPOINT [EXTRA FLAGS of proood run]
    local name="$1" ckpt="$2" log="$OUT/$1-nvidia-smi.csv"
    shift 2
    nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 200 >"$log" 2>/dev/null &
    local smi=$!
    local rc=0
    timeout 150 "$BIN" run --data "$OUT/data" --sequences 07 --model "$ckpt" --out "$OUT/run-$name" --device cuda "$@" >"$OUT/run-$name.log" 2>&1 || rc=$?
    kill "$smi" 2>/dev/null || true
    wait "$smi" 2>/dev/null || true
    if [ "$rc" -ne 0 ]; then tail -20 "$OUT/run-$name.log" >&2; fail "proood run of $name on cuda failed (exit $rc)"; fi
    python3 - "$name" "$OUT/run-$name/profile.json" "$log" "$OUT/run-$name/report.json" <<'PY'
import json, sys
name, profile, smi, report = sys.argv[1:5]
p = json.load(open(profile))
r = json.load(open(report))
run = p["run"]
slow = run.get("slowest_stage") or {}
peak = max([int(l) for l in open(smi) if l.strip().isdigit()] or [0])
print(f"gpu-check: {name}: {run['frames']} frames, {run['fps']:.2f} fps, slowest stage {slow.get('stage')} "
      f"({slow.get('mean_busy_ms', 0):.1f} ms busy/frame), GPU memory peak {peak} MiB (nvidia-smi, all processes)")
for s in p["stages"]:
    print(f"    {s['stage']:9s} {s['device'] or '-':6s} {s.get('precision', 'fp32'):4s} busy {1e3 * s['busy_s'] / max(s['frames'], 1):8.1f} ms/frame")
ssc, ood = r["ssc"], r["ood"]
prc = " / ".join(f"{v:.4f}" for v in ood["auprc_r_standard"].values())
print(f"    IoU {ssc['iou']:.4f}, mIoU {ssc['miou']:.4f}, AuROC {ood['auroc']:.4f}, AuPRC_r {prc}")
PY
}
run_model tiny models/tiny.safetensors
run_model sgn-dense "$OUT/sgn-dense.safetensors"
run_model proood-sgn "$OUT/proood-sgn.safetensors"
run_model proood-sgn-bf16 "$OUT/proood-sgn.safetensors" --precision bf16
# bf16 against fp32: metric deltas (points) and the maps voxel by voxel.
python3 - "$OUT/run-proood-sgn" "$OUT/run-proood-sgn-bf16" <<'PY'
import glob, json, os, sys
import numpy as np
a, b = sys.argv[1:3]
ra, rb = (json.load(open(os.path.join(d, "report.json"))) for d in (a, b))
d = lambda x, y: 100.0 * (y - x)
print(f"gpu-check: proood-sgn bf16 - fp32 (points): IoU {d(ra['ssc']['iou'], rb['ssc']['iou']):+.2f}, "
      f"mIoU {d(ra['ssc']['miou'], rb['ssc']['miou']):+.2f}, AuROC {d(ra['ood']['auroc'], rb['ood']['auroc']):+.2f}")
same = total = 0
worst = mean = 0.0
for fa in sorted(glob.glob(os.path.join(a, "sequences/*/predictions/*.label"))):
    fb = fa.replace(a, b, 1)
    la, lb = np.fromfile(fa, np.uint16), np.fromfile(fb, np.uint16)
    same += int((la == lb).sum()); total += la.size
    oa = np.load(fa.replace("predictions", "ood").replace(".label", ".npy"))
    ob = np.load(fb.replace("predictions", "ood").replace(".label", ".npy"))
    worst = max(worst, float(np.abs(oa - ob).max())); mean += float(np.abs(oa - ob).mean())
n = len(glob.glob(os.path.join(a, "sequences/*/predictions/*.label")))
print(f"gpu-check: proood-sgn bf16 vs fp32: predictions agree on {100.0 * same / max(total, 1):.2f} % of voxels, "
      f"OOD map mean |diff| {mean / max(n, 1):.2e}, max {worst:.2e} (seeded weights: the image branch is "
      f"ill-conditioned, see docs/released-sgn.md)")
PY
echo "gpu-check: done; record the lines above in BENCHMARKS.md with the GPU named ($GPU)"
