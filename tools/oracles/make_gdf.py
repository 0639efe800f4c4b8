#!/usr/bin/env python3
"""Build a small AMR hierarchy with yt, write it as GDF, and record what yt sees.

Usage:
    python3 tools/oracles/make_gdf.py OUT_DIR [VARIANT ...]

Without a variant this writes
    OUT_DIR/amr.gdf             (yt.utilities.grid_data_format.writer.write_to_gdf)
    OUT_DIR/amr.reference.json  (yt's own view: ds.index.grids, domain, units)

Each VARIANT (or "all") makes OUT_DIR/<variant>.gdf, a damaged (or re-encoded) copy of
amr.gdf (which is written first if it is missing):
    truncated     the file cut to 40% of its size
    missing-field /data/grid_0000000003/density deleted
    overlap       grid_left_index edited so two level-1 grids overlap
    not-nested    a level-2 grid moved where no level-1 grid covers it
    nonfinite     NaN, +Inf and -Inf written into some cells (still valid)
    wrong-dims    grid_dimensions of one grid no longer matches its datasets
    not-hdf5      a text file with a .gdf name
    string-types  the same data with the string attributes' HDF5 types swapped
                  (fixed UTF-8 / variable ASCII field_units, fixed ASCII unit)
    field-ordering the same data stored z slowest with field_ordering = 1

The hierarchy: domain [-1, 0, 0.5] .. [1, 1.5, 2.5] (kpc) with 12 x 10 x 14
root cells split over two level-0 grids, refine_by 2, three levels, patches
at odd offsets (in the parent's index space) with odd sizes, some touching
the lower and some the upper domain faces, several per level.  Fields "density" (g/cm**3, ~1e-3 .. 1e3) and "temperature" (K).
"""

import json
import os
import shutil
import sys

try:
    import numpy as np
except ImportError as _e:
    print(f"make_gdf.py: needs python3 with yt (4.x), h5py and numpy: {_e}", file=sys.stderr)
    sys.exit(2)

VARIANTS = [
    "truncated",
    "missing-field",
    "overlap",
    "not-nested",
    "nonfinite",
    "wrong-dims",
    "not-hdf5",
    "string-types",
    "field-ordering",
]

DOMAIN_LEFT = np.array([-1.0, 0.0, 0.5])
DOMAIN_RIGHT = np.array([1.0, 1.5, 2.5])
DOMAIN_DIMS = np.array([12, 10, 14])
REFINE_BY = 2

# (level, lo in the level's own index space, dims).  yt's load_amr_grids
# insists that a fine grid's left edge sits on a cell edge of the parent level
# (YTIllDefinedAMR otherwise), so fine-level offsets are even in their own
# index space; in the parent's index space they are odd (3, 5, 7, ...), and
# the dims are odd, so right edges cut parent cells in half.
PATCHES = [
    # level 0 (12 x 10 x 14): two grids tiling the domain, split at an odd x
    (0, [0, 0, 0], [5, 10, 14]),
    (0, [5, 0, 0], [7, 10, 14]),
    # level 1 (24 x 20 x 28)
    (1, [6, 10, 2], [11, 7, 9]),  # interior, spans both level-0 grids
    (1, [0, 0, 14], [5, 6, 7]),  # touches the lower x and y faces
    (1, [14, 12, 18], [10, 8, 10]),  # touches the upper x, y and z faces
    # level 2 (48 x 40 x 56)
    (2, [14, 22, 6], [11, 9, 13]),  # inside level-1 grid 2
    (2, [0, 0, 30], [5, 7, 9]),  # inside level-1 grid 3, on the lower faces
    (2, [34, 26, 44], [14, 14, 12]),  # inside level-1 grid 4, on the upper faces
]


def die(msg):
    print(f"make_gdf.py: {msg}", file=sys.stderr)
    sys.exit(2)


