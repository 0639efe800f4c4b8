"""tools/check-blender --engine: the amrcast render engine add-on
(blender/amrcast_render, docs/blender.md) in PyPI bpy against the amrcast
CLI. Exit 1 on a failure.

  blender_engine_check.py AMRCAST BPY_PYTHON TMPDIR

The add-on is packaged by tools/package-blender and installed as an
extension into a private user folder. blender_engine.py builds a .blend per
case, saves and reopens it and renders it through the engine; this side
writes, by hand, the amrcast scene each case should be (camera keys from
Blender's documented lens rules), renders it with the CLI and compares:

1. pixels of Combined and the passes Depth, optical_depth, transmittance to
   1e-6 (Depth: Blender units from the camera) for a perspective camera with
   shift (horizontal and vertical sensor fit), an orthographic camera, a
   fisheye dome, off-axis and toe-in stereo pairs (both views) and a camera
   animated over 3 frames;
2. the projection: amrcast's worldToNDC header against Blender's own
   calc_matrix_camera (perspective and orthographic, 1e-5);
3. cancellation: test_break turning true mid-render kills the CLI, the
   render returns (within 5 s: no wait for the frame), and the next render
   works;
4. bad set-ups come back as Blender error reports naming the problem, with
   no traceback in the log.
"""
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import OpenEXR

AMRCAST, BPY, TMP = os.path.abspath(sys.argv[1]), sys.argv[2], os.path.abspath(sys.argv[3])
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
ok = True
counts = [0, 0]


def check(cond, msg):
    global ok
    print(("ok   " if cond else "FAIL ") + msg)
    ok &= bool(cond)
    counts[0 if cond else 1] += 1


def run(*cmd, **kw):
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw).stdout


t0 = time.monotonic()
os.chdir(TMP)
os.makedirs("blender", exist_ok=True)
run(AMRCAST, "convert", "synthetic:gauss:16", "-o", "g.vdb", "--quiet")
info = json.loads(run(AMRCAST, "info", "g.vdb", "--json"))
# A .vdb that is not amrcast's: one FloatGrid written by pyopenvdb.
run("/usr/bin/python3", "-c", "import pyopenvdb as v; g = v.FloatGrid(); g.name = 'density'; "
    "g.copyFromArray(__import__('numpy').ones((4, 4, 4), 'float32')); v.write('foreign.vdb', grids=[g])")
zip_path = run(os.path.join(ROOT, "tools/package-blender"), os.path.join(TMP, "pkg")).strip()

sw, off = info["world"]["scale"], np.asarray(info["world"]["offset"], float)
D = np.eye(4)
D[:3, :3] *= sw
D[:3, 3] = -sw * off
VOLUME = {"location": [0.3, -0.2, 0.1], "rotation": [0.3, -0.2, 1.1], "scale": 1.5}

TRANSFER_TEXT = """# a Blender text block
scale = "log"
range = [-3.0, 3.0]
layers = [{ center = -1.5, width = 0.5, color = [1.0, 0.6, 0.2], emission = 3.0, absorption = 6.0 },
          { center = 0.5, width = 0.4, color = [0.3, 0.6, 1.0], emission = 10.0, absorption = 25.0 }]
"""
TRANSFER_FILE = os.path.join(TMP, "transfer.toml")
with open(TRANSFER_FILE, "w") as f:
    f.write('[transfer]\nscale = "log"\nrange = [-2.0, 3.0]\ncolormap = { name = "inferno", emission = 6.0, absorption = 3.0 }\n')
TEXT = {"source": "TEXT", "text": TRANSFER_TEXT}
# Cycles' emission strength 0.05 x density, per unit length.
EMISSION = {"source": "TEXT", "text": 'scale = "linear"\nrange = [0.0, 1000.0]\nmode = "emission-only"\n'
            'points = [{ value = 0.0, emission = [0.0, 0.0, 0.0], absorption = 0.0 }, '
            '{ value = 1000.0, emission = [50.0, 50.0, 50.0], absorption = 0.0 }]\n'}
FILE = {"source": "FILE", "file": TRANSFER_FILE}


def pose(position, focus=(0.5, 0.5, 0.5), up=(0.0, 1.0, 0.0)):
    return {"position": list(position), "focus": list(focus), "up": list(up)}


