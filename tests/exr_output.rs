//! The EXR writer cross-checked by independent readers: OpenEXR's
//! `exrheader` and `exrmultiview` (Debian `openexr`), the PyPI `OpenEXR`
//! bindings (`tools/oracles/read_exr.py`), and OpenImageIO's `oiiotool` and
//! `idiff` (Debian `openimageio-tools`). `tools/test` installs them; a
//! missing reader FAILS these tests, it never skips them.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use amrcast::output::{
    read_exr_rgba, write_exr, write_exr_stereo, Aov, AttrValue, Compression, ExrOptions, Image, PixelType,
};
use exr::prelude::f16;
use serde_json::Value;

const W: usize = 7;
const H: usize = 5;
/// The top-left pixel: bright, and unlike any other.
const TOP_LEFT: [f32; 4] = [1000.5, 2000.25, 3000.125, 1.0];

fn run(cmd: &str, args: &[&str]) -> Output {
    Command::new(cmd)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd} ({e}): install openexr and openimageio-tools (tools/test does)"))
}

fn run_ok(cmd: &str, args: &[&str]) -> String {
    let out = run(cmd, args);
    assert!(out.status.success(), "{cmd} {args:?} failed:\n{}{}", stdout(&out), common::stderr(&out));
    stdout(&out)
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

/// PyPI OpenEXR's view of the file (the single part).
fn openexr_part(p: &Path) -> Value {
    let v: Value = serde_json::from_str(&common::oracle(&python(), "read_exr.py", &[s(p)])).unwrap();
    let parts = v["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 1, "expected a single-part file: {v}");
    parts[0].clone()
}

fn channel<'a>(part: &'a Value, name: &str) -> &'a Value {
    part["channels"].as_array().unwrap().iter().find(|c| c["name"] == name).unwrap_or_else(|| {
        panic!("no channel {name} in {:?}", channel_names(part));
    })
}

fn channel_names(part: &Value) -> Vec<String> {
    part["channels"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap().to_string()).collect()
}

fn bits(ch: &Value) -> Vec<u64> {
    ch["bits"].as_array().unwrap().iter().map(|b| b.as_u64().unwrap()).collect()
}

fn values(ch: &Value) -> Vec<f64> {
    ch["values"].as_array().unwrap().iter().map(|b| b.as_f64().expect("finite value")).collect()
}

/// The lines of `exrheader`'s channel list, e.g. `A, 16-bit floating-point, sampling 1 1`.
fn exrheader_channels(text: &str) -> Vec<String> {
    let mut lines = text.lines().skip_while(|l| !l.starts_with("channels (type chlist):")).skip(1);
    let mut out = Vec::new();
    for l in lines.by_ref() {
        if !l.starts_with("    ") {
            break;
        }
        out.push(l.trim().to_string());
    }
    out
}

fn has_line(text: &str, line: &str) {
    assert!(text.lines().any(|l| l == line), "no line {line:?} in:\n{text}");
}

/// A premultiplied gradient with the bright pixel at the top left, values
/// that half cannot hold exactly, a negative, a tiny and an overflowing one,
/// plus a depth AOV.
fn gradient(seed: f32) -> Image {
    let mut im = Image::new(W, H);
    for y in 0..H {
        for x in 0..W {
            let a = 0.3 + 0.1 * x as f32;
            let c = [0.1 * x as f32 + 0.013 * y as f32 + seed, 0.25 * y as f32 + 1.0 / 3.0, 0.07 * (x + y) as f32, a];
            *im.pixel_mut(x, y) = [c[0] * a, c[1] * a, c[2] * a, a];
        }
    }
    *im.pixel_mut(0, 0) = TOP_LEFT;
    im.pixel_mut(6, 4)[0] = 1.0e6; // beyond half: clamped to 65504
    im.pixel_mut(5, 4)[1] = -0.0123; // scene-linear may dip below zero
    im.pixel_mut(4, 4)[2] = 3.0e-7; // a half subnormal
    im.aovs.push(Aov {
        layer: "depth".into(),
        channel: "Z".into(),
        values: (0..W * H).map(|i| 10.0 + i as f32 * 0.123_456_7 + seed).collect(),
    });
    im
}

