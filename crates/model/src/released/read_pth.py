"""Reads a released (mmcv) checkpoint and writes its state dict as a plain safetensors file.

Run by `proood model import` with a Python that has torch (the project's venv):

    python3 read_pth.py SOURCE.pth OUT.safetensors

The checkpoint is read with torch.load(weights_only=True): no code in it runs. Every tensor
of 'state_dict' is written under its own name, unchanged (float32, int64 and bool only);
'meta' (the training config text and versions) goes into the safetensors metadata as
JSON. Anything else is an error on stderr and exit code 2; nothing is written then.
"""
import json
import os
import struct
import sys


def fail(message):
    sys.stderr.write(message + "\n")
    sys.exit(2)


def main():
    if len(sys.argv) != 3:
        fail("usage: read_pth.py SOURCE.pth OUT.safetensors")
    src, out = sys.argv[1], sys.argv[2]
    try:
        import torch
    except ImportError as e:
        fail(f"this Python has no torch ({e}); run with the project's venv (scripts/env.sh sets PROOOD_PYTHON)")
    try:
        ck = torch.load(src, map_location="cpu", weights_only=True)
    except Exception as e:  # any unreadable file: truncated, not a checkpoint, not a pickle
        fail(f"{src}: not a readable PyTorch checkpoint: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    if not isinstance(ck, dict):
        fail(f"{src}: the checkpoint holds a {type(ck).__name__}, not a dict with 'state_dict'")
    sd = ck.get("state_dict", None)
    if sd is None:
        keys = ", ".join(sorted(map(str, ck.keys()))[:8])
        fail(f"{src}: no 'state_dict' in the checkpoint (it holds: {keys}); an mmcv checkpoint is {{'meta': ..., 'state_dict': ...}}")
    if not isinstance(sd, dict):
        fail(f"{src}: 'state_dict' is a {type(sd).__name__}, not a dict of tensors")
    kinds = {torch.float32: "F32", torch.int64: "I64", torch.bool: "BOOL"}
    header, blobs, offset = {}, [], 0
    for name, t in sd.items():
        if not isinstance(t, torch.Tensor):
            fail(f"{src}: state_dict entry {name!r} is a {type(t).__name__}, not a tensor")
        if t.dtype not in kinds:
            fail(f"{src}: state_dict entry {name!r} is {t.dtype}; a released checkpoint holds float32, int64 and bool only")
        data = t.detach().contiguous().cpu().numpy().tobytes()
        header[name] = {"dtype": kinds[t.dtype], "shape": list(t.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    meta = ck.get("meta", {})
    try:
        meta_text = json.dumps(meta, default=str)
    except Exception:  # noqa: BLE001
        meta_text = json.dumps(str(meta))
    header["__metadata__"] = {"proood.source.meta": meta_text}
    head = json.dumps(header, separators=(",", ":")).encode()
    head += b" " * ((8 - len(head) % 8) % 8)
    tmp = out + ".tmp-%d" % os.getpid()
    try:
        with open(tmp, "wb") as f:
            f.write(struct.pack("<Q", len(head)))
            f.write(head)
            for b in blobs:
                f.write(b)
        os.replace(tmp, out)
    except OSError as e:
        try:
            os.remove(tmp)
        except OSError:
            pass
        fail(f"{out}: {e}")


if __name__ == "__main__":
    main()
