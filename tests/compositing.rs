//! Compositing-ready output: normalisation over a zoom, header metadata and
//! AOVs as independent readers see them, and the depth AOV's exact value.

mod common;

use std::path::Path;
use std::process::Command;

use amrcast::amr::{synthetic, Selection};
use amrcast::camera::{Camera, Frame, Lens, Planar};
use amrcast::output::normalize::luminance;
use amrcast::output::read_exr_rgba;
use amrcast::render::integrate::Integrator;
use amrcast::render::{prepare, render_with, AovRequest};
use amrcast::transfer::{TransferFunction, TransferSpec};
use common::*;

fn header_double(path: &Path, key: &str) -> f64 {
    let meta = exr::meta::MetaData::read_from_file(path, false).unwrap();
    let attr = meta.headers[0]
        .own_attributes
        .other
        .iter()
        .find(|(k, _)| k.as_slice() == key.as_bytes())
        .map(|(_, v)| v.clone());
    match attr {
        Some(exr::meta::attribute::AttributeValue::F64(v)) => v,
        other => panic!("{}: attribute {key} is {other:?}", path.display()),
    }
}

const ZOOM: &str = r#"[volume]
file = "synthetic:gauss:16"
field = "density"
[transfer]
scale = "log"
range = [-3.5, 3.5]
layers = [{ center = 0.0, width = 0.4, color = [1.0, 0.7, 0.4], emission = 4.0, absorption = 1.0 },
          { center = 2.0, width = 0.3, color = [1.0, 1.0, 0.9], emission = 20.0, absorption = 4.0 }]
[camera.main]
type = "Camera"
lens = "perspective"
position = [0.53, 0.47, 4.0]
focus = [0.53, 0.47, 0.51]
fov = 30.0
resolution = [40, 40]
[path.zoom]
camera = "main"
interpolation = "smooth"
# The camera's distance to the focus shrinks geometrically, 3.5 -> 0.45.
keys = [{ frame = 1, position = [0.53, 0.47, 4.0] }, { frame = 8, position = [0.53, 0.47, 2.639] },
        { frame = 15, position = [0.53, 0.47, 1.808] }, { frame = 22, position = [0.53, 0.47, 1.302] },
        { frame = 30, position = [0.53, 0.47, 0.96] }]
[[output]]
camera = "main"
path = "out/z.####.exr"
pixel = "float"
normalization = "sequence"
normalization_metering = "average"
normalization_smoothing = 1.0
"#;

#[test]
fn sequence_normalisation_holds_a_zoom_steady() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("zoom.toml");
    std::fs::write(&scene, ZOOM).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("out/z.normalization.json")).unwrap()).unwrap();
    let (mut raw, mut norm) = (Vec::new(), Vec::new());
    for f in 1..=30 {
        let p = d.path().join(format!("out/z.{f:04}.exr"));
        let img = read_exr_rgba(&p).unwrap();
        let mean = img.rgba.iter().map(luminance).sum::<f64>() / img.rgba.len() as f64;
        let scale = header_double(&p, "amrcast.normalization.scale");
        assert_eq!(
            scale,
            side["frames"][f.to_string()]["scale"].as_f64().unwrap(),
            "frame {f}: header and sidecar disagree"
        );
        raw.push(mean);
        norm.push(mean * scale);
    }
    let spread = raw.iter().cloned().fold(0.0, f64::max) / raw.iter().cloned().fold(f64::MAX, f64::min);
    let step = |v: &[f64]| v.windows(2).map(|w| (w[1] / w[0] - 1.0).abs()).fold(0.0, f64::max);
    println!(
        "zoom: raw mean luminance varies {spread:.1}x, largest frame-to-frame change raw {:.1}%, normalised {:.2}%",
        100.0 * step(&raw),
        100.0 * step(&norm)
    );
    assert!(spread > 10.0, "the zoom should change raw brightness more than 10x, got {spread}");
    assert!(step(&norm) < 0.05, "normalised previews jump by {:.1}%", 100.0 * step(&norm));
    assert!(step(&raw) > step(&norm), "normalisation must help");
}

