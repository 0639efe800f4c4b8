#!/usr/bin/env python3
"""Memory and speed of amrcast.from_yt (docs/performance.md, "Python: from_yt").

Usage: python3 tools/bench_python.py [--dir DIR] [--base N] [--amrcast BIN]

Makes a two-level hierarchy with yt.load_amr_grids (level 0: N^3 cells in 8
grids; level 1: the central N^3 cells of the level-1 index space in 8 grids;
2 N^3 cells, 3.4e7 for N = 256), writes it as GDF (the dataset yt then loads
from disk, as any frontend would), and measures, each in a fresh process:

  yt alone      yt.load + reading every grid's field (g[f], g.clear_data()):
                yt's own time and peak RSS
  from_yt       the same reads through amrcast.from_yt (then write_vdb)
  gdf + convert yt's write_to_gdf of the loaded dataset, then `amrcast convert`

Peak RSS is VmHWM of the process (after from_yt, and at the end, after
write_vdb; for convert, of the driver's only child). Prints
one JSON object. Needs the release wheel (pip install ./python) and the
release CLI (cargo build --release) for figures worth quoting.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make(path, n):
    """Writes the benchmark hierarchy to `path` (GDF); returns its cell count."""
    import numpy as np
    import yt
    from yt.utilities.grid_data_format.writer import write_to_gdf

    yt.set_log_level(40)
    rng = np.random.default_rng(7)
    grids = []
    h = n // 2
    for level, origin, size in [(0, 0, n), (1, n // 2, n)]:
        cells = n * 2**level
        for i in range(8):
            lo = [origin + (i >> a & 1) * h for a in range(3)]
            le = [v / cells for v in lo]
            re = [(v + h) / cells for v in lo]
            x, y, z = np.meshgrid(*[(lo[a] + np.arange(h) + 0.5) / cells for a in range(3)], indexing="ij")
            r2 = (x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2
            d = np.exp(-r2 / 0.02) * 1e3 + rng.uniform(0.0, 1e-3, (h, h, h))
            grids.append(dict(left_edge=le, right_edge=re, level=level, dimensions=[h] * 3, density=(d, "g/cm**3")))
    ds = yt.load_amr_grids(grids, [n] * 3, refine_by=2, length_unit="kpc", periodicity=(False,) * 3)
    write_to_gdf(ds, path, overwrite=True)
    return 16 * h**3


CHILD = r"""
import json, os, sys, time
import yt
yt.set_log_level(40)
mode, gdf, out = sys.argv[1], sys.argv[2], sys.argv[3]
def rss(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
t0 = time.perf_counter()
ds = yt.load(gdf)
ds.index
base = rss("VmRSS:")
r = {"load_s": time.perf_counter() - t0, "rss_after_load": base}
t = time.perf_counter()
if mode == "yt":
    for g in ds.index.grids:
        g[("gdf", "density")]
        g.clear_data()
    r["read_s"] = time.perf_counter() - t
elif mode == "from_yt":
    import amrcast
    h = amrcast.from_yt(ds, fields=["density"])
    r["from_yt_s"] = time.perf_counter() - t
    r["cells"] = h.total_cells
    r["peak_rss_after_from_yt"] = rss("VmHWM:")
    t = time.perf_counter()
    h.write_vdb(out)
    r["write_vdb_s"] = time.perf_counter() - t
elif mode == "gdf":
    from yt.utilities.grid_data_format.writer import write_to_gdf
    write_to_gdf(ds, out, overwrite=True)
    r["write_to_gdf_s"] = time.perf_counter() - t
r["peak_rss"] = rss("VmHWM:")
print(json.dumps(r))
"""


def child(mode, gdf, out):
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CHILD, mode, gdf, out], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{mode}: {p.stderr}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    r["process_s"] = time.perf_counter() - t
    return r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=None)
    ap.add_argument("--base", type=int, default=256)
    ap.add_argument("--amrcast", default=os.path.join(ROOT, "target", "release", "amrcast"))
    a = ap.parse_args()
    d = a.dir or tempfile.mkdtemp(prefix="bench_python.")
    os.makedirs(d, exist_ok=True)
    gdf = os.path.join(d, "bench.gdf")
    t = time.perf_counter()
    cells = make(gdf, a.base) if not os.path.exists(gdf) else 2 * a.base**3
    out = {"cells": cells, "field_bytes_f64": 8 * cells, "field_bytes_f32": 4 * cells, "make_s": time.perf_counter() - t}
    out["yt"] = child("yt", gdf, "")
    out["from_yt"] = child("from_yt", gdf, os.path.join(d, "py.vdb"))
    out["gdf"] = child("gdf", gdf, os.path.join(d, "copy.gdf"))
    # convert's peak RSS: a fresh process whose only child is convert.
    t = time.perf_counter()
    probe = (
        "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    cmd = [a.amrcast, "convert", os.path.join(d, "copy.gdf"), "-o", os.path.join(d, "cli.vdb"), "--quiet"]
    kib = subprocess.run([sys.executable, "-c", probe, *cmd], check=True, capture_output=True, text=True).stdout
    out["convert"] = {"s": time.perf_counter() - t, "peak_rss": int(kib.split()[-1]) * 1024}
    y, f = out["yt"], out["from_yt"]
    out["from_yt_extra_peak_over_yt"] = f["peak_rss_after_from_yt"] - y["peak_rss"]
    out["from_yt_and_write_vdb_extra_peak_over_yt"] = f["peak_rss"] - y["peak_rss"]
    out["extra_over_field_f64"] = out["from_yt_extra_peak_over_yt"] / out["field_bytes_f64"]
    out["extra_over_field_f32"] = out["from_yt_extra_peak_over_yt"] / out["field_bytes_f32"]
    out["from_yt_plus_write_vdb_s"] = f["from_yt_s"] + f["write_vdb_s"]
    out["gdf_plus_convert_s"] = out["gdf"]["write_to_gdf_s"] + out["convert"]["s"]
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
