//! Adaptive pixels: where the image is smooth, trace a lattice of rays and
//! interpolate between them.
//!
//! A frame is traced in rounds. The first traces every `SPACING`-th pixel
//! of every `SPACING`-th row (and the last row and column): the corners of
//! blocks of `SPACING` × `SPACING` pixels. A block whose four corners have
//! rays is filled by bilinear interpolation of its corners when
//! - they agree: in every channel their spread is at most the tolerance
//!   times that channel's peak over the first round (the bound); or
//! - the image is nearly linear around it: the second differences of the
//!   traced values at the block's spacing through its corners (along its
//!   rows and columns, reaching one spacing beyond each side) put the
//!   interpolation's error, `(|Δ²x| + |Δ²y|) / 8` for a smooth image, under
//!   `CURVATURE_SHARE` of the bound (the share makes up for curvature the
//!   coarse samples do not see; chosen from the study in
//!   docs/performance.md).
//!
//! Any other block is split at its midpoints, which the next round traces,
//! down to blocks with no pixel inside. So a flat or smooth region costs
//! one ray in `SPACING²`, and an edge, a thin shell or noise is traced pixel
//! by pixel. A feature narrower than the spacing that leaves every traced
//! value around it unchanged is missed; the study measures what that
//! costs.
//!
//! What a round traces is exactly what a render without adaptivity traces
//! at those pixels (the plan only picks which pixels are traced), and every
//! decision depends on traced values only. So the frame is the same
//! whatever the thread count, and a distributed render that composites
//! each round before the next is decided gets the serial frame.
//! Tolerance 0 traces every pixel.

/// Pixels between the corners of the first round's blocks.
pub const SPACING: usize = 8;

/// Adaptive pixels apply to frames at least this many pixels on their
/// long side: masters (4K, 8K domes), where a ray is narrower than the
/// cells and the lattice's 8 pixels are a small fraction of the frame.
/// Smaller frames (previews, the normalisation pre-pass, 1K renders) are
/// traced in full: there a feature of a few pixels, which the lattice can
/// step over, is a visible part of the picture.
pub const MIN_ADAPTIVE_SIDE: usize = 2048;

/// The tolerance a `width × height` frame is traced with: `tolerance`
/// from `MIN_ADAPTIVE_SIDE` pixels on, else 0 (every pixel traced).
pub fn frame_tolerance(width: usize, height: usize, tolerance: f64) -> f64 {
    if width.max(height) >= MIN_ADAPTIVE_SIDE {
        tolerance
    } else {
        0.0
    }
}

/// The fraction of the bound that the predicted error of interpolating
/// a curved block may reach.
pub const CURVATURE_SHARE: f32 = 0.125;

/// The default tolerance: a block is interpolated when its corners differ
/// by at most 2⁻⁸ of the frame's peak in every channel, less than one step
/// of an 8-bit display of the frame (docs/rendering.md, "Adaptive pixels").
pub const DEFAULT_PIXEL_TOLERANCE: f64 = 1.0 / 256.0;

// Depth written where a ray never reaches the depth opacity: corners must
// all have it or all lack it to be interpolated.
use super::tiles::NO_DEPTH;

/// What a pixel's film holds so far: premultiplied RGBA and, when AOVs are
/// requested, (depth, optical depth) per pixel (empty otherwise).
pub struct Film<'a> {
    /// `width * height` premultiplied RGBA values.
    pub rgba: &'a mut [[f32; 4]],
    /// `width * height` (depth, optical depth) pairs, or empty.
    pub extra: &'a mut [(f32, f32)],
}

/// A set of pixels, a bit each (an 8K eye's set is 8 MB, not 67).
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    words: Vec<u64>,
}

impl Mask {
    /// The empty set of `n` pixels.
    pub fn new(n: usize) -> Mask {
        Mask { words: vec![0; n.div_ceil(64)] }
    }

    /// The set of all `n` pixels.
    pub fn full(n: usize) -> Mask {
        let mut words = vec![u64::MAX; n.div_ceil(64)];
        if let Some(last) = words.last_mut().filter(|_| !n.is_multiple_of(64)) {
            *last = (1 << (n % 64)) - 1;
        }
        Mask { words }
    }

    /// Whether pixel `i` is in the set.
    #[inline]
    pub fn get(&self, i: usize) -> bool {
        self.words[i / 64] >> (i % 64) & 1 != 0
    }

