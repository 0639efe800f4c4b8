"""pxr (PyPI usd-core) as the USD oracle for tests/usd.rs.

  usd_camera.py author OUT.usda
      Writes an animated layout: metersPerUnit 0.5, timeCodesPerSecond 48,
      a parent Xform (/World/Rig: rotateY + translate + an xformOp:transform),
      /World/Rig/Cam (translate + rotateXYZ time samples at 0, 48, 96 aimed at
      the `gauss` blob, aperture offsets), stereo eyes /World/Rig/CamL and
      /World/Rig/CamR (stereoRole), an orthographic /World/Ortho, and a few
      broken prims for error messages.
  usd_camera.py wrap OUT.usda LAYER OFFSET
      Writes a stage whose only content is LAYER as a sublayer shifted by
      OFFSET time codes (composition with a layer offset).
  usd_camera.py query FILE PRIM T [T ...] [--point X Y Z --res W H]
      Prints JSON per time code: GfCamera transform (row-major 16), frustum
      window, nearFar, projection, and where --point projects (pixels, y down).
"""
import json
import sys

from pxr import Gf, Sdf, Usd, UsdGeom

BLOB = Gf.Vec3d(0.53, 0.47, 0.51)  # synthetic gauss centre, dataset units
K = 2.0  # dataset units per stage unit in the test scene (0.5 m / 0.25 m)


def look_at_rotation(pos, target, up=Gf.Vec3d(0, 1, 0)):
    """Row-vector rotation whose -Z looks from pos at target."""
    z = (pos - target).GetNormalized()
    x = Gf.Cross(up, z).GetNormalized()
    y = Gf.Cross(z, x)
    return Gf.Matrix3d(x[0], x[1], x[2], y[0], y[1], y[2], z[0], z[1], z[2])


def author(out):
    stage = Usd.Stage.CreateNew(out)
    UsdGeom.SetStageMetersPerUnit(stage, 0.5)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.SetTimeCodesPerSecond(48)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(96)
    world = UsdGeom.Xform.Define(stage, "/World")
    rig = UsdGeom.Xform.Define(stage, "/World/Rig")
    rig.AddRotateYOp().Set(30.0)
    rig.AddTranslateOp().Set(Gf.Vec3d(0.1, -0.05, 0.2))
    extra = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), 10.0))
    extra.SetTranslateOnly(Gf.Vec3d(0.02, 0.03, -0.01))
    rig.AddTransformOp().Set(extra)
    parent = rig.ComputeLocalToWorldTransform(0)
    target = BLOB / K
    cam = UsdGeom.Camera.Define(stage, "/World/Rig/Cam")
    t_op = cam.AddTranslateOp()
    r_op = cam.AddRotateXYZOp()
    positions = {0: Gf.Vec3d(0.27, 0.25, 1.45), 48: Gf.Vec3d(0.75, 0.4, 1.1), 96: Gf.Vec3d(-0.2, 0.1, 1.2)}
    # Aim a little off the blob, differently per sample, so it moves in frame.
    aim = {0: Gf.Vec3d(0.06, 0, 0), 48: Gf.Vec3d(-0.05, 0.04, 0), 96: Gf.Vec3d(0, -0.06, 0.02)}
    for t, pw in positions.items():
        rot = look_at_rotation(pw, target + aim[t])
        world_m = Gf.Matrix4d().SetRotate(rot)
        world_m.SetTranslateOnly(pw)
        local = world_m * parent.GetInverse()
        # rotateXYZ is Rx*Ry*Rz (row vectors); Decompose(Z, Y, X) returns
        # the angles of that product in reverse order.
        az, ay, ax = local.ExtractRotation().Decompose(Gf.Vec3d.ZAxis(), Gf.Vec3d.YAxis(), Gf.Vec3d.XAxis())
        t_op.Set(local.ExtractTranslation(), t)
        r_op.Set(Gf.Vec3f(ax, ay, az), t)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(20.955)
    cam.CreateVerticalApertureAttr(15.716)
    cam.CreateHorizontalApertureOffsetAttr(1.5)
    cam.CreateVerticalApertureOffsetAttr(-0.75)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 100.0))
    for name, dx, role in [("CamL", -0.02, "left"), ("CamR", 0.02, "right")]:
        eye = UsdGeom.Camera.Define(stage, "/World/Rig/" + name)
        eye.AddTranslateOp().Set(Gf.Vec3d(dx, 0.0, 1.3))
        eye.CreateStereoRoleAttr(role)
        eye.CreateFocalLengthAttr(30.0)
    ortho = UsdGeom.Camera.Define(stage, "/World/Ortho")
    ortho.AddOrientOp().Set(Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 1, 0), 20.0).GetQuat()))
    ortho.AddTranslateOp(opSuffix="shift").Set(Gf.Vec3d(0.25, 0.2, 1.0))
    ortho.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    ortho.CreateHorizontalApertureAttr(6.0)
    ortho.CreateVerticalApertureAttr(4.5)
    ortho.CreateHorizontalApertureOffsetAttr(0.4)
    ortho.CreateClippingRangeAttr(Gf.Vec2f(0.1, 3.0))
    reset = UsdGeom.Camera.Define(stage, "/World/Rig/Reset")
    reset.SetResetXformStack(True)
    reset.AddTranslateOp().Set(Gf.Vec3d(0.3, 0.2, 1.5))
    # Error cases: a prim that is not a camera, and an op amrcast refuses.
    UsdGeom.Xform.Define(stage, "/World/NotACam")
    bad = UsdGeom.Camera.Define(stage, "/World/Shear")
    attr = bad.GetPrim().CreateAttribute("xformOp:shear", Sdf.ValueTypeNames.Double3)
    attr.Set(Gf.Vec3d(1, 0, 0))
    bad.GetXformOpOrderAttr().Set(["xformOp:shear"])
    # A non-uniform scale above a rotation: the camera's frame is sheared.
    skew = UsdGeom.Xform.Define(stage, "/World/Skew")
    skew.AddScaleOp().Set(Gf.Vec3f(2.0, 0.5, 1.0))
    skewed = UsdGeom.Camera.Define(stage, "/World/Skew/Cam")
    skewed.AddRotateXYZOp().Set(Gf.Vec3f(0.0, 30.0, 20.0))
    del world
    stage.GetRootLayer().Save()