PERSP = {"type": "PERSP", "lens": 35.0, "sensor_fit": "AUTO", "sensor_width": 36.0, "shift_x": 0.1,
         "shift_y": -0.05, "clip_start": 0.1, "clip_end": 100.0}
cases = [
    {"name": "persp", "camera": PERSP, "poses": {"1": pose([1.3, 0.9, 1.5])}, "resolution": [96, 64, 50],
     "transfer": TEXT},
    # A Render Region: the region of persp's frame, nothing else (it failed).
    {"name": "persp_border", "camera": PERSP, "poses": {"1": pose([1.3, 0.9, 1.5])}, "resolution": [96, 64, 50],
     "transfer": TEXT, "border": [0.25, 0.75, 0.2, 0.9]},
    # Multi-View with per-view cameras cam_L / cam_R: each view its own camera
    # (every view rendered the scene camera).
    {"name": "multiview", "camera": PERSP, "poses": {"1": pose([1.3, 0.9, 1.5])},
     "multiview_right": pose([0.4, 1.1, 1.7]), "resolution": [48, 32, 100], "transfer": TEXT},
    # Adaptive pixels (frames from 2048 pixels on): Render Properties >
    # amrcast > Pixel Tolerance reaches the render (the default's
    # interpolated pixels would differ from these).
    {"name": "persp_adaptive", "camera": PERSP, "poses": {"1": pose([1.3, 0.9, 1.5])}, "resolution": [2048, 24, 100],
     "transfer": TEXT, "pixel_tolerance": 0.02},
    {"name": "persp_vertical", "camera": dict(PERSP, sensor_fit="VERTICAL", sensor_height=24.0, shift_x=-0.12),
     "poses": {"1": pose([-0.3, 0.7, 1.4])}, "resolution": [30, 45, 100], "transfer": TEXT},
    {"name": "ortho", "camera": {"type": "ORTHO", "ortho_scale": 1.4, "shift_x": -0.08, "shift_y": 0.04,
                                 "clip_start": 0.5, "clip_end": 5.0},
     "poses": {"1": pose([2.2, 1.4, 1.9])}, "resolution": [48, 36, 100], "transfer": FILE},
    {"name": "fisheye", "camera": {"type": "PANO", "panorama_type": "FISHEYE_EQUIDISTANT",
                                   "fisheye_fov": math.radians(200.0), "clip_start": 0.01, "clip_end": 100.0},
     "poses": {"1": pose([0.45, 0.55, 0.2], focus=(0.49, 0.52, 0.5))}, "resolution": [40, 40, 100]},
    {"name": "equirect", "camera": {"type": "PANO", "panorama_type": "EQUIRECTANGULAR", "clip_start": 0.01,
                                    "clip_end": 100.0},
     "poses": {"1": pose([0.45, 0.55, 0.2], focus=(0.49, 0.52, 0.5))}, "resolution": [64, 32, 100]},
    # Spherical stereo: amrcast's omni-directional stereo (docs/blender.md says
    # where it differs from Cycles'); here the scene's equivalent.
    {"name": "stereo_spherical", "camera": {"type": "PANO", "panorama_type": "EQUIRECTANGULAR", "clip_start": 0.01,
                                            "clip_end": 100.0},
     "stereo": {"use_spherical_stereo": True, "convergence_mode": "PARALLEL", "interocular_distance": 0.06,
                "use_pole_merge": False},
     "poses": {"1": pose([0.45, 0.55, 0.2], focus=(0.49, 0.52, 0.5))}, "resolution": [64, 32, 100]},
    {"name": "stereo_offaxis", "camera": dict(PERSP, lens=40.0, shift_x=0.0, shift_y=0.0),
     "stereo": {"convergence_mode": "OFFAXIS", "interocular_distance": 0.12, "convergence_distance": 2.5,
                "pivot": "LEFT"},
     "poses": {"1": pose([1.1, 0.8, 1.6])}, "resolution": [48, 32, 100], "transfer": TEXT},
    {"name": "stereo_toein", "camera": dict(PERSP, lens=40.0, shift_x=0.0, shift_y=0.0),
     "stereo": {"convergence_mode": "TOE", "interocular_distance": 0.2, "convergence_distance": 2.0,
                "pivot": "CENTER"},
     "poses": {"1": pose([1.1, 0.8, 1.6])}, "resolution": [48, 32, 100], "transfer": TEXT},
    {"name": "stereo_parallel", "camera": dict(PERSP, lens=40.0),
     "stereo": {"convergence_mode": "PARALLEL", "interocular_distance": 0.1, "convergence_distance": 2.0,
                "pivot": "RIGHT"},
     "poses": {"1": pose([1.1, 0.8, 1.6])}, "resolution": [48, 32, 100], "transfer": TEXT},
    {"name": "anim", "camera": dict(PERSP, shift_x=0.0, shift_y=0.0),
     # A dolly: Blender interpolates location linearly, amrcast position and
     # focus (rotation keyframes stay equal).
     # Blender units; the rotation stays.
     "poses": {"1": pose([1.3, 0.9, 1.5]), "3": pose([1.3, 0.9, 1.5])}, "dolly": [-0.375, 0.25, -0.5],
     "resolution": [40, 30, 100], "transfer": TEXT},
    # Large enough that the render is still running when Esc comes after 1 s
    # (at 1600x1200 an idle machine finished it first), every pixel traced
    # (with adaptive pixels a release build had finished it too).
    {"name": "cancel", "camera": PERSP, "poses": {"1": pose([1.6, 1.1, 2.4])}, "resolution": [3200, 2400, 100],
     "transfer": TEXT, "cancel_after": 1.0, "pixel_tolerance": 0.0},
    # Orientation of the panoramas against Cycles: an emission-only volume,
    # the same in both, off the view's centre in both directions.
    {"name": "cycles_fisheye", "cycles": True,
     "camera": {"type": "PANO", "panorama_type": "FISHEYE_EQUIDISTANT", "fisheye_fov": math.radians(180.0)},
     "poses": {"1": pose([0.5, 0.5, -0.3], focus=(1.0, 0.1, 0.6))}, "resolution": [48, 48, 100],
     "transfer": EMISSION},
    {"name": "cycles_equirect", "cycles": True, "camera": {"type": "PANO", "panorama_type": "EQUIRECTANGULAR"},
     "poses": {"1": pose([0.5, 0.5, -0.3], focus=(1.0, 0.1, 0.6))}, "resolution": [96, 48, 100],
     "transfer": EMISSION},
    # Bad set-ups.
    {"name": "bad_no_volume", "volume": False, "camera": PERSP, "poses": {"1": pose([1.6, 1.1, 2.4])},
     "resolution": [8, 8, 100]},
    {"name": "bad_foreign_vdb", "vdb": os.path.join(TMP, "foreign.vdb"), "camera": PERSP,
     "poses": {"1": pose([1.6, 1.1, 2.4])}, "resolution": [8, 8, 100]},
    {"name": "bad_camera", "camera": {"type": "PANO", "panorama_type": "MIRRORBALL"},
     "poses": {"1": pose([1.6, 1.1, 2.4])}, "resolution": [8, 8, 100]},
    {"name": "bad_transfer_syntax", "camera": PERSP, "poses": {"1": pose([1.6, 1.1, 2.4])},
     "resolution": [8, 8, 100], "transfer": {"source": "TEXT", "text": 'scale = "log"\nrange = [-3.0, 3.0\n'}},
    {"name": "bad_transfer_key", "camera": PERSP, "poses": {"1": pose([1.6, 1.1, 2.4])}, "resolution": [8, 8, 100],
     "transfer": {"source": "TEXT", "text": 'scale = "log"\nrange = [-3.0, 3.0]\ncolour = [1.0, 0.0, 0.0]\n'}},
    {"name": "bad_transfer_value", "camera": PERSP, "poses": {"1": pose([1.6, 1.1, 2.4])},
     "resolution": [8, 8, 100],
     "transfer": {"source": "TEXT", "text": 'scale = "log"\nrange = [-3.0, 3.0]\nlayers = [{ center = 0.5, width = -1.0, '
                  'color = [1.0, 1.0, 1.0], emission = 1.0, absorption = 1.0 }]\n'}},
]
BAD = {
    "bad_no_volume": "no volume object",
    "bad_foreign_vdb": "is not a .vdb written by `amrcast convert`",
    "bad_camera": "panoramic camera type MIRRORBALL is not supported",
    "bad_transfer_syntax": "transfer function in text block 'transfer.toml'",
    "bad_transfer_key": "transfer function in text block 'transfer.toml', line 3, column 1",
    "bad_transfer_value": "transfer function in text block 'transfer.toml': transfer.layers[0].width must be",
}
spec = {"amrcast": AMRCAST, "vdb": os.path.join(TMP, "g.vdb"), "volume_transform": VOLUME,
        "dataset_to_object": D.tolist(), "cases": cases}
