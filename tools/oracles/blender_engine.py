"""The bpy side of tools/check-blender --engine (blender_engine_check.py is
the other side): installs the packaged extension zip into a private user
folder, builds one .blend per case from SPEC.json, saves it, opens it again
and renders it through the AMRCAST engine, writing multilayer EXRs. Prints
one JSON line: per case the matrices Blender evaluated (camera, volume,
projection) and the outcome of the render (reports, timings).

  BLENDER_USER_RESOURCES=DIR python blender_engine.py ZIP WORKDIR SPEC.json

Run with PyPI bpy's Python.
"""
import json
import os
import subprocess
import sys
import time

import bpy
import numpy as np
from mathutils import Matrix

ZIP, WORK, SPEC = sys.argv[1:4]
spec = json.load(open(SPEC))
AMRCAST = spec["amrcast"]


def install():
    r = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True)
    assert r == {"FINISHED"}, r
    mod = "bl_ext.user_default.amrcast_render"
    assert mod in bpy.context.preferences.addons, [a.module for a in bpy.context.preferences.addons]
    prefs = bpy.context.preferences.addons[mod].preferences
    prefs.amrcast_path = AMRCAST
    prefs.keep_files = bool(os.environ.get("AMRCAST_KEEP_FILES"))  # for debugging a failure
    return sys.modules[mod]


addon = install()


def look_at(pos, focus, up):
    """A camera-to-world matrix (camera looks down -Z, +Y up)."""
    pos, focus, up = (np.asarray(v, float) for v in (pos, focus, up))
    back = pos - focus
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, pos
    return m


def mat(m):
    return [list(map(float, row)) for row in m]