/// What the file must hold for `v`: f32 bits, or round-to-nearest-even f16
/// bits of `v` clamped to ±65504.
fn expected_bits(v: f32, pixel: PixelType) -> u64 {
    match pixel {
        PixelType::Float => v.to_bits() as u64,
        PixelType::Half => f16::from_f32(v.clamp(-65504.0, 65504.0)).to_bits() as u64,
    }
}

fn expected_rgba_bits(im: &Image, c: usize, pixel: PixelType) -> Vec<u64> {
    im.rgba.iter().map(|p| expected_bits(p[c], pixel)).collect()
}

fn stored(v: f32, pixel: PixelType) -> f32 {
    match pixel {
        PixelType::Float => v,
        PixelType::Half => f16::from_f32(v.clamp(-65504.0, 65504.0)).to_f32(),
    }
}

/// `oiiotool --dumpdata`: per pixel (x, y) the printed channel values.
fn oiio_pixels(p: &Path) -> Vec<((usize, usize), Vec<f64>)> {
    run_ok("oiiotool", &["--dumpdata", s(p)])
        .lines()
        .filter_map(|l| l.trim().strip_prefix("Pixel ("))
        .map(|l| {
            let (xy, vals) = l.split_once("):").unwrap();
            let (x, y) = xy.split_once(", ").unwrap();
            let vals = vals.split_whitespace().map(|v| v.parse().unwrap()).collect();
            ((x.parse().unwrap(), y.parse().unwrap()), vals)
        })
        .collect()
}

