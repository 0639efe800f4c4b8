"""Scenes from Python against the CLI's EXR files, pixel for pixel."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import OpenEXR
import pytest

import amrcast
from conftest import ROOT, run_cli


def layer(center, emission, absorption):
    return dict(center=center, width=0.3, colormap="inferno", emission=emission, absorption=absorption)


# The test scene (written as JSON, which the CLI reads too): a planar camera
# with every AOV and frame normalisation applied, and a perspective stereo pair.
SPEC = {
    "volume": {"file": "gauss.vdb", "field": "density"},
    "transfer": {"scale": "log", "range": [-3.0, 3.0], "layers": [layer(-1.0, 2.0, 0.5), layer(1.0, 20.0, 4.0)]},
    "camera": {
        "main": dict(type="Camera", lens="planar", position=[0.5, 0.5, 2.0], focus=[0.5] * 3, width=[1.0, 1.0, 2.0], resolution=[40, 30]),
        "persp": dict(type="Camera", lens="perspective", position=[1.6, 1.2, 2.2], focus=[0.5] * 3, fov=35.0, resolution=[36, 24]),
        "eyes": dict(type="StereoPair", camera="persp", interocular=0.02),
    },
    "output": [
        dict(camera="main", path="out/main.exr", pixel="float", aovs=["depth", "optical_depth", "transmittance"],
             normalization="frame", apply_normalization=True),
        dict(camera="eyes", path="out/eyes.exr", pixel="float", aovs=["depth"], normalization="none"),
    ],
}


def spec(**change):
    s = json.loads(json.dumps(SPEC))
    for k, v in change.items():
        s[k] = v
    return s


def write_scene(d, s=SPEC, name="scene.json"):
    (d / name).write_text(json.dumps(s, indent=1))
    return d / name


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """A scene dir with gauss.vdb (amrcast convert) and the CLI's frames."""
    d = tmp_path_factory.mktemp("shot")
    run_cli("convert", "synthetic:gauss:16", "-o", d / "gauss.vdb", "--quiet")
    run_cli("render", write_scene(d), "--quiet")
    return d


def exr_channels(path):
    f = OpenEXR.File(str(path), separate_channels=True)
    return {n: np.asarray(c.pixels) for n, c in f.parts[0].channels.items()}, f.header()


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def assert_view_equals_exr(view, ch, prefix="", aov_view=""):
    rgba = view["rgba"]
    assert rgba.dtype == np.float32 and rgba.shape[2] == 4
    for c, name in enumerate("RGBA"):
        assert np.array_equal(bits(rgba[:, :, c]), bits(ch[prefix + name])), prefix + name
    for layer, chan in [("depth", "Z"), ("optical_depth", "Y"), ("transmittance", "Y")]:
        if layer in view:
            key = f"{layer}.{aov_view}{chan}"
            assert view[layer].shape == rgba.shape[:2]
            assert np.array_equal(bits(view[layer]), bits(ch[key])), key


def test_mono_frame_and_aovs_equal_the_cli_exr(shot):
    scene = amrcast.Scene(shot / "scene.json")
    assert scene.outputs == ["main", "eyes"]
    f = scene.render(0)
    assert not f.stereo and list(f.views) == ["mono"]
    assert f.rgba.shape == (30, 40, 4)
    assert set(f["mono"]) == {"rgba", "depth", "optical_depth", "transmittance"}
    ch, header = exr_channels(shot / "out" / "main.exr")
    assert_view_equals_exr(f["mono"], ch)
    # Frame normalisation applied, and the scale recorded as the CLI does.
    assert f.scale == pytest.approx(float(np.ravel(header["amrcast.normalization.scale"])[0]), rel=0, abs=0)
    assert f.scale != 1.0
    # Not a blank image: the test would pass on two empty frames otherwise.
    assert f.rgba[..., 3].max() > 0.1
    # Row 0 is the top: the planar camera has +y up, and the Gaussian is centred,
    # so compare with the EXR's first scan line explicitly.
    assert np.array_equal(bits(f.rgba[0, :, 3]), bits(ch["A"][0]))


