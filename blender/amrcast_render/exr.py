"""A reader for the uncompressed scanline EXR files the engine asks amrcast
for (`compression = "none"`), with numpy only: Blender's bundled Python has
no OpenEXR module, and this is all the engine needs to read back a frame.
Anything else (tiled, multi-part, deep, compressed) is refused by name.
"""
import struct

import numpy as np

_MAGIC = 20000630
_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}


class ExrError(Exception):
    pass


def _cstr(buf, pos, path):
    end = buf.find(b"\0", pos)
    if end < 0:
        raise ExrError(f"{path}: truncated header")
    return buf[pos:end].decode("latin-1"), end + 1


def read(path):
    """{channel name: float32 array (height, width), top row first}."""
    with open(path, "rb") as f:
        buf = f.read()
    if len(buf) < 8 or struct.unpack_from("<i", buf, 0)[0] != _MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file")
    flags = struct.unpack_from("<I", buf, 4)[0]
    if flags & 0x1A00:  # tiled, deep or multi-part
        raise ExrError(f"{path}: expected a single-part scanline EXR (version flags {flags:#x})")
    pos = 8
    channels, compression, window = None, None, None
    while True:
        name, pos = _cstr(buf, pos, path)
        if not name:
            break
        _kind, pos = _cstr(buf, pos, path)
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        value = buf[pos : pos + size]
        pos += size
        if name == "channels":
            channels, p = [], 0
            while value[p] != 0:
                ch, p = _cstr(value, p, path)
                ptype, _linear, xs, ys = struct.unpack_from("<iB3xii", value, p)
                p += 16
                if (xs, ys) != (1, 1):
                    raise ExrError(f"{path}: channel {ch} is subsampled; expected full resolution")
                channels.append((ch, _DTYPES[ptype]))
        elif name == "compression":
            compression = value[0]
        elif name == "dataWindow":
            window = struct.unpack_from("<iiii", value)
    if channels is None or window is None:
        raise ExrError(f"{path}: header without channels or dataWindow")
    if compression != 0:
        raise ExrError(f"{path}: compression {compression}; expected none (the engine writes uncompressed frames)")
    x0, y0, x1, y1 = window
    w, h = x1 - x0 + 1, y1 - y0 + 1
    offsets = struct.unpack_from(f"<{h}Q", buf, pos)
    out = {ch: np.empty((h, w), np.float32) for ch, _ in channels}
    for off in offsets:
        y, size = struct.unpack_from("<ii", buf, off)
        p = off + 8
        for ch, dt in channels:
            n = w * dt.itemsize
            out[ch][y - y0] = np.frombuffer(buf, dt, w, p)
            p += n
        if p != off + 8 + size:
            raise ExrError(f"{path}: scanline {y} holds {size} bytes, expected {p - off - 8}")
    return out
