//! Field reconstruction: from cell-centred AMR data to a function that is
//! trilinear inside every cell of every level and **continuous everywhere**,
//! across box faces and across level boundaries (no seams).
//!
//! Method (vertex-centred, with hanging-vertex constraints):
//! 1. Values are first mapped to the transfer function's scale (log10 or
//!    linear), so interpolation happens in the space colours are chosen in.
//! 2. Each box gets values at its cell *corners* (vertices). A vertex whose
//!    eight neighbouring cells all belong to this level (in this box or in a
//!    neighbouring box of the same level) takes their average; NaN cells are
//!    left out of the average (a vertex with only NaN neighbours is NaN,
//!    which the transfer function maps to nothing).
//! 3. A vertex on the boundary of the level's coverage — some neighbouring
//!    cell inside the domain belongs to no box of this level — takes the
//!    value of the coarser level's reconstruction at that point. The coarser
//!    reconstruction is trilinear within each coarse cell and every fine cell
//!    lies inside one coarse cell, so on the shared face the fine trilinear
//!    interpolant equals the coarse one exactly: no crack, no seam.
//! 4. At the domain faces, vertices are extrapolated linearly from the two
//!    vertices inside (axis by axis), so linear fields are reproduced
//!    exactly up to the domain boundary.
//!
//! Sampling a box is then plain trilinear interpolation of its vertex array.
//! Within a level, neighbouring boxes compute shared vertices from the same
//! cells, so they agree bit for bit.

use rayon::prelude::*;

use crate::amr::{Hierarchy, IndexBox};

/// Vertex values of one AMR box: `(dims + 1)` per axis, x slowest.
#[derive(Debug, Clone)]
pub struct VertexBox {
    pub cells: IndexBox,
    /// Dataset position of the box's lower corner, and cells per unit length.
    pub left_edge: [f64; 3],
    pub inv_cell: [f64; 3],
    pub values: Vec<f32>,
    /// Smallest and largest non-NaN vertex value (for empty-space skipping).
    pub range: [f32; 2],
}

impl VertexBox {
    fn stride(&self) -> (usize, usize) {
        let ny = self.cells.dims[1] as usize + 1;
        let nz = self.cells.dims[2] as usize + 1;
        (ny * nz, nz)
    }

    /// Trilinear sample at `p`, given in cells from the box's lower corner
    /// (vertex `(i, j, k)` sits at `p = (i, j, k)`). Points slightly outside
    /// the box are clamped onto it.
    #[inline]
    pub fn sample_local(&self, p: [f64; 3]) -> f32 {
        let (sx, sy) = self.stride();
        let mut base = 0usize;
        let mut f = [0f32; 3];
        for a in 0..3 {
            let n = self.cells.dims[a];
            let x = p[a].clamp(0.0, n as f64);
            let i = (x.floor() as i64).min(n - 1);
            f[a] = (x - i as f64) as f32;
            base += i as usize * [sx, sy, 1][a];
        }
        let v = &self.values;
        let c = |o: usize| v[base + o];
        let (x0, x1) = (1.0 - f[0], f[0]);
        let (y0, y1) = (1.0 - f[1], f[1]);
        let (z0, z1) = (1.0 - f[2], f[2]);
        let a = (c(0) * z0 + c(1) * z1) * y0 + (c(sy) * z0 + c(sy + 1) * z1) * y1;
        let b = (c(sx) * z0 + c(sx + 1) * z1) * y0 + (c(sx + sy) * z0 + c(sx + sy + 1) * z1) * y1;
        a * x0 + b * x1
    }

    /// Smallest and largest non-NaN vertex value over the vertices of
    /// `cells` (a sub-box of this box): bounds every sample inside it.
    pub fn range_of(&self, cells: &IndexBox) -> [f32; 2] {
        let (sx, sy) = self.stride();
        let mut r = [f32::INFINITY, f32::NEG_INFINITY];
        let lo = [0, 1, 2].map(|a| (cells.lo[a] - self.cells.lo[a]).max(0) as usize);
        let hi = [0, 1, 2].map(|a| ((cells.hi()[a] - self.cells.lo[a]) as usize).min(self.cells.dims[a] as usize));
        for i in lo[0]..=hi[0] {
            for j in lo[1]..=hi[1] {
                for v in &self.values[i * sx + j * sy + lo[2]..=i * sx + j * sy + hi[2]] {
                    if !v.is_nan() {
                        r = [r[0].min(*v), r[1].max(*v)];
                    }
                }
            }
        }
        r
    }

