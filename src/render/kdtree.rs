//! kD-tree decomposition of an AMR hierarchy into single-resolution bricks
//! (after yt's AMRKDTree).
//!
//! Dividing nodes split space by an axis-aligned plane; leaves are bricks,
//! each covered by exactly one AMR box of the finest level present in it.
//! The boxes are the hierarchy's after `amr::coalesce`: grids that tile a
//! larger box side by side count as that box (2 240 grids of 8³ cut from 4
//! boxes give the bricks of the 4), so a ray crosses as few bricks as the
//! refinement needs, not as many as the files hold.
//! The tree gives a unique visibility order for any viewpoint or view
//! direction, per-ray front-to-back traversal, and the two load-balancing
//! decompositions (view-ordered chunks of equal cost, and breadth-first
//! view-independent subtrees).
//!
//! Construction works in the integer index space of the finest level, so
//! every split plane and brick corner is exact. A region becomes a leaf when
//! one box of the finest level intersecting it contains it; otherwise it is
//! split along a face, inside the region, of one of the boxes (any level)
//! finer than the finest box containing it: the face that straddles the
//! fewest of those boxes, then the most balanced one (see
//! `Builder::plane`). Cutting at a fine box's face nearest the middle, as
//! before, sliced every coarser box and coarse region it crossed: about 37
//! bricks per box at 1e5 boxes, half of them thinner than one cell of their
//! level. Properly nested patches (each inside one parent, as clustering
//! per parent box makes them) can nearly always be separated without
//! cutting any box: about 2.6 bricks per box, none thinner than a cell.
//!
//! Storage: only the dividing nodes are stored (16 bytes each, depth
//! first), each naming its children as another split or a brick, so the
//! per-ray traversal and the per-view ordering read one small array and
//! never load a leaf node. Bricks are numbered depth first too, so every
//! subtree's bricks are a contiguous range of brick indices. Node ids, as
//! the decompositions use them, number every node (splits and leaves)
//! depth first, left before right: a split's left child's id is its own
//! plus one, its right child's is kept beside it.
//!
//! The build is O(n log² n) in the boxes (each node sorts the boxes
//! meeting it along each axis, with no allocation per node); the ordering of a view
//! is O(bricks) copying plus a walk over the subtrees that the viewpoint's
//! three axis planes cut (see [`KdTree::order`]).

use std::mem::MaybeUninit;

use crate::amr::coalesce::coalesce_levels;
use crate::amr::{Hierarchy, IndexBox};
use crate::geom::View;

/// Largest brick edge, in cells of the brick's level.
pub const MAX_BRICK: i64 = 64;

/// Subtrees of at most this many bricks that a viewpoint's axis planes
/// cut are walked split by split in `order`: cheaper than keeping the
/// books of their octant ranges (8 to 32 measured the same).
const WALK_BELOW: u32 = 16;

/// A leaf: a box-aligned block of cells of one level.
#[derive(Debug, Clone, PartialEq)]
pub struct Brick {
    /// The AMR level whose cells the brick holds.
    pub level: usize,
    /// The box of its level that covers it, in cells of that level: one
    /// of the level's boxes, or several of them that tile a larger box
    /// merged into it (`amr::coalesce`).
    pub covering: IndexBox,
    /// The cells of its level the brick touches (outward rounded: a fine
    /// box's face may cut a coarse cell, so a coarse brick can hold part of
    /// a cell at its edge).
    pub cells: IndexBox,
    /// The exact region, in the finest level's index space.
    pub region: IndexBox,
    /// Lower corner, in dataset positions.
    pub left_edge: [f64; 3],
    /// Upper corner, in dataset positions.
    pub right_edge: [f64; 3],
    /// Estimated cost to render: its volume in cells of its level.
    pub cost: f64,
}

/// A node, by node id (see [`KdTree::node`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Node {
    /// Split at `position` along `axis`; `left` holds the lower side.
    Split {
        /// 0, 1 or 2: the plane's normal axis.
        axis: usize,
        /// The plane's coordinate along `axis`, dataset units.
        position: f64,
        /// Node id of the lower side.
        left: u32,
        /// Node id of the upper side.
        right: u32,
    },
    /// A brick (its index in [`KdTree::bricks`]).
    Leaf(u32),
    /// A region no box covers (only if level 0 does not tile the domain).
    Empty,
}

/// A child as stored: another split (index into `splits`), a brick, or
/// nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Child {
    Split(u32),
    Leaf(u32),
    Empty,
}

/// A dividing node as stored, in 16 bytes: the children as [`Child`]ren
/// packed into `left` and `right` (kind in the top two bits, index below),
/// the axis in the next two bits of `left`.
#[derive(Debug, Clone, Copy)]
struct Split {
    position: f64,
    left: u32,
    right: u32,
}

/// Splits and bricks an index can name: below the kind and axis bits
/// (2^28 bricks would take 45 GB of `Brick`s, beyond any machine this runs on).
const INDEX_BITS: u32 = 28;
const INDEX_MASK: u32 = (1 << INDEX_BITS) - 1;
const SPLIT: u32 = 0;
const LEAF: u32 = 1;
const EMPTY: u32 = 2;

impl Child {
    fn pack(self) -> u32 {
        let (kind, index) = match self {
            Child::Split(i) => (SPLIT, i),
            Child::Leaf(b) => (LEAF, b),
            Child::Empty => (EMPTY, 0),
        };
        kind << 30 | index
    }

    #[inline(always)]
    fn unpack(v: u32) -> Child {
        let index = v & INDEX_MASK;
        match v >> 30 {
            SPLIT => Child::Split(index),
            LEAF => Child::Leaf(index),
            _ => Child::Empty,
        }
    }
}

impl Split {
    #[inline(always)]
    fn left(&self) -> Child {
        Child::unpack(self.left)
    }

    #[inline(always)]
    fn right(&self) -> Child {
        Child::unpack(self.right)
    }