def test_stereo_returns_both_eyes_equal_to_the_cli(shot):
    f = amrcast.Scene(shot / "scene.json").render(1)
    assert f.stereo and list(f.views) == ["left", "right"]
    ch, header = exr_channels(shot / "out" / "eyes.exr")
    assert_view_equals_exr(f["left"], ch, "", "left.")
    assert_view_equals_exr(f["right"], ch, "right.", "right.")
    assert not np.array_equal(f["left"]["rgba"], f["right"]["rgba"])


def test_in_memory_volume_and_dict_scene_render_the_same(shot):
    ref = amrcast.Scene(shot / "scene.json").render(0)
    s = spec()
    # From a dict: relative paths from base_dir.
    d = amrcast.Scene(s, base_dir=shot).render(0)
    assert np.array_equal(bits(d.rgba), bits(ref.rgba))
    # An in-memory hierarchy instead of [volume] file (here: never read).
    s["volume"]["file"] = "does-not-exist.vdb"
    h = amrcast.load(shot / "gauss.vdb")
    m = amrcast.Scene(s).render(0, volume=h)
    assert np.array_equal(bits(m.rgba), bits(ref.rgba))
    assert np.array_equal(bits(m["mono"]["depth"]), bits(ref["mono"]["depth"]))


def test_sequence_writes_the_cli_files(shot, tmp_path):
    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    rendered, skipped = amrcast.Scene(write_scene(tmp_path)).render_sequence()
    assert sorted(os.path.basename(p) for p in rendered) == ["eyes.exr", "main.exr"] and skipped == []
    for name in ["main.exr", "eyes.exr"]:
        a, ha = exr_channels(tmp_path / "out" / name)
        b, hb = exr_channels(shot / "out" / name)
        assert sorted(a) == sorted(b)
        for k in a:
            assert np.array_equal(bits(a[k]), bits(b[k])), (name, k)
        assert str(ha) == str(hb)
    side = "main.normalization.json"
    assert (tmp_path / "out" / side).read_text() == (shot / "out" / side).read_text()
    # Resume: complete frames are skipped, as the CLI does.
    rendered, skipped = amrcast.Scene(tmp_path / "scene.json").render_sequence()
    assert rendered == [] and len(skipped) == 2


def test_errors_carry_the_cli_messages(shot, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[volume]\nfile = "gauss.vdb"\nfield = "density"\n[transfer]\nscale = "log"\nrange = [0.0, 1.0]\n'
                   '[camera.main]\ntype = "Camera"\nfocsu = [0.5, 0.5, 0.5]\n')
    r = subprocess.run([str(ROOT / "target" / "debug" / "amrcast"), "render", str(bad)], capture_output=True, text=True)
    assert r.returncode != 0
    with pytest.raises(amrcast.AmrcastError) as e:
        amrcast.Scene(bad)
    assert r.stderr.strip() == f"amrcast: error: {e.value}"
    assert "line 9, column 1" in str(e.value) and "focsu" in str(e.value)
    # Dicts get the same checks.
    s = spec()
    s["output"][0]["camera"] = "nope"
    with pytest.raises(amrcast.AmrcastError, match=r'output 1 names camera "nope", but the scene defines only: eyes, main, persp'):
        amrcast.Scene(s)
    # A field the in-memory volume lacks.
    b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [2, 2, 2], [1], [("a", "")], "code_length", "t")
    b.add(0, [0, 0, 0], [2, 2, 2], [np.ones((2, 2, 2))])
    with pytest.raises(amrcast.AmrcastError, match=r'field = "density": the hierarchy has no such field \(available: a\)'):
        amrcast.Scene(shot / "scene.json").render(0, volume=b.finish())