    /// Trilinear sample at a dataset position.
    #[inline]
    pub fn sample(&self, x: [f64; 3]) -> f32 {
        self.sample_local([0, 1, 2].map(|a| (x[a] - self.left_edge[a]) * self.inv_cell[a]))
    }
}

/// The reconstruction of one field over the whole hierarchy.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    pub levels: Vec<Vec<VertexBox>>,
}

const COVERED: u8 = 1;
const UNCOVERED: u8 = 2;
const OUTSIDE: u8 = 3;

impl Reconstruction {
    /// Builds vertex values for `field`, mapping each cell value through
    /// `to_scaled` first (e.g. log10 with a floor for values <= 0).
    pub fn build(h: &Hierarchy, field: &str, to_scaled: &(dyn Fn(f64) -> f64 + Sync)) -> anyhow::Result<Self> {
        let f = h
            .field(field)
            .ok_or_else(|| anyhow::anyhow!("no field \"{field}\" loaded (have: {})", h.field_names().join(", ")))?;
        let mut levels: Vec<Vec<VertexBox>> = Vec::with_capacity(h.levels.len());
        for l in 0..h.levels.len() {
            let boxes = &h.levels[l].boxes;
            let domain = h.level_domain(l);
            let dx = h.cell_size(l);
            let scaled: Vec<Vec<f64>> =
                f.levels[l].par_iter().map(|v| v.iter().map(|&x| to_scaled(x as f64)).collect()).collect();
            let coarser = if l > 0 { Some((&levels[l - 1], h.levels[l].ratio)) } else { None };
            let built: Vec<VertexBox> = (0..boxes.len())
                .into_par_iter()
                .map(|b| vertex_box(h, l, b, boxes, &scaled, &domain, dx, coarser))
                .collect();
            levels.push(built);
        }
        Ok(Reconstruction { levels })
    }

    /// The box of `level` containing `q` (in that level's index units,
    /// upper faces inclusive), and `q` relative to its lower corner.
    fn locate(boxes: &[VertexBox], q: [f64; 3]) -> Option<(&VertexBox, [f64; 3])> {
        boxes.iter().find_map(|b| {
            let hi = b.cells.hi();
            let inside = (0..3).all(|a| q[a] >= b.cells.lo[a] as f64 && q[a] <= hi[a] as f64);
            inside.then(|| (b, [0, 1, 2].map(|a| q[a] - b.cells.lo[a] as f64)))
        })
    }
}

