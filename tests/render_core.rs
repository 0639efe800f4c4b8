//! The render core against exact answers: analytic integrals, convergence
//! order, kD-tree properties, seam-free reconstruction, determinism, and the
//! hard cases for numerical stability.

mod common;

use amrcast::amr::{synthetic, Hierarchy, IndexBox, Level, Selection};
use amrcast::camera::{Camera, Frame, Lens, Perspective, Planar};
use amrcast::geom::View;
use amrcast::render::kdtree::KdTree;
use amrcast::render::{prepare, render};
use amrcast::render::{Integrator, Volume};
use amrcast::transfer::{TransferFunction, TransferSpec};

fn tf(toml_text: &str) -> TransferFunction {
    let spec: TransferSpec = toml::from_str(toml_text).unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

/// Constant ε (all channels) and κ over linear values 0..2.
fn constant_tf(eps: f64, kappa: f64) -> TransferFunction {
    tf(&format!(
        "scale = \"linear\"\nrange = [0.0, 2.0]\npoints = [{{ value = 0.0, emission = [{eps}, {eps}, {eps}], absorption = {kappa} }}, \
         {{ value = 2.0, emission = [{eps}, {eps}, {eps}], absorption = {kappa} }}]"
    ))
}

fn exact(it: f64) -> Integrator {
    Integrator { step_density: it, min_transmittance: 0.0, ..Default::default() }
}

fn planar(focus: [f64; 3], forward: [f64; 3], up: [f64; 3], width: [f64; 3], res: [usize; 2]) -> Camera {
    Camera::new(Lens::Planar(Planar { focus, frame: Frame::new(forward, up).unwrap(), width }), res)
}

/// Face-on planar view of the unit cube along −z.
fn face_on(res: usize) -> Camera {
    planar([0.5, 0.5, 0.5], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 2.0], [res, res])
}

/// A hierarchy with `f` sampled at the cell centres of the given boxes.
fn sampled(
    left: [f64; 3],
    right: [f64; 3],
    dims: [i64; 3],
    levels: &[(i64, Vec<IndexBox>)],
    f: &(dyn Fn([f64; 3]) -> f64 + Sync),
) -> Hierarchy {
    let mut h = Hierarchy {
        domain_left: left,
        domain_right: right,
        domain_dims: dims,
        length_unit: "code_length".into(),
        levels: levels.iter().map(|(r, b)| Level { ratio: *r, boxes: b.clone() }).collect(),
        fields: vec![],
        source: "test".into(),
    };
    h.fields.push(synthetic::sample(&h, "density", "", f));
    h.validate().unwrap();
    h
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

#[test]
fn constant_box_matches_the_analytic_solution() {
    let h = synthetic::generate("constant:8", &Selection::all()).unwrap();
    for (eps, kappa) in [(2.0, 1.0), (1.0, 3.5), (0.5, 1e-3)] {
        let vol = prepare(&h, "density", constant_tf(eps, kappa)).unwrap();
        let (img, _) = render(&vol, &face_on(16), &exact(2.0), false).unwrap();
        let want = eps / kappa * (1.0 - (-kappa).exp());
        let want_a = 1.0 - (-kappa).exp();
        let mut worst = 0f64;
        for p in &img.rgba {
            worst = worst.max(rel(p[0] as f64, want)).max(rel(p[3] as f64, want_a));
        }
        println!("constant box eps={eps} kappa={kappa}: max relative error {worst:.2e}");
        assert!(worst < 1e-5, "eps={eps} kappa={kappa}: {worst:e}");
    }
}

#[test]
fn image_does_not_depend_on_depth_or_step_only_converges() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    // A smooth transfer function whose range holds all the data: a colormap
    // table has kinks every 1/256 of the range, and the cut to zero at the
    // range's ends is a jump, either of which spoils the midpoint rule's order.
    let smooth = "scale = \"log\"\nrange = [-4.0, 4.0]\nlayers = [{ center = 0.0, width = 1.5, color = [1.0, 0.8, 0.5], emission = 2.0, absorption = 3.0 }]";
    let vol = prepare(&h, "density", tf(smooth)).unwrap();
    let cam = |depth: f64| planar([0.5; 3], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 1.0, depth], [24, 24]);
    let it = Integrator::default();
    let (a, _) = render(&vol, &cam(1.5), &it, false).unwrap();
    let (b, _) = render(&vol, &cam(40.0), &it, false).unwrap();
    assert!(a.rgba == b.rgba, "image changed with the image-plane depth");
    // Convergence: error against a dense reference falls at second order
    // (the error of the linear model of the field between samples). An
    // oblique view: along a grid axis the trilinear field is linear between
    // cell faces, so at whole step densities the model would be exact.
    let oblique = planar([0.5; 3], [0.31, 0.22, -1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 2.0], [24, 24]);
    let (reference, _) = render(&vol, &oblique, &exact(64.0), false).unwrap();
    let err = |d: f64| {
        let (img, _) = render(&vol, &oblique, &exact(d), false).unwrap();
        img.rgba.iter().zip(&reference.rgba).map(|(p, q)| (p[1] - q[1]).abs() as f64).sum::<f64>()
            / img.rgba.len() as f64
    };
    let errs: Vec<f64> = [1.0, 2.0, 4.0, 8.0].iter().map(|&d| err(d)).collect();
    let orders: Vec<f64> = errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    println!("mean abs error at step densities 1, 2, 4, 8: {errs:?}; observed orders {orders:.2?}");
    assert!(errs.windows(2).all(|w| w[1] < w[0]), "error must fall: {errs:?}");
    let mean = orders.iter().sum::<f64>() / orders.len() as f64;
    assert!((1.7..2.6).contains(&mean), "expected second order, got {orders:?}");
}