fn mono_roundtrip(pixel: PixelType) {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("gradient.exr");
    let im = gradient(0.0);
    write_exr(&p, &im, &ExrOptions { pixel, ..ExrOptions::default() }).unwrap();
    assert!(common::no_leftovers(d.path()).is_empty());

    let (bits_word, oiio_type) = match pixel {
        PixelType::Half => ("16-bit floating-point", "half/half/half/half/float"),
        PixelType::Float => ("32-bit floating-point", "float"),
    };

    // exrheader (OpenEXR C++)
    let hdr = run_ok("exrheader", &[s(&p)]);
    assert_eq!(
        exrheader_channels(&hdr),
        ["A", "B", "G", "R"]
            .iter()
            .map(|c| format!("{c}, {bits_word}, sampling 1 1"))
            .chain(["depth.Z, 32-bit floating-point, sampling 1 1".to_string()])
            .collect::<Vec<_>>(),
        "{hdr}"
    );
    has_line(&hdr, "compression (type compression): zip, multi-scanline blocks");
    has_line(&hdr, "dataWindow (type box2i): (0 0) - (6 4)");
    has_line(&hdr, "displayWindow (type box2i): (0 0) - (6 4)");
    has_line(&hdr, "lineOrder (type lineOrder): increasing y");
    has_line(&hdr, "pixelAspectRatio (type float): 1");
    has_line(&hdr, &format!("software (type string): \"amrcast {}\"", env!("CARGO_PKG_VERSION")));
    assert!(!hdr.contains("multiView"), "{hdr}");

    // PyPI OpenEXR: every sample, bit for bit
    let part = openexr_part(&p);
    assert_eq!(channel_names(&part), ["A", "B", "G", "R", "depth.Z"]);
    assert_eq!(part["header"]["compression"], "ZIP_COMPRESSION");
    assert_eq!(part["header"]["lineOrder"], "INCREASING_Y");
    assert_eq!(part["header"]["dataWindow"], serde_json::json!([[0, 0], [6, 4]]));
    assert_eq!(part["header"]["displayWindow"], part["header"]["dataWindow"]);
    assert_eq!(part["header"]["pixelAspectRatio"], 1.0);
    for (c, name) in ["R", "G", "B", "A"].iter().enumerate() {
        let ch = channel(&part, name);
        assert_eq!(ch["type"], if pixel == PixelType::Half { "HALF" } else { "FLOAT" });
        assert_eq!(ch["shape"], serde_json::json!([H, W]), "shape is [height, width]");
        assert_eq!(ch["pLinear"], false);
        assert_eq!(bits(ch), expected_rgba_bits(&im, c, pixel), "channel {name}");
        // the bright pixel is the first sample: x = 0, y = 0 (top left)
        assert_eq!(values(ch)[0], stored(TOP_LEFT[c], pixel) as f64);
    }
    let z = channel(&part, "depth.Z");
    assert_eq!(z["type"], "FLOAT");
    assert_eq!(bits(z), im.aovs[0].values.iter().map(|v| v.to_bits() as u64).collect::<Vec<_>>());
    if pixel == PixelType::Half {
        // clamped, not overflowed: 65504 = 0x7bff, never Inf (0x7c00) or NaN
        assert_eq!(bits(channel(&part, "R"))[W * H - 1], 0x7bff);
        for name in ["R", "G", "B", "A"] {
            assert!(bits(channel(&part, name)).iter().all(|b| b & 0x7c00 != 0x7c00), "{name}");
        }
    }

    // OpenImageIO
    let info = run_ok("oiiotool", &["--info", "-v", s(&p)]);
    let list = match pixel {
        PixelType::Half => "channel list: R (half), G (half), B (half), A (half), depth.Z (float)",
        PixelType::Float => "channel list: R, G, B, A, depth.Z",
    };
    assert!(info.contains(list), "{info}");
    assert!(info.contains(&format!("{W} x    {H}, 5 channel, {oiio_type} openexr")), "{info}");
    assert!(info.contains("compression: \"zip\""), "{info}");
    assert!(info.contains(&format!("software: \"amrcast {}\"", env!("CARGO_PKG_VERSION"))), "{info}");
    let px = oiio_pixels(&p);
    assert_eq!(px.len(), W * H);
    for ((x, y), vals) in px {
        let want = im.pixel(x, y);
        // oiiotool prints 9 decimals: R G B A depth.Z
        for c in 0..4 {
            let w = stored(want[c], pixel) as f64;
            assert!((vals[c] - w).abs() <= 1e-9 * w.abs().max(1.0), "oiiotool ({x}, {y}) channel {c}: {vals:?}");
        }
        let z = im.aovs[0].values[im.index(x, y)] as f64;
        assert!((vals[4] - z).abs() <= 1e-9 * z.abs(), "oiiotool ({x}, {y}) Z: {vals:?}");
    }

    // and our own reader gives back what the readers above saw
    let back = read_exr_rgba(&p).unwrap();
    assert_eq!((back.width, back.height), (W, H));
    for (i, (a, b)) in back.rgba.iter().zip(&im.rgba).enumerate() {
        for c in 0..4 {
            assert_eq!(a[c], stored(b[c], pixel), "pixel {i} channel {c}");
        }
    }
    assert_eq!(back.aovs, im.aovs);
}

#[test]
fn mono_half_matches_independent_readers() {
    mono_roundtrip(PixelType::Half);
}

#[test]
fn mono_float_matches_independent_readers() {
    mono_roundtrip(PixelType::Float);
}

