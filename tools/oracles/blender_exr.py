"""Blender's view of an EXR frame (run with a Python that has PyPI `bpy`).

Usage: python blender_exr.py FRAME.exr
Prints JSON: whether Blender sees a multi-view (stereo) image, its views,
size and the first pixel of each view.
"""
import json
import sys

import bpy


def main():
    path = sys.argv[1]
    # Stereo images need the scene's multiview switch, as in Blender's UI.
    scene = bpy.context.scene
    scene.render.use_multiview = True
    scene.render.views_format = "STEREO_3D"
    img = bpy.data.images.load(path)
    img.use_multiview = True
    first = list(img.pixels[:4])  # forces the load
    out = {
        "first_pixel": first,
        "blender": bpy.app.version_string,
        "size": list(img.size),
        "is_multiview": bool(img.is_multiview),
        "is_stereo_3d": bool(img.is_stereo_3d),
        "views_format": img.views_format,
        "file_format": img.file_format,
        "channels": img.channels,
    }
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