def build(case, path):
    bpy.ops.wm.read_homefile(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "AMRCAST"
    r = sc.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = case["resolution"]
    r.fps = 24
    s = sc.amrcast
    s.step_density = 2.0
    s.depth_opacity = 0.25
    s.pixel_tolerance = case.get("pixel_tolerance", 2.0 ** -8)
    vl = bpy.context.view_layer
    vl.use_pass_z = True
    vl.amrcast.use_pass_optical_depth = True
    vl.amrcast.use_pass_transmittance = True
    vo = None
    if case.get("volume", True):
        vd = bpy.data.volumes.new("data")
        vd.filepath = case.get("vdb", spec["vdb"])
        vo = bpy.data.objects.new("data", vd)
        sc.collection.objects.link(vo)
        t = spec["volume_transform"]
        vo.location, vo.rotation_euler, vo.scale = t["location"], t["rotation"], [t["scale"]] * 3
    bpy.context.view_layer.update()
    # Cameras are given in dataset coordinates and placed through W.
    w = np.array(vo.matrix_world) @ np.asarray(spec["dataset_to_object"]) if vo else np.eye(4)
    cd = bpy.data.cameras.new("cam")
    for k, v in case["camera"].items():
        setattr(cd, k, v)
    # Multi-View renders each view's camera by suffix: cam_L, cam_R.
    co = bpy.data.objects.new("cam_L" if "multiview_right" in case else "cam", cd)
    sc.collection.objects.link(co)
    sc.camera = co
    if "multiview_right" in case:
        right = bpy.data.objects.new("cam_R", cd.copy())
        sc.collection.objects.link(right)
        p = case["multiview_right"]
        right.matrix_world = Matrix(mat(w @ look_at(p["position"], p["focus"], p["up"])))
        r.use_multiview = True
        r.views_format = "MULTIVIEW"
    poses = case["poses"]
    for frame, pose in poses.items():
        co.matrix_world = Matrix(mat(w @ look_at(pose["position"], pose["focus"], pose["up"])))
        if "dolly" in case:
            # Locations with few bits (1/64), so that Blender's float32
            # midpoint at frame 2 is exact.
            if frame == "1":
                start = np.round(np.array(co.location) * 64) / 64
            co.location = start + (np.asarray(case["dolly"]) if frame != "1" else 0.0)
        if len(poses) > 1:
            co.keyframe_insert("location", frame=int(frame))
            co.keyframe_insert("rotation_euler", frame=int(frame))
    if len(poses) > 1:
        action = co.animation_data.action
        # Blender 5 keeps F-curves in layered actions' channel bags.
        curves = [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags
                  for fc in bag.fcurves]
        for fc in curves:
            for kp in fc.keyframe_points:
                kp.interpolation = "LINEAR"
    frames = sorted(int(f) for f in poses)
    sc.frame_start, sc.frame_end = frames[0], frames[-1]
    sc.frame_set(frames[0])
    if "border" in case:
        # A Render Region, cropped: the result is the region.
        r.use_border, r.use_crop_to_border = True, True
        r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = case["border"]
    if "stereo" in case:
        r.use_multiview = True
        r.views_format = "STEREO_3D"
        for k, v in case["stereo"].items():
            setattr(cd.stereo, k, v)
    tf = case.get("transfer")
    if tf and tf["source"] == "TEXT":
        txt = bpy.data.texts.new("transfer.toml")
        txt.from_string(tf["text"])
        s.transfer_source, s.transfer_text = "TEXT", txt
    elif tf and tf["source"] == "FILE":
        s.transfer_source, s.transfer_file = "FILE", tf["file"]
    im = r.image_settings
    im.media_type = "MULTI_LAYER_IMAGE"
    im.file_format = "OPEN_EXR_MULTILAYER"
    im.color_depth = "32"
    im.exr_codec = "ZIP"
    im.views_format = "MULTIVIEW"
    # A still is written to the path as it is, an animation numbers it.
    r.filepath = os.path.join(WORK, "blender", case["name"] + ("_####" if len(poses) > 1 else ""))
    r.use_file_extension = True
    bpy.ops.wm.save_as_mainfile(filepath=path)


def evaluated(case):
    """What Blender evaluates at each frame: camera and volume matrices and
    the camera's projection matrix (for the NDC check)."""
    sc = bpy.context.scene
    out = {}
    for frame in sorted(int(f) for f in case["poses"]):
        sc.frame_set(frame)
        dg = bpy.context.evaluated_depsgraph_get()
        cam = sc.camera.evaluated_get(dg)
        r = sc.render
        w, h = r.resolution_x * r.resolution_percentage // 100, r.resolution_y * r.resolution_percentage // 100
        vols = [o for o in sc.objects if o.type == "VOLUME"]
        right = sc.objects.get("cam_R")
        out[str(frame)] = {
            "camera": mat(cam.matrix_world),
            "camera_right": mat(right.evaluated_get(dg).matrix_world) if right else None,
            "volume": mat(vols[0].evaluated_get(dg).matrix_world) if vols else None,
            "projection": mat(cam.calc_matrix_camera(dg, x=w, y=h, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y)),
            "size": [w, h],
        }
    return out


def render(case, write=True):
    """Renders the case (a still, or the animation), returning the reports."""
    t0 = time.monotonic()
    try:
        if len(case["poses"]) > 1:
            ret = bpy.ops.render.render(animation=True)
        else:
            bpy.context.scene.frame_set(int(next(iter(case["poses"]))))
            ret = bpy.ops.render.render(write_still=write)
        err = None
    except RuntimeError as e:
        ret, err = None, str(e)
    return {"return": sorted(ret) if ret else None, "error": err, "seconds": time.monotonic() - t0}


def cycles_material():
    """Emission-only volume: strength = 0.05 x density (Cycles reads the
    coarse level's grid), the equivalent of the case's transfer function."""
    vd = next(o for o in bpy.context.scene.objects if o.type == "VOLUME").data
    mat = bpy.data.materials.new("emission")
    mat.use_nodes = True
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_name = "density"
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.inputs[1].default_value = 0.05
    nt.links.new(attr.outputs["Fac"], mul.inputs[0])
    nt.links.new(mul.outputs[0], em.inputs["Strength"])
    nt.links.new(em.outputs[0], out.inputs["Volume"])
    vd.materials.append(mat)


def render_cycles(case):
    sc = bpy.context.scene
    cycles_material()
    sc.render.engine = "CYCLES"
    sc.cycles.samples = 16
    sc.cycles.device = "CPU"
    path = sc.render.filepath
    sc.render.filepath = path + "_cycles"
    t0 = time.monotonic()
    bpy.ops.render.render(write_still=True)
    sc.render.filepath = path
    sc.render.engine = "AMRCAST"
    return time.monotonic() - t0


# Blender's progress bar, as the engine sets it (update_progress shows
# nothing headless).
progress = []
real_report = addon._report_progress


def report_progress(engine, fraction):
    progress.append(fraction)
    real_report(engine, fraction)


addon._report_progress = report_progress

results = {"blender": bpy.app.version_string, "cases": {}}
for case in spec["cases"]:
    blend = os.path.join(WORK, case["name"] + ".blend")
    build(case, blend)
    # The render runs from the saved file: the settings live in the .blend.
    bpy.ops.wm.open_mainfile(filepath=blend)
    res = {"evaluated": evaluated(case)}
    progress.clear()
    if case.get("cancel_after") is not None:
        # Esc in the UI sets the flag test_break() reads; headless bpy has no
        # UI, so the test replaces test_break with a clock.
        pids = []
        real_popen = subprocess.Popen

        def popen(args, *a, **kw):
            p = real_popen(args, *a, **kw)
            if "render" in args:
                pids.append(p)
            return p

        t_break = [None]

        def test_break(engine):
            if t_break[0] is None and pids:
                t_break[0] = time.monotonic() + case["cancel_after"]
            return t_break[0] is not None and time.monotonic() >= t_break[0]

        addon.subprocess.Popen = popen
        real_break, addon._break_requested = addon._break_requested, test_break
        try:
            res["render"] = render(case, write=False)  # the time to stop, without writing a file
        finally:
            addon.subprocess.Popen = real_popen
            addon._break_requested = real_break
        t_end = time.monotonic()
        res["cancel"] = {
            "stopped_after_break": t_end - t_break[0] if t_break[0] else None,
            "cli_started": bool(pids),
            "cli_alive": [os.path.exists(f"/proc/{p.pid}") for p in pids],
            "cli_returncode": [p.returncode for p in pids],
            "progress": list(progress),
        }
        progress.clear()
        # Blender is still usable: the same file renders at a small size.
        bpy.context.scene.render.resolution_percentage = 10
        bpy.context.scene.render.filepath = os.path.join(WORK, "blender", "after_cancel")
        res["after"] = render(case)
    else:
        if case.get("cycles"):
            res["cycles_seconds"] = render_cycles(case)
        res["render"] = render(case)
    res["progress"] = list(progress)
    results["cases"][case["name"]] = res
print(json.dumps(results))
