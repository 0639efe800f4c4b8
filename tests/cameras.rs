//! Cameras in renders, scene errors, and sequences (frames, shards, resume
//! after SIGKILL).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::camera::{Camera, Fisheye, Frame, Lens, Perspective};
use amrcast::render::integrate::Integrator;
use amrcast::render::{prepare, render};
use amrcast::scene::{Scene, Shot};
use amrcast::transfer::{TransferFunction, TransferSpec};
use common::*;

/// One bright cell in a dark 32³ box.
fn bright_point() -> (Hierarchy, [f64; 3]) {
    let c = [20i64, 9, 13];
    let centre = c.map(|v| (v as f64 + 0.5) / 32.0);
    let h = unit_cube(32, &move |p| {
        if (0..3).all(|a| (p[a] - centre[a]).abs() < 1.0 / 64.0) {
            1000.0
        } else {
            0.0
        }
    });
    (h, centre)
}

fn emission_tf() -> TransferFunction {
    let spec: TransferSpec = toml::from_str(
        "scale = \"linear\"\nrange = [0.0, 1000.0]\nmode = \"emission-only\"\n\
         points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 1000.0, emission = [1000, 1000, 1000], absorption = 0.0 }]",
    )
    .unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

/// Intensity-weighted centroid of the image, in pixel coordinates.
fn centroid(img: &amrcast::output::Image) -> [f64; 2] {
    let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
    for y in 0..img.height {
        for x in 0..img.width {
            let v = img.pixel(x, y)[0] as f64;
            sx += v * (x as f64 + 0.5);
            sy += v * (y as f64 + 0.5);
            s += v;
        }
    }
    assert!(s > 0.0, "the point is not in the image");
    [sx / s, sy / s]
}

#[test]
fn bright_point_lands_where_the_usd_pinhole_puts_it() {
    let (h, point) = bright_point();
    let vol = prepare(&h, "density", emission_tf()).unwrap();
    let position = [0.2, 0.9, 2.4];
    let up = [0.1, 1.0, 0.0];
    let forward = [0.3, -0.35, -1.0];
    let (fl, hap, vap, hoff, voff) = (30.0, 36.0, 24.0, 3.0, -2.0);
    let cam = Camera::new(
        Lens::Perspective(Perspective {
            position,
            frame: Frame::new(forward, up).unwrap(),
            focal_length: fl,
            aperture: [hap, vap],
            aperture_offset: [hoff, voff],
            clipping_range: [0.1, 100.0],
        }),
        [240, 160],
    );
    let (img, _) =
        render(&vol, &cam, &Integrator { step_density: 8.0, min_transmittance: 0.0, ..Default::default() }, false)
            .unwrap();
    // The UsdGeomCamera projection, written out independently of the lens code:
    // camera looks down -Z, +Y up; window at distance 1 is
    // x in [(-hAp/2 + hOff)/fl, (hAp/2 + hOff)/fl].
    let n = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let zc = n(forward).map(|v| -v); // camera +Z points backwards
    let xc = n(cross(up, zc));
    let yc = cross(zc, xc);
    let d = [0, 1, 2].map(|a| point[a] - position[a]);
    let (x, y, z) = (dot(d, xc), dot(d, yc), dot(d, zc));
    let (wx, wy) = (x / -z, y / -z);
    let u = (wx * fl - hoff) / hap + 0.5; // 0..1 left to right
    let v = (wy * fl - voff) / vap + 0.5; // 0..1 bottom to top
    let want = [u * 240.0, (1.0 - v) * 160.0];
    let got = centroid(&img);
    println!("bright point: rendered centroid {got:.3?}, pinhole projection {want:.3?}");
    assert!((got[0] - want[0]).abs() < 0.5 && (got[1] - want[1]).abs() < 0.5, "{got:?} vs {want:?}");
    let p = cam.project(point).unwrap();
    assert!((p[0] - want[0]).abs() < 1e-9 && (p[1] - want[1]).abs() < 1e-9);
}

#[test]
fn fisheye_is_equidistant_from_the_centre() {
    let (h, point) = bright_point();
    let vol = prepare(&h, "density", emission_tf()).unwrap();
    // Zenith along +z; the point 60° off the zenith towards +x.
    let a = 60f64.to_radians();
    let position = [point[0] - 0.3 * a.sin(), point[1], point[2] - 0.3 * a.cos()];
    let dome = Camera::new(
        Lens::Fisheye(Fisheye {
            position,
            frame: Frame::new([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap(),
            fov: std::f64::consts::PI,
        }),
        [200, 200],
    );
    let (img, _) =
        render(&vol, &dome, &Integrator { step_density: 8.0, min_transmittance: 0.0, ..Default::default() }, false)
            .unwrap();
    let c = centroid(&img);
    // right = forward × up = z × y = -x, so +x is to the left; 180° spans
    // the circle's diameter of 200 px, so 60° lies 66.7 px from the centre.
    let want = 100.0 - 200.0 * 60.0 / 180.0;
    println!("fisheye: 60° point centroid {c:.2?}, equidistant projection x = {want:.2}");
    assert!((c[1] - 100.0).abs() < 0.1 && (c[0] - want).abs() < 0.5, "{c:?}");
}

fn scene_error(text: &str) -> String {
    format!("{:#}", Scene::parse(text, Path::new("shot.toml")).unwrap_err())
}

static BASE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    common::gauss_scene(
        r#"[camera.main]
type = "Camera"
lens = "perspective"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
resolution = [32, 24]
[camera.eyes]
type = "StereoPair"
camera = "main"
interocular = 0.03
[path.zoom]
camera = "main"
keys = [{ frame = 1, position = [0.5, 0.5, 2.0] }, { frame = 6, position = [0.5, 0.5, 1.2] }]
[[output]]
camera = "eyes"
path = "out/f.####.exr"
"#,
    )
});

#[test]
fn scene_errors_name_file_line_and_problem() {
    Scene::parse(&BASE, Path::new("shot.toml")).unwrap();
    let cases = [
        (
            BASE.replace("interocular = 0.03", "interoculr = 0.03"),
            "shot.toml: line 17, column 1: unknown field `interoculr`",
        ),
        (BASE.replace("resolution = [32, 24]", "resolution = \"big\""), "shot.toml: line 13"),
        (
            BASE.replace("camera = \"main\"\ninterocular", "camera = \"mian\"\ninterocular"),
            "shot.toml: line 16, column 10: [camera.eyes]: camera = \"mian\" names no camera",
        ),
        (
            BASE.replace("[path.zoom]\ncamera = \"main\"", "[path.zoom]\ncamera = \"side\""),
            "shot.toml: line 19, column 10: [path.zoom]: camera = \"side\" names no camera",
        ),
        (
            BASE.replace("[path.zoom]\ncamera = \"main\"", "[path.zoom]\ncamera = \"eyes\""),
            "a StereoPair follows its camera's path",
        ),
        (
            BASE.replace("camera = \"eyes\"\npath", "camera = \"left\"\npath"),
            "shot.toml: line 22, column 10: output 1 names camera \"left\"",
        ),
        (
            BASE.replace("interocular = 0.03", "interocular = 0.03\nfov = 30.0"),
            "shot.toml: line 18, column 7: [camera.eyes]: fov belongs to the Camera a StereoPair names",
        ),
        (
            BASE.replace("resolution = [32, 24]", "resolution = [32, 24]\nmode = \"ods\""),
            "mode belongs to a StereoPair",
        ),
        (BASE.replace("type = \"StereoPair\"", "type = \"Stereo\""), "expected `Camera` or `StereoPair`"),
        (BASE.replace("interocular = 0.03", "mode = \"sideways\""), "line 17"),
        (BASE.replace("{ frame = 6, position", "{ frame = 0, position"), "[path.zoom]: keys[1].frame"),
        (BASE.replace("path = \"out/f.####.exr\"", "path = \"out/f.####.exr\"\nframes = \"9-3\""), "not a frame range"),
    ];
    for (text, want) in cases {
        let e = scene_error(&text);
        assert!(e.contains(want), "expected {want:?} in: {e}");
    }
    let s = Scene::parse(&BASE.replace("out/f.####.exr", "out/f.exr"), Path::new("shot.toml")).unwrap();
    let e = format!("{:#}", s.output_frames(0).unwrap_err());
    assert!(e.contains("6 frames but path \"out/f.exr\" has no ####"), "{e}");
    // An impossible camera at some frame is refused with the frame named.
    let s =
        Scene::parse(&BASE.replace("position = [0.5, 0.5, 1.2]", "position = [0.5, 0.5, 0.5]"), Path::new("shot.toml"))
            .unwrap();
    let e = format!("{:#}", s.shot("eyes", 6, ([0.0; 3], [1.0; 3])).unwrap_err());
    assert!(e.contains("[camera.main] at frame 6") && e.contains("same point"), "{e}");
    // A dome master is square: a 32 x 24 fisheye would come out as an ellipse.
    let s =
        Scene::parse(&BASE.replace("lens = \"perspective\"", "lens = \"fisheye\""), Path::new("shot.toml")).unwrap();
    let e = format!("{:#}", s.shot("main", 1, ([0.0; 3], [1.0; 3])).unwrap_err());
    assert!(e.contains("resolution = [32, 24]; a fisheye dome master is square"), "{e}");
}

/// A fisheye's tilt is degrees in (−180, 180]; anything else (400, 1e300,
/// nan) is refused with the key named instead of rendered.
#[test]
fn a_fisheye_tilt_out_of_range_is_refused_naming_the_key() {
    let text = |tilt: &str| {
        BASE.replace("lens = \"perspective\"", &format!("lens = \"fisheye\"\ntilt = {tilt}"))
            .replace("resolution = [32, 24]", "resolution = [24, 24]")
    };
    let domain = ([0.0; 3], [1.0; 3]);
    for ok in ["180.0", "-179.5", "0.0", "30.0"] {
        let s = Scene::parse(&text(ok), Path::new("shot.toml")).unwrap();
        s.shot("eyes", 6, domain).unwrap_or_else(|e| panic!("tilt = {ok}: {e:#}"));
    }
    for (bad, shown) in [("400.0", "400.0"), ("1e300", "1e300"), ("nan", "NaN"), ("-180.0", "-180.0"), ("-inf", "-inf")]
    {
        let s = Scene::parse(&text(bad), Path::new("shot.toml")).unwrap();
        let e = format!("{:#}", s.shot("main", 1, domain).unwrap_err());
        let want = format!("[camera.main] at frame 1: tilt = {shown}; expected degrees in (-180, 180]");
        assert!(e.contains(&want), "expected {want:?} in: {e}");
    }
}

/// A StereoPair key the pair's mode ignores is refused when the scene is
/// read, at its line, saying which mode uses it: zero_parallax does nothing
/// for ods nor for toe-in off a planar lens, pole_attenuation nothing but
/// for ods. The keys a mode uses are taken.
#[test]
fn stereo_keys_the_mode_ignores_are_refused_naming_the_mode_that_uses_them() {
    let pair = |lens: &str, keys: &str| {
        let square = if lens == "perspective" { "[32, 24]" } else { "[24, 24]" };
        BASE.replace("lens = \"perspective\"", &format!("lens = \"{lens}\""))
            .replace("resolution = [32, 24]", &format!("resolution = {square}"))
            .replace("interocular = 0.03", &format!("interocular = 0.03\n{keys}"))
    };
    let refused = [
        (
            pair("perspective", "mode = \"toe-in\"\nzero_parallax = 2.0"),
            "shot.toml: line 19, column 17: [camera.eyes]: zero_parallax applies to mode = \"off-axis\" and to \
             \"toe-in\" on a planar lens, not to mode = \"toe-in\": toe-in eyes on a perspective lens converge at the \
             camera's focus (move focus instead)",
        ),
        (
            pair("fisheye", "mode = \"ods\"\nzero_parallax = 2.0"),
            "line 19, column 17: [camera.eyes]: zero_parallax applies to mode = \"off-axis\" and to \"toe-in\" on a \
             planar lens, not to mode = \"ods\": ODS eyes converge at infinity",
        ),
        (
            pair("equirect", "zero_parallax = 2.0"),
            "line 18, column 17: [camera.eyes]: zero_parallax applies to mode = \"off-axis\" and to \"toe-in\" on a \
             planar lens, not to mode = \"ods\" (the default for lens = \"equirect\")",
        ),
        (
            pair("fisheye", "mode = \"toe-in\"\npole_attenuation = 2.0"),
            "line 19, column 20: [camera.eyes]: pole_attenuation applies to mode = \"ods\", not to mode = \"toe-in\"",
        ),
        (
            pair("perspective", "pole_attenuation = 2.0"),
            "line 18, column 20: [camera.eyes]: pole_attenuation applies to mode = \"ods\", not to mode = \"off-axis\" \
             (the default for lens = \"perspective\")",
        ),
        (
            pair("planar", "pole_attenuation = 2.0").replace("lens = \"planar\"\n", ""),
            "[camera.eyes]: pole_attenuation applies to mode = \"ods\", not to mode = \"toe-in\" (the default for \
             lens = \"planar\")",
        ),
    ];
    for (text, want) in refused {
        let e = scene_error(&text);
        assert!(e.contains(want), "expected {want:?} in: {e}");
    }
    let domain = ([0.0; 3], [1.0; 3]);
    for (text, remedy) in [
        (pair("perspective", "zero_parallax = 2.0"), "reduce interocular or move zero_parallax"),
        (pair("perspective", "mode = \"off-axis\"\nzero_parallax = 2.0"), "reduce interocular or move zero_parallax"),
        (pair("planar", "mode = \"toe-in\"\nzero_parallax = 2.0"), "reduce interocular or move zero_parallax"),
        (pair("perspective", "mode = \"toe-in\""), "reduce interocular or move focus (toe-in eyes converge there)"),
        (pair("fisheye", "mode = \"toe-in\""), "reduce interocular or move focus (toe-in eyes converge there)"),
        (pair("fisheye", "pole_attenuation = 2.0"), "reduce interocular"),
        (pair("equirect", "mode = \"ods\"\npole_attenuation = 0.5"), "reduce interocular"),
    ] {
        let s = Scene::parse(&text, Path::new("shot.toml")).unwrap_or_else(|e| panic!("{e:#}\n{text}"));
        // The parallax warning advises only what moves this mode's parallax.
        let Shot::Stereo { remedy: r, .. } = s.shot("eyes", 1, domain).unwrap() else { panic!("stereo") };
        assert_eq!(r, remedy, "{text}");
    }
}

/// A camera impossible partway along a path (at frame 5 the dome looks
/// along its up) is refused before any frame renders, naming the frame, the
/// camera table and the problem, and nothing is written (frames 1-4 were);
/// also when the run asks only for frames before it.
#[test]
fn an_impossible_camera_along_a_path_is_refused_before_any_frame_renders() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("u.toml");
    std::fs::write(
        &scene,
        common::gauss_scene(
            r#"[camera.dome]
type = "Camera"
lens = "fisheye"
position = [0.5, 0.5, 0.85]
focus = [0.5, 0.5, 0.5]
resolution = [16, 16]
[path.p]
camera = "dome"
interpolation = "linear"
keys = [{ frame = 1, position = [0.5, 0.5, 0.85] }, { frame = 5, position = [0.5, 0.85, 0.5] }]
[[output]]
camera = "dome"
path = "out/u.####.exr"
normalization = "none"
"#,
        ),
    )
    .unwrap();
    let s = scene.to_str().unwrap();
    for args in [vec!["render", s], vec!["render", s, "--frames", "1-2"]] {
        let o = amrcast(&args);
        let e = stderr(&o);
        let want = format!(
            "{s}: [camera.dome] at frame 5: up vector [0.0, 1.0, 0.0] is parallel to the view direction [0.0, -1.0, 0.0]"
        );
        assert!(!o.status.success() && e.contains(&want), "{args:?}: expected {want:?} in: {e}");
        // (The output directory is made, and probed, before the volume opens.)
        let out = d.path().join("out");
        let written = std::fs::read_dir(&out).map(|r| r.count()).unwrap_or(0);
        assert_eq!(written, 0, "{args:?}: nothing is written in {}: {e}", out.display());
    }
}

