#!/usr/bin/env python3
"""Speed against error of the integrator, amrcast against yt, for the four transfer-function
classes users render, on two hierarchies, in one run (docs/performance.md, "Integrator").

Usage:
    python3 tools/bench_integrator.py OUT_DIR [--bin target/release/amrcast] [--res 512]
        [--runs 3] [--densities 0.5,1,2,4] [--ref-density 16] [--default-density 2] [--yt-samples 2,10]
        [--yt-ref 64] [--threads 2] [--no-yt] [--turbulence] [--before BIN [--before-density 2]]
        [--classes narrow,wide,dense,projection] [--plot PNG (default OUT_DIR/integrator.png)]
        [--cost-plot PNG (default OUT_DIR/cost_model.png)]

Datasets (tools/yt_render.py make): the 3-level Gaussian GDF (synthetic:gauss:64's layout,
1.02 M cells, 4 grids) and the same cells cut into grids of at most 8 cells per axis
(--chop 8: 2 000+ grids). Both renderers read the same GDF files. With --turbulence, also
synthetic:turbulence (log-normal, structure down to the cell; amrcast only).

Classes (range [-3.5, 3.5] of log10 density; the data spans -3 .. 3):
    narrow      4 Gaussian layers of width 0.007 (1/1000 of the range): isosurface-like shells
    wide        3 Gaussian layers of width 0.15 (scenes/gauss.toml's, the earlier benchmark)
    dense       the inferno colormap over the whole range (emission 1, absorption 0.5 t)
    projection  emission-only line integral of the density along the z axis
The emission-absorption classes look along an oblique direction.

For each case amrcast renders at each step density and at --ref-density (the converged
reference; its own error is estimated from the last two densities); errors are the
relative L1 over RGB (sum |t - r| / sum |r|) and the largest pixel error relative to the
reference's peak. yt renders at each --yt-samples (num_samples, yt's default is 10) and
is compared with its own converged render (num_samples --yt-ref), as the two renderers
reconstruct the field differently (yt's vertex averages of densities, amrcast's of log10).
For the projection yt's off_axis_projection (exact for its cell-constant model) is timed, and
amrcast with reconstruction = "cells" (the same model) against it.
A last table splits each emission-absorption case's time per ray into a fixed part and a
part per sample (a line fitted over the densities from the default up; `cost_model`), drawn in
--cost-plot.
Timings: medians of --runs renders at --threads threads; amrcast's own report of the
render (excluding load), yt's Scene.render() (excluding load and the first render that
builds its bricks). Where yt renders the case, amrcast's default setting (and --before's
build, and the projection's reconstruction = "cells") is timed --runs times before yt and
--runs times again right after it, and its time is the median of both: the ratio then compares renders that bracket yt's in time, on a host whose speed
drifts over minutes.

Writes OUT_DIR/results.json, prints Markdown tables, and draws the plot.
"""

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
YT = [sys.executable, os.path.join(ROOT, "tools", "yt_render.py")]
LO, HI = -3.5, 3.5
OBLIQUE = {"normal": [0.6, -0.35, -0.72], "width": 1.8}
FACE = {"normal": [0.0, 0.0, -1.0], "width": 1.0}


def inferno(t):
    from matplotlib import colormaps

    return [round(float(v), 6) for v in colormaps["inferno"](t)[:3]]


def layers(centres, width, emissions, absorptions):
    return [
        {"center": c, "width": width, "color": inferno((c - LO) / (HI - LO)), "emission": e, "absorption": a}
        for c, e, a in zip(centres, emissions, absorptions)
    ]


CLASSES = {
    "narrow": {"range": [LO, HI],
               "layers": layers([-2.0, -0.5, 1.0, 2.5], 0.007, [100.0, 400.0, 800.0, 1600.0], [20.0, 80.0, 160.0, 320.0])},
    "wide": {"range": [LO, HI], "layers": layers([-1.0, 0.5, 2.0], 0.15, [2.0, 10.0, 40.0], [0.5, 2.0, 8.0])},
    "dense": {"range": [LO, HI], "colormap": {"name": "inferno", "emission": 1.0, "absorption": 0.5}},
    "projection": None,
}


