//! `[volume] reconstruction = "cells"`: each cell's value holds through the
//! cell. Rays are checked against an independent computation of the same
//! model (every face plane of every level along the ray, the finest cell
//! between each pair, constant segments composited in f64), and the
//! renders for determinism: thread counts and memory budgets give the same
//! bits. (Agreement with yt's off_axis_projection, which integrates this
//! model, is in tests/turbulence.rs.)

use amrcast::amr::{synthetic, Hierarchy, Selection};
use amrcast::camera::{Camera, Frame, Lens, Planar, Ray};
use amrcast::render::bricks::BrickSource;
use amrcast::render::reconstruct::Reconstruction;
use amrcast::render::{render, Integrator, Volume, VolumeOptions};
use amrcast::transfer::{TransferFunction, TransferSpec};

/// Emission and absorption both rising over log density −3 .. 3: the
/// emission is coloured, so the order of the cells along a ray matters.
fn tf() -> TransferFunction {
    let spec: TransferSpec = toml::from_str(
        "scale = \"log\"\nrange = [-3.0, 3.0]\npoints = [\
         { value = -3.0, emission = [0.0, 0.0, 0.0], absorption = 0.0 }, \
         { value = 0.0, emission = [2.0, 1.0, 0.5], absorption = 1.5 }, \
         { value = 3.0, emission = [0.5, 4.0, 8.0], absorption = 12.0 }]",
    )
    .unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

/// An emission-only ramp from nothing at `lo` to `top` at `hi` (scaled
/// values): a projection of the field.
fn ramp(scale: &str, [lo, hi]: [f64; 2], top: [f64; 3]) -> TransferFunction {
    let spec: TransferSpec = toml::from_str(&format!(
        "scale = \"{scale}\"\nrange = [{lo:?}, {hi:?}]\nmode = \"emission-only\"\npoints = [\
         {{ value = {lo:?}, emission = [0.0, 0.0, 0.0], absorption = 0.0 }}, \
         {{ value = {hi:?}, emission = {top:?}, absorption = 0.0 }}]"
    ))
    .unwrap();
    TransferFunction::from_spec(&spec).unwrap()
}

/// `h`'s density as a volume with `reconstruction`.
fn volume_with(h: &Hierarchy, tf: TransferFunction, reconstruction: Reconstruction) -> Volume {
    let opts = VolumeOptions { reconstruction, ..Default::default() };
    Volume::open(BrickSource::in_memory(h.clone(), "density").unwrap(), tf, &opts).unwrap()
}

fn cells_volume(h: &Hierarchy, budget: Option<usize>) -> Volume {
    let opts = VolumeOptions { budget, reconstruction: Reconstruction::Cells, ..Default::default() };
    Volume::open(BrickSource::in_memory(h.clone(), "density").unwrap(), tf(), &opts).unwrap()
}

fn planar(forward: [f64; 3], up: [f64; 3], width: f64, res: usize) -> Camera {
    let frame = Frame::new(forward, up).unwrap();
    Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [width, width, 2.0] }), [res, res])
}

/// The finest cell holding `p` (dataset units): its level's value there.
fn value_at(h: &Hierarchy, p: [f64; 3]) -> Option<f32> {
    for l in (0..h.levels.len()).rev() {
        let size = h.cell_size(l);
        let c: [i64; 3] = [0, 1, 2].map(|a| ((p[a] - h.domain_left[a]) / size[a]).floor() as i64);
        for (b, bx) in h.levels[l].boxes.iter().enumerate() {
            let hi = bx.hi();
            if (0..3).all(|a| c[a] >= bx.lo[a] && c[a] < hi[a]) {
                let o = ((c[0] - bx.lo[0]) * bx.dims[1] + (c[1] - bx.lo[1])) * bx.dims[2] + (c[2] - bx.lo[2]);
                return Some(h.fields[0].levels[l][b][o as usize]);
            }
        }
    }
    None
}