    /// Puts pixel `i` in the set.
    #[inline]
    pub fn set(&mut self, i: usize) {
        self.words[i / 64] |= 1 << (i % 64);
    }

    /// Whether any pixel of `range` is in the set.
    pub fn any_in(&self, range: std::ops::Range<usize>) -> bool {
        range.into_iter().any(|i| self.get(i))
    }

    /// How many pixels of `range` are in the set.
    pub fn count_in(&self, range: std::ops::Range<usize>) -> usize {
        range.into_iter().filter(|&i| self.get(i)).count()
    }

    /// Whether the set has a pixel.
    pub fn any(&self) -> bool {
        self.words.iter().any(|&w| w != 0)
    }

    /// The bits, 64 pixels a word (to send them between ranks).
    pub fn words_mut(&mut self) -> &mut [u64] {
        &mut self.words
    }

    /// The pixels in the set, in order.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.words.iter().enumerate().flat_map(|(k, &w)| {
            let mut w = w;
            std::iter::from_fn(move || {
                (w != 0).then(|| {
                    let b = w.trailing_zeros() as usize;
                    w &= w - 1;
                    k * 64 + b
                })
            })
        })
    }
}

/// A block between four traced corners, inclusive pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Block {
    x: [u32; 2],
    y: [u32; 2],
}

/// Which pixels to trace, round by round, and which to interpolate.
pub struct PixelPlan {
    width: usize,
    height: usize,
    spacing: usize,
    tolerance: f32,
    /// Pixels traced in the rounds before this one.
    traced: Mask,
    /// Pixels this round traces.
    todo: Mask,
    /// Blocks to decide once this round is traced.
    open: Vec<Block>,
    /// Blocks to interpolate, coarse to fine (finer blocks are filled last,
    /// so where blocks share an edge the finer one's values stand).
    smooth: Vec<Block>,
    /// Per-channel tolerances, from the first round's peaks.
    bounds: Option<Bounds>,
}

/// The largest spread of corner values a block may have, per channel.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    colour: f32,
    alpha: f32,
    depth: f32,
    tau: f32,
}

impl PixelPlan {
    /// The plan of a `width × height` frame; its first round is the lattice
    /// of block corners (every pixel with tolerance 0).
    pub fn new(width: usize, height: usize, tolerance: f64) -> PixelPlan {
        let spacing = spacing_for(tolerance);
        let n = width * height;
        // Every pixel in one round: the set in words, and no blocks to
        // decide (an 8K eye would otherwise list 67 M empty ones, 1 GB; a
        // 512² frame's serial bit-by-bit set-up cost a tenth of its render).
        let (todo, open) = if spacing == 1 {
            (Mask::full(n), Vec::new())
        } else {
            let xs = lattice(width, spacing);
            let ys = lattice(height, spacing);
            let mut todo = Mask::new(n);
            for &y in &ys {
                for &x in &xs {
                    todo.set(y as usize * width + x as usize);
                }
            }
            // Only blocks with pixels between their corners.
            let mut open = Vec::new();
            for y in ys.windows(2) {
                for x in xs.windows(2) {
                    let b = Block { x: [x[0], x[1]], y: [y[0], y[1]] };
                    if b.has_inside() {
                        open.push(b);
                    }
                }
            }
            (todo, open)
        };
        PixelPlan {
            width,
            height,
            spacing,
            tolerance: tolerance as f32,
            traced: Mask::new(n),
            todo,
            open,
            smooth: Vec::new(),
            bounds: None,
        }
    }

    /// The most rounds the plan can take: the lattice, then one per
    /// halving of the spacing.
    pub fn max_rounds(&self) -> usize {
        rounds_from(self.spacing)
    }

    /// [`PixelPlan::max_rounds`] of a plan with `tolerance`, without making
    /// it (an 8K eye's plan lists a million blocks).
    pub fn rounds_at_most(tolerance: f64) -> usize {
        rounds_from(spacing_for(tolerance))
    }

    /// The pixels this round traces (pixel `y * width + x`).
    pub fn todo(&self) -> &Mask {
        &self.todo
    }

