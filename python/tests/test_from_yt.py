"""amrcast.from_yt against amrcast's native readers and the data yt was given."""

import sys

import numpy as np
import pytest
import yt
from yt.utilities.grid_data_format.writer import write_to_gdf

import amrcast
from conftest import ROOT, assert_same_hierarchy, inspect_vdb, run_cli

yt.set_log_level(40)


def test_load_amr_grids_matches_the_input_arrays(stream_ds):
    import make_gdf

    h = amrcast.from_yt(stream_ds)
    assert h.ratios == [1, 2, 2]
    assert h.domain_dims == list(make_gdf.DOMAIN_DIMS)
    np.testing.assert_array_equal(h.domain_left, make_gdf.DOMAIN_LEFT)
    assert sorted(h.fields) == ["density", "temperature"]
    want = {(lv, tuple(lo), tuple(d)) for lv, lo, d in make_gdf.PATCHES}
    got = {(lv, tuple(lo), tuple(d)) for lv, boxes in enumerate(h.boxes) for lo, d in boxes}
    assert got == want
    # Values: yt's arrays rounded to float32, and nothing else.
    by_lo = {(int(g.Level), tuple(int(v) for v in g.get_global_startindex())): g for g in stream_ds.index.grids}
    for lv, boxes in enumerate(h.boxes):
        for i, (lo, d) in enumerate(boxes):
            g = by_lo[(lv, tuple(lo))]
            ref = np.asarray(g[("stream", "density")], dtype=np.float64).astype(np.float32)
            assert np.array_equal(h.values("density", lv, i), ref)


def test_gdf_through_yt_equals_the_native_reader(stream_ds, tmp_path):
    gdf = tmp_path / "amr.gdf"
    write_to_gdf(stream_ds, str(gdf), overwrite=True)
    native = amrcast.load(gdf)
    via_yt = amrcast.from_yt(yt.load(str(gdf)))
    assert_same_hierarchy(via_yt, native)
    assert via_yt.units["density"] == native.units["density"]
    # And the stream dataset itself gives the same as its GDF.
    assert_same_hierarchy(amrcast.from_yt(stream_ds), native)


def test_ratio_4_and_max_level_and_fields(tmp_path):
    rng = np.random.default_rng(4)
    grids = [
        dict(left_edge=[0.0] * 3, right_edge=[1.0] * 3, level=0, dimensions=[6, 6, 6]),
        # ratio 4: level-1 index space is 24^3; an odd-sized patch at offset (4, 8, 12) on the upper z face
        dict(left_edge=[4 / 24, 8 / 24, 12 / 24], right_edge=[13 / 24, 13 / 24, 1.0], level=1, dimensions=[9, 5, 12]),
        dict(left_edge=[0.0, 0.0, 0.0], right_edge=[8 / 24, 4 / 24, 4 / 24], level=1, dimensions=[8, 4, 4]),
    ]
    for g in grids:
        g["density"] = rng.uniform(0.1, 10.0, size=g["dimensions"])
        g["pressure"] = rng.uniform(0.1, 10.0, size=g["dimensions"])
    ds = yt.load_amr_grids(grids, [6, 6, 6], refine_by=4)
    h = amrcast.from_yt(ds, fields=["density"])
    assert h.ratios == [1, 4] and h.fields == ["density"]
    assert sorted(map(tuple, (lo for lo, _ in h.boxes[1]))) == [(0, 0, 0), (4, 8, 12)]
    gdf = tmp_path / "r4.gdf"
    write_to_gdf(ds, str(gdf), overwrite=True)
    assert_same_hierarchy(h, amrcast.load(gdf, fields=["density"]))
    h0 = amrcast.from_yt(ds, fields=("stream", "pressure"), max_level=0)
    assert h0.ratios == [1] and h0.fields == ["pressure"] and h0.total_cells == 216


def test_fake_amr_ds_equals_its_gdf(tmp_path):
    from yt.testing import fake_amr_ds

    ds = fake_amr_ds(fields=["Density"], units=["g/cm**3"])
    h = amrcast.from_yt(ds)
    assert len(h.ratios) > 1
    gdf = tmp_path / "fake.gdf"
    write_to_gdf(ds, str(gdf), overwrite=True)
    assert_same_hierarchy(h, amrcast.load(gdf))


def test_plotfile_through_yt_equals_the_native_reader(tmp_path):
    # A plotfile from the library's writer (AMReX's WriteMultiLevelPlotfile
    # layout); yt reads it with its own boxlib frontend.
    src = amrcast.load("synthetic:gauss:16")
    plt = tmp_path / "plt00000"
    amrcast._native._write_plotfile(src, str(plt))
    native = amrcast.load(plt)
    via_yt = amrcast.from_yt(yt.load(str(plt)))
    assert_same_hierarchy(via_yt, native)
    assert via_yt.ratios == [1, 2, 2]


