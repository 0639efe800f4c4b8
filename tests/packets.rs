//! The packet kernel (AVX2 lanes along a ray, `render/packet.rs`) against
//! the scalar reference: every scene of scenes/ and the hard cases agree to
//! the stated tolerance (docs/rendering.md): per pixel and channel, within
//! 1e-5 of the image's peak, and 1e-5 relative L1 over the image; depth
//! and optical depth likewise.

mod common;

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::camera::{Camera, Frame, Lens, Planar};
use amrcast::output::image::Image;
use amrcast::render::{prepare, render, render_with, AovRequest, Integrator, Kernel};
use amrcast::scene::Shot;
use amrcast::transfer::{TransferFunction, TransferSpec};

/// Per-pixel tolerance relative to the peak, and relative L1.
const TOL_MAX: f64 = 1e-5;
const TOL_L1: f64 = 1e-5;

fn tf(toml_text: &str) -> TransferFunction {
    let spec: TransferSpec = toml::from_str(toml_text).unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

fn kernels(it: Integrator) -> [Integrator; 2] {
    [Integrator { kernel: Kernel::Packets, ..it }, Integrator { kernel: Kernel::Scalar, ..it }]
}

/// Relative L1 and largest difference relative to the peak, over RGBA.
fn compare(a: &Image, b: &Image) -> (f64, f64) {
    let (mut d1, mut n1, mut dmax, mut peak) = (0f64, 0f64, 0f64, 0f64);
    for (p, q) in a.rgba.iter().flatten().zip(b.rgba.iter().flatten()) {
        let d = (*p as f64 - *q as f64).abs();
        d1 += d;
        n1 += (*q as f64).abs();
        dmax = dmax.max(d);
        peak = peak.max((*q as f64).abs());
    }
    (if n1 > 0.0 { d1 / n1 } else { d1 }, if peak > 0.0 { dmax / peak } else { dmax })
}

fn assert_agree(what: &str, a: &Image, b: &Image) {
    let (l1, max) = compare(a, b);
    assert!(l1 <= TOL_L1 && max <= TOL_MAX, "{what}: packets vs scalar: rel L1 {l1:.2e}, max {max:.2e} of the peak");
}

#[test]
fn this_machine_runs_the_packet_kernel() {
    // The comparisons below would compare the scalar path with itself on a
    // CPU without AVX2 and FMA: say so instead of passing quietly.
    if cfg!(target_arch = "x86_64") {
        assert!(Kernel::Packets.packets(), "this x86-64 CPU lacks AVX2/FMA: the packet kernel is not exercised");
    }
}

#[test]
fn every_example_scene_agrees_with_the_scalar_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let examples = common::example_scenes::load_all(tmp.path(), 8);
    for ex in &examples {
        let (path, scene, h, vol) = (&ex.path, &ex.scene, &ex.hierarchy, &ex.volume);
        let f = &scene.file;
        let o = &f.output[0];
        let frame = scene.output_frames(0).unwrap()[0];
        let cams = match scene.shot(&o.camera, frame, (h.domain_left, h.domain_right)).unwrap() {
            Shot::Mono(c) => vec![c],
            Shot::Stereo { eyes, .. } => eyes.to_vec(),
        };
        let req = AovRequest { depth: true, optical_depth: true, transmittance: false, depth_opacity: 0.5 };
        for cam in cams {
            let [p, s] = kernels(scene.integrator());
            let (a, b) = (
                render_with(vol, &cam, &p, &req, false).unwrap().0,
                render_with(vol, &cam, &s, &req, false).unwrap().0,
            );
            assert_agree(&path.display().to_string(), &a, &b);
            for (x, y) in a.aovs.iter().zip(&b.aovs) {
                let worst = x.values.iter().zip(&y.values).map(|(u, v)| (u - v).abs() as f64 / v.abs().max(1.0) as f64);
                let worst = worst.fold(0.0, f64::max);
                assert!(worst < 1e-4, "{}: AOV {}: differs by {worst:.2e}", path.display(), x.layer);
            }
        }
    }
    assert!(examples.len() >= 5, "found only {} scenes", examples.len());
}