    /// Decides the open blocks from the film, now traced at this round's
    /// pixels: smooth blocks are kept for [`PixelPlan::fill`], the others
    /// split. `has_ray(x, y)` says whether the lens has a ray at a pixel.
    /// Returns whether another round has pixels to trace.
    pub fn decide(&mut self, film: &Film, has_ray: impl Fn(usize, usize) -> bool) -> bool {
        // No blocks to decide (every pixel traced in one round): no peaks
        // to find either.
        let bounds = if self.open.is_empty() {
            None
        } else {
            Some(*self.bounds.get_or_insert_with(|| peaks(film, &self.todo, self.tolerance)))
        };
        for (t, d) in self.traced.words.iter_mut().zip(&mut self.todo.words) {
            *t |= *d;
            *d = 0;
        }
        let Some(bounds) = bounds else { return false };
        let w = self.width;
        let mut next = Vec::new();
        for b in std::mem::take(&mut self.open) {
            let corners = b.corners().map(|(x, y)| (x as usize, y as usize));
            let agree = corners.iter().all(|&(x, y)| has_ray(x, y))
                && (bounds.agree(film, corners.map(|(x, y)| y * w + x))
                    || self.nearly_linear(&b, film, &bounds, &has_ray));
            if agree {
                self.smooth.push(b);
                continue;
            }
            let xs = b.x.midpoints();
            let ys = b.y.midpoints();
            for &y in &ys {
                for &x in &xs {
                    let i = y as usize * w + x as usize;
                    if !self.traced.get(i) {
                        self.todo.set(i);
                    }
                }
            }
            for y in ys.windows(2) {
                for x in xs.windows(2) {
                    let sub = Block { x: [x[0], x[1]], y: [y[0], y[1]] };
                    if sub.has_inside() {
                        next.push(sub);
                    }
                }
            }
        }
        self.open = next;
        self.todo.any()
    }

    /// Whether the second differences through a square block's corners
    /// (see the module) put its interpolation error under
    /// `CURVATURE_SHARE` of the bounds. Needs the eight points one spacing
    /// beyond the corners along its rows and columns traced, with rays.
    fn nearly_linear(&self, b: &Block, film: &Film, bounds: &Bounds, has_ray: &impl Fn(usize, usize) -> bool) -> bool {
        let s = b.x[1] - b.x[0];
        let (w, h) = (self.width as u32, self.height as u32);
        if s != b.y[1] - b.y[0] || b.x[0] < s || b.y[0] < s || b.x[1] + s >= w || b.y[1] + s >= h {
            return false;
        }
        let [x0, x1] = b.x;
        let [y0, y1] = b.y;
        // Per row (columns): the two second differences centred on the
        // block's two corners.
        let rows = [y0, y1].map(|y| [x0 - s, x0, x1, x1 + s].map(|x| (x, y)));
        let cols = [x0, x1].map(|x| [y0 - s, y0, y1, y1 + s].map(|y| (x, y)));
        let at = |(x, y): (u32, u32)| y as usize * self.width + x as usize;
        let usable = |&(x, y): &(u32, u32)| self.traced.get(at((x, y))) && has_ray(x as usize, y as usize);
        if !rows.iter().chain(&cols).all(|line| line.iter().all(usable)) {
            return false;
        }
        let curvature = |lines: &[[(u32, u32); 4]; 2], f: &dyn Fn(usize) -> f32| {
            let mut m = 0f32;
            for l in lines {
                let v = l.map(|p| f(at(p)));
                m = m.max((v[0] - 2.0 * v[1] + v[2]).abs()).max((v[1] - 2.0 * v[2] + v[3]).abs());
            }
            m
        };
        let within = |f: &dyn Fn(usize) -> f32, bound: f32| {
            (curvature(&rows, f) + curvature(&cols, f)) / 8.0 <= CURVATURE_SHARE * bound
        };
        let rgba = &*film.rgba;
        let ok = (0..3).all(|k| within(&|i| rgba[i][k], bounds.colour)) && within(&|i| rgba[i][3], bounds.alpha);
        if !ok || film.extra.is_empty() {
            return ok;
        }
        let extra = &*film.extra;
        let points = || rows.iter().chain(&cols).flatten().map(|&p| extra[at(p)].0);
        let none = points().filter(|&d| d == NO_DEPTH).count();
        (none == 0 && within(&|i| extra[i].0, bounds.depth) || none == 16) && within(&|i| extra[i].1, bounds.tau)
    }

