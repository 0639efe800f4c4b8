#!/usr/bin/env python3
"""The yt peer for the render benchmarks (tools/bench-render, docs/performance.md).

Usage:
    python3 tools/yt_render.py make OUT.gdf [--base 64] [--chop C]
    python3 tools/yt_render.py make-slabs OUT.gdf
    python3 tools/yt_render.py make-from IN.json OUT.gdf
    python3 tools/yt_render.py project  GDF OUT.npy [camera] [--threads N] [--repeat R]
    python3 tools/yt_render.py iproject GDF OUT_PREFIX [camera] [--samples 1,10] [--threads 1,2] [--repeat R]
    python3 tools/yt_render.py render   GDF OUT_PREFIX --tf TF.json [camera] [--samples 1,2,5]
                                        [--threads 1,2] [--repeat R] [--nbins 4096] [--ghost] [--log-first]
    python3 tools/yt_render.py exact OUT.npy [--res N] [--width W]

Camera options (the plane-parallel camera, in code units):
    --center X Y Z      focus / image-plane centre (default 0.5 0.5 0.5)
    --normal X Y Z      view direction, from the camera into the scene (default 0 0 -1)
    --north X Y Z       up vector (default 0 1 0)
    --width W           image-plane width = height in yt's meaning: the span from the
                        first to the last ray (amrcast's width W' = W N / (N - 1))
    --depth D           image-plane depth (default 1)
    --res N             N x N pixels (default 512)
    --raw               save yt's own array layout instead of amrcast's

Sub-commands
  make      Writes the benchmark dataset as GDF: the layout of amrcast's
            synthetic:gauss:BASE (3 levels, ratio 2; the same log-Gaussian density at
            cell centres, rounded to float32 as amrcast's generator stores it) built with
            yt.load_amr_grids and written with write_to_gdf.  One change: yt needs
            properly nested grids.  load_amr_grids refuses a fine grid whose left edge
            is not a parent cell edge (YTIllDefinedAMR), and a right edge in the middle
            of a parent cell is accepted but mis-rendered (the parent's child mask
            covers the whole parent cell: a half-cell slab is counted twice or not at
            all, visible as lines along those box faces).  synthetic:gauss forces box
            starts odd and keeps odd ends, so here both ends are moved out to the next
            even index (one fine cell); 1.02 M cells instead of 0.96 M.  amrcast renders
            this same GDF, so both renderers see identical cells.
            --chop C cuts every box into grids of at most C cells per axis (C even, so
            every cut is a parent cell edge): the same cells as many grids, e.g.
            --chop 8 gives the 1.02 M cells as 2 000+ grids (the many-grid case).
  make-slabs  Two slabs (log10 density +1 for z < 1/2, -1 above), 32^3 cells: an
            image that shows the order in which a renderer composites along the ray.
  make-from Writes the hierarchy of IN.json as GDF through yt.load_amr_grids and
            write_to_gdf: {"domain_dims": [nx, ny, nz], "refine_by": r, "grids": [{"level": l,
            "lo": [i, j, k], "dims": [...], "density": [values, C order, x slowest]}, ...]}
            on the unit cube (tests/turbulence.rs: synthetic:turbulence's cells, exactly).
  project   yt.off_axis_projection(ds, center, normal, width, N, ("gdf", "density"),
            north_vector=north): for grid data a ray caster integrating the
            cell-constant field exactly, cell by cell (ProjectionSampler).  Converted to
            code units (code_mass/code_length**2).  Each call reads the grids again.
  iproject  The Scene route to a projection: KDTreeVolumeSource + ProjectionTransferFunction
            -> InterpolatedProjectionSampler (vertex-centred, trilinear, num_samples
            midpoints per cell crossed), times the depth D.
  render    Emission-absorption: the Scene with KDTreeVolumeSource on ("gdf", "density")
            (log10 field), a ColorTransferFunction (grey_opacity=True) holding the layers
            of TF.json, and the PlaneParallelLens camera.  --log-first renders
            log10(density) as a linear field instead, so that yt averages logs into its
            vertices (amrcast's order) rather than densities.
  exact     The analytic column density of the function synthetic:gauss samples, for
            the face-on view (normal -z) through amrcast's pixel centres.

iproject and render load the data and build yt's kD-tree bricks once (the first render,
at num_samples 1, reported as "prepare"), then render each num_samples value (yt's
samples per cell crossed, VolumeSource.num_samples, default 10) at each thread count
--repeat times, timing the Scene.render() call only, and save OUT_PREFIX.s<n>.npy.
Timings are printed one JSON object per line on stdout.

TF.json: {"range": [lo, hi], "layers": [{"center": c, "width": w, "color": [r, g, b],
"emission": e, "absorption": a}, ...]} with amrcast's meanings (log10 units, width =
standard deviation, emission and absorption per unit length, layers added).  yt's
ColorTransferFunction cannot say this through add_gaussian: its emitted colour is
the colour table *times* the alpha table (the colour tables are weighted by table 3),
and its path length is measured in units of the camera depth D (t runs 0..1 over the
depth).  So the tables are written node by node: alpha = kappa D, rgb = eps / kappa.
(add_gaussian(c, 2 w^2, [r, g, b, a]) would emit r a g(s)^2: a narrower, different
layer.  A pure emission TF, kappa = 0, cannot be expressed at all; yt's emission-only
route is the ProjectionTransferFunction.)

Output images are float64 .npy, (N, N) for projections, (N, N, 3) premultiplied RGB
for render, in amrcast's pixel layout: row 0 = top (largest north), column 0 = left.
yt's samplers fill image[i, j] with i along yt's east vector (north x normal, which is
amrcast's -right) and j along north; off_axis_projection returns that array,
Scene.render() returns it turned by 180 degrees.  So ours = transpose(raw[::-1, ::-1])
= transpose(scene).

Conventions compensated (see docs/performance.md):
  * yt's plane-parallel rays run through x_i = -W/2 + W i/(N-1), i = 0..N-1 (the
    first and last rays on the edges of the width); amrcast's go through pixel
    centres, x_i = W' ((i + 1/2)/N - 1/2).  The same rays need W' = W N / (N - 1).
  * yt puts the camera at center - D normal and steps rays along +normal, but
    composites each new sample *in front of* what it has (rgba = dt e + (1 - dt a) rgba,
    bricks near the camera first): its emission-absorption image is the one seen
    from the far side (laid out as seen from the near side).  Projections do not care.
"""

