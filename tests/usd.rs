//! USD interop against pxr (PyPI usd-core): cameras imported from a layer
//! pxr authored, stages written by `export-usd` read back by pxr, stages
//! pxr authored rendered as the scene, and every scene in scenes/ through
//! export-usd and back.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use amrcast::camera::{Camera, Lens};
use amrcast::scene::{Scene, Shot};
use common::*;
use serde_json::Value;

/// Dataset units per stage unit in the test scene: stage metersPerUnit 0.5
/// over the scene's meters_per_unit 0.25.
const K: f64 = 2.0;
/// Centre of the synthetic `gauss` blob (dataset units).
const BLOB: [f64; 3] = [0.53, 0.47, 0.51];
const DOMAIN: ([f64; 3], [f64; 3]) = ([0.0; 3], [1.0; 3]);
const RES: [usize; 2] = [64, 48];

fn layout(dir: &Path) -> PathBuf {
    let p = dir.join("layout.usda");
    oracle("python3", "usd_camera.py", &["author", p.to_str().unwrap()]);
    p
}

const VOLUME: &str = r#"
[volume]
file = "synthetic:gauss:32"
field = "density"
[transfer]
scale = "log"
range = [-3.0, 3.0]
mode = "emission-only"
points = [{ value = 2.4, emission = [0, 0, 0], absorption = 0.0 }, { value = 3.0, emission = [400, 400, 400], absorption = 0.0 }]
[render]
fps = 24
step_density = 4.0
"#;

fn write_scene(dir: &Path, cameras: &str, output_camera: &str) -> PathBuf {
    let text = format!(
        "{VOLUME}{cameras}\n[[output]]\ncamera = \"{output_camera}\"\npath = \"out/shot.####.exr\"\nframes = \"1-40\"\n\
         pixel = \"float\"\nnormalization = \"none\"\n"
    );
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn query(file: &Path, prim: &str, times: &[f64], point: Option<[f64; 3]>) -> Vec<Value> {
    let mut args: Vec<String> = vec!["query".into(), file.to_str().unwrap().into(), prim.into()];
    args.extend(times.iter().map(|t| t.to_string()));
    if let Some(p) = point {
        args.push("--point".into());
        args.extend(p.iter().map(|v| v.to_string()));
        args.extend(["--res".into(), RES[0].to_string(), RES[1].to_string()]);
    }
    let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    serde_json::from_str::<Value>(&oracle("python3", "usd_camera.py", &refs)).unwrap().as_array().unwrap().clone()
}

fn nums(v: &Value) -> Vec<f64> {
    // Non-finite numbers come as "inf" / "-inf" strings (JSON has none).
    v.as_array().unwrap().iter().map(|x| x.as_f64().or_else(|| x.as_str()?.parse().ok()).unwrap()).collect()
}

/// Our camera's local-to-world matrix in USD's layout (row vectors: right,
/// up, back, position) with the position in stage units, and its frustum
/// window and near/far as GfFrustum reports them.
fn usd_view(cam: &Camera, k: f64) -> (Vec<f64>, [f64; 4], [f64; 2]) {
    let (pos, fr) = cam.pose();
    let (pos, window, near_far) = match &cam.lens {
        Lens::Perspective(p) => {
            let [ha, va] = p.aperture;
            let [ho, vo] = p.aperture_offset;
            let fl = p.focal_length;
            let w = [(-ha / 2.0 + ho) / fl, (ha / 2.0 + ho) / fl, (-va / 2.0 + vo) / fl, (va / 2.0 + vo) / fl];
            (pos, w, p.clipping_range.map(|c| c / k))
        }
        _ => panic!("a perspective camera expected (orthographic ones are checked against the window directly)"),
    };
    let back = fr.forward.map(|v| -v);
    let mut m = Vec::new();
    for row in [fr.right, fr.up, back] {
        m.extend(row);
        m.push(0.0);
    }
    m.extend(pos.map(|v| v / k));
    m.push(1.0);
    (m, window, near_far)
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The brightest pixel (centre coordinates) and the intensity-weighted
/// centroid of the pixels above half the maximum.
fn brightest(path: &Path) -> ([f64; 2], [f64; 2]) {
    let img = amrcast::output::exr::read_exr_rgba(path).unwrap();
    let lum = |x: usize, y: usize| img.rgba[y * img.width + x][0] as f64;
    let (mut best, mut at) = (f64::MIN, [0, 0]);
    for y in 0..img.height {
        for x in 0..img.width {
            if lum(x, y) > best {
                best = lum(x, y);
                at = [x, y];
            }
        }
    }
    assert!(best > 0.0, "{}: nothing rendered", path.display());
    let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
    for y in 0..img.height {
        for x in 0..img.width {
            let v = lum(x, y);
            if v > 0.5 * best {
                sx += v * (x as f64 + 0.5);
                sy += v * (y as f64 + 0.5);
                s += v;
            }
        }
    }
    ([at[0] as f64 + 0.5, at[1] as f64 + 0.5], [sx / s, sy / s])
}

#[test]
fn animated_usd_camera_matches_pxr_and_renders_where_pxr_projects() {
    let d = tempfile::tempdir().unwrap();
    let usd = layout(d.path());
    let scene_path = write_scene(
        d.path(),
        "[camera.shot]\ntype = \"Camera\"\nusd = \"layout.usda\"\nprim = \"/World/Rig/Cam\"\nmeters_per_unit = 0.25\nresolution = [64, 48]\n",
        "shot",
    );
    let scene = Scene::load(&scene_path).unwrap();
    // fps 24, timeCodesPerSecond 48: frame f plays at time code 2f.
    let frames = [1i64, 17, 40];
    let times: Vec<f64> = frames.iter().map(|&f| 2.0 * f as f64).collect();
    let blob_stage = BLOB.map(|v| v / K);
    let want = query(&usd, "/World/Rig/Cam", &times, Some(blob_stage));
    let (mut worst_m, mut worst_w, mut worst_nf, mut worst_px) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, &f) in frames.iter().enumerate() {
        let Shot::Mono(cam) = scene.shot("shot", f, DOMAIN).unwrap() else { panic!("mono") };
        let (m, w, nf) = usd_view(&cam, K);
        let w_want = nums(&want[i]["window"]);
        let nf_want = nums(&want[i]["near_far"]);
        worst_m = worst_m.max(max_diff(&m, &nums(&want[i]["transform"])));
        worst_w = worst_w.max(max_diff(&w, &w_want));
        worst_nf = worst_nf.max(max_diff(&nf, &nf_want));
        assert_eq!(want[i]["orthographic"], false);
        let px = cam.project(BLOB).unwrap();
        worst_px = worst_px.max(max_diff(&px, &nums(&want[i]["pixel"])));
    }
    println!(
        "USD camera vs pxr GetCamera/GetFrustum at time codes {times:?}: world matrix {worst_m:.2e}, \
         window {worst_w:.2e}, near/far {worst_nf:.2e}, projected blob {worst_px:.2e} px"
    );
    assert!(worst_m < 1e-9 && worst_w < 1e-9 && worst_nf < 1e-9, "{worst_m} {worst_w} {worst_nf}");
    assert!(worst_px < 1e-6, "{worst_px}");

    // The rendered blob lands where pxr's frustum puts it.
    for (i, &f) in frames.iter().enumerate() {
        let o = amrcast(&["render", scene_path.to_str().unwrap(), "--frames", &f.to_string(), "-q"]);
        assert!(o.status.success(), "{}", stderr(&o));
        let (peak, centroid) = brightest(&d.path().join(format!("out/shot.{f:04}.exr")));
        let px = nums(&want[i]["pixel"]);
        println!(
            "frame {f} (time code {}): pxr projects the blob to {px:.2?}; brightest pixel {peak:?}, core centroid {centroid:.2?}",
            times[i]
        );
        assert!((peak[0] - px[0]).abs() <= 1.0 && (peak[1] - px[1]).abs() <= 1.0, "{peak:?} vs {px:?}");
        assert!((centroid[0] - px[0]).abs() <= 0.5 && (centroid[1] - px[1]).abs() <= 0.5, "{centroid:?} vs {px:?}");
    }
}

#[test]
fn stereo_roles_orthographic_and_reset_xform_stack_follow_pxr() {
    let d = tempfile::tempdir().unwrap();
    let usd = layout(d.path());
    let cams = "[camera.eyes]\ntype = \"StereoPair\"\nusd = \"layout.usda\"\nresolution = [64, 48]\n\
                [camera.ortho]\ntype = \"Camera\"\nusd = \"layout.usda\"\nprim = \"/World/Ortho\"\nresolution = [64, 48]\n\
                [camera.reset]\ntype = \"Camera\"\nusd = \"layout.usda\"\nprim = \"/World/Rig/Reset\"\nresolution = [64, 48]\n";
    let scene = Scene::load(&write_scene(d.path(), cams, "eyes")).unwrap();
    // The eyes are picked by stereoRole.
    let Shot::Stereo { eyes, interocular, .. } = scene.shot("eyes", 1, DOMAIN).unwrap() else { panic!("stereo") };
    for (eye, prim) in eyes.iter().zip(["/World/Rig/CamL", "/World/Rig/CamR"]) {
        let want = &query(&usd, prim, &[2.0], None)[0];
        let (m, w, nf) = usd_view(eye, 1.0);
        let e = max_diff(&m, &nums(&want["transform"])).max(max_diff(&w, &nums(&want["window"])));
        assert!(e < 1e-9 && max_diff(&nf, &nums(&want["near_far"])) < 1e-9, "{prim}: {e}");
    }
    assert!((interocular - 0.04).abs() < 1e-9, "{interocular}");
    // !resetXformStack! ignores the parent rig.
    let Shot::Mono(reset) = scene.shot("reset", 1, DOMAIN).unwrap() else { panic!() };
    let want = &query(&usd, "/World/Rig/Reset", &[2.0], None)[0];
    assert!(max_diff(&usd_view(&reset, 1.0).0, &nums(&want["transform"])) < 1e-12);
    assert_eq!(reset.pose().0, [0.3, 0.2, 1.5]);
    // Orthographic → planar: width = window, centred on the window, rays
    // over the clipping range.
    let Shot::Mono(ortho) = scene.shot("ortho", 1, DOMAIN).unwrap() else { panic!() };
    let want = &query(&usd, "/World/Ortho", &[2.0], None)[0];
    assert_eq!(want["orthographic"], true);
    let Lens::Planar(p) = &ortho.lens else { panic!("planar") };
    let t = nums(&want["transform"]);
    let w = nums(&want["window"]);
    let nf = nums(&want["near_far"]);
    let (right, up, back, pos) = ([t[0], t[1], t[2]], [t[4], t[5], t[6]], [t[8], t[9], t[10]], [t[12], t[13], t[14]]);
    let (cx, cy, cz) = (0.5 * (w[0] + w[1]), 0.5 * (w[2] + w[3]), -0.5 * (nf[0] + nf[1]));
    let focus: Vec<f64> = (0..3).map(|a| pos[a] + cx * right[a] + cy * up[a] + cz * back[a]).collect();
    let e = max_diff(&p.focus, &focus)
        .max(max_diff(&p.width, &[w[1] - w[0], w[3] - w[2], nf[1] - nf[0]]))
        .max(max_diff(&p.frame.right, &right))
        .max(max_diff(&p.frame.up, &up))
        .max(max_diff(&p.frame.forward, &back.map(|v| -v)));
    println!("orthographic camera vs pxr frustum: {e:.2e}");
    assert!(e < 1e-9, "{e}");
}

fn scene_error(dir: &Path, cameras: &str) -> String {
    let p = write_scene(dir, cameras, "c");
    format!("{:#}", Scene::load(&p).unwrap_err())
}

#[test]
fn bad_usd_cameras_name_the_file_prim_and_key() {
    let d = tempfile::tempdir().unwrap();
    layout(d.path());
    let cam = |extra: &str| format!("[camera.c]\ntype = \"Camera\"\nresolution = [8, 8]\n{extra}");
    let e = scene_error(d.path(), &cam("usd = \"missing.usda\"\nprim = \"/Cam\""));
    assert!(e.contains("scene.toml: line") && e.contains("missing.usda") && e.contains("does not exist"), "{e}");
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/Nope\""));
    assert!(e.contains("no prim /World/Nope") && e.contains("/World/Rig/Cam") && e.contains("column"), "{e}");
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/NotACam\""));
    assert!(e.contains("/World/NotACam is a \"Xform\", not a Camera"), "{e}");
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/Shear\""));
    assert!(e.contains("unsupported xformOp kind \"shear\"") && e.contains("/World/Shear"), "{e}");
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/Skew/Cam\""));
    assert!(e.contains("the camera's world matrix shears its frame") && e.contains("not 90°"), "{e}");
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/Rig/Cam\"\nfov = 30"));
    assert!(e.contains("fov does not apply to a camera from USD"), "{e}");
    let e = scene_error(d.path(), &cam("prim = \"/World/Rig/Cam\""));
    assert!(e.contains("prim applies to cameras from USD"), "{e}");
    // The offending key is located: `prim` is on line 4 of the camera table.
    let e = scene_error(d.path(), &cam("usd = \"layout.usda\"\nprim = \"/World/Nope\""));
    let line = VOLUME.lines().count() + 5;
    assert!(e.contains(&format!("line {line}, column 8")), "{e}");
}

