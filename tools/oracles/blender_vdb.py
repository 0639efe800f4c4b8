"""Blender's view of a .vdb (run with a Python that has PyPI `bpy`).

Usage: python blender_vdb.py FILE.vdb
Prints JSON: whether Blender loaded the grids, each grid's name, type,
channels and index-to-object matrix, and the object's bounding box.
"""
import json
import sys

import bpy


def main():
    path = sys.argv[1]
    vol = bpy.data.volumes.new("amrcast")
    vol.filepath = path
    ok = vol.grids.load()
    obj = bpy.data.objects.new("amrcast_volume", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    out = {
        "blender": bpy.app.version_string,
        "loaded": bool(ok) and vol.grids.is_loaded,
        "error": vol.grids.error_message,
        "active_grid": vol.grids[vol.grids.active_index].name if len(vol.grids) else None,
        "grids": [
            {
                "name": g.name,
                "data_type": g.data_type,
                "channels": g.channels,
                "matrix_object": [list(row) for row in g.matrix_object],
            }
            for g in vol.grids
        ],
        "bound_box": [list(v) for v in obj.bound_box],
    }
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