#[test]
fn compressions_are_what_the_readers_see() {
    let d = tempfile::tempdir().unwrap();
    let im = gradient(0.0);
    for (compression, exrheader_name, py_name) in [
        (Compression::Zip, "zip, multi-scanline blocks", "ZIP_COMPRESSION"),
        (Compression::Piz, "piz", "PIZ_COMPRESSION"),
        (Compression::None, "none", "NO_COMPRESSION"),
        (Compression::Dwaa, "dwa, small scanline blocks", "DWAA_COMPRESSION"),
    ] {
        for pixel in [PixelType::Half, PixelType::Float] {
            let p = d.path().join(format!("{py_name}-{pixel:?}.exr"));
            write_exr(&p, &im, &ExrOptions { pixel, compression, ..ExrOptions::default() }).unwrap();
            has_line(&run_ok("exrheader", &[s(&p)]), &format!("compression (type compression): {exrheader_name}"));
            let part = openexr_part(&p);
            assert_eq!(part["header"]["compression"], py_name);
            for (c, name) in ["R", "G", "B", "A"].iter().enumerate() {
                let ch = channel(&part, name);
                if compression == Compression::Dwaa && c < 3 {
                    // lossy on colour: close, not exact
                    for (i, (got, px)) in values(ch).iter().zip(&im.rgba).enumerate() {
                        let want = stored(px[c], pixel) as f64;
                        assert!(
                            (got - want).abs() <= 0.02 * want.abs() + 1e-3,
                            "{py_name} {pixel:?} {name} sample {i}: {got} vs {want}"
                        );
                    }
                } else {
                    assert_eq!(bits(ch), expected_rgba_bits(&im, c, pixel), "{py_name} {pixel:?} {name}");
                }
            }
            let z = channel(&part, "depth.Z");
            assert_eq!(bits(z), im.aovs[0].values.iter().map(|v| v.to_bits() as u64).collect::<Vec<_>>());
        }
    }
    assert!(common::no_leftovers(d.path()).is_empty());
}

/// Our reader against a file OpenImageIO wrote: the pixel `oiiotool` fills
/// at x=0, y=0 is our pixel (0, 0), the top left.
#[test]
fn reader_sees_top_left_of_an_oiio_file() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("tl.exr");
    run_ok(
        "oiiotool",
        &[
            "--pattern",
            "constant:color=0,0,0,1",
            "5x3",
            "4",
            "--fill:color=9,8,7,0.5",
            "1x1+0+0",
            "-d",
            "half",
            "-o",
            s(&p),
        ],
    );
    let im = read_exr_rgba(&p).unwrap();
    assert_eq!((im.width, im.height), (5, 3));
    assert_eq!(im.pixel(0, 0), [9.0, 8.0, 7.0, 0.5]);
    assert!(im.rgba[1..].iter().all(|px| *px == [0.0, 0.0, 0.0, 1.0]));
}

