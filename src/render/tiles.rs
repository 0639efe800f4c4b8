//! The render loop: one camera view of a volume into an RGBA image, in
//! parallel over rows of tiles with rayon. Every pixel is computed on its
//! own, so the image is bit-identical whatever the thread count.

use rayon::prelude::*;

use super::column::BrickColumn;
use super::kdtree::Occupancy;
use super::pixels::{frame_tolerance, Film, Mask, PixelPlan};
use crate::camera::{Camera, Lens, Ray};
use crate::monitor::Progress;
use crate::output::{Aov, Image};
use crate::render::integrate::Taus;
use crate::render::{Error, Integrator, RayResult, Result, Volume};

/// Statistics of a render.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderStats {
    /// Field samples taken, over all rays (a brick done in closed form
    /// counts one).
    pub samples: u64,
    /// Pixels of the view (the rays a render without adaptive pixels
    /// traces).
    pub rays: u64,
    /// Rays traced (the other pixels are interpolated).
    pub traced: u64,
}

/// Extra planes a render can produce (see docs/compositing.md).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AovRequest {
    /// `depth.Z`: distance where the opacity reaches `depth_opacity`.
    pub depth: bool,
    /// `optical_depth.Y`: total optical depth τ along the ray.
    pub optical_depth: bool,
    /// `transmittance.Y`: e^(−τ), what of the background shows through.
    pub transmittance: bool,
    /// The opacity (0..1) at which `depth.Z` is taken: the distance where
    /// `1 − e^(−τ)` first reaches it.
    pub depth_opacity: f64,
}

impl AovRequest {
    /// Whether any plane needs per-pixel depth and optical depth.
    pub fn any(&self) -> bool {
        self.depth || self.optical_depth || self.transmittance
    }
}

/// Depth written where a ray never reaches the opacity threshold (Blender's
/// background depth).
pub const NO_DEPTH: f32 = 1e10;

/// Renders one view. Pixels are premultiplied RGBA; rows top to bottom.
pub fn render(vol: &Volume, cam: &Camera, it: &Integrator, progress: bool) -> Result<(Image, RenderStats)> {
    render_with(vol, cam, it, &AovRequest::default(), progress)
}

/// Renders one view with the requested AOV planes.
pub fn render_with(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
    progress: bool,
) -> Result<(Image, RenderStats)> {
    if !vol.resident {
        return trace_batched(vol, cam, it, aovs, progress);
    }
    // Straight into the film: no per-pixel ray state is kept (24 bytes per
    // pixel instead of 80).
    let [w, h] = cam.resolution;
    let dtau = depth_tau(aovs);
    let coherent = vol.coherent_axis(cam, it);
    let occupied = vol.occupancy(&vol.bricks);
    let bar = round_bar(progress, cam, it, 1, "rendering");
    let trace_round = |todo: &Mask, film: &mut Film| {
        let extra_bands: Vec<&mut [(f32, f32)]> = if film.extra.is_empty() {
            (0..h.div_ceil(ROWS)).map(|_| &mut [][..]).collect()
        } else {
            film.extra.chunks_mut(w * ROWS).collect()
        };
        let counts = film
            .rgba
            .par_chunks_mut(w * ROWS)
            .zip(extra_bands)
            .enumerate()
            .map(|(band, (px, ex))| {
                if crate::monitor::cancelled() {
                    return (0, 0); // Ctrl-C: the caller discards this frame
                }
                let n = trace_band(vol, cam, it, dtau, &occupied, coherent, band, todo, px, ex);
                bar.inc();
                n
            })
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        Ok::<_, Error>(Some(counts))
    };
    let out = in_rounds(cam, it, aovs, trace_round, |_| Ok(()))?;
    bar.finish();
    Ok(out.expect("a serial render has the image"))
}