    /// Interpolates every pixel of the smooth blocks that no round traced.
    pub fn fill(&self, film: &mut Film) {
        let w = self.width;
        let aovs = !film.extra.is_empty();
        for b in &self.smooth {
            let [c00, c10, c01, c11] = b.corners().map(|(x, y)| y as usize * w + x as usize);
            let (dx, dy) = ((b.x[1] - b.x[0]) as f64, (b.y[1] - b.y[0]) as f64);
            for y in b.y[0]..=b.y[1] {
                let v = (y - b.y[0]) as f64 / dy;
                for x in b.x[0]..=b.x[1] {
                    let i = y as usize * w + x as usize;
                    if self.traced.get(i) {
                        continue;
                    }
                    let u = (x - b.x[0]) as f64 / dx;
                    let wts = [(1.0 - u) * (1.0 - v), u * (1.0 - v), (1.0 - u) * v, u * v];
                    let mix = |f: &dyn Fn(usize) -> f32| {
                        (wts[0] * f(c00) as f64 + wts[1] * f(c10) as f64)
                            + (wts[2] * f(c01) as f64 + wts[3] * f(c11) as f64)
                    };
                    let rgba = &*film.rgba;
                    let p = [0, 1, 2, 3].map(|k| mix(&|j| rgba[j][k]) as f32);
                    film.rgba[i] = p;
                    if aovs {
                        let extra = &*film.extra;
                        let depth = if extra[c00].0 == NO_DEPTH { NO_DEPTH } else { mix(&|j| extra[j].0) as f32 };
                        film.extra[i] = (depth, mix(&|j| extra[j].1) as f32);
                    }
                }
            }
        }
    }
}

impl Block {
    /// Top-left, top-right, bottom-left, bottom-right.
    fn corners(&self) -> [(u32, u32); 4] {
        [(self.x[0], self.y[0]), (self.x[1], self.y[0]), (self.x[0], self.y[1]), (self.x[1], self.y[1])]
    }

    /// Whether a pixel lies inside or on an edge between the corners.
    fn has_inside(&self) -> bool {
        self.x[1] - self.x[0] > 1 || self.y[1] - self.y[0] > 1
    }
}

trait Midpoints {
    /// The ends and, if a pixel lies between them, the midpoint.
    fn midpoints(&self) -> Vec<u32>;
}

impl Midpoints for [u32; 2] {
    fn midpoints(&self) -> Vec<u32> {
        let [a, b] = *self;
        if b - a > 1 {
            vec![a, a + (b - a) / 2, b]
        } else {
            vec![a, b]
        }
    }
}

/// The first round's spacing at `tolerance`: every pixel at 0.
fn spacing_for(tolerance: f64) -> usize {
    if tolerance > 0.0 {
        SPACING
    } else {
        1
    }
}

/// The most rounds from a first round at `spacing` (a power of two): it,
/// then one per halving.
fn rounds_from(spacing: usize) -> usize {
    spacing.trailing_zeros() as usize + 1
}

/// Every `spacing`-th coordinate of `0..n`, and the last.
fn lattice(n: usize, spacing: usize) -> Vec<u32> {
    let mut l: Vec<u32> = (0..n).step_by(spacing).map(|i| i as u32).collect();
    if n > 0 && l.last() != Some(&(n as u32 - 1)) {
        l.push(n as u32 - 1);
    }
    l
}

/// The tolerances from the peaks of the pixels in `mask`: colour relative
/// to the brightest channel, alpha, depth (finite depths only) and optical
/// depth each relative to their own.
fn peaks(film: &Film, mask: &Mask, tolerance: f32) -> Bounds {
    let (mut colour, mut alpha, mut depth, mut tau) = (0f32, 0f32, 0f32, 0f32);
    for i in mask.iter() {
        let p = film.rgba[i];
        colour = colour.max(p[0]).max(p[1]).max(p[2]);
        alpha = alpha.max(p[3]);
        if let Some(&(d, t)) = film.extra.get(i) {
            if d != NO_DEPTH {
                depth = depth.max(d);
            }
            tau = tau.max(t);
        }
    }
    let t = tolerance;
    Bounds { colour: t * colour, alpha: t * alpha, depth: t * depth, tau: t * tau }
}