    /// Both children as packed [`Child`]ren (the axis bits cleared), for
    /// the ray walk's stack.
    #[inline(always)]
    fn packed_children(&self) -> (u32, u32) {
        (self.left & !(3 << INDEX_BITS), self.right)
    }

    #[inline(always)]
    fn axis(&self) -> usize {
        (self.left >> INDEX_BITS & 3) as usize
    }
}

/// Per split, whether a brick of interest lies beneath it
/// ([`KdTree::occupancy`]).
#[derive(Debug, Clone)]
pub struct Occupancy(Vec<bool>);

/// The kD-tree of a hierarchy's bricks: built once per hierarchy
/// ([`KdTree::build`]), then asked for visibility orders, per-ray
/// traversals and load-balancing decompositions (see the module notes).
#[derive(Debug, Clone)]
pub struct KdTree {
    /// Dividing nodes, depth first (a split's left child, if a split, is
    /// the next one).
    splits: Vec<Split>,
    /// Node id of each split's right child (its left child's is its own
    /// plus one); for the decompositions, not the traversals.
    right_ids: Vec<u32>,
    /// Bricks under each split's left child.
    left_bricks: Vec<u32>,
    /// The brick order of octants 1 to 6, `bricks.len()` each (see
    /// `order`); `None` if split positions were not strictly increasing
    /// (then every order walks the tree).
    octants: Option<Vec<u32>>,
    bricks: Vec<Brick>,
    root: Child,
    /// Number of nodes (splits and leaves).
    node_count: u32,
    /// Splits on the longest path from the root to a leaf.
    depth: usize,
    /// The domain's corners in dataset positions (the root's region; the
    /// others are found by descending, see `node_bounds`).
    domain: ([f64; 3], [f64; 3]),
}

/// A box on some level, in the finest level's index space (as corners: the
/// split tests compare a face with one coordinate).
#[derive(Clone, Copy)]
struct Candidate {
    lo: [i64; 3],
    hi: [i64; 3],
    level: u32,
    index: u32,
}

impl Candidate {
    fn contains(&self, r: &IndexBox) -> bool {
        let rh = r.hi();
        (0..3).all(|a| r.lo[a] >= self.lo[a] && rh[a] <= self.hi[a])
    }
}

/// Construction state. `cands` is one stack of candidate lists: a node's
/// candidates are `cands[start..]`, its children's lists are pushed above
/// them and popped when the child is done, so the build allocates nothing
/// per node.
struct Builder<'a> {
    h: &'a Hierarchy,
    /// Per level, its boxes as the tree covers them (`amr::coalesce_levels`).
    boxes: Vec<Vec<IndexBox>>,
    finest: usize,
    /// The finest level's domain in cells.
    n: [i64; 3],
    splits: Vec<Split>,
    right_ids: Vec<u32>,
    left_bricks: Vec<u32>,
    bricks: Vec<Brick>,
    /// Node ids handed out so far.
    ids: u32,
    /// Depth of the node being grown, and the largest so far.
    depth: usize,
    max_depth: usize,
    cands: Vec<Candidate>,
    /// One axis's lower and upper candidate faces, sorted (`plane`'s
    /// scratch, reused by every node).
    los: Vec<i64>,
    his: Vec<i64>,
    /// Each level's cell edge in cells of the finest level.
    spans: Vec<i64>,
}

impl KdTree {
    /// Builds the tree over all levels of `h` (a valid hierarchy: boxes of
    /// one level do not overlap, see `Hierarchy::validate`).
    pub fn build(h: &Hierarchy) -> KdTree {
        let finest = h.levels.len() - 1;
        // Grids that tile a larger box are covered as that box: the bricks
        // a ray crosses, not the cells, set the render's overhead.
        let boxes = coalesce_levels(h);
        let total: usize = boxes.iter().map(Vec::len).sum();
        // Level by level, so every candidate list (a filtered part of this
        // one) is sorted by level and its finest boxes are its last ones.
        let mut cands = Vec::with_capacity(4 * total);
        for (l, level) in boxes.iter().enumerate() {
            let r = h.refinement(finest) / h.refinement(l);
            for (i, b) in level.iter().enumerate() {
                let g = b.refine(r);
                cands.push(Candidate { lo: g.lo, hi: g.hi(), level: l as u32, index: i as u32 });
            }
        }
        let domain = h.level_domain(finest);
        let mut b = Builder {
            h,
            boxes,
            finest,
            n: domain.dims,
            splits: Vec::new(),
            right_ids: Vec::new(),
            left_bricks: Vec::new(),
            bricks: Vec::new(),
            ids: 0,
            depth: 0,
            max_depth: 0,
            cands,
            los: Vec::new(),
            his: Vec::new(),
            spans: (0..=finest).map(|l| h.refinement(finest) / h.refinement(l)).collect(),
        };
        let root = b.grow(domain, 0, None);
        let corners = (b.position(domain.lo), b.position(domain.hi()));
        // The octant orders need every split inside a region to lie strictly
        // inside its extent in positions too: adjacent lattice planes must
        // map to distinct, increasing positions. Rounding moves a position
        // by a few units in the last place of the domain's corners, so a
        // wide margin over that decides it.
        let spacing_ok = (0..3).all(|a| {
            let (l, r) = (h.domain_left[a], h.domain_right[a]);
            (r - l) / domain.dims[a] as f64 > (l.abs() + r.abs()) * f64::EPSILON * 256.0
        });
        // Growth leaves up to half of each array unused; the tree lives long.
        b.splits.shrink_to_fit();
        b.right_ids.shrink_to_fit();
        b.left_bricks.shrink_to_fit();
        b.bricks.shrink_to_fit();
        let mut t = KdTree {
            splits: b.splits,
            right_ids: b.right_ids,
            left_bricks: b.left_bricks,
            octants: None,
            bricks: b.bricks,
            root,
            node_count: b.ids,
            depth: b.max_depth,
            domain: corners,
        };
        if spacing_ok {
            t.octants = Some(t.octant_orders());
        }
        t
    }
}