with open("spec.json", "w") as f:
    json.dump(spec, f)
env = dict(os.environ, BLENDER_USER_RESOURCES=os.path.join(TMP, "user"))
t1 = time.monotonic()
p = subprocess.run([BPY, os.path.join(HERE, "blender_engine.py"), zip_path, TMP, "spec.json"],
                   capture_output=True, text=True, env=env)
t2 = time.monotonic()
with open("bpy.log", "w") as f:
    f.write(p.stdout + "\n---- stderr\n" + p.stderr)
if p.returncode != 0:
    print(p.stdout[-3000:], p.stderr[-3000:])
    check(False, f"blender_engine.py exit {p.returncode}")
    sys.exit(1)
bl = json.loads(p.stdout.strip().splitlines()[-1])
R = bl["cases"]
print(f"Blender {bl['blender']}: {len(R)} cases in {t2 - t1:.1f} s")
check("Traceback" not in p.stdout + p.stderr, "no Python traceback in Blender's log")
check("differs from Blender's" not in p.stdout, "the engine's double-precision eyes agree with Blender's (1e-5)")


# ------------------------------------------------------------ expected scenes


def dataset_camera(ev):
    """Camera pose in dataset coordinates from Blender's evaluated matrices."""
    w = np.asarray(ev["volume"]) @ D
    k = float(np.cbrt(np.linalg.det(w[:3, :3])))
    c = np.linalg.solve(w, np.asarray(ev["camera"]))
    pos, fwd, up = c[:3, 3], -c[:3, 2] / np.linalg.norm(c[:3, 2]), c[:3, 1] / np.linalg.norm(c[:3, 1])
    return w, k, pos, fwd, up


