//! `amrcast preview`: every mode through the CLI, read back with the image
//! crate and checked against the display transform computed here from its
//! definition (docs/compositing.md); plus the idiff regression-test example
//! the same document shows.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use amrcast::output::exr::read_exr_views;
use amrcast::output::{read_exr_rgba, write_exr, write_exr_stereo, Aov, AttrValue, ExrOptions, Image, PixelType};
use common::{amrcast, stderr};

/// The transform, written out independently of `src/output/display.rs`:
/// sRGB OETF (IEC 61966-2-1), clamp to [0, 1], round to nearest.
fn srgb(v: f64) -> f64 {
    let e = if v <= 0.0031308 { 12.92 * v } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 };
    e.clamp(0.0, 1.0)
}
fn code8(v: f64) -> u8 {
    (srgb(v) * 255.0).round() as u8
}
fn code16(v: f64) -> u16 {
    (srgb(v) * 65535.0).round() as u16
}

fn float() -> ExrOptions {
    ExrOptions { pixel: PixelType::Float, ..ExrOptions::default() }
}

fn filled(w: usize, h: usize, f: impl Fn(usize, usize) -> [f32; 4]) -> Image {
    let mut im = Image::new(w, h);
    for y in 0..h {
        for x in 0..w {
            *im.pixel_mut(x, y) = f(x, y);
        }
    }
    im
}

fn grey(v: f32) -> [f32; 4] {
    [v, v, v, 1.0]
}

fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `amrcast preview ARGS`, asserting success.
fn preview(args: &[&str]) {
    let mut all = vec!["preview", "-q"];
    all.extend_from_slice(args);
    let o = amrcast(&all);
    assert!(o.status.success(), "amrcast {all:?} failed:\n{}", stderr(&o));
}

/// Runs `amrcast preview ARGS`, asserting failure; returns stderr.
fn preview_fails(args: &[&str]) -> String {
    let mut all = vec!["preview", "-q"];
    all.extend_from_slice(args);
    let o = amrcast(&all);
    assert!(!o.status.success(), "amrcast {all:?} should have failed");
    stderr(&o)
}

fn rgb8(p: &Path) -> ::image::RgbImage {
    ::image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).to_rgb8()
}

struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn new() -> Fixture {
        Fixture { dir: tempfile::tempdir().unwrap() }
    }
    fn p(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
    fn s(&self, name: &str) -> String {
        path_str(&self.p(name)).to_string()
    }
    fn stereo(&self, name: &str, l: &Image, r: &Image) -> String {
        write_exr_stereo(&self.p(name), l, r, &float()).unwrap();
        self.s(name)
    }
    fn mono(&self, name: &str, im: &Image) -> String {
        write_exr(&self.p(name), im, &float()).unwrap();
        self.s(name)
    }
}

#[test]
fn single_eyes_and_the_transfer_values() {
    let f = Fixture::new();
    let st = f.stereo("s.exr", &filled(4, 2, |_, _| grey(0.5)), &filled(4, 2, |_, _| [0.25, 0.001, 2.0, 1.0]));
    preview(&[&st, "--mode", "left", "-o", &f.s("l.png")]);
    preview(&[&st, "--mode", "right", "-o", &f.s("r.png")]);
    let l = rgb8(&f.p("l.png"));
    assert_eq!(l.dimensions(), (4, 2));
    assert_eq!(code8(0.5), 188); // 1.055·0.5^(1/2.4) − 0.055 = 0.7354 → 187.5… → 188
    assert!(l.pixels().all(|p| p.0 == [188; 3]), "{:?}", l.get_pixel(0, 0));
    let r = rgb8(&f.p("r.png"));
    // 0.001 is on the linear segment; 2.0 clamps
    assert_eq!(r.get_pixel(3, 1).0, [code8(0.25), code8(0.001), 255]);
    assert_eq!(code8(0.001), 3);

    // mono: left is the only view; right is an error naming the file
    let mono = f.mono("m.exr", &filled(2, 2, |_, _| grey(0.18)));
    preview(&[&mono, "--mode", "left", "-o", &f.s("m.png")]);
    assert!(rgb8(&f.p("m.png")).pixels().all(|p| p.0 == [code8(0.18); 3]));
    for mode in ["right", "side-by-side", "over-under", "anaglyph"] {
        let e = preview_fails(&[&mono, "--mode", mode, "-o", &f.s("x.png")]);
        assert!(e.contains("m.exr") && e.contains("mono"), "{mode}: {e}");
    }
    assert!(!f.p("x.png").exists());

    // 16-bit
    preview(&[&st, "--mode", "left", "--bits", "16", "-o", &f.s("l16.png")]);
    let im = ::image::open(f.p("l16.png")).unwrap();
    assert_eq!(im.color(), ::image::ColorType::Rgb16);
    let im = im.to_rgb16();
    assert_eq!(im.get_pixel(1, 1).0, [code16(0.5); 3]);
    assert_eq!(code16(0.5), 48192);
}