def wrap(out, layer, offset):
    stage = Usd.Stage.CreateNew(out)
    stage.SetTimeCodesPerSecond(48)  # as the sublayer: no rate rescaling
    root = stage.GetRootLayer()
    root.subLayerPaths.append(layer)
    root.subLayerOffsets[0] = Sdf.LayerOffset(offset)
    root.Save()


def query(path, prim, times, point, res):
    stage = Usd.Stage.Open(path)
    cam = UsdGeom.Camera(stage.GetPrimAtPath(prim))
    out = []
    for t in times:
        gc = cam.GetCamera(Usd.TimeCode(t))
        fr = gc.frustum
        w = fr.GetWindow()
        rec = {
            "time": t,
            "transform": [gc.transform[r][c] for r in range(4) for c in range(4)],
            "window": [w.GetMin()[0], w.GetMax()[0], w.GetMin()[1], w.GetMax()[1]],
            "near_far": [fr.GetNearFar().GetMin(), fr.GetNearFar().GetMax()],
            "orthographic": fr.GetProjectionType() == Gf.Frustum.Orthographic,
        }
        if point is not None:
            m = fr.ComputeViewMatrix() * fr.ComputeProjectionMatrix()
            ndc = m.Transform(Gf.Vec3d(*point))
            rec["pixel"] = [(ndc[0] + 1) * 0.5 * res[0], (1 - ndc[1]) * 0.5 * res[1]]
        out.append(rec)
    print(json.dumps(out))


def main():
    args = sys.argv[1:]
    if args[0] == "author":
        author(args[1])
    elif args[0] == "wrap":
        wrap(args[1], args[2], float(args[3]))
    elif args[0] == "query":
        point = res = None
        if "--point" in args:
            i = args.index("--point")
            point = [float(v) for v in args[i + 1 : i + 4]]
            j = args.index("--res")
            res = [int(args[j + 1]), int(args[j + 2])]
            args = args[:i]
        query(args[1], args[2], [float(t) for t in args[3:]], point, res)
    else:
        sys.exit("usage: usd_camera.py author OUT | query FILE PRIM T...")


if __name__ == "__main__":
    main()
