//! Coarser steps where the field is smooth (`bricks::step_scale`,
//! docs/rendering.md): which bricks take them, that the images stay within
//! the error the scale is chosen for, that the error still falls at second
//! order, and that `adaptive_step = false` is the uniform lattice.

mod common;

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::camera::{Camera, Frame, Lens, Planar};
use amrcast::render::bricks::{step_scale, SHARP_STEP_SCALE};
use amrcast::render::{prepare, render, Integrator, Volume};
use amrcast::transfer::{TransferFunction, TransferSpec};

fn tf(toml_text: &str) -> TransferFunction {
    TransferFunction::from_spec(&toml::from_str::<TransferSpec>(toml_text).unwrap()).unwrap()
}

/// The error study's dense class: a colormap over the whole log range.
const DENSE: &str =
    "scale = \"log\"\nrange = [-3.5, 3.5]\ncolormap = { name = \"inferno\", emission = 1.0, absorption = 0.5 }";

fn oblique(res: usize) -> Camera {
    let frame = Frame::new([0.6, -0.35, -0.72], [0.0, 1.0, 0.0]).unwrap();
    Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [1.6, 1.6, 2.0] }), [res, res])
}

/// How many of the volume's bricks with data take each scale (1, 2, 4).
fn scales(vol: &Volume) -> [usize; 3] {
    let mut n = [0; 3];
    for vb in vol.bricks.iter().flatten() {
        n[(vb.step_scale as usize).trailing_zeros() as usize] += 1;
    }
    n
}

fn it(density: f64, adaptive_step: bool) -> Integrator {
    Integrator { step_density: density, min_transmittance: 0.0, adaptive_step, ..Default::default() }
}

/// Relative L1 over RGB and the largest difference relative to the peak.
fn errors(test: &[[f32; 4]], reference: &[[f32; 4]]) -> (f64, f64) {
    let (mut num, mut den, mut max, mut peak) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (t, r) in test.iter().zip(reference) {
        for c in 0..3 {
            let d = (t[c] - r[c]).abs() as f64;
            num += d;
            den += r[c].abs() as f64;
            max = max.max(d);
            peak = peak.max(r[c].abs() as f64);
        }
    }
    (num / den, max / peak)
}

#[test]
fn smooth_data_takes_coarser_steps_turbulent_data_keeps_most_of_its_own() {
    let gauss = prepare(&synthetic::generate("gauss:64", &Selection::all()).unwrap(), "density", tf(DENSE)).unwrap();
    let [one, two, four] = scales(&gauss);
    println!("gauss:64 bricks at scales 1, 2, 4: {one}, {two}, {four}");
    assert!(two + four > 4 * one, "the smooth blob's bricks take coarser steps: {one}, {two}, {four}");
    let turb =
        prepare(&synthetic::generate("turbulence:16", &Selection::all()).unwrap(), "density", tf(DENSE)).unwrap();
    let [one, two, four] = scales(&turb);
    println!("turbulence:16 bricks at scales 1, 2, 4: {one}, {two}, {four}");
    assert!(one > two + four, "most turbulent bricks keep their step: {one}, {two}, {four}");
}

#[test]
fn scales_are_refused_where_the_bound_does_not_hold() {
    let h = synthetic::generate("gauss:64", &Selection::all()).unwrap();
    // Narrow layers: sharp (refined) bricks take half the step, and only
    // they take less than the whole.
    let narrow = "scale = \"log\"\nrange = [-3.5, 3.5]\nlayers = [{ center = 1.0, width = 0.007, color = [1, 1, 1], \
                  emission = 100.0, absorption = 20.0 }]";
    let vol = prepare(&h, "density", tf(narrow)).unwrap();
    let mut sharp = 0;
    for vb in vol.bricks.iter().flatten() {
        if vb.sharp_blocks.is_some() {
            sharp += 1;
            assert_eq!(vb.step_scale, SHARP_STEP_SCALE, "a sharp brick's scale");
        } else {
            assert!(vb.step_scale >= 1.0, "a brick without sharp blocks took scale {}", vb.step_scale);
        }
    }
    assert!(sharp > 0, "the narrow layer makes bricks sharp");
    // Emission-only: a projection along an axis stays exact.
    let projection = "scale = \"linear\"\nrange = [0.0, 1e4]\nmode = \"emission-only\"\npoints = [{ value = 0.0, \
                      emission = [0, 0, 0], absorption = 0.0 }, { value = 1e4, emission = [1e4, 1e4, 1e4], absorption = 0.0 }]";
    let vol = prepare(&h, "density", tf(projection)).unwrap();
    assert_eq!(scales(&vol)[1..], [0, 0], "emission-only bricks keep their step");
    // Values past the end of a range whose function does not go to zero
    // there meet a jump: no bound, no scale, however gently the field bends.
    let linear = common::unit_cube(16, &|p| 1.2 + p[0] * p[0] + 0.1 * p[1]);
    let clipped =
        "scale = \"linear\"\nrange = [0.0, 2.0]\npoints = [{ value = 0.0, emission = [1, 1, 1], absorption = 1.0 }, \
                   { value = 2.0, emission = [1, 1, 1], absorption = 1.0 }]";
    let vol = prepare(&linear, "density", tf(clipped)).unwrap();
    assert!(vol.bricks.iter().flatten().all(|vb| vb.step_scale == 1.0), "the range's end cuts the field");
    // Inside the range a constant transfer function has no slope: the
    // widest scale.
    let inside = clipped.replace("[0.0, 2.0]\n", "[0.0, 4.0]\n").replace("value = 2.0", "value = 4.0");
    let vol = prepare(&linear, "density", tf(&inside)).unwrap();
    assert!(vol.bricks.iter().flatten().all(|vb| vb.step_scale == 4.0), "a constant transfer function takes scale 4");
    // A NaN vertex: no bound.
    let mut vb = (**vol.bricks.iter().flatten().next().unwrap()).clone();
    vb.values[5] = f32::NAN;
    assert_eq!(step_scale(&vb, &tf(&inside)), 1.0);
}