/// The sample lattice is anchored in the scene, so the image is a continuous
/// function of the camera. Camera moves of 1e-7 from 300 places in a 1e-2
/// range cross, for some rays, the places where a brick's segment count
/// `ceil(length / step)` changes: with the counts per brick, a pixel jumped
/// there by up to 1e-3; with the lattice, every change stays within what the
/// image's slope (≈ 300 per unit here) and f32 rounding allow. Both kernels,
/// both lens families.
#[test]
fn image_is_continuous_in_the_camera() {
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    // A narrow layer: the error pattern of the linear model is strongest.
    let narrow = "scale = \"log\"\nrange = [-4.0, 4.0]\nlayers = [{ center = 0.5, width = 0.05, color = [1.0, 0.8, 0.5], emission = 40.0, absorption = 20.0 }]";
    let vol = prepare(&h, "density", tf(narrow)).unwrap();
    let planar_at =
        |dx: f64| planar([0.5 + dx, 0.47, 0.52], [0.31, 0.22, -1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 3.0], [24, 24]);
    let perspective_at = |dx: f64| {
        Camera::new(
            Lens::Perspective(Perspective {
                position: [0.62 + dx, 0.41, 2.3],
                frame: Frame::new([-0.05, 0.04, -1.0], [0.0, 1.0, 0.0]).unwrap(),
                focal_length: 35.0,
                aperture: [24.0, 24.0],
                aperture_offset: [0.0, 0.0],
                clipping_range: [0.0, f64::INFINITY],
            }),
            [24, 24],
        )
    };
    let (places, move_by) = (300, 1e-7);
    for kernel in [amrcast::render::Kernel::Scalar, amrcast::render::Kernel::Packets] {
        let it = Integrator { kernel, ..Default::default() };
        for (lens, cam) in [("planar", &planar_at as &dyn Fn(f64) -> Camera), ("perspective", &perspective_at)] {
            let mut worst = 0f32;
            let mut peak = 0f32;
            for j in 0..places {
                let x = 1e-2 * j as f64 / places as f64;
                let (a, _) = render(&vol, &cam(x), &it, false).unwrap();
                let (b, _) = render(&vol, &cam(x + move_by), &it, false).unwrap();
                for (p, q) in a.rgba.iter().zip(&b.rgba) {
                    peak = peak.max(p[3]);
                    worst = worst.max((0..4).map(|c| (p[c] - q[c]).abs()).fold(0.0, f32::max));
                }
            }
            println!("{kernel:?} {lens}: largest change for a camera move of {move_by:e}: {worst:.2e} (peak alpha {peak:.2})");
            assert!(peak > 0.1, "{lens}: the layer is visible (peak alpha {peak})");
            assert!(
                worst < 2e-4 * peak,
                "{kernel:?} {lens}: a pixel jumped by {worst:e} for a camera move of {move_by:e}"
            );
        }
    }
}

/// Narrow layers (widths 1/1000 of the range) on turbulent data, where the
/// field curves within a cell and the linear model between samples misjudges
/// each layer's brightness at first order: with refinement (docs/rendering.md)
/// the default one segment per cell is within 1 % (relative L1) and 2 % of
/// the peak of a converged render, and the converged render is itself
/// settled (step densities 16 and 32 agree). Both kernels.
#[test]
fn narrow_layers_on_turbulence_are_right_at_one_sample_per_cell() {
    let h = synthetic::generate("turbulence:16", &Selection::all()).unwrap();
    let layers: Vec<String> = [0.2, 0.6, 1.0, 1.4]
        .iter()
        .map(|c| {
            format!("{{ center = {c}, width = 0.0035, colormap = \"magma\", emission = 30.0, absorption = 10.0 }}")
        })
        .collect();
    let vol =
        prepare(&h, "density", tf(&format!("scale = \"log\"\nrange = [-1.5, 2.0]\nlayers = [{}]", layers.join(", "))))
            .unwrap();
    let cam = planar([0.5; 3], [0.6, -0.35, -0.72], [0.0, 1.0, 0.0], [1.8, 1.8, 2.0], [48, 48]);
    let at = |density: f64, kernel| {
        render(&vol, &cam, &Integrator { step_density: density, kernel, ..Default::default() }, false).unwrap().0
    };
    let compare = |a: &amrcast::output::Image, b: &amrcast::output::Image| {
        let (mut diff, mut sum, mut worst, mut peak) = (0f64, 0f64, 0f64, 0f64);
        for (p, q) in a.rgba.iter().zip(&b.rgba) {
            for c in 0..3 {
                diff += (p[c] - q[c]).abs() as f64;
                sum += q[c].abs() as f64;
                worst = worst.max((p[c] - q[c]).abs() as f64);
                peak = peak.max(q[c].abs() as f64);
            }
        }
        (diff / sum, worst / peak)
    };
    let reference = at(32.0, amrcast::render::Kernel::Scalar);
    let settled = compare(&at(16.0, amrcast::render::Kernel::Scalar), &reference);
    println!("step density 16 against 32: rel L1 {:.2e}, max {:.2e} of the peak", settled.0, settled.1);
    assert!(settled.0 < 2e-4 && settled.1 < 1e-3, "the reference is not converged: {settled:?}");
    for kernel in [amrcast::render::Kernel::Scalar, amrcast::render::Kernel::Packets] {
        let (l1, max) = compare(&at(Integrator::default().step_density, kernel), &reference);
        println!("{kernel:?} at the default step density: rel L1 {l1:.2e}, max {max:.2e} of the peak");
        assert!(l1 <= 1e-2 && max <= 2e-2, "{kernel:?}: rel L1 {l1:e}, max {max:e} of the peak");
    }
}