def transfer_toml(spec):
    if spec is None:
        return ('[transfer]\nscale = "linear"\nrange = [0.0, 1e4]\nmode = "emission-only"\n'
                'points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, '
                '{ value = 1e4, emission = [1e4, 1e4, 1e4], absorption = 0.0 }]\n')
    out = f'[transfer]\nscale = "log"\nrange = [{spec["range"][0]}, {spec["range"][1]}]\n'
    if "layers" in spec:
        items = ", ".join(
            f'{{ center = {l["center"]}, width = {l["width"]}, color = {l["color"]}, '
            f'emission = {l["emission"]}, absorption = {l["absorption"]} }}' for l in spec["layers"])
        out += f"layers = [{items}]\n"
    if "colormap" in spec:
        c = spec["colormap"]
        out += f'colormap = {{ name = "{c["name"]}", emission = {c["emission"]}, absorption = {c["absorption"]} }}\n'
    return out


def scene(path, gdf, exr, res, density, view, tf, kernel="packets", reconstruction="trilinear", adaptive=True):
    n = view["normal"]
    with open(path, "w") as fh:
        fh.write(f'[volume]\nfile = "{gdf}"\nfield = "density"\nreconstruction = "{reconstruction}"\n{tf}'
                 f'[camera.main]\ntype = "Camera"\nlens = "planar"\nfocus = [0.5, 0.5, 0.5]\n'
                 f'normal = [{n[0]}, {n[1]}, {n[2]}]\nup = [0.0, 1.0, 0.0]\n'
                 f'width = [{view["width"]}, {view["width"]}, 2.0]\nresolution = [{res}, {res}]\n'
                 f'[render]\nstep_density = {density}\nkernel = "{kernel}"\n'
                 f'{"" if adaptive else "adaptive_step = false" + chr(10)}'
                 f'[[output]]\ncamera = "main"\npath = "{exr}"\npixel = "float"\n')


WROTE = re.compile(r"([0-9.]+) s, ([0-9.]+) M samples/s, ([0-9.]+) s/Mpixel")


def amrcast(args, scene_path, runs, binary=None):
    times, msps = [], []
    for _ in range(runs):
        env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
        p = subprocess.run([binary or args.bin, "render", "--force", scene_path], env=env, capture_output=True,
                           text=True)
        if p.returncode != 0:
            sys.exit(f"amrcast failed on {scene_path}:\n{p.stderr}")
        m = WROTE.search(p.stderr + p.stdout)
        if not m:
            sys.exit(f"no timing line from amrcast:\n{p.stderr}")
        times.append(float(m.group(1)))
        msps.append(float(m.group(2)))
    return summary(times, msps)


def summary(times, msps):
    """Median time of a setting's runs and its samples (from amrcast's samples/s).

    The samples are the same in every run; each run's rate times its own time gives them
    (the median rate times the median time would mix two runs)."""
    t = statistics.median(times)
    samples = statistics.median(m * 1e6 * s for m, s in zip(msps, times))
    return {"s": t, "spread": (max(times) - min(times)) / t, "samples": samples, "times": times, "msps": msps}


def load_rgb(path):
    if path.endswith(".npy"):
        a = np.load(path).astype(np.float64)
        return a[:, :, None] if a.ndim == 2 else a[:, :, :3]
    import OpenEXR

    with OpenEXR.File(path) as f:
        ch = f.channels()
        if "RGBA" in ch:
            return np.asarray(ch["RGBA"].pixels, dtype=np.float64)[:, :, :3]
        return np.stack([np.asarray(ch[c].pixels, dtype=np.float64) for c in "RGB"], axis=-1)


def errors(test, ref, channels=3):
    t, r = load_rgb(test)[:, :, :channels], load_rgb(ref)[:, :, :channels]
    d = np.abs(t - r)
    return {"l1": float(d.sum() / np.abs(r).sum()), "max": float(d.max() / np.abs(r).max())}