def toml(v):
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {toml(x)}" for k, x in v.items()) + " }"


def scene_file(name, transfer, cameras, outputs, paths=""):
    lines = [f'[volume]\nfile = "{TMP}/g.vdb"\nfield = "density"\n']
    if transfer is None:  # the documented default: a viridis colormap over the field's range
        stats = info["fields"][0]["stats"]
        lo, hi = min(s["min_positive"] for s in stats), max(s["max"] for s in stats)
        ext = max(r - l for l, r in zip(info["domain_left"], info["domain_right"]))
        lines.append(f'[transfer]\nscale = "log"\nrange = {toml([math.log10(lo), math.log10(hi)])}\n'
                     f'colormap = {{ name = "viridis", emission = {toml(2.0 / ext)}, absorption = {toml(4.0 / ext)} }}\n')
    elif transfer["source"] == "TEXT":
        lines.append("[transfer]\n" + transfer["text"])
    else:
        lines.append(open(transfer["file"]).read())
    tolerance = f32(next((c for c in cases if c["name"] == name), {}).get("pixel_tolerance", 2.0 ** -8))
    lines.append(f"[render]\nstep_density = 2.0\nmin_transmittance = {f32(1e-4)!r}\npixel_tolerance = {tolerance!r}\n"
                 "fps = 24.0\n")
    depth = 'depth_opacity = 0.25\n'  # the test's Render Properties > amrcast > Depth Opacity
    for cname, keys in cameras.items():
        lines.append(f"[camera.{cname}]\n" + "".join(f"{k} = {toml(v)}\n" for k, v in keys.items()))
    lines.append(paths)
    for cname, path, frames in outputs:
        lines.append(f'[[output]]\ncamera = "{cname}"\npath = "{path}"\nframes = "{frames}"\npixel = "float"\n'
                     'normalization = "none"\naovs = ["depth", "optical_depth", "transmittance"]\n' + depth)
    path = f"expected/{name}.toml"
    os.makedirs("expected", exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines))
    run(AMRCAST, "render", path, "-q", "--force")