#[test]
fn linear_field_projection_is_the_exact_line_integral() {
    let h = synthetic::generate("linear:8", &Selection::all()).unwrap();
    // ε = value (per unit length), emission only.
    let t = tf("scale = \"linear\"\nrange = [0.0, 20.0]\nmode = \"emission-only\"\n\
                points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 20.0, emission = [20, 20, 20], absorption = 0.0 }]");
    let vol = prepare(&h, "density", t).unwrap();
    let cam = face_on(20);
    let (img, _) = render(&vol, &cam, &exact(1.0), false).unwrap();
    let mut worst = 0f64;
    for y in 0..20 {
        for x in 0..20 {
            let r = cam.ray(x, y).unwrap();
            // ∫0^1 (1 + 2x + 3y + 4z) dz
            let want = 1.0 + 2.0 * r.origin[0] + 3.0 * r.origin[1] + 2.0;
            worst = worst.max(rel(img.pixel(x, y)[0] as f64, want));
            assert_eq!(img.pixel(x, y)[3], 0.0, "emission-only has no opacity");
        }
    }
    println!("linear projection: max relative error {worst:.2e}");
    assert!(worst < 2e-6, "{worst:e}");
}

/// Checks the kD-tree invariants on `h`.
fn check_tree(h: &Hierarchy) {
    let t = KdTree::build(h);
    let b = t.bricks();
    let vol = |l: [f64; 3], r: [f64; 3]| (0..3).map(|a| r[a] - l[a]).product::<f64>();
    let dom = vol(h.domain_left, h.domain_right);
    let sum: f64 = b.iter().map(|x| vol(x.left_edge, x.right_edge)).sum();
    assert!(rel(sum, dom) < 1e-12, "leaves must tile the domain: {sum} vs {dom}");
    let finest = h.levels.len() - 1;
    let gl = |x: &amrcast::render::kdtree::Brick| x.region;
    for (i, x) in b.iter().enumerate() {
        // Covered by its box, which the level's boxes tile; single
        // resolution, nothing finer inside.
        let r = h.refinement(finest) / h.refinement(x.level);
        assert!(x.covering.refine(r).contains_box(&x.region));
        let tiled: u64 = h.levels[x.level].boxes.iter().map(|lb| lb.intersect(&x.covering).cells()).sum();
        assert_eq!(tiled, x.covering.cells(), "brick {i}: its covering box is the level's boxes'");
        assert!(x.cells.refine(r).contains_box(&x.region));
        for (l, level) in h.levels.iter().enumerate().skip(x.level + 1) {
            let r = h.refinement(finest) / h.refinement(l);
            for fb in &level.boxes {
                assert!(
                    fb.refine(r).intersect(&gl(x)).is_empty(),
                    "brick {i} (level {}) overlaps a level-{l} box",
                    x.level
                );
            }
        }
        for y in &b[i + 1..] {
            assert!(gl(x).intersect(&gl(y)).is_empty(), "bricks overlap");
        }
    }
    // Visibility: for every pair (a before b) front to back there is a
    // separating plane with the viewer on a's side — b cannot occlude a.
    let mut seed = 12345u64;
    let mut rnd = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for trial in 0..12 {
        let v = [rnd() * 3.0 - 1.0, rnd() * 3.0 - 1.0, rnd() * 3.0 - 1.0];
        let view = if trial % 2 == 0 { View::Point(v) } else { View::Direction([v[0] - 0.5, v[1] - 0.5, v[2] - 0.5]) };
        let order = t.order(view, true);
        assert_eq!(order.len(), b.len());
        for (n, &ia) in order.iter().enumerate() {
            let a = &b[ia as usize];
            for &ib in &order[n + 1..] {
                let c = &b[ib as usize];
                let ok = (0..3).any(|ax| match view {
                    // A plane between them with the viewer on a's side.
                    View::Point(p) => {
                        (a.right_edge[ax] <= c.left_edge[ax] && p[ax] <= c.left_edge[ax])
                            || (c.right_edge[ax] <= a.left_edge[ax] && p[ax] >= c.right_edge[ax])
                    }
                    View::Direction(d) => {
                        (a.right_edge[ax] <= c.left_edge[ax] && d[ax] >= 0.0)
                            || (c.right_edge[ax] <= a.left_edge[ax] && d[ax] <= 0.0)
                    }
                });
                assert!(ok, "brick {ib} may occlude earlier brick {ia} from {view:?}");
            }
        }
    }
    // Load balancing: chunks cover every brick once, costs near equal.
    for n in [1, 2, 3, 4, 7] {
        let chunks = t.cost_chunks(View::Point([2.0, 0.3, -1.0]), n);
        let mut all: Vec<u32> = chunks.iter().flatten().copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..b.len() as u32).collect::<Vec<_>>());
        let subs = t.breadth_first_subtrees(n);
        assert!(subs.len() <= n);
        let mut all: Vec<u32> = subs.iter().flat_map(|&s| t.bricks_under(s)).collect();
        all.sort_unstable();
        assert_eq!(all, (0..b.len() as u32).collect::<Vec<_>>(), "subtrees partition the bricks");
        assert_eq!(t.order_subtrees(&subs, View::Direction([0.0, 0.0, -1.0])).len(), subs.len());
    }
}