def yt_runs(args, cmd):
    p = subprocess.run(YT + cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"yt failed: {' '.join(cmd)}\n{p.stderr[-3000:]}")
    return [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")]


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "amrcast"))
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--densities", default="0.5,1,1.5,2,4")
    ap.add_argument("--ref-density", type=float, default=16.0)
    ap.add_argument("--default-density", type=float, default=2.0)
    ap.add_argument("--yt-samples", default="2,10")
    ap.add_argument("--yt-ref", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-yt", action="store_true")
    ap.add_argument("--before", help="an earlier amrcast binary, timed at --before-density in the same run")
    ap.add_argument("--before-density", type=float, default=2.0)
    ap.add_argument("--turbulence", action="store_true",
                    help="also synthetic:turbulence (structured data; amrcast only)")
    ap.add_argument("--classes", default=",".join(CLASSES), help="the classes to run (default: all)")
    # Into OUT_DIR unless asked: a run of some classes or densities must not
    # replace the documented plot (docs/images/integrator.png, drawn with
    # --plot from a full run).
    ap.add_argument("--plot", help="where to draw the plot (default OUT_DIR/integrator.png)")
    ap.add_argument("--cost-plot", help="where to draw the cost model (default OUT_DIR/cost_model.png)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    out = os.path.abspath(args.out)
    args.plot = args.plot or os.path.join(out, "integrator.png")
    densities = [float(d) for d in args.densities.split(",")]
    res = args.res
    datasets = {}
    for name, extra in [("gauss", []), ("grids", ["--chop", "8"])]:
        gdf = os.path.join(out, f"{name}.gdf")
        info = yt_runs(args, ["make", gdf] + extra)[0]
        datasets[name] = {"gdf": gdf, "cells": info["cells"], "grids": info["grids"]}
        print(f"bench_integrator: {name}: {info['cells']} cells in {info['grids']} grids", file=sys.stderr)
    if args.turbulence:
        # Structured data (filaments, clumps: the field curves within cells), amrcast only:
        # the bench has no GDF of it for yt.
        spec = "synthetic:turbulence"
        text = subprocess.run([args.bin, "info", spec], capture_output=True, text=True, check=True).stdout
        cells = int(re.search(r"cells: ([0-9]+)", text).group(1))
        grids = sum(int(g) for g in re.findall(r"([0-9]+) boxes", text))
        datasets["turbulence"] = {"gdf": spec, "cells": cells, "grids": grids, "no_yt": True}
        print(f"bench_integrator: turbulence: {cells} cells in {grids} grids", file=sys.stderr)
    results = []
    for dname, d in datasets.items():
        for cname, spec in CLASSES.items():
            if cname not in args.classes.split(","):
                continue
            view = FACE if spec is None else OBLIQUE
            tf = transfer_toml(spec)
            case = {"dataset": dname, "class": cname, "amrcast": [], "yt": []}
            ref_exr = os.path.join(out, f"{dname}_{cname}_ref.exr")
            sp = os.path.join(out, f"{dname}_{cname}_ref.toml")
            # References step h / density in every brick (no coarser steps
            # where the field is smooth): converged everywhere alike.
            scene(sp, d["gdf"], ref_exr, res, args.ref_density, view, tf, adaptive=False)
            ref = amrcast(args, sp, 1)
            # The reference's own error, by Richardson (second order): (r/2 - r) / 3.
            half_exr = os.path.join(out, f"{dname}_{cname}_half.exr")
            sp = os.path.join(out, f"{dname}_{cname}_half.toml")
            scene(sp, d["gdf"], half_exr, res, args.ref_density / 2, view, tf, adaptive=False)
            amrcast(args, sp, 1)
            e = errors(half_exr, ref_exr)
            case["ref"] = {"density": args.ref_density, "s": ref["s"], "l1_self": e["l1"] / 3, "max_self": e["max"] / 3}
            def timed(tag, dens, kernel="packets", binary=None, reconstruction="trilinear"):
                """amrcast at one setting: median time, errors against the reference, per-sample cost."""
                exr = os.path.join(out, f"{dname}_{cname}_{tag}.exr")
                sp = os.path.join(out, f"{dname}_{cname}_{tag}.toml")
                scene(sp, d["gdf"], exr, res, dens, view, tf, kernel=kernel, reconstruction=reconstruction)
                t = amrcast(args, sp, args.runs, binary)
                t.update(errors(exr, ref_exr))
                t["density"] = dens
                t["exr"] = exr
                t["scene"] = sp
                t["binary"] = binary
                return per_sample(t)

            def per_sample(t):
                t["ns_per_sample"] = t["s"] * args.threads / t["samples"] * 1e9
                t["samples_per_ray"] = t["samples"] / (res * res)
                return t

            def after_yt(t):
                """Setting `t` timed --runs times more (after yt's renders), all its runs pooled."""
                more = amrcast(args, t["scene"], args.runs, t["binary"])
                t.update(summary(t["times"] + more["times"], t["msps"] + more["msps"]))
                return per_sample(t)

            for dens in densities:
                t = timed(f"d{dens}", dens)
                case["amrcast"].append(t)
                print(f"bench_integrator: {dname} {cname} d={dens}: {t['s']:.3f} s, L1 {t['l1']:.2e}, "
                      f"max {t['max']:.2e}", file=sys.stderr)
            # The scalar reference kernel at the default density, timed in the same run.
            case["scalar"] = timed("scalar", args.default_density, kernel="scalar")
            if args.before:
                # An earlier build at its own default, against this build's reference.
                case["before"] = timed("before", args.before_density, binary=args.before)
            if not (args.no_yt or d.get("no_yt")):
                cam = ["--normal", *map(str, view["normal"]), "--width", str(view["width"] * (res - 1) / res),
                       "--depth", "2", "--res", str(res)]
                prefix = os.path.join(out, f"yt_{dname}_{cname}")
                if spec is None:
                    lines = yt_runs(args, ["project", d["gdf"], prefix + ".npy", *cam, "--threads",
                                           str(args.threads), "--repeat", str(args.runs)])
                    ts = lines[0]["times_s"]
                    case["yt"].append({"method": "off_axis_projection", "s": statistics.median(ts), "l1": 0.0, "max": 0.0,
                                       "vs_amrcast_ref": errors(prefix + ".npy", ref_exr, 1)})
                    # The same model as off_axis_projection: amrcast with reconstruction = "cells",
                    # compared with yt's image (both exact for cell-constant data).
                    c = timed("cells", args.default_density, reconstruction="cells")
                    c.update({"vs_yt": errors(c["exr"], prefix + ".npy", 1), "yt_s": statistics.median(ts)})
                    case["cells"] = c
                    print(f"bench_integrator: {dname} {cname} amrcast cells: {c['s']:.3f} s, vs yt L1 "
                          f"{c['vs_yt']['l1']:.2e}", file=sys.stderr)
                else:
                    tfj = os.path.join(out, f"{cname}.json")
                    json.dump(spec, open(tfj, "w"))
                    samples = args.yt_samples + f",{args.yt_ref}"
                    lines = yt_runs(args, ["render", d["gdf"], prefix, "--tf", tfj, *cam, "--samples", samples,
                                           "--threads", str(args.threads), "--repeat", "1"])
                    by_n = {l["num_samples"]: l for l in lines if l.get("what") == "volume_render"}
                    for n in [int(s) for s in args.yt_samples.split(",")]:
                        # Re-time the cheap settings --runs times (the call above rendered once).
                        ts = by_n[n]["times_s"]
                        if args.runs > 1:
                            more = yt_runs(args, ["render", d["gdf"], prefix + "_t", "--tf", tfj, *cam, "--samples",
                                                  str(n), "--threads", str(args.threads), "--repeat", str(args.runs)])
                            ts = [l for l in more if l.get("what") == "volume_render"][0]["times_s"]
                        e = errors(f"{prefix}.s{n}.npy", f"{prefix}.s{args.yt_ref}.npy")
                        case["yt"].append({"method": f"num_samples {n}", "num_samples": n, "s": statistics.median(ts), **e})
                for y in case["yt"]:
                    print(f"bench_integrator: {dname} {cname} yt {y['method']}: {y['s']:.3f} s, L1 {y['l1']:.2e}",
                          file=sys.stderr)
                # The default setting again, right after yt: its time is the median of the runs
                # before and after yt's.
                for t in case["amrcast"]:
                    if t["density"] == args.default_density:
                        after_yt(t)
                        print(f"bench_integrator: {dname} {cname} d={t['density']} before and after yt: "
                              f"{t['s']:.3f} s (median of {len(t['times'])})", file=sys.stderr)
                # The earlier build and the cell-constant projection too, so that every time
                # compared with another spans the same window.
                for other in ("before", "cells"):
                    if other in case:
                        after_yt(case[other])
            results.append(case)
            json.dump({"res": res, "threads": args.threads, "datasets": datasets, "results": results},
                      open(os.path.join(out, "results.json"), "w"), indent=1)
    tables(results, datasets, res, args)
    cells_table(results)
    cost_model(results, res, args)
    before_after(results, args)
    plot(results, datasets, res, args)
    plot_cost(results, res, args, args.cost_plot or os.path.join(out, "cost_model.png"))


def tables(results, datasets, res, args):
    print(f"\n{res}² pixels, {args.threads} threads; errors against each renderer's converged reference "
          f"(amrcast step density {args.ref_density:g}, yt num_samples {args.yt_ref}).\n")
    print("| dataset | class | renderer | setting | time (s) | rel L1 | max / peak | samples/ray | ns/sample/thread |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in results:
        d = datasets[c["dataset"]]
        label = f'{c["dataset"]} ({d["grids"]} grids)'
        for a in c["amrcast"]:
            print(f'| {label} | {c["class"]} | amrcast | density {a["density"]:g} | {a["s"]:.3f} | {a["l1"]:.2e} | '
                  f'{a["max"]:.2e} | {a["samples_per_ray"]:.1f} | {a["ns_per_sample"]:.1f} |')
        for y in c["yt"]:
            print(f'| {label} | {c["class"]} | yt | {y["method"]} | {y["s"]:.3f} | {y["l1"]:.2e} | {y["max"]:.2e} | | |')
        a = c["scalar"]
        print(f'| {label} | {c["class"]} | amrcast scalar kernel | density {a["density"]:g} | {a["s"]:.3f} | '
              f'{a["l1"]:.2e} | {a["max"]:.2e} | {a["samples_per_ray"]:.1f} | {a["ns_per_sample"]:.1f} |')
        r = c["ref"]
        print(f'| {label} | {c["class"]} | amrcast ref | density {r["density"]:g} | {r["s"]:.3f} | '
              f'({r["l1_self"]:.1e}) | ({r["max_self"]:.1e}) | | |')
    print(f"\nAt the defaults (amrcast step density {args.default_density:g}, packet kernel; yt num_samples 10 or "
          "off_axis_projection), same run:\n")
    print("| dataset | class | amrcast (s) | rel L1 | max / peak | ns/sample/thread | samples/ray | "
          "scalar kernel (s) | packets speed-up | yt (s) | yt / amrcast |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for c in results:
        a = next(x for x in c["amrcast"] if x["density"] == args.default_density)
        s = c["scalar"]
        y = next((x for x in c["yt"] if x.get("num_samples") == 10 or x["method"] == "off_axis_projection"), None)
        ys = f'{y["s"]:.3f} | {y["s"] / a["s"]:.1f}×' if y else "| "
        print(f'| {c["dataset"]} | {c["class"]} | {a["s"]:.3f} | {a["l1"]:.2e} | {a["max"]:.2e} | '
              f'{a["ns_per_sample"]:.1f} | {a["samples_per_ray"]:.1f} | {s["s"]:.3f} | {s["s"] / a["s"]:.2f}× | {ys} |')


def cells_table(results):
    rows = [c for c in results if "cells" in c]
    if not rows:
        return
    print("\nEmission-only projection of the cell-constant field, both exact for that model (amrcast "
          "`reconstruction = \"cells\"` against yt's off_axis_projection), same run:\n")
    print("| dataset | amrcast cells (s) | yt off_axis_projection (s) | yt / amrcast | rel L1 vs yt | max / peak vs yt |")
    print("|---|---|---|---|---|---|")
    for c in rows:
        x = c["cells"]
        print(f'| {c["dataset"]} | {x["s"]:.3f} | {x["yt_s"]:.3f} | {x["yt_s"] / x["s"]:.1f}× | '
              f'{x["vs_yt"]["l1"]:.1e} | {x["vs_yt"]["max"]:.1e} |')


def ns_per_ray(setting, res, args):
    """A setting's render time per ray and thread, in ns."""
    return setting["s"] * args.threads / (res * res) * 1e9


def cost_fit(case, res, args):
    """The line of `cost_model` for one case: (fixed ns/ray, marginal ns/sample, the points
    fitted as (samples/ray, ns/ray), all of them per thread), or None (the projection, or
    fewer than three densities from the default up)."""
    pts = [(a["samples_per_ray"], ns_per_ray(a, res, args))
           for a in case["amrcast"] if a["density"] >= args.default_density]
    # Two points always fit, noise and all (this host's runs move by ±15 %): at least three.
    if len(pts) < 3 or case["class"] == "projection":
        return None
    n = len(pts)
    mx, my = sum(x for x, _ in pts) / n, sum(y for _, y in pts) / n
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    if sxx == 0:
        return None
    slope = sum((x - mx) * (y - my) for x, y in pts) / sxx
    return my - slope * mx, slope, pts


def cost_model(results, res, args):
    """Each case's time per ray split into a fixed part and a part per sample.

    A straight line through (samples/ray, time × threads / rays) over the densities at and above
    the default, least squares: its slope is what one more sample costs a thread (the marginal
    ns/sample), its intercept what a ray costs with no samples (camera, kD traversal, brick
    set-up, film). Below the default a segment crosses more of the transfer function's knots,
    so a sample costs more there and the line would not fit."""
    rows = []
    for c in results:
        fit = cost_fit(c, res, args)
        if fit is None:
            continue
        fixed, slope, _ = fit
        dens = ", ".join(f'{a["density"]:g}' for a in c["amrcast"] if a["density"] >= args.default_density)
        # The default itself may not have been run (--densities above it only).
        at = next((a for a in c["amrcast"] if a["density"] == args.default_density), None)
        at_default = (f'{at["ns_per_sample"]:.1f} | {100 * fixed / ns_per_ray(at, res, args):.0f} %' if at
                      else "— | —")
        rows.append(f'| {c["dataset"]} | {c["class"]} | {dens} | {fixed:.0f} | {slope:.1f} | {at_default} |')
    if not rows:
        return
    print(f"\nTime per ray and thread as fixed + marginal × samples/ray (least squares over the step densities "
          f"from the default {args.default_density:g} up), same run:\n")
    print("| dataset | class | densities fitted | fixed (ns/ray/thread) | marginal (ns/sample/thread) | "
          "ns/sample/thread at the default | fixed share at the default |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(r)


def plot_cost(results, res, args, path):
    """`cost_model` drawn: time per ray against samples per ray, each case's points and its
    line, beside what 10 ns per sample would allow."""
    fits = [(c, cost_fit(c, res, args)) for c in results]
    fits = [(c, f) for c, f in fits if f is not None]
    if not fits:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    top = max(p[0] for _, (_, _, pts) in fits for p in pts) * 1.05
    for k, (c, (fixed, slope, pts)) in enumerate(fits):
        colour, marker = f"C{k % 10}", "o" if c["dataset"] == "gauss" else "s"
        ax.plot([x for x, _ in pts], [y for _, y in pts], marker, color=colour, ms=4)
        ax.plot([0, top], [fixed, fixed + slope * top], "-", color=colour, lw=0.9,
                label=f'{c["dataset"]} {c["class"]}: {fixed:.0f} ns + {slope:.1f} ns × samples')
    ax.plot([0, top], [0, 10 * top], "k--", lw=0.9, label="10 ns per sample (the dense target)")
    ax.set_xlim(0, top)
    ax.set_ylim(0, None)
    ax.set_xlabel("samples per ray", fontsize=8)
    ax.set_ylabel("ns per ray per thread", fontsize=8)
    ax.set_title(f"time per ray against samples per ray, {res}², {args.threads} threads "
                 f"(step densities from {args.default_density:g} up)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    print(f"bench_integrator: cost plot in {path}", file=sys.stderr)


def before_after(results, args):
    if not args.before:
        return
    print(f"\nBefore ({args.before}, step density {args.before_density:g}) and after (this build, step density "
          f"{args.default_density:g}), each at its default, same run, errors against this build's reference:\n")
    print("| dataset | class | before (s) | rel L1 | max / peak | after (s) | rel L1 | max / peak | time after / before |")
    print("|---|---|---|---|---|---|---|---|---|")
    for c in results:
        b = c["before"]
        a = next(x for x in c["amrcast"] if x["density"] == args.default_density)
        print(f'| {c["dataset"]} | {c["class"]} | {b["s"]:.3f} | {b["l1"]:.2e} | {b["max"]:.2e} | {a["s"]:.3f} | '
              f'{a["l1"]:.2e} | {a["max"]:.2e} | {a["s"] / b["s"]:.2f} |')


def plot(results, datasets, res, args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    classes = [c for c in CLASSES if c in args.classes.split(",")]
    fig, axes = plt.subplots(len(datasets), len(classes), figsize=(4 * len(classes), 3.4 * len(datasets)),
                             squeeze=False)
    for i, dname in enumerate(datasets):
        for j, cname in enumerate(classes):
            ax = axes[i][j]
            case = next(c for c in results if c["dataset"] == dname and c["class"] == cname)
            a = case["amrcast"]
            ax.loglog([x["s"] for x in a], [max(x["l1"], 1e-7) for x in a], "o-", label="amrcast (step density)")
            for x in a:
                ax.annotate(f'{x["density"]:g}', (x["s"], max(x["l1"], 1e-7)), fontsize=7,
                            textcoords="offset points", xytext=(3, 3))
            ys = [y for y in case["yt"] if y["l1"] > 0]
            if ys:
                ax.loglog([y["s"] for y in ys], [y["l1"] for y in ys], "s--", color="C3", label="yt (num_samples)")
                for y in ys:
                    ax.annotate(str(y["num_samples"]), (y["s"], y["l1"]), fontsize=7, textcoords="offset points",
                                xytext=(3, 3))
            for y in case["yt"]:
                if y["l1"] == 0:
                    ax.axvline(y["s"], color="C3", ls=":", label="yt off_axis_projection")
            ax.axhline(0.01, color="grey", lw=0.6)
            ax.set_title(f'{cname}, {dname} ({datasets[dname]["grids"]} grids)', fontsize=9)
            ax.set_xlabel("render time (s)", fontsize=8)
            ax.set_ylabel("relative L1 error", fontsize=8)
            ax.tick_params(labelsize=7)
            # Minor ticks unlabelled: a short log axis labels them all, on top of each other.
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            lo, hi = ax.get_xlim()
            if math.floor(math.log10(hi)) == math.floor(math.log10(lo)):
                # No power of ten on the axis, so no labelled tick: label the fastest and
                # slowest times instead.
                xs = sorted([x["s"] for x in a] + [y["s"] for y in case["yt"]])
                ax.set_xticks([xs[0], xs[-1]], [f"{xs[0]:.2g}", f"{xs[-1]:.2g}"])
            ax.legend(fontsize=6)
    fig.suptitle(f"Speed against error, {res}² pixels, {args.threads} threads (tools/bench_integrator.py)", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.plot), exist_ok=True)
    fig.savefig(args.plot, dpi=90)
    print(f"bench_integrator: plot in {args.plot}", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