def build_dataset():
    import yt

    rng = np.random.default_rng(20240611)
    width = DOMAIN_RIGHT - DOMAIN_LEFT
    grid_data = []
    for level, lo, dims in PATCHES:
        lo = np.array(lo)
        dims = np.array(dims)
        dx = width / (DOMAIN_DIMS * REFINE_BY**level)
        le = DOMAIN_LEFT + lo * dx
        re = DOMAIN_LEFT + (lo + dims) * dx
        centres = [le[a] + (np.arange(dims[a]) + 0.5) * dx[a] for a in range(3)]
        x, y, z = np.meshgrid(*centres, indexing="ij")
        # Smooth structure + per-cell noise, so neighbouring values differ in
        # every bit and f32 rounding is exercised.
        s = np.sin(2.1 * x + 0.3) * np.cos(3.3 * y - 0.7) * np.sin(1.7 * z + 1.1)
        noise = rng.uniform(-0.05, 0.05, size=tuple(dims))
        density = 10.0 ** (3.0 * np.clip(s + noise, -1.0, 1.0))  # 1e-3 .. 1e3
        temperature = 1.0e4 * (1.5 + np.cos(2.0 * x * y + z)) + rng.uniform(0.0, 1.0, size=tuple(dims))
        grid_data.append(
            dict(
                left_edge=le,
                right_edge=re,
                level=level,
                dimensions=dims,
                density=(density, "g/cm**3"),
                temperature=(temperature, "K"),
            )
        )
    bbox = np.array([DOMAIN_LEFT, DOMAIN_RIGHT]).T
    ds = yt.load_amr_grids(
        grid_data,
        DOMAIN_DIMS,
        bbox=bbox,
        length_unit="kpc",
        refine_by=REFINE_BY,
        periodicity=(False, False, False),
    )
    return ds


def grid_view(ds, fields, ftype):
    """What yt sees, grid by grid, in ds.index.grids order (= file order)."""
    grids = []
    for g in ds.index.grids:
        entry = {
            "id": int(g.id - g._id_offset),
            "level": int(g.Level),
            "left_index": [int(v) for v in g.get_global_startindex()],
            "dims": [int(v) for v in g.ActiveDimensions],
            "fields": {},
        }
        for f in fields:
            v = np.asarray(g[ftype, f].d, dtype=np.float64)
            assert v.shape == tuple(entry["dims"]), (v.shape, entry["dims"])
            entry["fields"][f] = [float(a) for a in v.ravel(order="C")]
        grids.append(entry)
    return grids


def write_base(out_dir):
    import yt
    from yt.utilities.grid_data_format.writer import write_to_gdf

    yt.set_log_level(40)
    ds = build_dataset()
    fields = sorted(f for (t, f) in ds.field_list if t == "stream")
    if fields != ["density", "temperature"]:
        die(f"unexpected field list {ds.field_list}")
    path = os.path.join(out_dir, "amr.gdf")
    if os.path.exists(path):
        os.remove(path)
    write_to_gdf(ds, path, overwrite=True)

    grids = grid_view(ds, fields, "stream")
    for want, got in zip(PATCHES, grids):
        if (want[0], want[1], want[2]) != (got["level"], got["left_index"], got["dims"]):
            die(f"yt placed grid {got['id']} at {got}, expected {want}")
    ref = {
        "yt_version": yt.__version__,
        "domain_left_edge": [float(v) for v in ds.domain_left_edge.d],
        "domain_right_edge": [float(v) for v in ds.domain_right_edge.d],
        "domain_dimensions": [int(v) for v in ds.domain_dimensions],
        "refine_by": int(ds.refine_by),
        "max_level": int(ds.index.max_level),
        "length_unit": str(ds.length_unit.units),
        "field_units": {f: str(ds.field_info["stream", f].units) for f in fields},
        "grids": grids,
    }

    # yt's own GDF frontend must see the same grids and values in the file.
    ds2 = yt.load(path)
    grids2 = grid_view(ds2, fields, "gdf")
    if [(g["level"], g["left_index"], g["dims"]) for g in grids2] != [
        (g["level"], g["left_index"], g["dims"]) for g in grids
    ]:
        die("yt's GDF frontend sees a different hierarchy than the one written")
    for a, b in zip(grids, grids2):
        for f in fields:
            if a["fields"][f] != b["fields"][f]:
                die(f"yt's GDF frontend reads different {f} values in grid {a['id']}")
    ref["gdf_frontend_agrees"] = True

    with open(os.path.join(out_dir, "amr.reference.json"), "w") as fh:
        json.dump(ref, fh)
    return path


def boxes_from_file(f):
    lo = f["grid_left_index"][()]
    dims = f["grid_dimensions"][()]
    lev = f["grid_level"][()]
    return lo, dims, lev


def intersect_cells(alo, adims, blo, bdims):
    lo = np.maximum(alo, blo)
    hi = np.minimum(alo + adims, blo + bdims)
    return int(np.prod(np.maximum(hi - lo, 0)))


