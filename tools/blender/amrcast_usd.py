"""amrcast stages in Blender: an add-on (Blender 4.4+, tested with 5.0.1).

Blender's USD importer does not read UsdRenderSettings and gives Volume
prims no material, so an imported `amrcast export-usd` stage renders
nothing in Cycles. With this add-on enabled (Edit > Preferences > Add-ons >
Install from Disk, once), every USD import that brings in an amrcast Volume
also gets:

- a preview material on the Volume: the level grids composited (the finest
  level wherever it has data), mapped through the stage's transfer-function
  samples (`amrcast:preview`) into an emission + absorption volume;
- the render camera and resolution of the stage's first RenderProduct, and
  for a stereo product Blender's Stereo 3D multiview (its eyes are the
  cameras NAME_L / NAME_R).

The preview approximates amrcast's render: the transfer function is
piecewise-linear between at most 32 samples (placed at each Gaussian
layer's centre and +-1, 2 widths), Cycles' ray marching replaces amrcast's
exact per-segment integration, and level grids are blended by a step at
each finer level's data. docs/usd.md ("Blender").
"""
import json

import bpy

bl_info = {
    "name": "amrcast USD stages",
    "blender": (4, 4, 0),
    "category": "Import-Export",
    "description": "Preview material, render camera and resolution for amrcast export-usd stages",
}


def _ramp(nodes, stops, lo, hi):
    """A ColorRamp with one stop per sample (position in [0, 1])."""
    ramp = nodes.new("ShaderNodeValToRGB")
    el = ramp.color_ramp.elements
    while len(el) > 1:
        el.remove(el[-1])
    for i, (s, rgba) in enumerate(stops):
        e = el[0] if i == 0 else el.new((s - lo) / (hi - lo))
        e.position = (s - lo) / (hi - lo)
        e.color = rgba
    ramp.color_ramp.interpolation = "LINEAR"
    return ramp


def preview_material(name, p):
    mat = bpy.data.materials.new(f"{name}_amrcast_preview")
    mat.use_nodes = True
    nt = mat.node_tree
    nodes, links = nt.nodes, nt.links
    for n in list(nodes):
        nodes.remove(n)
    out = nodes.new("ShaderNodeOutputMaterial")
    # Level grids: the finest level wherever its grid has data.
    value = None
    for g in p["grids"]:
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = g
        if value is None:
            value = attr.outputs["Fac"]
            continue
        has = nodes.new("ShaderNodeMath")
        has.operation = "GREATER_THAN"
        links.new(attr.outputs["Fac"], has.inputs[0])
        has.inputs[1].default_value = 0.0
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = "FLOAT"
        links.new(has.outputs[0], mix.inputs["Factor"])
        links.new(value, mix.inputs["A"])
        links.new(attr.outputs["Fac"], mix.inputs["B"])
        value = mix.outputs["Result"]
    lo, hi = p["range"]
    # Outside the range the transfer function is zero: a mask, taken on the
    # raw value (Blender's safe log10 maps 0, where no grid has data, to 0).
    log = p["scale"] == "log"
    inside = []
    for op, bound in (("GREATER_THAN", lo), ("LESS_THAN", hi)):
        m = nodes.new("ShaderNodeMath")
        m.operation = op
        links.new(value, m.inputs[0])
        m.inputs[1].default_value = 10.0**bound if log else bound
        inside.append(m.outputs[0])
    if log:
        lg = nodes.new("ShaderNodeMath")
        lg.operation = "LOGARITHM"
        links.new(value, lg.inputs[0])
        lg.inputs[1].default_value = 10.0
        value = lg.outputs[0]
    mask = nodes.new("ShaderNodeMath")
    mask.operation = "MULTIPLY"
    links.new(inside[0], mask.inputs[0])
    links.new(inside[1], mask.inputs[1])
    t = nodes.new("ShaderNodeMapRange")
    links.new(value, t.inputs["Value"])
    t.inputs["From Min"].default_value = 0.0
    t.inputs["From Max"].default_value = 1.0
    # Map Range: s -> (s - lo) / (hi - lo), clamped.
    t.inputs["From Min"].default_value = lo
    t.inputs["From Max"].default_value = hi
    samples = p["samples"]
    emax = max(max(s[1:4]) for s in samples) or 1.0
    kmax = max(s[4] for s in samples) or 1.0
    em = _ramp(nodes, [(s[0], (s[1] / emax, s[2] / emax, s[3] / emax, 1.0)) for s in samples], lo, hi)
    ab = _ramp(nodes, [(s[0], (s[4] / kmax,) * 3 + (1.0,)) for s in samples], lo, hi)
    links.new(t.outputs["Result"], em.inputs["Fac"])
    links.new(t.outputs["Result"], ab.inputs["Fac"])
    # Emission colour × strength (per unit length), absorption density.
    strength = nodes.new("ShaderNodeMath")
    strength.operation = "MULTIPLY"
    links.new(mask.outputs[0], strength.inputs[0])
    strength.inputs[1].default_value = emax
    emission = nodes.new("ShaderNodeEmission")
    links.new(em.outputs["Color"], emission.inputs["Color"])
    links.new(strength.outputs[0], emission.inputs["Strength"])
    dens = nodes.new("ShaderNodeMath")
    dens.operation = "MULTIPLY"
    links.new(ab.outputs["Color"], dens.inputs[0])  # grey: any channel
    dens2 = nodes.new("ShaderNodeMath")
    dens2.operation = "MULTIPLY"
    links.new(dens.outputs[0], dens2.inputs[0])
    dens2.inputs[1].default_value = kmax
    dens.inputs[1].default_value = 1.0
    links.new(mask.outputs[0], dens.inputs[1])
    absorb = nodes.new("ShaderNodeVolumeAbsorption")
    absorb.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    links.new(dens2.outputs[0], absorb.inputs["Density"])
    add = nodes.new("ShaderNodeAddShader")
    links.new(emission.outputs[0], add.inputs[0])
    links.new(absorb.outputs[0], add.inputs[1])
    links.new(add.outputs[0], out.inputs["Volume"])
    return mat


