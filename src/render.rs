//! The render loop: one camera view of a volume into an RGBA image, in
//! parallel over rows of tiles with rayon. Every pixel is computed on its
//! own, so the image is bit-identical whatever the thread count.

use rayon::prelude::*;

use crate::amr::Hierarchy;
use crate::camera::{Camera, Lens};
use crate::integrate::{Integrator, Volume};
use crate::kdtree::KdTree;
use crate::output::{Aov, Image};
use crate::progress::Progress;
use crate::reconstruct::Reconstruction;
use crate::transfer::TransferFunction;

/// Builds the renderable volume for `field` of `h` under `tf`.
pub fn prepare(h: &Hierarchy, field: &str, tf: TransferFunction) -> anyhow::Result<Volume> {
    let tree = KdTree::build(h);
    let to_scaled = |v: f64| tf.to_scaled(v);
    let recon = Reconstruction::build(h, field, &to_scaled)?;
    let cell_size = (0..h.levels.len()).map(|l| h.cell_size(l).into_iter().fold(f64::INFINITY, f64::min)).collect();
    let empty = tree
        .bricks()
        .par_iter()
        .map(|b| {
            let [lo, hi] = recon.levels[b.level][b.box_index].range_of(&b.cells);
            // All NaN (lo > hi) maps to nothing too.
            lo > hi || tf.is_zero_on(lo, hi)
        })
        .collect();
    Ok(Volume {
        tree,
        field: recon,
        transfer: tf,
        domain_left: h.domain_left,
        domain_right: h.domain_right,
        cell_size,
        empty,
    })
}

/// Statistics of a render.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderStats {
    pub samples: u64,
    pub rays: u64,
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
    pub depth_opacity: f64,
}

/// Depth written where a ray never reaches the opacity threshold (Blender's
/// background depth).
pub const NO_DEPTH: f32 = 1e10;

/// Renders one view. Pixels are premultiplied RGBA; rows top to bottom.
pub fn render(vol: &Volume, cam: &Camera, it: &Integrator, progress: bool) -> (Image, RenderStats) {
    render_with(vol, cam, it, &AovRequest::default(), progress)
}

/// Renders one view with the requested AOV planes.
pub fn render_with(
    vol: &Volume,
    cam: &Camera,
    it: &Integrator,
    aovs: &AovRequest,
    progress: bool,
) -> (Image, RenderStats) {
    let [w, h] = cam.resolution;
    let mut img = Image::new(w, h);
    const ROWS: usize = 8;
    let depth_tau = if aovs.depth { -(1.0 - aovs.depth_opacity).ln() } else { f64::INFINITY };
    let (_, frame) = cam.pose();
    // Per pixel: RGBA, depth, tau.
    let mut extra = vec![(NO_DEPTH, 0f32); w * h];
    let bar = Progress::new(progress, h.div_ceil(ROWS) as u64, "rendering");
    let samples: u64 = img
        .rgba
        .par_chunks_mut(w * ROWS)
        .zip(extra.par_chunks_mut(w * ROWS))
        .enumerate()
        .map(|(band, (px, ex))| {
            if crate::interrupt::requested() {
                return 0; // Ctrl-C: the caller discards this frame
            }
            let mut n = 0;
            for (i, (p, e)) in px.iter_mut().zip(ex.iter_mut()).enumerate() {
                let (x, y) = (i % w, band * ROWS + i / w);
                if let Some(ray) = cam.ray(x, y) {
                    let r = vol.integrate_with_depth(&ray, it, depth_tau);
                    n += r.samples;
                    *p = [r.rgb[0] as f32, r.rgb[1] as f32, r.rgb[2] as f32, r.alpha() as f32];
                    let depth = r.depth_t.map(|t| match &cam.lens {
                        // Planar: from the near face of the ray slab; perspective:
                        // along the view axis (camera-space Z); all-round
                        // lenses: along the ray.
                        Lens::Planar(_) => t - ray.t0,
                        Lens::Perspective(_) => t * crate::camera::dot(ray.dir, frame.forward),
                        _ => t,
                    });
                    *e = (depth.map_or(NO_DEPTH, |d| d as f32), r.tau.min(f32::MAX as f64) as f32);
                }
            }
            bar.inc();
            n
        })
        .sum();
    bar.finish();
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
    (img, RenderStats { samples, rays: (w * h) as u64 })
}
