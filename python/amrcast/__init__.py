"""amrcast from Python: any yt grid dataset in, renders out as numpy arrays or files.

    import yt, amrcast
    ds = yt.load("DD0046/DD0046")
    h = amrcast.from_yt(ds, fields=["density"], max_level=4)
    h.write_vdb("sim.vdb")                       # the file `amrcast convert` writes
    scene = amrcast.Scene("shot.toml")           # or a dict with the TOML schema
    frame = scene.render(volume=h)               # numpy float32, row 0 at the top

The package is a thin layer over the Rust library (the `amrcast` CLI's code):
see docs/python.md for the array conventions, Jupyter display and the way
from a notebook to a cluster run.
"""

import json
import math
import os
import re

import numpy as np

from ._native import AmrcastError, AmrcastWarning, Hierarchy, HierarchyBuilder, input_fields
from ._native import Scene as _NativeScene
from ._native import display as _display
from ._native import png as _png

__all__ = ["AmrcastError", "AmrcastWarning", "Frame", "Hierarchy", "Scene", "display", "from_yt", "load"]

#: yt's grid frontends, named in refusals.
GRID_FRONTENDS = (
    "Enzo, Enzo-E, FLASH, Athena, Athena++, AMReX/BoxLib (incl. Castro, MAESTRO, Nyx, WarpX), "
    "Chombo, GDF, and stream grids (yt.load_uniform_grid, yt.load_amr_grids)"
)


def load(input, fields=None, max_level=None):
    """Reads `input` with amrcast's native readers (what `amrcast convert` reads):
    a GDF file, an AMReX plotfile directory, a .vdb written by amrcast, or
    "synthetic:NAME[:BASE]". Returns a Hierarchy. fields: a name or a list
    of names (default all)."""
    if isinstance(fields, str):
        fields = [fields]
    return Hierarchy.load(os.fspath(input), fields=fields, max_level=max_level)


def _refuse_non_grid(ds):
    """Raises TypeError/ValueError unless `ds` is a yt dataset with a grid index."""
    try:
        from yt.data_objects.static_output import Dataset
    except ImportError as e:  # pragma: no cover - yt is the point of from_yt
        raise ImportError("amrcast.from_yt needs yt (pip install yt)") from e
    if not isinstance(ds, Dataset):
        what = f"{type(ds).__module__}.{type(ds).__name__}"
        hint = ""
        if hasattr(ds, "ds") and isinstance(getattr(ds, "ds", None), Dataset):
            hint = (
                " (a yt data object: pass its dataset, obj.ds, and choose what to read "
                "with fields= and max_level=)"
            )
        raise TypeError(
            f"amrcast.from_yt: expected a yt dataset (what yt.load returns), got {what}{hint}; "
            f"supported: yt's grid frontends: {GRID_FRONTENDS}"
        )
    from yt.geometry.grid_geometry_handler import GridIndex

    index = ds.index
    if not isinstance(index, GridIndex):
        kind = type(index).__name__
        if "Particle" in kind:
            what = "a particle dataset"
        elif "Oct" in kind:
            what = "an octree dataset"
        else:
            what = f"a dataset with a {kind}"
        raise ValueError(
            f"amrcast.from_yt: {ds} is {what} (yt frontend {ds.dataset_type!r}, index {kind}), "
            f"not a grid hierarchy. Supported: yt's grid frontends: {GRID_FRONTENDS}. "
            "To render particles or octree data, deposit or sample them on a grid first "
            "(ds.arbitrary_grid or ds.covering_grid, then yt.load_uniform_grid)"
        )
    if ds.geometry != "cartesian":
        raise ValueError(
            f"amrcast.from_yt: {ds} has {ds.geometry} geometry; amrcast renders Cartesian grids only"
        )