#[test]
fn kdtree_leaves_partition_the_domain_and_order_is_visibility_correct() {
    for name in ["gauss:8", "gauss4:4", "linear:8", "constant:4"] {
        check_tree(&synthetic::generate(name, &Selection::all()).unwrap());
    }
    let h = synthetic::generate("deep:8", &Selection { fields: None, max_level: Some(8) }).unwrap();
    check_tree(&h);
}

/// The same cells written as many small grids (a level chopped for load
/// balance, as yt's `load_amr_grids` users and AMR codes write it) render
/// bit for bit as the boxes they tile: the tree covers the grids as those
/// boxes (`amr::coalesce`), with the same bricks and the same vertices.
#[test]
fn chopped_grids_render_bit_identically_to_the_boxes_they_tile() {
    use amrcast::amr::coalesce::chop;
    let h = synthetic::generate("gauss4:16", &Selection::all()).unwrap();
    let cut = chop(&h, 4);
    let grids = |h: &Hierarchy| h.levels.iter().map(|l| l.boxes.len()).sum::<usize>();
    assert!(grids(&cut) > 40 * grids(&h), "{} grids from {}", grids(&cut), grids(&h));
    check_tree(&cut);
    assert_eq!(KdTree::build(&cut).bricks(), KdTree::build(&h).bricks());
    let t = "scale = \"log\"\nrange = [-3.0, 1.0]\ncolormap = { name = \"inferno\", emission = 2.0, absorption = 1.0 }";
    let cam = planar([0.5; 3], [0.6, -0.35, -0.72], [0.0, 1.0, 0.0], [1.2, 1.2, 2.0], [40, 40]);
    let render_of = |h: &Hierarchy| render(&prepare(h, "density", tf(t)).unwrap(), &cam, &exact(2.0), false).unwrap().0;
    let (a, b) = (render_of(&h), render_of(&cut));
    let bits = |img: &amrcast::output::Image| img.rgba.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert!(a.rgba.iter().flatten().any(|&v| v > 0.0), "a picture to compare");
    assert!(bits(&a) == bits(&b), "chopped grids changed the image");
}

#[test]
fn no_seam_at_level_boundaries() {
    // A smooth field; the fine box sits inside, its faces cutting coarse cells.
    let f = |p: [f64; 3]| 1.0 + p[0] * p[0] + 0.5 * p[1] * p[1] + (3.0 * p[2]).sin();
    let h = sampled(
        [0.0; 3],
        [1.0; 3],
        [8, 8, 8],
        &[(1, vec![IndexBox::new([0; 3], [8; 3])]), (2, vec![IndexBox::new([5, 4, 3], [7, 8, 9])])],
        &f,
    );
    // Continuity of the reconstruction across every face of the fine box.
    let vol = prepare(
        &h,
        "density",
        tf("scale = \"linear\"\nrange = [0.0, 10.0]\nmode = \"emission-only\"\n\
            points = [{ value = 0.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 10.0, emission = [10, 10, 10], absorption = 0.0 }]"),
    )
    .unwrap();
    // The reconstruction of one level at a point: a brick of that level
    // whose closed region holds it (on a fine box's face, the coarse
    // bricks outside it and the fine bricks inside it meet).
    let at_level = |level: usize, p: [f64; 3]| -> f32 {
        let (id, _) = vol
            .tree
            .bricks()
            .iter()
            .enumerate()
            .find(|(_, b)| b.level == level && (0..3).all(|a| b.left_edge[a] <= p[a] && p[a] <= b.right_edge[a]))
            .unwrap_or_else(|| panic!("no level-{level} brick at {p:?}"));
        vol.bricks[id].as_ref().expect("resident").sample(p)
    };
    let (flo, fhi) = ([5.0 / 16.0, 4.0 / 16.0, 3.0 / 16.0], [12.0 / 16.0, 12.0 / 16.0, 12.0 / 16.0]);
    let mut jump = 0f32;
    for i in 0..=20 {
        for j in 0..=20 {
            let (u, v) = (i as f64 / 20.0, j as f64 / 20.0);
            for ax in 0..3 {
                for face in [flo[ax], fhi[ax]] {
                    let mut p = [0.0; 3];
                    p[ax] = face;
                    p[(ax + 1) % 3] = flo[(ax + 1) % 3] + u * (fhi[(ax + 1) % 3] - flo[(ax + 1) % 3]);
                    p[(ax + 2) % 3] = flo[(ax + 2) % 3] + v * (fhi[(ax + 2) % 3] - flo[(ax + 2) % 3]);
                    jump = jump.max((at_level(0, p) - at_level(1, p)).abs());
                }
            }
        }
    }
    println!("largest jump across the level boundary: {jump:e}");
    assert!(jump < 2e-6, "reconstruction jumps by {jump} across the level boundary");
    // The projected image: error near the fine box's edges no larger than
    // in the coarse interior.
    let cam = face_on(64);
    let (img, _) = render(&vol, &cam, &exact(4.0), false).unwrap();
    let (mut edge, mut interior) = (0f64, 0f64);
    for y in 0..64 {
        for x in 0..64 {
            let o = cam.ray(x, y).unwrap().origin;
            let want = 1.0 + o[0] * o[0] + 0.5 * o[1] * o[1] + (1.0 - 3f64.cos()) / 3.0;
            let e = (img.pixel(x, y)[0] as f64 - want).abs();
            let near = |ax: usize| (o[ax] - flo[ax]).abs().min((o[ax] - fhi[ax]).abs()) < 1.0 / 8.0;
            let inside = |ax: usize| o[ax] > flo[ax] - 1.0 / 8.0 && o[ax] < fhi[ax] + 1.0 / 8.0;
            if (near(0) && inside(1)) || (near(1) && inside(0)) {
                edge = edge.max(e);
            } else if !inside(0) || !inside(1) {
                interior = interior.max(e);
            }
        }
    }
    println!("seam test: max error near level boundary {edge:.3e}, coarse interior {interior:.3e}");
    assert!(edge <= interior * 1.05, "boundary error {edge:e} exceeds interior {interior:e}");
}