impl Bounds {
    /// Whether the pixels `ix` agree within the bounds in every channel.
    fn agree(&self, film: &Film, ix: [usize; 4]) -> bool {
        let spread = |f: &dyn Fn(usize) -> f32| {
            let v = ix.map(f);
            let (lo, hi) = v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &x| (l.min(x), h.max(x)));
            hi - lo
        };
        let rgba = &*film.rgba;
        let ok = (0..3).all(|k| spread(&|i| rgba[i][k]) <= self.colour) && spread(&|i| rgba[i][3]) <= self.alpha;
        if !ok || film.extra.is_empty() {
            return ok;
        }
        let extra = &*film.extra;
        let none = ix.iter().filter(|&&i| extra[i].0 == NO_DEPTH).count();
        (none == 0 && spread(&|i| extra[i].0) <= self.depth || none == 4) && spread(&|i| extra[i].1) <= self.tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs a plan over an image given as a function, returning the frame
    /// and how many pixels were traced.
    fn run(w: usize, h: usize, tol: f64, f: impl Fn(usize, usize) -> [f32; 4]) -> (Vec<[f32; 4]>, usize) {
        let mut plan = PixelPlan::new(w, h, tol);
        let mut rgba = vec![[0f32; 4]; w * h];
        let mut traced = 0;
        loop {
            for i in plan.todo().iter() {
                rgba[i] = f(i % w, i / w);
                traced += 1;
            }
            let film = Film { rgba: &mut rgba, extra: &mut [] };
            if !plan.decide(&film, |_, _| true) {
                break;
            }
        }
        plan.fill(&mut Film { rgba: &mut rgba, extra: &mut [] });
        (rgba, traced)
    }

    #[test]
    fn no_plan_takes_more_rounds_than_it_says() {
        for (w, h) in [(41, 19), (64, 64), (9, 200)] {
            let f = |x: usize, y: usize| [((x * 7 + y * 3) % 5) as f32, 0.0, 0.0, 1.0]; // nothing agrees
            let mut plan = PixelPlan::new(w, h, DEFAULT_PIXEL_TOLERANCE);
            let mut rgba: Vec<[f32; 4]> = (0..w * h).map(|i| f(i % w, i / w)).collect();
            let mut rounds = 1;
            while plan.decide(&Film { rgba: &mut rgba, extra: &mut [] }, |_, _| true) {
                rounds += 1;
            }
            assert_eq!(rounds, plan.max_rounds(), "{w}x{h}");
            assert_eq!(PixelPlan::rounds_at_most(DEFAULT_PIXEL_TOLERANCE), rounds, "{w}x{h}");
        }
        assert_eq!(PixelPlan::new(8, 8, 0.0).max_rounds(), 1);
        assert_eq!(PixelPlan::rounds_at_most(0.0), 1);
    }

    #[test]
    fn the_full_mask_holds_exactly_its_pixels() {
        for n in [0usize, 1, 63, 64, 65, 130] {
            let full = Mask::full(n);
            assert!(full.iter().eq(0..n), "{n} pixels");
            let mut set = Mask::new(n);
            (0..n).for_each(|i| set.set(i));
            assert_eq!(full, set, "{n} pixels");
        }
    }

    #[test]
    fn tolerance_zero_traces_every_pixel() {
        let f = |x: usize, y: usize| [((x * 7 + y * 3) % 5) as f32, 0.0, 0.0, 1.0];
        let (img, traced) = run(37, 21, 0.0, f);
        assert_eq!(traced, 37 * 21);
        for (i, p) in img.iter().enumerate() {
            assert_eq!(*p, f(i % 37, i / 37));
        }
    }

    #[test]
    fn a_linear_image_is_interpolated_exactly_from_the_lattice() {
        // Bilinear interpolation reproduces a linear ramp; the corners of
        // one block differ by at most 8 × 1e-4, under 1/256 of the peak 0.5.
        let f = |x: usize, y: usize| [0.5 - 1e-4 * x as f32, 0.3 + 1e-4 * y as f32, 0.0, 0.5];
        let (w, h) = (41, 19);
        let (img, traced) = run(w, h, DEFAULT_PIXEL_TOLERANCE, f);
        let lattice = lattice(w, SPACING).len() * lattice(h, SPACING).len();
        assert_eq!(traced, lattice, "only the lattice is traced");
        for (i, p) in img.iter().enumerate() {
            let want = f(i % w, i / w);
            for k in 0..4 {
                assert!((p[k] - want[k]).abs() <= 1e-6, "pixel {i} channel {k}: {} vs {}", p[k], want[k]);
            }
        }
    }