/// The ray through the cell-constant field, from first principles: the
/// parameters where it crosses any face plane of any level's lattice
/// inside the domain, the finest cell at the middle of each interval, and
/// exact constant segments front to back. Returns (RGB, τ).
fn reference(h: &Hierarchy, tf: &TransferFunction, ray: &Ray) -> ([f64; 3], f64) {
    let (mut t0, mut t1) = (ray.t0, ray.t1);
    for a in 0..3 {
        let d = ray.dir[a];
        if d != 0.0 {
            let (ta, tb) = ((h.domain_left[a] - ray.origin[a]) / d, (h.domain_right[a] - ray.origin[a]) / d);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    let mut cuts = vec![t0, t1];
    for l in 0..h.levels.len() {
        for (a, size) in h.cell_size(l).into_iter().enumerate() {
            let d = ray.dir[a];
            if d == 0.0 {
                continue;
            }
            for i in 0..=h.domain_dims[a] << l {
                let t = (h.domain_left[a] + i as f64 * size - ray.origin[a]) / d;
                if t > t0 && t < t1 {
                    cuts.push(t);
                }
            }
        }
    }
    cuts.sort_by(f64::total_cmp);
    let (mut rgb, mut tau) = ([0.0; 3], 0.0f64);
    for w in cuts.windows(2) {
        let len = w[1] - w[0];
        if len <= 0.0 {
            continue;
        }
        let tm = 0.5 * (w[0] + w[1]);
        let p = [0, 1, 2].map(|a| ray.origin[a] + tm * ray.dir[a]);
        let Some(v) = value_at(h, p) else { continue };
        let s = tf.to_scaled(v as f64) as f32;
        let [er, eg, eb, k] = tf.eval_exact(s as f64);
        let trans = (-tau).exp();
        let weight = if k * len < 1e-12 { len } else { -(-k * len).exp_m1() / k };
        for (c, e) in rgb.iter_mut().zip([er, eg, eb]) {
            *c += trans * e * weight;
        }
        tau += k * len;
    }
    (rgb, tau)
}

#[test]
fn cell_constant_rays_are_exact() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let vol = cells_volume(&h, None);
    let it = Integrator { min_transmittance: 0.0, ..Default::default() };
    let tf = tf();
    let mut worst = 0f64;
    let mut lit = 0;
    for cam in
        [planar([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], 1.0, 24), planar([0.6, -0.35, -0.72], [0.0, 1.0, 0.0], 1.7, 24)]
    {
        let peak = 10.0;
        for y in 0..24 {
            for x in 0..24 {
                let Some(ray) = cam.ray(x, y) else { continue };
                let got = vol.integrate(&ray, &it);
                let (rgb, tau) = reference(&h, &tf, &ray);
                lit += (tau > 1e-3) as usize;
                for (g, r) in got.rgb.iter().zip(rgb) {
                    worst = worst.max((g - r).abs() / peak);
                }
                worst = worst.max((got.tau - tau).abs() / tau.max(1.0));
            }
        }
    }
    println!("worst difference from the reference: {worst:e} (relative); {lit} rays with τ > 1e-3");
    assert!(lit > 400, "only {lit} rays cross anything");
    // The transfer function's table holds f32 values: 1e-6 of the peak.
    assert!(worst < 1e-6, "{worst:e}");
}

#[test]
fn cell_constant_renders_are_bit_identical_across_threads_and_budgets() {
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    let cam = planar([0.6, -0.35, -0.72], [0.0, 1.0, 0.0], 1.7, 48);
    let it = Integrator::default();
    let image = |vol: &Volume, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| render(vol, &cam, &it, false).unwrap().0)
    };
    let resident = cells_volume(&h, None);
    assert!(resident.resident);
    let one = image(&resident, 1);
    assert_eq!(one.rgba, image(&resident, 2).rgba, "1 and 2 threads");
    let data: usize = resident.resident_bytes();
    let batched = cells_volume(&h, Some(data / 5));
    assert!(!batched.resident, "a fifth of the brick data should force batches");
    assert_eq!(one.rgba, image(&batched, 2).rgba, "within a fifth of the memory");
    // And it is not the trilinear image.
    let tri =
        Volume::open(BrickSource::in_memory(h.clone(), "density").unwrap(), tf(), &VolumeOptions::default()).unwrap();
    let other = image(&tri, 2);
    let diff = one.rgba.iter().zip(&other.rgba).filter(|(a, b)| a != b).count();
    assert!(diff > one.rgba.len() / 4, "cells and trilinear differ in only {diff} pixels");
}

/// A face-on column map whose pixels sample every finest column equally
/// conserves mass: the image's mean is the total mass (Σ ρ V over the
/// cells no finer level covers) over the image's area, as yt's
/// ProjectionPlot of a density field.
#[test]
fn a_column_density_map_conserves_mass() {
    let h = synthetic::generate("gauss:8", &Selection::all()).unwrap();
    let vol = volume_with(&h, ramp("linear", [0.0, 1e4], [1e4; 3]), Reconstruction::Cells);
    // Two pixels per finest cell across.
    let fine = h.levels.len() - 1;
    let n = (h.domain_dims[0] << fine) as usize;
    let cam = planar([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], 1.0, 2 * n);
    let (img, _) = render(&vol, &cam, &Integrator::default(), false).unwrap();
    // Whole bricks in closed form (column sums, the default kernel's route
    // for axis-aligned emission-only rays) against the march cell by cell.
    let scalar = Integrator { kernel: amrcast::render::Kernel::Scalar, ..Default::default() };
    let (marched, _) = render(&vol, &cam, &scalar, false).unwrap();
    let worst =
        img.rgba.iter().zip(&marched.rgba).map(|(a, b)| ((a[0] - b[0]) / b[0].max(1e-3)).abs()).fold(0f32, f32::max);
    assert!(worst < 1e-6, "closed form against the march: {worst:e}");
    let mean: f64 = img.rgba.iter().map(|p| p[0] as f64).sum::<f64>() / img.rgba.len() as f64;
    let h_f = 1.0 / n as f64;
    let mut mass = 0.0;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = [i, j, k].map(|c| (c as f64 + 0.5) * h_f);
                mass += value_at(&h, p).unwrap() as f64 * h_f.powi(3);
            }
        }
    }
    println!("image mean {mean}, mass {mass}, {} levels, finest {n}³", h.levels.len());
    assert!((mean - mass).abs() < 1e-6 * mass, "mean column {mean} against mass {mass}");
}

