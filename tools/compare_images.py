#!/usr/bin/env python3
"""Compare two renders: amrcast EXRs (float or half) and/or yt .npy images.

Usage:
    python3 tools/compare_images.py TEST REFERENCE [--channels R|RGB] [--mode rel|err]
                                    [--orient] [--json]

TEST and REFERENCE are .exr (amrcast; channels R, G, B of the default view, which are
premultiplied) or .npy (tools/yt_render.py; shape (N, N) or (N, N, 3), already in
amrcast's layout: row 0 = top).  Both must have the same size.

--mode rel (default, for "same image" comparisons with yt):
    l1_rel       sum |t - r| / sum |r|
    max_rel      max |t - r| / |r| over the pixels with r > 1% of max(r)
    mean_ratio   mean of t / r over the same pixels
    worst        pixel (x, y) of max_rel, with both values
--mode err (for the speed-vs-error study; errors relative to the reference's peak):
    mean_abs     mean |t - r| / max(r) over all pixels and channels
    max_abs      max  |t - r| / max(r), and where
--orient
    also evaluates l1_rel for the 8 flips/transposes of TEST, so a layout mistake shows
    as another orientation winning ("identity" should be best).

Prints one line of text, or one JSON object with --json.
"""

import argparse
import json
import sys

import numpy as np


def load(path, channels):
    if path.endswith(".npy"):
        a = np.load(path).astype(np.float64)
        if a.ndim == 2:
            a = a[:, :, None]
        return a[:, :, : len(channels)] if a.shape[2] >= len(channels) else a
    import OpenEXR

    f = OpenEXR.File(path, separate_channels=True)
    ch = f.parts[0].channels
    return np.stack([np.asarray(ch[c].pixels, dtype=np.float64) for c in channels], axis=-1)


ORIENTS = {
    "identity": lambda a: a,
    "flip_rows": lambda a: a[::-1],
    "flip_cols": lambda a: a[:, ::-1],
    "rot180": lambda a: a[::-1, ::-1],
    "transpose": lambda a: np.swapaxes(a, 0, 1),
    "transpose_flip_rows": lambda a: np.swapaxes(a, 0, 1)[::-1],
    "transpose_flip_cols": lambda a: np.swapaxes(a, 0, 1)[:, ::-1],
    "antitranspose": lambda a: np.swapaxes(a[::-1, ::-1], 0, 1),
}


def rel(t, r):
    d = np.abs(t - r)
    l1 = d.sum() / np.abs(r).sum()
    mask = r > 0.01 * r.max()
    q = d[mask] / np.abs(r[mask])
    i = int(np.argmax(q))
    idx = np.argwhere(mask)[i]
    return {
        "l1_rel": float(l1),
        "max_rel": float(q[i]),
        "mean_ratio": float(np.mean(t[mask] / r[mask])),
        "pixels_compared": int(mask.sum()),
        "worst": {"x": int(idx[1]), "y": int(idx[0]), "channel": int(idx[2]),
                  "test": float(t[tuple(idx)]), "ref": float(r[tuple(idx)])},
    }


def err(t, r):
    peak = r.max()
    d = np.abs(t - r) / peak
    idx = np.unravel_index(int(np.argmax(d)), d.shape)
    return {"mean_abs": float(d.mean()), "max_abs": float(d.max()),
            "worst": {"x": int(idx[1]), "y": int(idx[0]), "channel": int(idx[2])}, "ref_peak": float(peak)}


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("test")
    ap.add_argument("ref")
    ap.add_argument("--channels", default="R")
    ap.add_argument("--mode", choices=["rel", "err"], default="rel")
    ap.add_argument("--orient", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv[1:])
    t, r = load(a.test, a.channels), load(a.ref, a.channels)
    if t.shape != r.shape:
        sys.exit(f"compare_images.py: shapes differ: {a.test} {t.shape}, {a.ref} {r.shape}")
    if not (np.isfinite(t).all() and np.isfinite(r).all()):
        sys.exit("compare_images.py: non-finite pixels")
    out = rel(t, r) if a.mode == "rel" else err(t, r)
    if a.orient:
        out["orient_l1_rel"] = {k: float(np.abs(f(t) - r).sum() / np.abs(r).sum())
                                for k, f in ORIENTS.items() if f(t).shape == r.shape}
    if a.json:
        print(json.dumps(out))
    else:
        print(" ".join(f"{k}={v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