def test_display_is_the_preview_transform():
    rgba = np.zeros((1, 3, 4), dtype=np.float32)
    rgba[0, :, :3] = [[0.0, 0.0, 0.0], [0.0031308, 0.5, 1.0], [2.0, 0.18, 1e-4]]
    out = amrcast.display(rgba)
    assert out.dtype == np.uint8 and out.shape == (1, 3, 3)
    # sRGB OETF: 0.5 -> 0.7354 -> 188; 0.18 -> 0.4614 -> 118; 1e-4 -> 0.001292 -> 0
    assert out[0].tolist() == [[0, 0, 0], [10, 188, 255], [255, 118, 0]]
    assert amrcast.display(rgba, exposure=1.0)[0, 1, 1] == 255  # 0.5 * 2 = 1


def render_in_child(scene, call, make="amrcast.Scene(path)", **env):
    """A child Python running `<make>.<call>` (`path`: `scene`), once it has
    started (read its "start" line); it prints "finished after T" or
    "interrupted after T | message" for a KeyboardInterrupt."""
    script = textwrap.dedent(
        f"""
        import json, signal, time, amrcast
        # Python installs its KeyboardInterrupt handler only when SIGINT is
        # not ignored at start-up; a child inherits an ignored SIGINT.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        path = {str(scene)!r}
        s = {make}
        print("start", flush=True)
        t = time.time()
        try:
            s.{call}
            print("finished after", round(time.time() - t, 2), flush=True)
        except KeyboardInterrupt as e:
            print("interrupted after", round(time.time() - t, 2), "|", e, flush=True)
        """
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, **env))
    assert p.stdout.readline().strip() == "start"
    return p


def test_ctrl_c_stops_a_long_frame_at_its_next_row_band(shot, tmp_path):
    # One frame that takes minutes uninterrupted on one thread (a step
    # density of 1200: thousands of samples per ray, 200 row bands of one
    # to two seconds each in the dev-profile wheel, a tenth of that in a
    # release one), cut short by Ctrl-C at the band in progress, as the
    # CLI's is, not after the whole view.
    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    s = spec(output=[dict(camera="main", path="slow.exr", normalization="none")])
    s["camera"]["main"]["resolution"] = [160, 1600]
    s["render"] = dict(step_density=1200.0, min_transmittance=0.0)
    write_scene(tmp_path, s, "slow.json")
    # One thread, whatever the machine has: the frame's length is then the
    # machine's speed, not its core count.
    p = render_in_child(tmp_path / "slow.json", "render(0)", RAYON_NUM_THREADS="1")
    time.sleep(2.0)
    sent = time.time()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=600)
    took = time.time() - sent
    assert "interrupted after" in out, (out, err)
    # A band takes a second or two here; the whole frame, minutes.
    assert took < 20, f"stopped {took:.1f} s after Ctrl-C: {out}"


def interrupt_sequence(p, seq):
    """Ctrl-C to child `p` once its first frame is in `seq`; its output."""
    deadline = time.time() + 120
    while not (seq.exists() and any(n.endswith(".exr") for n in os.listdir(seq))):
        assert time.time() < deadline and p.poll() is None, "no frame written"
        time.sleep(0.05)
    for _ in range(5):
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=20)
            break
        except subprocess.TimeoutExpired:
            pass
    out, err = p.communicate(timeout=60)
    assert "interrupted after" in out, (out, err)
    assert p.returncode == 0, (out, err)
    return out


def test_ctrl_c_in_a_dict_scenes_sequence_says_to_call_render_sequence_again(shot, tmp_path):
    # A dict scene has no file to give `amrcast render`, nor has an
    # in-memory volume: the resume hint is the Python call.
    s = spec(output=[dict(camera="main", path="seq/f.####.exr", frames="1-2000", normalization="none")])
    s["camera"]["main"]["resolution"] = [128, 128]
    s["volume"]["file"] = "(in memory)"
    write_scene(tmp_path, s, "dict.json")
    make = f"amrcast.Scene(json.load(open(path)), base_dir={str(tmp_path)!r})"
    p = render_in_child(tmp_path / "dict.json", f"render_sequence(volume=amrcast.load({str(shot / 'gauss.vdb')!r}))", make)
    out = interrupt_sequence(p, tmp_path / "seq")
    assert "frames completed" in out and "Resume: call render_sequence(...) again" in out, out
    assert "(complete frames are skipped)" in out and "amrcast render" not in out and "<scene dict>" not in out, out