#[test]
fn side_by_side_and_over_under_geometry() {
    let f = Fixture::new();
    let red = |x, y| if (x, y) == (1, 0) { [1.0, 0.0, 0.0, 1.0] } else { [0.0; 4] };
    let blue = |x, y| if (x, y) == (2, 1) { [0.0, 0.0, 1.0, 1.0] } else { [0.0; 4] };
    let st = f.stereo("s.exr", &filled(4, 3, red), &filled(4, 3, blue));
    preview(&[&st, "--mode", "side-by-side", "-o", &f.s("sbs.png")]);
    let sbs = rgb8(&f.p("sbs.png"));
    assert_eq!(sbs.dimensions(), (8, 3));
    for (x, y, p) in sbs.enumerate_pixels() {
        let want = match (x, y) {
            (1, 0) => [255, 0, 0],
            (6, 1) => [0, 0, 255], // right eye's (2, 1), in the right half
            _ => [0, 0, 0],
        };
        assert_eq!(p.0, want, "side-by-side ({x}, {y})");
    }
    preview(&[&st, "--mode", "over-under", "-o", &f.s("ou.png")]);
    let ou = rgb8(&f.p("ou.png"));
    assert_eq!(ou.dimensions(), (4, 6));
    for (x, y, p) in ou.enumerate_pixels() {
        let want = match (x, y) {
            (1, 0) => [255, 0, 0],
            (2, 4) => [0, 0, 255], // right eye's (2, 1), in the lower half
            _ => [0, 0, 0],
        };
        assert_eq!(p.0, want, "over-under ({x}, {y})");
    }
}

#[test]
fn anaglyph_takes_red_from_the_left_eye_and_cyan_from_the_right() {
    // Dubois 2009 least-squares red-cyan matrices (rows: output R, G, B)
    let ml = [[0.437, 0.449, 0.164], [-0.062, -0.062, -0.024], [-0.048, -0.050, -0.017]];
    let mr = [[-0.011, -0.032, -0.007], [0.377, 0.761, 0.009], [-0.026, -0.093, 1.234]];
    let f = Fixture::new();
    // pixel 0: left white, right black; 1: left black, right white;
    // 2: left half red, right half green
    let left = [[1.0, 1.0, 1.0, 1.0], [0.0; 4], [0.5, 0.0, 0.0, 1.0]];
    let right = [[0.0; 4], [1.0, 1.0, 1.0, 1.0], [0.0, 0.5, 0.0, 1.0]];
    let st = f.stereo("s.exr", &filled(3, 1, |x, _| left[x]), &filled(3, 1, |x, _| right[x]));
    preview(&[&st, "--mode", "anaglyph", "-o", &f.s("a.png")]);
    let a = rgb8(&f.p("a.png"));
    assert_eq!(a.get_pixel(0, 0).0, [255, 0, 0], "left eye white → red only");
    assert_eq!(a.get_pixel(1, 0).0, [0, 255, 255], "right eye white → cyan only");
    let want: Vec<u8> = (0..3)
        .map(|row| {
            let v: f64 = (0..3).map(|c| ml[row][c] * left[2][c] as f64 + mr[row][c] * right[2][c] as f64).sum();
            code8(v)
        })
        .collect();
    assert_eq!(a.get_pixel(2, 0).0.to_vec(), want);
    assert_eq!(want, [124, 160, 0]);
}

