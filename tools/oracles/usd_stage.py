"""Stages authored with pxr (PyPI usd-core), independently of export-usd,
for `amrcast render STAGE` (tests/usd.rs).

  usd_stage.py author DIR CASE
      Writes DIR/stage.usda (DIR/stage.usdc for CASE "usdc") referring to
      DIR/g.vdb (an amrcast .vdb of synthetic:gauss) and prints JSON: for
      every Camera prim, pxr's world-to-camera matrix (row vectors, the
      inverse of GfCamera's transform) at each time code of the stage.
      CASE: full | nosettings | missingcamera | missinggrid | unknowninput | outsiderange | blockedfield | usdc
            | conform | panorama

  conform: one frame (time code 4); products whose resolutions differ from
      their cameras' 4:3 apertures under each aspectRatioConformPolicy.
      Prints, per product, the apertures UsdRender conforms the camera's
      to (the rule of UsdRenderComputeSpec, written out below from the
      UsdRender documentation) and pxr's world-to-NDC matrix of that
      camera (GfCamera with those apertures: the inverse transform times
      GfFrustum's projection, row vectors).
  panorama: an animated fisheye dome (amrcast:lens, amrcast:fov) and an
      equirect ODS pair (amrcast:interocular); prints the cameras' world
      matrices (GfCamera's transform, row vectors) at time codes 3-5.
"""
import json
import sys

from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender, UsdVol

BLOB = Gf.Vec3d(0.53, 0.47, 0.51)


def camera(stage, path, eye, target=BLOB, role=None, res=(4, 3), times=None):
    cam = UsdGeom.Camera.Define(stage, path)
    ha = 20.0
    cam.CreateHorizontalApertureAttr(ha)
    cam.CreateVerticalApertureAttr(ha * res[1] / res[0])
    cam.CreateFocalLengthAttr(30.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 20.0))
    if role:
        cam.CreateStereoRoleAttr(role)
    if times:  # animated: translate + rotateXYZ samples (rigid in between)
        tr, rot = cam.AddTranslateOp(), cam.AddRotateXYZOp()
        for t, (pos, angles) in times.items():
            tr.Set(Gf.Vec3d(*pos), t)
            rot.Set(Gf.Vec3f(*angles), t)
        return cam
    m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*eye), target, Gf.Vec3d(0, 1, 0)).GetInverse()
    cam.AddTransformOp().Set(m)
    return cam


def transfer(vol, extra=None):
    prim = vol.GetPrim()
    attrs = {
        "amrcast:transfer:scale": (Sdf.ValueTypeNames.Token, "log"),
        "amrcast:transfer:range": (Sdf.ValueTypeNames.Double2, Gf.Vec2d(-3.0, 3.0)),
        "amrcast:transfer:layers:center": (Sdf.ValueTypeNames.DoubleArray, [0.5, 2.0]),
        "amrcast:transfer:layers:width": (Sdf.ValueTypeNames.DoubleArray, [0.3, 0.3]),
        "amrcast:transfer:layers:color": (Sdf.ValueTypeNames.Double3Array, [(1.0, 0.6, 0.2), (0.2, 0.5, 1.0)]),
        "amrcast:transfer:layers:emission": (Sdf.ValueTypeNames.DoubleArray, [10.0, 40.0]),
        "amrcast:transfer:layers:absorption": (Sdf.ValueTypeNames.DoubleArray, [2.0, 8.0]),
    }
    attrs.update(extra or {})
    for name, (ty, v) in attrs.items():
        prim.CreateAttribute(name, ty, custom=True).Set(v)


def volume(stage, grids=("density", "density_level1", "density_level2"), extra=None):
    vol = UsdVol.Volume.Define(stage, "/World/Volume")
    for g in grids:
        a = UsdVol.OpenVDBAsset.Define(stage, f"/World/Volume/{g}")
        a.CreateFilePathAttr(Sdf.AssetPath("g.vdb"))
        a.CreateFieldNameAttr(g)
        vol.CreateFieldRelationship(g, a.GetPath())
    transfer(vol, extra)
    return vol


def var(stage, name, source, ty):
    v = UsdRender.Var.Define(stage, f"/Render/Vars/{name}")
    v.CreateSourceNameAttr(source)
    v.CreateDataTypeAttr(ty)
    return v.GetPath()


def conformed(policy, aperture, res):
    """UsdRender's aspectRatioConformPolicy for square pixels: the
    apertures (h, v) fitted to the image aspect res[0] / res[1]."""
    h, v = aperture
    image = res[0] / res[1]
    if policy == "adjustPixelAspectRatio":
        return h, v
    if policy == "adjustApertureHeight":
        height = True
    elif policy == "adjustApertureWidth":
        height = False
    elif policy == "expandAperture":  # expose more: widen the narrower side
        height = h / v > image
    elif policy == "cropAperture":  # crop: narrow the wider side
        height = h / v <= image
    else:
        raise ValueError(policy)
    return (h, h / image) if height else (v * image, v)