def _pick_fields(ds, fields):
    """The (yt field, name) pairs to read: on-disk mesh fields by default."""
    ptypes = set(getattr(ds, "particle_types", ())) | {"all", "io", "nbody"}
    on_disk = [f for f in ds.field_list if f[0] not in ptypes]
    if fields is None:
        return [(f, f[1]) for f in on_disk]
    if isinstance(fields, (str, tuple)) or _field_tuple(fields):
        fields = [fields]
    ftypes = {f[0] for f in ds.field_list} | {f[0] for f in ds.derived_field_list}
    picked = []
    for want in fields:
        # A yt field object (ds.fields.gas.density, a DerivedField) by its name.
        want = _field_tuple(want) or want
        if isinstance(want, tuple):
            _refuse_particle_field(ds, want)
            if want not in ds.field_list and want not in ds.derived_field_list:
                names = {f[1] for f in on_disk}
                hint = ""
                if all(isinstance(w, str) and w in names for w in want):
                    # ("density", "temperature") read as one yt field tuple.
                    hint = f"; a tuple is one yt field (type, name): to read several, pass a list: fields={list(want)!r}"
                raise ValueError(
                    f"amrcast.from_yt: {ds} has no field {want!r} (available on disk: "
                    f"{', '.join(map(repr, on_disk)) or 'none'}){hint}"
                )
            picked.append((want, want[1]))
            continue
        match = [f for f in on_disk if f[1] == want]
        if not match and ("gas", want) in ds.derived_field_list:
            match = [("gas", want)]
        if not match:
            particle = [f for f in ds.field_list if f[0] in ptypes and f[1] == want]
            if particle:
                _refuse_particle_field(ds, particle[0])
            names = sorted({f[1] for f in on_disk})
            hint = ""
            if want in ftypes:
                # fields=["gas", "density"]: one yt field split into two names.
                rest = [w for w in fields if isinstance(w, str) and w != want]
                name = rest[0] if rest else "density"
                hint = (
                    f'; "{want}" is a field type: a yt field is a tuple (type, name), '
                    f"as in fields=[({want!r}, {name!r})]"
                )
            raise ValueError(
                f"amrcast.from_yt: {ds} has no field \"{want}\" (available: {', '.join(names) or 'none'}){hint}"
            )
        _refuse_particle_field(ds, match[0])
        picked.append((match[0], want))
    names = [name for _, name in picked]
    for name in names:
        if names.count(name) > 1:
            both = [f for f, n in picked if n == name]
            raise ValueError(
                f"amrcast.from_yt: fields {both[0]!r} and {both[1]!r} would both be named \"{name}\" in the "
                "hierarchy; pick one (field names must be unique)"
            )
    return picked


def _field_tuple(f):
    """The (type, name) tuple of a yt field object (anything whose `.name`
    is such a tuple: ds.fields.gas.density), else None."""
    name = getattr(f, "name", None)
    if isinstance(name, tuple) and len(name) == 2 and all(isinstance(x, str) for x in name):
        return name
    return None


def _refuse_particle_field(ds, f):
    """Raises ValueError when yt field `f` holds one value per particle."""
    try:
        sampling = ds.field_info[f].sampling_type
    except Exception:
        return
    if sampling != "particle":
        return
    ptype = f[0] if f[0] in getattr(ds, "particle_types", ()) else "all"
    deposit = [d for d in ds.derived_field_list if d[0] == "deposit" and d[1].startswith(f"{ptype}_")]
    cic = ("deposit", f"{ptype}_cic")
    suggest = cic if cic in deposit or not deposit else deposit[0]
    others = ", ".join(repr(d) for d in deposit[:6])
    raise ValueError(
        f"amrcast.from_yt: {f!r} is a particle field (sampling_type \"particle\": one value per particle, "
        f"not per cell); amrcast renders mesh fields: read a field deposited on the grid instead, "
        f"such as fields=[{suggest!r}]" + (f" (yt's deposit fields of {ptype!r}: {others})" if others else "")
    )


def _length_unit(ds):
    try:
        q = ds.length_unit
        value, units = float(q.d), str(q.units)
    except Exception:
        return "code_length"
    return units if value == 1.0 else f"{value!r}*{units}"