const EXPORT_SCENE: &str = r#"
[volume]
file = "../data/deep.vdb"
field = "density"
[transfer]
scale = "log"
range = [-3.0, 3.0]
layers = [{ center = 0.5, width = 0.05, color = [1.0, 0.6, 0.2], emission = 5.0, absorption = 1.0 }]
[render]
fps = 30
[camera.main]
type = "Camera"
lens = "perspective"
position = [0.5, 0.5, 2.5]
focus = [0.6, 0.4, 0.5]
horizontal_aperture_offset = 0.7
clipping_range = [0.1, 50.0]
resolution = [64, 36]
[camera.eyes]
type = "StereoPair"
camera = "main"
[camera.top]
type = "Camera"
normal = [0.0, -1.0, 0.0]
up = [0.0, 0.0, -1.0]
width = [1.0, 0.8, 2.0]
resolution = [40, 32]
[camera.dome]
type = "Camera"
lens = "fisheye"
position = [0.5, 0.5, 0.5]
focus = [0.5, 1.0, 0.5]
up = [0.0, 0.0, -1.0]
resolution = [32, 32]
[path.move]
camera = "main"
keys = [{ frame = 1, position = [0.5, 0.5, 2.5], fov = 40.0 }, { frame = 5, position = [0.9, 0.6, 1.5], fov = 25.0 }]
[[output]]
camera = "eyes"
path = "out/e.####.exr"
[[output]]
camera = "top"
path = "out/t.####.exr"
frames = "2-3"
"#;

