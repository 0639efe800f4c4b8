"""Blender's camera, volume object and transfer settings as an amrcast scene
(docs/blender.md has the mapping table). Plain Python and numpy: the engine
(__init__.py) reads the values out of bpy and hands them over here.

Coordinates: amrcast renders in the dataset's coordinates. The .vdb places
dataset point x at (x - offset) * scale in the volume object's space (the
hierarchy record's `world` map) and the object's matrix takes it on to
Blender's world, so every camera is carried into dataset coordinates by the
inverse of W = matrix_world @ S(scale) @ T(-offset). W must be a similarity
(rotation, translation, one scale k): then rays, angles and the optical depth
are the same in both spaces and lengths differ by the factor k.
"""
import json
import math
import re
import tomllib

import numpy as np


class SetupError(Exception):
    """A set-up amrcast cannot render; the message says what to change."""


# ---------------------------------------------------------------- TOML out

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k):
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        # repr is the shortest string that reads back as the same double.
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(scene, head=None):
    """A scene dict as TOML: top-level tables, `camera` as [camera.NAME],
    `output` as [[output]]. `head` (a Transfer with verbatim text) goes first,
    in place of the `transfer` table, so that amrcast's line numbers in it are
    the user's own."""
    lines = []
    if head is not None and head.verbatim is not None:
        lines += head.verbatim.rstrip("\n").split("\n") + [""]
    for name, table in scene.items():
        if name == "transfer" and head is not None and head.verbatim is not None:
            continue
        if name == "camera":
            for cam, t in table.items():
                lines.append(f"[camera.{_key(cam)}]")
                lines += [f"{_key(k)} = {_value(v)}" for k, v in t.items()]
                lines.append("")
        elif name == "output":
            for t in table:
                lines.append("[[output]]")
                lines += [f"{_key(k)} = {_value(v)}" for k, v in t.items()]
                lines.append("")
        else:
            lines.append(f"[{_key(name)}]")
            lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
            lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------- transfer function


class Transfer:
    """A user's transfer function: the table, and the text to put at the top
    of the scene as it is (None when it must be written from the table)."""

    def __init__(self, table, where, verbatim=None, header_lines=0):
        self.table, self.where, self.verbatim, self.header_lines = table, where, verbatim, header_lines

    def lines(self):
        """The scene file's lines (1-based, inclusive) the text occupies."""
        n = self.verbatim.count("\n") + 1 if self.verbatim is not None else 0
        return 1, n

    def explain(self, message, scene_path):
        """amrcast's message about the scene file, with a line inside the
        transfer text turned into a line of the user's text."""
        def repl(m):
            line = int(m.group(1))
            lo, hi = self.lines()
            if self.verbatim is not None and lo <= line <= hi and line > self.header_lines:
                return f"transfer function in {self.where}, line {line - self.header_lines}, column {m.group(2)}"
            return f"the scene written for amrcast, line {line}, column {m.group(2)}"
        message = re.sub(re.escape(scene_path) + r": line (\d+), column (\d+)", repl, message)
        message = message.replace(f"{scene_path}: [transfer]: ", f"transfer function in {self.where}: ")
        return message.replace(scene_path, "the scene written for amrcast")