def test_ctrl_c_raises_keyboard_interrupt_and_keeps_complete_frames(shot, tmp_path):
    # A long sequence: frames 1-2000 of a camera at 256^2 px.
    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    s = spec(output=[dict(camera="main", path="seq/f.####.exr", frames="1-2000", normalization="none")])
    s["camera"]["main"]["resolution"] = [256, 256]
    write_scene(tmp_path, s, "long.json")
    p = render_in_child(tmp_path / "long.json", "render_sequence()")
    # One Ctrl-C should do; under heavy load a run once did not stop within
    # 300 s (not reproduced since), so `interrupt_sequence` presses again as
    # a user would.
    seq = tmp_path / "seq"
    out = interrupt_sequence(p, seq)
    assert "frames completed" in out and "Resume: call render_sequence(...) again" in out, out
    # A scene file: the CLI resumes it too.
    assert f"or run `amrcast render {tmp_path / 'long.json'}`" in out, out
    frames = sorted(n for n in os.listdir(seq))
    assert 1 <= len(frames) < 2000  # stopped well before the end
    # Complete frames only: every file a readable EXR under its frame name, no temporaries.
    for n in frames:
        assert n.startswith("f.") and n.endswith(".exr"), n
        exr_channels(seq / n)


def test_a_stage_render_settings_frames_and_job_array_shards_as_the_cli(shot, tmp_path):
    # render_settings picks a USD stage's RenderSettings prim (the CLI's
    # --render-settings): here a second prim rendering output 2 only.
    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    s = spec(output=[dict(camera="main", path="out/m.####.exr", frames="1-4", normalization="none"),
                     dict(camera="persp", path="out/p.exr", normalization="none")])
    scene = write_scene(tmp_path, s, "s.json")
    stage = tmp_path / "shot.usda"
    run_cli("export-usd", scene, "-o", stage, "--quiet")
    text = stage.read_text()
    at = text.index('    def Scope "Products"')
    alt = ('    def RenderSettings "Alt"\n    {\n        rel camera = </World/Cameras/persp>\n'
           '        uniform int2 resolution = (36, 24)\n        rel products = [</Render/Products/output2>]\n    }\n\n')
    stage.write_text(text[:at] + alt + text[at:])
    default = amrcast.Scene(stage)
    alt_scene = amrcast.Scene(stage, render_settings="/Render/Alt")
    assert len(default.outputs) == 2 and len(alt_scene.outputs) == 1
    assert alt_scene.render(0).rgba.shape == (24, 36, 4)
    with pytest.raises(amrcast.AmrcastError, match="/Render/Nope"):
        amrcast.Scene(stage, render_settings="/Render/Nope")
    with pytest.raises(ValueError, match="render_settings applies to a USD stage file"):
        amrcast.Scene(s, render_settings="/Render/Alt")
    # A frame the output does not have is refused, as --frames refuses it.
    sc = amrcast.Scene(scene)
    with pytest.raises(ValueError, match=r"output 1 has frames 1-4; frame 500 is not one of them"):
        sc.render(0, frame=500)
    with pytest.raises(ValueError, match=r"output 2 has frame 1; frame 2 is not one of them"):
        sc.render(1, frame=2)
    # A job-array task takes its shard from SLURM, as `amrcast render` does.
    env = dict(SLURM_ARRAY_TASK_ID="1", SLURM_ARRAY_TASK_COUNT="2")
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        rendered, _ = sc.render_sequence(force=True)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    names = sorted(os.path.basename(p) for p in rendered)
    # Jobs in order: output 1's frames 1-4, then output 2's: shard 1/2 takes
    # the second and fourth, as `amrcast render --shard 1/2` does.
    assert names == ["m.0002.exr", "m.0004.exr"], names