def author_conform(stage, d):
    """Products of one 4:3 perspective camera (with aperture offsets) and
    one 4:3 orthographic camera at other aspect ratios."""
    stage.SetStartTimeCode(4)
    stage.SetEndTimeCode(4)
    persp = camera(stage, "/World/C", (1.4, 0.9, 2.2), res=(4, 3))
    persp.CreateHorizontalApertureOffsetAttr(2.0)
    persp.CreateVerticalApertureOffsetAttr(-1.0)
    ortho = camera(stage, "/World/O", (0.53, 0.47, 2.0), res=(4, 3))
    ortho.CreateProjectionAttr("orthographic")
    ortho.CreateHorizontalApertureAttr(12.0)
    ortho.CreateVerticalApertureAttr(9.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(24, 12))
    settings.CreateCameraRel().SetTargets(["/World/C"])
    # (name, camera, resolution, policy authored on the product; None: the
    # settings leave it unauthored, so USD's fallback expandAperture)
    cases = [
        ("wide", "/World/C", (24, 12), None),
        ("tall", "/World/C", (12, 16), None),
        ("crop", "/World/C", (24, 12), "cropAperture"),
        ("cropTall", "/World/C", (12, 16), "cropAperture"),
        ("width", "/World/C", (12, 12), "adjustApertureWidth"),
        ("height", "/World/C", (12, 12), "adjustApertureHeight"),
        ("asAuthored", "/World/C", (24, 12), "adjustPixelAspectRatio"),
        ("ortho", "/World/O", (24, 12), None),
        ("orthoTall", "/World/O", (12, 16), None),
    ]
    products, out = [], {}
    for name, cam, res, policy in cases:
        p = UsdRender.Product.Define(stage, f"/Render/Products/{name}")
        p.CreateProductNameAttr(f"out/{name}.exr")
        p.CreateCameraRel().SetTargets([cam])
        p.CreateResolutionAttr(Gf.Vec2i(*res))
        if policy:
            p.CreateAspectRatioConformPolicyAttr(policy)
        products.append(p.GetPath())
        effective = policy or UsdRender.Settings(settings).GetAspectRatioConformPolicyAttr().Get()
        gc = UsdGeom.Camera(stage.GetPrimAtPath(cam)).GetCamera(Usd.TimeCode(4))
        h, v = conformed(effective, (gc.horizontalAperture, gc.verticalAperture), res)
        gc.horizontalAperture, gc.verticalAperture = h, v
        ndc = gc.transform.GetInverse() * gc.frustum.ComputeProjectionMatrix()
        out[name] = {"policy": effective, "aperture": [h, v], "world_to_ndc": [list(r) for r in ndc]}
    settings.CreateProductsRel().SetTargets(products)
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    stage.GetRootLayer().Save()
    print(json.dumps(out))


def amrcast_attr(cam, name, ty, value, uniform=False):
    attr = cam.GetPrim().CreateAttribute(
        name, ty, custom=True, variability=Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
    )
    if isinstance(value, dict):
        for t, v in value.items():
            attr.Set(v, t)
    else:
        attr.Set(value)