#[test]
fn dome_masters_per_eye_with_the_circle_mask() {
    let f = Fixture::new();
    let n = 8;
    let l = filled(n, n, |_, _| grey(1.0));
    let r = filled(n, n, |_, _| grey(0.25));
    let a = f.stereo("dome.0001.exr", &l, &r);
    let b = f.stereo("dome.0002.exr", &l, &r);
    let inside = |x: u32, y: u32| {
        let (dx, dy) = (x as f64 + 0.5 - 4.0, y as f64 + 0.5 - 4.0);
        dx * dx + dy * dy <= 16.0
    };
    preview(&[&a, "--mode", "dome", "-o", &f.s("out/master.png")]);
    for (eye, v) in [("left", 255u8), ("right", code8(0.25))] {
        let im = rgb8(&f.p(&format!("out/master_{eye}.png")));
        assert_eq!(im.dimensions(), (8, 8));
        for (x, y, p) in im.enumerate_pixels() {
            assert_eq!(p.0, if inside(x, y) { [v; 3] } else { [0; 3] }, "{eye} ({x}, {y})");
        }
    }
    assert!(!f.p("out/master.png").exists());

    // a sequence of 16-bit TIFFs, named by {eye} and the frame number
    preview(&[&a, &b, "--mode", "dome", "--bits", "16", "-o", &f.s("seq/{eye}/m.####.tif")]);
    for frame in ["0001", "0002"] {
        for (eye, v) in [("left", 65535u16), ("right", code16(0.25))] {
            let p = f.p(&format!("seq/{eye}/m.{frame}.tif"));
            let im = ::image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert_eq!(im.color(), ::image::ColorType::Rgb16);
            let im = im.to_rgb16();
            assert_eq!(im.get_pixel(4, 4).0, [v; 3]);
            assert_eq!(im.get_pixel(0, 0).0, [0; 3]);
        }
    }
    // _left/_right go before the first '.' of a pattern without {eye}
    preview(&[&a, &b, "--mode", "dome", "-o", &f.s("pat/d.####.png")]);
    for name in ["d_left.0001.png", "d_right.0001.png", "d_left.0002.png", "d_right.0002.png"] {
        assert!(f.p("pat").join(name).exists(), "{name}");
    }

    let wide = f.stereo("wide.exr", &filled(8, 4, |_, _| grey(1.0)), &filled(8, 4, |_, _| grey(1.0)));
    let e = preview_fails(&[&wide, "--mode", "dome", "-o", &f.s("w.png")]);
    assert!(e.contains("wide.exr") && e.contains("square"), "{e}");
}

#[test]
fn sequences_need_a_frame_number_pattern() {
    let f = Fixture::new();
    let frames: Vec<String> =
        (10..13).map(|i| f.mono(&format!("shot.{i:04}.exr"), &filled(8, 4, |_, _| grey(0.5)))).collect();
    let mut args: Vec<&str> = frames.iter().map(|s| s.as_str()).collect();
    let out = f.s("p.png");
    args.extend(["-o", &out]);
    let e = preview_fails(&args);
    assert!(e.contains("3 input frames") && e.contains('#'), "{e}");
    assert_eq!(std::fs::read_dir(f.dir.path()).unwrap().count(), 3, "nothing written");

    let mut args: Vec<&str> = frames.iter().map(|s| s.as_str()).collect();
    let out = f.s("previews/shot.####.png");
    args.extend(["-o", &out]);
    preview(&args);
    for i in 10..13 {
        assert!(f.p(&format!("previews/shot.{i:04}.png")).exists());
    }
    // no leftover temporary files
    assert_eq!(std::fs::read_dir(f.p("previews")).unwrap().count(), 3);
}

#[test]
fn contact_sheet_tiles_are_box_filtered() {
    let f = Fixture::new();
    // 8x4 frames with a constant value per frame; frame 1 has a 2x2 block
    // of 0, 0, 1, 1 in its top-left corner
    let values = [0.5f32, 0.25, 1.0];
    let frames: Vec<String> = values
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let im = filled(8, 4, |x, y| match (i, x, y) {
                (0, 0, _) if y < 2 => grey(0.0),
                (0, 1, _) if y < 2 => grey(1.0),
                _ => grey(*v),
            });
            f.mono(&format!("c.{:04}.exr", i + 1), &im)
        })
        .collect();
    let mut args: Vec<&str> = frames.iter().map(|s| s.as_str()).collect();
    let sheet = f.s("sheet.png");
    args.extend(["--contact-sheet", &sheet, "--tile-size", "4"]);
    preview(&args);
    let im = rgb8(&f.p("sheet.png"));
    // factor 2 → 4x2 tiles; default columns ceil(sqrt(3)) = 2 → 2 rows;
    // 4 px gaps between and around
    let gap = 4;
    assert_eq!(im.dimensions(), (2 * 4 + 3 * gap, 2 * 2 + 3 * gap));
    assert_eq!(im.get_pixel(0, 0).0, [code8(0.02); 3], "background");
    let tile = |i: u32, x: u32, y: u32| im.get_pixel(gap + (i % 2) * (4 + gap) + x, gap + (i / 2) * (2 + gap) + y).0;
    assert_eq!(tile(0, 0, 0), [code8(0.5); 3], "mean of 0, 1, 0, 1");
    assert_eq!(tile(0, 3, 1), [code8(0.5); 3]);
    assert_eq!(tile(1, 2, 1), [code8(0.25); 3]);
    assert_eq!(tile(2, 0, 0), [255; 3]);

    // --columns 3 → one row
    let mut args: Vec<&str> = frames.iter().map(|s| s.as_str()).collect();
    let sheet3 = f.s("sheet3.png");
    args.extend(["--contact-sheet", &sheet3, "--tile-size", "4", "--columns", "3"]);
    preview(&args);
    assert_eq!(rgb8(&f.p("sheet3.png")).dimensions(), (3 * 4 + 4 * gap, 2 + 2 * gap));
}