impl Builder<'_> {
    /// Dataset position of a finest-level index-space lattice coordinate.
    fn coordinate(&self, a: usize, g: i64) -> f64 {
        let f = g as f64 / self.n[a] as f64;
        // Interpolate between the edges so that the domain faces are
        // reproduced exactly.
        self.h.domain_left[a] * (1.0 - f) + self.h.domain_right[a] * f
    }

    fn position(&self, g: [i64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| self.coordinate(a, g[a]))
    }

    /// A new node id.
    fn id(&mut self) -> u32 {
        self.max_depth = self.max_depth.max(self.depth);
        let id = self.ids;
        self.ids = id.checked_add(1).expect("kD-tree: more than 2^32 nodes");
        id
    }

    /// Grows the subtree of `region`. The boxes meeting it are `fixed`,
    /// the finest box known to contain it (and so every region inside it),
    /// and, of finer levels, `cands[start..]` (sorted by level): boxes of
    /// `fixed`'s level or coarser can never be the finest anywhere inside,
    /// so they are not carried.
    fn grow(&mut self, region: IndexBox, start: usize, fixed: Option<(u32, u32)>) -> Child {
        let carried = &self.cands[start..];
        // The finest carried box that contains the region is the only box
        // of its level meeting it (boxes of a level do not overlap): the
        // boxes after it are finer, the ones before it can go.
        let (fixed, start) = match carried.iter().rposition(|c| c.contains(&region)) {
            Some(i) => (Some((carried[i].level, carried[i].index)), start + i + 1),
            None => (fixed, start),
        };
        let cands = &self.cands[start..];
        let Some(top) = cands.last().map(|c| c.level) else {
            // Nothing finer than `fixed` meets the region: a leaf of it.
            return match fixed {
                Some((level, index)) => self.cover(region, level as usize, index as usize),
                None => {
                    self.id();
                    Child::Empty
                }
            };
        };
        // The finest boxes meeting the region, none of which contains it.
        let first = cands.iter().rposition(|c| c.level != top).map_or(0, |i| i + 1);
        let (axis, at) = self.plane(region, start);
        let finest = &self.cands[start + first..];
        let (lo_box, hi_box) = halves(region, axis, at);
        // A half that a finest box contains has that box as its finest
        // (the box meets it, and no other box of its level does where it
        // lies): it is covered at once, without its candidates.
        let covering = |half: &IndexBox| finest.iter().find(|c| c.contains(half)).map(|c| c.index as usize);
        let (left_box, right_box) = (covering(&lo_box), covering(&hi_box));
        let level = top as usize;
        let s = self.open_split();
        // Every candidate meets the region, so along the other axes it
        // meets both halves: one comparison decides each side.
        let end = self.cands.len();
        let left = match left_box {
            Some(index) => self.cover(lo_box, level, index),
            None => {
                for i in start..end {
                    let c = self.cands[i];
                    if c.lo[axis] < at {
                        self.cands.push(c);
                    }
                }
                let left = self.grow(lo_box, end, fixed);
                self.cands.truncate(end);
                left
            }
        };
        self.start_right(s);
        let right = match right_box {
            Some(index) => self.cover(hi_box, level, index),
            None => {
                for i in start..end {
                    let c = self.cands[i];
                    if c.hi[axis] > at {
                        self.cands.push(c);
                    }
                }
                let right = self.grow(hi_box, end, fixed);
                self.cands.truncate(end);
                right
            }
        };
        self.close_split(s, axis, at, left, right)
    }

    /// The split plane of `region`, whose candidates are `cands[start..]`
    /// (all meet it, none contains it): of the faces of every candidate,
    /// of any level, strictly inside the region, the one that
    /// 1. straddles the fewest candidates (each straddled box is cut in
    ///    two, and its pieces cut again by the planes of either side: a
    ///    plane through a fine box's face that crosses coarser boxes slices
    ///    them and their complements into slivers);
    /// 2. then leaves the fewest candidates on its larger side (a balanced
    ///    tree, so the build stays O(n log n) and rays cross few splits);
    /// 3. then lies on the coarsest level's lattice (a coarse region cut
    ///    there keeps whole cells);
    /// 4. then is nearest the region's middle relative to its extent along
    ///    that axis.
    ///
    /// On ties, the first such face, axes in order and positions
    /// increasing. Per axis the candidates' lower and upper faces are sorted once
    /// and swept: at a face `x`, `#(lo < x)` candidates meet the lower side,
    /// `#(hi > x)` the upper one, and `#(lo < x) - #(hi <= x)` straddle it.
    fn plane(&mut self, region: IndexBox, start: usize) -> (usize, i64) {
        let hi = region.hi();
        let m = self.cands.len() - start;
        let mut best: Option<(PlaneKey, usize, i64)> = None;
        for (a, &top) in hi.iter().enumerate() {
            self.los.clear();
            self.his.clear();
            for c in &self.cands[start..] {
                self.los.push(c.lo[a]);
                self.his.push(c.hi[a]);
            }
            self.los.sort_unstable();
            self.his.sort_unstable();
            let (los, his) = (&self.los, &self.his);
            let mid = 0.5 * (region.lo[a] + top) as f64;
            let (mut i, mut j) = (0, 0);
            // Faces in increasing order: `x` is the least not yet passed, so
            // `i` counts the lower faces below it and `j` the upper ones.
            while i < m || j < m {
                let x = match (los.get(i), his.get(j)) {
                    (Some(&l), Some(&h)) => l.min(h),
                    (Some(&l), None) => l,
                    (None, Some(&h)) => h,
                    (None, None) => unreachable!("the loop runs while a face is left"),
                };
                let mut upto = j;
                while upto < m && his[upto] == x {
                    upto += 1;
                }
                if x > region.lo[a] && x < top {
                    let key = PlaneKey {
                        straddled: i - upto,
                        larger_side: i.max(m - upto),
                        lattice: self.lattice_rank(x),
                        off_middle: (x as f64 - mid).abs() / region.dims[a] as f64,
                    };
                    if best.is_none_or(|(b, _, _)| key.beats(&b)) {
                        best = Some((key, a, x));
                    }
                }
                while i < m && los[i] == x {
                    i += 1;
                }
                j = upto;
            }
        }
        let (_, axis, at) = best.expect("a box that meets but does not contain a region has a face inside it");
        (axis, at)
    }

    /// 0 for a lattice coordinate of the finest level on level 0's lattice
    /// (a face level 0's cells can have), 1 on level 1's, and so on.
    fn lattice_rank(&self, x: i64) -> usize {
        self.spans.iter().position(|&r| x % r == 0).unwrap_or(self.spans.len())
    }

    /// Reserves the next split (depth first: before its children).
    fn open_split(&mut self) -> usize {
        self.id();
        let s = self.splits.len();
        assert!(s <= INDEX_MASK as usize, "kD-tree: more than 2^{INDEX_BITS} splits");
        self.splits.push(Split { position: 0.0, left: 0, right: 0 });
        self.right_ids.push(0);
        // The first brick of its subtree, until `start_right`.
        self.left_bricks.push(self.bricks.len() as u32);
        self.depth += 1;
        s
    }

    /// Notes, between split `s`'s children, its right child's id and the
    /// bricks made since it was opened (its left subtree's).
    fn start_right(&mut self, s: usize) {
        self.right_ids[s] = self.ids;
        self.left_bricks[s] = self.bricks.len() as u32 - self.left_bricks[s];
    }

    /// Completes split `s` at `at` along `axis` once its children are grown.
    fn close_split(&mut self, s: usize, axis: usize, at: i64, left: Child, right: Child) -> Child {
        self.depth -= 1;
        let position = self.coordinate(axis, at);
        self.splits[s] = Split { position, left: left.pack() | (axis as u32) << INDEX_BITS, right: right.pack() };
        Child::Split(s as u32)
    }

    /// The subtree of `region`, which box `index` of level `level` (the
    /// finest there) contains: one brick, or, if the region is large, a
    /// subtree of bricks.
    ///
    /// A large single-resolution region is cut into bricks of at most
    /// MAX_BRICK cells of its level per axis (at multiples of 8 cells, the
    /// empty-space block): bounded memory while a brick is built,
    /// fine-grained batches under --memory and MPI parts, and bricks that
    /// fit in cache. Inside it, the same box is the finest and contains
    /// every piece (no other box of its level overlaps it), so the pieces
    /// need no candidates.
    fn cover(&mut self, region: IndexBox, level: usize, index: usize) -> Child {
        let r = self.h.refinement(self.finest) / self.h.refinement(level);
        let longest = (0..3).max_by_key(|&a| region.dims[a]).expect("three axes");
        if region.dims[longest] > MAX_BRICK * r {
            let hi = region.hi()[longest];
            let step = 8 * r;
            let mid = (region.lo[longest] + hi) / 2;
            let at = (mid + step / 2).div_euclid(step) * step;
            if at > region.lo[longest] && at < hi {
                let (lo_box, hi_box) = halves(region, longest, at);
                let s = self.open_split();
                let left = self.cover(lo_box, level, index);
                self.start_right(s);
                let right = self.cover(hi_box, level, index);
                return self.close_split(s, longest, at, left, right);
            }
        }
        self.id();
        let lo = region.lo.map(|v| v.div_euclid(r));
        let hi = region.hi().map(|v| (v + r - 1).div_euclid(r));
        let cells = IndexBox::new(lo, [0, 1, 2].map(|a| hi[a] - lo[a]));
        let brick = Brick {
            level,
            covering: self.boxes[level][index],
            left_edge: self.position(region.lo),
            right_edge: self.position(region.hi()),
            // In floats: a coarse region of a deep hierarchy has more
            // finest-level cells than an i64 holds.
            cost: region.dims.iter().map(|&d| d as f64).product::<f64>() / (r as f64).powi(3),
            cells,
            region,
        };
        let b = self.bricks.len() as u32;
        assert!(b <= INDEX_MASK, "kD-tree: more than 2^{INDEX_BITS} bricks");
        self.bricks.push(brick);
        Child::Leaf(b)
    }
}