import argparse
import json
import sys
import time

import numpy as np

# amrcast's src/amr/synthetic.rs
BLOB_CENTRE = np.array([0.53, 0.47, 0.51])
BLOB_SIGMA = 0.12
LEVEL_BOXES = [
    [([0.27, 0.24, 0.26], [0.79, 0.71, 0.77])],
    [([0.36, 0.33, 0.35], [0.53, 0.61, 0.66]), ([0.53, 0.31, 0.37], [0.69, 0.59, 0.64])],
]


def gauss_density(x, y, z):
    r2 = (x - BLOB_CENTRE[0]) ** 2 + (y - BLOB_CENTRE[1]) ** 2 + (z - BLOB_CENTRE[2]) ** 2
    return 10.0 ** (-3.0 + 6.0 * np.exp(-r2 / (2.0 * BLOB_SIGMA * BLOB_SIGMA)))


def frac_box(n, lo_f, hi_f):
    """synthetic.rs frac_box (start forced odd), then both ends moved out to even
    indices, so that every box edge is a parent cell edge (yt's proper nesting)."""
    lo = [(int(round(lo_f[a] * n)) | 1) for a in range(3)]
    hi = [min(int(round(hi_f[a] * n)), n) for a in range(3)]
    lo = [v & ~1 for v in lo]
    hi = [min(v + (v & 1), n) for v in hi]
    return lo, [hi[a] - lo[a] for a in range(3)]