#[test]
fn stereo_is_exrmultiview_layout() {
    let d = tempfile::tempdir().unwrap();
    let left = gradient(0.0);
    let mut right = gradient(0.5);
    *right.pixel_mut(0, 0) = [1.0, 2.0, 4.0, 0.5];
    let ours = d.path().join("ours.exr");
    write_exr_stereo(&ours, &left, &right, &ExrOptions::default()).unwrap();

    let expected_channels =
        ["A", "B", "G", "R", "depth.left.Z", "depth.right.Z", "right.A", "right.B", "right.G", "right.R"];
    let hdr = run_ok("exrheader", &[s(&ours)]);
    let kind = |c: &str| if c.contains("Z") { "32-bit" } else { "16-bit" };
    assert_eq!(
        exrheader_channels(&hdr),
        expected_channels.iter().map(|c| format!("{c}, {} floating-point, sampling 1 1", kind(c))).collect::<Vec<_>>()
    );
    assert!(hdr.contains("multiView (type stringvector):\n    \"left\"\n    \"right\"\n"), "{hdr}");
    has_line(&hdr, "dataWindow (type box2i): (0 0) - (6 4)");
    has_line(&hdr, "lineOrder (type lineOrder): increasing y");

    let part = openexr_part(&ours);
    assert_eq!(channel_names(&part), expected_channels);
    assert_eq!(part["header"]["multiView"], serde_json::json!(["left", "right"]));
    for (prefix, view, im) in [("", "left", &left), ("right.", "right", &right)] {
        for (c, name) in ["R", "G", "B", "A"].iter().enumerate() {
            let ch = channel(&part, &format!("{prefix}{name}"));
            assert_eq!(ch["type"], "HALF");
            assert_eq!(bits(ch), expected_rgba_bits(im, c, PixelType::Half), "{prefix}{name}");
        }
        let z = channel(&part, &format!("depth.{view}.Z"));
        assert_eq!(bits(z), im.aovs[0].values.iter().map(|v| v.to_bits() as u64).collect::<Vec<_>>());
    }
    assert_eq!(values(channel(&part, "right.B"))[0], 4.0, "right view's top-left pixel");

    let info = run_ok("oiiotool", &["--info", "-v", s(&ours)]);
    assert!(info.contains("multiView: \"left\", \"right\""), "{info}");
    assert!(info.contains("10 channel"), "{info}");

    // OpenEXR's own exrmultiview, from two mono files, makes the same layout
    let (l, r, theirs) = (d.path().join("l.exr"), d.path().join("r.exr"), d.path().join("theirs.exr"));
    write_exr(&l, &left, &ExrOptions::default()).unwrap();
    write_exr(&r, &right, &ExrOptions::default()).unwrap();
    run_ok("exrmultiview", &["-z", "zip", "left", s(&l), "right", s(&r), s(&theirs)]);
    let their_hdr = run_ok("exrheader", &[s(&theirs)]);
    assert_eq!(exrheader_channels(&their_hdr), exrheader_channels(&hdr));
    assert!(their_hdr.contains("multiView (type stringvector):\n    \"left\"\n    \"right\"\n"), "{their_hdr}");
    assert_eq!(channel_names(&openexr_part(&theirs)), expected_channels);
    for args in [vec![s(&ours), s(&theirs)], vec!["-a", s(&ours), s(&theirs)]] {
        let o = run("idiff", &args);
        assert_eq!(o.status.code(), Some(0), "idiff {args:?}:\n{}", stdout(&o));
    }
    // ... and idiff does look at the right view: change one right pixel
    let mut right2 = right.clone();
    right2.pixel_mut(3, 2)[1] += 0.5;
    let ours2 = d.path().join("ours2.exr");
    write_exr_stereo(&ours2, &left, &right2, &ExrOptions::default()).unwrap();
    let o = run("idiff", &[s(&ours2), s(&theirs)]);
    assert_eq!(o.status.code(), Some(2), "idiff must fail on a right-view difference:\n{}", stdout(&o));

    // our reader on OpenEXR's file: the default (left) view
    let back = read_exr_rgba(&theirs).unwrap();
    assert_eq!(back.pixel(0, 0), TOP_LEFT.map(|v| stored(v, PixelType::Half)));
    assert_eq!(back.aovs, left.aovs);
    assert!(common::no_leftovers(d.path()).is_empty());
}