def make_variant(out_dir, base, variant):
    import h5py

    dst = os.path.join(out_dir, f"{variant}.gdf")
    if variant == "not-hdf5":
        with open(dst, "w") as fh:
            fh.write("this is not an HDF5 file\n" * 10)
        return dst
    shutil.copyfile(base, dst)
    if variant == "truncated":
        size = os.path.getsize(dst)
        with open(dst, "r+b") as fh:
            fh.truncate(int(size * 0.4))
        return dst
    with h5py.File(dst, "r+") as f:
        lo, dims, lev = boxes_from_file(f)
        if variant == "missing-field":
            del f["data/grid_0000000003/density"]
        elif variant == "overlap":
            # Move level-1 grid 4 onto level-1 grid 2 (both keep their sizes).
            a, b = 2, 4
            assert lev[a] == lev[b] == 1
            dom = DOMAIN_DIMS * REFINE_BY
            new = np.minimum(lo[a] + 1, dom - dims[b])
            assert intersect_cells(lo[a], dims[a], new, dims[b]) > 0
            lo[b] = new
            f["grid_left_index"][...] = lo
        elif variant == "not-nested":
            # Move level-2 grid 6 to a spot no level-1 grid covers and no
            # level-2 grid overlaps.
            c = 6
            assert lev[c] == 2
            dom = DOMAIN_DIMS * REFINE_BY**2
            found = None
            for x in range(0, dom[0] - dims[c][0] + 1, 2):
                for y in range(0, dom[1] - dims[c][1] + 1, 2):
                    for z in range(0, dom[2] - dims[c][2] + 1, 2):
                        p = np.array([x, y, z])
                        clo = p // REFINE_BY
                        cdims = -((-(p + dims[c])) // REFINE_BY) - clo
                        if any(
                            intersect_cells(lo[i], dims[i], clo, cdims) > 0 for i in range(len(lev)) if lev[i] == 1
                        ):
                            continue
                        if any(
                            intersect_cells(lo[i], dims[i], p, dims[c]) > 0
                            for i in range(len(lev))
                            if lev[i] == 2 and i != c
                        ):
                            continue
                        found = p
                        break
                    if found is not None:
                        break
                if found is not None:
                    break
            assert found is not None
            lo[c] = found
            f["grid_left_index"][...] = lo
        elif variant == "nonfinite":
            d = f["data/grid_0000000002/density"]
            v = d[()]
            v[0, 0, 0] = np.nan
            v[1, 2, 3] = np.inf
            d[...] = v
            t = f["data/grid_0000000007/temperature"]
            v = t[()]
            v[-1, -1, -1] = -np.inf
            v[2, 0, 1] = np.nan
            t[...] = v
        elif variant == "wrong-dims":
            # Grid 5 claims one more cell along z than its datasets hold.
            dims[5][2] += 1
            f["grid_dimensions"][...] = dims
        elif variant == "string-types":
            ft = f["field_types"]
            units = {n: ft[n].attrs["field_units"].decode() for n in ft}
            ft["density"].attrs.create(
                "field_units", units["density"], dtype=h5py.string_dtype("utf-8", len(units["density"].encode()))
            )
            ft["temperature"].attrs.create("field_units", units["temperature"], dtype=h5py.string_dtype("ascii"))
            lu = f["dataset_units/length_unit"]
            lu.attrs["unit"] = np.bytes_(lu.attrs["unit"])
        elif variant == "field-ordering":
            f["simulation_parameters"].attrs["field_ordering"] = 1
            for gname in f["data"]:
                g = f["data"][gname]
                for name in list(g):
                    if isinstance(g[name], h5py.Dataset):
                        v = g[name][()]
                        del g[name]
                        g[name] = np.ascontiguousarray(v.swapaxes(0, 2))
        else:
            die(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)}, all)")
    return dst


def main(argv):
    if len(argv) < 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0 if len(argv) >= 2 else 2
    try:
        import h5py  # noqa: F401
        import yt  # noqa: F401
    except ImportError as e:
        die(f"needs python3 with yt (4.x), h5py and numpy: {e}")
    out_dir = argv[1]
    variants = argv[2:]
    if variants == ["all"]:
        variants = VARIANTS
    for v in variants:
        if v not in VARIANTS:
            die(f"unknown variant {v!r} (known: {', '.join(VARIANTS)}, all)")
    os.makedirs(out_dir, exist_ok=True)
    base = os.path.join(out_dir, "amr.gdf")
    if not variants or not os.path.exists(base):
        write_base(out_dir)
    for v in variants:
        print(make_variant(out_dir, base, v))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