def parse_transfer(text, where):
    """The `[transfer]` table of a TOML snippet: either a `[transfer]` table
    (a whole scene file is fine, only its transfer table is used) or its keys
    alone. Syntax errors carry tomllib's line and column; the keys themselves
    are checked by amrcast's scene parser when it reads the scene."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SetupError(f"transfer function in {where}: {e}") from None
    if "transfer" in doc:
        t = doc["transfer"]
        if not isinstance(t, dict):
            raise SetupError(f"transfer function in {where}: `transfer` is not a table")
        return Transfer(t, where, text if len(doc) == 1 else None)
    if not doc:
        raise SetupError(f"transfer function in {where} is empty; expected the keys of a [transfer] table "
                         "(docs/transfer.md)")
    return Transfer(doc, where, "[transfer]\n" + text, header_lines=1)


def default_transfer(info, field, colormap):
    """A colormap over the field's value range (all levels): log10 when the
    positive values span more than two decades, else linear. Emission and
    absorption are per dataset unit, scaled to the domain's largest extent so
    that the whole domain shows without saturating."""
    f = next(x for x in info["fields"] if x["name"] == field)
    lo = min(s["min"] for s in f["stats"])
    hi = max(s["max"] for s in f["stats"])
    pos = [s["min_positive"] for s in f["stats"] if s.get("min_positive") is not None]
    extent = max(r - l for l, r in zip(info["domain_left"], info["domain_right"]))
    if pos and min(pos) > 0 and hi > 100 * min(pos):
        scale, rng = "log", [math.log10(min(pos)), math.log10(hi)]
    else:
        scale, rng = "linear", [float(lo), float(hi)]
    if not rng[1] > rng[0]:
        rng = [rng[0] - 0.5, rng[0] + 0.5]
    return {
        "scale": scale,
        "range": rng,
        "colormap": {"name": colormap, "emission": 2.0 / extent, "absorption": 4.0 / extent},
    }


# ---------------------------------------------------------------- geometry


def dataset_map(object_matrix, world):
    """W (dataset -> Blender world) and its scale k; refuses shear and
    non-uniform scale, which no amrcast camera can undo."""
    s, off = float(world["scale"]), np.asarray(world["offset"], float)
    m = np.asarray(object_matrix, float)
    ds = np.eye(4)
    ds[:3, :3] *= s
    ds[:3, 3] = -s * off
    w = m @ ds
    a = w[:3, :3]
    g = a.T @ a
    k2 = np.trace(g) / 3.0
    if not (k2 > 0 and np.max(np.abs(g - k2 * np.eye(3))) <= 1e-5 * k2 and np.linalg.det(a) > 0):
        raise SetupError(
            "the volume object's transform has shear, a non-uniform scale or a mirror; amrcast renders the "
            "volume under rotation, translation and one uniform scale (apply the rest to the camera instead)"
        )
    return w, math.sqrt(k2)


def camera_pose(cam_world, w):
    """Camera position, view direction and up (its -Z and +Y) in dataset
    coordinates, from Blender's camera matrix and W."""
    c = np.linalg.solve(w, np.asarray(cam_world, float))
    pos = c[:3, 3]
    fwd = -c[:3, 2] / np.linalg.norm(c[:3, 2])
    up = c[:3, 1] / np.linalg.norm(c[:3, 1])
    return pos, fwd, up


def _v(a):
    return [float(x) for x in a]


def sensor_fit(cam, w, h, aspect):
    """(fit is horizontal, sensor size along the fitted side, the fitted
    side in pixels) as Blender's BKE_camera_params_compute_viewplane has it."""
    ax, ay = aspect
    fit = cam["sensor_fit"]
    horizontal = (ax * w >= ay * h) if fit == "AUTO" else fit == "HORIZONTAL"
    sensor = cam["sensor_height"] if fit == "VERTICAL" else cam["sensor_width"]
    ycor = ay / ax
    return horizontal, sensor, (w if horizontal else ycor * h), ycor