def lens_keys(c, size):
    """The perspective keys by Blender's rules: the sensor spans the fitted
    side (AUTO: the wider one; VERTICAL: sensor_height spans the height),
    the shift is in units of that side."""
    w, h = size
    fit_h = c["sensor_fit"] == "HORIZONTAL" or (c["sensor_fit"] == "AUTO" and w >= h)
    sensor = c.get("sensor_height", 24.0) if c["sensor_fit"] == "VERTICAL" else c["sensor_width"]
    h_ap, v_ap = (sensor, sensor * h / w) if fit_h else (sensor * w / h, sensor)
    return {"focal_length": c["lens"], "horizontal_aperture": h_ap, "vertical_aperture": v_ap,
            "horizontal_aperture_offset": c["shift_x"] * sensor, "vertical_aperture_offset": c["shift_y"] * sensor}


def f32(v):
    """A value as Blender stores it (float properties are single precision)."""
    return float(np.float32(v)) if isinstance(v, float) else v


def expected(case):
    """The case's scene as a person would write it from the .blend's values:
    Blender's float properties are float32, so the values are rounded as
    Blender holds them (the renderer's step placement makes pixels jump by
    ~1e-3 for a 1e-8 change of a camera, so 1e-6 needs the same inputs)."""
    name = case["name"]
    c = {k: f32(v) for k, v in case["camera"].items()}
    ev = R[name]["evaluated"]["1"]
    w, k, pos, fwd, up = dataset_camera(ev)
    size = ev["size"]
    base = {"type": "Camera", "position": pos.tolist(), "focus": (pos + fwd).tolist(), "up": up.tolist(),
            "resolution": size}
    tf = case.get("transfer")
    def camera_per_view(matrices):
        """One perspective camera per view, from each view's Blender matrix."""
        cams, outs, views = {}, [], {}
        for view, m in matrices.items():
            _, _, p, fw, u = dataset_camera(dict(ev, camera=m))
            cams[view] = dict(base, lens="perspective", position=p.tolist(), focus=(p + fw).tolist(), up=u.tolist(),
                              clipping_range=[c["clip_start"] / k, c["clip_end"] / k], **lens_keys(c, size))
            outs.append((view, f"{TMP}/expected/{name}_{view}.exr", "1"))
            views[view] = (f"expected/{name}_{view}.exr", "", (0.0, k))
        scene_file(name, tf, cams, outs)
        return views

    if name == "multiview":
        return camera_per_view({"left": ev["camera"], "right": ev["camera_right"]})
    if name in ("persp", "persp_vertical", "persp_border", "persp_adaptive"):
        cam = dict(base, lens="perspective", clipping_range=[c["clip_start"] / k, c["clip_end"] / k],
                   **lens_keys(c, size))
        scene_file(name, tf, {"main": cam}, [("main", f"{TMP}/expected/{name}.exr", "1")])
        return {"": (f"expected/{name}.exr", "", (0.0, k))}
    if name == "ortho":
        wd, ht = size
        right = np.cross(fwd, up)
        near, far = c["clip_start"] / k, c["clip_end"] / k
        s = c["ortho_scale"] / k
        focus = pos + fwd * (near + far) / 2 + right * c["shift_x"] * s + up * c["shift_y"] * s
        cam = dict(base, lens="planar", focus=focus.tolist(), width=[s, s * ht / wd, far - near])
        del cam["position"]
        cam["normal"] = fwd.tolist()  # rays along the view axis (the shifted centre is off it)
        scene_file(name, tf, {"main": cam}, [("main", f"{TMP}/expected/{name}.exr", "1")])
        return {"": (f"expected/{name}.exr", "", (c["clip_start"], k))}
    if name == "fisheye":
        cam = dict(base, lens="fisheye", fov=math.degrees(c["fisheye_fov"]))
        scene_file(name, tf, {"main": cam}, [("main", f"{TMP}/expected/{name}.exr", "1")])
        return {"": (f"expected/{name}.exr", "", (0.0, k))}
    if name == "equirect":
        cam = dict(base, lens="equirect")
        scene_file(name, tf, {"main": cam}, [("main", f"{TMP}/expected/{name}.exr", "1")])
        return {"": (f"expected/{name}.exr", "", (0.0, k))}
    if name == "stereo_spherical":
        st = {k_: f32(v) for k_, v in case["stereo"].items()}
        pair = {"type": "StereoPair", "camera": "main", "mode": "ods",
                "interocular": {"absolute": st["interocular_distance"] / k}, "pole_attenuation": 0.0}
        scene_file(name, tf, {"main": dict(base, lens="equirect"), "eyes": pair},
                   [("eyes", f"{TMP}/expected/{name}.exr", "1")])
        f = f"expected/{name}.exr"
        return {"left": (f, "", (0.0, k)), "right": (f, "right.", (0.0, k))}
    if name == "stereo_parallel":
        # No amrcast StereoPair is parallel: one camera per eye by Blender's
        # rule (pivot RIGHT: the right eye is the camera, the left one is the
        # interocular along the camera's X axis to its left, same shift).
        st = {k: f32(v) for k, v in case["stereo"].items()}
        matrices = {}
        for view, dx in (("left", -st["interocular_distance"]), ("right", 0.0)):
            m = np.asarray(ev["camera"]).copy()
            m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0)
            t = np.eye(4)
            t[0, 3] = dx
            matrices[view] = (m @ t).tolist()
        return camera_per_view(matrices)
    if name.startswith("stereo"):
        st = {k: f32(v) for k, v in case["stereo"].items()}
        iod, conv = st["interocular_distance"] / k, st["convergence_distance"] / k
        right = np.cross(fwd, up)
        # Blender's pivot LEFT makes the camera the left eye, unsheared: the
        # pair's centre is half the interocular to its right, with the
        # right eye's whole shear (IOD*fl/Z0) split as an offset of the pair.
        # Pivot CENTER toe-in turns both eyes to the point at the
        # convergence distance, as amrcast's toe-in turns them to the focus.
        left = st["pivot"] == "LEFT"
        centre = pos + right * (iod / 2 if left else 0.0)
        mode = {"OFFAXIS": "off-axis", "TOE": "toe-in"}[st["convergence_mode"]]
        keys = lens_keys(c, size)
        if left and mode == "off-axis":
            keys["horizontal_aperture_offset"] -= iod / 2 * c["lens"] / conv
        cam = dict(base, lens="perspective", position=centre.tolist(), focus=(centre + fwd * conv).tolist(),
                   clipping_range=[c["clip_start"] / k, c["clip_end"] / k], **keys)
        pair = {"type": "StereoPair", "camera": "main", "mode": mode, "interocular": {"absolute": iod}}
        if mode == "off-axis":
            pair["zero_parallax"] = conv
        scene_file(name, tf, {"main": cam, "eyes": pair}, [("eyes", f"{TMP}/expected/{name}.exr", "1")])
        f = f"expected/{name}.exr"
        return {"left": (f, "", (0.0, k)), "right": (f, "right.", (0.0, k))}
    if name == "anim":
        keys = []
        for fr in ("1", "3"):
            _, _, p, fw, u = dataset_camera(R[name]["evaluated"][fr])
            keys.append({"frame": int(fr), "position": p.tolist(), "focus": (p + fw).tolist(), "up": u.tolist()})
        cam = dict(base, lens="perspective", clipping_range=[c["clip_start"] / k, c["clip_end"] / k],
                   **lens_keys(c, size))
        path = f'[path.move]\ncamera = "main"\ninterpolation = "linear"\nkeys = {toml(keys)}\n'
        scene_file(name, tf, {"main": cam}, [("main", f"{TMP}/expected/{name}.####.exr", "1-3")], path)
        return {fr: (f"expected/{name}.{int(fr):04d}.exr", "", (0.0, k)) for fr in ("1", "2", "3")}
    raise KeyError(name)