#[test]
fn threads_do_not_change_a_single_bit() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("s.toml");
    std::fs::write(
        &scene,
        common::gauss_volume_with(
            12,
            r#"layers = [{ center = 1.0, width = 0.3, colormap = "magma", emission = 8.0, absorption = 2.0 }]"#,
        ) + r#"[camera.p]
type = "Camera"
lens = "perspective"
position = [1.3, 1.1, 1.9]
focus = [0.5, 0.5, 0.5]
fov = 40.0
resolution = [48, 40]
[[output]]
camera = "p"
path = "out.exr"
pixel = "float"
"#,
    )
    .unwrap();
    let mut outs = Vec::new();
    for threads in ["1", "2"] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_amrcast"))
            .args(["render", scene.to_str().unwrap(), "--quiet"])
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outs.push(std::fs::read(d.path().join("out.exr")).unwrap());
    }
    assert!(outs[0] == outs[1], "1 and 2 threads gave different EXR files");
}

// ---- hard cases --------------------------------------------------------

fn assert_finite(img: &amrcast::output::Image) {
    for (i, p) in img.rgba.iter().enumerate() {
        assert!(p.iter().all(|v| v.is_finite() && *v >= 0.0), "pixel {i} = {p:?}");
    }
}

#[test]
fn huge_and_tiny_optical_depths() {
    // Optical depth 1e4 inside a single cell: I = ε/κ.
    let one = sampled([0.0; 3], [1.0; 3], [1, 1, 1], &[(1, vec![IndexBox::new([0; 3], [1; 3])])], &|_| 1.0);
    let vol = prepare(&one, "density", constant_tf(3.0, 1e4)).unwrap();
    let (img, _) = render(&vol, &face_on(4), &Integrator::default(), false).unwrap();
    assert_finite(&img);
    assert!(rel(img.rgba[5][0] as f64, 3.0 / 1e4) < 1e-5 && img.rgba[5][3] == 1.0, "{:?}", img.rgba[5]);
    // Optical depth 1e-8 over the whole ray: I = ε L (1 - κL/2), alpha = κL.
    let h = synthetic::generate("constant:4", &Selection::all()).unwrap();
    let vol = prepare(&h, "density", constant_tf(2.0, 1e-8)).unwrap();
    let (img, _) = render(&vol, &face_on(4), &Integrator::default(), false).unwrap();
    let p = img.rgba[0];
    assert!(rel(p[0] as f64, 2.0 * (1.0 - 0.5e-8)) < 1e-6, "{p:?}");
    assert!(rel(p[3] as f64, 1e-8) < 1e-4, "alpha {}", p[3]);
}