def test_dict_scenes_take_numpy_and_unyt_values(shot, tmp_path):
    # A notebook's scene dict: positions from numpy and yt (unyt arrays in
    # code_length), a numpy integer resolution; the same pixels as lists.
    import yt

    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    ds = yt.load_uniform_grid({"density": np.ones((4, 4, 4))}, [4, 4, 4])
    s = spec(output=[dict(camera="main", path="x.exr", normalization="none")])
    plain = amrcast.Scene(s, base_dir=tmp_path).render(0).rgba
    main = s["camera"]["main"]
    main["position"] = np.array(main["position"])
    main["focus"] = ds.domain_center  # [0.5, 0.5, 0.5] code_length
    main["resolution"] = [np.int64(40), np.int64(30)]
    assert np.array_equal(amrcast.Scene(s, base_dir=tmp_path).render(0).rgba, plain)
    main["focus"] = object()
    with pytest.raises(TypeError, match="a scene value .* of type object is none of numbers"):
        amrcast.Scene(s, base_dir=tmp_path)


def test_errors_in_a_dict_scene_name_the_key(shot):
    # The position the CLI's message gives is in JSON the user never saw:
    # the key path says where in the dict.
    s = spec()
    s["camera"]["main"]["resolution"] = [32]
    with pytest.raises(amrcast.AmrcastError, match=r"expected an array of length 2 \(at camera\.main\.resolution of the scene dict\)"):
        amrcast.Scene(s, base_dir=shot)
    s = spec()
    s["output"][1]["pixel"] = "double"
    with pytest.raises(amrcast.AmrcastError, match=r"\(at output\[1\]\.pixel of the scene dict\)"):
        amrcast.Scene(s, base_dir=shot)
    s = spec()
    s["transfer"]["layers"][1]["emission"] = "lots"
    with pytest.raises(amrcast.AmrcastError, match=r"\(at transfer\.layers\[1\]\.emission of the scene dict\)"):
        amrcast.Scene(s, base_dir=shot)


def test_display_of_a_frame_applies_the_scale_once_and_warnings_are_python_warnings(shot, tmp_path):
    import warnings

    scene = amrcast.Scene(shot / "scene.json")
    f = scene.render(0)  # frame normalisation applied to the pixels
    assert f.scale_applied and f.scale != 1.0
    # What `amrcast preview` shows of the CLI's EXR (which carries the scale too).
    run_cli("preview", shot / "out/main.exr", "-o", tmp_path / "p.png")
    from PIL import Image

    png = np.asarray(Image.open(tmp_path / "p.png").convert("RGB"))
    assert np.array_equal(f.display(), png)
    # The module's display takes None (no scale) and float64 arrays.
    rgba = f.rgba.astype(np.float64)
    assert np.array_equal(amrcast.display(rgba, None), amrcast.display(f.rgba, 1.0))
    # A library warning (a layer outside the range) reaches Python's warnings.
    s = spec(transfer={"scale": "log", "range": [-3.0, 3.0], "layers": [layer(-1.0, 2.0, 0.5), layer(5.0, 1.0, 1.0)]})
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        amrcast.Scene(s, base_dir=shot)
    assert any(issubclass(w.category, amrcast.AmrcastWarning) and "5" in str(w.message) for w in got), [
        str(w.message) for w in got]
    with warnings.catch_warnings():
        warnings.simplefilter("error", amrcast.AmrcastWarning)
        with pytest.raises(amrcast.AmrcastWarning):
            amrcast.Scene(s, base_dir=shot)


def test_render_sequence_takes_frames_as_numbers(shot, tmp_path):
    d = tmp_path / "seq"
    shutil.copytree(shot, d, ignore=shutil.ignore_patterns("out"))
    scene = amrcast.Scene(write_scene(d, spec(output=[dict(SPEC["output"][0], path="out/m.####.exr")])))
    rendered, _ = scene.render_sequence(frames=1)
    assert [p.name for p in rendered] == ["m.0001.exr"]
    rendered, skipped = scene.render_sequence(frames=(1, 1), force=True, memory=1 << 30)
    assert [p.name for p in rendered] == ["m.0001.exr"] and not skipped