def channels(path):
    """Channels by name; a multi-part multi-view file (Blender's) by
    (view, name), each part naming its view."""
    out = {}
    for part in OpenEXR.File(path, separate_channels=True).parts:
        view = part.header.get("view")
        for n, ch in part.channels.items():
            out[(view, n) if view else n] = ch.pixels.astype(np.float64)
    return out


def blender_view(ch, view):
    """Blender's multilayer channels of one view: ViewLayer.PASS[.VIEW].C."""
    def get(pass_, c):
        for n in ([(view, f"ViewLayer.{pass_}.{c}")] if view else []) + [f"ViewLayer.{pass_}.{c}"]:
            if n in ch:
                return ch[n]
        raise KeyError(f"{pass_}.{c} of view {view!r} not in {sorted(ch)}")
    return get


def rel(a, b):
    """Largest |a - b| / max(1, |b|): absolute for values up to 1, relative
    above (optical depth, depth in scene units)."""
    return float((np.abs(a - b) / np.maximum(1.0, np.abs(b))).max())


def compare(name, bl_file, view, exp_file, prefix, depth_map, border=None):
    got = blender_view(channels(bl_file), view)
    want = channels(exp_file)
    if border is not None:
        # The Render Region as Blender rounds it (from the bottom left),
        # cut from the CLI's whole frame (rows from the top).
        h, w = next(iter(want.values())).shape
        x0, x1, y0, y1 = int(border[0] * w), int(border[1] * w), int(border[2] * h), int(border[3] * h)
        want = {n: a[h - y1 : h - y0, x0:x1] for n, a in want.items()}
    eye = {"": None, "right.": "right"}.get(prefix)
    if prefix == "" and "right.R" in want:
        eye = "left"
    aov = (lambda n, c: want[f"{n}.{eye}.{c}"]) if eye else (lambda n, c: want[f"{n}.{c}"])
    label = f"{name}{' ' + view if view else ''}"
    rgba = np.stack([got("Combined", c) for c in "RGBA"], -1)
    wrgba = np.stack([want[prefix + c] for c in "RGBA"], -1)
    lit = float((wrgba[..., 3] > 0.01).mean())
    d = rel(rgba, wrgba)
    check(d <= 1e-6 and lit > 0.05, f"{label}: Combined vs CLI diff {d:.1e} ({lit:.0%} of pixels lit)")
    z0, zk = depth_map
    wz = aov("depth", "Z")
    wz = np.where(wz >= 1e10, wz, z0 + zk * wz)
    dz = rel(got("Depth", "Z"), wz)
    hit = float((wz < 1e10).mean())
    check(dz <= 1e-6 and hit > 0.05, f"{label}: Depth (Blender units) rel diff {dz:.1e} ({hit:.0%} hit)")
    for p_ in ("optical_depth", "transmittance"):
        dd = rel(got(p_, "Y"), aov(p_, "Y"))
        check(dd <= 1e-6, f"{label}: {p_} diff {dd:.1e}")