fn oblique(res: usize) -> Camera {
    let frame = Frame::new([0.6, -0.35, -0.72], [0.0, 1.0, 0.0]).unwrap();
    Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [1.8, 1.8, 2.0] }), [res, res])
}

fn check(what: &str, h: &Hierarchy, t: &str, it: Integrator) {
    let vol = prepare(h, "density", tf(t)).unwrap();
    let cam = oblique(48);
    let [p, s] = kernels(it);
    let (a, b) = (render(&vol, &cam, &p, false).unwrap().0, render(&vol, &cam, &s, false).unwrap().0);
    assert!(a.rgba.iter().flatten().all(|v| v.is_finite()), "{what}: non-finite pixel");
    assert_agree(what, &a, &b);
}

#[test]
fn the_hard_cases_agree_with_the_scalar_reference() {
    let h = synthetic::generate("gauss:32", &Selection::all()).unwrap();
    let exact = Integrator { min_transmittance: 0.0, ..Default::default() };
    let layers = |w: f64, a: f64| {
        format!(
            "scale = \"log\"\nrange = [-3.5, 3.5]\nlayers = [\
             {{ center = -2.0, width = {w}, color = [1, 0.5, 0.2], emission = 100.0, absorption = {a} }}, \
             {{ center = -0.5, width = {w}, color = [0.2, 1, 0.5], emission = 400.0, absorption = {a} }}, \
             {{ center = 1.0, width = {w}, color = [0.5, 0.2, 1], emission = 800.0, absorption = {a} }}, \
             {{ center = 2.5, width = {w}, color = [1, 1, 1], emission = 1600.0, absorption = {a} }}]"
        )
    };
    check("narrow layers", &h, &layers(0.007, 50.0), exact);
    check("wide layers", &h, &layers(0.15, 2.0), exact);
    check("opaque layers (huge κΔ)", &h, &layers(0.15, 1e5), Integrator::default());
    let cmap =
        "scale = \"log\"\nrange = [-3.5, 3.5]\ncolormap = { name = \"inferno\", emission = 1.0, absorption = 0.5 }";
    check("dense colormap", &h, cmap, exact);
    check("dense colormap, early termination", &h, &cmap.replace("0.5 }", "400.0 }"), Integrator::default());
    check(
        "range inside the data (ends outside)",
        &h,
        "scale = \"log\"\nrange = [-1.0, 1.0]\ncolormap = { name = \"viridis\", emission = 1.0, absorption = 2.0 }",
        exact,
    );
    check(
        "emission-only projection",
        &h,
        "scale = \"linear\"\nrange = [0.0, 1e4]\nmode = \"emission-only\"\n\
         points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 1e4, emission = [1e4, 1e4, 1e4], absorption = 0.0 }]",
        exact,
    );
    // NaN, infinities, zeros, negatives and subnormals in the data.
    let mut bad = h.clone();
    for (i, x) in bad.fields[0].levels[1][0].iter_mut().enumerate() {
        *x = [f32::NAN, f32::INFINITY, 0.0, -1.0, 1e-42, *x, *x][i % 7];
    }
    check("NaN and subnormal data", &bad, cmap, exact);
}