def make(args):
    import yt
    from yt.utilities.grid_data_format.writer import write_to_gdf

    yt.set_log_level(40)
    base = args.base
    boxes = [(0, [0, 0, 0], [base] * 3)]
    for lev, bl in enumerate(LEVEL_BOXES, start=1):
        for lo_f, hi_f in bl:
            lo, dims = frac_box(base * 2**lev, lo_f, hi_f)
            boxes.append((lev, lo, dims))
    if args.chop:
        assert args.chop % 2 == 0, "--chop must be even (proper nesting)"
        pieces = []
        for lev, lo, dims in boxes:
            cuts = [list(range(lo[a], lo[a] + dims[a], args.chop)) for a in range(3)]
            for x0 in cuts[0]:
                for y0 in cuts[1]:
                    for z0 in cuts[2]:
                        p0 = [x0, y0, z0]
                        pd = [min(args.chop, lo[a] + dims[a] - p0[a]) for a in range(3)]
                        pieces.append((lev, p0, pd))
        boxes = pieces
    grids = []
    cells = 0
    for lev, lo, dims in boxes:
        dx = 1.0 / (base * 2**lev)
        c = [(lo[a] + np.arange(dims[a]) + 0.5) * dx for a in range(3)]
        x, y, z = np.meshgrid(*c, indexing="ij")
        rho = gauss_density(x, y, z).astype(np.float32).astype(np.float64)
        le = np.array(lo) * dx
        grids.append(
            dict(
                left_edge=le,
                right_edge=le + np.array(dims) * dx,
                level=lev,
                dimensions=np.array(dims),
                density=(rho, "code_mass/code_length**3"),
            )
        )
        cells += int(np.prod(dims))
    ds = yt.load_amr_grids(
        grids,
        np.array([base] * 3),
        bbox=np.array([[0.0, 1.0]] * 3),
        refine_by=2,
        periodicity=(False, False, False),
    )
    write_to_gdf(ds, args.out, overwrite=True)
    print(json.dumps({"wrote": args.out, "cells": cells, "grids": len(boxes),
                      "boxes": [[l, lo, d] for l, lo, d in boxes]}))


def make_slabs(args):
    """Two slabs for the compositing-order check: log10 density +1 for z < 1/2 and -1
    for z > 1/2, one 32^3 grid on the unit cube."""
    import yt
    from yt.utilities.grid_data_format.writer import write_to_gdf

    yt.set_log_level(40)
    n = 32
    z = (np.arange(n) + 0.5) / n
    rho = np.broadcast_to(np.where(z < 0.5, 10.0, 0.1), (n, n, n)).copy()
    g = dict(left_edge=np.zeros(3), right_edge=np.ones(3), level=0, dimensions=np.array([n] * 3),
             density=(rho, "code_mass/code_length**3"))
    ds = yt.load_amr_grids([g], np.array([n] * 3), bbox=np.array([[0.0, 1.0]] * 3),
                           periodicity=(False, False, False))
    write_to_gdf(ds, args.out, overwrite=True)
    print(json.dumps({"wrote": args.out, "cells": n**3}))


def to_ours(img, raw, scene=False):
    """yt's image array -> amrcast's layout (row 0 = top, x to the right).

    The samplers fill image[i, j] with i along east = north x normal (amrcast's -right)
    and j along north; off_axis_projection returns that array, Scene.render() returns
    it turned by 180 degrees (np.rot90(im, k=2) in Scene.composite)."""
    img = np.asarray(img, dtype=np.float64)
    if raw:
        return img
    if not scene:
        img = img[::-1, ::-1]
    return np.ascontiguousarray(np.swapaxes(img, 0, 1))


def load(path):
    import yt

    yt.set_log_level(40)
    t0 = time.perf_counter()
    ds = yt.load(path)
    ds.index
    return ds, time.perf_counter() - t0


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def make_from(args):
    import yt
    from yt.utilities.grid_data_format.writer import write_to_gdf

    yt.set_log_level(40)
    with open(args.json) as f:
        spec = json.load(f)
    n0 = np.array(spec["domain_dims"])
    r = spec["refine_by"]
    grids = []
    for g in spec["grids"]:
        n = n0 * r ** g["level"]
        lo, dims = np.array(g["lo"]), np.array(g["dims"])
        grids.append(dict(left_edge=lo / n, right_edge=(lo + dims) / n, level=g["level"], dimensions=dims,
                          density=(np.array(g["density"], dtype=np.float64).reshape(dims),
                                   "code_mass/code_length**3")))
    ds = yt.load_amr_grids(grids, n0, bbox=np.array([[0.0, 1.0]] * 3), refine_by=r,
                           periodicity=(False, False, False))
    write_to_gdf(ds, args.out, overwrite=True)
    print(json.dumps({"wrote": args.out, "grids": len(grids)}))


def project(args):
    import yt

    ds, t_load = load(args.gdf)
    centre = ds.arr(args.center, "code_length")
    width = ds.arr([args.width, args.width, args.depth], "code_length")
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        im = yt.off_axis_projection(
            ds,
            centre,
            unit(args.normal),
            width,
            args.res,
            ("gdf", "density"),
            north_vector=unit(args.north),
            num_threads=args.threads,
        )
        times.append(time.perf_counter() - t0)
    img = im.to("code_mass/code_length**2").d
    np.save(args.out, to_ours(img, args.raw))
    print(json.dumps({"what": "off_axis_projection", "load_s": t_load, "threads": args.threads,
                      "res": args.res, "times_s": times, "out": args.out}))