/// Vertex values of box `b` of level `l`.
#[allow(clippy::too_many_arguments)]
fn vertex_box(
    h: &Hierarchy,
    l: usize,
    b: usize,
    boxes: &[IndexBox],
    scaled: &[Vec<f64>],
    domain: &IndexBox,
    dx: [f64; 3],
    coarser: Option<(&Vec<VertexBox>, i64)>,
) -> VertexBox {
    let bx = boxes[b];
    // Cells of the box grown by one, with their status.
    let grown = IndexBox::new(bx.lo.map(|v| v - 1), bx.dims.map(|v| v + 2));
    let n = grown.cells() as usize;
    let mut val = vec![f64::NAN; n];
    let mut status = vec![UNCOVERED; n];
    for (i, ob) in boxes.iter().enumerate() {
        let part = ob.intersect(&grown);
        if part.is_empty() {
            continue;
        }
        let src = &scaled[i];
        for x in part.lo[0]..part.hi()[0] {
            for y in part.lo[1]..part.hi()[1] {
                for z in part.lo[2]..part.hi()[2] {
                    let g = grown.offset([x, y, z]);
                    val[g] = src[ob.offset([x, y, z])];
                    status[g] = COVERED;
                }
            }
        }
    }
    let dhi = domain.hi();
    for x in grown.lo[0]..grown.hi()[0] {
        for y in grown.lo[1]..grown.hi()[1] {
            for z in grown.lo[2]..grown.hi()[2] {
                let c = [x, y, z];
                if (0..3).any(|a| c[a] < 0 || c[a] >= dhi[a]) {
                    status[grown.offset(c)] = OUTSIDE;
                }
            }
        }
    }

    let vd = bx.dims.map(|d| d + 1);
    let mut values = vec![0f32; (vd[0] * vd[1] * vd[2]) as usize];
    let mut constrained = vec![false; values.len()];
    let voff = |v: [i64; 3]| ((v[0] * vd[1] + v[1]) * vd[2] + v[2]) as usize;
    for i in 0..vd[0] {
        for j in 0..vd[1] {
            for k in 0..vd[2] {
                // Neighbouring cells of vertex (i, j, k): grown-box offsets (i..=i+1, ...).
                let (mut sum, mut cnt, mut hanging) = (0.0f64, 0u32, false);
                for o in 0..8 {
                    let c =
                        [bx.lo[0] - 1 + i + (o >> 2 & 1), bx.lo[1] - 1 + j + (o >> 1 & 1), bx.lo[2] - 1 + k + (o & 1)];
                    let g = grown.offset(c);
                    match status[g] {
                        COVERED if !val[g].is_nan() => {
                            sum += val[g];
                            cnt += 1;
                        }
                        UNCOVERED => hanging = true,
                        _ => {}
                    }
                }
                let at = voff([i, j, k]);
                values[at] = match (hanging, coarser) {
                    (true, Some((cboxes, r))) => {
                        let q = [0, 1, 2].map(|a| (bx.lo[a] + [i, j, k][a]) as f64 / r as f64);
                        constrained[at] = true;
                        match Reconstruction::locate(cboxes, q) {
                            Some((cb, p)) => cb.sample_local(p),
                            None => f32::NAN, // not nested: validation prevents this
                        }
                    }
                    _ if cnt > 0 => (sum / cnt as f64) as f32,
                    _ => f32::NAN,
                };
            }
        }
    }
    // Linear extrapolation onto the domain faces, axis by axis.
    for a in 0..3 {
        if bx.dims[a] < 2 {
            continue;
        }
        let faces = [(bx.lo[a] == 0, 0i64, 1i64), (bx.hi()[a] == dhi[a], bx.dims[a], -1)];
        for (on_face, plane, step) in faces {
            if !on_face {
                continue;
            }
            let (u, w) = ((a + 1) % 3, (a + 2) % 3);
            for p in 0..vd[u] {
                for q in 0..vd[w] {
                    let mut v = [0i64; 3];
                    v[a] = plane;
                    v[u] = p;
                    v[w] = q;
                    let at = voff(v);
                    if constrained[at] {
                        continue;
                    }
                    let mut v1 = v;
                    v1[a] += step;
                    let mut v2 = v;
                    v2[a] += 2 * step;
                    values[at] = 2.0 * values[voff(v1)] - values[voff(v2)];
                }
            }
        }
    }
    let range = values
        .iter()
        .filter(|v| !v.is_nan())
        .fold([f32::INFINITY, f32::NEG_INFINITY], |r, &v| [r[0].min(v), r[1].max(v)]);
    VertexBox { cells: bx, left_edge: h.left_edge(l, bx.lo), inv_cell: dx.map(|d| 1.0 / d), values, range }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amr::{synthetic, Selection};

    #[test]
    fn linear_field_is_reproduced_exactly_everywhere() {
        let h = synthetic::generate("linear:8", &Selection::all()).unwrap();
        let r = Reconstruction::build(&h, "density", &|v| v).unwrap();
        for (l, level) in r.levels.iter().enumerate() {
            for vb in level {
                for &p in &[[0.0; 3], [0.5, 0.25, 0.75], [1.0, 1.0, 1.0], [0.999, 0.001, 0.5]] {
                    let x = [0, 1, 2].map(|a| vb.left_edge[a] + p[a] * vb.cells.dims[a] as f64 / vb.inv_cell[a]);
                    let got = vb.sample(x) as f64;
                    let want = synthetic::linear_density(x);
                    assert!((got - want).abs() < 2e-5 * want, "level {l} at {x:?}: {got} vs {want}");
                }
            }
        }
    }
}