#[test]
fn twenty_levels_deep() {
    let h = synthetic::generate("deep", &Selection::all()).unwrap();
    let h19 = h.cell_size(19)[0];
    let b = h.levels[19].boxes[0];
    let centre = [0, 1, 2].map(|a| (b.lo[a] as f64 + 4.0) * h19);
    let t = tf("scale = \"log\"\nrange = [0.0, 8.0]\nmode = \"emission-only\"\ncolormap = { name = \"gray\", emission = 1.0, absorption = 0.0 }");
    let vol = prepare(&h, "density", t).unwrap();
    // A 16x16 view 4 finest cells wide, centred in the finest box.
    // Rays only through the finest box (depth 8 cells), so the finest level
    // is what the pixels show.
    let cam = planar(centre, [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [4.0 * h19, 4.0 * h19, 8.0 * h19], [16, 16]);
    let (a, _) = render(&vol, &cam, &Integrator::default(), false).unwrap();
    let (b2, _) = render(&vol, &cam, &exact(8.0), false).unwrap();
    assert_finite(&a);
    let diff = a.rgba.iter().zip(&b2.rgba).map(|(p, q)| rel(p[0] as f64, q[0] as f64)).fold(0.0, f64::max);
    // Pixels 1/4 of a finest cell apart must differ (up to the field's
    // radial symmetry): the finest level is resolved, not lost to rounding.
    let mut bits: Vec<u32> = a.rgba.iter().map(|p| p[0].to_bits()).collect();
    bits.sort_unstable();
    bits.dedup();
    println!("20 levels: default vs 4x step density differ by {diff:.2e}; {} distinct pixel values of 256", bits.len());
    assert!(diff < 1e-2 && bits.len() > 64 && a.rgba[0][0] > 0.0);
}

#[test]
fn rays_on_faces_split_planes_and_grazing() {
    // Constant data on a many-brick hierarchy: every ray sees the same.
    let mut h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    for f in &mut h.fields {
        f.levels.iter_mut().flatten().flatten().for_each(|v| *v = 1.0);
    }
    let vol = prepare(&h, "density", constant_tf(1.0, 2.0)).unwrap();
    assert!(vol.tree.bricks().len() > 10);
    let want = 0.5 * (1.0 - (-2.0f64).exp());
    // 16 pixels: centres at (2i+1)/32, on level-2 cell faces and split planes.
    let (img, _) = render(&vol, &face_on(16), &exact(2.0), false).unwrap();
    assert_finite(&img);
    for p in &img.rgba {
        assert!(rel(p[0] as f64, want) < 1e-5, "{p:?} vs {want}");
    }
    // Rays lying in the domain's upper and lower faces count too.
    let on_face = planar([0.5, 1.0, 0.5], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 2.0], [8, 1]);
    let (img, _) = render(&vol, &on_face, &exact(2.0), false).unwrap();
    assert!(img.rgba.iter().all(|p| rel(p[0] as f64, want) < 1e-5), "upper face: {:?}", img.rgba);
    // Grazing: nearly parallel to x, through the whole 1-unit cube.
    let d = [1.0, 1e-9, -1e-12];
    let graze = planar([0.5; 3], d, [0.0, 1.0, 0.0], [0.5, 0.5, 3.0], [8, 8]);
    let (img, _) = render(&vol, &graze, &exact(2.0), false).unwrap();
    assert_finite(&img);
    assert!(img.rgba.iter().all(|p| rel(p[0] as f64, want) < 1e-5), "grazing");
}

#[test]
fn camera_inside_the_volume_and_inside_a_brick() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let mut h1 = h.clone();
    for f in &mut h1.fields {
        f.levels.iter_mut().flatten().flatten().for_each(|v| *v = 1.0);
    }
    let t = tf("scale = \"linear\"\nrange = [0.0, 2.0]\nmode = \"emission-only\"\n\
                points = [{ value = 0.0, emission = [1, 1, 1], absorption = 0.0 }, { value = 2.0, emission = [1, 1, 1], absorption = 0.0 }]");
    let vol = prepare(&h1, "density", t).unwrap();
    let pos = [0.55, 0.45, 0.52]; // inside a level-2 brick
    let cam = Camera::new(
        Lens::Perspective(Perspective {
            position: pos,
            frame: Frame::new([0.3, -0.2, -1.0], [0.0, 1.0, 0.0]).unwrap(),
            focal_length: 10.0,
            aperture: [20.0, 20.0],
            aperture_offset: [0.0, 0.0],
            clipping_range: [0.0, f64::INFINITY],
        }),
        [12, 12],
    );
    let (img, _) = render(&vol, &cam, &exact(2.0), false).unwrap();
    for y in 0..12 {
        for x in 0..12 {
            let r = cam.ray(x, y).unwrap();
            // ε = 1: I = distance from the camera to the cube's exit.
            let exit = (0..3)
                .map(|a| {
                    if r.dir[a] > 0.0 {
                        (1.0 - pos[a]) / r.dir[a]
                    } else if r.dir[a] < 0.0 {
                        -pos[a] / r.dir[a]
                    } else {
                        f64::INFINITY
                    }
                })
                .fold(f64::INFINITY, f64::min);
            assert!(rel(img.pixel(x, y)[0] as f64, exit) < 1e-5, "({x},{y}): {} vs {exit}", img.pixel(x, y)[0]);
        }
    }
}