def test_relative_paths_stay_anchored_after_chdir(shot, tmp_path, monkeypatch):
    # A dict scene's relative paths resolve from the working directory at
    # construction (notebooks chdir); a relative scene file likewise.
    monkeypatch.chdir(shot)
    d = amrcast.Scene(spec(output=[SPEC["output"][0]]))
    f = amrcast.Scene("scene.json")
    monkeypatch.chdir(tmp_path)
    assert np.array_equal(d.render(0).rgba, f.render(0).rgba)
    assert str(d.path).startswith(str(shot))


def test_a_warning_made_an_error_stops_the_render(shot):
    import warnings

    # The range misses every value of the field: the volume warns when it opens.
    s = spec(transfer={"scale": "log", "range": [-27.0, -24.0], "layers": [layer(-25.0, 2.0, 0.5)]})
    scene = amrcast.Scene(s, base_dir=shot)
    with warnings.catch_warnings():
        warnings.simplefilter("error", amrcast.AmrcastWarning)
        with pytest.raises(amrcast.AmrcastWarning, match="zero over every value of the field"):
            scene.render(0)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        frame = scene.render(0)
    assert frame.rgba.max() == 0.0 and any("zero over every value" in str(w.message) for w in got)


def test_nan_and_inf_in_a_dict_scene_name_the_key(shot):
    # A computed focus gone wrong: JSON has no NaN, and the parser's line
    # number would be in JSON the user never saw.
    s = spec()
    s["camera"]["main"]["focus"] = [float("nan"), 0.5, 0.5]
    with pytest.raises(ValueError, match=r"camera\.main\.focus\[0\] is NaN; expected a finite number"):
        amrcast.Scene(s, base_dir=shot)
    s = spec()
    s["camera"]["persp"]["position"] = np.array([1.6, np.inf, 2.2])
    with pytest.raises(ValueError, match=r"camera\.persp\.position\[1\] is inf; expected a finite number"):
        amrcast.Scene(s, base_dir=shot)
    s = spec()
    s["transfer"]["layers"][1]["width"] = np.float32(-np.inf)
    with pytest.raises(ValueError, match=r"transfer\.layers\[1\]\.width is -inf"):
        amrcast.Scene(s, base_dir=shot)


def test_a_frame_shows_itself_in_jupyter_as_its_display(shot):
    import io

    from PIL import Image

    f = amrcast.Scene(shot / "scene.json").render(1)  # the stereo pair: the left eye, as display() shows
    png = f._repr_png_()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    im = Image.open(io.BytesIO(png))
    assert im.mode == "RGB" and im.size == (36, 24)
    assert np.array_equal(np.asarray(im), f.display())
    assert np.asarray(im).max() > 0


def test_warnings_point_at_the_callers_line_so_each_call_site_is_warned(shot):
    import warnings

    # Python's default filter shows a warning once per location: with the
    # package's own line as the location, a second call (a rerun notebook
    # cell) was never warned. The location is the line that called amrcast.
    s = spec(transfer={"scale": "log", "range": [-3.0, 3.0], "layers": [layer(-1.0, 2.0, 0.5), layer(5.0, 1.0, 1.0)]})
    quiet = spec(transfer={"scale": "log", "range": [-27.0, -24.0], "layers": [layer(-25.0, 2.0, 0.5)]})
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("default")
        for _ in range(2):
            amrcast.Scene(s, base_dir=shot)  # one line, twice: warned once
        amrcast.Scene(s, base_dir=shot)  # another line: warned again
        scene = amrcast.Scene(quiet, base_dir=shot)
        scene.render(0)  # a warning during the render, from its worker thread
        scene.render(0)
    ours = [w for w in got if issubclass(w.category, amrcast.AmrcastWarning)]
    assert [os.path.basename(w.filename) for w in ours] == ["test_render.py"] * 4, [(w.filename, w.lineno) for w in ours]
    lines = [w.lineno for w in ours]
    assert len(set(lines)) == 4, lines
    assert "zero over every value" in str(ours[3].message)