def author_panorama(stage, d):
    """A fisheye dome turning between time codes 3 and 5 and a still
    equirect ODS pair, each its own product."""
    dome = camera(stage, "/World/Dome", None, res=(1, 1), times={
        3: ((0.53, 0.47, 1.3), (0, 50, 0)),  # the blob 50° off the zenith, to the left
        5: ((0.6, 0.5, 1.25), (-10, 88, 0)),  # ... and far off it
    })
    amrcast_attr(dome, "amrcast:lens", Sdf.ValueTypeNames.Token, "fisheye", uniform=True)
    amrcast_attr(dome, "amrcast:fov", Sdf.ValueTypeNames.Double, 200.0)
    UsdGeom.Xform.Define(stage, "/World/Pano")
    for eye in ("L", "R"):
        pano = camera(stage, f"/World/Pano/{eye}", (0.5, 0.6, 0.95), role="left" if eye == "L" else "right", res=(2, 1))
        amrcast_attr(pano, "amrcast:lens", Sdf.ValueTypeNames.Token, "equirect", uniform=True)
        amrcast_attr(pano, "amrcast:interocular", Sdf.ValueTypeNames.Double, 0.03)
        amrcast_attr(pano, "amrcast:pole_attenuation", Sdf.ValueTypeNames.Double, 0.5)
    color = var(stage, "color", "color", "color4f")
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(40, 40))
    settings.CreateCameraRel().SetTargets(["/World/Dome"])
    p1 = UsdRender.Product.Define(stage, "/Render/Products/dome")
    p1.CreateProductNameAttr("out/dome.$F4.exr")
    p1.CreateOrderedVarsRel().SetTargets([color])
    p2 = UsdRender.Product.Define(stage, "/Render/Products/pano")
    p2.CreateProductNameAttr("out/pano.####.exr")
    p2.CreateCameraRel().SetTargets(["/World/Pano/R"])
    p2.CreateResolutionAttr(Gf.Vec2i(32, 16))
    p2.CreateOrderedVarsRel().SetTargets([color])
    settings.CreateProductsRel().SetTargets([p1.GetPath(), p2.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    stage.GetRootLayer().Save()
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            cam = UsdGeom.Camera(prim)
            out[str(prim.GetPath())] = {
                str(t): [list(r) for r in cam.GetCamera(Usd.TimeCode(t)).transform] for t in (3, 4, 5)
            }
    print(json.dumps(out))


def author(d, case):
    ext = "usdc" if case == "usdc" else "usda"
    stage = Usd.Stage.CreateNew(f"{d}/stage.{ext}")
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(3)
    stage.SetEndTimeCode(5)
    UsdGeom.Xform.Define(stage, "/World")
    grids = ("density", "density_level7") if case == "missinggrid" else ("density", "density_level1", "density_level2")
    extra = {
        "unknowninput": {"amrcast:transfer:bogus": (Sdf.ValueTypeNames.Double, 1.0)},
        # The second layer far above the range: valid, invisible, warned about.
        "outsiderange": {"amrcast:transfer:layers:center": (Sdf.ValueTypeNames.DoubleArray, [0.5, 9.0])},
    }.get(case)
    volume(stage, grids, extra)
    if case == "blockedfield":
        # A field relationship blocked (`= None`), as an override layer drops
        # a grid a DCC exported: UsdVol reads no field there.
        stage.GetPrimAtPath("/World/Volume").CreateRelationship("field:temperature", custom=True).SetTargets([])
    if case == "conform":
        return author_conform(stage, d)
    if case == "panorama":
        return author_panorama(stage, d)
    # A: animated (time codes 3 and 5); B: still; a stereo rig.
    res_a = (2048, 1080) if case == "nosettings" else (48, 32)
    camera(stage, "/World/A", None, times={3: ((0.5, 0.6, 2.5), (-3, 0, 0)), 5: ((1.5, 0.8, 2.0), (-8, 30, 0))}, res=res_a)
    if case == "nosettings":  # the one camera the defaults use
        stage.GetRootLayer().Save()
        print("{}")
        return
    camera(stage, "/World/B", (2.2, 0.5, 0.6), res=(20, 10))
    UsdGeom.Xform.Define(stage, "/World/Rig")
    camera(stage, "/World/Rig/L", (0.48, 0.47, 2.4), res=(40, 24), role="left", target=BLOB - Gf.Vec3d(0.05, 0, 0))
    camera(stage, "/World/Rig/R", (0.58, 0.47, 2.4), res=(40, 24), role="right", target=BLOB + Gf.Vec3d(0.05, 0, 0))
    color = var(stage, "color", "color", "color4f")
    colorh = var(stage, "colorh", "color", "color4h")
    depth = var(stage, "depth", "depth", "float")
    od = var(stage, "od", "optical_depth", "float")
    tr = var(stage, "tr", "transmittance", "float")
    main = UsdRender.Settings.Define(stage, "/Render/Main")
    main.CreateResolutionAttr(Gf.Vec2i(48, 32))
    main.CreateCameraRel().SetTargets(["/World/A"])
    p1 = UsdRender.Product.Define(stage, "/Render/Main/beauty")
    p1.CreateProductNameAttr("out/a.$F4.exr")
    p1.CreateOrderedVarsRel().SetTargets([color, depth, od, tr])
    if case == "missingcamera":
        p1.CreateCameraRel().SetTargets(["/World/Nope"])
    p2 = UsdRender.Product.Define(stage, "/Render/Main/stereo")
    p2.CreateProductNameAttr("out/s.<F3>.exr")
    p2.CreateCameraRel().SetTargets(["/World/Rig/L"])
    p2.CreateResolutionAttr(Gf.Vec2i(40, 24))
    p2.CreateOrderedVarsRel().SetTargets([colorh])
    main.CreateProductsRel().SetTargets([p1.GetPath(), p2.GetPath()])
    alt = UsdRender.Settings.Define(stage, "/Render/Alt")
    alt.CreateResolutionAttr(Gf.Vec2i(20, 10))
    alt.CreateCameraRel().SetTargets(["/World/B"])
    p3 = UsdRender.Product.Define(stage, "/Render/Alt/side")
    p3.CreateProductNameAttr("out/alt.####.exr")
    alt.CreateProductsRel().SetTargets([p3.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Main")
    stage.GetRootLayer().Save()
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            cam = UsdGeom.Camera(prim)
            out[str(prim.GetPath())] = {
                str(t): [list(r) for r in cam.GetCamera(Usd.TimeCode(t)).transform.GetInverse()] for t in (3, 4, 5)
            }
    print(json.dumps(out))


if __name__ == "__main__":
    if sys.argv[1] == "author":
        author(sys.argv[2], sys.argv[3])