#[test]
fn extreme_values_nan_and_empty() {
    // 1e-30 .. 1e30, linear in log10 along x: log-scale reconstruction exact.
    let h = sampled([0.0; 3], [1.0; 3], [8, 8, 8], &[(1, vec![IndexBox::new([0; 3], [8; 3])])], &|p| {
        10f64.powf(-30.0 + 60.0 * p[0])
    });
    let t = tf("scale = \"log\"\nrange = [-40.0, 40.0]\nmode = \"emission-only\"\n\
                points = [{ value = -40.0, emission = [0, 0, 0], absorption = 0.0 }, { value = 40.0, emission = [80, 80, 80], absorption = 0.0 }]");
    let vol = prepare(&h, "density", t).unwrap();
    let cam = face_on(8);
    let (img, _) = render(&vol, &cam, &exact(1.0), false).unwrap();
    assert_finite(&img);
    for x in 0..8 {
        let o = cam.ray(x, 3).unwrap().origin;
        let want = 40.0 + (-30.0 + 60.0 * o[0]); // ε = s + 40, along z constant
        assert!(rel(img.pixel(x, 3)[0] as f64, want) < 1e-5, "x={x}: {} vs {want}", img.pixel(x, 3)[0]);
    }
    // NaN, Inf, zeros and negatives under a log scale never leak NaN.
    let mut h2 = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let v = &mut h2.fields[0].levels[1][0];
    for (i, x) in v.iter_mut().enumerate() {
        *x = [f32::NAN, f32::INFINITY, 0.0, -1.0, f32::NEG_INFINITY, *x][i % 6];
    }
    let vol = prepare(
        &h2,
        "density",
        tf("scale = \"log\"\nrange = [-3.0, 3.0]\ncolormap = { name = \"plasma\", emission = 3.0, absorption = 2.0 }"),
    )
    .unwrap();
    let (img, _) = render(&vol, &face_on(32), &Integrator::default(), false).unwrap();
    assert_finite(&img);
    // An empty volume: the transfer function maps everything to nothing.
    let vol = prepare(
        &h,
        "density",
        tf("scale = \"log\"\nrange = [50.0, 60.0]\ncolormap = { name = \"plasma\", emission = 3.0, absorption = 2.0 }"),
    )
    .unwrap();
    let (img, _) = render(&vol, &face_on(8), &Integrator::default(), false).unwrap();
    assert!(img.rgba.iter().all(|p| *p == [0.0; 4]));
}

/// Transfer functions at the edge of f32, subnormal and NaN data, and a
/// range too narrow for f32: finite pixels, or a refusal naming the key.
#[test]
fn transfer_functions_at_f32_limits_stay_finite() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    // Emission and absorption near f32::MAX (each table value finite).
    for (e, a) in [("3.0e38", "0.0"), ("3.0e38", "3.0e38"), ("1e-38", "1e-38"), ("0.0", "3.0e38")] {
        let t = tf(&format!(
            "scale = \"log\"\nrange = [-3.0, 3.0]\n\
             points = [{{ value = -3.0, emission = [{e}, {e}, {e}], absorption = {a} }}, \
                       {{ value = 3.0, emission = [{e}, 0.0, {e}], absorption = {a} }}]"
        ));
        let vol = prepare(&h, "density", t).unwrap();
        // Oblique: paths up to √3 long, so 3e38 per unit length overflows f32.
        let cam = planar([0.5; 3], [0.6, 0.5, -0.6], [0.0, 1.0, 0.0], [1.8, 1.8, 2.0], [16, 16]);
        let (img, _) = render(&vol, &cam, &Integrator::default(), false).unwrap();
        assert_finite(&img);
    }
    // Subnormal and NaN data under linear and log scales.
    let mut h2 = h.clone();
    for (i, x) in h2.fields[0].levels[0][0].iter_mut().enumerate() {
        *x = [1e-42, f32::MIN_POSITIVE / 4.0, f32::NAN, 1e-45][i % 4];
    }
    for scale in ["log", "linear"] {
        let t = tf(&format!(
            "scale = \"{scale}\"\nrange = [-50.0, 3.0]\ncolormap = {{ name = \"plasma\", emission = 3.0, absorption = 2.0 }}"
        ));
        let vol = prepare(&h2, "density", t).unwrap();
        let (img, _) = render(&vol, &face_on(16), &Integrator::default(), false).unwrap();
        assert_finite(&img);
    }
    // A range of width 1e-30 cannot be tabulated in f32: refused, naming the key.
    let spec: TransferSpec = toml::from_str(
        "scale = \"linear\"\nrange = [1.0, 1.000000000000000000000000000001]\n\
         colormap = { name = \"gray\", emission = 1.0, absorption = 1.0 }",
    )
    .unwrap();
    let err = TransferFunction::from_spec(&spec).unwrap_err().to_string();
    assert!(err.contains("transfer.range"), "{err}");
}

#[test]
fn non_cubic_domain_and_ratio_four() {
    let h = sampled(
        [-2.0, 0.0, 10.0],
        [2.0, 1.0, 10.5],
        [8, 4, 3],
        &[(1, vec![IndexBox::new([0; 3], [8, 4, 3])])],
        &|_| 1.0,
    );
    let vol: Volume = prepare(&h, "density", constant_tf(1.0, 2.0)).unwrap();
    let cam = planar([0.0, 0.5, 10.25], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [4.0, 1.0, 2.0], [16, 4]);
    let (img, _) = render(&vol, &cam, &exact(2.0), false).unwrap();
    let want = 0.5 * (1.0 - (-1.0f64).exp()); // depth 0.5
    assert!(img.rgba.iter().all(|p| rel(p[0] as f64, want) < 1e-5), "{:?}", img.rgba[0]);
    let mut h4 = synthetic::generate("gauss4:4", &Selection::all()).unwrap();
    for f in &mut h4.fields {
        f.levels.iter_mut().flatten().flatten().for_each(|v| *v = 1.0);
    }
    let vol = prepare(&h4, "density", constant_tf(1.0, 2.0)).unwrap();
    let (img, _) = render(&vol, &face_on(16), &exact(2.0), false).unwrap();
    let want = 0.5 * (1.0 - (-2.0f64).exp());
    assert!(img.rgba.iter().all(|p| rel(p[0] as f64, want) < 1e-5));
}

