"""Shared helpers of the Python package's tests (run by tools/test)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools" / "oracles"))


def amrcast_bin():
    """The CLI of the same build (tools/test builds target/debug first)."""
    b = os.environ.get("AMRCAST_BIN") or str(ROOT / "target" / "debug" / "amrcast")
    if not os.path.exists(b):
        pytest.fail(f"no amrcast binary at {b} (cargo build first, or set AMRCAST_BIN)")
    return b


def run_cli(*args, cwd=None):
    r = subprocess.run([amrcast_bin(), *map(str, args)], capture_output=True, text=True, cwd=cwd)
    assert r.returncode == 0, f"amrcast {' '.join(map(str, args))}: {r.stderr}"
    return r


def boxes_by_lo(h):
    """{level: {(lo, dims): index}}"""
    return [{(tuple(lo), tuple(d)): i for i, (lo, d) in enumerate(lv)} for lv in h.boxes]


def assert_same_hierarchy(a, b, fields=None):
    """Same domain, ratios, boxes (as sets per level) and bit-identical float32 values."""
    assert a.domain_dims == b.domain_dims
    np.testing.assert_array_equal(a.domain_left, b.domain_left)
    np.testing.assert_array_equal(a.domain_right, b.domain_right)
    assert a.ratios == b.ratios
    fields = fields or a.fields
    assert set(fields) <= set(b.fields), (a.fields, b.fields)
    ba, bb = boxes_by_lo(a), boxes_by_lo(b)
    assert [set(x) for x in ba] == [set(x) for x in bb]
    for f in fields:
        for lv, boxes in enumerate(ba):
            for key, i in boxes.items():
                va, vb = a.values(f, lv, i), b.values(f, lv, bb[lv][key])
                assert va.dtype == np.float32 and vb.dtype == np.float32
                # Bit for bit (NaN included).
                assert np.array_equal(va.view(np.uint32), vb.view(np.uint32)), (f, lv, key)


def inspect_vdb(path):
    """pyopenvdb's view of a .vdb (Debian's python3-openvdb, /usr/bin/python3)."""
    r = subprocess.run(
        ["/usr/bin/python3", str(ROOT / "tools" / "oracles" / "inspect_vdb.py"), str(path), "--values"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="session")
def stream_ds():
    """make_gdf.py's yt.load_amr_grids hierarchy: odd offsets, patches on the domain faces."""
    import make_gdf

    return make_gdf.build_dataset()
