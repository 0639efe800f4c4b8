#!/usr/bin/env python3
"""Two amrcast builds on one scene, alternating, in one run: median render times and the
errors of each against a reference image (docs/performance.md quotes these "after the
table" measurements).

Usage:
    python3 tools/ab_render.py BIN_A BIN_B SCENE.toml REF.exr [--runs 3] [--threads 2] [--out DIR]

SCENE.toml must write one EXR output; each build's copy of it writes DIR/<a|b>.exr.
Errors as tools/bench_integrator.py: relative L1 over RGB and the largest pixel error
relative to the reference's peak.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_integrator import WROTE, errors  # noqa: E402


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("scene")
    ap.add_argument("ref")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="/tmp/ab_render")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    text = open(args.scene).read()
    paths = re.findall(r'^path\s*=\s*"([^"]+)"', text, re.M)
    if len(paths) != 1:
        sys.exit(f"{args.scene}: expected exactly one [[output]] path, found {len(paths)}")
    scenes, times = {}, {"a": [], "b": []}
    for tag in times:
        scenes[tag] = os.path.join(args.out, f"{tag}.toml")
        with open(scenes[tag], "w") as fh:
            fh.write(text.replace(f'"{paths[0]}"', f'"{os.path.join(args.out, tag + ".exr")}"'))
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    for _ in range(args.runs):
        for tag, binary in (("a", args.a), ("b", args.b)):
            p = subprocess.run([binary, "render", "--force", scenes[tag]], env=env, capture_output=True, text=True)
            m = WROTE.search(p.stderr + p.stdout)
            if p.returncode != 0 or not m:
                sys.exit(f"{binary} failed on {scenes[tag]}:\n{p.stderr}")
            times[tag].append(float(m.group(1)))
    for tag, binary in (("a", args.a), ("b", args.b)):
        e = errors(os.path.join(args.out, f"{tag}.exr"), args.ref)
        print(f"{tag} {binary}: median {statistics.median(times[tag]):.3f} s of {times[tag]}, "
              f"rel L1 {e['l1']:.2e}, max {e['max']:.2e} of the peak")


if __name__ == "__main__":
    main(sys.argv[1:])