def ndc_check(name):
    ev = R[name]["evaluated"]["1"]
    w = np.asarray(ev["volume"]) @ D
    hdr = OpenEXR.File(f"expected/{name}.exr").parts[0].header
    m = np.asarray(hdr["worldToNDC"], float)
    pts = [np.array([x, y, z, 1.0]) for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)] + [np.array([0.5] * 3 + [1])]
    # Blender renders through the camera matrix without its scale (the
    # cameras here carry the volume's 1.5).
    cam = np.asarray(ev["camera"]).copy()
    cam[:3, :3] /= np.linalg.norm(cam[:3, :3], axis=0)
    bl_m = np.asarray(ev["projection"]) @ np.linalg.inv(cam) @ w
    worst = 0.0
    for p_ in pts:
        a = p_ @ m
        b = bl_m @ p_
        # OpenEXR's NDC ([0, 1], +y down) from Blender's clip space ([-1, 1], +y up).
        bx, by = b[:2] / b[3]
        worst = max(worst, float(np.abs(a[:2] / a[3] - np.array([(bx + 1) / 2, (1 - by) / 2])).max()))
    check(worst <= 1e-5, f"{name}: amrcast worldToNDC vs Blender calc_matrix_camera, max NDC diff {worst:.1e}")


def centroid(path):
    get = blender_view(channels(path), "")
    lum = get("Combined", "R") + get("Combined", "G") + get("Combined", "B")
    ys, xs = np.mgrid[0 : lum.shape[0], 0 : lum.shape[1]]
    return np.array([(lum * (xs + 0.5)).sum(), (lum * (ys + 0.5)).sum()]) / lum.sum(), lum.shape


def cycles_check(case):
    """The brightness centroid of the engine's panorama against Cycles' of
    the same .blend: a mirrored or turned mapping would move it by many
    pixels (the centroid is placed well off the centre in x and y)."""
    name, r = case["name"], R[case["name"]]
    check(r["render"]["error"] is None, f"{name}: rendered ({r['render']['seconds']:.1f} s, Cycles {r['cycles_seconds']:.1f} s)")
    (ours, shape), (theirs, _) = centroid(f"blender/{name}.exr"), centroid(f"blender/{name}_cycles.exr")
    off = np.abs(theirs - np.array(shape[::-1]) / 2)
    d = float(np.hypot(*(ours - theirs)))
    check(d <= 1.0 and off.min() >= 4, f"{name}: brightness centroid {ours.round(2)} vs Cycles {theirs.round(2)}: "
          f"{d:.2f} px apart (<= 1), {off.round(1)} px off the centre (>= 4)")


