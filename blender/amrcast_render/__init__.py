"""amrcast as a Blender render engine (Blender 4.2+, tested with 5.0.1).

Each frame (F12, Render Animation, `blender -b FILE -a`) the engine writes the
amrcast scene that matches Blender's camera, stereo views, resolution and the
volume object whose .vdb is an `amrcast convert` file, runs the amrcast CLI
on it and fills the RenderResult of every view from the EXR it writes:
Combined (premultiplied RGBA) and the passes Depth, optical_depth and
transmittance. docs/blender.md describes the set-up and the mapping.
"""
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import traceback

import bpy
import numpy as np

from . import exr
from .scene import (
    Progress,
    SetupError,
    Transfer,
    camera_table,
    dataset_map,
    default_transfer,
    ods_pair,
    parse_transfer,
    stereo_eye,
    stereo_pair,
    to_toml,
)

COLORMAPS = ("viridis", "inferno", "magma", "plasma", "cividis", "twilight", "turbo", "gray")
# How often the engine looks at Esc (test_break) and the CLI while it runs.
POLL_SECONDS = 0.02


def _break_requested(engine):
    """Esc in Blender's UI, as test_break() reports it. (Tests replace this
    function to press Esc headless: bpy resolves engine.test_break to the C
    method before any Python override.)"""
    return engine.test_break()


def _report_progress(engine, fraction):
    """Blender's progress bar (a hook for the same reason as above: tests
    watch the values, which update_progress does not show headless)."""
    engine.update_progress(fraction)


def _prefs(context):
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


def cli_path(context):
    """The amrcast command: the add-on preference, else $AMRCAST, else PATH."""
    p = _prefs(context)
    path = bpy.path.abspath(p.amrcast_path) if p and p.amrcast_path else os.environ.get("AMRCAST") or shutil.which("amrcast")
    if not path:
        raise SetupError("no amrcast command: set it in Preferences > Add-ons > amrcast, or $AMRCAST, or put amrcast on PATH")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise SetupError(f"amrcast command {path!r} is not an executable file (Preferences > Add-ons > amrcast)")
    return path


_INFO_CACHE = {}


