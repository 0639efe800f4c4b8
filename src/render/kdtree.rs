//! kD-tree decomposition of an AMR hierarchy into single-resolution bricks
//! (after yt's AMRKDTree).
//!
//! Dividing nodes split space by an axis-aligned plane; leaves are bricks,
//! each covered by exactly one AMR box of the finest level present in it.
//! The tree gives a unique visibility order for any viewpoint or view
//! direction, per-ray front-to-back traversal, and the two load-balancing
//! decompositions (view-ordered chunks of equal cost, and breadth-first
//! view-independent subtrees).
//!
//! Construction works in the integer index space of the finest level, so
//! every split plane and brick corner is exact. A region becomes a leaf when
//! one box of the finest level intersecting it contains it; otherwise it is
//! split along the face of one of those boxes that lies inside the region
//! and is nearest its middle (keeps the tree balanced).

use crate::amr::{Hierarchy, IndexBox};
use crate::geom::View;

/// Largest brick edge, in cells of the brick's level.
pub const MAX_BRICK: i64 = 64;

/// A leaf: a box-aligned block of cells of one level.
#[derive(Debug, Clone, PartialEq)]
pub struct Brick {
    pub level: usize,
    /// Index of the covering box in `levels[level].boxes`.
    pub box_index: usize,
    /// The cells of its level the brick touches (outward rounded: a fine
    /// box's face may cut a coarse cell, so a coarse brick can hold part of
    /// a cell at its edge).
    pub cells: IndexBox,
    /// The exact region, in the finest level's index space.
    pub region: IndexBox,
    /// Corners in dataset positions.
    pub left_edge: [f64; 3],
    pub right_edge: [f64; 3],
    /// Estimated cost to render: its volume in cells of its level.
    pub cost: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Node {
    /// Split at `position` along `axis`; `left` holds the lower side.
    Split {
        axis: usize,
        position: f64,
        left: u32,
        right: u32,
    },
    Leaf(u32),
    /// A region no box covers (only if level 0 does not tile the domain).
    Empty,
}

#[derive(Debug, Clone)]
pub struct KdTree {
    nodes: Vec<Node>,
    bricks: Vec<Brick>,
    /// Region of each node, in dataset positions (for traversal and tests).
    bounds: Vec<([f64; 3], [f64; 3])>,
}

/// A box on some level, in the finest level's index space.
#[derive(Clone, Copy)]
struct Candidate {
    level: usize,
    index: usize,
    global: IndexBox,
}

impl KdTree {
    /// Builds the tree over all levels of `h`.
    pub fn build(h: &Hierarchy) -> KdTree {
        let finest = h.levels.len() - 1;
        let mut cands = Vec::new();
        for (l, level) in h.levels.iter().enumerate() {
            let r = h.refinement(finest) / h.refinement(l);
            for (i, b) in level.boxes.iter().enumerate() {
                cands.push(Candidate { level: l, index: i, global: b.refine(r) });
            }
        }
        let mut t = KdTree { nodes: Vec::new(), bricks: Vec::new(), bounds: Vec::new() };
        let ctx = Ctx { h, finest };
        t.grow(&ctx, h.level_domain(finest), cands);
        t
    }