#[test]
fn normalisation_from_header_sidecar_flag_and_exposure() {
    let f = Fixture::new();
    let opts =
        ExrOptions { attributes: vec![("amrcast.normalization.scale".into(), AttrValue::Float(0.25))], ..float() };
    write_exr(&f.p("n.0007.exr"), &filled(2, 2, |_, _| grey(2.0)), &opts).unwrap();
    let frame = f.s("n.0007.exr");
    let value = |png: &str| rgb8(&f.p(png)).get_pixel(0, 0).0[0];

    preview(&[&frame, "-o", &f.s("h.png")]);
    assert_eq!(value("h.png"), code8(0.5), "header scale 0.25 · 2.0");
    preview(&[&frame, "--scale", "0.125", "-o", &f.s("s.png")]);
    assert_eq!(value("s.png"), code8(0.25), "--scale wins over the header");
    preview(&[&frame, "--exposure", "-1", "-o", &f.s("e.png")]);
    assert_eq!(value("e.png"), code8(0.25), "2^-1 on top of the header scale");

    std::fs::write(f.p("norm.json"), r#"{"frames": {"7": {"scale": 0.0625}}, "scale": 1.0}"#).unwrap();
    preview(&[&frame, "--normalization", &f.s("norm.json"), "-o", &f.s("j.png")]);
    assert_eq!(value("j.png"), code8(0.125), "the frame's entry");
    std::fs::write(f.p("norm2.json"), r#"{"frames": {"8": {"scale": 0.0625}}, "scale": 0.375}"#).unwrap();
    preview(&[&frame, "--normalization", &f.s("norm2.json"), "-o", &f.s("k.png")]);
    assert_eq!(value("k.png"), code8(0.75), "the top-level fallback");
    std::fs::write(f.p("norm3.json"), r#"{"frames": {"8": {"scale": 0.0625}}}"#).unwrap();
    let e = preview_fails(&[&frame, "--normalization", &f.s("norm3.json"), "-o", &f.s("x.png")]);
    assert!(e.contains("norm3.json") && e.contains("frame 7"), "{e}");

    // amrcast.normalization.applied = 1: the pixels already carry the scale
    let opts = ExrOptions {
        attributes: vec![
            ("amrcast.normalization.scale".into(), AttrValue::Double(0.25)),
            ("amrcast.normalization.applied".into(), AttrValue::Int(1)),
        ],
        ..float()
    };
    write_exr(&f.p("applied.exr"), &filled(1, 1, |_, _| grey(0.5)), &opts).unwrap();
    preview(&[&f.s("applied.exr"), "-o", &f.s("a.png")]);
    assert_eq!(value("a.png"), 188);
    std::fs::write(f.p("norm4.json"), r#"{"frames": {"7": {"scale": 0.0625}}, "applied": true}"#).unwrap();
    preview(&[&frame, "--normalization", &f.s("norm4.json"), "-o", &f.s("ap.png")]);
    assert_eq!(value("ap.png"), code8(2.0), "applied: no scale at all");

    // no attribute: scale 1
    let plain = f.mono("plain.exr", &filled(1, 1, |_, _| grey(0.5)));
    preview(&[&plain, "-o", &f.s("p.png")]);
    assert_eq!(value("p.png"), 188);
}

#[test]
fn non_finite_input_is_refused_naming_the_pixel() {
    let f = Fixture::new();
    let p = f.p("nan.exr");
    ::exr::prelude::write_rgba_file(&p, 3, 2, |x, y| {
        if (x, y) == (2, 1) {
            (0.5f32, f32::NAN, 0.5f32, 1.0f32)
        } else {
            (0.5, 0.5, 0.5, 1.0)
        }
    })
    .unwrap();
    let e = preview_fails(&[path_str(&p), "-o", &f.s("nan.png")]);
    assert!(e.contains("nan.exr") && e.contains("pixel (x=2, y=1) channel G is NaN"), "{e}");
    assert!(!f.p("nan.png").exists());
}

#[test]
fn errors_name_the_files() {
    let f = Fixture::new();
    let e = preview_fails(&[&f.s("missing.exr"), "-o", &f.s("m.png")]);
    assert!(e.contains("missing.exr"), "{e}");
    let mono = f.mono("m.exr", &filled(1, 1, |_, _| grey(0.5)));
    let e = preview_fails(&[&mono, "-o", &f.s("m.jpg")]);
    assert!(e.contains("m.jpg") && e.contains("--format"), "{e}");
    let e = preview_fails(&[&mono]);
    assert!(e.contains("nothing to write"), "{e}");
    // --format decides for an unknown extension
    preview(&[&mono, "--format", "tiff", "-o", &f.s("m.img")]);
    let im =
        ::image::load(std::io::BufReader::new(std::fs::File::open(f.p("m.img")).unwrap()), ::image::ImageFormat::Tiff)
            .unwrap();
    assert_eq!(im.to_rgb8().get_pixel(0, 0).0, [188; 3]);
}

#[test]
fn read_exr_views_returns_every_view() {
    let f = Fixture::new();
    let mut l = filled(2, 1, |x, _| grey(x as f32));
    l.aovs.push(Aov { layer: "depth".into(), channel: "Z".into(), values: vec![1.0, 2.0] });
    let mut r = filled(2, 1, |x, _| grey(2.0 + x as f32));
    r.aovs.push(Aov { layer: "depth".into(), channel: "Z".into(), values: vec![3.0, 4.0] });
    f.stereo("s.exr", &l, &r);
    let views = read_exr_views(&f.p("s.exr")).unwrap();
    assert_eq!(views, vec![("left".to_string(), l.clone()), ("right".to_string(), r)]);
    f.mono("m.exr", &l);
    assert_eq!(read_exr_views(&f.p("m.exr")).unwrap(), vec![(String::new(), l)]);
}

/// The example of docs/compositing.md, "An idiff regression test": render a
/// tiny scene twice, compare with OpenImageIO's idiff (exit 0), then change
/// one pixel and expect idiff to fail (exit 2).
#[test]
fn idiff_regression_example() {
    let idiff = "idiff";
    let f = Fixture::new();
    let scene = r#"
[volume]
file = "synthetic:gauss:8"
field = "density"

[transfer]
scale = "log"
range = [-3.0, 3.0]
layers = [{ center = 0.5, width = 0.15, colormap = "inferno", emission = 10.0, absorption = 2.0 }]

[camera.main]
type = "Camera"
lens = "planar"
position = [0.5, 0.5, 2.0]
focus = [0.5, 0.5, 0.5]
up = [0.0, 1.0, 0.0]
width = [1.0, 1.0, 2.0]
resolution = [32, 32]

[[output]]
camera = "main"
path = "frame.exr"
"#;
    for run in ["a", "b"] {
        std::fs::create_dir_all(f.p(run)).unwrap();
        std::fs::write(f.p(run).join("scene.toml"), scene).unwrap();
        let o = amrcast(&["render", "-q", &f.s(&format!("{run}/scene.toml"))]);
        assert!(o.status.success(), "render {run}: {}", stderr(&o));
    }
    let (a, b) = (f.p("a/frame.exr"), f.p("b/frame.exr"));
    let run_idiff = |x: &Path, y: &Path| {
        let o =
            Command::new(idiff).args(["-fail", "1e-6", "-warn", "1e-6"]).arg(x).arg(y).output().unwrap_or_else(|e| {
                panic!("cannot run {idiff} ({e}); tools/test installs it (Debian package openimageio-tools)")
            });
        (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let (code, out) = run_idiff(&a, &b);
    assert_eq!(code, Some(0), "two renders of one scene differ:\n{out}");

    // the frame has something in it (else the comparison proves little)
    let mut im = read_exr_rgba(&b).unwrap();
    assert!(im.rgba.iter().any(|p| p[0] > 0.01));
    // one pixel changed by far more than half-float rounding
    im.pixel_mut(16, 16)[0] += 0.25;
    let c = f.p("c.exr");
    write_exr(&c, &im, &ExrOptions::default()).unwrap();
    let (code, out) = run_idiff(&a, &c);
    assert_eq!(code, Some(2), "idiff should FAIL on a changed pixel:\n{out}");
    assert!(out.contains("FAILURE"), "{out}");
}