def test_vdb_from_python_equals_convert(stream_ds, tmp_path):
    gdf = tmp_path / "amr.gdf"
    write_to_gdf(stream_ds, str(gdf), overwrite=True)
    py_vdb, cli_vdb = tmp_path / "py.vdb", tmp_path / "cli.vdb"
    amrcast.from_yt(yt.load(str(gdf))).write_vdb(py_vdb)
    run_cli("convert", gdf, "-o", cli_vdb, "--quiet")
    a, b = inspect_vdb(py_vdb), inspect_vdb(cli_vdb)
    assert [g["name"] for g in a["grids"]] == [g["name"] for g in b["grids"]]
    assert len(a["grids"]) == 2 * 3
    for ga, gb in zip(a["grids"], b["grids"]):
        # Grid for grid: transform, extent, metadata, every box's values.
        assert ga == gb, ga["name"]
    ma, mb = dict(a["file_metadata"]), dict(b["file_metadata"])
    import json

    ra, rb = json.loads(ma.pop("amrcast_hierarchy")), json.loads(mb.pop("amrcast_hierarchy"))
    assert ra.pop("source") == "yt:grid_data_format" and rb.pop("source") == "gdf"
    assert ra == rb
    assert ma.pop("amr_source") == "yt:grid_data_format" and mb.pop("amr_source") == "gdf"
    assert ma == mb


def test_refusals():
    from yt.testing import fake_amr_ds, fake_octree_ds, fake_particle_ds

    with pytest.raises(ValueError, match=r"particle dataset.*Supported: yt's grid frontends: Enzo"):
        amrcast.from_yt(fake_particle_ds())
    with pytest.raises(ValueError, match=r"octree dataset.*Supported: yt's grid frontends"):
        amrcast.from_yt(fake_octree_ds())
    ds = fake_amr_ds(fields=["Density", "Temperature"], units=["g/cm**3", "K"])
    with pytest.raises(ValueError, match=r'no field "pressure" \(available: Density, Temperature\)'):
        amrcast.from_yt(ds, fields=["pressure"])
    with pytest.raises(ValueError, match=r"a tuple is one yt field \(type, name\): to read several, pass a list: "
                                         r"fields=\['Density', 'Temperature'\]"):
        amrcast.from_yt(ds, fields=("Density", "Temperature"))
    with pytest.raises(TypeError, match=r"expected a yt dataset.*got numpy.ndarray"):
        amrcast.from_yt(np.zeros((4, 4, 4)))
    with pytest.raises(TypeError, match=r"a yt data object: pass its dataset, obj.ds"):
        amrcast.from_yt(ds.all_data())


def test_bad_arrays_and_bad_hierarchies_are_refused():
    b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [4, 4, 4], [1, 2], [("a", "")], "code_length", "test")
    with pytest.raises(ValueError, match=r"field \"a\" level 0 box 0 at \[0, 0, 0\]: array of shape \[4, 4, 3\]"):
        b.add(0, [0, 0, 0], [4, 4, 4], [np.zeros((4, 4, 3))])
    b.add(0, [0, 0, 0], [4, 4, 4], [np.zeros((4, 4, 4))])
    b.add(1, [6, 6, 6], [4, 4, 4], [np.zeros((4, 4, 4), dtype=np.float32)])  # sticks out of the domain
    with pytest.raises(amrcast.AmrcastError, match=r"level 1 box 0 \[6\.\.9, 6\.\.9, 6\.\.9\] lies outside"):
        b.finish()


def test_non_contiguous_arrays_keep_their_logical_order():
    a = np.arange(2 * 3 * 4, dtype=np.float64).reshape(4, 3, 2).transpose(2, 1, 0)  # F-ordered view
    b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [2, 3, 4], [1], [("a", "")], "code_length", "test")
    b.add(0, [0, 0, 0], [2, 3, 4], [a])
    assert np.array_equal(b.finish().values("a", 0, 0), a.astype(np.float32))


