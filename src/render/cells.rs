//! The march through a brick of cell-constant data
//! ([`Reconstruction::Cells`](super::reconstruct::Reconstruction)): the
//! ray visits the cells it crosses in order (Amanatides & Woo 1987) and
//! integrates each crossing as one constant segment, exactly (emission
//! `ε(v)`, absorption `κ(v)` of the cell's value `v` over the length
//! inside it). There is no step density and no sampling error: an
//! emission-only projection is the sum `Σ ε(v_c) ℓ_c` over the crossed
//! cells, as yt's `ProjectionPlot` and `off_axis_projection` compute it.
//!
//! A crossing's ends are the ray's intersections with the cell's faces,
//! so the image is continuous in the camera except where a ray runs
//! exactly along a face (one of the two cells is taken there).

use super::integrate::March;
use super::reconstruct::VertexBox;
use crate::camera::Ray;
use crate::transfer::TransferFunction;

/// Integrates `[ta, tb]` of `ray` through the cells of `vb` (cell values,
/// x slowest); false once the ray is opaque enough to stop.
pub(super) fn march_cells(vb: &VertexBox, ray: &Ray, ta: f64, tb: f64, tf: &TransferFunction, m: &mut March) -> bool {
    let dims = vb.cells.dims;
    // Position in cells from the brick's corner: p(t) = p0 + t·dp.
    let p0 = [0, 1, 2].map(|a| (ray.origin[a] - vb.left_edge[a]) * vb.inv_cell[a]);
    let dp = [0, 1, 2].map(|a| ray.dir[a] * vb.inv_cell[a]);
    // The cell of the entry point (clamped: the entry lies on a face, where
    // rounding may put it a hair outside), the parameter of the next face
    // crossing per axis, and the parameter step between crossings.
    let mut c = [0i64; 3];
    let mut next = [f64::INFINITY; 3];
    let mut step = [0i64; 3];
    for a in 0..3 {
        let x = p0[a] + ta * dp[a];
        c[a] = (x.floor() as i64).clamp(0, dims[a] - 1);
        step[a] = if dp[a] > 0.0 {
            1
        } else if dp[a] < 0.0 {
            -1
        } else {
            0
        };
        next[a] = crossing(c[a], step[a], p0[a], dp[a]);
    }
    let (sy, sx) = (dims[2] as usize, (dims[1] * dims[2]) as usize);
    let mut t = ta;
    loop {
        let a = if next[0] <= next[1] && next[0] <= next[2] {
            0
        } else if next[1] <= next[2] {
            1
        } else {
            2
        };
        let exit = next[a].min(tb);
        if exit > t {
            let v = vb.values[c[0] as usize * sx + c[1] as usize * sy + c[2] as usize];
            let s = tf.sample(v);
            m.taken += 1;
            if let Some(u) = tf.integrate_between(&s, &s, exit - t, &mut m.light, m.depth_tau) {
                m.depth_t.get_or_insert(t + u);
            }
            if m.light.tau > m.stop_tau {
                return false;
            }
        }
        if exit >= tb {
            return true;
        }
        t = exit;
        c[a] += step[a];
        if c[a] < 0 || c[a] >= dims[a] {
            return true; // left the brick a rounding error before tb
        }
        next[a] = crossing(c[a], step[a], p0[a], dp[a]);
    }
}

/// The ray parameter where the ray leaves cell `c` along one axis (moving
/// `step` = ±1 cells, or never for 0). Computed from the face's position,
/// not accumulated, so the faces are where they are whatever the path.
#[inline(always)]
fn crossing(c: i64, step: i64, p0: f64, dp: f64) -> f64 {
    match step {
        1 => ((c + 1) as f64 - p0) / dp,
        -1 => (c as f64 - p0) / dp,
        _ => f64::INFINITY,
    }
}