def apply(scene=None):
    """Sets up every imported amrcast Volume; returns their names."""
    scene = scene or bpy.context.scene
    done = []
    for obj in list(bpy.data.objects):
        if obj.type != "VOLUME" or "amrcast:preview" not in obj.data:
            continue
        p = json.loads(obj.data["amrcast:preview"])
        mat = preview_material(obj.name, p)
        obj.data.materials.clear()
        obj.data.materials.append(mat)
        for name, aperture in p.get("ortho_apertures", {}).items():
            # Blender 5.0's import takes an orthographic camera's aperture,
            # in tenths of a stage unit, for its ortho scale in units (a
            # view 10x too wide); corrected only where it did so.
            ortho = bpy.data.objects.get(name)
            if ortho is not None and ortho.type == "CAMERA" and ortho.data.type == "ORTHO":
                if abs(ortho.data.ortho_scale - aperture) <= 1e-4 * aperture:
                    ortho.data.ortho_scale = aperture / 10.0
        cam = bpy.data.objects.get(p.get("camera", ""))
        if cam is not None:
            scene.camera = cam
        if p.get("fps"):
            # Blender's import keeps its own frame rate: the stage's, as
            # fps / fps_base (29.97 = 30 / 1.001).
            fps = float(p["fps"])
            scene.render.fps = max(1, round(fps))
            scene.render.fps_base = scene.render.fps / fps
        if p.get("resolution"):
            scene.render.resolution_x, scene.render.resolution_y = p["resolution"]
            scene.render.resolution_percentage = 100
        if p.get("stereo"):
            # Multi-View: each view renders the camera with its suffix (the
            # exported NAME_L / NAME_R eyes, their own positions and
            # shifts). "Stereo 3D" would build Blender's own pair from the
            # left eye (its interocular and convergence), not amrcast's.
            scene.render.use_multiview = True
            scene.render.views_format = "MULTIVIEW"
        done.append(obj.name)
    return done


class AmrcastUSDHook(bpy.types.USDHook):
    bl_idname = "amrcast_usd"
    bl_label = "amrcast"
    bl_description = "Preview material, render camera and resolution for amrcast stages"

    @staticmethod
    def on_import(context):
        apply()
        return True


def register():
    bpy.utils.register_class(AmrcastUSDHook)


def unregister():
    bpy.utils.unregister_class(AmrcastUSDHook)
