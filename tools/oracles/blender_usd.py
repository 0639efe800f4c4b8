"""Blender's view of an `amrcast export-usd` stage (run with a Python that
has PyPI `bpy`; tools/check-blender --usd).

  blender_usd.py import STAGE ADDON OUT.exr FRAME F1 F2 ...
      Enables the add-on ADDON (tools/blender/amrcast_usd.py), imports STAGE
      with Blender's default USD options, and prints JSON: the scene camera,
      resolution and frame range, every camera's matrix_world and
      projection (calc_matrix_camera at the scene resolution) at frames
      F1 F2 ..., the Volume's material; then renders FRAME with Cycles (few
      samples) into OUT.exr.
  blender_usd.py composite FRAME.exr OUTDIR WIDTH HEIGHT
      The stereo compositing recipe of docs/compositing.md: one Image node
      per view of a multi-view EXR into a Switch View node, rendered with
      Stereo 3D multiview to OUTDIR/comp_L.exr and comp_R.exr.
"""
import importlib.util
import json
import os
import sys
import time

import bpy


def rows(m):
    return [list(r) for r in m]


def do_import(stage, addon, out, frame, frames):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    spec = importlib.util.spec_from_file_location("amrcast_usd", addon)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    # The add-on's USD hook runs apply() after every import in Blender; the
    # PyPI bpy wheel has no pxr Python module and aborts when Blender hands
    # a hook its import context, so here apply() is called directly.
    bpy.ops.wm.usd_import(filepath=stage)
    mod.apply()
    sc = bpy.context.scene
    r = sc.render
    dg = bpy.context.evaluated_depsgraph_get()
    cams = {}
    for f in frames:
        sc.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        for o in bpy.data.objects:
            if o.type != "CAMERA":
                continue
            ev = o.evaluated_get(dg)
            c = cams.setdefault(o.name, {"lens": o.data.lens, "sensor_width": o.data.sensor_width, "frames": {}})
            c["frames"][str(f)] = {
                "matrix_world": rows(ev.matrix_world),
                "projection": rows(ev.calc_matrix_camera(dg, x=r.resolution_x, y=r.resolution_y)),
            }
    vols = [o for o in bpy.data.objects if o.type == "VOLUME"]
    res = {
        "blender": bpy.app.version_string,
        "camera": sc.camera.name if sc.camera else None,
        "resolution": [r.resolution_x, r.resolution_y],
        "frames": [sc.frame_start, sc.frame_end],
        "multiview": r.use_multiview,
        "fps": r.fps / r.fps_base,
        "cameras": cams,
        "volume_material": [m.name for m in vols[0].data.materials] if vols else None,
        "objects": sorted(o.name for o in bpy.data.objects),
    }
    sc.frame_set(frame)
    r.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 4
    sc.cycles.use_denoising = False
    r.use_multiview = False
    r.film_transparent = True
    r.resolution_percentage = 100
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.filepath = out
    t = time.time()
    bpy.ops.render.render(write_still=True)
    res["render_seconds"] = time.time() - t
    print("\n" + json.dumps(res))


def composite(exr, outdir, w, h):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    r = sc.render
    r.use_multiview = True
    r.views_format = "STEREO_3D"
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    img = bpy.data.images.load(exr)
    img.use_multiview = True
    # A multi-view (multilayer) EXR has no img.size until the compositor
    # reads it: the caller gives the size.
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    r.engine = "BLENDER_WORKBENCH"
    tree = bpy.data.node_groups.new("amrcast stereo", "CompositorNodeTree")
    sc.compositing_node_group = tree
    sw = tree.nodes.new("CompositorNodeSwitchView")
    for view in ("left", "right"):
        node = tree.nodes.new("CompositorNodeImage")
        node.image = img
        node.view = view
        tree.links.new(node.outputs[0], sw.inputs[view])
    out = tree.nodes.new("NodeGroupOutput")
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    tree.links.new(sw.outputs[0], out.inputs[0])
    s = r.image_settings
    s.file_format = "OPEN_EXR"
    s.color_depth = "32"
    s.views_format = "INDIVIDUAL"
    r.film_transparent = True
    r.filepath = os.path.join(outdir, "comp.exr")
    bpy.ops.render.render(write_still=True)
    print("\n" + json.dumps({"written": sorted(os.listdir(outdir))}))


if __name__ == "__main__":
    a = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    if a[0] == "import":
        do_import(a[1], a[2], a[3], int(a[4]), [int(x) for x in a[5:]])
    elif a[0] == "composite":
        composite(a[1], a[2], int(a[3]), int(a[4]))