def test_cell_constant_projection_of_a_yt_dataset_is_yts_projection():
    """A notebook's column-density map: yt.load_amr_grids -> from_yt -> a scene
    dict with reconstruction = "cells" gives yt.off_axis_projection's image
    (both integrate the cell-constant field exactly), face-on and oblique."""
    import yt

    sys.path.insert(0, str(ROOT / "tools"))
    from yt_render import to_ours

    yt.set_log_level(40)
    rng = np.random.default_rng(7)
    unit = "code_mass/code_length**3"
    grids = [
        dict(left_edge=[0.0] * 3, right_edge=[1.0] * 3, level=0, dimensions=[8] * 3,
             density=(rng.uniform(0.1, 2.0, (8, 8, 8)), unit)),
        dict(left_edge=[0.25, 0.125, 0.5], right_edge=[0.75, 0.625, 1.0], level=1, dimensions=[8] * 3,
             density=(rng.uniform(1.0, 5.0, (8, 8, 8)), unit)),
    ]
    ds = yt.load_amr_grids(grids, [8, 8, 8], bbox=np.array([[0.0, 1.0]] * 3), refine_by=2,
                           periodicity=(False, False, False))
    h = amrcast.from_yt(ds, fields=["density"])
    res = 48
    for normal, width in [([0.0, 0.0, -1.0], 1.0), ([0.6, -0.35, -0.72], 1.7)]:
        scene = {
            "volume": {"file": "(in memory)", "field": "density", "reconstruction": "cells"},
            "transfer": {"scale": "linear", "range": [0.0, 1e4], "mode": "emission-only", "points": [
                dict(value=0.0, emission=[0.0] * 3, absorption=0.0), dict(value=1e4, emission=[1e4] * 3, absorption=0.0)]},
            "camera": {"main": dict(type="Camera", lens="planar", normal=normal, focus=[0.5] * 3, up=[0.0, 1.0, 0.0],
                                    width=[width, width, 2.0], resolution=[res, res])},
            "output": [dict(camera="main", path="out/column.exr", pixel="float", normalization="none")],
        }
        ours = amrcast.Scene(scene).render(0, volume=h).rgba[:, :, 0].astype(np.float64)
        # yt's plane-parallel width spans the first to the last ray.
        w = width * (res - 1) / res
        im = yt.off_axis_projection(ds, ds.arr([0.5] * 3, "code_length"), np.array(normal) / np.linalg.norm(normal),
                                    ds.arr([w, w, 2.0], "code_length"), res, ("stream", "density"),
                                    north_vector=[0.0, 1.0, 0.0])
        theirs = to_ours(im.to("code_mass/code_length**2").d, False)
        l1 = np.abs(ours - theirs).sum() / np.abs(theirs).sum()
        assert (theirs > 0).mean() > 0.5 and l1 < 1e-6, (normal, l1)


def test_a_2d_amr_dataset_is_a_slab_one_root_cell_thick():
    """yt does not refine a 2D dataset's flat axis; amrcast refines every
    axis, so each level's grids are repeated to its thickness there: the
    column through a refined patch is its value times the slab's depth."""
    import yt

    yt.set_log_level(40)
    unit = "code_mass/code_length**3"
    grids = [
        dict(left_edge=[0.0, 0.0, 0.0], right_edge=[1.0, 1.0, 1.0], level=0, dimensions=[16, 16, 1],
             density=(np.ones((16, 16, 1)), unit)),
        dict(left_edge=[0.25, 0.25, 0.0], right_edge=[0.75, 0.75, 1.0], level=1, dimensions=[16, 16, 1],
             density=(np.full((16, 16, 1), 5.0), unit)),
    ]
    ds = yt.load_amr_grids(grids, [16, 16, 1], bbox=np.array([[0.0, 1.0]] * 3), refine_by=2,
                           periodicity=(False, False, False))
    h = amrcast.from_yt(ds, fields=["density"])
    scene = {
        "volume": {"file": "(in memory)", "field": "density", "reconstruction": "cells"},
        "transfer": {"scale": "linear", "range": [0.0, 1e4], "mode": "emission-only", "points": [
            dict(value=0.0, emission=[0.0] * 3, absorption=0.0), dict(value=1e4, emission=[1e4] * 3, absorption=0.0)]},
        "camera": {"main": dict(type="Camera", lens="planar", normal=[0.0, 0.0, -1.0], focus=[0.5] * 3,
                                up=[0.0, 1.0, 0.0], width=[1.0, 1.0, 2.0], resolution=[16, 16])},
        "output": [dict(camera="main", path="out/column.exr", pixel="float", normalization="none")],
    }
    col = amrcast.Scene(scene).render(0, volume=h).rgba[:, :, 0].astype(np.float64)
    # Pixel centres at (i + 0.5) / 16: the patch covers pixels 4..11.
    assert np.allclose(col[5:11, 5:11], 5.0, rtol=1e-6), col[5:11, 5:11]
    assert np.allclose(col[0:3, 0:3], 1.0, rtol=1e-6), col[0:3, 0:3]


