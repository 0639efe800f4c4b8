#!/usr/bin/env python3
"""Read an OpenEXR file with the PyPI OpenEXR bindings and print, as JSON,
what OpenEXR itself sees.

Usage:
    python3 tools/oracles/read_exr.py FILE [--no-pixels]

This is the independent reader that tests/exr_output.rs checks amrcast's
EXR writer against.  Output (one JSON object on stdout):

    openexr_version
    parts: [ {
        name                 the part's name ("" for a single-part file)
        storage              e.g. "scanlineimage"
        header: {attribute: value}   every header attribute; enums as their
                             name (compression "ZIP_COMPRESSION", lineOrder
                             "INCREASING_Y"), boxes as [[xmin, ymin],
                             [xmax, ymax]], vectors and matrices as lists,
                             "channels" as the channel names in file order;
                             a double attribute comes as a one-element list
                             (the bindings' way to tell it from a float)
        channels: [ {        in the order OpenEXR lists them (sorted)
            name, type ("HALF" | "FLOAT" | "UINT"), xSampling, ySampling,
            pLinear, shape [height, width],
            bits             the samples' bit patterns (uint16 for HALF,
                             uint32 for FLOAT/UINT), row-major with row 0 =
                             the first scan line (the top), so JSON cannot
                             round them
            values           the same samples as numbers (exact: a float16 or
                             float32 converts to a double exactly); Inf and
                             NaN as the strings "inf", "-inf", "nan"
        } ]
    } ]

Channels are read with separate_channels=True so that R, G, B, A stay
separate channels instead of being merged into one "RGBA" array.
"""

import json
import math
import sys

import numpy as np
import OpenEXR


def jsonable(v):
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else repr(v)
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return [jsonable(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        return jsonable(v.item())
    if isinstance(v, OpenEXR.Channel):
        return v.name
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if hasattr(v, "name") and hasattr(v, "value"):  # pybind11 enums
        return v.name
    return repr(v)


def number(x):
    x = float(x)
    return x if math.isfinite(x) else repr(x)


def channel_json(name, ch, pixels):
    px = ch.pixels
    out = {
        "name": name,
        "type": ch.type().name,
        "xSampling": int(ch.xSampling),
        "ySampling": int(ch.ySampling),
        "pLinear": bool(ch.pLinear),
        "shape": list(px.shape),
    }
    if pixels:
        flat = np.ascontiguousarray(px).reshape(-1)
        bits_dtype = {2: np.uint16, 4: np.uint32}[flat.dtype.itemsize]
        out["bits"] = flat.view(bits_dtype).astype(int).tolist()
        out["values"] = [number(x) for x in flat.tolist()]
    return out


def main():
    args = sys.argv[1:]
    pixels = "--no-pixels" not in args
    paths = [a for a in args if not a.startswith("--")]
    if len(paths) != 1:
        sys.exit(__doc__)
    f = OpenEXR.File(paths[0], separate_channels=True)
    parts = []
    for p in f.parts:
        header = {k: jsonable(v) for k, v in p.header.items()}
        channels = [channel_json(n, c, pixels) for n, c in p.channels.items()]
        parts.append(
            {"name": p.name(), "storage": p.type().name, "header": header, "channels": channels}
        )
    json.dump({"openexr_version": OpenEXR.__version__, "parts": parts}, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