    #[test]
    fn a_steep_ramp_is_interpolated_where_its_neighbours_show_it_straight() {
        // Corners of a block differ by 8 × 0.004, eight times the bound
        // (1/256 of the peak ≈ 0.55): only the second differences let
        // blocks through, and only those with a lattice point beyond each
        // side; the ramp is reproduced wherever it is interpolated.
        let f = |x: usize, y: usize| [0.3 + 0.004 * x as f32, 0.2 + 0.003 * y as f32, 0.1, 1.0];
        let (w, h) = (65, 49);
        let (img, traced) = run(w, h, DEFAULT_PIXEL_TOLERANCE, f);
        for (i, p) in img.iter().enumerate() {
            let want = f(i % w, i / w);
            for k in 0..4 {
                assert!((p[k] - want[k]).abs() <= 1e-5, "pixel {i} channel {k}: {} vs {}", p[k], want[k]);
            }
        }
        // 6 × 4 inner blocks of 64 pixels are interpolated from the lattice.
        assert!(traced <= w * h - 6 * 4 * 49, "{traced} of {} traced", w * h);
        let (_, spread_only) = run(w, h, DEFAULT_PIXEL_TOLERANCE, |x, y| {
            let mut p = f(x, y);
            p[0] += if (x / 8 + y / 8) % 2 == 0 { 0.0 } else { 0.01 }; // a checkerboard of steps
            p
        });
        assert!(spread_only > traced, "curvature of steps is not taken for straightness");
    }

    #[test]
    fn an_edge_is_traced_pixel_by_pixel_and_nothing_else_changes() {
        // A step between columns 12 and 13 and a single bright pixel on a
        // lattice point: every pixel that differs from its block's
        // interpolation is traced, so the frame is exact. (A feature that
        // misses every lattice point can be missed: see the module.)
        let f = |x: usize, y: usize| {
            let mut v = if x > 12 { 1.0 } else { 0.25 };
            if (x, y) == (24, 16) {
                v = 4.0;
            }
            [v, v, v, 1.0]
        };
        let (w, h) = (40, 33);
        let (img, traced) = run(w, h, DEFAULT_PIXEL_TOLERANCE, f);
        for (i, p) in img.iter().enumerate() {
            assert_eq!(*p, f(i % w, i / w), "pixel ({}, {})", i % w, i / w);
        }
        assert!(traced < w * h / 2, "{traced} of {} traced", w * h);
    }

    #[test]
    fn corners_without_rays_are_not_interpolated() {
        let (w, h) = (24, 24);
        let mut plan = PixelPlan::new(w, h, DEFAULT_PIXEL_TOLERANCE);
        let mut rgba = vec![[0f32; 4]; w * h];
        let mut traced = vec![false; w * h];
        loop {
            for i in plan.todo().iter() {
                traced[i] = true;
            }
            let film = Film { rgba: &mut rgba, extra: &mut [] };
            if !plan.decide(&film, |x, _| x < 12) {
                break;
            }
        }
        // A block with a corner at x ≥ 12 (no ray) is split down to its
        // pixels, so every pixel from x = 11 on is traced (x = 11 is the
        // corner of the last block that has rays).
        for y in 0..h {
            for x in 11..w {
                assert!(traced[y * w + x], "({x}, {y}) not traced");
            }
        }
        assert!(!traced[w + 1], "the flat blocks left of x = 8 are interpolated");
    }

    #[test]
    fn depths_interpolate_only_where_every_corner_has_one() {
        let (w, h) = (17, 9);
        let mut plan = PixelPlan::new(w, h, DEFAULT_PIXEL_TOLERANCE);
        let mut rgba = vec![[0.5f32, 0.5, 0.5, 0.5]; w * h];
        let depth = |x: usize| if x < 8 { NO_DEPTH } else { 2.0 };
        let mut extra: Vec<(f32, f32)> = (0..w * h).map(|i| (depth(i % w), 0.7)).collect();
        let truth = extra.clone();
        // Untraced pixels hold junk until filled.
        let mut seen = vec![false; w * h];
        loop {
            for i in plan.todo().iter() {
                seen[i] = true;
            }
            for (i, e) in extra.iter_mut().enumerate() {
                *e = if seen[i] { truth[i] } else { (-1.0, -1.0) };
            }
            let film = Film { rgba: &mut rgba, extra: &mut extra };
            if !plan.decide(&film, |_, _| true) {
                break;
            }
        }
        plan.fill(&mut Film { rgba: &mut rgba, extra: &mut extra });
        assert_eq!(extra, truth);
    }
}