#[test]
fn custom_attributes_reach_the_header() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("attrs.exr");
    let m = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [1.5, -2.0, 3.25, 1.0]];
    let opts = ExrOptions {
        attributes: vec![
            ("amrcast/frame".into(), AttrValue::Int(12)),
            ("amrcast/scene".into(), AttrValue::String("galaxy – stéréo".into())),
            ("amrcast/exposure".into(), AttrValue::Float(0.5)),
            ("amrcast/time".into(), AttrValue::Double(0.1)),
            ("amrcast/focus".into(), AttrValue::V3f([0.5, 0.25, -1.0])),
            ("amrcast/fields".into(), AttrValue::StringVector(vec!["density".into(), "temperature".into()])),
            ("worldToCamera".into(), AttrValue::M44f(m)),
            ("comments".into(), AttrValue::String("test".into())),
        ],
        ..ExrOptions::default()
    };
    write_exr(&p, &gradient(0.0), &opts).unwrap();
    let hdr = run_ok("exrheader", &[s(&p)]);
    has_line(&hdr, "amrcast/frame (type int): 12");
    has_line(&hdr, "amrcast/exposure (type float): 0.5");
    has_line(&hdr, "amrcast/time (type double): 0.1");
    has_line(&hdr, "amrcast/focus (type v3f): (0.5 0.25 -1)");
    has_line(&hdr, "comments (type string): \"test\"");
    assert!(hdr.contains("amrcast/fields (type stringvector):\n    \"density\"\n    \"temperature\"\n"), "{hdr}");
    assert!(
        hdr.contains("worldToCamera (type m44f):\n   (1 0 0 0\n    0 1 0 0\n    0 0 1 0\n    1.5 -2 3.25 1)"),
        "{hdr}"
    );
    let h = &openexr_part(&p)["header"];
    assert_eq!(h["amrcast/frame"], 12);
    assert_eq!(h["amrcast/scene"], "galaxy – stéréo", "strings are stored as UTF-8");
    assert_eq!(h["amrcast/time"], serde_json::json!([0.1]));
    assert_eq!(h["amrcast/focus"], serde_json::json!([0.5, 0.25, -1.0]));
    assert_eq!(h["amrcast/fields"], serde_json::json!(["density", "temperature"]));
    assert_eq!(h["worldToCamera"], serde_json::json!(m));
}

#[test]
fn non_finite_input_is_refused_and_leaves_nothing() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("bad.exr");
    let mut im = gradient(0.0);
    im.pixel_mut(3, 1)[1] = f32::NAN;
    im.pixel_mut(5, 2)[0] = f32::INFINITY;
    let e = format!("{:#}", write_exr(&p, &im, &ExrOptions::default()).unwrap_err());
    assert!(e.contains(&format!("cannot write {}", p.display())), "{e}");
    assert!(e.contains("pixel (x=3, y=1) channel G is NaN"), "{e}");
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);

    // an AOV too, and in the right view of a stereo pair
    let mut right = gradient(0.0);
    right.aovs[0].values[W + 2] = f32::NEG_INFINITY;
    let e = format!("{:#}", write_exr_stereo(&p, &gradient(0.0), &right, &ExrOptions::default()).unwrap_err());
    assert!(e.contains("right view: AOV depth.Z pixel (x=2, y=1) is -inf"), "{e}");

    // a failed write keeps the file that was there
    write_exr(&p, &gradient(0.0), &ExrOptions::default()).unwrap();
    let before = std::fs::read(&p).unwrap();
    assert!(write_exr(&p, &im, &ExrOptions::default()).is_err());
    assert_eq!(std::fs::read(&p).unwrap(), before);
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
}

#[test]
fn bad_shapes_and_places_are_refused() {
    let e = format!(
        "{:#}",
        write_exr(Path::new("/proc/amrcast-exr-test/y.exr"), &gradient(0.0), &ExrOptions::default()).unwrap_err()
    );
    assert!(e.contains("cannot write /proc/amrcast-exr-test/y.exr"), "{e}");

    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.exr");
    let e = format!("{:#}", write_exr(&p, &Image::new(0, 3), &ExrOptions::default()).unwrap_err());
    assert!(e.contains("width and height must be > 0"), "{e}");
    let mut short = gradient(0.0);
    short.rgba.pop();
    assert!(write_exr(&p, &short, &ExrOptions::default()).is_err());
    let e =
        format!("{:#}", write_exr_stereo(&p, &gradient(0.0), &Image::new(3, 3), &ExrOptions::default()).unwrap_err());
    assert!(e.contains("left view is 7x5 but right view is 3x3"), "{e}");
    let e = format!("{:#}", write_exr(d.path(), &gradient(0.0), &ExrOptions::default()).unwrap_err());
    assert!(e.contains("is a directory"), "{e}");
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
}