# ------------------------------------------------------------------ checks

for case in cases:
    name = case["name"]
    if name.startswith("bad") or name == "cancel":
        continue
    if case.get("cycles"):
        cycles_check(case)
        continue
    # Per frame: non-decreasing up to 1.
    pr, frames, seg, good = R[name]["progress"], len(case["poses"]) if name != "anim" else 3, [], True
    for v in pr:
        seg.append(v)
        if v == 1.0:
            good &= seg == sorted(seg)
            seg = []
    check(good and not seg and pr.count(1.0) == frames,
          f"{name}: progress rises to 1 in each of its {frames} frame(s) ({len(pr)} updates)")
    r = R[name]["render"]
    check(r["error"] is None, f"{name}: rendered ({r['seconds']:.1f} s){'' if r['error'] is None else ': ' + r['error']}")
    if r["error"] is not None:
        continue
    views = expected(case)
    for view, (exp_file, prefix, dm) in views.items():
        if name == "anim":
            compare(name + " frame " + view, f"blender/{name}_{int(view):04d}.exr", "", exp_file, prefix, dm)
        else:
            compare(name, f"blender/{name}.exr", view, exp_file, prefix, dm, case.get("border"))
    if name == "multiview":
        # The views are the two cameras, not one of them twice.
        bl = channels(f"blender/{name}.exr")
        lr = [np.stack([blender_view(bl, v)("Combined", c) for c in "RGBA"], -1) for v in ("left", "right")]
        check(float(np.abs(lr[0] - lr[1]).max()) > 1e-2, f"{name}: the left and right views differ")
    if name == "persp":
        names = sorted(n for n in channels(f"blender/{name}.exr"))
        want = sorted([f"ViewLayer.Combined.{c}" for c in "RGBA"]
                      + ["ViewLayer.Depth.Z", "ViewLayer.optical_depth.Y", "ViewLayer.transmittance.Y"])
        check(names == want, f"{name}: the passes Blender writes are {names}")
    if name in ("persp", "persp_vertical", "ortho"):
        ndc_check(name)

c = R["cancel"]
cc = c["cancel"]
check(cc["cli_started"] and not any(cc["cli_alive"]) and cc["cli_returncode"] == [-9],
      f"cancel: the CLI was killed (exit {cc['cli_returncode']}) and is gone")
# The CLI killed (above) is what shows the render stopped rather than ran to
# the frame's end; this bound only catches an add-on left waiting on it. The
# add-on polls every 20 ms, but Blender's own teardown of the result took
# 1.02 s once on a loaded 2-core host: a tighter bound tested the host.
check(cc["stopped_after_break"] is not None and cc["stopped_after_break"] < 5.0,
      f"cancel: render returned {cc['stopped_after_break']:.3f} s after test_break turned true (< 5 s)")
check(c["render"]["seconds"] >= 1.0, f"cancel: the render had run {c['render']['seconds']:.2f} s (>= the 1 s before the break)")
pr = cc["progress"]
check(sum(0 < v < 1 for v in pr) >= 2 and all(0 <= v < 1 for v in pr) and pr == sorted(pr),
      f"cancel: Blender's progress bar moved within the frame before Esc: {[round(v, 2) for v in pr[:12]]}")
check(c["after"]["error"] is None and os.path.exists("blender/after_cancel.exr"),
      f"cancel: the next render works ({c['after']['seconds']:.1f} s)")

for name, want in BAD.items():
    err = R[name]["render"]["error"] or ""
    check(err.startswith("Error: amrcast: ") and want in err, f"{name}: report {err.strip()!r}")

print(f"times: set-up {t1 - t0:.1f} s, Blender {t2 - t1:.1f} s, CLI and checks {time.monotonic() - t2:.1f} s")
print(f"{counts[0]} passed, {counts[1]} failed")
sys.exit(0 if ok else 1)