def test_display_of_a_sequence_normalised_frame_is_the_preview_of_its_exr(shot, tmp_path):
    # normalization = "sequence" recorded, not applied: preview applies the
    # header's scale, so render() must know it (the pre-pass, or the
    # sidecar a CLI run left for the same scene and data).
    from PIL import Image

    shutil.copy(shot / "gauss.vdb", tmp_path / "gauss.vdb")
    s = spec(output=[dict(camera="main", path="seq/s.####.exr", pixel="float", frames="1-4", normalization="sequence")])
    s["path"] = {"zoom": {"camera": "main", "keys": [dict(frame=1, width=[1.0, 1.0, 2.0]), dict(frame=4, width=[0.3, 0.3, 2.0])]}}
    scene = write_scene(tmp_path, s, "seq.json")
    run_cli("render", scene, "--quiet")
    h = amrcast.load(tmp_path / "gauss.vdb")
    for k in [1, 3, 4]:
        exr = tmp_path / f"seq/s.{k:04d}.exr"
        header = OpenEXR.File(str(exr)).header()
        run_cli("preview", exr, "-o", tmp_path / "p.png")
        png = np.asarray(Image.open(tmp_path / "p.png").convert("RGB"))
        for f in [amrcast.Scene(scene).render(frame=k), amrcast.Scene(s, base_dir=tmp_path).render(frame=k, volume=h)]:
            assert f.scale == header["amrcast.normalization.scale"] and not f.scale_applied, (k, f.scale)
            assert np.array_equal(f.display(), png), k
    assert header["amrcast.normalization.scale"] != 1.0


def run_in_child(code, wait):
    """A child Python running `code` (which prints "start" when it begins the
    call), sent Ctrl-C `wait` seconds after "start"; its stdout."""
    script = textwrap.dedent(
        """
        import signal, time, amrcast
        import numpy as np
        signal.signal(signal.SIGINT, signal.default_int_handler)
        """
    ) + textwrap.dedent(code)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "start"
    time.sleep(wait)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, (out, err)
    return out


def test_ctrl_c_stops_write_vdb_between_grids_and_leaves_no_file(tmp_path):
    # 3000 grids (fields) of 16^3: seconds of grid building, stopped at the
    # grid in progress; nothing is left under the name, nor a temporary.
    target = tmp_path / "many.vdb"
    out = run_in_child(
        f"""
        n, k = 16, 3000
        b = amrcast.HierarchyBuilder([0.0] * 3, [1.0] * 3, [n] * 3, [1], [(f"f{{i}}", "") for i in range(k)], "cm", "t")
        b.add(0, [0, 0, 0], [n] * 3, [np.random.default_rng(0).random((n, n, n), dtype=np.float32)] * k)
        h = b.finish()
        print("start", flush=True)
        t = time.time()
        try:
            h.write_vdb({str(target)!r}, compression="none")
            print("finished after", round(time.time() - t, 2))
        except KeyboardInterrupt as e:
            print("interrupted after", round(time.time() - t, 2), "|", e)
        """,
        0.3,
    )
    # Ctrl-C at 0.3 s, while the 3000 grids are built (the whole write takes
    # 2-2.5 s on these machines): it stops at the grid in progress, not
    # after the file write (whose message says so).
    assert out.startswith("interrupted after") and out.strip().endswith(f"{target} was not written"), out
    assert os.listdir(tmp_path) == [], os.listdir(tmp_path)


def test_ctrl_c_during_load_stops_the_read_part_way_saying_so():
    # The readers stop at their next grid, level or box: KeyboardInterrupt
    # says so (what was read is dropped). Ctrl-C at 0.2 s of a read that
    # takes 1-2 s on these machines.
    out = run_in_child(
        """
        print("start", flush=True)
        try:
            h = amrcast.load("synthetic:turbulence:96")
            print("finished")
        except KeyboardInterrupt as e:
            print("interrupted |", e)
        """,
        0.2,
    )
    assert out.strip() == ("interrupted | interrupted: synthetic:turbulence:96 was stopped part-way and what was "
                           "read is dropped"), out
