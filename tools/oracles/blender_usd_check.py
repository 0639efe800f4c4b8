"""tools/check-blender --usd: an `amrcast export-usd` stage in Blender (PyPI
bpy) against pxr (PyPI usd-core) and amrcast itself. Exit 1 on a failure.

  blender_usd_check.py AMRCAST BPY_PYTHON TMPDIR

1. Cameras: Blender's matrix_world and projection (calc_matrix_camera) of
   every imported camera at frames 1-3 equal pxr's world matrix (turned
   Z-up as Blender's importer does: +90 deg about X) and GfFrustum
   projection, to 1e-6 (relative to max(1, |value|)).
2. Render camera and resolution come through (the add-on
   tools/blender/amrcast_usd.py); Cycles renders a visible volume whose
   brightness centroid is within 2 px of amrcast's at 320x180.
3. The compositing recipe (docs/compositing.md) gives both eyes of an
   amrcast multi-view EXR bit for bit.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np
import OpenEXR

AMRCAST, BPY, TMP = os.path.abspath(sys.argv[1]), sys.argv[2], sys.argv[3]
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
def layer(center, color, emission, absorption):
    return dict(center=center, width=0.4, color=color, emission=emission, absorption=absorption)


# The scene (JSON, which scene files also accept): an animated perspective
# camera with an aperture offset and its off-axis stereo pair.
SCENE = {
    "volume": {"file": "g.vdb", "field": "density"},
    "transfer": {
        "scale": "log",
        "range": [-3.0, 3.0],
        "layers": [layer(0.5, [1.0, 0.6, 0.2], 8.0, 1.0), layer(2.0, [0.3, 0.6, 1.0], 20.0, 4.0)],
    },
    "render": {"fps": 30},  # not Blender's default 24: the add-on sets it
    "camera": {
        "main": dict(type="Camera", lens="perspective", position=[1.4, 1.0, 2.2], focus=[0.53, 0.47, 0.51],
                     fov=30.0, horizontal_aperture_offset=1.5, resolution=[320, 180]),
        "eyes": dict(type="StereoPair", camera="main"),
        # Orthographic: Blender's import takes its aperture for the ortho
        # scale without USD's tenth; the add-on corrects it.
        "top": dict(type="Camera", lens="planar", normal=[0.0, -1.0, 0.0], up=[0.0, 0.0, -1.0],
                    width=[1.0, 0.5625, 2.0], resolution=[320, 180]),
    },
    "path": {"move": dict(camera="main", keys=[dict(frame=1, position=[1.4, 1.0, 2.2]),
                                               dict(frame=3, position=[0.9, 0.8, 2.6])])},
    "output": [
        dict(camera=c, path=f"out/{c}.####.exr", frames=fr, pixel="float", normalization="none")
        for c, fr in (("main", "1-3"), ("eyes", "1"), ("top", "1-3"))
    ],
}
R = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])  # Y-up -> Z-up
ok = True


def run(*cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def last_json(text):
    return json.loads(text.strip().splitlines()[-1])


def check(cond, msg):
    global ok
    print(("ok   " if cond else "FAIL ") + msg)
    ok &= bool(cond)


def rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def rgba(path, view=None):
    ch = OpenEXR.File(path).parts[0].channels
    return ch["RGBA" if view in (None, "left") else view].pixels.astype(np.float64)


def centroid(img):
    lum = img[..., 0] * 0.2126 + img[..., 1] * 0.7152 + img[..., 2] * 0.0722
    ys, xs = np.mgrid[0 : lum.shape[0], 0 : lum.shape[1]]
    s = lum.sum()
    return np.array([(lum * (xs + 0.5)).sum() / s, (lum * (ys + 0.5)).sum() / s]), lum.max()


t0 = time.time()
os.chdir(TMP)
json.dump(SCENE, open("s.json", "w"))
run(AMRCAST, "convert", "synthetic:gauss:32", "-o", "g.vdb", "--quiet")
run(AMRCAST, "render", "s.json", "-q")
run(AMRCAST, "export-usd", "s.json", "-o", "stage/shot.usda", "-q")
pxr = json.loads(run(sys.executable, os.path.join(HERE, "usd_export.py"), "stage/shot.usda"))
t1 = time.time()
bl = last_json(
    run(BPY, os.path.join(HERE, "blender_usd.py"), "import", os.path.abspath("stage/shot.usda"),
        os.path.join(ROOT, "tools/blender/amrcast_usd.py"), os.path.abspath("blender.exr"), "2", "1", "2", "3")
)
t2 = time.time()
print(f"Blender {bl['blender']}: objects {bl['objects']}")

# 1. Cameras at frames 1-3.
worst_m = worst_p = 0.0
n = 0
for prim, c in pxr["cameras"].items():
    name = prim.rsplit("/", 1)[1]
    b = bl["cameras"].get(name)
    check(b is not None, f"camera {name} imported")
    if b is None:
        continue
    for fr in pxr_frames if (pxr_frames := c["frames"]) else []:
        f = str(int(fr["time"]))
        want_m = R @ np.array(fr["transform"]).reshape(4, 4).T
        want_p = np.array(fr["projection"]).reshape(4, 4).T
        worst_m = max(worst_m, rel_err(b["frames"][f]["matrix_world"], want_m))
        worst_p = max(worst_p, rel_err(b["frames"][f]["projection"], want_p))
        n += 1
check(n == 12, f"{n} camera-frames compared (4 cameras, one orthographic, x 3 frames)")
check(worst_m <= 1e-6, f"matrix_world vs pxr world matrix: {worst_m:.1e}")
check(worst_p <= 1e-6, f"projection vs pxr GfFrustum: {worst_p:.1e}")
check(all(abs(bl["cameras"][k]["lens"] - 100 * c["frames"][0]["focal_length"]) < 1e-3
          for k, c in ((p.rsplit("/", 1)[1], c) for p, c in pxr["cameras"].items()) if k != "top"),
      "lens reads as millimetres")

# 2. Render camera, resolution, a visible volume where amrcast draws it.
check(bl["camera"] == "main" and bl["resolution"] == [320, 180], f"scene camera {bl['camera']}, resolution {bl['resolution']}")
check(bl["frames"] == [1, 3], f"frame range {bl['frames']}")
check(abs(bl["fps"] - 30.0) < 1e-9, f"frame rate {bl['fps']} (the stage's 30)")
check(bool(bl["volume_material"]), f"volume material {bl['volume_material']}")
ours, peak_ours = centroid(rgba("out/main.0002.exr"))
img = rgba("blender.exr")
theirs, peak_bl = centroid(img)
d = float(np.hypot(*(ours - theirs)))
print(f"     brightness centroid: amrcast {ours.round(2)}, Blender Cycles {theirs.round(2)} "
      f"(peak luminance {peak_ours:.3f} vs {peak_bl:.3f}; Cycles {bl['render_seconds']:.1f} s)")
check(peak_bl > 0.05 and (img[..., 3] > 0.1).sum() > 100, "Cycles renders a visible volume")
check(d <= 2.0, f"centroids {d:.2f} px apart (<= 2)")

# 3. The stereo compositing recipe, bit for bit.
os.makedirs("comp", exist_ok=True)
run(BPY, os.path.join(HERE, "blender_usd.py"), "composite", os.path.abspath("out/eyes.0001.exr"),
    os.path.abspath("comp"), "320", "180")
t3 = time.time()
left, right = rgba("out/eyes.0001.exr", "left"), rgba("out/eyes.0001.exr", "right")
check(not np.array_equal(left, right), "the eyes differ")
for view, f, want in (("left", "comp/comp_L.exr", left), ("right", "comp/comp_R.exr", right)):
    got = rgba(f)
    check(got.shape == want.shape and np.array_equal(got, want), f"{view} eye through Image -> Switch View: "
          f"max |diff| {np.abs(got - want).max() if got.shape == want.shape else 'shape ' + str(got.shape)}")
print(f"times: amrcast + pxr {t1 - t0:.1f} s, Blender import + render {t2 - t1:.1f} s, compositing {t3 - t2:.1f} s")
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