    fn grow(&mut self, ctx: &Ctx, region: IndexBox, cands: Vec<Candidate>) -> u32 {
        let id = self.nodes.len() as u32;
        self.nodes.push(Node::Empty);
        self.bounds.push((ctx.position(region.lo), ctx.position(region.hi())));
        let Some(top) = cands.iter().map(|c| c.level).max() else {
            return id;
        };
        let finest: Vec<&Candidate> = cands.iter().filter(|c| c.level == top).collect();
        if let Some(c) = finest.iter().find(|c| c.global.contains_box(&region)) {
            let r = ctx.h.refinement(ctx.finest) / ctx.h.refinement(top);
            // A large single-resolution region is cut into bricks of at most
            // MAX_BRICK cells of its level per axis (at multiples of 8 cells,
            // the empty-space block): bounded memory while a brick is built,
            // fine-grained batches under --memory and MPI parts, and bricks
            // that fit in cache.
            let longest = (0..3).max_by_key(|&a| region.dims[a]).expect("three axes");
            if region.dims[longest] > MAX_BRICK * r {
                let hi = region.hi()[longest];
                let step = 8 * r;
                let mid = (region.lo[longest] + hi) / 2;
                let at = (mid + step / 2).div_euclid(step) * step;
                if at > region.lo[longest] && at < hi {
                    return self.split(ctx, id, region, cands, longest, at);
                }
            }
            let lo = region.lo.map(|v| v.div_euclid(r));
            let hi = region.hi().map(|v| (v + r - 1).div_euclid(r));
            let cells = IndexBox::new(lo, [0, 1, 2].map(|a| hi[a] - lo[a]));
            let brick = Brick {
                level: top,
                box_index: c.index,
                left_edge: ctx.position(region.lo),
                right_edge: ctx.position(region.hi()),
                cost: region.cells() as f64 / (r * r * r) as f64,
                cells,
                region,
            };
            self.nodes[id as usize] = Node::Leaf(self.bricks.len() as u32);
            self.bricks.push(brick);
            return id;
        }
        // A face of a finest-level box strictly inside the region, nearest
        // the region's middle relative to its extent along that axis.
        let hi = region.hi();
        let mut best: Option<(f64, usize, i64)> = None;
        for c in &finest {
            let ch = c.global.hi();
            for a in 0..3 {
                for f in [c.global.lo[a], ch[a]] {
                    if f > region.lo[a] && f < hi[a] {
                        let mid = 0.5 * (region.lo[a] + hi[a]) as f64;
                        let score = (f as f64 - mid).abs() / region.dims[a] as f64;
                        if best.is_none_or(|b| score < b.0) {
                            best = Some((score, a, f));
                        }
                    }
                }
            }
        }
        let (_, axis, at) = best.expect("a box that meets but does not contain a region has a face inside it");
        self.split(ctx, id, region, cands, axis, at)
    }

    /// Makes node `id` a split of `region` at `at` along `axis`.
    fn split(&mut self, ctx: &Ctx, id: u32, region: IndexBox, cands: Vec<Candidate>, axis: usize, at: i64) -> u32 {
        let hi = region.hi();
        let mut lo_box = region;
        lo_box.dims[axis] = at - region.lo[axis];
        let mut hi_box = region;
        hi_box.lo[axis] = at;
        hi_box.dims[axis] = hi[axis] - at;
        let (lc, hc): (Vec<_>, Vec<_>) = (
            cands.iter().filter(|c| !c.global.intersect(&lo_box).is_empty()).copied().collect(),
            cands.iter().filter(|c| !c.global.intersect(&hi_box).is_empty()).copied().collect(),
        );
        drop(cands);
        let left = self.grow(ctx, lo_box, lc);
        let right = self.grow(ctx, hi_box, hc);
        let mut p = [0i64; 3];
        p[axis] = at;
        let position = ctx.position(p)[axis];
        self.nodes[id as usize] = Node::Split { axis, position, left, right };
        id
    }

    pub fn bricks(&self) -> &[Brick] {
        &self.bricks
    }

    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn root(&self) -> u32 {
        0
    }

    /// The region a node covers, in dataset positions.
    pub fn node_bounds(&self, node: u32) -> ([f64; 3], [f64; 3]) {
        self.bounds[node as usize]
    }

    /// Whether `first` should be visited before `second` (children of a
    /// split along `axis` at `position`, left = lower) front to back.
    fn left_first(view: View, axis: usize, position: f64) -> bool {
        match view {
            View::Point(p) => p[axis] < position,
            View::Direction(d) => d[axis] >= 0.0,
        }
    }