/// The output of an order: every brick once, so a buffer of the bricks'
/// count written front to back (no capacity checks in the walks).
struct Out {
    buf: Vec<u32>,
    len: usize,
}

impl Out {
    fn new(n: usize) -> Out {
        Out { buf: vec![0; n], len: 0 }
    }

    #[inline(always)]
    fn push(&mut self, b: u32) {
        self.buf[self.len] = b;
        self.len += 1;
    }

    fn extend(&mut self, bricks: impl ExactSizeIterator<Item = u32>) {
        let k = bricks.len();
        for (o, b) in self.buf[self.len..self.len + k].iter_mut().zip(bricks) {
            *o = b;
        }
        self.len += k;
    }

    fn extend_from_slice(&mut self, bricks: &[u32]) {
        self.buf[self.len..self.len + bricks.len()].copy_from_slice(bricks);
        self.len += bricks.len();
    }

    fn finish(mut self) -> Vec<u32> {
        assert_eq!(self.len, self.buf.len(), "an order holds every brick once");
        self.buf.truncate(self.len);
        self.buf
    }
}

/// How a split plane ranks (see `Builder::plane`): lexicographic, smaller
/// first.
#[derive(Clone, Copy)]
struct PlaneKey {
    /// Candidates the plane cuts in two.
    straddled: usize,
    /// Candidates meeting its larger side.
    larger_side: usize,
    /// The coarsest level whose lattice holds it (see `lattice_rank`).
    lattice: usize,
    /// Its distance to the region's middle, over the region's extent.
    off_middle: f64,
}

impl PlaneKey {
    fn beats(&self, o: &PlaneKey) -> bool {
        (self.straddled, self.larger_side, self.lattice)
            .cmp(&(o.straddled, o.larger_side, o.lattice))
            .then(self.off_middle.total_cmp(&o.off_middle))
            .is_lt()
    }
}

