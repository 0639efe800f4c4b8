#!/usr/bin/env python3
"""Scaling and memory tables of docs/performance.md (called by tools/bench).

Renders with the release binary and measures, per run, the render time amrcast
reports (the "wrote ... : R s, ... ; load L s; write W s" line: R excludes loading
and writing) and the peak resident memory of the process (ru_maxrss from wait4;
for mpirun, the largest rank). Medians of `runs` runs; one table per section:

  pixels   256^2 .. 4096^2 on the 1.02 M-cell GDF's .vdb, 1 and 2 threads
  cells    synthetic:gauss:64/128/208 (~1e6 .. 3.3e7 cells), 1024^2, 1 and 2 threads
  memory   the largest dataset with --memory = 1/4 of its float32 field, same image
  ranks    mpirun -np 1, 2, 4 (loopback) per decomposition, when the binary has MPI

Usage: bench_scaling.py OUT_DIR BIN RUNS GDF [sections...]
"""
import hashlib, json, os, re, shutil, statistics, subprocess, sys, time

out, binary, runs, gdf = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
sections = sys.argv[5:] or ["pixels", "cells", "memory", "ranks"]
med = statistics.median
WROTE = re.compile(r"wrote .*: ([0-9.]+) s, ([0-9.]+) M samples/s, ([0-9.]+) s/Mpixel; load ([0-9.]+) s")

TF = """[transfer]
scale = "log"
range = [-3.5, 3.5]
layers = [
  { center = -1.0, width = 0.15, colormap = "inferno", emission = 2.0, absorption = 0.5 },
  { center = 0.5, width = 0.15, colormap = "inferno", emission = 10.0, absorption = 2.0 },
  { center = 2.0, width = 0.15, colormap = "inferno", emission = 40.0, absorption = 8.0 },
]
"""


def scene(path, vdb, res, exr, step=2.0, lens="planar"):
    cam = ('lens = "planar"\nfocus = [0.5, 0.5, 0.5]\nnormal = [0.6, -0.35, -0.72]\n'
           'up = [0.0, 1.0, 0.0]\nwidth = [1.2, 1.2, 2.0]')
    with open(path, "w") as f:
        f.write(f'[volume]\nfile = "{vdb}"\nfield = "density"\n{TF}'
                f'[camera.main]\ntype = "Camera"\n{cam}\nresolution = [{res}, {res}]\n'
                f'[render]\nstep_density = {step}\n'
                f'[[output]]\ncamera = "main"\npath = "{exr}"\npixel = "float"\nnormalization = "none"\n')


def run(cmd, env=None):
    """Runs cmd; returns (render s, M samples/s, peak MB, stderr)."""
    e = dict(os.environ, **(env or {}))
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=e, text=True)
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"failed ({status}): {' '.join(cmd)}\n{err}")
    m = WROTE.search(err)
    return (float(m.group(1)) if m else float("nan"), float(m.group(2)) if m else float("nan"),
            ru.ru_maxrss / 1024.0, err)


def render(toml, threads, extra=(), mpi=None):
    cmd = [binary, "render", "--force", toml, *extra]
    env = {"RAYON_NUM_THREADS": str(threads)}
    if mpi:
        cmd = ["mpirun", "--oversubscribe", "--mca", "btl", "self,vader", "--mca", "oob_tcp_if_include", "lo",
               "-x", f"RAYON_NUM_THREADS={threads}", "-np", str(mpi)] + cmd
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    rs = [run(cmd, env) for _ in range(runs)]
    return med(r[0] for r in rs), med(r[1] for r in rs), max(r[2] for r in rs), [r[0] for r in rs]


def pixels_md5(exr):
    import OpenEXR
    f = OpenEXR.File(exr)
    h = hashlib.md5()
    for name, ch in sorted(f.channels().items()):
        h.update(name.encode()); h.update(ch.pixels.tobytes())
    return h.hexdigest()


def spread(ts):
    return f"{(max(ts) - min(ts)) / med(ts) * 100:.0f}%" if len(ts) > 1 else "-"


def convert(src, vdb):
    if not os.path.exists(vdb):
        subprocess.run([binary, "convert", src, "-o", vdb, "-q"], check=True)
    info = subprocess.run([binary, "info", vdb], capture_output=True, text=True, check=True).stdout
    return info


def cells_of(vdb):
    # The record: total cells per field ("levels: L, cells: N" in amrcast info).
    info = subprocess.run([binary, "info", vdb], capture_output=True, text=True, check=True).stdout
    m = re.search(r"levels: [0-9]+, cells: ([0-9,]+)", info)
    return int(m.group(1).replace(",", "")) if m else None


os.makedirs(out, exist_ok=True)
os.chdir(out)
base_vdb = os.path.join(out, "gauss_gdf.vdb")
convert(gdf, base_vdb)
# The process floor: a 16x16 render of a 4³-cell volume.
subprocess.run([binary, "convert", "synthetic:constant:4", "-o", "one.vdb", "-q"], check=True)
scene("floor.toml", "one.vdb", 16, "floor.exr")
floor_mb = render("floor.toml", 1)[2]
print(f"Process floor (binary, OpenVDB/TBB/HDF5 libraries, a 16x16 render of a 4³-cell volume): {floor_mb:.0f} MB peak RSS.\n")

