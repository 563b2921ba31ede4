"""Independent numpy references for the proood-labelling tests.

  labelling_ref.py box2d CALIB_TXT W H XMIN YMIN ZMIN XMAX YMAX ZMAX
      -> "u_min v_min u_max v_max" of the 8 corners of the box projected through
         P2 @ [Tr; 0 0 0 1], clipped to the image (all corners must be in front).
  labelling_ref.py components SCORES_NPY X Y Z THRESHOLD MIN_VOXELS
      -> the sizes of the 26-connected components (scipy.ndimage.label) of score > THRESHOLD
         with at least MIN_VOXELS voxels, descending, space-separated.
  labelling_ref.py calibrate GT_NPY SCORES_NPY recall|precision TARGET
      -> "score precision recall tp fp" at the operating point: scores ranked descending,
         ties grouped; recall: first group reaching the target; precision: deepest group
         reaching it. GT 255 dropped, 20..254 positive.
"""
import sys
import numpy as np


def calib(path):
    rows = {}
    for line in open(path):
        if ":" not in line:
            continue
        k, v = line.split(":", 1)
        rows[k.strip()] = np.array([float(x) for x in v.split()]).reshape(3, 4)
    return rows


def box2d(args):
    rows = calib(args[0])
    w, h = float(args[1]), float(args[2])
    lo = np.array([float(x) for x in args[3:6]])
    hi = np.array([float(x) for x in args[6:9]])
    m = rows["P2"] @ np.vstack([rows["Tr"], [0, 0, 0, 1]])
    corners = np.array([[a, b, c, 1.0] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
    p = corners @ m.T
    assert (p[:, 2] > 0.1).all(), "test box must be in front of the camera"
    u, v = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    print(*(repr(float(x)) for x in (max(u.min(), 0.0), max(v.min(), 0.0), min(u.max(), w), min(v.max(), h))))


def calibrate(args):
    gt = np.load(args[0]).ravel()
    s = np.load(args[1]).ravel().astype(np.float32)
    keep = gt != 255
    gt, s = gt[keep], s[keep]
    pos = (gt >= 20) & (gt <= 254)
    uniq = np.unique(s)[::-1]
    P = pos.sum()
    best = None
    for u in uniq:
        sel = s >= u
        tp = int((sel & pos).sum())
        fp = int((sel & ~pos).sum())
        prec, rec = tp / (tp + fp), tp / P
        if args[2] == "recall" and rec >= float(args[3]):
            best = (u, prec, rec, tp, fp)
            break
        if args[2] == "precision" and prec >= float(args[3]):
            best = (u, prec, rec, tp, fp)
    u, prec, rec, tp, fp = best
    print(repr(float(u)), repr(float(prec)), repr(float(rec)), tp, fp)


def components(args):
    from scipy import ndimage
    s = np.load(args[0]).astype(np.float32).reshape(int(args[1]), int(args[2]), int(args[3]))
    labels, n = ndimage.label(s > float(args[4]), structure=np.ones((3, 3, 3)))
    sizes = np.bincount(labels.ravel())[1:]
    sizes = sorted((int(x) for x in sizes if x >= int(args[5])), reverse=True)
    print(" ".join(str(x) for x in sizes))


if __name__ == "__main__":
    {"box2d": box2d, "calibrate": calibrate, "components": components}[sys.argv[1]](sys.argv[2:])