#[test]
fn coarser_steps_stay_within_the_error_they_are_chosen_for_and_converge_at_second_order() {
    let h: Hierarchy = synthetic::generate("gauss:64", &Selection::all()).unwrap();
    let vol = prepare(&h, "density", tf(DENSE)).unwrap();
    let cam = oblique(48);
    let (reference, _) = render(&vol, &cam, &it(32.0, false), false).unwrap();
    let (uniform, su) = render(&vol, &cam, &it(2.0, false), false).unwrap();
    let (adaptive, sa) = render(&vol, &cam, &it(2.0, true), false).unwrap();
    let (l1u, maxu) = errors(&uniform.rgba, &reference.rgba);
    let (l1a, maxa) = errors(&adaptive.rgba, &reference.rgba);
    println!(
        "samples uniform {} adaptive {}; uniform {l1u:.2e} / {maxu:.2e}, adaptive {l1a:.2e} / {maxa:.2e}",
        su.samples, sa.samples
    );
    assert!(sa.samples * 4 < su.samples * 3, "coarser steps take fewer samples: {} against {}", sa.samples, su.samples);
    // Within the error study's target by far (1 % L1, 2 % of the peak) and
    // within the predicted worst case (1/32 of the peak).
    assert!(l1a < 1e-3 && maxa < 4e-3, "adaptive steps: {l1a:.2e} L1, {maxa:.2e} of the peak");
    // The scale does not depend on the density: the error still falls as
    // the square of the step.
    let errs: Vec<f64> = [1.0, 2.0, 4.0]
        .iter()
        .map(|&d| errors(&render(&vol, &cam, &it(d, true), false).unwrap().0.rgba, &reference.rgba).0)
        .collect();
    let orders: Vec<f64> = errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    println!("adaptive L1 at densities 1, 2, 4: {errs:?}, orders {orders:.2?}");
    assert!(orders.iter().all(|o| (1.6..2.6).contains(o)), "second order: {orders:?}");
}

#[test]
fn adaptive_step_changes_nothing_where_no_brick_scales_and_the_scene_key_reaches_the_integrator() {
    // An emission-only transfer function: every brick keeps scale 1.
    let h = synthetic::generate("turbulence:8", &Selection::all()).unwrap();
    let glow = "scale = \"log\"\nrange = [-3.0, 3.0]\nmode = \"emission-only\"\ncolormap = { name = \"magma\", \
                emission = 2.0, absorption = 0.0 }";
    let vol = prepare(&h, "density", tf(glow)).unwrap();
    assert!(vol.bricks.iter().flatten().all(|vb| vb.step_scale == 1.0));
    let cam = oblique(24);
    let (on, a) = render(&vol, &cam, &it(2.0, true), false).unwrap();
    let (off, b) = render(&vol, &cam, &it(2.0, false), false).unwrap();
    assert!(on.rgba == off.rgba && a.samples == b.samples, "no brick scaled: the same bits");
    // And the scene key reaches the integrator (on by default).
    let scene = |render: &str| {
        let text = common::gauss_scene(&format!(
            "[camera.main]\ntype = \"Camera\"\nlens = \"planar\"\nresolution = [8, 8]\n{render}\
             [[output]]\ncamera = \"main\"\npath = \"out.exr\"\n"
        ));
        amrcast::scene::Scene::parse(&text, std::path::Path::new("t.toml")).unwrap().integrator().adaptive_step
    };
    assert!(scene("") && scene("[render]\nadaptive_step = true\n") && !scene("[render]\nadaptive_step = false\n"));
}