#[test]
fn empty_space_skipping_is_exact() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    // Only the dense core (log density > 1.5) emits: most bricks are empty.
    let t = "scale = \"log\"\nrange = [1.5, 3.0]\n\
             points = [{ value = 1.5, emission = [0, 0, 0], absorption = 0.0 }, { value = 3.0, emission = [9, 6, 3], absorption = 4.0 }]";
    let vol = prepare(&h, "density", tf(t)).unwrap();
    let skipped = vol.bricks.iter().filter(|b| b.is_none()).count();
    let n = vol.bricks.len();
    assert!(skipped > n / 2, "{skipped} of {n} bricks skipped");
    let cam = planar([0.5; 3], [0.2, -0.1, -1.0], [0.0, 1.0, 0.0], [1.2, 1.2, 3.0], [24, 24]);
    let (a, sa) = render(&vol, &cam, &Integrator::default(), false).unwrap();
    let mut all = amrcast::render::prepare_with(&h, "density", tf(t), true).unwrap();
    assert!(all.bricks.iter().all(|b| b.is_some()));
    // The empty ones without their dark cells too, so the rays sample them
    // (a run that starts in dark cells walks them without a sample).
    for (b, kept) in all.bricks.iter_mut().zip(&vol.bricks) {
        if let (Some(b), None) = (b, kept) {
            *b = std::sync::Arc::new(amrcast::render::reconstruct::VertexBox { dark_cells: None, ..(**b).clone() });
        }
    }
    let (b, sb) = render(&all, &cam, &Integrator::default(), false).unwrap();
    assert!(a.rgba == b.rgba, "skipping changed the image");
    assert!(a.rgba.iter().any(|p| p[3] > 0.1), "the core shows");
    println!("empty-space skipping: {skipped} of {n} bricks, samples {} vs {}", sa.samples, sb.samples);
    assert!(sa.samples < sb.samples / 2);
}

/// Boxes no plane separates without cutting one (a pinwheel of four around
/// a hole, in x and y), and a finer box across two of them (as AMReX allows:
/// nested in the union of its level, not in one box): the split rule must
/// then straddle boxes, and every invariant still holds.
#[test]
fn kdtree_invariants_when_every_separating_plane_cuts_a_box() {
    let b = |lo: [i64; 3], hi: [i64; 3]| IndexBox::new(lo, [0, 1, 2].map(|a| hi[a] - lo[a]));
    let pinwheel = vec![
        b([2, 2, 2], [10, 6, 14]),
        b([10, 2, 2], [14, 10, 14]),
        b([6, 10, 2], [14, 14, 14]),
        b([2, 6, 2], [6, 14, 14]),
    ];
    let across = vec![b([16, 6, 8], [24, 10, 20])];
    let f = |p: [f64; 3]| 1.0 + p[0] + 2.0 * p[1] * p[2];
    let h = sampled([0.0; 3], [1.0; 3], [8, 8, 8], &[(1, vec![b([0; 3], [8; 3])]), (2, pinwheel), (2, across)], &f);
    check_tree(&h);
}

/// On clustered patches (each inside one parent) the split planes cut no
/// box: each finest box (after merging the patches that tile a box in one
/// parent) is one brick, but for a few merged ones, coarse regions are cut into few
/// bricks, none thinner than a cell of its level. Cutting at a finest box's
/// face nearest the middle (the rule before) made 20 bricks per box here,
/// half of them thinner than a cell.
#[test]
fn kdtree_cuts_clustered_patches_into_few_whole_cell_bricks() {
    check_tree(&synthetic::generate("turbulence:16", &Selection::all()).unwrap());
    let h = synthetic::generate("turbulence:32", &Selection::all()).unwrap();
    let t = KdTree::build(&h);
    let finest = h.levels.len() - 1;
    let boxes: usize = h.levels.iter().map(|l| l.boxes.len()).sum();
    let n = t.bricks().len();
    println!("turbulence:32: {boxes} boxes, {n} bricks");
    assert!(n <= 3 * boxes, "{n} bricks for {boxes} boxes");
    // One brick per finest box as the tree covers them (patches that tile
    // a larger box inside one parent merged, `amr::coalesce`).
    // A box longer than a brick may be is cut into bricks.
    let covered = amrcast::amr::coalesce::coalesce_levels(&h)[finest].clone();
    println!("finest level: {} boxes, {} as the tree covers them", h.levels[finest].boxes.len(), covered.len());
    assert!(covered.len() < h.levels[finest].boxes.len(), "some clustered patches tile a box");
    let short = |c: &IndexBox| c.dims.iter().all(|&d| d <= amrcast::render::kdtree::MAX_BRICK);
    let fine: Vec<_> = t.bricks().iter().filter(|x| x.level == finest && short(&x.covering)).collect();
    let whole = fine.iter().filter(|x| x.cells == x.covering).count();
    let boxes_short = covered.iter().filter(|c| short(c)).count();
    println!("{} finest bricks, {whole} whole, of {boxes_short} boxes", fine.len());
    // Merged boxes are bigger and a few are cut (3 of 1 230 here: a plane
    // that separates the rest must cross them).
    assert!(whole as f64 >= 0.99 * boxes_short as f64 && fine.len() as f64 <= 1.01 * boxes_short as f64);
    for x in t.bricks() {
        let r = h.refinement(finest) / h.refinement(x.level);
        assert!(
            x.region.dims.iter().all(|&d| d >= r),
            "brick {:?} of level {} is thinner than a cell",
            x.region,
            x.level
        );
    }
}