    /// Brick indices in visibility order: front to back (nearest first)
    /// or back to front.
    pub fn order(&self, view: View, front_to_back: bool) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.bricks.len());
        self.visit_nodes(self.root(), view, &mut |n| {
            if let Node::Leaf(b) = self.nodes[n as usize] {
                out.push(b);
            }
            true
        });
        if !front_to_back {
            out.reverse();
        }
        out
    }

    /// Visits nodes front to back; `f` returns false to not descend.
    fn visit_nodes(&self, node: u32, view: View, f: &mut impl FnMut(u32) -> bool) {
        if !f(node) {
            return;
        }
        if let Node::Split { axis, position, left, right } = self.nodes[node as usize] {
            let (a, b) = if Self::left_first(view, axis, position) { (left, right) } else { (right, left) };
            self.visit_nodes(a, view, f);
            self.visit_nodes(b, view, f);
        }
    }

    /// Decomposition (a): the front-to-back order cut into `n` contiguous
    /// chunks of nearly equal estimated cost (view dependent; chunk 0 is
    /// nearest). Returns brick-index chunks, some possibly empty.
    pub fn cost_chunks(&self, view: View, n: usize) -> Vec<Vec<u32>> {
        let order = self.order(view, true);
        let total: f64 = self.bricks.iter().map(|b| b.cost).sum();
        let mut chunks = vec![Vec::new(); n.max(1)];
        let mut acc = 0.0;
        for b in order {
            let c = self.bricks[b as usize].cost;
            // Assign by the cost midpoint so chunk boundaries fall where
            // the running cost crosses k * total / n.
            let k = (((acc + 0.5 * c) / total) * n as f64).floor() as usize;
            chunks[k.min(n - 1)].push(b);
            acc += c;
        }
        chunks
    }

    /// Decomposition (b): `n` view-independent subtrees, by expanding the
    /// tree breadth first until there are `n` of them (fewer if the tree
    /// has fewer leaves). Returns subtree root nodes in breadth-first order.
    pub fn breadth_first_subtrees(&self, n: usize) -> Vec<u32> {
        let mut frontier = std::collections::VecDeque::from([self.root()]);
        let mut done = Vec::new(); // leaves that cannot be split further
        while frontier.len() + done.len() < n {
            let Some(node) = frontier.pop_front() else { break };
            match self.nodes[node as usize] {
                Node::Split { left, right, .. } => {
                    frontier.push_back(left);
                    frontier.push_back(right);
                }
                _ => done.push(node),
            }
        }
        let mut all: Vec<u32> = done.into_iter().chain(frontier).collect();
        all.sort_unstable();
        all
    }

    /// The subtree roots in front-to-back order for `view` (the order their
    /// images must be composited in).
    pub fn order_subtrees(&self, roots: &[u32], view: View) -> Vec<u32> {
        let mut out = Vec::with_capacity(roots.len());
        self.visit_nodes(self.root(), view, &mut |n| {
            if roots.contains(&n) {
                out.push(n);
                false
            } else {
                true
            }
        });
        out
    }

    /// The bricks under a node.
    pub fn bricks_under(&self, node: u32) -> Vec<u32> {
        let mut out = Vec::new();
        self.visit_nodes(node, View::Direction([1.0, 1.0, 1.0]), &mut |n| {
            if let Node::Leaf(b) = self.nodes[n as usize] {
                out.push(b);
            }
            true
        });
        out
    }

    /// Calls `f(brick, t_enter, t_exit)` for each brick the ray
    /// `origin + t * dir` crosses within `[t0, t1]`, front to back; `f`
    /// returns false to stop (early ray termination).
    pub fn traverse(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        t0: f64,
        t1: f64,
        f: &mut impl FnMut(u32, f64, f64) -> bool,
    ) {
        let inv = dir.map(|d| 1.0 / d);
        // Explicit stack: (node, t_enter, t_exit).
        let mut stack: Vec<(u32, f64, f64)> = Vec::with_capacity(64);
        stack.push((self.root(), t0, t1));
        while let Some((node, ta, tb)) = stack.pop() {
            if ta > tb {
                continue;
            }
            match self.nodes[node as usize] {
                Node::Empty => {}
                Node::Leaf(b) => {
                    if !f(b, ta, tb) {
                        return;
                    }
                }
                Node::Split { axis, position, left, right } => {
                    let (o, d) = (origin[axis], dir[axis]);
                    let ts = (position - o) * inv[axis];
                    if ts > ta && ts < tb {
                        let (near, far) = if d > 0.0 { (left, right) } else { (right, left) };
                        // Pop order is near first.
                        stack.push((far, ts, tb));
                        stack.push((near, ta, ts));
                    } else {
                        // The segment stays on one side; a ray lying in the
                        // plane goes to the upper side, as cells are half-open.
                        let m = o + 0.5 * (ta + tb) * d;
                        stack.push((if m < position { left } else { right }, ta, tb));
                    }
                }
            }
        }
    }
}

struct Ctx<'a> {
    h: &'a Hierarchy,
    finest: usize,
}

impl Ctx<'_> {
    /// Dataset position of a finest-level index-space lattice point.
    fn position(&self, g: [i64; 3]) -> [f64; 3] {
        let n = self.h.level_domain(self.finest).dims;
        [0, 1, 2].map(|a| {
            let f = g[a] as f64 / n[a] as f64;
            // Interpolate between the edges so that the domain faces are
            // reproduced exactly.
            self.h.domain_left[a] * (1.0 - f) + self.h.domain_right[a] * f
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amr::{synthetic, Selection};

    #[test]
    fn gauss_tree_has_single_resolution_leaves() {
        let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
        let t = KdTree::build(&h);
        let vol: f64 =
            t.bricks().iter().map(|b| (0..3).map(|a| b.right_edge[a] - b.left_edge[a]).product::<f64>()).sum();
        assert!((vol - 1.0).abs() < 1e-12, "leaves tile the unit cube: {vol}");
        assert!(t.bricks().iter().any(|b| b.level == 2));
    }
}