def _units_of(ds, f, grid):
    """The units of field `f` as yt gives its values: the field's declared
    units, or (declared "auto", as derived fields may be) those of its
    values on `grid`."""
    try:
        u = ds.field_info[f].units
    except Exception:
        u = None
    if u is None or str(u) in ("", "auto", "None"):
        try:
            return str(grid[f].units)
        except Exception:
            return ""
    return str(u)


def from_yt(ds, fields=None, max_level=None):
    """Builds a Hierarchy from a yt grid dataset (`ds.index.grids`).

    fields: names ("density") or yt field tuples (("gas", "density")); default
    every on-disk mesh field. max_level: the finest level to read (default all).
    Only the asked fields and levels are read; each grid's data is released
    from yt's cache once copied (float64 -> float32, rounded to nearest).
    Refuses particle-only and octree datasets and non-datasets with a message
    saying what is supported.
    """
    _refuse_non_grid(ds)
    picked = _pick_fields(ds, fields)
    if not picked:
        raise ValueError(f"amrcast.from_yt: {ds} has no mesh fields to read")
    grids = [g for g in ds.index.grids if max_level is None or g.Level <= max_level]
    if not grids:
        raise ValueError(f"amrcast.from_yt: {ds} has no grids up to level {max_level}")
    nlev = max(int(g.Level) for g in grids) + 1
    left = np.asarray(ds.domain_left_edge.to("code_length").d, dtype=np.float64)
    right = np.asarray(ds.domain_right_edge.to("code_length").d, dtype=np.float64)
    dims0 = [int(v) for v in ds.domain_dimensions]
    # Each level's index-space size from its cell size, so per-level ratios
    # (AMReX) come out right; level 0 is the domain's.
    level_dims = [None] * nlev
    level_dims[0] = dims0
    for g in grids:
        lv = int(g.Level)
        if level_dims[lv] is None:
            dds = np.asarray(g.dds.to("code_length").d, dtype=np.float64)
            level_dims[lv] = [int(round(v)) for v in (right - left) / dds]
    ratios = [1]
    for lv in range(1, nlev):
        if level_dims[lv] is None:
            raise ValueError(f"amrcast.from_yt: {ds} has no grid on level {lv} but has finer ones")
        r = {level_dims[lv][a] // level_dims[lv - 1][a] for a in range(3) if dims0[a] > 1}
        exact = all(level_dims[lv][a] % level_dims[lv - 1][a] == 0 for a in range(3))
        if len(r) != 1 or not exact:
            raise ValueError(
                f"amrcast.from_yt: {ds} level {lv} refines level {lv - 1} by "
                f"{level_dims[lv]} / {level_dims[lv - 1]} cells; amrcast needs one integer ratio on every axis"
            )
        ratios.append(r.pop())
    units = [_units_of(ds, f, grids[0]) for f, _ in picked]
    b = HierarchyBuilder(
        [float(v) for v in left],
        [float(v) for v in right],
        dims0,
        ratios,
        [(name, u) for (_, name), u in zip(picked, units)],
        _length_unit(ds),
        f"yt:{ds.dataset_type}",
    )
    # A 1D or 2D dataset (one root cell along an axis): yt does not refine
    # the flat axis, amrcast refines every axis, so a grid on level lv is
    # repeated to its level's thickness there (the field is constant
    # across the flat axis: a slab one root cell thick, as yt draws it).
    flat = [a for a in range(3) if dims0[a] == 1]
    for g in sorted(grids, key=lambda g: int(g.Level)):  # stable: yt's order within a level
        lv = int(g.Level)
        lo = [int(v) for v in g.get_global_startindex()]
        dims = [int(v) for v in g.ActiveDimensions]
        arrays = [np.asarray(g[f]) for f, _ in picked]
        thick = int(np.prod(ratios[1 : lv + 1]))
        for a in flat:
            if thick > 1 and dims[a] == 1:
                arrays = [np.repeat(x, thick, axis=a) for x in arrays]
                lo[a], dims[a] = 0, thick
        b.add(lv, lo, dims, arrays)
        del arrays
        g.clear_data()
    return b.finish()


def display(rgba, scale=1.0, exposure=0.0):
    """The display transform of `amrcast preview` (docs/compositing.md): RGB
    over black times `scale * 2**exposure` (scale None: 1), sRGB-encoded and
    quantised to uint8 (height, width, 3); `rgba` is (height, width, 4),
    premultiplied, any float dtype."""
    return _display(np.asarray(rgba, dtype=np.float32), 1.0 if scale is None else float(scale), float(exposure))


class Frame:
    """One rendered frame: per view ("mono", or "left" and "right"), a dict with
    "rgba" (height, width, 4) and one (height, width) array per AOV ("depth",
    "optical_depth", "transmittance"); float32, row 0 at the top, RGB
    premultiplied by alpha, scene-linear, exactly the pixels of the EXR the
    CLI writes for this frame (before half-float rounding for pixel = "half")."""

    def __init__(self, d):
        self.views = d["views"]
        #: The normalisation scale the EXR header records (sequence
        #: normalisation: the sidecar's or the pre-pass's, as `amrcast render`).
        self.scale = d["scale"]
        #: Whether the pixels already carry `scale` (the output's
        #: apply_normalization): display() then does not apply it again.
        self.scale_applied = d["scale_applied"]
        #: The frame statistics the EXR header records (amrcast.stats.*).
        self.stats = json.loads(d["stats"])
        self.frame = d["frame"]

    @property
    def stereo(self):
        return "left" in self.views

    @property
    def rgba(self):
        """RGBA of the only view (mono) or the left eye (stereo)."""
        return next(iter(self.views.values()))["rgba"]

    def __getitem__(self, view):
        return self.views[view]

    def display(self, view=None, exposure=0.0):
        """uint8 (height, width, 3) sRGB of a view through the preview display
        transform (times the recorded normalisation scale, unless the pixels
        carry it already): for matplotlib's imshow, and what `amrcast preview`
        shows of the frame's EXR."""
        rgba = self.rgba if view is None else self.views[view]["rgba"]
        scale = 1.0 if self.scale_applied else self.scale
        return display(rgba, scale, exposure)

    def _repr_png_(self):
        """PNG bytes of display() (the default view, no exposure): Jupyter
        shows a cell ending in a Frame as the picture."""
        return _png(self.display())

    def __repr__(self):
        h, w, _ = self.rgba.shape
        return f"<amrcast.Frame {self.frame}: {', '.join(self.views)} {w}x{h}>"


def _dict_key_at(text, name, message):
    """The key path (`camera.main.resolution`, list items as `[k]`) of the
    line `message` points at ("NAME: line N, column C") in `text`, the
    indent=1 JSON a dict scene named `name` is parsed as; None without such
    a position (an error about another file keeps its own)."""
    m = re.search(re.escape(name) + r": line (\d+), column \d+", message)
    lines = text.split("\n")
    if not m or not 1 <= int(m.group(1)) <= len(lines):
        return None
    k = int(m.group(1)) - 1

    def indent(line):
        return len(line) - len(line.lstrip(" "))

    if lines[k].strip().startswith(("]", "}")):
        # A closing bracket: the value it closes.
        opens = (j for j in range(k - 1, -1, -1) if indent(lines[j]) == indent(lines[k]) and lines[j].rstrip().endswith(("[", "{")))
        k = next(opens, k)
    path = []
    while True:
        level = indent(lines[k])
        parent = next((j for j in range(k - 1, -1, -1) if indent(lines[j]) < level), None)
        key = re.match(r'\s*"((?:[^"\\]|\\.)*)":', lines[k])
        if key:
            path.append(key.group(1))
        elif parent is not None and lines[parent].rstrip().endswith("["):
            items = sum(1 for x in lines[parent + 1 : k] if indent(x) == level and not x.strip().startswith(("]", "}")))
            path.append(f"[{items}]")
        if parent is None or indent(lines[parent]) == 0:
            break
        k = parent
    return ".".join(reversed(path)).replace(".[", "[") or None


def _scene_value(v):
    """A dict scene's value that JSON lacks: numpy arrays and scalars (and
    unyt arrays such as ds.domain_center, in their own units) as numbers,
    paths as strings."""
    if hasattr(v, "tolist"):
        return v.tolist()
    try:
        return os.fspath(v)
    except TypeError:
        raise TypeError(
            f"amrcast.Scene: a scene value {v!r} of type {type(v).__name__} is none of numbers, strings, "
            "lists, dicts, numpy arrays or paths"
        ) from None


def _scene_plain(v, path=""):
    """A dict scene as JSON's types (see _scene_value); a NaN or infinite
    number (a computed focus gone wrong) is a ValueError naming its key path
    (`camera.main.focus[0]`): JSON has no such numbers, and the parser's
    message would point at a line of JSON the user never saw."""
    if isinstance(v, dict):
        return {k: _scene_plain(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_scene_plain(x, f"{path}[{i}]") for i, x in enumerate(v)]
    if v is None or isinstance(v, (str, bool, int)):
        return v
    if isinstance(v, float):
        if not math.isfinite(v):
            what = "NaN" if math.isnan(v) else ("inf" if v > 0 else "-inf")
            raise ValueError(f"amrcast.Scene: {path or 'the scene'} is {what}; expected a finite number")
        return float(v)
    return _scene_plain(_scene_value(v), path)


class Scene:
    """A scene with the schema of `amrcast render` (docs/scenes.md), from a
    TOML or JSON file, a USD stage (docs/usd.md) or from a dict of the TOML shape (relative paths in a
    dict resolve from base_dir, default the working directory when the Scene is made). Validation
    and messages are the CLI's; errors raise AmrcastError. render_settings
    names a USD stage's RenderSettings prim to render (`--render-settings`;
    default the stage's renderSettingsPrimPath)."""

    def __init__(self, source, base_dir=None, render_settings=None):
        if isinstance(source, dict):
            text = json.dumps(_scene_plain(source), indent=1, allow_nan=False)
            # Anchored now: a later os.chdir (as notebooks do) must not move
            # the scene's relative paths.
            base = os.path.abspath(os.fspath(base_dir)) if base_dir else os.getcwd()
            path = os.path.join(base, "<scene dict>.json")
            try:
                self._s = _NativeScene.parse(text, path)
            except AmrcastError as e:
                # The position is in JSON the user never saw: say which key.
                where = _dict_key_at(text, path, str(e))
                if where is None:
                    raise
                raise AmrcastError(f"{e} (at {where} of the scene dict)") from None
        elif isinstance(source, _NativeScene):
            self._s = source
        else:
            self._s = _NativeScene.load(os.path.abspath(os.fspath(source)), render_settings)
            return
        if render_settings is not None:
            raise ValueError("render_settings applies to a USD stage file, not to a dict or a loaded scene")

    @property
    def path(self):
        return self._s.path

    @property
    def outputs(self):
        """The camera of each [[output]], in order."""
        return self._s.outputs

    def frames(self, output=0):
        return self._s.frames(output)

    def render(self, output=0, frame=None, volume=None):
        """Renders one frame of output `output` (default its first frame) into
        a Frame; volume (a Hierarchy, e.g. from from_yt) replaces the scene's
        [volume] file. The GIL is released; Ctrl-C raises KeyboardInterrupt."""
        return Frame(self._s.render_frame(output, frame, volume))

    def render_sequence(self, frames=None, shard=None, force=False, memory=None, quiet=True, volume=None):
        """Writes every output's frames as `amrcast render` does (same files,
        resume, sidecars). frames: "A-B", "N", an int N or a pair (A, B)
        (inclusive); shard: (i, n); memory: "512M" or a number of bytes.
        Returns (rendered paths, skipped paths). Ctrl-C raises KeyboardInterrupt
        after the frame in progress is discarded (complete frames are kept)."""
        if isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
            frames = str(int(frames))
        elif isinstance(frames, (tuple, list)) and len(frames) == 2:
            frames = f"{int(frames[0])}-{int(frames[1])}"
        if isinstance(memory, (int, np.integer)) and not isinstance(memory, bool):
            memory = str(int(memory))
        return self._s.render_sequence(frames, shard, force, memory, quiet, volume)

    def __repr__(self):
        return f"<amrcast.Scene {self.path}>"