def test_values_beyond_float32_are_refused_and_other_dtypes_converted():
    # cgs cell masses of a cosmological box (1e43 g) would be stored as inf.
    ds = yt.load_uniform_grid({"cell_mass": (np.full((4, 4, 4), 1.5e43), "g")}, [4, 4, 4], length_unit="Mpc")
    with pytest.raises(ValueError, match=r'field "cell_mass" level 0 box 0 .*value 1\.5e43 at cell \[0, 0, 0\] '
                                         r'of the box overflows float32.*unit_system'):
        amrcast.from_yt(ds, fields=["cell_mass"])
    # Big-endian floats (as FITS gives them), integers and float16: converted as numpy does.
    b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [2, 2, 2], [1], [("a", ""), ("b", ""), ("c", "")], "cm", "t")
    a = np.arange(8, dtype=">f8").reshape(2, 2, 2)
    b.add(0, [0, 0, 0], [2, 2, 2], [a, np.arange(8, dtype=np.int32).reshape(2, 2, 2), a.astype(np.float16)])
    h = b.finish()
    for name in "abc":
        assert np.array_equal(h.values(name, 0, 0), np.arange(8, dtype=np.float32).reshape(2, 2, 2)), name
    with pytest.raises(ValueError, match=r"expected a float64 or float32 numpy array.*dtype <U1"):
        amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [1, 1, 1], [1], [("a", "")], "cm", "t").add(
            0, [0, 0, 0], [1, 1, 1], [np.array([[["x"]]])])


def test_two_fields_of_one_name_are_refused_and_auto_units_are_the_values():
    ds = fake_amr_ds_with_density()
    with pytest.raises(ValueError, match=r"fields \('gas', 'density'\) and .* would both be named \"density\""):
        amrcast.from_yt(ds, fields=[("gas", "density"), ("stream", "density")])
    b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [1, 1, 1], [1], [("a", ""), ("a", "K")], "cm", "t")
    b.add(0, [0, 0, 0], [1, 1, 1], [np.ones((1, 1, 1)), np.ones((1, 1, 1))])
    with pytest.raises(amrcast.AmrcastError, match=r'two fields are named "a"'):
        b.finish()
    # A derived field declared with units="auto" takes the units of its values.
    from yt.units import dimensions

    ds.add_field(("gas", "sigma"), function=lambda field, data: data["gas", "density"] * data["index", "dx"],
                 sampling_type="cell", units="auto", dimensions=dimensions.mass / dimensions.length**2)
    h = amrcast.from_yt(ds, fields=[("gas", "sigma")])
    assert h.units == {"sigma": "g/cm**2"}, h.units
    # amrcast.load takes one name as from_yt does.
    assert amrcast.load("synthetic:gauss:8", fields="density").fields == ["density"]


def fake_amr_ds_with_density():
    data = {("stream", "density"): (np.full((4, 4, 4), 2.0), "g/cm**3")}
    return yt.load_uniform_grid(data, [4, 4, 4], length_unit="cm")


def test_yt_field_objects_are_fields_and_a_split_tuple_is_told_the_tuple_form():
    ds = yt.load_uniform_grid({"density": (np.arange(64.0).reshape(4, 4, 4) + 1, "g/cm**3")}, [4, 4, 4])
    ref = amrcast.from_yt(ds, fields=[("gas", "density")])
    # ds.fields.gas.density is a DerivedField whose .name is ("gas", "density").
    for fields in ([ds.fields.gas.density], ds.fields.gas.density, [ds.fields.stream.density]):
        h = amrcast.from_yt(ds, fields=fields)
        assert h.fields == ["density"]
        assert np.array_equal(h.values("density", 0, 0), ref.values("density", 0, 0))
    # ["gas", "density"]: a field type and a name, meant as one field.
    with pytest.raises(ValueError, match=r'"gas" is a field type.*fields=\[\(\'gas\', \'density\'\)\]'):
        amrcast.from_yt(ds, fields=["gas", "density"])


def test_particle_fields_are_refused_with_a_deposit_field_suggested():
    rng = np.random.default_rng(8)
    data = {"density": (np.ones((4, 4, 4)), "g/cm**3"), "particle_mass": (np.ones(10), "g")}
    for a in "xyz":
        data[f"particle_position_{a}"] = (rng.uniform(0, 1, 10), "code_length")
    ds = yt.load_uniform_grid(data, [4, 4, 4])
    for f in [("all", "particle_mass"), "particle_mass", ds.fields.io.particle_mass]:
        with pytest.raises(ValueError, match=r"'particle_mass'\) is a particle field .*\('deposit', '(all|io)_cic'\)"):
            amrcast.from_yt(ds, fields=[f])
    # A deposit field is a mesh field, and reads.
    h = amrcast.from_yt(ds, fields=[("deposit", "all_cic")])
    assert h.fields == ["all_cic"] and h.values("all_cic", 0, 0).sum() > 0


