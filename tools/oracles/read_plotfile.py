#!/usr/bin/env python3
"""Load an AMReX/BoxLib plotfile with yt and print, as JSON, what yt sees.

Usage:
    python3 tools/oracles/read_plotfile.py PLOTFILE_DIR

This is the independent reader that tests/plotfile.rs checks amrcast's
writer and reader against.  Output (one JSON object on stdout):

    yt_version, dataset_class
    domain_left_edge, domain_right_edge   floats (code_length)
    *_bits                                the same as IEEE-754 float64 bit patterns
    domain_dimensions                     level-0 cells per axis
    domain_offset                         level-0 domain box lower corner
    refine_by, ref_factors, level_offsets yt's view of the refinement
    max_level, num_grids
    field_list                            names of the ("boxlib", name) fields
    grids: [ {id, level, start_index, dims, left_edge, right_edge,
              left_edge_bits, right_edge_bits, dds,
              fields: {name: [float64 bit patterns, C order, x slowest]}} ]

start_index is grid.get_global_startindex(), which for boxlib is the box's
lower corner read from Level_L/Cell_H, i.e. in the grid's own level's index
space.  Field values are yt's grid[("boxlib", name)] arrays, indexed [i, j, k]
and flattened in C order, so the last (z) index varies fastest.  They are
given as bit patterns (unsigned 64-bit integers) so a JSON reader cannot
round them.

yt's "reconstruct_index" option is turned off: with it on (yt's default) yt
moves each grid's LeftEdge/RightEdge to the nearest multiple of its parent's
cell width (yt.utilities.lib.mesh_utilities.clamp_edges, np.rint), which
misplaces grids whose corners are not on a parent cell boundary (a level-1
box starting at an odd index with ratio 2, say).  AMReX itself never writes
such boxes (fine BoxArrays are coarsenable by ref_ratio), but amrcast's
hierarchies may have them; off, yt reports the Header's edges unchanged.

Exits with status 2 and a message on stderr if yt or numpy is missing.
"""

import json
import sys


def bits(a):
    import numpy as np

    return np.ascontiguousarray(np.asarray(a, dtype=np.float64)).ravel(order="C").view(np.uint64).tolist()


def main():
    if len(sys.argv) != 2:
        sys.stderr.write(__doc__)
        return 2
    path = sys.argv[1]
    try:
        import numpy as np
        import yt
    except ImportError as e:  # pragma: no cover - environment problem
        sys.stderr.write(f"read_plotfile.py: cannot import yt/numpy ({e}); install them with `pip install yt`\n")
        return 2
    yt.set_log_level(40)
    yt.config.ytcfg["yt", "reconstruct_index"] = False

    ds = yt.load(path)
    ds.index  # parse the hierarchy
    names = [f for (t, f) in ds.field_list if t == "boxlib"]
    out = {
        "yt_version": yt.__version__,
        "dataset_class": type(ds).__name__,
        "reconstruct_index": bool(yt.config.ytcfg.get("yt", "reconstruct_index")),
        "domain_left_edge": ds.domain_left_edge.d.tolist(),
        "domain_right_edge": ds.domain_right_edge.d.tolist(),
        "domain_left_edge_bits": bits(ds.domain_left_edge.d),
        "domain_right_edge_bits": bits(ds.domain_right_edge.d),
        "domain_dimensions": [int(v) for v in ds.domain_dimensions],
        "domain_offset": [int(v) for v in ds.domain_offset],
        "refine_by": int(ds.refine_by),
        "ref_factors": [int(v) for v in ds.ref_factors],
        "level_offsets": [int(v) for v in ds.level_offsets],
        "max_level": int(ds.index.max_level),
        "num_grids": int(ds.index.num_grids),
        "field_list": names,
        "grids": [],
    }
    for g in ds.index.grids:
        rec = {
            "id": int(g.id),
            "level": int(g.Level),
            "start_index": [int(v) for v in g.get_global_startindex()],
            "dims": [int(v) for v in g.ActiveDimensions],
            "left_edge": g.LeftEdge.d.tolist(),
            "right_edge": g.RightEdge.d.tolist(),
            "left_edge_bits": bits(g.LeftEdge.d),
            "right_edge_bits": bits(g.RightEdge.d),
            "dds": g.dds.d.tolist(),
            "fields": {},
        }
        for name in names:
            v = np.asarray(g["boxlib", name].d, dtype=np.float64)
            if list(v.shape) != rec["dims"]:
                raise SystemExit(f"grid {g.id}: field {name} has shape {v.shape}, expected {rec['dims']}")
            rec["fields"][name] = bits(v)
        out["grids"].append(rec)
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
