"""pxr (PyPI usd-core) reads a stage written by `amrcast export-usd`.

  usd_export.py FILE
      Prints JSON: stage metadata, composition errors, UsdValidation
      (usdchecker's validators) errors, every Camera prim at every time code
      from startTimeCode to endTimeCode (GfCamera values), and the Volume's
      fields (OpenVDBAsset filePath resolved by pxr, fieldName, purpose) and
      transform, and the render settings (UsdRender: the stage's settings
      prim, resolution, camera, products with their vars).
"""
import json
import math
import sys

from pxr import Gf, Usd, UsdGeom, UsdRender, UsdValidation, UsdVol


def num(v):
    """JSON has no infinity: non-finite numbers become "inf", "-inf", "nan"."""
    return v if math.isfinite(v) else str(v)


def main(path):
    stage = Usd.Stage.Open(path)
    out = {
        "composition_errors": [str(e) for e in stage.GetCompositionErrors()],
        "up_axis": UsdGeom.GetStageUpAxis(stage),
        "meters_per_unit": UsdGeom.GetStageMetersPerUnit(stage),
        "time_codes_per_second": stage.GetTimeCodesPerSecond(),
        "start": stage.GetStartTimeCode(),
        "end": stage.GetEndTimeCode(),
        "default_prim": str(stage.GetDefaultPrim().GetPath()),
    }
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    issues = context.Validate(stage)
    out["validators"] = len(registry.GetOrLoadAllValidators())
    out["validation"] = [
        {"type": str(e.GetType()), "message": e.GetMessage()} for e in issues
    ]
    cams = {}
    volumes = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            cam = UsdGeom.Camera(prim)
            frames = []
            t = out["start"]
            while t <= out["end"]:
                gc = cam.GetCamera(Usd.TimeCode(t))
                frames.append({
                    "time": t,
                    "transform": [gc.transform[r][c] for r in range(4) for c in range(4)],
                    "orthographic": gc.projection == Gf.Camera.Orthographic,
                    "focal_length": gc.focalLength,
                    "aperture": [gc.horizontalAperture, gc.verticalAperture],
                    "aperture_offset": [gc.horizontalApertureOffset, gc.verticalApertureOffset],
                    "clipping_range": [num(gc.clippingRange.min), num(gc.clippingRange.max)],
                    "projection": [
                        gc.frustum.ComputeProjectionMatrix()[r][c] for r in range(4) for c in range(4)
                    ] if math.isfinite(gc.clippingRange.max) else None,
                })
                t += 1
            lens = prim.GetAttribute("amrcast:lens")
            cams[str(prim.GetPath())] = {
                "stereo_role": cam.GetStereoRoleAttr().Get(),
                "amrcast_lens": lens.Get() if lens else None,
                "frames": frames,
            }
        if prim.IsA(UsdVol.Volume):
            vol = UsdVol.Volume(prim)
            fields = []
            for name, target in vol.GetFieldPaths().items():
                asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(target))
                fp = asset.GetFilePathAttr().Get()
                fields.append({
                    "name": name,
                    "prim": str(target),
                    "file_path": fp.path,
                    "resolved": fp.resolvedPath,
                    "field_name": asset.GetFieldNameAttr().Get(),
                    "purpose": UsdGeom.Imageable(asset.GetPrim()).ComputePurpose(),
                })
            m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
            volumes[str(prim.GetPath())] = {
                "fields": fields,
                "transform": [m[r][c] for r in range(4) for c in range(4)],
            }
    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if settings:
        products = []
        for p in settings.GetProductsRel().GetForwardedTargets():
            prod = UsdRender.Product(stage.GetPrimAtPath(p))
            products.append({
                "path": str(p),
                "name": prod.GetProductNameAttr().Get(),
                "camera": [str(c) for c in prod.GetCameraRel().GetForwardedTargets()],
                "resolution": list(prod.GetResolutionAttr().Get()),
                "vars": [
                    {
                        "source": UsdRender.Var(stage.GetPrimAtPath(v)).GetSourceNameAttr().Get(),
                        "type": UsdRender.Var(stage.GetPrimAtPath(v)).GetDataTypeAttr().Get(),
                    }
                    for v in prod.GetOrderedVarsRel().GetForwardedTargets()
                ],
            })
        out["render_settings"] = {
            "path": str(settings.GetPath()),
            "resolution": list(settings.GetResolutionAttr().Get()),
            "camera": [str(c) for c in settings.GetCameraRel().GetForwardedTargets()],
            "products": products,
        }
    out["cameras"] = cams
    out["volumes"] = volumes
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