def vdb_info(cli, path):
    """`amrcast info --json` of a .vdb, cached by path, size and mtime."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise SetupError(f"volume file {path}: {e.strerror}") from None
    key = (path, st.st_size, st.st_mtime_ns)
    if key not in _INFO_CACHE:
        r = subprocess.run([cli, "info", path, "--json"], capture_output=True, text=True)
        if r.returncode != 0:
            msg = r.stderr.strip().removeprefix("amrcast: error: ")
            raise SetupError(f"{path} is not a .vdb written by `amrcast convert`: {msg}")
        _INFO_CACHE.clear()
        _INFO_CACHE[key] = json.loads(r.stdout)
    return _INFO_CACHE[key]


# --------------------------------------------------------------- properties


def _is_volume(_self, obj):
    return obj.type == "VOLUME"


class AmrcastSceneSettings(bpy.types.PropertyGroup):
    volume: bpy.props.PointerProperty(
        name="Volume", type=bpy.types.Object, poll=_is_volume,
        description="The volume object whose .vdb amrcast renders (default: the only volume object shown in renders)")
    field: bpy.props.StringProperty(name="Field", description="Field to render (default: the file's first field)")
    transfer_source: bpy.props.EnumProperty(
        name="Transfer Function",
        items=[("DEFAULT", "Default", "A colormap over the field's value range"),
               ("TEXT", "Text", "A Blender text block holding a [transfer] table or its keys (saved in the .blend)"),
               ("FILE", "File", "A TOML file holding a [transfer] table (e.g. a scene file) or its keys")],
        default="DEFAULT")
    transfer_text: bpy.props.PointerProperty(name="Text", type=bpy.types.Text)
    transfer_file: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    colormap: bpy.props.EnumProperty(name="Colormap", items=[(c, c, "") for c in COLORMAPS], default="viridis",
                                     description="The default transfer function's colormap")
    step_density: bpy.props.FloatProperty(name="Step Density", default=2.0, min=0.01,
                                          description="Segments per cell of the level a ray crosses (per 2 or 4 cells where the field is smooth)")
    min_transmittance: bpy.props.FloatProperty(name="Min Transmittance", default=1e-4, min=0.0, max=1.0,
                                               precision=6, description="Early ray termination")
    depth_opacity: bpy.props.FloatProperty(name="Depth Opacity", default=0.5, min=0.0, max=1.0,
                                           description="Opacity at which the Depth pass records a ray's distance")
    pixel_tolerance: bpy.props.FloatProperty(
        name="Pixel Tolerance", default=2.0 ** -8, min=0.0, max=1.0, precision=6,
        description="Adaptive pixels, for frames from 2048 pixels on: a block of pixels whose traced corners agree "
                    "to this fraction of the frame's peak is interpolated; 0 traces every pixel")


class AmrcastViewLayerSettings(bpy.types.PropertyGroup):
    use_pass_optical_depth: bpy.props.BoolProperty(name="Optical Depth", description="Total optical depth along the ray")
    use_pass_transmittance: bpy.props.BoolProperty(name="Transmittance", description="exp(-optical depth): 1 - alpha")


class AmrcastPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__
    amrcast_path: bpy.props.StringProperty(
        name="amrcast command", subtype="FILE_PATH",
        description="The amrcast executable (default: $AMRCAST, else amrcast on PATH)")
    keep_files: bpy.props.BoolProperty(
        name="Keep scene files", description="Keep each frame's scene TOML and EXR in the temporary folder (for debugging)")

    def draw(self, context):
        self.layout.prop(self, "amrcast_path")
        self.layout.prop(self, "keep_files")


# --------------------------------------------------------------- the engine


def _camera_values(cam):
    keys = ("type", "lens", "sensor_fit", "sensor_width", "sensor_height", "shift_x", "shift_y", "ortho_scale", "clip_start",
            "clip_end", "panorama_type", "fisheye_fov", "latitude_min", "latitude_max", "longitude_min",
            "longitude_max")
    return {k: getattr(cam, k) for k in keys}


def _volume_object(scene, depsgraph):
    s = scene.amrcast
    if s.volume is not None:
        return s.volume
    # The volume objects this render shows (not hidden, not in an excluded
    # collection), as their originals.
    vols = [o.original for o in depsgraph.objects if o.type == "VOLUME"]
    if not vols:
        raise SetupError("no volume object: add one (Add > Volume > Import OpenVDB) whose file is an `amrcast convert` "
                         ".vdb, or pick it in Render Properties > amrcast")
    if len(vols) > 1:
        names = ", ".join(o.name for o in vols)
        raise SetupError(f"several volume objects ({names}); pick the one amrcast renders in Render Properties > amrcast")
    return vols[0]


def _transfer(settings, info, field):
    src = settings.transfer_source
    if src == "TEXT":
        if settings.transfer_text is None:
            raise SetupError("transfer function source is Text but no text block is chosen (Render Properties > amrcast)")
        return parse_transfer(settings.transfer_text.as_string(), f"text block {settings.transfer_text.name!r}")
    if src == "FILE":
        path = bpy.path.abspath(settings.transfer_file)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise SetupError(f"transfer function file {path!r}: {e.strerror}") from None
        return parse_transfer(text, path)
    return Transfer(default_transfer(info, field, settings.colormap), "the default transfer function")


class AmrcastRenderEngine(bpy.types.RenderEngine):
    bl_idname = "AMRCAST"
    bl_label = "amrcast"
    bl_use_preview = False
    bl_use_postprocess = True
    bl_use_spherical_stereo = True

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        if renderlayer.use_pass_z:
            self.register_pass(scene, renderlayer, "Depth", 1, "Z", "VALUE")
        if renderlayer.amrcast.use_pass_optical_depth:
            self.register_pass(scene, renderlayer, "optical_depth", 1, "Y", "VALUE")
        if renderlayer.amrcast.use_pass_transmittance:
            self.register_pass(scene, renderlayer, "transmittance", 1, "Y", "VALUE")

    def render(self, depsgraph):
        try:
            self._render(depsgraph)
        except SetupError as e:
            self.report({"ERROR"}, f"amrcast: {e}")
        except Exception as e:  # a bug: say so in the UI, keep the traceback in the log
            traceback.print_exc()
            self.report({"ERROR"}, f"amrcast: internal error {type(e).__name__}: {e} (traceback in the console)")

    def build_scene(self, depsgraph, views, workdir):
        """This frame's amrcast scene (a dict for to_toml) and how to read
        each of Blender's views back from the EXRs it writes into workdir."""
        scene = depsgraph.scene
        settings = scene.amrcast
        ctx = bpy.context
        cli = cli_path(ctx)
        vol = _volume_object(scene, depsgraph)
        path = bpy.path.abspath(vol.data.filepath)
        if not vol.data.filepath:
            raise SetupError(f"volume object {vol.name!r} has no file")
        if vol.data.is_sequence:
            raise SetupError(f"volume object {vol.name!r} is a file sequence; amrcast renders one .vdb")
        info = vdb_info(cli, path)
        names = [f["name"] for f in info["fields"]]
        field = settings.field or names[0]
        if field not in names:
            raise SetupError(f"field {field!r} is not in {path}; it has {', '.join(names)}")
        w_map, k = dataset_map(vol.evaluated_get(depsgraph).matrix_world, info["world"])

        cam_obj = scene.camera
        if cam_obj is None:
            raise SetupError("the scene has no camera")
        cam_eval = cam_obj.evaluated_get(depsgraph)
        cam = _camera_values(cam_eval.data)
        r = scene.render
        size = (self.resolution_x, self.resolution_y)
        aspect = (r.pixel_aspect_x, r.pixel_aspect_y)
        spherical = len(views) > 1 and self.use_spherical_stereo(cam_eval)
        stereo3d = r.use_multiview and r.views_format == "STEREO_3D"

        transfer = _transfer(settings, info, field)
        doc = {
            "volume": {"file": path, "field": field},
            "transfer": transfer.table,
            "render": {"step_density": settings.step_density, "min_transmittance": settings.min_transmittance,
                       "pixel_tolerance": settings.pixel_tolerance, "fps": r.fps / r.fps_base},
            "camera": {},
            "output": [],
        }
        out = {"pixel": "float", "compression": "none", "normalization": "none",
               "aovs": ["depth", "optical_depth", "transmittance"], "depth_opacity": settings.depth_opacity}
        if scene.frame_current >= 1:
            out["frames"] = str(scene.frame_current)
        # (Blender view, EXR file, its channel prefix, depth map, the view's
        # name in the file's AOV channels or None)
        plan = []
        if spherical:
            if len(views) != 2 or set(views) != {"left", "right"}:
                raise SetupError("spherical stereo needs Stereo 3D views left and right")
            # With spherical stereo Blender's eye matrix is the camera's own
            # (the engine offsets each ray): take it in double precision.
            t, depth = camera_table(cam, np.array(cam_eval.matrix_world), w_map, k, size, aspect, cam["shift_x"])
            doc["camera"]["center"] = t
            st = cam_eval.data.stereo
            if st.convergence_mode != "PARALLEL" or st.use_pole_merge:
                self.report({"WARNING"}, "amrcast: spherical stereo renders as amrcast's ODS, without convergence and "
                            "with cos(latitude) pole merging; Cycles' differs (docs/blender.md, A stereo shot)")
            doc["camera"]["eyes"] = ods_pair(
                "center", {"interocular_distance": st.interocular_distance, "use_pole_merge": st.use_pole_merge}, k)
            f = os.path.join(workdir, "eyes.exr")
            doc["output"].append(dict(camera="eyes", path=f, **out))
            plan = [("left", f, "", depth, "left"), ("right", f, "right.", depth, "right")]
        elif stereo3d and (pair := self._pair(cam_eval, cam, views, np.array(cam_eval.matrix_world), w_map, k, size,
                                              aspect)) is not None:
            centre, eyes, depth = pair
            doc["camera"]["centre"], doc["camera"]["eyes"] = centre, eyes
            f = os.path.join(workdir, "eyes.exr")
            doc["output"].append(dict(camera="eyes", path=f, **out))
            plan = [("left", f, "", depth, "left"), ("right", f, "right.", depth, "right")]
        else:
            multiview = r.use_multiview and r.views_format == "MULTIVIEW"
            for i, view in enumerate(views):
                view_cam = cam
                if len(views) == 1 and not r.use_multiview:
                    # The object's matrix in double precision (the engine
                    # call returns a float32 re-normalised copy).
                    m, shift_x = np.array(cam_eval.matrix_world), cam_eval.data.shift_x
                elif multiview:
                    # Each view renders its own camera, found by suffix
                    # (Cam_L -> Cam_R) as Blender's Multi-View does, with its
                    # own lens: the engine's camera matrix would be the
                    # scene camera's for every view.
                    view_eval = multiview_camera(scene, cam_obj, view).evaluated_get(depsgraph)
                    view_cam = _camera_values(view_eval.data)
                    m, shift_x = np.array(view_eval.matrix_world), view_eval.data.shift_x
                else:
                    # Blender's eye (pivot, interocular, convergence mode),
                    # recomputed in double precision where we know the rule.
                    self.active_view_set(view)
                    m = np.array(self.camera_model_matrix(cam_eval, use_spherical_stereo=False))
                    shift_x = self.camera_shift_x(cam_eval, use_spherical_stereo=False)
                    if stereo3d and view in ("left", "right"):
                        m, shift_x = self._eye(cam_eval, view, m, shift_x)
                t, depth = camera_table(view_cam, m, w_map, k, size, aspect, shift_x)
                name = f"view{i}"
                doc["camera"][name] = t
                f = os.path.join(workdir, f"{name}.exr")
                doc["output"].append(dict(camera=name, path=f, **out))
                plan.append((view, f, "", depth, None))
        return cli, doc, plan, transfer

    def _pair(self, cam_eval, cam, views, m_world, w_map, k, size, aspect):
        """An amrcast StereoPair for Blender's Stereo 3D, if it is one; its
        eyes are checked against Blender's own first."""
        if sorted(views) != ["left", "right"]:
            return None
        st = cam_eval.data.stereo
        keys = ("convergence_mode", "pivot", "interocular_distance", "convergence_distance")
        pair = stereo_pair(cam, {k_: getattr(st, k_) for k_ in keys}, m_world, w_map, k, size, aspect)
        if pair is None:
            return None
        for view in ("left", "right"):
            self.active_view_set(view)
            m = np.array(self.camera_model_matrix(cam_eval, use_spherical_stereo=False))
            shift = self.camera_shift_x(cam_eval, use_spherical_stereo=False)
            if self._eye(cam_eval, view, m, shift)[0] is m:
                return None  # Blender's rule is not the one we know
        return pair

    def _eye(self, cam_eval, view, blender_m, blender_shift):
        st = cam_eval.data.stereo
        keys = ("convergence_mode", "pivot", "interocular_distance", "convergence_distance")
        m, shift = stereo_eye(np.array(cam_eval.matrix_world), {k: getattr(st, k) for k in keys}, view == "left",
                              cam_eval.data.shift_x, cam_eval.data.sensor_width, cam_eval.data.lens)
        tol = 1e-5 * max(1.0, float(np.abs(m[:3, 3]).max()))
        if np.abs(m - blender_m).max() > tol or abs(shift - blender_shift) > 1e-5 * max(1.0, abs(shift)):
            # A Blender whose stereo rule changed: its float32 eye wins.
            msg = f"amrcast: the {view} eye differs from Blender's; using Blender's single-precision eye"
            print(msg)
            self.report({"WARNING"}, msg)
            return blender_m, blender_shift
        return m, shift

    def _render(self, depsgraph):
        scene = depsgraph.scene
        vl = depsgraph.view_layer
        prefs = _prefs(bpy.context)
        w, h = self.resolution_x, self.resolution_y
        # With a Render Region the result is the region (Blender's own
        # rounding of the border to pixels): the whole frame is rendered and
        # the region cut from it.
        region = render_region(scene.render, w, h)
        # The result's views are Blender's: one unnamed view without
        # multiview, left and right for Stereo 3D.
        result = self.begin_result(0, 0, region[2] - region[0], region[3] - region[1], layer=vl.name)
        # Not in bpy.app.tempdir, which Blender removes on exit: kept files stay.
        workdir = tempfile.mkdtemp(prefix="amrcast-")
        try:
            cli, doc, plan, transfer = self.build_scene(depsgraph, [v.name for v in result.views], workdir)
            scene_path = os.path.join(workdir, "scene.toml")
            with open(scene_path, "w", encoding="utf-8") as f:
                f.write(to_toml(doc, transfer))
            print(f"amrcast: frame {scene.frame_current}: {scene_path}")
            if self._run(cli, scene_path, len(plan), transfer):
                self._fill(result, vl, plan, region)
        finally:
            # Also after an error or Esc: an empty result leaves Blender
            # usable (end_result(cancel=True) made bpy 5.0.1 crash when the
            # still was then written).
            self.end_result(result)
            if not (prefs and prefs.keep_files):
                shutil.rmtree(workdir, ignore_errors=True)

    def _run(self, cli, scene_path, views, transfer):
        """Runs the CLI, polling test_break; False when cancelled."""
        log = open(os.path.join(os.path.dirname(scene_path), "amrcast.log"), "w+", encoding="utf-8")
        proc = subprocess.Popen([cli, "render", scene_path, "--progress-lines", "--force"], stdout=log, stderr=log,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        progress = Progress(views)
        seen = 0
        try:
            while proc.poll() is None:
                if _break_requested(self):
                    # Its own process group: the CLI and anything it started.
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
                    self.update_stats("", "amrcast: cancelled")
                    return False
                with open(log.name, "rb") as f:
                    f.seek(seen)
                    new = f.read()
                # Whole lines only; a partial one is read again next time.
                new = new[: new.rfind(b"\n") + 1]
                seen += len(new)
                if progress.feed(new.decode("utf-8", errors="replace")):
                    _report_progress(self, progress.fraction)
                    self.update_stats("", f"amrcast: {progress.status}")
                time.sleep(POLL_SECONDS)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            log.seek(0)
            text = log.read()
            log.close()
        if proc.returncode != 0:
            if "--progress-lines" in text and "unexpected argument" in text:
                raise SetupError(f"{cli} is older than this add-on (it has no render --progress-lines); "
                                 "use the amrcast of the same version")
            lines = [transfer.explain(ln.strip().removeprefix("amrcast: error: "), scene_path)
                     for ln in text.strip().splitlines() if ln.strip() and not ln.startswith("amrcast: progress ")]
            raise SetupError(" | ".join(lines[-6:]) if lines else f"amrcast render failed (exit {proc.returncode})")
        for ln in text.splitlines():
            if ln.startswith("amrcast: warning"):
                self.report({"WARNING"}, ln.strip())
        if progress.fraction < 1.0:
            _report_progress(self, 1.0)
        return True

    def _fill(self, result, vl, plan, region):
        frames = {}
        layer = result.layers[0]
        x0, y0, x1, y1 = region

        def rows(a):
            # Blender's rows run bottom-up, EXR's top-down; then the region.
            return a[::-1][y0:y1, x0:x1]

        for view, f, prefix, (z0, zk), eye in plan:
            if f not in frames:
                frames[f] = exr.read(f)
            ch = frames[f]
            rgba = rows(np.stack([ch[prefix + c] for c in "RGBA"], axis=-1)).reshape(-1, 4)
            layer.passes.find_by_name("Combined", view).rect = rgba
            aov = (lambda n, c: ch[f"{n}.{eye}.{c}"]) if eye else (lambda n, c: ch[f"{n}.{c}"])
            if vl.use_pass_z:
                z = aov("depth", "Z").astype(np.float64)
                # Blender units, from the camera (1e10 stays the background).
                z = np.where(z >= 1e10, z, z0 + zk * z).astype(np.float32)
                layer.passes.find_by_name("Depth", view).rect = rows(z).reshape(-1, 1)
            if vl.amrcast.use_pass_optical_depth:
                layer.passes.find_by_name("optical_depth", view).rect = rows(aov("optical_depth", "Y")).reshape(-1, 1)
            if vl.amrcast.use_pass_transmittance:
                layer.passes.find_by_name("transmittance", view).rect = rows(aov("transmittance", "Y")).reshape(-1, 1)


def render_region(r, w, h):
    """The pixels Blender renders, (x0, y0, x1, y1) from the bottom left:
    the whole frame, or the Render Region as Blender rounds it (truncated to
    whole pixels, at least one)."""
    if not r.use_border:
        return (0, 0, w, h)
    x0, x1 = int(r.border_min_x * w), int(r.border_max_x * w)
    y0, y1 = int(r.border_min_y * h), int(r.border_max_y * h)
    return (x0, y0, max(x1, x0 + 1), max(y1, y0 + 1))


def multiview_camera(scene, cam_obj, view):
    """The camera Blender's Multi-View renders `view` with: the scene
    camera's name with its longest matching view suffix replaced by this
    view's (Cam_L -> Cam_R), if such a camera exists; else the scene camera."""
    views = scene.render.views
    suffix = views[view].camera_suffix if view in views else ""
    name, best = cam_obj.name, None
    for v in views:
        s = v.camera_suffix
        if s and len(name) > len(s) and name.endswith(s) and (best is None or len(s) > len(best)):
            best = s
    if best is None:
        return cam_obj
    other = bpy.data.objects.get(name[: -len(best)] + suffix)
    return other if other is not None and other.type == "CAMERA" else cam_obj


# ------------------------------------------------------------------- panels


class AmrcastPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    COMPAT_ENGINES = {"AMRCAST"}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class RENDER_PT_amrcast(AmrcastPanel, bpy.types.Panel):
    bl_label = "amrcast"
    bl_context = "render"

    def draw(self, context):
        s = context.scene.amrcast
        col = self.layout.column()
        col.use_property_split = True
        col.prop(s, "volume")
        col.prop(s, "field")
        col.prop(s, "step_density")
        col.prop(s, "min_transmittance")
        col.prop(s, "depth_opacity")
        col.prop(s, "pixel_tolerance")


class RENDER_PT_amrcast_transfer(AmrcastPanel, bpy.types.Panel):
    bl_label = "Transfer Function"
    bl_context = "render"
    bl_parent_id = "RENDER_PT_amrcast"

    def draw(self, context):
        s = context.scene.amrcast
        col = self.layout.column()
        col.use_property_split = True
        col.prop(s, "transfer_source")
        if s.transfer_source == "TEXT":
            col.prop(s, "transfer_text")
        elif s.transfer_source == "FILE":
            col.prop(s, "transfer_file")
        else:
            col.prop(s, "colormap")


class VIEWLAYER_PT_amrcast_passes(AmrcastPanel, bpy.types.Panel):
    bl_label = "amrcast Passes"
    bl_context = "view_layer"

    def draw(self, context):
        vl = context.view_layer
        col = self.layout.column()
        col.prop(vl, "use_pass_z", text="Depth")
        col.prop(vl.amrcast, "use_pass_optical_depth")
        col.prop(vl.amrcast, "use_pass_transmittance")


class DATA_PT_amrcast_panorama(AmrcastPanel, bpy.types.Panel):
    bl_label = "amrcast Panorama"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.camera is not None and context.camera.type == "PANO"

    def draw(self, context):
        cam = context.camera
        col = self.layout.column()
        col.use_property_split = True
        col.prop(cam, "panorama_type")
        if cam.panorama_type == "FISHEYE_EQUIDISTANT":
            col.prop(cam, "fisheye_fov")


CLASSES = (AmrcastSceneSettings, AmrcastViewLayerSettings, AmrcastPreferences, AmrcastRenderEngine,
           RENDER_PT_amrcast, RENDER_PT_amrcast_transfer, VIEWLAYER_PT_amrcast_passes, DATA_PT_amrcast_panorama)

# Blender's own panels that apply as they are: dimensions, output, frame
# range, stereoscopy, camera lens and stereo, the volume object's file.
_BUILTIN_PANELS = ("RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_time_stretching", "RENDER_PT_stereoscopy",
                   "RENDER_PT_output", "RENDER_PT_encoding", "RENDER_PT_post_processing", "RENDER_PT_output_views",
                   "RENDER_PT_format_presets", "RENDER_PT_output_color_management",
                   "DATA_PT_context_camera", "DATA_PT_lens", "DATA_PT_camera", "DATA_PT_camera_stereoscopy",
                   "DATA_PT_camera_display", "DATA_PT_custom_props_camera", "DATA_PT_context_volume",
                   "DATA_PT_volume_file", "DATA_PT_volume_grids", "VIEWLAYER_PT_layer", "VIEWLAYER_PT_layer_passes",
                   "VIEWLAYER_PT_layer_passes_data")


def _builtin_panels():
    for name in _BUILTIN_PANELS:
        p = getattr(bpy.types, name, None)
        if p is not None and hasattr(p, "COMPAT_ENGINES"):
            yield p


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.amrcast = bpy.props.PointerProperty(type=AmrcastSceneSettings)
    bpy.types.ViewLayer.amrcast = bpy.props.PointerProperty(type=AmrcastViewLayerSettings)
    for p in _builtin_panels():
        p.COMPAT_ENGINES.add("AMRCAST")


def unregister():
    for p in _builtin_panels():
        p.COMPAT_ENGINES.discard("AMRCAST")
    del bpy.types.ViewLayer.amrcast
    del bpy.types.Scene.amrcast
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