/// `region` cut at `at` along `axis`: the lower and the upper part.
fn halves(region: IndexBox, axis: usize, at: i64) -> (IndexBox, IndexBox) {
    let hi = region.hi();
    let mut lo_box = region;
    lo_box.dims[axis] = at - region.lo[axis];
    let mut hi_box = region;
    hi_box.lo[axis] = at;
    hi_box.dims[axis] = hi[axis] - at;
    (lo_box, hi_box)
}

impl KdTree {
    /// The bricks (leaves), numbered depth first: every subtree's bricks
    /// are a contiguous range.
    pub fn bricks(&self) -> &[Brick] {
        &self.bricks
    }

    /// Bytes the tree holds on the heap (bricks, splits, octant orders).
    pub fn bytes(&self) -> usize {
        use std::mem::size_of;
        self.bricks.capacity() * size_of::<Brick>()
            + self.splits.capacity() * size_of::<Split>()
            + (self.right_ids.capacity() + self.left_bricks.capacity()) * size_of::<u32>()
            + self.octants.as_ref().map_or(0, |t| t.capacity() * size_of::<u32>())
    }

    /// Number of nodes (dividing nodes and leaves); ids are `0..node_count()`.
    pub fn node_count(&self) -> u32 {
        self.node_count
    }

    /// The root's node id (always 0: ids number the nodes depth first).
    pub fn root(&self) -> u32 {
        0
    }

    /// The children of the node with id `id` stored as `child`, with their ids.
    fn children(&self, id: u32, child: Child) -> Option<((u32, Child), (u32, Child))> {
        match child {
            Child::Split(s) => {
                let n = &self.splits[s as usize];
                Some(((id + 1, n.left()), (self.right_ids[s as usize], n.right())))
            }
            _ => None,
        }
    }

    /// Descends from the root to node `id`, calling `step(split, went_left)`
    /// at every split on the way; returns how the node is stored.
    fn find(&self, id: u32, mut step: impl FnMut(&Split, bool)) -> Child {
        assert!(id < self.node_count, "node {id} is not in the kD-tree ({} nodes)", self.node_count);
        let (mut at, mut child) = (self.root(), self.root);
        while at != id {
            let Child::Split(s) = child else { unreachable!("ids below node_count are in the tree") };
            let (n, right_id) = (&self.splits[s as usize], self.right_ids[s as usize]);
            // Ids are depth first: the left subtree's come before the right child's.
            let left = id < right_id;
            step(n, left);
            (at, child) = if left { (at + 1, n.left()) } else { (right_id, n.right()) };
        }
        child
    }

    /// The node with id `id`.
    pub fn node(&self, id: u32) -> Node {
        match self.find(id, |_, _| {}) {
            Child::Split(s) => {
                let n = &self.splits[s as usize];
                Node::Split { axis: n.axis(), position: n.position, left: id + 1, right: self.right_ids[s as usize] }
            }
            Child::Leaf(b) => Node::Leaf(b),
            Child::Empty => Node::Empty,
        }
    }