/// `data/deep.vdb` (synthetic:deep) and `scenes/s.toml` = `scene` under
/// `dir`, as EXPORT_SCENE expects them; the scene's path.
fn export_setup(dir: &Path, scene: &str) -> PathBuf {
    for sub in ["data", "scenes"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let vdb = dir.join("data/deep.vdb");
    let o = amrcast(&["convert", "synthetic:deep", "-o", vdb.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let path = dir.join("scenes/s.toml");
    std::fs::write(&path, scene).unwrap();
    path
}

/// `a` and `b` agree to float precision (the lens attributes are `float`).
fn close_f32(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-6 * a.abs().max(1.0)
}

#[test]
fn export_usd_opens_in_pxr_with_the_scene_cameras_and_the_vdb() {
    use amrcast::scene::export_usd::camera_values;
    let d = tempfile::tempdir().unwrap();
    let scene_path = export_setup(d.path(), EXPORT_SCENE);
    let vdb = d.path().join("data/deep.vdb");
    let usda = d.path().join("usd/shot.usda");
    let o = amrcast(&["export-usd", scene_path.to_str().unwrap(), "-o", usda.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("camera \"dome\": a fisheye lens has no UsdGeomCamera projection"), "{}", stderr(&o));
    assert!(no_leftovers(&d.path().join("usd")).is_empty());

    let got: Value = serde_json::from_str(&oracle("python3", "usd_export.py", &[usda.to_str().unwrap()])).unwrap();
    println!(
        "pxr: {} composition errors, {} findings from {} UsdValidation validators",
        got["composition_errors"].as_array().unwrap().len(),
        got["validation"].as_array().unwrap().len(),
        got["validators"]
    );
    assert_eq!(got["composition_errors"], serde_json::json!([]));
    assert!(got["validators"].as_u64().unwrap() > 10, "{}", got["validators"]);
    assert_eq!(got["validation"], serde_json::json!([]), "usdchecker's validators found problems");
    assert_eq!(got["up_axis"], "Y");
    assert_eq!(got["meters_per_unit"], 1.0); // the default: a dataset unit shows as a metre
    assert_eq!(got["time_codes_per_second"], 30.0);
    assert_eq!((got["start"].as_f64(), got["end"].as_f64()), (Some(1.0), Some(5.0)));
    assert_eq!(got["default_prim"], "/World");

    // Every camera at every frame is what the scene renders: the same
    // matrix, a lens of the same frustum whose focal length and apertures
    // read as our millimetres (× 100 · metersPerUnit), and a finite
    // clipping range holding the whole domain.
    let scene = Scene::load(&scene_path).unwrap();
    let (_, stored) = amrcast::vdbio::read_layout(&vdb).unwrap();
    let domain = (stored.domain_left, stored.domain_right);
    let cams = got["cameras"].as_object().unwrap();
    let mut checked = 0;
    let mut worst_m: f64 = 0.0;
    for (name, prims) in [
        ("main", vec![("main", "mono")]),
        ("eyes", vec![("eyes/eyes_L", "left"), ("eyes/eyes_R", "right")]),
        ("top", vec![("top", "mono")]),
        ("dome", vec![("dome", "mono")]),
    ] {
        for f in 1..=5i64 {
            let views = match scene.shot(name, f, domain).unwrap() {
                Shot::Mono(c) => vec![c],
                Shot::Stereo { eyes, .. } => eyes.to_vec(),
            };
            for (cam, (prim, role)) in views.iter().zip(&prims) {
                let usd = &cams[&format!("/World/Cameras/{prim}")];
                assert_eq!(usd["stereo_role"], *role, "{prim}");
                let at = &usd["frames"][(f - 1) as usize];
                let want = camera_values(cam, 1.0);
                let m: Vec<f64> = want.transform.iter().flatten().copied().collect();
                worst_m = worst_m.max(max_diff(&m, &nums(&at["transform"])));
                assert_eq!(at["orthographic"], want.orthographic, "{prim}");
                // Perspective lens values are in tenths of a stage unit
                // (metres here): ×100 gives our millimetre-like values.
                let k = if want.orthographic { 1.0 } else { 100.0 };
                let pairs = [
                    (k * at["focal_length"].as_f64().unwrap(), want.focal_length),
                    (k * nums(&at["aperture"])[0], want.aperture[0]),
                    (k * nums(&at["aperture"])[1], want.aperture[1]),
                    (k * nums(&at["aperture_offset"])[0], want.aperture_offset[0]),
                    (k * nums(&at["aperture_offset"])[1], want.aperture_offset[1]),
                ];
                for (a, b) in pairs {
                    assert!(close_f32(a, b), "{prim} frame {f}: pxr {a} vs ours {b}");
                }
                let clip = nums(&at["clipping_range"]);
                assert!(clip[1].is_finite() && clip[0] >= 0.0 && clip[0] < clip[1], "{prim}: {clip:?}");
                if want.orthographic {
                    assert!(close_f32(clip[1], want.clipping_range[1]), "{prim}: {clip:?}");
                } else {
                    // Every domain corner lies between the planes (view-axis
                    // depth; a camera inside the domain keeps near = 0).
                    let t = nums(&at["transform"]);
                    for c in 0..8 {
                        let p = [0, 1, 2].map(|a| if c >> a & 1 == 1 { domain.1[a] } else { domain.0[a] });
                        let z: f64 = (0..3).map(|a| (p[a] - t[12 + a]) * -t[8 + a]).sum();
                        assert!(
                            z <= clip[1] && (z >= clip[0] || clip[0] == 0.0),
                            "{prim} frame {f}: corner depth {z} outside {clip:?}"
                        );
                        // With room to spare beyond the data (Cycles pads a
                        // volume's bounds): half a domain diagonal at least.
                        let diag = (0..3).map(|a| (domain.1[a] - domain.0[a]).powi(2)).sum::<f64>().sqrt();
                        let lens_far = want.clipping_range[1];
                        assert!(
                            clip[1] >= (z + 0.5 * diag).min(lens_far) * (1.0 - 1e-6),
                            "{prim} frame {f}: far {} too close to the corner at depth {z}",
                            clip[1]
                        );
                    }
                }
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 25);
    assert_eq!(cams["/World/Cameras/dome"]["amrcast_lens"], "fisheye");
    println!("export: {checked} camera-frames match pxr's GfCamera; world matrices to {worst_m:.1e}");
    assert!(worst_m < 1e-12, "{worst_m}");
    // The zoom animates the focal length: time samples, not a constant.
    let fl: Vec<f64> =
        (0..5).map(|i| cams["/World/Cameras/main"]["frames"][i]["focal_length"].as_f64().unwrap()).collect();
    assert!(fl[4] > 1.5 * fl[0], "{fl:?}");

    // The render settings: the first output's camera and resolution, a
    // product per output with its camera, resolution and vars.
    let rs = &got["render_settings"];
    assert_eq!(rs["path"], "/Render/Settings");
    assert_eq!(rs["camera"], serde_json::json!(["/World/Cameras/eyes/eyes_L"]));
    assert_eq!(rs["resolution"], serde_json::json!([64, 36]));
    let products = rs["products"].as_array().unwrap();
    assert_eq!(products.len(), 2);
    assert_eq!(products[0]["name"], "out/e.####.exr");
    assert_eq!(products[1]["camera"], serde_json::json!(["/World/Cameras/top"]));
    assert_eq!(products[1]["resolution"], serde_json::json!([40, 32]));
    assert_eq!(products[1]["vars"], serde_json::json!([{ "source": "color", "type": "color4h" }]));

    // Importing the exported cameras gives back the scene's cameras.
    let back = format!(
        "{}\n[camera.main_usd]\ntype = \"Camera\"\nusd = \"../usd/shot.usda\"\nprim = \"/World/Cameras/main\"\nresolution = [64, 36]\n\
         [camera.top_usd]\ntype = \"Camera\"\nusd = \"../usd/shot.usda\"\nprim = \"/World/Cameras/top\"\nresolution = [40, 32]\n",
        EXPORT_SCENE.replace("[[output]]\ncamera = \"top\"", "[[output]]\ncamera = \"top_usd\"")
    );
    let back_path = d.path().join("scenes/back.toml");
    std::fs::write(&back_path, back).unwrap();
    let back = Scene::load(&back_path).unwrap();
    let mut worst_px: f64 = 0.0;
    for f in 1..=5 {
        for (a, b) in [("main", "main_usd"), ("top", "top_usd")] {
            let ours = back.shot(a, f, domain).unwrap();
            let again = back.shot(b, f, domain).unwrap();
            let (Shot::Mono(x), Shot::Mono(y)) = (ours, again) else { panic!() };
            for p in [[0.5, 0.5, 0.5], [0.1, 0.2, 0.9], [0.8, 0.7, 0.1]] {
                let (px, py) = (x.project(p).unwrap(), y.project(p).unwrap());
                worst_px = worst_px.max(max_diff(&px, &py));
            }
        }
    }
    println!("export → import round trip: projected points agree to {worst_px:.1e} px");
    assert!(worst_px < 1e-5, "{worst_px}");

    // The Volume's fields resolve to the .vdb and name its grids.
    let vol = &got["volumes"]["/World/Volume"];
    let listed = Command::new("vdb_print").arg(&vdb).output().unwrap();
    assert!(listed.status.success());
    let grids: Vec<String> = String::from_utf8_lossy(&listed.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect();
    let fields = vol["fields"].as_array().unwrap();
    assert_eq!(fields.len(), 20);
    assert_eq!(grids.len(), 20, "{grids:?}");
    let real = vdb.canonicalize().unwrap();
    for fl in fields {
        assert_eq!(fl["file_path"], "../data/deep.vdb");
        let resolved = PathBuf::from(fl["resolved"].as_str().unwrap());
        assert!(resolved.is_file() && resolved.canonicalize().unwrap() == real, "{resolved:?}");
        let name = fl["field_name"].as_str().unwrap();
        assert!(grids.iter().any(|g| g == name), "{name} not in {grids:?}");
        // Guide purpose: DCCs make no object per field prim.
        assert_eq!(fl["purpose"], "guide");
    }
    // Its transform takes the .vdb's world (scaled by 512 for this deep
    // hierarchy) back to dataset positions.
    assert_eq!(stored.world.scale, 512.0);
    let t = nums(&vol["transform"]);
    for p in [[0.25, 0.5, 0.75], [0.612345, 0.387654, 0.501234]] {
        let w = stored.world.to_world(p);
        let back: Vec<f64> = (0..3).map(|c| (0..3).map(|r| w[r] * t[4 * r + c]).sum::<f64>() + t[12 + c]).collect();
        assert!(max_diff(&back, &p) < 1e-15, "{back:?} vs {p:?}");
    }
}

/// `--frames` that leave an output without frames leave it out of the
/// stage (saying so) instead of writing an empty range the stage could not
/// render; with no output left it is an error naming their frames.
/// `--up-axis` takes `Z` as the docs write it.
#[test]
fn export_usd_frames_leave_out_outputs_without_frames() {
    let d = tempfile::tempdir().unwrap();
    let scene = export_setup(d.path(), EXPORT_SCENE);
    let stage = d.path().join("scenes/shot.usda");
    let (s, st) = (scene.to_str().unwrap(), stage.to_str().unwrap());
    let o = amrcast(&["export-usd", s, "-o", st, "--frames", "1", "--up-axis", "Z"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("output 2 (frames 2-3) has no frame in --frames 1-1: left out"), "{}", stderr(&o));
    let text = std::fs::read_to_string(&stage).unwrap();
    assert!(text.contains("upAxis = \"Z\"") && !text.contains("RenderProduct \"output2\""));
    let o = amrcast(&["render", st, "-q"]);
    assert!(o.status.success(), "the stage renders: {}", stderr(&o));
    assert!(d.path().join("scenes/out/e.0001.exr").is_file() && !d.path().join("scenes/out/t.0002.exr").exists());
    let o = amrcast(&["export-usd", s, "-o", d.path().join("none.usda").to_str().unwrap(), "--frames", "900-901"]);
    assert!(
        !o.status.success() && stderr(&o).contains("--frames 900-901: no output has a frame in it"),
        "{}",
        stderr(&o)
    );
    assert!(!d.path().join("none.usda").exists());
}

/// The export scene with `line` added to its `[render]` table, exported as
/// a stage in `dir`: the stage's path, and the scene and the stage loaded.
fn render_setting_round_trip(dir: &Path, line: &str) -> (PathBuf, Scene, Scene) {
    let scene = export_setup(dir, &EXPORT_SCENE.replace("[render]\n", &format!("[render]\n{line}\n")));
    let stage = dir.join("scenes/shot.usda");
    let o = amrcast(&["export-usd", scene.to_str().unwrap(), "-o", stage.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (Scene::load(&scene).unwrap(), Scene::load(&stage).unwrap());
    (stage, a, b)
}

/// `[render] kernel = "scalar"` survives the round trip (the two kernels
/// agree to 1e-5 of the peak, not bit for bit), as `amrcast:kernel` on the
/// RenderSettings; a value other than the two is refused naming the
/// attribute.
#[test]
fn the_scalar_kernel_goes_through_the_stage() {
    let d = tempfile::tempdir().unwrap();
    let (stage, a, b) = render_setting_round_trip(d.path(), "kernel = \"scalar\"");
    assert_eq!(b.integrator().kernel, amrcast::render::Kernel::Scalar);
    assert_eq!(a.integrator(), b.integrator());
    let text = std::fs::read_to_string(&stage).unwrap();
    std::fs::write(&stage, text.replace("amrcast:kernel = \"scalar\"", "amrcast:kernel = \"simd\"")).unwrap();
    let e = format!("{:#}", Scene::load(&stage).unwrap_err());
    assert!(e.contains("amrcast:kernel") && e.contains("expected \"packets\" or \"scalar\""), "{e}");
}

/// `[render] adaptive_step = false` survives the round trip as
/// `amrcast:adaptive_step` on the RenderSettings (written only when off,
/// the default being on), a stage without it steps adaptively, and a value
/// that is not a bool is refused naming the attribute.
#[test]
fn uniform_steps_go_through_the_stage() {
    let d = tempfile::tempdir().unwrap();
    let (stage, a, b) = render_setting_round_trip(d.path(), "adaptive_step = false");
    assert!(!b.integrator().adaptive_step);
    assert_eq!(a.integrator(), b.integrator());
    let text = std::fs::read_to_string(&stage).unwrap();
    assert!(text.contains("custom uniform bool amrcast:adaptive_step = false"), "{text}");
    std::fs::write(&stage, text.replace("        custom uniform bool amrcast:adaptive_step = false\n", "")).unwrap();
    assert!(Scene::load(&stage).unwrap().integrator().adaptive_step);
    // Not a bool: refused, naming the attribute.
    let wrong = text.replace("bool amrcast:adaptive_step = false", "token amrcast:adaptive_step = \"off\"");
    std::fs::write(&stage, wrong).unwrap();
    let e = format!("{:#}", Scene::load(&stage).unwrap_err());
    assert!(e.contains("amrcast:adaptive_step") && e.contains("expected a bool"), "{e}");
}

/// Keys that would be silently ignored are refused, naming them: a
/// StereoPair's `parallax_budget` on a mono camera from USD, and
/// `--render-settings` on a scene that is not a stage.
#[test]
fn misplaced_usd_options_are_refused() {
    let d = tempfile::tempdir().unwrap();
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/usd_camera.usda"), d.path().join("layout.usda"))
        .unwrap();
    let cams = "[camera.shot]\ntype = \"Camera\"\nusd = \"layout.usda\"\nprim = \"/World/Rig/Cam\"\n\
                resolution = [16, 12]\nparallax_budget = 0.05\n";
    let scene = write_scene(d.path(), cams, "shot");
    let e = format!("{:#}", Scene::load(&scene).unwrap_err());
    assert!(e.contains("parallax_budget belongs to a StereoPair, not a Camera"), "{e}");
    std::fs::write(&scene, std::fs::read_to_string(&scene).unwrap().replace("parallax_budget = 0.05\n", "")).unwrap();
    assert!(Scene::load(&scene).is_ok());
    let o = amrcast(&["render", scene.to_str().unwrap(), "--render-settings", "/Render/Settings", "-q"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("scene.toml is not a USD stage"), "{}", stderr(&o));
}

#[test]
fn export_usd_refuses_a_volume_that_is_not_a_vdb() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("s.toml");
    std::fs::write(&scene, EXPORT_SCENE.replace("../data/deep.vdb", "synthetic:gauss:8")).unwrap();
    let o = amrcast(&["export-usd", scene.to_str().unwrap(), "-o", d.path().join("x.usda").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not a .vdb") && stderr(&o).contains("amrcast convert"), "{}", stderr(&o));
    assert!(!d.path().join("x.usda").exists());
}

#[test]
fn usdc_layers_and_sublayer_time_offsets_compose_like_pxr() {
    let d = tempfile::tempdir().unwrap();
    let usdc = d.path().join("layout.usdc");
    oracle("python3", "usd_camera.py", &["author", usdc.to_str().unwrap()]);
    let shot = d.path().join("shot.usda");
    oracle("python3", "usd_camera.py", &["wrap", shot.to_str().unwrap(), "layout.usdc", "10"]);
    let cams = "[camera.bin]\ntype = \"Camera\"\nusd = \"layout.usdc\"\nprim = \"/World/Rig/Cam\"\nresolution = [64, 48]\n\
                [camera.shifted]\ntype = \"Camera\"\nusd = \"shot.usda\"\nprim = \"/World/Rig/Cam\"\nresolution = [64, 48]\n";
    let scene = Scene::load(&write_scene(d.path(), cams, "bin")).unwrap();
    // fps 24 and timeCodesPerSecond 48 in both stages: time code = 2 * frame.
    let frames = [3i64, 25, 52];
    let times: Vec<f64> = frames.iter().map(|&f| 2.0 * f as f64).collect();
    let mut worst: f64 = 0.0;
    for (name, file) in [("bin", &usdc), ("shifted", &shot)] {
        let want = query(file, "/World/Rig/Cam", &times, None);
        for (i, &f) in frames.iter().enumerate() {
            let Shot::Mono(cam) = scene.shot(name, f, DOMAIN).unwrap() else { panic!() };
            let (m, w, nf) = usd_view(&cam, 1.0);
            worst = worst
                .max(max_diff(&m, &nums(&want[i]["transform"])))
                .max(max_diff(&w, &nums(&want[i]["window"])))
                .max(max_diff(&nf, &nums(&want[i]["near_far"])));
        }
    }
    // The offset really moved the animation.
    let (Shot::Mono(a), Shot::Mono(b)) =
        (scene.shot("bin", 25, DOMAIN).unwrap(), scene.shot("shifted", 25, DOMAIN).unwrap())
    else {
        panic!()
    };
    assert!(max_diff(&a.pose().0, &b.pose().0) > 1e-3);
    println!("usdc and a sublayer offset of 10 time codes vs pxr: {worst:.2e}");
    assert!(worst < 1e-9, "{worst}");
}

/// A stage authored with pxr (tools/oracles/usd_stage.py CASE) next to a
/// converted `g.vdb`; pxr's world-to-camera matrices per camera and time.
fn pxr_stage(dir: &Path, case: &str) -> Value {
    let vdb = dir.join("g.vdb");
    if !vdb.exists() {
        let o = amrcast(&["convert", "synthetic:gauss:16", "-o", vdb.to_str().unwrap(), "-q"]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    serde_json::from_str(&oracle("python3", "usd_stage.py", &["author", dir.to_str().unwrap(), case])).unwrap()
}

/// pxr's camera space (−Z forward) from an EXR `worldToCamera` (OpenEXR's
/// standard: +Z the viewing direction): the z column negated.
fn usd_camera(v: &Value) -> Vec<f64> {
    m44(v).iter().enumerate().map(|(i, x)| if i % 4 == 2 { -x } else { *x }).collect()
}

/// Clip space (x, y in [−1, 1], +y up, as pxr's GfFrustum) from an EXR
/// `worldToNDC` (OpenEXR's standard: [0, 1], +y down): x = 2x' − w,
/// y = w − 2y' per row.
fn clip_from_exr_ndc(m: &[f64]) -> Vec<f64> {
    m.chunks(4).flat_map(|r| [2.0 * r[0] - r[3], r[3] - 2.0 * r[1], r[2], r[3]]).collect()
}

fn exr_header(path: &Path) -> Value {
    assert!(path.is_file(), "{} was not written", path.display());
    let v: Value =
        serde_json::from_str(&oracle("python3", "read_exr.py", &[path.to_str().unwrap(), "--no-pixels"])).unwrap();
    v["parts"][0].clone()
}

fn m44(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().flat_map(nums).collect()
}

#[test]
fn pxr_authored_stage_renders_its_resolution_camera_frames_products_and_aovs() {
    let d = tempfile::tempdir().unwrap();
    let want = pxr_stage(d.path(), "full");
    let stage = d.path().join("stage.usda");
    let o = amrcast(&["render", stage.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = d.path().join("out");
    // Frame range: the stage's startTimeCode..endTimeCode (3-5), and the
    // products' frame tokens ($F4, <F3>).
    let mut names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    let exrs: Vec<&String> = names.iter().filter(|n| n.ends_with(".exr")).collect();
    assert_eq!(exrs, ["a.0003.exr", "a.0004.exr", "a.0005.exr", "s.003.exr", "s.004.exr", "s.005.exr"]);
    let mut worst: f64 = 0.0;
    for t in 3..=5 {
        // Product "beauty": the settings' resolution and camera, a float
        // colour var and the three AOVs.
        let a = exr_header(&out.join(format!("a.{t:04}.exr")));
        assert_eq!(a["header"]["dataWindow"], serde_json::json!([[0, 0], [47, 31]]), "resolution 48x32");
        let chans: Vec<(String, String)> = a["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c["name"].as_str().unwrap().to_string(), c["type"].as_str().unwrap().to_string()))
            .collect();
        for (name, ty) in [
            ("R", "FLOAT"),
            ("A", "FLOAT"),
            ("depth.Z", "FLOAT"),
            ("optical_depth.Y", "FLOAT"),
            ("transmittance.Y", "FLOAT"),
        ] {
            assert!(chans.contains(&(name.to_string(), ty.to_string())), "{name} {ty} not in {chans:?}");
        }
        worst = worst.max(max_diff(&usd_camera(&a["header"]["worldToCamera"]), &m44(&want["/World/A"][t.to_string()])));
        // Product "stereo": its own resolution; the left camera's stereoRole
        // makes a multi-view pair with its right sibling.
        let s = exr_header(&out.join(format!("s.{t:03}.exr")));
        assert_eq!(s["header"]["dataWindow"], serde_json::json!([[0, 0], [39, 23]]), "resolution 40x24");
        assert_eq!(s["header"]["multiView"], serde_json::json!(["left", "right"]));
        assert_eq!(s["channels"][0]["type"], "HALF");
        worst = worst
            .max(max_diff(&usd_camera(&s["header"]["worldToCamera"]), &m44(&want["/World/Rig/L"][t.to_string()])))
            .max(max_diff(
                &usd_camera(&s["header"]["worldToCamera_right"]),
                &m44(&want["/World/Rig/R"][t.to_string()]),
            ));
    }
    // Something is seen: the blob is in front of camera A.
    let img = amrcast::output::exr::read_exr_rgba(&out.join("a.0004.exr")).unwrap();
    assert!(img.rgba.iter().any(|p| p[3] > 0.05), "nothing rendered");
    // The animated camera moved between time codes 3 and 5.
    assert!(max_diff(&m44(&want["/World/A"]["3"]), &m44(&want["/World/A"]["5"])) > 0.1);
    println!("stage render: EXR worldToCamera vs pxr's inverse camera transforms at time codes 3-5: {worst:.2e}");
    assert!(worst < 2e-6, "{worst}");

    // --render-settings picks another RenderSettings prim.
    let o = amrcast(&["render", stage.to_str().unwrap(), "--render-settings", "/Render/Alt", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let alt = exr_header(&out.join("alt.0004.exr"));
    assert_eq!(alt["header"]["dataWindow"], serde_json::json!([[0, 0], [19, 9]]));
    let e = max_diff(&usd_camera(&alt["header"]["worldToCamera"]), &m44(&want["/World/B"]["4"]));
    assert!(e < 2e-6, "{e}");
    let o = amrcast(&["render", stage.to_str().unwrap(), "--render-settings", "/Render/Nope", "-q"]);
    assert!(!o.status.success() && stderr(&o).contains("/Render/Nope does not exist"), "{}", stderr(&o));
    assert!(stderr(&o).contains("/Render/Main, /Render/Alt") || stderr(&o).contains("/Render/Alt, /Render/Main"));
}

#[test]
fn bad_stages_name_the_layer_prim_and_attribute() {
    // No RenderSettings: USD's default resolution, the only camera, a note.
    let d = tempfile::tempdir().unwrap();
    pxr_stage(d.path(), "nosettings");
    let stage = d.path().join("stage.usda");
    let s = amrcast::scene::stage::read_stage(&stage, None).unwrap();
    let notes = s.notes.join("\n");
    assert!(notes.contains("no RenderSettings") && notes.contains("2048x1080"), "{notes}");
    // (Rendering 2048x1080 here would cost more than it tells: the scene
    // the render would run is checked instead.)
    let outputs = &s.scene.file.output;
    assert_eq!(outputs.len(), 1);
    assert_eq!(outputs[0].path, "stage.####.exr");
    let cam = s.scene.camera(&outputs[0].camera, ([0.0; 3], [1.0; 3])).unwrap();
    assert_eq!(cam.resolution, [2048, 1080]);
    assert_eq!(s.scene.output_frames(0).unwrap(), vec![3, 4, 5]);

    for (case, want) in [
        ("missingcamera", vec!["stage.usda: prim /Render/Main/beauty, attribute camera", "/World/Nope is not a prim"]),
        (
            "missinggrid",
            vec![
                "stage.usda: prim /World/Volume/density_level7, attribute fieldName",
                "\"density_level7\" is not a level grid",
            ],
        ),
        (
            "unknowninput",
            vec!["stage.usda: prim /World/Volume, attribute amrcast:transfer:bogus", "unknown transfer-function input"],
        ),
    ] {
        let d = tempfile::tempdir().unwrap();
        pxr_stage(d.path(), case);
        let o = amrcast(&["render", d.path().join("stage.usda").to_str().unwrap(), "-q"]);
        let e = stderr(&o);
        assert!(!o.status.success(), "{case}: {e}");
        for w in want {
            assert!(e.contains(w), "{case}: {w:?} not in {e}");
        }
        assert!(!d.path().join("out").exists(), "{case}: something was written");
    }

    // A truncated usdc.
    let d = tempfile::tempdir().unwrap();
    pxr_stage(d.path(), "usdc");
    let usdc = d.path().join("stage.usdc");
    let bytes = std::fs::read(&usdc).unwrap();
    std::fs::write(&usdc, &bytes[..bytes.len() / 2]).unwrap();
    let o = amrcast(&["render", usdc.to_str().unwrap(), "-q"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("stage.usdc"), "{}", stderr(&o));
    assert!(!d.path().join("out").exists());
    println!("truncated usdc: {}", stderr(&o).trim());
}

#[test]
fn export_usd_of_a_stage_takes_the_render_settings_asked_for() {
    let d = tempfile::tempdir().unwrap();
    pxr_stage(d.path(), "full");
    let (stage, out) = (d.path().join("stage.usda"), d.path().join("re.usda"));
    let export = |extra: &[&str]| {
        let mut args = vec!["export-usd", stage.to_str().unwrap(), "-o", out.to_str().unwrap(), "-q"];
        args.extend_from_slice(extra);
        let o = amrcast(&args);
        (o.status.success(), stderr(&o), std::fs::read_to_string(&out).unwrap_or_default())
    };
    // The default settings (/Render/Main, 48x32) and the other prim (/Render/Alt, 20x10).
    let (ok, e, text) = export(&[]);
    assert!(ok && text.contains("uniform int2 resolution = (48, 32)"), "{e}");
    std::fs::remove_file(&out).unwrap();
    let (ok, e, text) = export(&["--render-settings", "/Render/Alt"]);
    assert!(ok && text.contains("uniform int2 resolution = (20, 10)"), "{e}\n{text}");
    let (ok, e, _) = export(&["--render-settings", "/Render/Nope"]);
    assert!(!ok && e.contains("/Render/Nope does not exist"), "{e}");
}

#[test]
fn a_blocked_field_relationship_is_no_field() {
    let d = tempfile::tempdir().unwrap();
    pxr_stage(d.path(), "blockedfield");
    let stage = d.path().join("stage.usda");
    assert!(std::fs::read_to_string(&stage).unwrap().contains("field:temperature = None"));
    let o = amrcast(&["render", stage.to_str().unwrap(), "-q", "--frames", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(d.path().join("out/a.0004.exr").exists());
}

#[test]
fn a_stage_transfer_layer_outside_the_range_is_warned_about_at_its_volume_prim() {
    let d = tempfile::tempdir().unwrap();
    pxr_stage(d.path(), "outsiderange");
    let stage = d.path().join("stage.usda");
    let o = amrcast(&["render", stage.to_str().unwrap(), "-q", "--frames", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let want = "stage.usda: prim /World/Volume: amrcast:transfer:*: transfer.layers[1] (center 9, width 0.3) \
                lies more than 4 widths outside transfer.range [-3, 3]";
    assert!(stderr(&o).contains("warning") && stderr(&o).contains(want), "{}", stderr(&o));
    // Said once, at the prim, not again at a line of the scene the stage is read as.
    assert_eq!(stderr(&o).matches("transfer.layers[1]").count(), 1, "{}", stderr(&o));
}

/// Every view and channel of two EXRs agrees to `tol` × the larger of 1
/// and the channel's peak; returns the worst relative gap.
fn same_pixels(a: &Path, b: &Path, tol: f64) -> f64 {
    use amrcast::output::exr::read_exr_views;
    let (x, y) = (read_exr_views(a).unwrap(), read_exr_views(b).unwrap());
    let views = |v: &[(String, amrcast::Image)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(views(&x), views(&y), "views of {} and {}", a.display(), b.display());
    let mut worst: f64 = 0.0;
    for ((view, p), (_, q)) in x.iter().zip(&y) {
        assert_eq!((p.width, p.height), (q.width, q.height), "{} view {view:?}", b.display());
        let names =
            |i: &amrcast::Image| i.aovs.iter().map(|a| format!("{}.{}", a.layer, a.channel)).collect::<Vec<_>>();
        assert_eq!(names(p), names(q), "{} view {view:?}: AOVs", b.display());
        let mut planes: Vec<(String, Vec<f32>, Vec<f32>)> = (0..4)
            .map(|c| {
                let ch = |i: &amrcast::Image| i.rgba.iter().map(|px| px[c]).collect::<Vec<f32>>();
                ("RGBA"[c..c + 1].to_string(), ch(p), ch(q))
            })
            .collect();
        for (u, v) in p.aovs.iter().zip(&q.aovs) {
            planes.push((format!("{}.{}", u.layer, u.channel), u.values.clone(), v.values.clone()));
        }
        for (name, u, v) in planes {
            let peak = u.iter().filter(|x| x.is_finite()).fold(1.0f64, |m, &x| m.max(x.abs() as f64));
            let gap = u
                .iter()
                .zip(&v)
                .map(|(&s, &t)| if s == t || (s.is_nan() && t.is_nan()) { 0.0 } else { (s as f64 - t as f64).abs() })
                .fold(0.0, f64::max);
            worst = worst.max(gap / peak);
            assert!(gap <= tol * peak, "{} view {view:?} channel {name}: {gap} (peak {peak})", b.display());
        }
    }
    worst
}

/// Renders every view with one prepared volume (building a volume is what
/// costs in the turbulence scenes; a scene and its stage share the
/// inputs of one, which the round trip checks).
struct Prepared<'a> {
    vol: &'a amrcast::Volume,
    domain: amrcast::scene::Bounds,
    /// Render perspective lenses as a stage holds them: focal length,
    /// apertures and offsets × 1/100 (export-usd's lens scale at
    /// metersPerUnit 1) as `float`, UsdGeomCamera's type.
    as_float: bool,
}

impl amrcast::app::sequence::ViewRenderer for Prepared<'_> {
    fn open(&mut self, _: &Scene, _: Option<usize>) -> anyhow::Result<amrcast::scene::Bounds> {
        Ok(self.domain)
    }

    fn render(
        &mut self,
        cam: &Camera,
        it: &amrcast::Integrator,
        aovs: &amrcast::AovRequest,
        progress: bool,
    ) -> anyhow::Result<Option<(amrcast::Image, amrcast::RenderStats)>> {
        let mut cam = cam.clone();
        if let (Lens::Perspective(p), true) = (&mut cam.lens, self.as_float) {
            fn f(x: f64) -> f64 {
                (x * 0.01) as f32 as f64
            }
            p.focal_length = f(p.focal_length);
            p.aperture = p.aperture.map(f);
            p.aperture_offset = p.aperture_offset.map(f);
        }
        Ok(Some(amrcast::render_with(self.vol, &cam, it, aovs, progress)?))
    }
}

#[test]
fn toml_to_export_usd_to_render_of_the_stage_gives_the_toml_pixels() {
    use amrcast::app::sequence::{run_with, RunOptions};
    use amrcast::scene::export_usd::{export_usd, ExportOptions};
    use amrcast::scene::PixelKind;
    use amrcast::vdbio::{write_vdb, WriteOptions};
    let tmp = tempfile::tempdir().unwrap();
    // Every scene in scenes/ (the shared loader: an eighth of the
    // resolution), its first two frames, float pixels, the volume a .vdb
    // of the scene's data (a stage refers to OpenVDB files). The TOML and
    // the scene amrcast reads from its exported stage are rendered as
    // `amrcast render` renders them (run_with: outputs, frames, products,
    // EXR files).
    let examples = common::example_scenes::load_all(tmp.path(), 8);
    let layouts: Vec<PathBuf> = std::fs::read_dir(repo().join("scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| amrcast::scene::stage::is_stage(p))
        .collect();
    let quiet = RunOptions { quiet: true, ..Default::default() };
    let mut report = Vec::new();
    for ex in &examples {
        let name = ex.path.file_stem().unwrap().to_str().unwrap();
        let dir = tmp.path().join(name);
        let (scene_dir, float_dir, stage_dir) = (dir.join("scene"), dir.join("float"), dir.join("stage"));
        std::fs::create_dir_all(&dir).unwrap();
        let vdb = dir.join("data.vdb");
        write_vdb(&ex.hierarchy, &vdb, &WriteOptions::default()).unwrap();
        for d in [&scene_dir, &float_dir] {
            std::fs::create_dir_all(d).unwrap();
            for l in &layouts {
                std::fs::copy(l, d.join(l.file_name().unwrap())).unwrap();
            }
        }
        let mut scene = ex.scene.clone();
        let frames: Vec<Vec<i64>> = (0..scene.file.output.len()).map(|i| scene.output_frames(i).unwrap()).collect();
        scene.path = scene_dir.join(ex.path.file_name().unwrap());
        scene.file.volume.file = vdb.to_str().unwrap().to_string();
        for (o, f) in scene.file.output.iter_mut().zip(&frames) {
            o.path = format!("out/{}", Path::new(&o.path).file_name().unwrap().to_str().unwrap());
            o.pixel = PixelKind::Float;
            o.frames = Some(format!("{}-{}", f[0], f[f.len().min(2) - 1]));
        }
        let stage = stage_dir.join(format!("{name}.usda"));
        export_usd(&scene, &stage, &ExportOptions::default()).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let from_stage =
            amrcast::scene::stage::read_stage(&stage, None).unwrap_or_else(|e| panic!("{name}: {e:#}")).scene;
        // What makes the volume is the same: the .vdb, the field and its
        // levels, the transfer function (exactly), the integrator.
        let (a, b) = (&scene.file, &from_stage.file);
        assert_eq!(Path::new(&b.volume.file).canonicalize().unwrap(), vdb.canonicalize().unwrap(), "{name}");
        assert_eq!(a.volume.field, b.volume.field, "{name}");
        let levels = ex.hierarchy.levels.len() - 1;
        assert_eq!(a.volume.max_level.unwrap_or(levels).min(levels), b.volume.max_level.unwrap(), "{name}");
        assert_eq!(a.transfer, b.transfer, "{name}: [transfer]");
        assert_eq!(a.volume.reconstruction, b.volume.reconstruction, "{name}: [volume] reconstruction");
        assert_eq!(scene.integrator(), from_stage.integrator(), "{name}: [render]");
        let domain = (ex.hierarchy.domain_left, ex.hierarchy.domain_right);
        let mut as_float = scene.clone();
        as_float.path = float_dir.join(ex.path.file_name().unwrap());
        for (s, f) in [(&scene, false), (&as_float, true), (&from_stage, false)] {
            run_with(s, &quiet, &mut Prepared { vol: &ex.volume, domain, as_float: f })
                .unwrap_or_else(|e| panic!("{}: {e:#}", s.path.display()));
        }
        let list = |d: &Path| {
            let mut v: Vec<String> = std::fs::read_dir(d.join("out"))
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .filter(|n| n.ends_with(".exr"))
                .collect();
            v.sort();
            v
        };
        let exrs = list(&scene_dir);
        assert_eq!(exrs, list(&stage_dir), "{name}: the stage's products are the scene's outputs");
        let want: usize = frames.iter().map(|f| f.len().min(2)).sum();
        assert_eq!(exrs.len(), want, "{name}: {exrs:?}");
        let (mut worst, mut worst_float): (f64, f64) = (0.0, 0.0);
        for f in &exrs {
            let theirs = stage_dir.join("out").join(f);
            // What the stage loses is the float precision of UsdGeomCamera's
            // lens attributes (1e-7): with the lens rounded so, the TOML
            // gives the stage's pixels to 1e-6 of the peak; as it is, to
            // 1e-6 where the data is smooth and 4e-6 in the turbulence's
            // fine structure (docs/usd.md).
            worst_float = worst_float.max(same_pixels(&float_dir.join("out").join(f), &theirs, 1e-6));
            worst = worst.max(same_pixels(&scene_dir.join("out").join(f), &theirs, 1e-5));
        }
        assert!(name.starts_with("turbulence") || worst <= 1e-6, "{name}: {worst:e}");
        report.push(format!(
            "{name}: {} EXRs, worst {worst:.1e} of the peak ({worst_float:.1e} with the TOML's lens as float)",
            exrs.len()
        ));
    }
    // The panoramas are among them (fisheye with ODS, equirect with ODS).
    for n in ["dome", "vr", "turbulence_dome"] {
        assert!(report.iter().any(|r| r.starts_with(&format!("{n}:"))), "{n} not in {report:?}");
    }
    println!("TOML vs its exported stage, every channel: {}", report.join("; "));
}

const PANORAMA_SCENE: &str = r#"
[volume]
file = "g.vdb"
field = "density"
[transfer]
scale = "log"
range = [-3.0, 3.0]
layers = [{ center = 1.0, width = 0.3, color = [1, 0.6, 0.2], emission = 20.0, absorption = 4.0 }]
[camera.dome]
type = "Camera"
lens = "fisheye"
fov = 200.0
tilt = 15.0
position = [0.53, 0.47, 1.2]
focus = [0.53, 0.47, 0.51]
resolution = [16, 16]
[camera.pano]
type = "Camera"
lens = "equirect"
position = [0.5, 0.5, 0.9]
focus = [0.53, 0.47, 0.51]
resolution = [24, 12]
[camera.vr]
type = "StereoPair"
camera = "pano"
interocular = { absolute = 0.02 }
pole_attenuation = 0.5
[[output]]
camera = "dome"
path = "out/dome.exr"
[[output]]
camera = "vr"
path = "out/vr.exr"
"#;

#[test]
fn panorama_camera_attributes_are_checked_naming_the_layer_prim_and_attribute() {
    use amrcast::scene::stage::read_stage;
    let d = tempfile::tempdir().unwrap();
    let o = amrcast(&["convert", "synthetic:gauss:8", "-o", d.path().join("g.vdb").to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let scene = d.path().join("p.toml");
    std::fs::write(&scene, PANORAMA_SCENE).unwrap();
    let stage = d.path().join("s.usda");
    let o = amrcast(&["export-usd", scene.to_str().unwrap(), "-o", stage.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("camera \"vr\": an equirect lens has no UsdGeomCamera projection"), "{}", stderr(&o));
    let text = std::fs::read_to_string(&stage).unwrap();
    // As written: the lenses and the ODS eyes, read back as the scene's.
    for want in [
        "custom uniform token amrcast:lens = \"fisheye\"",
        "custom double amrcast:fov = 200.0",
        "custom uniform token amrcast:lens = \"equirect\"",
        "custom double amrcast:interocular = 0.02",
        "custom double amrcast:pole_attenuation = 0.5",
    ] {
        assert!(text.contains(want), "{want} not in\n{text}");
    }
    let s = read_stage(&stage, None).unwrap();
    let toml = Scene::load(&scene).unwrap();
    let domain = ([0.0; 3], [1.0; 3]);
    let (Shot::Stereo { eyes: a, .. }, Shot::Stereo { eyes: b, interocular, .. }) =
        (toml.shot("vr", 1, domain).unwrap(), s.scene.shot(&s.scene.file.output[1].camera, 1, domain).unwrap())
    else {
        panic!("a stereo pair expected")
    };
    assert_eq!(interocular, 0.02);
    for (x, y) in a.iter().zip(b.iter()) {
        let (o, q) = (x.ods.unwrap(), y.ods.unwrap());
        assert_eq!((o.eye_offset, o.pole_power), (q.eye_offset, q.pole_power));
        assert!(max_diff(&o.pole, &q.pole) < 1e-15, "{o:?} vs {q:?}");
        assert!(matches!(y.lens, Lens::Equirect(_)), "{:?}", y.lens);
        for (u, v) in [(0.1, 0.2), (-0.4, -0.3), (0.45, 0.0)] {
            let (p, q) = (x.ray_at(u, v).unwrap(), y.ray_at(u, v).unwrap());
            assert!(max_diff(&p.origin, &q.origin) < 1e-15 && max_diff(&p.dir, &q.dir) < 1e-15, "{p:?} vs {q:?}");
        }
    }
    let (Shot::Mono(x), Shot::Mono(y)) =
        (toml.shot("dome", 1, domain).unwrap(), s.scene.shot(&s.scene.file.output[0].camera, 1, domain).unwrap())
    else {
        panic!("a mono camera expected")
    };
    let (Lens::Fisheye(p), Lens::Fisheye(q)) = (&x.lens, &y.lens) else { panic!("{:?}", y.lens) };
    assert!((p.fov - q.fov).abs() < 1e-15 && max_diff(&p.frame.forward, &q.frame.forward) < 1e-15, "{p:?} vs {q:?}");

    // Each bad attribute names the layer, the prim and the attribute (an
    // unknown one also on a camera no product renders: /World/Cameras/pano).
    let eye = "s.usda: prim /World/Cameras/vr/vr_L, attribute";
    for (from, to, want) in [
        (
            "amrcast:fov",
            "amrcast:fovv",
            "s.usda: prim /World/Cameras/dome, attribute amrcast:fovv: unknown amrcast attribute",
        ),
        (
            "amrcast:lens = \"fisheye\"",
            "amrcast:lens = \"cylinder\"",
            "s.usda: prim /World/Cameras/dome, attribute amrcast:lens",
        ),
        (
            "amrcast:fov = 200.0",
            "amrcast:fov = 400.0",
            "attribute amrcast:fov: Double(400.0); expected degrees in (0, 360]",
        ),
        (
            "uniform token stereoRole = \"left\"",
            "uniform token stereoRole = \"mono\"",
            "attribute amrcast:interocular: an ODS eye needs stereoRole",
        ),
        (
            "amrcast:lens = \"equirect\"",
            "amrcast:lenz = \"equirect\"",
            "s.usda: prim /World/Cameras/pano, attribute amrcast:lenz: unknown amrcast attribute",
        ),
        (
            "            uniform int2 resolution = (16, 16)",
            "            uniform int2 resolution = (16, 12)",
            "a fisheye dome master (amrcast:lens = \"fisheye\") is square",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        std::fs::write(&stage, text.replacen(from, to, 1)).unwrap();
        let e = format!("{:#}", read_stage(&stage, None).err().unwrap_or_else(|| panic!("{to}: no error")));
        assert!(e.contains(want), "{to}: {want:?} not in {e}");
        if want.starts_with("attribute amrcast:interocular") {
            assert!(e.contains(eye), "{e}");
        }
    }
}

#[test]
fn pxr_authored_stage_conforms_the_apertures_to_the_image_as_usd_render_does() {
    let d = tempfile::tempdir().unwrap();
    let want = pxr_stage(d.path(), "conform");
    let stage = d.path().join("stage.usda");
    let o = amrcast(&["render", stage.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = amrcast::scene::stage::read_stage(&stage, None).unwrap();
    let domain = ([0.0; 3], [1.0; 3]);
    let mut worst: f64 = 0.0;
    for (i, out) in s.scene.file.output.iter().enumerate() {
        let name = out.path.trim_start_matches("out/").trim_end_matches(".exr");
        let w = &want[name];
        let Shot::Mono(cam) = s.scene.shot(&out.camera, 4, domain).unwrap() else { panic!("{name}") };
        // The apertures amrcast renders are the ones UsdRender conforms to.
        let (aperture, offset) = match &cam.lens {
            Lens::Perspective(p) => (p.aperture, p.aperture_offset),
            // The planar window is a tenth of the apertures.
            Lens::Planar(p) => ([10.0 * p.width[0], 10.0 * p.width[1]], [0.0, 0.0]),
            other => panic!("{name}: {other:?}"),
        };
        let expect = nums(&w["aperture"]);
        assert!(max_diff(&aperture, &expect) < 1e-12, "{name} ({}): {aperture:?} vs pxr {expect:?}", w["policy"]);
        if matches!(cam.lens, Lens::Perspective(_)) {
            assert_eq!(offset, [2.0, -1.0], "{name}: the offsets stay");
        }
        // The image: its size, and the frustum as the EXR records it
        // (worldToNDC, float) against pxr's GfFrustum of the conformed camera.
        let file = d.path().join(&out.path);
        let meta = exr::meta::MetaData::read_from_file(&file, false).unwrap();
        let h = &meta.headers[0];
        assert_eq!([h.layer_size.0, h.layer_size.1], cam.resolution, "{name}");
        let ndc = h.own_attributes.world_to_normalized_device.unwrap_or_else(|| panic!("{name}: no worldToNDC"));
        let ndc = clip_from_exr_ndc(&ndc.iter().map(|&v| v as f64).collect::<Vec<_>>());
        let expect = m44(&w["world_to_ndc"]);
        for (a, b) in ndc.iter().zip(&expect) {
            let e = (*a - b).abs() / b.abs().max(1.0);
            worst = worst.max(e);
            assert!(e < 1e-6, "{name} ({}): worldToNDC {ndc:?} vs pxr {expect:?}", w["policy"]);
        }
        assert_eq!(i < 7, matches!(cam.lens, Lens::Perspective(_)), "{name}");
    }
    assert_eq!(s.scene.file.output.len(), want.as_object().unwrap().len());
    // expandAperture shows more than the apertures frame: the wide image's
    // frustum is wider than the as-authored one's.
    let sx = |n: &str| m44(&want[n]["world_to_ndc"]).iter().map(|v| v * v).sum::<f64>();
    assert!(sx("wide") < sx("asAuthored"), "expandAperture widened nothing");
    println!("conformed frusta (9 products, 5 policies) vs pxr's GfFrustum: worldToNDC to {worst:.1e}");

    // Non-square pixels: only where the apertures set them.
    let text = std::fs::read_to_string(&stage).unwrap();
    let from = "\n        rel products = [";
    assert_eq!(text.matches(from).count(), 1, "{text}");
    std::fs::write(&stage, text.replace(from, &format!("\n        uniform float pixelAspectRatio = 2{from}"))).unwrap();
    let e = format!("{:#}", amrcast::scene::stage::read_stage(&stage, None).err().expect("pixelAspectRatio 2"));
    assert!(
        e.contains("stage.usda: prim /Render/Settings, attribute pixelAspectRatio: 2; amrcast writes square"),
        "{e}"
    );
}

#[test]
fn pxr_authored_stage_with_a_fisheye_dome_and_an_ods_panorama_renders_as_asked() {
    use amrcast::output::exr::read_exr_views;
    let d = tempfile::tempdir().unwrap();
    let want = pxr_stage(d.path(), "panorama");
    let stage = d.path().join("stage.usda");
    let o = amrcast(&["render", stage.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The frames of the stage's time range, as the products name them.
    let mut names: Vec<String> = std::fs::read_dir(d.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".exr"))
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["dome.0003.exr", "dome.0004.exr", "dome.0005.exr", "pano.0003.exr", "pano.0004.exr", "pano.0005.exr"]
    );

    // The scene a scene file would give for the panorama: an equirect
    // camera where pxr puts the eyes, and its ODS StereoPair.
    let s = amrcast::scene::stage::read_stage(&stage, None).unwrap();
    let common = &s.toml[..s.toml.find("[camera.").unwrap()];
    let equivalent = format!(
        "{common}[camera.pano]\ntype = \"Camera\"\nlens = \"equirect\"\nposition = [0.5, 0.6, 0.95]\nfocus = [{}, {}, {}]\n\
         resolution = [32, 16]\n[camera.vr]\ntype = \"StereoPair\"\ncamera = \"pano\"\nmode = \"ods\"\n\
         interocular = {{ absolute = 0.03 }}\npole_attenuation = 0.5\n[[output]]\ncamera = \"vr\"\npath = \"x.exr\"\n",
        BLOB[0], BLOB[1], BLOB[2]
    );
    let equivalent = Scene::parse(&equivalent, &d.path().join("equivalent.toml")).unwrap();
    let (vol, domain) =
        amrcast::app::sequence::load_volume(&equivalent, &amrcast::render::VolumeOptions::default()).unwrap();
    let Shot::Stereo { eyes, .. } = equivalent.shot("vr", 1, domain).unwrap() else { panic!() };
    let (mut worst_px, mut worst_pano, mut worst_m): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for t in 3..=5 {
        // The dome: 40x40 (the settings' resolution), its circle lit,
        // nothing outside it, the blob where an equidistant 200° fisheye
        // through pxr's camera puts it.
        let views = read_exr_views(&d.path().join(format!("out/dome.{t:04}.exr"))).unwrap();
        let [(_, img)] = views.as_slice() else { panic!("one view expected") };
        assert_eq!((img.width, img.height), (40, 40));
        let mut lit = 0;
        for y in 0..40 {
            for x in 0..40 {
                let (u, v) = ((x as f64 + 0.5) / 40.0 - 0.5, 0.5 - (y as f64 + 0.5) / 40.0);
                let a = img.pixel(x, y)[3];
                if (u * u + v * v).sqrt() > 0.5 {
                    assert_eq!(a, 0.0, "time code {t}: pixel ({x}, {y}) outside the dome's circle");
                } else if a > 0.0 {
                    lit += 1;
                }
            }
        }
        assert!(lit > 5, "time code {t}: {lit} lit pixels");
        let m = m44(&want["/World/Dome"][t.to_string()]);
        let row = |r: usize| [m[4 * r], m[4 * r + 1], m[4 * r + 2]];
        let to = [0, 1, 2].map(|a| BLOB[a] - row(3)[a]);
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (x, y, z) = (dot(to, row(0)), dot(to, row(1)), -dot(to, row(2)));
        let theta = (x * x + y * y).sqrt().atan2(z);
        let r = theta / 100f64.to_radians();
        let phi = y.atan2(x);
        let expect = [(0.5 + 0.5 * r * phi.cos()) * 40.0, (0.5 - 0.5 * r * phi.sin()) * 40.0];
        let path = d.path().join(format!("out/dome.{t:04}.exr"));
        let (_, centroid) = brightest(&path);
        println!(
            "dome at time code {t}: the blob {:.0}° off the zenith; pxr + equidistant mapping put it at \
             [{:.2}, {:.2}], its core centroid [{:.2}, {:.2}]",
            theta.to_degrees(),
            expect[0],
            expect[1],
            centroid[0],
            centroid[1]
        );
        worst_px = worst_px.max(max_diff(&expect, &centroid));
        // amrcast's camera is pxr's (position, view direction = −Z, up = +Y).
        let Shot::Mono(cam) = s.scene.shot(&s.scene.file.output[0].camera, t, domain).unwrap() else { panic!() };
        let (pos, fr) = cam.pose();
        worst_m = worst_m
            .max(max_diff(&pos, &row(3)))
            .max(max_diff(&fr.forward, &row(2).map(|v| -v)))
            .max(max_diff(&fr.up, &row(1)));
        assert!(matches!(cam.lens, Lens::Fisheye(ref f) if (f.fov - 200f64.to_radians()).abs() < 1e-15));

        // The panorama: a multi-view EXR at the product's 32x16 whose eyes
        // are the scene file's ODS pair (pixels to float precision).
        let views = read_exr_views(&d.path().join(format!("out/pano.{t:04}.exr"))).unwrap();
        assert_eq!(views.iter().map(|v| v.0.as_str()).collect::<Vec<_>>(), ["left", "right"]);
        for ((_, img), eye) in views.iter().zip(eyes.iter()) {
            assert_eq!((img.width, img.height), (32, 16));
            let (ours, _) = amrcast::render(&vol, eye, &equivalent.integrator(), false).unwrap();
            let peak = ours.rgba.iter().flatten().fold(1.0f32, |m, v| m.max(v.abs()));
            let gap = ours.rgba.iter().flatten().zip(img.rgba.iter().flatten()).map(|(a, b)| (a - b).abs());
            worst_pano = worst_pano.max((gap.fold(0.0f32, f32::max) / peak) as f64);
        }
        let differ = views[0].1.rgba.iter().zip(&views[1].1.rgba).filter(|(a, b)| a != b).count();
        assert!(differ > 0, "time code {t}: the eyes are the same");
    }
    println!(
        "fisheye: blob centroid within {worst_px:.2} px of pxr's projection, camera frame {worst_m:.1e}; \
         ODS panorama vs the scene file's: {worst_pano:.1e} of the peak"
    );
    assert!(worst_px < 1.0, "{worst_px}");
    assert!(worst_m < 1e-12, "{worst_m}");
    assert!(worst_pano < 1e-5, "{worst_pano}");
}