def test_values_below_float32_are_refused_not_stored_as_zero():
    # A field in units far too large for it: 1e-47 would be stored as 0.
    a = np.full((4, 4, 4), 1e-24)
    a[1, 2, 3] = 1e-47
    ds = yt.load_uniform_grid({"density": (a, "g/cm**3")}, [4, 4, 4], length_unit="Mpc")
    with pytest.raises(ValueError, match=r'field "density" level 0 box 0 .*value 1e-47 at cell \[1, 2, 3\] of the box '
                                         r'underflows float32 \(smallest 1e-45: it would be stored as 0\).*units that fit'):
        amrcast.from_yt(ds, fields=["density"])
    # Zeros stay zeros; float32's subnormal numbers are stored as they round.
    a[1, 2, 3], a[0, 0, 0] = 0.0, 1e-40
    ds = yt.load_uniform_grid({"density": (a, "g/cm**3")}, [4, 4, 4], length_unit="Mpc")
    v = amrcast.from_yt(ds, fields=["density"]).values("density", 0, 0)
    assert v[1, 2, 3] == 0.0 and v[0, 0, 0] == np.float32(1e-40) and v[0, 0, 0] > 0


def test_write_vdb_into_a_missing_directory_says_which_as_convert_does(tmp_path):
    import subprocess

    from conftest import amrcast_bin

    target = tmp_path / "nodir" / "x.vdb"
    with pytest.raises(amrcast.AmrcastError) as e:
        amrcast.load("synthetic:gauss:8").write_vdb(target)
    assert str(e.value) == f"cannot write {target}: directory {target.parent} does not exist"
    r = subprocess.run([amrcast_bin(), "convert", "synthetic:gauss:8", "-o", str(target), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 1 and r.stderr.strip() == f"amrcast: error: {e.value}"
    assert not target.parent.exists()


def test_column_density_units_and_the_yt_image_layout_as_docs_python_md_says():
    """docs/python.md: the map is in h.units[field] × h.length_unit, so
    × ds.length_unit.to("cm") gives g/cm² for g/cm³; and yt's width is
    W·(n−1)/n per axis, its array im[::-1, ::-1].T of ours (non-square)."""
    rng = np.random.default_rng(1)
    d = rng.uniform(1e-24, 1e-23, (16, 8, 12))
    bbox = np.array([[-2.0, 2.0], [-1.0, 1.0], [10.0, 13.0]])
    ds = yt.load_uniform_grid({"density": (d, "g/cm**3")}, d.shape, length_unit="kpc", bbox=bbox,
                              periodicity=(False,) * 3)
    h = amrcast.from_yt(ds, fields=["density"])
    assert h.units["density"] == "g/cm**3" and h.length_unit == "kpc"
    (nx, ny), (W, H) = (48, 30), (6.0, 3.75)
    normal = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])
    hi = 1e-20
    scene = {
        "volume": {"file": "(in memory)", "field": "density", "reconstruction": "cells"},
        "transfer": {"scale": "linear", "range": [0.0, hi], "mode": "emission-only", "points": [
            dict(value=0.0, emission=[0.0] * 3, absorption=0.0), dict(value=hi, emission=[hi] * 3, absorption=0.0)]},
        "camera": {"main": dict(type="Camera", lens="planar", normal=normal, focus=ds.domain_center, up=[0.0, 1.0, 0.0],
                                width=[W, H, 20.0], resolution=[nx, ny])},
        "output": [dict(camera="main", path="out/c.exr", pixel="float", normalization="none")],
    }
    column = amrcast.Scene(scene).render(volume=h).rgba[:, :, 0].astype(np.float64)
    assert column.shape == (ny, nx)
    column_cgs = column * float(ds.length_unit.to("cm"))
    width = ds.arr([W * (nx - 1) / nx, H * (ny - 1) / ny, 20.0], "code_length")
    im = yt.off_axis_projection(ds, ds.domain_center, normal, width, (nx, ny), ("gas", "density"),
                                north_vector=[0.0, 1.0, 0.0]).to("g/cm**2").d
    theirs = im[::-1, ::-1].T
    assert (theirs > 0).mean() > 0.3
    assert np.abs(column_cgs - theirs).sum() / np.abs(theirs).sum() < 1e-6