/// Traces the pixels of band `band` (of `ROWS` rows) that `todo` lists,
/// into the band's film `px` and AOV values `ex` (empty without AOVs).
/// Returns the samples taken and the rays traced.
#[allow(clippy::too_many_arguments)]
fn trace_band(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    dtau: f64,
    occupied: &Occupancy,
    coherent: bool,
    band: usize,
    todo: &Mask,
    px: &mut [[f32; 4]],
    ex: &mut [(f32, f32)],
) -> (u64, u64) {
    let w = cam.resolution[0];
    let (_, frame) = cam.pose();
    let rows = px.len() / w;
    let first = band * ROWS * w;
    let taus = Taus::new(it, dtau);
    let (mut samples, mut traced) = (0, 0);
    // Tiles of TILE × ROWS pixels, left to right (each pixel is computed on
    // its own, so the order does not matter; a tile's shared crossings do
    // not depend on which of its pixels are traced).
    for x0 in (0..w).step_by(TILE) {
        let x1 = (x0 + TILE).min(w);
        if !(0..rows).any(|row| todo.any_in(first + row * w + x0..first + row * w + x1)) {
            continue;
        }
        let ys = [band * ROWS, band * ROWS + rows - 1];
        // The crossings the pixels xs × ys (inclusive) share, if their
        // corner rays agree; not looked for where fewer than SHARED_FROM
        // of them are left to trace (adaptive pixels' later rounds), as
        // four corner rays would cost more than tracing those alone.
        let crossings = |xs: [usize; 2], ys: [usize; 2]| {
            let left: usize = (ys[0]..=ys[1])
                .map(|y| (y - band * ROWS) * w)
                .map(|row| todo.count_in(first + row + xs[0]..first + row + xs[1] + 1))
                .sum();
            if coherent && left >= SHARED_FROM {
                tile_crossings(vol, cam, xs, ys)
            } else {
                None
            }
        };
        let whole = crossings([x0, x1 - 1], ys);
        // Where the whole tile's corner rays cross different bricks (small
        // bricks, many grids), each strip of STRIP columns may still share
        // its crossings, or failing that each half of the strip's rows.
        let halves = [[ys[0], ys[1].min(ys[0] + HALF - 1)], [ys[0] + HALF, ys[1]]];
        let strips: Vec<Strip> = if coherent && whole.is_none() {
            (x0..x1)
                .step_by(STRIP)
                .map(|xs| {
                    let xs = [xs, (xs + STRIP).min(x1) - 1];
                    match crossings(xs, ys) {
                        Some(c) => Strip::Whole(c),
                        None if rows > HALF => Strip::Halves(halves.map(|y| crossings(xs, y))),
                        None => Strip::Halves([None, None]),
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        // The crossings the ray of pixel (x, row) shares, if any.
        let shared_at = |x: usize, row: usize| {
            whole.as_deref().or_else(|| match strips.get((x - x0) / STRIP)? {
                Strip::Whole(c) => Some(&c[..]),
                Strip::Halves(h) => h[row / HALF].as_deref(),
            })
        };
        // Four rays from (x, row) on that share one set of crossings.
        let group_at = |x: usize, row: usize| match &whole {
            _ if x + 4 > x1 => None,
            Some(c) => Some(&c[..]),
            None => shared_at(x, row).filter(|_| (x - x0).is_multiple_of(STRIP)),
        };
        // A pixel's ray, its result so far and whether that result is
        // final (else it is integrated the usual way) onto the film.
        let mut put = |i: usize, mut r: RayResult, ray: &Ray, done: bool| {
            if !done {
                r = RayResult::default();
                vol.integrate_pass(ray, it, taus, &vol.bricks, occupied, &mut r);
            }
            samples += r.samples;
            traced += 1;
            let (rgba, e) = film(&r, cam, ray, frame.forward);
            px[i] = rgba;
            if let Some(slot) = ex.get_mut(i) {
                *slot = e;
            }
        };
        for row in 0..rows {
            let y = band * ROWS + row;
            let mut x = x0;
            while x < x1 {
                // Four rays of the row through the tile's closed forms at
                // once, where they apply (the same bits as one by one).
                if let Some(c) = group_at(x, row) {
                    let rays: [Option<Ray>; 4] = std::array::from_fn(|k| cam.ray(x + k, y));
                    if let [Some(r0), Some(r1), Some(r2), Some(r3)] = rays {
                        let rays = [r0, r1, r2, r3];
                        if let Some((results, refused)) = vol.integrate_columns4(&rays.map(|r| r.origin), c) {
                            for (k, ray) in rays.iter().enumerate() {
                                let i = row * w + x + k;
                                if todo.get(first + i) {
                                    put(i, results[k], ray, refused >> k & 1 == 0);
                                }
                            }
                            x += 4;
                            continue;
                        }
                    }
                }
                let i = row * w + x;
                x += 1;
                if !todo.get(first + i) {
                    continue;
                }
                let Some(ray) = cam.ray(x - 1, y) else { continue };
                let mut r = RayResult::default();
                let done = shared_at(x - 1, row).is_some_and(|c| vol.integrate_columns(&ray, c, &mut r));
                put(i, r, &ray, done);
            }
        }
    }
    (samples, traced)
}

/// A traced ray on the film: premultiplied RGBA, the depth AOV (distance
/// where the opacity reached the threshold, `NO_DEPTH` if never) and the
/// optical depth.
fn film(r: &RayResult, cam: &Camera, ray: &Ray, forward: [f64; 3]) -> ([f32; 4], (f32, f32)) {
    // Colour beyond f32's range (emission near f32::MAX over a long path)
    // is clamped to the largest finite value, not written as infinity.
    let c = |v: f64| v.min(f32::MAX as f64) as f32;
    let rgba = [c(r.rgb[0]), c(r.rgb[1]), c(r.rgb[2]), r.alpha() as f32];
    let depth = r.depth_t.map(|t| match &cam.lens {
        // Planar: from the near face of the ray slab; perspective: along
        // the view axis (camera-space Z); all-round lenses: along the ray.
        Lens::Planar(_) => t - ray.t0,
        Lens::Perspective(_) => t * crate::geom::dot(ray.dir, forward),
        _ => t,
    });
    (rgba, (depth.map_or(NO_DEPTH, |d| d as f32), r.tau.min(f32::MAX as f64) as f32))
}

/// Adds the requested AOV planes from per-pixel (depth, optical depth).
fn with_aovs(mut img: Image, extra: &[(f32, f32)], aovs: &AovRequest) -> Image {
    let plane =
        |layer: &str, channel: &str, values: Vec<f32>| Aov { layer: layer.into(), channel: channel.into(), values };
    if aovs.depth {
        img.aovs.push(plane("depth", "Z", extra.iter().map(|e| e.0).collect()));
    }
    if aovs.optical_depth {
        img.aovs.push(plane("optical_depth", "Y", extra.iter().map(|e| e.1).collect()));
    }
    if aovs.transmittance {
        img.aovs.push(plane("transmittance", "Y", extra.iter().map(|e| (-(e.1 as f64)).exp() as f32).collect()));
    }
    img
}

/// The optical depth at which the depth AOV is recorded (∞ without it).
pub fn depth_tau(aovs: &AovRequest) -> f64 {
    if aovs.depth {
        -(1.0 - aovs.depth_opacity).ln()
    } else {
        f64::INFINITY
    }
}

/// Rows per parallel work item.
const ROWS: usize = 8;

/// Columns of a tile whose rays may share their brick crossings: 16, the
/// four corners' crossings and the bricks' closed forms spread over 128
/// pixels (a projection of the GDF at 1024²: 29 M instructions fewer than
/// with 8, and 49 M more with 32, where more tiles straddle a brick's
/// face and are traced ray by ray; docs/performance.md).
const TILE: usize = 16;

/// Columns of the strips a tile whose corner rays disagree is tried in
/// again: four, one group of the lanes (`BrickColumn::light4`).
const STRIP: usize = 4;

/// Rows of the half strips a strip whose corner rays disagree is tried in.
const HALF: usize = ROWS / 2;

/// The fewest pixels left to trace in a tile, strip or half strip for
/// which its four corner rays are traced to share their crossings.
const SHARED_FROM: usize = 8;

/// What the rays of a strip of a tile share.
enum Strip<'a> {
    /// One set of crossings for all its rows.
    Whole(Vec<BrickColumn<'a>>),
    /// One for each half of its rows whose corner rays agree.
    Halves([Option<Vec<BrickColumn<'a>>>; 2]),
}

/// The bricks every ray of the pixel rectangle `xs × ys` (inclusive
/// ranges) crosses, in closed form, if the four corner rays cross the same
/// ones at the same parameters, all of them (with data or not) from the
/// domain's entry to its exit: the bricks are boxes and the rays parallel
/// (`Volume::coherent_axis`), so a brick the four corners cross at the
/// same parameters is crossed at them by every ray between (its
/// cross-section is a rectangle holding the corners), and those bricks
/// fill the rays' whole path, so no other brick is crossed. (Comparing
/// only the bricks with data would miss one between two corners that see
/// none.) A corner on a face takes the upper side, as every traversal
/// does. The rays share their direction and their position along the axis
/// (a planar camera's rays differ only across it), so what a brick's
/// closed form takes from them is the same too.
fn tile_crossings<'a>(vol: &'a Volume, cam: &Camera, xs: [usize; 2], ys: [usize; 2]) -> Option<Vec<BrickColumn<'a>>> {
    let corner = |x, y| cam.ray(x, y).and_then(|r| Some((vol.crossings(&r)?, r)));
    let (first, ray) = corner(xs[0], ys[0])?;
    let a = super::column::axis_of(&ray)?;
    for (x, y) in [(xs[1], ys[0]), (xs[0], ys[1]), (xs[1], ys[1])] {
        let (c, r) = corner(x, y)?;
        if c != first || r.dir != ray.dir || r.origin[a] != ray.origin[a] {
            return None;
        }
    }
    vol.brick_columns(&ray, &first)
}

/// Integrates every pixel's ray of `cam` through the bricks `vol` renders:
/// in one pass when the volume is resident, else in passes over batches
/// that fit its budget (bit-identical; see `Volume::integrate_pass`).
pub fn trace(vol: &Volume, cam: &Camera, it: &Integrator, depth_tau: f64, progress: bool) -> Result<Vec<RayResult>> {
    let [w, h] = cam.resolution;
    if vol.resident {
        let mut rays = vec![RayResult::default(); w * h];
        let bar = pass_bar(progress, cam, 1, "rendering");
        pass(vol, cam, it, depth_tau, &vol.bricks, None, &mut rays, &bar);
        bar.finish();
        return Ok(rays);
    }
    let batches = batched_order(vol, cam)?;
    let bar = pass_bar(progress, cam, batches.len(), "rendering (batched)");
    let rays = trace_batches(vol, cam, it, depth_tau, &batches, None, &bar);
    bar.finish();
    rays
}

/// The bricks of a volume that is not resident, front to back from `cam`,
/// in batches that fit its budget.
fn batched_order(vol: &Volume, cam: &Camera) -> Result<Vec<Vec<u32>>> {
    ensure_one_order(cam)?;
    Ok(vol.batches(cam.view()))
}

/// A render from bricks built batch by batch (`--memory`): each round of
/// adaptive pixels passes over every batch, so the frame is the resident
/// render's. The batches are listed once, and one bar runs over every
/// round's passes.
fn trace_batched(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
    progress: bool,
) -> Result<(Image, RenderStats)> {
    let dtau = depth_tau(aovs);
    let batches = batched_order(vol, cam)?;
    let bar = round_bar(progress, cam, it, batches.len(), "rendering (batched)");
    let out = render_rounds(
        cam,
        it,
        aovs,
        |todo| trace_batches(vol, cam, it, dtau, &batches, Some(todo), &bar).map(Some),
        |_| Ok(()),
    )?;
    bar.finish();
    Ok(out.expect("a serial render has the image"))
}

/// One bar over the passes of every round a frame of `cam` may take, each
/// over `batches` batches of bricks: a frame that needs fewer rounds jumps
/// to the end when the bar finishes, so the bar only moves forward.
pub fn round_bar(progress: bool, cam: &Camera, it: &Integrator, batches: usize, what: &str) -> Progress {
    let [w, h] = cam.resolution;
    let rounds = PixelPlan::rounds_at_most(frame_tolerance(w, h, it.pixel_tolerance));
    pass_bar(progress, cam, batches * rounds, what)
}

/// A bar of one step per band of rows of `cam` in each of `passes` passes.
fn pass_bar(progress: bool, cam: &Camera, passes: usize, what: &str) -> Progress {
    Progress::new(progress, (cam.resolution[1].div_ceil(ROWS) * passes) as u64, what)
}

/// A render in rounds of adaptive pixels (see `pixels.rs`) whose rays are
/// traced elsewhere: `trace_round(todo)` integrates the pixels `todo`
/// lists and returns every pixel's result (clear where not listed), or
/// `None` on the ranks of a distributed render that do not hold the image;
/// `share(todo)` hands the next round's pixels from the rank that decides
/// them to the others (a no-op in one process). Returns the image where
/// `trace_round` gave the results.
pub fn render_rounds<E>(
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
    mut trace_round: impl FnMut(&Mask) -> std::result::Result<Option<Vec<RayResult>>, E>,
    share: impl FnMut(&mut Mask) -> std::result::Result<(), E>,
) -> std::result::Result<Option<(Image, RenderStats)>, E> {
    let w = cam.resolution[0];
    let (_, frame) = cam.pose();
    let onto_film = |todo: &Mask, out: &mut Film| {
        let Some(rays) = trace_round(todo)? else { return Ok(None) };
        let (mut samples, mut traced) = (0, 0);
        for i in todo.iter() {
            let r = &rays[i];
            if let Some(ray) = cam.ray(i % w, i / w) {
                let (p, e) = film(r, cam, &ray, frame.forward);
                out.rgba[i] = p;
                if let Some(slot) = out.extra.get_mut(i) {
                    *slot = e;
                }
                samples += r.samples;
                traced += 1;
            }
        }
        Ok(Some((samples, traced)))
    };
    in_rounds(cam, it, aovs, onto_film, share)
}

/// The rounds of adaptive pixels: `trace_round(todo, film)` puts the
/// pixels `todo` lists on the film and returns the samples taken and the
/// rays traced, or `None` where this process does not hold the image (a
/// distributed render's other ranks); the plan then decides the next
/// round's pixels, which `share` hands to the processes that did not
/// decide them. Returns the image, its interpolated pixels filled, where
/// `trace_round` gave it.
fn in_rounds<E>(
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
    mut trace_round: impl FnMut(&Mask, &mut Film) -> std::result::Result<Option<(u64, u64)>, E>,
    mut share: impl FnMut(&mut Mask) -> std::result::Result<(), E>,
) -> std::result::Result<Option<(Image, RenderStats)>, E> {
    let [w, h] = cam.resolution;
    let mut img = Image::new(w, h);
    // Depth and optical depth per pixel only when an AOV asks for them
    // (8 bytes a pixel: half a GB for one eye of an 8K dome master).
    let mut extra = vec![(NO_DEPTH, 0f32); if aovs.any() { w * h } else { 0 }];
    let mut plan = PixelPlan::new(w, h, frame_tolerance(w, h, it.pixel_tolerance));
    let mut stats = RenderStats { rays: (w * h) as u64, ..Default::default() };
    let mut todo = plan.todo().clone();
    let mut holds_image = false;
    loop {
        let mut film = Film { rgba: &mut img.rgba, extra: &mut extra };
        if let Some((samples, traced)) = trace_round(&todo, &mut film)? {
            holds_image = true;
            stats.samples += samples;
            stats.traced += traced;
            let more = plan.decide(&film, |x, y| cam.has_ray(x, y));
            todo.clone_from(plan.todo());
            debug_assert_eq!(more, todo.any());
        }
        share(&mut todo)?;
        if !todo.any() {
            break;
        }
    }
    if !holds_image {
        return Ok(None);
    }
    plan.fill(&mut Film { rgba: &mut img.rgba, extra: &mut extra });
    Ok(Some((with_aovs(img, &extra, aovs), stats)))
}

/// Integrates the rays of `cam` that `todo` lists (every pixel without
/// it) through the bricks `part` only, from a clear start (T = 1): one
/// rank's share of a distributed render, to be composited with the other
/// parts in visibility order (see [`trace_batches`]).
pub fn trace_part(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    depth_tau: f64,
    part: &[u32],
    todo: Option<&Mask>,
    progress: bool,
) -> Result<Vec<RayResult>> {
    let batches = part_batches(vol, cam, part)?;
    let bar = pass_bar(progress, cam, batches.len(), "rendering part");
    let rays = trace_batches(vol, cam, it, depth_tau, &batches, todo, &bar);
    bar.finish();
    rays
}

/// The bricks of `part` front to back from `cam`, in the batches of the
/// volume's budget (one batch when it is resident; batches without a brick
/// of the part dropped).
pub fn part_batches(vol: &Volume, cam: &Camera, part: &[u32]) -> Result<Vec<Vec<u32>>> {
    if !vol.resident {
        ensure_one_order(cam)?;
    }
    let mut wanted = vec![false; vol.bricks.len()];
    for &b in part {
        wanted[b as usize] = true;
    }
    Ok(vol
        .batches(cam.view())
        .into_iter()
        .map(|b| b.into_iter().filter(|&i| wanted[i as usize]).collect::<Vec<u32>>())
        .filter(|b| !b.is_empty())
        .collect())
}

/// Integrates the rays of `cam` that `todo` lists (every pixel without it)
/// through the bricks of `batches` only, batch after batch front to back,
/// from a clear start (T = 1). Bricks that are not resident are built a
/// batch at a time and released afterwards. One step of `bar` per band of
/// rows and batch.
pub fn trace_batches(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    depth_tau: f64,
    batches: &[Vec<u32>],
    todo: Option<&Mask>,
    bar: &Progress,
) -> Result<Vec<RayResult>> {
    let [w, h] = cam.resolution;
    let mut rays = vec![RayResult::default(); w * h];
    for batch in batches {
        let data = if vol.resident {
            let mut d = vec![None; vol.bricks.len()];
            for &b in batch {
                d[b as usize] = vol.bricks[b as usize].clone();
            }
            d
        } else {
            vol.load(batch)?
        };
        pass(vol, cam, it, depth_tau, &data, todo, &mut rays, bar);
    }
    Ok(rays)
}

/// Batched passes need one visibility order for all rays: ODS rays start
/// at different points, so they have none.
fn ensure_one_order(cam: &Camera) -> Result<()> {
    if cam.ods.is_some() {
        return Err(Error::Unsupported(
            "an omni-directional stereo (ODS) eye has no single visibility order, so it cannot be rendered in \
             batches: render it without --memory (or with a budget that holds the bricks), or as mono eyes"
                .into(),
        ));
    }
    Ok(())
}

/// One pass of every ray `todo` lists (all without it) over the bricks
/// with data in `data`.
#[allow(clippy::too_many_arguments)]
fn pass(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    depth_tau: f64,
    data: &[crate::render::bricks::BuiltBrick],
    todo: Option<&Mask>,
    rays: &mut [RayResult],
    bar: &Progress,
) {
    let w = cam.resolution[0];
    let occupied = vol.occupancy(data);
    let taus = Taus::new(it, depth_tau);
    rays.par_chunks_mut(w * ROWS).enumerate().for_each(|(band, px)| {
        for (i, r) in px.iter_mut().enumerate() {
            if todo.is_some_and(|t| !t.get(band * ROWS * w + i)) {
                continue;
            }
            if let Some(ray) = cam.ray(i % w, band * ROWS + i / w) {
                vol.integrate_pass(&ray, it, taus, data, &occupied, r);
            }
        }
        bar.inc();
    });
}

/// The image (and AOV planes) of traced rays.
pub fn finish(rays: &[RayResult], cam: &Camera, aovs: &AovRequest) -> (Image, RenderStats) {
    let [w, h] = cam.resolution;
    let mut img = Image::new(w, h);
    let (_, frame) = cam.pose();
    let mut extra = vec![(NO_DEPTH, 0f32); w * h];
    for (i, ((p, e), r)) in img.rgba.iter_mut().zip(extra.iter_mut()).zip(rays).enumerate() {
        if let Some(ray) = cam.ray(i % w, i / w) {
            (*p, *e) = film(r, cam, &ray, frame.forward);
        }
    }
    let samples = rays.iter().map(|r| r.samples).sum();
    let traced = (0..w * h).filter(|&i| cam.has_ray(i % w, i / w)).count() as u64;
    (with_aovs(img, &extra, aovs), RenderStats { samples, rays: (w * h) as u64, traced })
}