def setup_scene(ds, args, tf, log, field=("gdf", "density")):
    """A Scene with one KDTreeVolumeSource on `field` and a plane-parallel
    camera set up the way off_axis_projection does it."""
    from yt.visualization.volume_rendering.api import Scene
    from yt.visualization.volume_rendering.render_source import KDTreeVolumeSource

    sc = Scene()
    src = KDTreeVolumeSource(ds.all_data(), field)
    src.set_log(log)
    src.set_transfer_function(tf)
    sc.add_source(src)
    cam = sc.add_camera(ds, lens_type="plane-parallel")
    cam.resolution = (args.res, args.res)
    cam.set_width(ds.arr([args.width, args.width, args.depth], "code_length"))
    normal = unit(args.normal)
    centre = ds.arr(args.center, "code_length")
    cam.position = centre - ds.arr(args.depth * normal, "code_length")
    cam.focus = centre
    cam.switch_orientation(normal, unit(args.north))
    return sc, src


def timed_renders(sc, src, args, label, save):
    """The first render (num_samples 1) builds the kD-tree bricks (vertex-centred
    data); then each num_samples value at each thread count is rendered args.repeat
    times."""
    samples = [int(s) for s in args.samples.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    src.num_samples = 1
    src.num_threads = threads[0]
    t0 = time.perf_counter()
    sc.render()
    t_first = time.perf_counter() - t0
    print(json.dumps({"what": "prepare", "render": label, "first_render_s": t_first,
                      "num_samples": 1, "threads": threads[0], "res": args.res}), flush=True)
    for n in samples:
        for th in threads:
            src.num_samples = n
            src.num_threads = th
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                im = sc.render()
                times.append(time.perf_counter() - t0)
            out = f"{args.out}.s{n}.npy"
            np.save(out, save(np.asarray(im)))
            print(json.dumps({"what": label, "num_samples": n, "threads": th, "res": args.res,
                              "times_s": times, "out": out}), flush=True)


def render(args):
    from yt.visualization.volume_rendering.api import ColorTransferFunction

    with open(args.tf) as fh:
        spec = json.load(fh)
    ds, t_load = load(args.gdf)
    print(json.dumps({"what": "load", "load_s": t_load}), flush=True)
    D = args.depth
    lo, hi = spec["range"]
    tf = ColorTransferFunction((lo, hi), nbins=args.nbins, grey_opacity=True)
    # yt's ColorTransferFunction weights each colour table by the alpha table
    # (add_field_table(..., weight_table_id=3)): emission = rgb(s) * alpha(s),
    # absorption = alpha(s), both per unit t (t runs 0..1 over the depth D).  amrcast's
    # emission eps(s) and absorption kappa(s) per unit length are therefore set as
    # alpha = kappa D and rgb = eps / kappa, node by node (yt's nodes are
    # linspace(lo, hi, nbins), amrcast's too), with the layers added as amrcast does.
    x = tf.alpha.x
    eps = np.zeros((3, x.size))
    kap = np.zeros(x.size)
    for layer in spec.get("layers", []):
        g = np.exp(-((x - layer["center"]) ** 2) / (2.0 * layer["width"] ** 2))
        g[(x - layer["center"]) ** 2 > 36.0 * layer["width"] ** 2] = 0.0  # amrcast's 6-width cut-off
        eps += np.outer(np.array(layer["color"]) * layer["emission"], g)
        kap += layer["absorption"] * g
    if "colormap" in spec:
        # amrcast's colormap component: eps = emission cmap(t), kappa = absorption t.
        from matplotlib import colormaps

        cm = spec["colormap"]
        t = (x - lo) / (hi - lo)
        eps += cm["emission"] * np.asarray(colormaps[cm["name"]](t))[:, :3].T
        kap += cm["absorption"] * t
    tf.alpha.y = kap * D
    for i in range(3):
        tf.funcs[i].y = np.where(kap > 0, eps[i] / np.where(kap > 0, kap, 1.0), 0.0)
    field = ("gdf", "density")
    if args.log_first:
        # log10 before yt averages cells into vertices (amrcast's order), instead of
        # yt's: average density, then log10 the vertex values.
        def _log_density(field, data):
            return np.log10(data["gdf", "density"].d)

        ds.add_field(("gdf", "log_density"), function=_log_density, sampling_type="cell", units="")
        field = ("gdf", "log_density")
    sc, src = setup_scene(ds, args, tf, log=not args.log_first, field=field)
    src.set_use_ghost_zones(args.ghost)
    timed_renders(sc, src, args, "volume_render", lambda im: to_ours(im[:, :, :3], args.raw, scene=True))


def iproject(args):
    from yt.visualization.volume_rendering.api import ProjectionTransferFunction

    ds, t_load = load(args.gdf)
    print(json.dumps({"what": "load", "load_s": t_load}), flush=True)
    # yt switches ghost zones (and log) off for a ProjectionTransferFunction
    # (render_source.invalidate_volume), so there is no --ghost here.
    sc, src = setup_scene(ds, args, ProjectionTransferFunction(), log=False)
    # The sampler integrates over t in [0, 1] across the depth: times D for a length.
    label = "interpolated_projection"
    timed_renders(sc, src, args, label, lambda im: to_ours(im[:, :, 0] * args.depth, args.raw, scene=True))


def exact(args):
    """The analytic column density of synthetic:gauss's function (not of its cells)
    for the face-on view (normal -z) through pixel centres of an image of width
    --width (amrcast's meaning) centred on the domain: a reference for both methods."""
    N, W = args.res, args.width
    # The column depends only on the distance r from the blob axis (z limits 0..1).
    r = np.linspace(0.0, 1.5, 30001)
    nz = 4001  # Simpson on [0, 1]; the profile's narrowest scale is ~0.03
    z = np.linspace(0.0, 1.0, nz)
    wts = np.ones(nz)
    wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
    wts /= 3.0 * (nz - 1)
    col = np.empty_like(r)
    for i0 in range(0, r.size, 2000):
        rr = r[i0:i0 + 2000, None]
        rho = 10.0 ** (-3.0 + 6.0 * np.exp(-(rr**2 + (z[None, :] - BLOB_CENTRE[2]) ** 2) / (2 * BLOB_SIGMA**2)))
        col[i0:i0 + 2000] = rho @ wts
    u = 0.5 + W * ((np.arange(N) + 0.5) / N - 0.5)
    x = u[None, :]
    y = (1.0 - u)[:, None]
    img = np.interp(np.hypot(x - BLOB_CENTRE[0], y - BLOB_CENTRE[1]), r, col)
    np.save(args.out, img)
    print(json.dumps({"what": "exact", "res": N, "out": args.out}))


def camera_args(p):
    p.add_argument("--center", type=float, nargs=3, default=[0.5, 0.5, 0.5])
    p.add_argument("--normal", type=float, nargs=3, default=[0.0, 0.0, -1.0])
    p.add_argument("--north", type=float, nargs=3, default=[0.0, 1.0, 0.0])
    p.add_argument("--width", type=float, default=1.0)
    p.add_argument("--depth", type=float, default=1.0)
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--raw", action="store_true", help="save yt's own array layout")


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("make")
    p.add_argument("out")
    p.add_argument("--base", type=int, default=64)
    p.add_argument("--chop", type=int, default=0)
    p = sub.add_parser("make-slabs")
    p.add_argument("out")
    p = sub.add_parser("make-from")
    p.add_argument("json")
    p.add_argument("out")
    p = sub.add_parser("project")
    p.add_argument("gdf")
    p.add_argument("out")
    camera_args(p)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeat", type=int, default=3)
    for name in ("render", "iproject"):
        p = sub.add_parser(name)
        p.add_argument("gdf")
        p.add_argument("out", help="prefix; writes OUT.s<num_samples>.npy")
        camera_args(p)
        if name == "render":
            p.add_argument("--tf", required=True)
            p.add_argument("--nbins", type=int, default=4096)
        p.add_argument("--samples", default="10")
        p.add_argument("--threads", default="1")
        p.add_argument("--repeat", type=int, default=3)
        if name == "render":
            p.add_argument("--ghost", action="store_true", help="vertex data from ghost zones (use_ghost_zones)")
            p.add_argument("--log-first", action="store_true",
                           help="render log10(density) as a linear field, so yt averages logs into vertices")
    p = sub.add_parser("exact")
    p.add_argument("out")
    p.add_argument("--res", type=int, default=512)
    p.add_argument("--width", type=float, default=1.0)
    args = ap.parse_args(argv[1:])
    {"make": make, "make-slabs": make_slabs, "make-from": make_from, "project": project, "render": render, "iproject": iproject, "exact": exact}[args.cmd](args)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