/// Jobs over parts of a sequence (`--frames`), one after another: the first
/// renders the sequence pre-pass and records it in the sidecar, the others
/// take the scales from there instead of rendering it again, and every
/// frame gets the scale a single run gives it. Editing the scene makes the
/// next job render the pre-pass again (as a change of the data file's size
/// or time does).
#[test]
fn later_jobs_of_a_sequence_reuse_its_prepass() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("zoom.toml");
    let small = ZOOM.replace("resolution = [40, 40]", "resolution = [12, 12]");
    std::fs::write(&scene, &small).unwrap();
    let run = |frames: &str| {
        let o = amrcast(&["render", scene.to_str().unwrap(), "--force", "--frames", frames]);
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    let prepass = |log: &str| log.contains("a pre-pass renders all 30 frames");
    let reused = |log: &str| log.contains("the scales of its pre-pass from");
    let first = run("1-2");
    assert!(prepass(&first) && !reused(&first), "{first}");
    let later = run("20-21");
    assert!(reused(&later) && !prepass(&later), "{later}");
    let scale = |f: i64| header_double(&d.path().join(format!("out/z.{f:04}.exr")), "amrcast.normalization.scale");
    let parts = [1, 2, 20, 21].map(scale);
    // One run over the whole sequence gives the same scales.
    let whole = tempfile::tempdir().unwrap();
    let whole_scene = whole.path().join("zoom.toml");
    std::fs::write(&whole_scene, &small).unwrap();
    let o = amrcast(&["render", whole_scene.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let whole_scale =
        |f: i64| header_double(&whole.path().join(format!("out/z.{f:04}.exr")), "amrcast.normalization.scale");
    assert_eq!(parts, [1, 2, 20, 21].map(whole_scale));
    // An edited scene renders its pre-pass again.
    std::fs::write(&scene, small.replace("width = 0.4", "width = 0.41")).unwrap();
    let edited = run("3");
    assert!(prepass(&edited) && !reused(&edited), "{edited}");
}

/// The pre-pass is rendered again when what the scene reads changes, not
/// only its own file: a camera's USD layer edited, or another RenderSettings
/// prim of one stage whose products write the same frames.
#[test]
fn a_prepass_is_not_reused_for_other_cameras_or_render_settings() {
    let d = tempfile::tempdir().unwrap();
    let layer = d.path().join("layout.usda");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/usd_camera.usda"), &layer).unwrap();
    let scene = d.path().join("s.toml");
    let text = ZOOM.split("[camera.main]").next().unwrap().to_string()
        + "[camera.main]\ntype = \"Camera\"\nusd = \"layout.usda\"\nprim = \"/World/Rig/Cam\"\nresolution = [12, 12]\n\
           [[output]]\ncamera = \"main\"\npath = \"out/z.####.exr\"\nframes = \"1-6\"\nnormalization = \"sequence\"\n";
    std::fs::write(&scene, text).unwrap();
    let run = |path: &Path, extra: &[&str]| {
        let mut args = vec!["render", path.to_str().unwrap(), "--force", "--frames", "1"];
        args.extend_from_slice(extra);
        let o = amrcast(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    let prepass = |log: &str| log.contains("a pre-pass renders all");
    assert!(prepass(&run(&scene, &[])));
    assert!(!prepass(&run(&scene, &[])), "the same scene and layer reuse it");
    let usda = std::fs::read_to_string(&layer).unwrap();
    assert!(usda.contains("(0, 0.1, 2.2)"));
    std::fs::write(&layer, usda.replace("(0, 0.1, 2.2)", "(0, 0.1, 3.5)")).unwrap();
    assert!(prepass(&run(&scene, &[])), "the camera's layer changed");

    // A stage with a second RenderSettings prim whose product writes the
    // first one's frames from another camera.
    let vdb = d.path().join("g.vdb");
    let o = amrcast(&["convert", "synthetic:gauss:16", "-o", vdb.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let flat = d.path().join("flat.toml");
    let text = ZOOM.replace("resolution = [40, 40]", "resolution = [12, 12]").replace("synthetic:gauss:16", "g.vdb");
    std::fs::write(&flat, text).unwrap();
    let stage = d.path().join("shot.usda");
    export_with_alt_settings(&flat, &stage, "/World/Cameras/main", [8, 8], "output1");
    assert!(prepass(&run(&stage, &[])));
    assert!(!prepass(&run(&stage, &[])));
    assert!(prepass(&run(&stage, &["--render-settings", "/Render/Alt"])), "another RenderSettings prim");
}

/// Two normalising outputs whose paths differ only in the frame number's
/// separator would keep their scales in one sidecar: refused before
/// anything is rendered, naming both and the file. With `normalization =
/// "none"` on one of them there is no sidecar to share.
#[test]
fn two_outputs_on_one_sidecar_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("s.toml");
    let two = ZOOM.replace("resolution = [40, 40]", "resolution = [8, 8]")
        + "[[output]]\ncamera = \"main\"\npath = \"out/z_####.exr\"\nnormalization = \"frame\"\n";
    std::fs::write(&scene, &two).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("outputs 1 and 2 would share the normalisation sidecar") && err.contains("z.normalization.json"),
        "{err}"
    );
    assert!(!d.path().join("out").exists(), "nothing written");
    // Spelt another way, the same file.
    std::fs::write(&scene, two.replace("path = \"out/z_####.exr\"", "path = \"./out/z_####.exr\"")).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success() && stderr(&o).contains("would share the normalisation sidecar"), "{}", stderr(&o));
    std::fs::write(&scene, two.replace("normalization = \"frame\"", "normalization = \"none\"")).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet", "--frames", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // A camera cut normalised per frame: other frames of one sequence, one
    // sidecar, accepted (as a sequence's pre-pass sidecar is written whole,
    // two sequence outputs are not).
    let cut = two
        .replace("path = \"out/z.####.exr\"\n", "path = \"out/z.####.exr\"\nframes = \"1-2\"\n")
        .replace("normalization = \"sequence\"", "normalization = \"frame\"")
        .replace("path = \"out/z_####.exr\"\n", "path = \"out/z.####.exr\"\nframes = \"3-4\"\nnormalization_metering = \"average\"\nnormalization_smoothing = 1.0\n");
    std::fs::write(&scene, &cut).unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet", "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let side = std::fs::read_to_string(d.path().join("out/z.normalization.json")).unwrap();
    assert!(["\"1\"", "\"2\"", "\"3\"", "\"4\""].iter().all(|f| side.contains(f)), "{side}");
}

/// Job-array shards started together, each writing `normalization =
/// "frame"` entries into the one sidecar as its frames finish: the sidecar
/// ends with every frame, equal to the frame headers (the shards take turns
/// under the sidecar's lock instead of overwriting each other's entries),
/// and no lock or temporary file is left.
#[test]
fn simultaneous_shards_fill_one_frame_sidecar() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("zoom.toml");
    let text = ZOOM
        .replace("resolution = [40, 40]", "resolution = [8, 8]")
        .replace("normalization = \"sequence\"", "normalization = \"frame\"");
    std::fs::write(&scene, text).unwrap();
    let n = 6;
    let children: Vec<_> = (0..n)
        .map(|i| {
            Command::new(env!("CARGO_BIN_EXE_amrcast"))
                .args(["render", scene.to_str().unwrap(), "--quiet", "--shard", &format!("{i}/{n}")])
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("out/z.normalization.json")).unwrap()).unwrap();
    let frames = side["frames"].as_object().unwrap();
    let mut keys: Vec<i64> = frames.keys().map(|k| k.parse().unwrap()).collect();
    keys.sort();
    assert_eq!(keys, (1..=30).collect::<Vec<_>>(), "every shard's frames are in the sidecar");
    for f in 1..=30 {
        let scale = header_double(&d.path().join(format!("out/z.{f:04}.exr")), "amrcast.normalization.scale");
        assert_eq!(frames[&f.to_string()]["scale"].as_f64().unwrap(), scale, "frame {f}");
    }
    let mut names: Vec<String> = std::fs::read_dir(d.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    names.sort();
    assert_eq!(names, Vec::<String>::new(), "no lock or temporary file left");
}

#[test]
fn headers_and_aovs_as_exrheader_and_openexr_see_them() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("s.toml");
    std::fs::write(
        &scene,
        ZOOM.replace("resolution = [40, 40]", "resolution = [24, 16]").replace("[[output]]", "[camera.eyes]\ntype = \"StereoPair\"\ncamera = \"main\"\n[[output]]").replace(
            "camera = \"main\"\npath = \"out/z.####.exr\"",
            "camera = \"eyes\"\npath = \"out/s.####.exr\"\nframes = \"3\"\naovs = [\"depth\", \"optical_depth\", \"transmittance\"]",
        ),
    )
    .unwrap();
    let o = amrcast(&["render", scene.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let f = d.path().join("out/s.0003.exr");
    let out = Command::new("exrheader").arg(&f).output().expect("exrheader (openexr) is missing: run tools/test");
    let text = String::from_utf8_lossy(&out.stdout);
    for want in [
        "multiView (type stringvector)",
        "\"left\"",
        "\"right\"",
        "depth.left.Z, 32-bit floating-point",
        "depth.right.Z",
        "optical_depth.left.Y",
        "transmittance.right.Y",
        "right.R, 32-bit floating-point",
        "worldToCamera (type m44f)",
        "worldToNDC (type m44f)",
        "worldToCamera_right (type m44f)",
        "worldToNDC_right (type m44f)",
        "amrcast.frame (type int): 3",
        "amrcast.camera (type string): \"eyes\"",
        "amrcast.scene_hash (type string)",
        "amrcast.normalization.scale (type double)",
        "amrcast.stats.luminance_p99 (type double)",
    ] {
        assert!(text.contains(want), "exrheader lacks {want:?}:\n{text}");
    }
    // PyPI OpenEXR reads both views; the transmittance is e^-tau.
    let json: serde_json::Value =
        serde_json::from_str(&oracle("python3", "read_exr.py", &[f.to_str().unwrap()])).unwrap();
    let chans = json["parts"][0]["channels"].as_array().unwrap();
    let ch = |name: &str| -> Vec<f64> {
        let c = chans.iter().find(|c| c["name"] == name).unwrap_or_else(|| panic!("OpenEXR sees no channel {name}"));
        c["values"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().cloned().unwrap_or_else(|| vec![row.clone()]))
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    assert!(!ch("right.R").is_empty());
    let (tau, t, a) = (ch("optical_depth.left.Y"), ch("transmittance.left.Y"), ch("A"));
    for i in 0..tau.len() {
        let (tau, t, a) = (tau[i], t[i], a[i]);
        assert!((t - (-tau).exp()).abs() < 1e-6, "pixel {i}: T {t} vs e^-tau {}", (-tau).exp());
        assert!((a - (1.0 - t)).abs() < 1e-3, "pixel {i}: alpha {a} vs 1 - T {}", 1.0 - t);
    }
}

#[test]
fn depth_aov_is_where_opacity_reaches_the_threshold() {
    let h = synthetic::generate("constant:8", &Selection::all()).unwrap();
    let spec: TransferSpec = toml::from_str(
        "scale = \"linear\"\nrange = [0.0, 2.0]\n\
         points = [{ value = 0.0, emission = [1, 1, 1], absorption = 3.0 }, { value = 2.0, emission = [1, 1, 1], absorption = 3.0 }]",
    )
    .unwrap();
    let vol = prepare(&h, "density", TransferFunction::from_spec(&spec).unwrap()).unwrap();
    // Rays start 0.7 before the cube (slab depth 2.4 centred on z = 0.5).
    let cam = Camera::new(
        Lens::Planar(Planar {
            focus: [0.5; 3],
            frame: Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            width: [1.0, 1.0, 2.4],
        }),
        [4, 4],
    );
    let req = AovRequest { depth: true, optical_depth: true, transmittance: false, depth_opacity: 0.5 };
    let (img, _) = render_with(
        &vol,
        &cam,
        &Integrator { step_density: 2.0, min_transmittance: 0.0, ..Default::default() },
        &req,
        false,
    )
    .unwrap();
    let want = 0.7 + 2f64.ln() / 3.0;
    for v in &img.aov("depth").unwrap().values {
        assert!((*v as f64 - want).abs() < 1e-6, "depth {v} vs {want}");
    }
    for v in &img.aov("optical_depth").unwrap().values {
        assert!((*v as f64 - 3.0).abs() < 1e-5, "tau {v}");
    }
}