    /// The region a node covers, in dataset positions (found by descending
    /// from the root, which keeps two corners per node out of the tree).
    pub fn node_bounds(&self, node: u32) -> ([f64; 3], [f64; 3]) {
        let (mut lo, mut hi) = self.domain;
        self.find(node, |n, left| {
            if left {
                hi[n.axis()] = n.position;
            } else {
                lo[n.axis()] = n.position;
            }
        });
        (lo, hi)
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
    ///
    /// A subtree that the view sees from one side along every axis (a
    /// direction, or a viewpoint outside its extent on all three axes) is
    /// ordered the same way at every split along an axis, so its bricks
    /// come in the order of its octant (which side of each axis the view
    /// is on): a contiguous range of that octant's order, computed at
    /// build. Only the subtrees whose extent holds a coordinate of the
    /// viewpoint (those the three axis planes through it cut) are walked.
    pub fn order(&self, view: View, front_to_back: bool) -> Vec<u32> {
        let mut out = Out::new(self.bricks.len());
        let mut stack = vec![0u32; self.depth + 1];
        match view {
            View::Direction(d) => {
                let octant = (0..3).fold(0, |o, a| if d[a] >= 0.0 { o } else { o | 1 << a });
                match self.octants {
                    Some(_) => self.octant_range(&mut out, octant, 0, 0, self.bricks.len() as u32),
                    None => self.walk(&mut out, self.root, &mut stack, |s| octant >> s.axis() & 1 == 0),
                }
            }
            View::Point(p) if self.octants.is_some() => self.order_from(&mut out, &mut stack, p),
            View::Point(p) => self.walk(&mut out, self.root, &mut stack, |s| p[s.axis()] < s.position),
        }
        let mut out = out.finish();
        if !front_to_back {
            out.reverse();
        }
        out
    }

    /// The order of [`KdTree::order`] by walking every split (what the
    /// octant orders shortcut), for tests.
    #[cfg(test)]
    fn order_by_walk(&self, view: View, front_to_back: bool) -> Vec<u32> {
        let mut out = Out::new(self.bricks.len());
        let mut stack = vec![0u32; self.depth + 1];
        self.walk(&mut out, self.root, &mut stack, |s| Self::left_first(view, s.axis(), s.position));
        let mut out = out.finish();
        if !front_to_back {
            out.reverse();
        }
        out
    }

    /// Appends the `count` bricks of a subtree in the order of `octant`
    /// (bit `a` set: right child first along axis `a`), given its first
    /// brick depth first (`first`, its place in octant 0's order) and its
    /// place `start` in the octant's order. Needs the octant orders.
    fn octant_range(&self, out: &mut Out, octant: usize, first: u32, start: u32, count: u32) {
        match octant {
            // Left first everywhere: bricks are numbered in this order.
            0 => out.extend(first..first + count),
            // Right first everywhere: the reverse.
            7 => out.extend((first..first + count).rev()),
            o => {
                let t = self.octants.as_deref().expect("octant orders");
                let at = (o - 1) * self.bricks.len() + start as usize;
                out.extend_from_slice(&t[at..at + count as usize]);
            }
        }
    }

    /// Appends the bricks front to back from viewpoint `p`, walking only
    /// the splits that the viewpoint's axis planes cut (and small subtrees).
    fn order_from(&self, out: &mut Out, walk_stack: &mut [u32], p: [f64; 3]) {
        // A subtree: the axes along which the viewpoint is inside its
        // extent (`open`, a bit each), the sides it is on along the others
        // (`octant`), its brick count and its place in each octant's order.
        #[derive(Clone, Copy)]
        struct Part {
            child: Child,
            open: u8,
            octant: u8,
            count: u32,
            start: [u32; 8],
        }
        let (lo, hi) = self.domain;
        let mut part = Part { child: self.root, open: 0, octant: 0, count: self.bricks.len() as u32, start: [0; 8] };
        for a in 0..3 {
            if p[a] >= hi[a] {
                part.octant |= 1 << a;
            } else if p[a] <= lo[a] {
                // Left first along `a` everywhere: octant bit clear.
            } else {
                // Inside the extent (or NaN: decided split by split).
                part.open |= 1 << a;
            }
        }
        let mut stack: Vec<Part> = Vec::with_capacity(self.depth + 1);
        loop {
            match part.child {
                _ if part.open == 0 => {
                    let o = part.octant as usize;
                    self.octant_range(out, o, part.start[0], part.start[o], part.count)
                }
                // Few bricks: walking them is cheaper than the books.
                c if part.count <= WALK_BELOW => self.walk(out, c, walk_stack, |s| p[s.axis()] < s.position),
                Child::Leaf(b) => out.push(b),
                Child::Empty => {}
                Child::Split(s) => {
                    let n = &self.splits[s as usize];
                    let (axis, q) = (n.axis(), n.position);
                    let bit = 1u8 << axis;
                    let left_count = self.left_bricks[s as usize];
                    let right_count = part.count - left_count;
                    let (mut l, mut r) = (part.start, part.start);
                    for o in 0..8 {
                        if o as u8 & bit == 0 {
                            r[o] += left_count;
                        } else {
                            l[o] += right_count;
                        }
                    }
                    let mut left = Part { child: n.left(), count: left_count, start: l, ..part };
                    let mut right = Part { child: n.right(), count: right_count, start: r, ..part };
                    // On each side of the plane, the viewpoint is no longer
                    // inside the extent along this axis once it is not
                    // strictly inside that side: every split in a side lies
                    // strictly inside it (positions strictly increase with
                    // the lattice plane, checked at build).
                    if part.open & bit != 0 {
                        if p[axis] >= q {
                            left.open &= !bit;
                            left.octant |= bit;
                        }
                        if p[axis] <= q {
                            right.open &= !bit;
                            right.octant &= !bit;
                        }
                    }
                    let (near, far) = if p[axis] < q { (left, right) } else { (right, left) };
                    stack.push(far);
                    part = near;
                    continue;
                }
            }
            match stack.pop() {
                Some(next) => part = next,
                None => return,
            }
        }
    }

    /// Appends the bricks of subtree `from` front to back, `left_first`
    /// deciding each split: depth first over the splits alone, the far
    /// children waiting on `stack` (at least the tree's depth long).
    #[inline]
    fn walk(&self, out: &mut Out, from: Child, stack: &mut [u32], left_first: impl Fn(&Split) -> bool) {
        let mut sp = 0;
        let mut c = from.pack();
        loop {
            let kind = c >> 30;
            if kind == SPLIT {
                let n = &self.splits[(c & INDEX_MASK) as usize];
                // Packed children as stored (the kind and index bits ignore
                // the axis bits of `left`).
                let (near, far) = if left_first(n) { (n.left, n.right) } else { (n.right, n.left) };
                stack[sp] = far;
                sp += 1;
                c = near;
                continue;
            }
            if kind == LEAF {
                out.push(c & INDEX_MASK);
            }
            if sp == 0 {
                return;
            }
            sp -= 1;
            c = stack[sp];
        }
    }

    /// The orders of octants 1 to 6 (0 and 7 are the depth-first brick
    /// order and its reverse), in one pass over the tree: every subtree is
    /// a contiguous range of each octant's order, its children's ranges
    /// follow from its own and the left child's brick count.
    fn octant_orders(&self) -> Vec<u32> {
        let n = self.bricks.len();
        let mut t = vec![0u32; 6 * n];
        let mut stack = vec![(self.root, n as u32, [0u32; 8])];
        while let Some((child, count, start)) = stack.pop() {
            match child {
                Child::Leaf(b) => {
                    for o in 1..7 {
                        t[(o - 1) * n + start[o] as usize] = b;
                    }
                }
                Child::Empty => {}
                Child::Split(s) => {
                    let node = &self.splits[s as usize];
                    let bit = 1 << node.axis();
                    let left_count = self.left_bricks[s as usize];
                    let right_count = count - left_count;
                    let (mut l, mut r) = (start, start);
                    for o in 0..8 {
                        if o & bit == 0 {
                            r[o] += left_count;
                        } else {
                            l[o] += right_count;
                        }
                    }
                    stack.push((node.right(), right_count, r));
                    stack.push((node.left(), left_count, l));
                }
            }
        }
        t
    }

    /// Visits nodes (by id) front to back; `f` returns false to not descend.
    fn visit_nodes(&self, node: u32, view: View, f: &mut impl FnMut(u32) -> bool) {
        let mut stack = vec![(node, self.find(node, |_, _| {}))];
        while let Some((id, child)) = stack.pop() {
            if !f(id) {
                continue;
            }
            if let Some((l, r)) = self.children(id, child) {
                let Child::Split(s) = child else { unreachable!() };
                let n = &self.splits[s as usize];
                let (a, b) = if Self::left_first(view, n.axis(), n.position) { (l, r) } else { (r, l) };
                stack.push(b);
                stack.push(a);
            }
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
        let mut frontier = std::collections::VecDeque::from([(self.root(), self.root)]);
        let mut done = Vec::new(); // leaves that cannot be split further
        while frontier.len() + done.len() < n {
            let Some((id, child)) = frontier.pop_front() else { break };
            match self.children(id, child) {
                Some((l, r)) => {
                    frontier.push_back(l);
                    frontier.push_back(r);
                }
                None => done.push(id),
            }
        }
        let mut all: Vec<u32> = done.into_iter().chain(frontier.into_iter().map(|(id, _)| id)).collect();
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
        let start = self.find(node, |_, _| {});
        let mut stack = vec![start];
        while let Some(c) = stack.pop() {
            match c {
                Child::Split(s) => {
                    let n = &self.splits[s as usize];
                    stack.push(n.right());
                    stack.push(n.left());
                }
                Child::Leaf(b) => out.push(b),
                Child::Empty => {}
            }
        }
        out
    }

    /// Which subtrees hold a brick for which `has(brick)` is true (one with
    /// data in a pass), for [`KdTree::traverse`] to pass over the others.
    pub fn occupancy(&self, has: impl Fn(u32) -> bool) -> Occupancy {
        // Splits are stored depth first, so a split's children come after
        // it: one backward sweep sees every child before its parent.
        let mut occupied = vec![false; self.splits.len()];
        for s in (0..self.splits.len()).rev() {
            let holds = |c: Child| match c {
                Child::Split(i) => occupied[i as usize],
                Child::Leaf(b) => has(b),
                Child::Empty => false,
            };
            let n = &self.splits[s];
            occupied[s] = holds(n.left()) || holds(n.right());
        }
        Occupancy(occupied)
    }

    /// Calls `f(brick, t_enter, t_exit)` for each brick the ray
    /// `origin + t * dir` crosses within `[t0, t1]`, front to back; `f`
    /// returns false to stop (early ray termination). With `occupied`, the
    /// subtrees it marks as holding no brick are passed over whole: `f` is
    /// then called for every brick `occupied` counts (with the same
    /// parameters) and perhaps some others.
    #[inline(always)]
    pub fn traverse(
        &self,
        occupied: Option<&Occupancy>,
        origin: [f64; 3],
        dir: [f64; 3],
        t0: f64,
        t1: f64,
        f: &mut impl FnMut(u32, f64, f64) -> bool,
    ) {
        // Explicit stack of (node, t_enter, t_exit), nodes packed as
        // stored (unpacking each child costs a match). A split pops one
        // entry and pushes at most two, so it never holds more than
        // depth + 1: on the call stack (uninitialised, no per-ray
        // allocation) unless the tree is unusually deep.
        type Entry = (u32, f64, f64);
        const INLINE: usize = 64;
        if self.depth + 2 <= INLINE {
            let mut stack = [MaybeUninit::<Entry>::uninit(); INLINE];
            self.walk_ray(&mut stack, occupied, origin, dir, t0, t1, f);
        } else {
            let mut stack = vec![MaybeUninit::<Entry>::uninit(); self.depth + 2];
            self.walk_ray(&mut stack, occupied, origin, dir, t0, t1, f);
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn walk_ray(
        &self,
        stack: &mut [MaybeUninit<(u32, f64, f64)>],
        occupied: Option<&Occupancy>,
        origin: [f64; 3],
        dir: [f64; 3],
        t0: f64,
        t1: f64,
        f: &mut impl FnMut(u32, f64, f64) -> bool,
    ) {
        let inv = dir.map(|d| 1.0 / d);
        stack[0] = MaybeUninit::new((self.root.pack(), t0, t1));
        let mut top = 1;
        while top > 0 {
            top -= 1;
            // SAFETY: entries below `top` were all written by the pushes
            // (`stack[top] = …; top += 1`) before they are read.
            let (node, ta, tb) = unsafe { stack[top].assume_init() };
            if ta > tb {
                continue;
            }
            let index = node & INDEX_MASK;
            match node >> 30 {
                // False: the ray stops (early termination).
                LEAF if !f(index, ta, tb) => return,
                SPLIT => {
                    // A subtree without data adds nothing: passing over it
                    // leaves the parameters of the bricks after it as they were.
                    if occupied.is_some_and(|o| !o.0[index as usize]) {
                        continue;
                    }
                    let n = &self.splits[index as usize];
                    let axis = n.axis();
                    let (left, right) = n.packed_children();
                    let (o, d) = (origin[axis], dir[axis]);
                    let ts = (n.position - o) * inv[axis];
                    if ts > ta && ts < tb {
                        let (near, far) = if d > 0.0 { (left, right) } else { (right, left) };
                        // Pop order is near first.
                        stack[top] = MaybeUninit::new((far, ts, tb));
                        stack[top + 1] = MaybeUninit::new((near, ta, ts));
                        top += 2;
                    } else {
                        // The segment stays on one side; a ray lying in the
                        // plane goes to the upper side, as cells are half-open.
                        let m = o + 0.5 * (ta + tb) * d;
                        stack[top] = MaybeUninit::new((if m < n.position { left } else { right }, ta, tb));
                        top += 1;
                    }
                }
                _ => {} // a leaf the ray goes on from, or empty space
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amr::{synthetic, Level, Selection};

    #[test]
    fn gauss_tree_has_single_resolution_leaves() {
        let h = synthetic::generate("gauss:16", &Selection::all()).unwrap();
        let t = KdTree::build(&h);
        let vol: f64 =
            t.bricks().iter().map(|b| (0..3).map(|a| b.right_edge[a] - b.left_edge[a]).product::<f64>()).sum();
        assert!((vol - 1.0).abs() < 1e-12, "leaves tile the unit cube: {vol}");
        assert!(t.bricks().iter().any(|b| b.level == 2));
    }

    /// Level 0 leaves holes (empty nodes), on an offset, non-cubic domain.
    fn holes(domain_left: [f64; 3], domain_right: [f64; 3]) -> Hierarchy {
        let b = |lo: [i64; 3], dims: [i64; 3]| IndexBox::new(lo, dims);
        Hierarchy {
            domain_left,
            domain_right,
            domain_dims: [8, 8, 8],
            length_unit: "code_length".into(),
            levels: vec![
                Level { ratio: 1, boxes: vec![b([0; 3], [4, 8, 8]), b([4, 0, 0], [4; 3]), b([4; 3], [4; 3])] },
                Level { ratio: 2, boxes: vec![b([2; 3], [4; 3]), b([9; 3], [4, 5, 6])] },
                Level { ratio: 2, boxes: vec![b([20; 3], [6, 4, 2])] },
            ],
            fields: Vec::new(),
            source: "test".into(),
        }
    }

    /// Viewpoints and directions that exercise the octant shortcut: inside
    /// and outside the domain, on its faces, on split planes, and
    /// directions with zero, negative-zero and NaN components.
    fn views(t: &KdTree, lo: [f64; 3], hi: [f64; 3]) -> Vec<View> {
        let mut seed = 99u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let at = |u: f64, a: usize| lo[a] + u * (hi[a] - lo[a]);
        let mut out = Vec::new();
        for _ in 0..24 {
            let (u, v, w) = (rnd() * 1.6 - 0.3, rnd() * 1.6 - 0.3, rnd() * 1.6 - 0.3);
            out.push(View::Point([at(u, 0), at(v, 1), at(w, 2)]));
            out.push(View::Direction([u - 0.5, v - 0.5, w - 0.5]));
        }
        out.push(View::Point(lo));
        out.push(View::Point(hi));
        out.push(View::Point([hi[0], lo[1], at(0.5, 2)]));
        out.push(View::Point([f64::NAN, at(0.5, 1), at(0.5, 2)]));
        out.push(View::Direction([0.0, -0.0, 1.0]));
        out.push(View::Direction([-1.0, f64::NAN, 0.0]));
        // On split planes, alone and with the other coordinates on faces.
        let n = t.node_count();
        for id in [0, 1, 2, 3, 5, 8, 13, 21, 34, n / 3, n / 2, n.saturating_sub(2)] {
            if let Node::Split { axis, position, .. } = t.node(id.min(n - 1)) {
                let mut p = [at(rnd(), 0), at(rnd(), 1), at(rnd(), 2)];
                p[axis] = position;
                out.push(View::Point(p));
                let mut q = [lo[0], hi[1], lo[2]];
                q[axis] = position;
                out.push(View::Point(q));
            }
        }
        out
    }

    /// `order` (octant ranges) gives exactly the order of walking every
    /// split, both ways, and node ids, bounds and bricks agree.
    fn check_orders(h: &Hierarchy, expect_octants: bool) {
        let t = KdTree::build(h);
        assert_eq!(t.octants.is_some(), expect_octants);
        let vs = views(&t, h.domain_left, h.domain_right);
        for v in &vs {
            for ftb in [true, false] {
                assert_eq!(t.order(*v, ftb), t.order_by_walk(*v, ftb), "{v:?}, front to back {ftb}");
            }
        }
        // Every brick's node, found by id, has the brick's corners as bounds.
        let mut seen = vec![false; t.bricks().len()];
        for id in 0..t.node_count() {
            if let Node::Leaf(b) = t.node(id) {
                let br = &t.bricks()[b as usize];
                assert_eq!(t.node_bounds(id), (br.left_edge, br.right_edge), "node {id}");
                assert_eq!(t.bricks_under(id), vec![b]);
                seen[b as usize] = true;
            }
        }
        assert!(seen.iter().all(|&s| s), "every brick is a leaf node");
        assert_eq!(t.bricks_under(t.root()), (0..t.bricks().len() as u32).collect::<Vec<_>>());
    }

    #[test]
    fn octant_orders_match_the_walk() {
        check_orders(&synthetic::generate("turbulence:16", &Selection::all()).unwrap(), true);
        check_orders(&synthetic::generate("deep:8", &Selection { fields: None, max_level: Some(12) }).unwrap(), true);
        check_orders(&synthetic::generate("constant:4", &Selection::all()).unwrap(), true);
        let h = holes([-2.0, 0.0, 10.0], [3.0, 1.0, 13.5]);
        let t = KdTree::build(&h);
        assert!((0..t.node_count()).any(|id| t.node(id) == Node::Empty), "level 0 leaves holes");
        check_orders(&h, true);
        // Lattice planes too close for distinct positions: every order walks.
        check_orders(&holes([1e15, 0.0, 0.0], [1e15 + 1.0, 1.0, 1.0]), false);
    }

    /// A walk told which subtrees hold bricks of interest visits those
    /// bricks in the same order with the same parameters as a full walk,
    /// and passes over most of the rest.
    #[test]
    fn occupied_walk_visits_the_same_bricks_and_passes_over_the_rest() {
        let h = synthetic::generate("turbulence:16", &Selection::all()).unwrap();
        let t = KdTree::build(&h);
        // A few bricks of interest, in one corner of the domain.
        let has = |b: u32| t.bricks()[b as usize].left_edge.iter().all(|&x| x > 0.6);
        let occupied = t.occupancy(has);
        let (mut full, mut pruned) = (0usize, 0usize);
        for k in 0..400 {
            // Rays from outside the domain through all of it.
            let u = [k % 20, k / 20].map(|i| (i as f64 + 0.5) / 20.0);
            let origin = [-0.5, u[0], u[1]];
            let dir = [1.0, 0.31 - 0.5 * u[1], 0.17 + 0.3 * u[0]];
            let walk = |o: Option<&Occupancy>, visits: &mut usize| {
                let mut out = Vec::new();
                t.traverse(o, origin, dir, 0.0, 10.0, &mut |b, ta, tb| {
                    *visits += 1;
                    if has(b) {
                        out.push((b, ta.to_bits(), tb.to_bits()));
                    }
                    true
                });
                out
            };
            assert_eq!(walk(Some(&occupied), &mut pruned), walk(None, &mut full), "ray {k}");
        }
        assert!(pruned * 4 < full, "the walk passes over empty subtrees: {pruned} of {full} visits");
    }
}