fn write_scene(dir: &Path, frames: usize, res: usize) -> std::path::PathBuf {
    let text = BASE
        .replace("resolution = [32, 24]", &format!("resolution = [{res}, {res}]"))
        .replace("{ frame = 6,", &format!("{{ frame = {frames},"))
        .replace("file = \"synthetic:gauss:8\"", "file = \"synthetic:gauss:16\"");
    let p = dir.join("seq.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn frame_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join("out"))
        .map(|r| r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    // The normalisation sidecar sits beside the frames.
    v.retain(|n: &String| !n.ends_with(".normalization.json"));
    v.sort();
    v
}

fn valid_exr(p: &Path) -> bool {
    amrcast::output::read_exr_rgba(p).is_ok()
}

#[test]
fn sigkill_mid_sequence_resumes_and_finishes() {
    let d = tempfile::tempdir().unwrap();
    let scene = write_scene(d.path(), 12, 96);
    let mut child = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", scene.to_str().unwrap(), "--quiet"])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !d.path().join("out/f.0002.exr").exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no frame appeared");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let after_kill: Vec<String> =
        frame_files(d.path()).into_iter().filter(|n| n.ends_with(".exr") && !n.starts_with('.')).collect();
    assert!(after_kill.len() < 12, "the run finished before the kill; make frames slower");
    for n in &after_kill {
        assert!(valid_exr(&d.path().join("out").join(n)), "{n} is not a complete EXR after SIGKILL");
    }
    let o = amrcast(&["render", scene.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names = frame_files(d.path());
    let want: Vec<String> = (1..=12).map(|f| format!("f.{f:04}.exr")).collect();
    assert_eq!(names, want, "exactly the 12 frames, no temporary files left");
    assert!(d.path().join("out/f.normalization.json").is_file());
    for n in &names {
        assert!(valid_exr(&d.path().join("out").join(n)), "{n}");
    }
    let e = stderr(&o);
    assert!(e.contains(&format!("({} already complete, skipped)", after_kill.len())), "{e}");
    println!("SIGKILL after {} of 12 frames; resume rendered the other {}", after_kill.len(), 12 - after_kill.len());
}

#[test]
fn shards_and_frame_ranges_split_the_work() {
    let d = tempfile::tempdir().unwrap();
    let scene = write_scene(d.path(), 5, 16);
    let s = scene.to_str().unwrap();
    let o = amrcast(&["render", s, "--quiet", "--shard", "1/2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(frame_files(d.path()), ["f.0002.exr", "f.0004.exr"]);
    // The other shard from the job-array environment.
    let o = Command::new(env!("CARGO_BIN_EXE_amrcast"))
        .args(["render", s, "--quiet"])
        .env("SLURM_ARRAY_TASK_ID", "0")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(frame_files(d.path()), ["f.0001.exr", "f.0002.exr", "f.0003.exr", "f.0004.exr", "f.0005.exr"]);
    let o = amrcast(&["render", s, "--shard", "2/2"]);
    assert!(!o.status.success() && stderr(&o).contains("0 <= I < N"));
    // A frame range, forced, rewrites just those.
    let before = std::fs::metadata(d.path().join("out/f.0001.exr")).unwrap().modified().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let o = amrcast(&["render", s, "--frames", "3-4", "--force"]);
    assert!(o.status.success());
    assert_eq!(std::fs::metadata(d.path().join("out/f.0001.exr")).unwrap().modified().unwrap(), before);
    // Stereo frames are single-part multi-view files.
    let meta = exr::meta::MetaData::read_from_file(d.path().join("out/f.0003.exr"), false).unwrap();
    let names: Vec<String> = meta.headers[0].channels.list.iter().map(|c| c.name.to_string()).collect();
    assert_eq!(names, ["A", "B", "G", "R", "right.A", "right.B", "right.G", "right.R"]);
}

/// One stereo frame of a sequence-normalised shot first renders the whole
/// shot small (seconds on a long one): the run says so on stderr before it
/// starts, and the summary gives its time; quiet runs and other
/// normalisations say nothing of it.
#[test]
fn the_normalisation_prepass_is_announced() {
    let d = tempfile::tempdir().unwrap();
    let scene = write_scene(d.path(), 6, 16);
    let s = scene.to_str().unwrap();
    let o = amrcast(&["render", s, "--frames", "2"]);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    let lines: Vec<&str> = e.lines().collect();
    assert!(
        lines[0]
            .starts_with("output 1 (camera \"eyes\"): normalization = \"sequence\": a pre-pass renders all 6 frames")
            && lines[0].contains("at 16x16 pixels, both eyes,"),
        "the first line announces the pre-pass:\n{e}"
    );
    assert!(lines[1].starts_with("wrote ") && lines[1].contains("normalisation pre-pass "), "{e}");
    // A one-frame output's pre-pass is its one frame; several frames: the
    // summary gives the pre-pass's share. (A run after the first takes the
    // pre-pass from the sidecar, tests/compositing.rs: without it, it
    // renders the pre-pass again.)
    std::fs::remove_file(d.path().join("out/f.normalization.json")).unwrap();
    let o = amrcast(&["render", s, "--frames", "1-2", "--force"]);
    assert!(
        stderr(&o).contains("pre-pass renders all 6 frames")
            && stderr(&o).contains("s, normalisation pre-pass ")
            && stderr(&o).contains(" s of it (0 already complete, skipped)"),
        "{}",
        stderr(&o)
    );
    let o = amrcast(&["render", s, "--frames", "3", "--quiet"]);
    assert!(o.status.success() && stderr(&o).is_empty(), "{}", stderr(&o));
    std::fs::write(&scene, std::fs::read_to_string(&scene).unwrap() + "normalization = \"frame\"\n").unwrap();
    let o = amrcast(&["render", s, "--frames", "4"]);
    assert!(o.status.success() && !stderr(&o).contains("pre-pass"), "{}", stderr(&o));
}

#[test]
fn stereo_eyes_differ_and_follow_the_path() {
    let d = tempfile::tempdir().unwrap();
    let scene = Scene::load(&write_scene(d.path(), 6, 16)).unwrap();
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    let dom = (h.domain_left, h.domain_right);
    let (amrcast::scene::Shot::Stereo { eyes: e1, .. }, amrcast::scene::Shot::Stereo { eyes: e6, .. }) =
        (scene.shot("eyes", 1, dom).unwrap(), scene.shot("eyes", 6, dom).unwrap())
    else {
        panic!("a StereoPair gives two eyes")
    };
    let pos = |c: &Camera| c.pose().0;
    let mid = |e: &[Camera; 2]| [0, 1, 2].map(|a| 0.5 * (pos(&e[0])[a] + pos(&e[1])[a]));
    assert!((mid(&e1)[2] - 2.0).abs() < 1e-12 && (mid(&e6)[2] - 1.2).abs() < 1e-12, "eyes follow the path keys");
    assert!((pos(&e1[1])[0] - pos(&e1[0])[0]) > 0.0, "right eye to the right");
}

#[test]
fn transfer_points_outside_the_range_are_warned_about_at_the_transfer_table() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("outside.toml");
    let points = r#"points = [{ value = -1.0, emission = [1, 1, 1], absorption = 0.0 }, { value = 4.5, emission = [1, 1, 1], absorption = 0.0 }]"#;
    let rest = "[camera.main]\ntype = \"Camera\"\nlens = \"planar\"\nnormal = [0.0, 0.0, 1.0]\nresolution = [8, 8]\n[[output]]\ncamera = \"main\"\npath = \"o.exr\"\n";
    std::fs::write(&scene, format!("{}{rest}", common::gauss_volume_with(8, points))).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // `[transfer]` is line 4 of the shared volume tables.
    let want = format!(
        "warning: {}: line 4, column 1: transfer.points[1].value = 4.5 lies outside transfer.range [-3, 3]",
        scene.display()
    );
    assert!(stderr(&o).contains(&want), "{}", stderr(&o));
}

#[test]
fn too_much_parallax_is_warned_about() {
    let d = tempfile::tempdir().unwrap();
    let scene = write_scene(d.path(), 2, 16);
    let text = std::fs::read_to_string(&scene).unwrap();
    std::fs::write(&scene, text.replace("interocular = 0.03", "interocular = 0.5")).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--frames", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("warning") && e.contains("parallax") && e.contains("exceeds the budget 0.033"), "{e}");
    assert!(e.contains("; reduce interocular or move zero_parallax"), "{e}");
    // Toe-in eyes converge at the focus: zero_parallax (refused there) is not advised.
    std::fs::write(&scene, text.replace("interocular = 0.03", "interocular = 0.5\nmode = \"toe-in\"")).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--force", "--frames", "1"]);
    let e = stderr(&o);
    assert!(o.status.success() && e.contains("exceeds the budget"), "{e}");
    assert!(
        e.contains("; reduce interocular or move focus (toe-in eyes converge there)") && !e.contains("zero_parallax"),
        "{e}"
    );
    // The default interocular stays inside the budget.
    std::fs::write(&scene, text).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--force", "--frames", "1"]);
    assert!(o.status.success() && !stderr(&o).contains("parallax"), "{}", stderr(&o));
}

#[test]
fn progress_lines_report_each_eye_from_zero_to_done() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("p.toml");
    std::fs::write(
        &scene,
        common::gauss_scene(
            r#"[camera.main]
type = "Camera"
lens = "perspective"
position = [0.5, 0.5, 2.5]
resolution = [40, 300]
[camera.eyes]
type = "StereoPair"
camera = "main"
[[output]]
camera = "eyes"
path = "out/e.exr"
normalization = "none"
"#,
        ),
    )
    .unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--progress-lines"]);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    let lines: Vec<&str> = e.lines().filter_map(|l| l.strip_prefix("amrcast: progress rendering ")).collect();
    assert_eq!(lines.iter().filter(|l| **l == "done").count(), 2, "one bar per eye:\n{e}");
    for bar in lines.split(|l| *l == "done").take(2) {
        let steps: Vec<(u64, u64)> = bar
            .iter()
            .map(|l| {
                let (a, b) = l.split_once('/').unwrap_or_else(|| panic!("{l:?} is not POS/TOTAL"));
                (a.parse().unwrap(), b.parse().unwrap())
            })
            .collect();
        let total = steps[0].1;
        assert!(steps[0].0 == 0 && total > 1, "a bar starts at 0 of its row bands: {steps:?}");
        assert!(steps.iter().all(|s| s.1 == total && s.0 <= total), "{steps:?}");
        assert_eq!(steps.iter().map(|s| s.0).max(), Some(total), "and reaches all of them: {steps:?}");
        assert!(steps.len() <= 102, "at most one line a percent: {} lines", steps.len());
    }
    let o = amrcast(&["render", scene.to_str().unwrap(), "--progress-lines", "--quiet"]);
    assert!(!o.status.success() && stderr(&o).contains("--quiet"), "{}", stderr(&o));
}

/// A StereoPair on a planar camera works at its defaults (the eyes stand at
/// the scene's camera position, or at the slab's near face without one), and
/// off-axis on planar names the lens, not a zero-parallax distance.
#[test]
fn stereo_pair_on_a_planar_camera_at_its_defaults() {
    let text = |camera_at: &str, mode: &str| {
        format!(
            "[volume]\nfile = \"synthetic:gauss:8\"\nfield = \"density\"\n\
             [transfer]\nscale = \"log\"\nrange = [-3.0, 3.0]\ncolormap = {{ name = \"inferno\", emission = 1.0, absorption = 1.0 }}\n\
             [camera.main]\ntype = \"Camera\"\nlens = \"planar\"\nfocus = [0.5, 0.5, 0.5]\n{camera_at}\n\
             width = [1.0, 1.0, 2.0]\nresolution = [16, 16]\n\
             [camera.eyes]\ntype = \"StereoPair\"\ncamera = \"main\"\n{mode}\n\
             [[output]]\ncamera = \"eyes\"\npath = \"out/eyes.exr\"\n"
        )
    };
    let domain = ([0.0; 3], [1.0; 3]);
    for (camera_at, dist) in [("position = [0.5, 0.5, 2.0]", 1.5), ("normal = [0.0, 0.0, -1.0]", 1.0)] {
        let scene = Scene::parse(&text(camera_at, ""), Path::new("shot.toml")).unwrap();
        let Shot::Stereo { eyes, interocular, .. } = scene.shot("eyes", 1, domain).unwrap() else {
            panic!("not stereo")
        };
        // Toe-in: each eye looks at the focus from `dist` behind it, half the
        // interocular to the side.
        for (eye, sign) in eyes.iter().zip([-1.0, 1.0]) {
            let Lens::Planar(p) = &eye.lens else { panic!("planar eyes expected") };
            let f = p.frame.forward;
            let side = sign * 0.5 * interocular;
            let want = [-side, 0.0, -dist];
            let n = (want[0] * want[0] + want[2] * want[2]).sqrt();
            for a in 0..3 {
                assert!((f[a] - want[a] / n).abs() < 1e-12, "{camera_at}: forward {f:?}, want {want:?}/{n}");
            }
        }
    }
    let err = format!(
        "{:#}",
        Scene::parse(&text("position = [0.5, 0.5, 2.0]", "mode = \"off-axis\""), Path::new("shot.toml"))
            .and_then(|s| s.shot("eyes", 1, domain).map(|_| ()))
            .unwrap_err()
    );
    assert!(err.contains("off-axis stereo needs lens = \"perspective\""), "{err}");
    assert!(!err.contains("zero-parallax"), "{err}");
}
