#!/usr/bin/env bash
# scripts/gpu-check.sh: one short GPU run (under 10 minutes) of the proood pipeline with
# device = "cuda": builds proood against the machine's libtorch, writes a few synthetic
# full-size frames, runs the `tiny`, `sgn-dense` and released `proood-sgn` networks through
# `proood run --device cuda` and prints fps (profile.json) and the GPU memory used (peak of
# nvidia-smi samples) per model.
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

run_model() { # NAME CHECKPOINT
    local name="$1" ckpt="$2" log="$OUT/$1-nvidia-smi.csv"
    nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 200 >"$log" 2>/dev/null &
    local smi=$!
    local rc=0
    timeout 150 "$BIN" run --data "$OUT/data" --sequences 07 --model "$ckpt" --out "$OUT/run-$name" --device cuda >"$OUT/run-$name.log" 2>&1 || rc=$?
    kill "$smi" 2>/dev/null || true
    wait "$smi" 2>/dev/null || true
    if [ "$rc" -ne 0 ]; then tail -20 "$OUT/run-$name.log" >&2; fail "proood run of $name on cuda failed (exit $rc)"; fi
    python3 - "$name" "$OUT/run-$name/profile.json" "$log" <<'PY'
import json, sys
name, profile, smi = sys.argv[1:4]
p = json.load(open(profile))
run = p["run"]
slow = run.get("slowest_stage") or {}
peak = max([int(l) for l in open(smi) if l.strip().isdigit()] or [0])
print(f"gpu-check: {name}: {run['frames']} frames, {run['fps']:.2f} fps, slowest stage {slow.get('stage')} "
      f"({slow.get('mean_busy_ms', 0):.1f} ms busy/frame), GPU memory peak {peak} MiB (nvidia-smi, all processes)")
for s in p["stages"]:
    print(f"    {s['stage']:9s} {s['device'] or '-':6s} busy {1e3 * s['busy_s'] / max(s['frames'], 1):8.1f} ms/frame")
PY
}
run_model tiny models/tiny.safetensors
run_model sgn-dense "$OUT/sgn-dense.safetensors"
run_model proood-sgn "$OUT/proood-sgn.safetensors"
echo "gpu-check: done; record the lines above in BENCHMARKS.md with the GPU named ($GPU)"