if "pixels" in sections:
    cells = cells_of(base_vdb)
    print(f"### Pixels (the {cells / 1e6:.2f} M-cell GDF as .vdb, planar, step density 2; median of {runs})\n")
    print("| resolution | threads | render s | spread | s/Mpixel | rays/s per core | M samples/s | samples/ray | peak RSS MB | film MB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for res in (256, 512, 1024, 2048, 4096):
        scene(f"px_{res}.toml", base_vdb, res, f"px_{res}.exr")
        for th in (1, 2):
            s, msps, peak, ts = render(f"px_{res}.toml", th)
            rays = res * res
            film = rays * 24 / 2**20  # RGBA f32 + depth + optical depth per pixel
            print(f"| {res}² | {th} | {s:.3f} | {spread(ts)} | {s / (rays / 1e6):.3f} | {rays / s / th / 1e6:.2f} M "
                  f"| {msps:.1f} | {msps * 1e6 * s / rays:.1f} | {peak:.0f} | {film:.0f} |", flush=True)
    print()

datasets = [("synthetic:gauss:64", "g64.vdb"), ("synthetic:gauss:128", "g128.vdb"), ("synthetic:gauss:208", "g208.vdb")]
if "cells" in sections or "memory" in sections:
    for src, vdb in datasets:
        convert(src, vdb)

if "cells" in sections:
    print(f"### Dataset size (synthetic:gauss:N as .vdb, 3 levels, 1024² planar, step density 2; median of {runs})\n")
    print("| dataset | cells (density) | float32 MB | threads | render s | spread | M samples/s | ns/sample/thread | samples/ray | peak RSS MB | 1.5 × float32 + film + floor MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for src, vdb in datasets:
        cells = cells_of(vdb)
        f32 = cells * 4 / 2**20
        scene(f"c_{vdb}.toml", vdb, 1024, f"c_{vdb}.exr")
        for th in (1, 2):
            s, msps, peak, ts = render(f"c_{vdb}.toml", th)
            film = 1024 * 1024 * 24 / 2**20
            print(f"| {src} | {cells / 1e6:.2f} M | {f32:.0f} | {th} | {s:.3f} | {spread(ts)} | {msps:.1f} "
                  f"| {th * 1e3 / msps:.0f} | {msps * 1e6 * s / 1024**2:.1f} | {peak:.0f} | {1.5 * f32 + film + floor_mb:.0f} |", flush=True)
    print()

if "memory" in sections:
    src, vdb = datasets[-1]
    cells = cells_of(vdb)
    f32 = cells * 4
    budget = f32 // 4
    scene("mem.toml", vdb, 1024, "mem.exr")
    print(f"### Memory budget ({src}, {cells / 1e6:.1f} M cells, float32 field {f32 / 2**20:.0f} MB; 1024², 2 threads; median of {runs})\n")
    print("| --memory | render s | spread | peak RSS MB | budget + film + floor + 10% MB | image |")
    print("|---|---|---|---|---|---|")
    ref = None
    for b in (None, budget):
        s, _, peak, ts = render("mem.toml", 2, ["--memory", str(b)] if b else [])
        md5 = pixels_md5("mem.exr")
        ref = ref or md5
        film = 1024 * 1024 * 80 / 2**20  # batched passes keep the full ray state
        lim = f"{(b / 2**20 + film + floor_mb) * 1.1:.0f}" if b else "-"
        print(f"| {'none' if b is None else f'{b / 2**20:.0f} MB (1/4)'} | {s:.3f} | {spread(ts)} | {peak:.0f} | {lim} "
              f"| {'identical' if md5 == ref else 'DIFFERENT'} ({md5[:8]}) |", flush=True)
    print()

if "ranks" in sections:
    helptext = subprocess.run([binary, "render", "--help"], capture_output=True, text=True).stdout
    if shutil.which("mpirun") is None or "--mpi" not in helptext:
        print("### Ranks\n\nnot measured: this binary was built without the `mpi` feature or mpirun is missing.\n")
    else:
        opt = re.search(r"(--mpi[a-z-]*)", helptext).group(1)
        scene("ranks.toml", base_vdb, 1024, "ranks.exr")
        print(f"### Ranks (mpirun on loopback, 1 thread per rank, 1024², the GDF's .vdb; median of {runs})\n")
        print("| decomposition | ranks | render s | spread | peak RSS per rank MB | image vs serial |")
        print("|---|---|---|---|---|---|")
        s, _, peak, ts = render("ranks.toml", 1)
        serial = pixels_md5("ranks.exr")
        print(f"| serial | 1 | {s:.3f} | {spread(ts)} | {peak:.0f} | - |")
        for d in ("chunks", "subtrees", "frames"):
            for n in (1, 2, 4):
                s, _, peak, ts = render("ranks.toml", 1, [opt, d], mpi=n)
                same = "bit-identical" if pixels_md5("ranks.exr") == serial else "differs (see tolerance)"
                print(f"| {d} | {n} | {s:.3f} | {spread(ts)} | {peak:.0f} | {same} |", flush=True)
        print()
