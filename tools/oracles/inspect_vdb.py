#!/usr/bin/python3
"""Independent reader for amrcast's .vdb files (pyopenvdb, Debian's
python3-openvdb, so run it with /usr/bin/python3).

Usage: inspect_vdb.py FILE.vdb [--values]

Prints JSON: the file metadata and, per grid, its name, value type, class,
voxel size, the world position of voxel (0,0,0), the active bounding box
and voxel count, its metadata and (with --values) the values of every AMR
box the hierarchy record lists, read with copyToArray (C order, x slowest).
Nothing here uses amrcast code.
"""
import json
import sys

import numpy as np
import pyopenvdb as vdb


def plain(v):
    if isinstance(v, (tuple, list)):
        return [plain(x) for x in v]
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    return str(v)


def main():
    path = sys.argv[1]
    want_values = "--values" in sys.argv[2:]
    grids, meta = vdb.readAll(path)
    record = json.loads(meta["amrcast_hierarchy"]) if "amrcast_hierarchy" in meta else None
    out = {
        "library": list(vdb.LIBRARY_VERSION),
        "file_metadata": {k: plain(v) for k, v in meta.items()},
        "grids": [],
    }
    for g in grids:
        lo, hi = g.evalActiveVoxelBoundingBox()
        entry = {
            "name": g.name,
            "value_type": g.valueTypeName,
            "class": g.gridClass,
            "voxel_size": list(g.transform.voxelSize()),
            "voxel0_world": list(g.transform.indexToWorld((0, 0, 0))),
            "voxel1_world": list(g.transform.indexToWorld((1, 1, 1))),
            "active_bbox": [list(lo), list(hi)],
            "active_voxels": g.activeVoxelCount(),
            "metadata": {k: plain(v) for k, v in g.metadata.items()},
        }
        if want_values and record is not None:
            level = g.metadata["amr_level"]
            lv = record["levels"][level]
            off = lv["index_offset"]
            boxes = []
            for b in lv["boxes"]:
                a = np.zeros(b["dims"], dtype=np.float32)
                g.copyToArray(a, ijk=tuple(b["lo"][i] - off[i] for i in range(3)))
                # JSON has no NaN/Inf: send the bit patterns.
                boxes.append(a.reshape(-1).view(np.uint32).tolist())
            entry["box_bits"] = boxes
        out["grids"].append(entry)
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