/// Renders `h`'s density along `views` at `res` pixels (`width` across)
/// tiled, as the film does, and ray by ray (`trace`, which the batched and
/// distributed renders use), for both reconstructions with `tf`; asserts
/// the same bits and samples, and that over half of the pixels are lit.
/// Returns the tiled renders' samples.
fn assert_tiles_give_single_rays(
    h: &Hierarchy,
    tf: impl Fn() -> TransferFunction,
    views: &[([f64; 3], [f64; 3])],
    width: [f64; 2],
    res: [usize; 2],
) -> Vec<u64> {
    use amrcast::render::{finish, trace, AovRequest};
    let mut samples = Vec::new();
    for reconstruction in [Reconstruction::Trilinear, Reconstruction::Cells] {
        let vol = volume_with(h, tf(), reconstruction);
        for &(forward, up) in views {
            let frame = Frame::new(forward, up).unwrap();
            let cam =
                Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [width[0], width[1], 2.0] }), res);
            let it = Integrator::default();
            let (tiled, stats) = render(&vol, &cam, &it, false).unwrap();
            let rays = trace(&vol, &cam, &it, f64::INFINITY, false).unwrap();
            let (single, single_stats) = finish(&rays, &cam, &AovRequest::default());
            assert_eq!(tiled.rgba, single.rgba, "{reconstruction:?} along {forward:?}");
            assert_eq!(stats.samples, single_stats.samples);
            assert!(tiled.rgba.iter().filter(|p| p[0] > 0.0).count() > res[0] * res[1] / 2);
            samples.push(stats.samples);
        }
    }
    samples
}

/// An axis-aligned emission-only view shares each tile's bricks between its
/// rays (tiles.rs); that gives the bits of tracing every ray on its own,
/// for both reconstructions, along two axes, with partial tiles at the edges.
#[test]
fn tiles_of_parallel_rays_give_the_bits_of_single_rays() {
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    let views = [([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]), ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0])];
    let tf = || ramp("log", [-5.0, 5.0], [1.0, 2.0, 3.0]);
    for samples in assert_tiles_give_single_rays(&h, tf, &views, [1.1, 0.9], [45, 37]) {
        // Closed forms: one sample per brick crossed, far fewer than cells.
        assert!(samples < 8 * 45 * 37, "{samples} samples");
    }
}

/// Many small bricks (synthetic:turbulence's grids): most tiles' corner
/// rays cross different bricks, and the tiles are tried again in strips
/// of four columns, then in half strips (tiles.rs); these too give the
/// bits of single rays.
#[test]
fn strips_of_tiles_over_many_grids_give_the_bits_of_single_rays() {
    let h = synthetic::generate("turbulence:16", &Selection::all()).unwrap();
    let views = [([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]), ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0])];
    assert_tiles_give_single_rays(&h, || ramp("linear", [0.0, 1e3], [1.0, 2.0, 3.0]), &views, [1.0, 0.8], [150, 90]);
}

/// The tiles' shortcut where it could go wrong: the domain, and the bright
/// bricks inside it, narrower than a tile, so that a tile's four corners
/// see nothing (outside the domain, or only bricks the transfer function
/// maps to nothing) while rays between them cross data.
#[test]
fn tiles_wider_than_the_data_miss_nothing() {
    use amrcast::render::{finish, trace, AovRequest};
    let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
    // Zero below log density 0: only the blob's core has data.
    for reconstruction in [Reconstruction::Trilinear, Reconstruction::Cells] {
        let vol = volume_with(&h, ramp("log", [0.0, 3.0], [1.0; 3]), reconstruction);
        // One 8 × 8 tile: its corners in the thin gas (no data) around the
        // core, or outside the domain; and a wider view of many tiles.
        for (width, res) in [(1.0, 8), (2.0, 9), (3.0, 64)] {
            let frame = Frame::new([0.0, 0.0, -1.0], [0.0, 1.0, 0.0]).unwrap();
            let cam =
                Camera::new(Lens::Planar(Planar { focus: [0.5; 3], frame, width: [width, width, 2.0] }), [res, res]);
            let it = Integrator::default();
            let (tiled, _) = render(&vol, &cam, &it, false).unwrap();
            let rays = trace(&vol, &cam, &it, f64::INFINITY, false).unwrap();
            let (single, _) = finish(&rays, &cam, &AovRequest::default());
            let lit = single.rgba.iter().filter(|p| p[0] > 0.0).count();
            assert!(lit > 0, "{reconstruction:?}, width {width}: nothing lit");
            assert_eq!(tiled.rgba, single.rgba, "{reconstruction:?}, width {width}");
        }
    }
}