/// DWAA is lossy (DCT on 8x8 blocks of R, G, B): on an image larger than a
/// block, OpenEXR decodes the exr crate's encoding to within a small error;
/// A and the AOV stay exact.
#[test]
fn dwaa_decodes_close_in_openexr() {
    let d = tempfile::tempdir().unwrap();
    let (w, h) = (96, 64);
    let mut im = Image::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
            let a = 0.5 + 0.5 * fx;
            *im.pixel_mut(x, y) = [a * (0.2 + fx), a * (1.5 * fy * fy), a * (0.5 + 0.3 * (6.0 * fx).sin()), a];
        }
    }
    im.aovs.push(Aov {
        layer: "depth".into(),
        channel: "Z".into(),
        values: (0..w * h).map(|i| i as f32 * 0.01).collect(),
    });
    for pixel in [PixelType::Half, PixelType::Float] {
        let p = d.path().join(format!("dwaa-{pixel:?}.exr"));
        write_exr(&p, &im, &ExrOptions { pixel, compression: Compression::Dwaa, ..ExrOptions::default() }).unwrap();
        let part = openexr_part(&p);
        assert_eq!(part["header"]["compression"], "DWAA_COMPRESSION");
        let mut worst = 0.0f64;
        for (c, name) in ["R", "G", "B"].iter().enumerate() {
            for (got, px) in values(channel(&part, name)).iter().zip(&im.rgba) {
                let want = px[c] as f64;
                worst = worst.max((got - want).abs() / want.abs().max(0.05));
            }
        }
        eprintln!("DWAA {pixel:?}: worst relative error {worst:.2e}");
        assert!(worst < 0.02, "DWAA {pixel:?}: worst relative error {worst}");
        assert_eq!(bits(channel(&part, "A")), expected_rgba_bits(&im, 3, pixel));
        assert_eq!(
            bits(channel(&part, "depth.Z")),
            im.aovs[0].values.iter().map(|v| v.to_bits() as u64).collect::<Vec<_>>()
        );
    }
}

/// Apertures out of the resolution's proportion make non-square pixels:
/// `pixelAspectRatio` records them (OpenEXR: a pixel's width over its
/// height), as exrheader reads it; square pixels keep 1.
#[test]
fn non_square_pixels_are_recorded_as_the_pixel_aspect_ratio() {
    let d = tempfile::tempdir().unwrap();
    let aspect = |apertures: &str| {
        let text = common::gauss_scene(&format!(
            "[camera.main]\ntype = \"Camera\"\nlens = \"perspective\"\nposition = [0.5, 0.5, 2.5]\nfocus = [0.5, 0.5, 0.5]\n\
             resolution = [32, 16]\n{apertures}\n[[output]]\ncamera = \"main\"\npath = \"f.exr\"\n"
        ));
        let p = d.path().join("s.toml");
        std::fs::write(&p, text).unwrap();
        let o = common::amrcast(&["render", p.to_str().unwrap(), "--force", "-q"]);
        assert!(o.status.success(), "{}", common::stderr(&o));
        let meta = exr::meta::MetaData::read_from_file(d.path().join("f.exr"), false).unwrap();
        let hdr = run_ok("exrheader", &[d.path().join("f.exr").to_str().unwrap()]);
        (meta.headers[0].shared_attributes.pixel_aspect, hdr)
    };
    // Square apertures on a 2:1 frame: each pixel half as wide as tall.
    let (a, hdr) = aspect("horizontal_aperture = 20.0\nvertical_aperture = 20.0");
    assert_eq!(a, 0.5);
    assert!(hdr.contains("pixelAspectRatio (type float): 0.5"), "{hdr}");
    // The scene's frame rate as OpenEXR's framesPerSecond (the default 24).
    assert!(hdr.contains("framesPerSecond (type rational): 24/1"), "{hdr}");
    assert_eq!(aspect("horizontal_aperture = 20.0").0, 1.0);
}