/// A narrow layer's flank magnifies an ulp of a sample (d ln κ / ds reaches
/// 60 here), and along a ray down a column of constant value every segment
/// carries the same error: the lanes' trilinear samples must be the scalar
/// kernel's bits (an FMA in the lanes' interpolation made 1e-4 of the
/// peak next to Inf cells).
#[test]
fn a_narrow_layers_flank_sees_the_scalar_kernels_samples() {
    // Constant along z (the view), a ramp across the layer's flank in x.
    let h = common::unit_cube(8, &|p| 30.0 + 0.4 * p[0]);
    let vol = prepare(
        &h,
        "density",
        tf("scale = \"linear\"\nrange = [29.0, 32.0]\ncolormap = { name = \"viridis\", emission = 0.2, absorption = 0.1 }\n\
            layers = [{ center = 30.0, width = 0.05, color = [1, 0, 0], emission = 40.0, absorption = 4.0 }]"),
    )
    .unwrap();
    let frame = Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
    let cam = Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [1.0, 1.0, 2.0] }), [96, 8]);
    let [p, s] = kernels(Integrator { min_transmittance: 0.0, ..Default::default() });
    let (a, b) = (render(&vol, &cam, &p, false).unwrap().0, render(&vol, &cam, &s, false).unwrap().0);
    assert_agree("a narrow layer's flank", &a, &b);
}

/// Axis-aligned emission-only projections take whole bricks in closed form
/// in the packet kernel (`render/column.rs`); the scalar kernel marches
/// them. Along every axis and both ways, with the slab ending inside the
/// volume, with a knot inside the data's range (some bricks marched, some
/// not), on NaN data and in log scale, the two agree.
#[test]
fn axis_aligned_projections_in_closed_form_agree_with_the_march() {
    let h = synthetic::generate("gauss:32", &Selection::all()).unwrap();
    let linear = "scale = \"linear\"\nrange = [0.0, 1e4]\nmode = \"emission-only\"\n\
         points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 1e4, emission = [1e4, 5e3, 1e3], absorption = 0.0 }]";
    let bent = "scale = \"linear\"\nrange = [0.0, 1e4]\nmode = \"emission-only\"\n\
         points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 0.05, emission = [1, 1, 1], absorption = 0.0 }, \
         { value = 1e4, emission = [1e4, 5e3, 1e3], absorption = 0.0 }]";
    let log = "scale = \"log\"\nrange = [-3.5, 3.5]\nmode = \"emission-only\"\n\
         points = [{ value = -3.5, emission = [0, 0, 0], absorption = 0.0 }, { value = 3.5, emission = [7, 7, 7], absorption = 0.0 }]";
    let mut nan = h.clone();
    for (i, x) in nan.fields[0].levels[1][0].iter_mut().enumerate() {
        if i % 97 == 0 {
            *x = f32::NAN;
        }
    }
    let face = |forward: [f64; 3], up: [f64; 3], depth: f64| {
        let frame = Frame::new(forward, up).unwrap();
        Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [1.2, 1.2, depth] }), [40, 40])
    };
    let views = [
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
    ];
    // At step density 4 the march takes about a hundred samples per ray;
    // the closed form one per brick (bricks whose extrapolated values at
    // the domain's faces dip below the range, where the emission bends to
    // zero, are marched).
    let it = Integrator { step_density: 4.0, ..Default::default() };
    for (what, data, t) in
        [("linear", &h, linear), ("knot inside", &h, bent), ("NaN data", &nan, linear), ("log", &h, log)]
    {
        let vol = prepare(data, "density", tf(t)).unwrap();
        for (forward, up) in views {
            // A slab through the whole volume, and one ending inside it.
            for depth in [2.0, 0.37] {
                let cam = face(forward, up, depth);
                let [p, s] = kernels(it);
                let ((a, sa), (b, sb)) =
                    (render(&vol, &cam, &p, false).unwrap(), render(&vol, &cam, &s, false).unwrap());
                assert_agree(&format!("{what}, view {forward:?}, slab {depth}"), &a, &b);
                // The closed form ran: far fewer field evaluations.
                if what == "linear" && depth == 2.0 {
                    assert!(
                        sa.samples * 5 < sb.samples,
                        "{what} {forward:?}: {} vs {} samples",
                        sa.samples,
                        sb.samples
                    );
                }
            }
        }
    }
}