def camera_table(cam, cam_world, w_map, k, size, aspect, shift_x):
    """The [camera.NAME] table of one view of a Blender camera.

    cam: the camera data's values (type, lens, sensor_*, shift_y, ortho_scale,
    clip_start/end, panorama_type, fisheye_fov, latitude/longitude ranges);
    shift_x: the view's horizontal shift (Blender's per-eye shift for
    off-axis stereo). Returns (table, depth map (a, b): Blender Z = a + b*z)."""
    w, h = size
    pos, fwd, up = camera_pose(cam_world, w_map)
    t = {"type": "Camera"}
    if cam["type"] == "PERSP":
        horizontal, sensor, viewfac, ycor = sensor_fit(cam, w, h, aspect)
        # Blender's view plane at distance lens spans (pixels * sensor / viewfac)
        # and is shifted by shift * sensor: USD's apertures and offsets in mm.
        t.update(lens="perspective", position=_v(pos), focus=_v(pos + fwd), up=_v(up),
                 resolution=[w, h], focal_length=float(cam["lens"]),
                 horizontal_aperture=w * sensor / viewfac, vertical_aperture=ycor * h * sensor / viewfac,
                 horizontal_aperture_offset=shift_x * sensor, vertical_aperture_offset=cam["shift_y"] * sensor,
                 clipping_range=[cam["clip_start"] / k, cam["clip_end"] / k])
        return t, (0.0, k)
    if cam["type"] == "ORTHO":
        horizontal, _sensor, viewfac, ycor = sensor_fit(cam, w, h, aspect)
        size_w = cam["ortho_scale"] * w / viewfac
        size_h = cam["ortho_scale"] * ycor * h / viewfac
        right = np.cross(fwd, up)
        near, far = cam["clip_start"] / k, cam["clip_end"] / k
        # The planar image centre: the slab's middle, moved by the shift
        # (in units of the fitted side, as Blender's view plane).
        centre = (pos + fwd * 0.5 * (near + far)
                  + right * (shift_x * cam["ortho_scale"] / k) + up * (cam["shift_y"] * cam["ortho_scale"] / k))
        # `normal`, not `position`: the rays run along the view axis, and
        # the shifted centre is off it.
        t.update(lens="planar", normal=_v(fwd), focus=_v(centre), up=_v(up), resolution=[w, h],
                 width=[size_w / k, size_h / k, far - near])
        # amrcast's planar depth runs from the slab's near face; Blender's Z
        # from the camera plane.
        return t, (cam["clip_start"], k)
    if cam["type"] == "PANO":
        p = cam["panorama_type"]
        if p == "FISHEYE_EQUIDISTANT":
            t.update(lens="fisheye", position=_v(pos), focus=_v(pos + fwd), up=_v(up), resolution=[w, h],
                     fov=math.degrees(cam["fisheye_fov"]))
            return t, (0.0, k)
        if p == "EQUIRECTANGULAR":
            full = (cam["latitude_min"], cam["latitude_max"], cam["longitude_min"], cam["longitude_max"])
            want = (-math.pi / 2, math.pi / 2, -math.pi, math.pi)
            if any(abs(a - b) > 1e-6 for a, b in zip(full, want)):
                raise SetupError(
                    "equirectangular camera with a partial latitude/longitude range; amrcast's equirect lens "
                    "covers the full 360 x 180 degrees (set latitude -90..90 and longitude -180..180)"
                )
            t.update(lens="equirect", position=_v(pos), focus=_v(pos + fwd), up=_v(up), resolution=[w, h])
            return t, (0.0, k)
        raise SetupError(
            f"panoramic camera type {p} is not supported; amrcast renders Fisheye Equidistant (a dome master) "
            "and Equirectangular panoramas"
        )
    raise SetupError(f"camera type {cam['type']} is not supported; expected Perspective, Orthographic or Panoramic")


def ods_pair(center, stereo, k):
    """A StereoPair table for Blender's spherical stereo on a panorama."""
    t = {"type": "StereoPair", "camera": center, "mode": "ods",
         "interocular": {"absolute": stereo["interocular_distance"] / k}}
    if stereo["use_pole_merge"]:
        # Blender fades the baseline between two altitudes; amrcast's is
        # cos(latitude)^p. p = 1 is the nearest simple match.
        t["pole_attenuation"] = 1.0
    else:
        t["pole_attenuation"] = 0.0
    return t


def stereo_eye(cam_world, stereo, is_left, shift_x, sensor_width, lens):
    """Blender's eye camera for Stereo 3D in double precision: the model
    matrix and horizontal shift of BKE_camera_multiview_model_matrix and
    camera_stereo3d_shift_x (blenkernel/intern/camera.cc), which Blender
    computes in float32. The engine checks the result against Blender's
    own (RenderEngine.camera_model_matrix and camera_shift_x).

    stereo: convergence_mode (OFFAXIS, PARALLEL, TOE), pivot (LEFT, RIGHT,
    CENTER), interocular_distance, convergence_distance."""
    m = np.asarray(cam_world, float).copy()
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0)  # Blender drops the camera's scale
    iod, conv = stereo["interocular_distance"], stereo["convergence_distance"]
    mode, pivot = stereo["convergence_mode"], stereo["pivot"]
    if (pivot == "LEFT" and is_left) or (pivot == "RIGHT" and not is_left):
        return m, shift_x
    fac = 0.5 if pivot == "CENTER" else 1.0
    fac_signed = fac if is_left else -fac
    shift = shift_x
    if mode == "OFFAXIS":
        # Blender divides by sensor_width whatever the sensor fit.
        shift += (iod / sensor_width) * (lens / conv) * fac_signed
    if mode != "TOE":
        t = np.eye(4)
        t[0, 3] = -iod * fac_signed
        return m @ t, shift

    def rot(angle):
        r = np.eye(4)
        c, s = math.cos(angle), math.sin(angle)
        r[0, 0], r[0, 2], r[2, 0], r[2, 2] = c, -s, s, c
        return r

    half = math.atan((iod * 0.5) / conv)
    if pivot == "CENTER":
        # Each eye half the interocular aside, turned to the point at the
        # convergence distance.
        t = rot(half * (1 if is_left else -1))
        t[0, 3] = -iod * fac_signed
        return m @ t, shift
    # One eye is the camera; the other turns by twice the angle about it.
    r = rot(half * fac_signed)
    t = np.eye(4)
    t[0, 3] = -iod * fac_signed
    return m @ r @ t @ r, shift


