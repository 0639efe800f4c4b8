//! The render loop: one camera view of a volume into an RGBA image, in
//! parallel over rows of tiles with rayon. Every pixel is computed on its
//! own, so the image is bit-identical whatever the thread count.

use rayon::prelude::*;

use crate::amr::Hierarchy;
use crate::camera::Camera;
use crate::integrate::{Integrator, Volume};
use crate::kdtree::KdTree;
use crate::output::Image;
use crate::progress::Progress;
use crate::reconstruct::Reconstruction;
use crate::transfer::TransferFunction;

/// Builds the renderable volume for `field` of `h` under `tf`.
pub fn prepare(h: &Hierarchy, field: &str, tf: TransferFunction) -> anyhow::Result<Volume> {
    let tree = KdTree::build(h);
    let to_scaled = |v: f64| tf.to_scaled(v);
    let recon = Reconstruction::build(h, field, &to_scaled)?;
    let cell_size = (0..h.levels.len()).map(|l| h.cell_size(l).into_iter().fold(f64::INFINITY, f64::min)).collect();
    Ok(Volume { tree, field: recon, transfer: tf, domain_left: h.domain_left, domain_right: h.domain_right, cell_size })
}

/// Statistics of a render.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderStats {
    pub samples: u64,
    pub rays: u64,
}

/// Renders one view. Pixels are premultiplied RGBA; rows top to bottom.
pub fn render(vol: &Volume, cam: &Camera, it: &Integrator, progress: bool) -> (Image, RenderStats) {
    let [w, h] = cam.resolution;
    let mut img = Image::new(w, h);
    const ROWS: usize = 8;
    let bar = Progress::new(progress, h.div_ceil(ROWS) as u64, "rendering");
    let samples: u64 = img
        .rgba
        .par_chunks_mut(w * ROWS)
        .enumerate()
        .map(|(band, px)| {
            let mut n = 0;
            for (i, p) in px.iter_mut().enumerate() {
                let (x, y) = (i % w, band * ROWS + i / w);
                if let Some(ray) = cam.ray(x, y) {
                    let r = vol.integrate(&ray, it);
                    n += r.samples;
                    *p = [r.rgb[0] as f32, r.rgb[1] as f32, r.rgb[2] as f32, r.alpha() as f32];
                }
            }
            bar.inc();
            n
        })
        .sum();
    bar.finish();
    (img, RenderStats { samples, rays: (w * h) as u64 })
}