def stereo_pair(cam, stereo, cam_world, w_map, k, size, aspect):
    """Blender's Stereo 3D as one amrcast StereoPair, when it is one:
    (centre camera table, pair table, depth map), else None (the engine then
    renders each of Blender's eyes as its own camera). amrcast makes the
    eyes itself, so a pair gives the same pixels as a scene file with the
    same StereoPair; the image moves by up to ~1e-3 for camera changes of
    1e-9 (the integrator's step placement), so that matters at 1e-6.

    - Off-axis, perspective, sensor fitted horizontally: amrcast's
      off-axis pair (Blender's shear uses sensor_width whatever the fit, so
      only then is it the pair's). Pivot LEFT/RIGHT makes that camera an
      unsheared eye: the pair's centre is half the interocular aside and
      carries half the shear as an aperture offset.
    - Toe-in with pivot CENTER: amrcast's toe-in towards the point at the
      convergence distance.
    """
    if cam["type"] != "PERSP":
        return None
    mode, pivot = stereo["convergence_mode"], stereo["pivot"]
    iod, conv = stereo["interocular_distance"] / k, stereo["convergence_distance"] / k
    w, h = size
    horizontal, sensor, _viewfac, _ycor = sensor_fit(cam, w, h, aspect)
    if mode == "OFFAXIS" and horizontal and cam["sensor_fit"] != "VERTICAL":
        t, depth = camera_table(cam, cam_world, w_map, k, size, aspect, cam["shift_x"])
        if pivot != "CENTER":
            side = 1.0 if pivot == "LEFT" else -1.0
            pos, fwd, up = camera_pose(cam_world, w_map)
            right = np.cross(fwd, up)
            centre = pos + right * (side * iod / 2)
            t["position"], t["focus"] = _v(centre), _v(centre + fwd)
            t["horizontal_aperture_offset"] -= side * (iod / 2) * cam["lens"] / conv
        return t, {"type": "StereoPair", "camera": "centre", "mode": "off-axis",
                   "interocular": {"absolute": iod}, "zero_parallax": conv}, depth
    if mode == "TOE" and pivot == "CENTER":
        t, depth = camera_table(cam, cam_world, w_map, k, size, aspect, cam["shift_x"])
        pos, fwd, _up = camera_pose(cam_world, w_map)
        t["focus"] = _v(pos + fwd * conv)
        return t, {"type": "StereoPair", "camera": "centre", "mode": "toe-in",
                   "interocular": {"absolute": iod}}, depth
    return None


_PROGRESS = re.compile(r"^amrcast: progress (.+) (?:(\d+)/(\d+)|(done))$")


class Progress:
    """A frame's progress from `amrcast render --progress-lines`: one
    "rendering" bar of row bands per view when the scene has one output (a
    StereoPair renders both eyes, one after the other), a "frames" bar over
    the outputs when it has several (one camera per eye)."""

    def __init__(self, views):
        self.views, self.bars_done, self.current, self.frames = views, 0, 0.0, 0.0
        self.status = "starting"

    @property
    def fraction(self):
        rows = (self.bars_done + self.current) / self.views
        return min(1.0, max(rows, self.frames))

    def feed(self, text):
        """Takes whole lines of the CLI's stderr; True if anything moved."""
        moved = False
        for line in text.splitlines():
            m = _PROGRESS.match(line.strip())
            if not m:
                continue
            what, pos, total, done = m.groups()
            moved = True
            if what == "frames":
                if not done:
                    self.frames = int(pos) / max(1, int(total))
                continue
            if done:
                self.bars_done, self.current = self.bars_done + 1, 0.0
            else:
                self.current = max(self.current, int(pos) / max(1, int(total)))
            view = min(self.bars_done + 1, self.views)
            self.status = f"{what} (view {view} of {self.views})" if self.views > 1 else what
        return moved
