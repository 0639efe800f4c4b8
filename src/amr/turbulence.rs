//! `synthetic:turbulence[:N]`: a log-normal density field with a power-law
//! spectrum, refined where it is dense by Berger–Rigoutsos clustering into
//! many patches per level, as an AMR code would have placed them.
//!
//! **The field.** `ln ρ = σ g − σ²/2` with σ = [`SIGMA`] and `g` a Gaussian
//! random field of unit variance made of random Fourier modes (random-phase
//! synthesis): [`MODES_PER_OCTAVE`] plane waves `a cos(k·x + φ)` per octave of
//! wavenumber, `|k|/2π` log-uniform in `[2^o, 2^(o+1))` cycles per domain
//! length, directions uniform on the sphere, phases uniform, amplitudes
//! giving a 3-D power spectrum `P(k) ∝ k^(−n)` with n = [`SPECTRAL_INDEX`]
//! (`a² ∝ k^(3−n)`, the power per octave). Sums of many random-phase modes
//! are Gaussian (central limit); the spectrum is a power law by construction.
//! Every number comes from a SplitMix64 stream seeded with [`SEED`], so the
//! field is the same on every run, machine and thread count.
//!
//! **Every level holds cell averages of one continuous field.** The modes
//! reach `N 2^3 / CELLS_PER_WAVE` cycles per length (waves of ≥
//! [`CELLS_PER_WAVE`] finest cells; the octaves below are shared, so the
//! large scales are the same for every `N`). A level-`l` cell holds the exact
//! mean of `g` over the cell (each mode times `Π_a sinc(k_a h/2)`), so a coarse
//! cell is the mean of its eight children, as an AMR code's restriction keeps
//! it, and finer levels show finer structure without aliasing; ρ is then
//! taken of that mean.
//!
//! **The hierarchy.** Level 0 is `N³` cells in boxes of at most
//! [`ROOT_BLOCK`]³. On each level `l < 3`, cells with `g >` [`THRESHOLDS`]`[l]`
//! (dense gas) are flagged, the flags grown by [`BUFFER`] cell, and kept only
//! where the level's boxes cover every cell within [`NESTING`] cell (proper
//! nesting: a finer patch keeps one parent cell away from the parent level's
//! edge, except at the domain boundary). Each parent box's flags are clustered
//! ([`super::cluster`], efficiency [`CLUSTER`]) and the boxes refined by 2
//! become the next level's patches (at most 32 cells a side). Four levels,
//! ratio 2; `N = 32`: 0.89 M cells in 2,612 boxes; N = 104: 2.0e7 cells in
//! 33 k boxes; N = 144: 5.3e7 cells in 89 k boxes (about 18 N³ cells at large
//! N, so N ≈ 385 for 1e9 cells).
//!
//! Values are computed per box in parallel (rayon); each cell's value depends
//! only on its level and index, never on how boxes are scheduled.

use std::f64::consts::{LN_2, TAU};

use anyhow::bail;
use rayon::prelude::*;

use super::cluster::{cluster, ClusterParams, Flags};
use super::limits;
use super::{BoxIndex, Field, FieldInfo, Hierarchy, IndexBox, Level};

/// Level-0 cells per axis when the name gives none.
pub const DEFAULT_N: i64 = 32;
/// Levels (ratio 2 each).
pub const LEVELS: usize = 4;
/// Standard deviation of `ln ρ` (a Mach ~5 isothermal turbulence's width).
pub const SIGMA: f64 = 1.5;
/// `P(k) ∝ k^−n` of `g` (Kolmogorov's 11/3).
pub const SPECTRAL_INDEX: f64 = 11.0 / 3.0;
/// Plane waves per octave of wavenumber.
pub const MODES_PER_OCTAVE: usize = 32;
/// Shortest wavelength on a level, in its cells.
pub const CELLS_PER_WAVE: i64 = 8;
/// The seed of the SplitMix64 stream every random number of the field
/// comes from (the bytes of "turbulen").
pub const SEED: u64 = 0x7475_7262_756c_656e;
/// Refinement thresholds on `g` for levels 0, 1, 2 (ρ > e^(σ t − σ²/2)).
pub const THRESHOLDS: [f32; LEVELS - 1] = [1.3, 1.9, 2.5];
/// Largest side of a level-0 box.
pub const ROOT_BLOCK: i64 = 16;
/// Flags are grown by this many cells before clustering.
pub const BUFFER: i64 = 1;
/// Proper-nesting width, in parent cells.
pub const NESTING: i64 = 1;
/// Clustering knobs, in parent-level cells (patches of at most 32 cells).
pub const CLUSTER: ClusterParams = ClusterParams { efficiency: 0.7, min_width: 2, max_width: 16 };

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, and ours, so the field never
/// depends on a crate's version.
pub(crate) struct SplitMix64(pub(crate) u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub(crate) fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[derive(Debug, Clone, Copy)]
struct Mode {
    k: [f64; 3],
    phase: f64,
    /// Amplitude, already divided by the field's standard deviation.
    amp: f64,
}

/// The random field: its modes (octave by octave) and how many each level uses.
pub struct Turbulence {
    /// Level-0 cells per axis.
    n: i64,
    modes: Vec<Mode>,
    per_level: Vec<usize>,
}

/// Octaves level `l` sums: those with `2^(o+1) <= N 2^l / CELLS_PER_WAVE`.
fn octaves(n: i64, l: usize) -> usize {
    let top = (n << l) / CELLS_PER_WAVE;
    (63 - top.max(1).leading_zeros()) as usize
}

impl Turbulence {
    /// The field for `n` level-0 cells per axis: its modes drawn from
    /// [`SEED`] and normalised to unit variance.
    pub fn new(n: i64) -> Turbulence {
        let total = octaves(n, LEVELS - 1);
        let mut rng = SplitMix64(SEED);
        let mut modes = Vec::with_capacity(total * MODES_PER_OCTAVE);
        for o in 0..total {
            for _ in 0..MODES_PER_OCTAVE {
                let cz = 2.0 * rng.unit() - 1.0;
                let az = TAU * rng.unit();
                let s = (1.0 - cz * cz).max(0.0).sqrt();
                let cycles = 2f64.powf(o as f64 + rng.unit());
                let kk = TAU * cycles;
                let phase = TAU * rng.unit();
                // Variance a²/2 per mode = the power in its share of the octave.
                let amp = (2.0 * LN_2 / MODES_PER_OCTAVE as f64 * cycles.powf(3.0 - SPECTRAL_INDEX)).sqrt();
                modes.push(Mode { k: [kk * s * az.cos(), kk * s * az.sin(), kk * cz], phase, amp });
            }
        }
        let var: f64 = modes.iter().map(|m| m.amp * m.amp / 2.0).sum();
        let sd = var.sqrt();
        for m in &mut modes {
            m.amp /= sd;
        }
        let per_level = vec![modes.len(); LEVELS];
        Turbulence { n, modes, per_level }
    }

    /// Modes level `l` sums.
    pub fn modes_on(&self, l: usize) -> usize {
        self.per_level[l]
    }

    /// The averaging factor of mode `m` over a cube of edge `h`:
    /// the mean of `cos(k·x + φ)` over a cell is the centre value times
    /// `Π_a sinc(k_a h / 2)`.
    fn cell_average(m: &Mode, h: f64) -> f64 {
        m.k.iter()
            .map(|&k| {
                let x = 0.5 * k * h;
                if x.abs() < 1e-8 {
                    1.0
                } else {
                    x.sin() / x
                }
            })
            .product()
    }

    /// `g` at the cell centres of `b` on level `l` (C order, x slowest).
    pub fn gaussian(&self, l: usize, b: &IndexBox) -> Vec<f32> {
        self.waves(l, b).gaussian(b)
    }

    /// The per-axis factors `e^{i k_a x_a}` of level `l`'s modes at the
    /// cell centres of `region` (a whole level in [`generate`]: each
    /// `sin_cos` is then taken once per level, not once per box).
    pub fn waves(&self, l: usize, region: &IndexBox) -> Waves {
        let m = self.per_level[l];
        let modes = &self.modes[..m];
        let dx = 1.0 / (self.n << l) as f64;
        // The cell average's factor depends on the mode and the level only.
        let amp: Vec<f64> = modes.iter().map(|md| md.amp * Self::cell_average(md, dx)).collect();
        // The amplitude and phase ride on x; z is stored mode-major so the
        // innermost loop runs along contiguous z.
        let table = |a: usize, mode_major: bool| {
            let len = region.dims[a] as usize;
            let mut re = vec![0f32; len * m];
            let mut im = vec![0f32; len * m];
            let column = |c: usize| {
                let x = (region.lo[a] + c as i64) as f64 * dx + 0.5 * dx;
                modes.iter().zip(&amp).map(move |(md, &amp)| {
                    let arg = md.k[a] * x + if a == 0 { md.phase } else { 0.0 };
                    let (s, co) = arg.sin_cos();
                    let amp = if a == 0 { amp } else { 1.0 };
                    ((amp * co) as f32, (amp * s) as f32)
                })
            };
            if mode_major {
                for c in 0..len {
                    for (q, (r, i)) in column(c).enumerate() {
                        re[q * len + c] = r;
                        im[q * len + c] = i;
                    }
                }
            } else {
                re.par_chunks_mut(m).zip(im.par_chunks_mut(m)).enumerate().for_each(|(c, (re, im))| {
                    for (q, (r, i)) in column(c).enumerate() {
                        re[q] = r;
                        im[q] = i;
                    }
                });
            }
            (re, im)
        };
        Waves { region: *region, m, x: table(0, false), y: table(1, false), z: table(2, true) }
    }

    /// The flags of level-`l` box `b` (one of `boxes`, the level's boxes,
    /// indexed by `index`): dense cells, grown by [`BUFFER`], kept where
    /// properly nested. Also returns `g` on `b`.
    pub fn flags(&self, l: usize, b: &IndexBox, index: &BoxIndex) -> (Flags, Vec<f32>) {
        let grown = grow(b, BUFFER).intersect(&self.level_domain(l));
        self.flags_in(&self.waves(l, &grown), l, b, index)
    }

    /// Level `l`'s cells: the domain in its index space.
    fn level_domain(&self, l: usize) -> IndexBox {
        IndexBox::new([0; 3], [self.n << l; 3])
    }

    /// [`Turbulence::flags`] with `g` from `waves` (which must cover `b`
    /// grown by [`BUFFER`], within the domain).
    fn flags_in(&self, waves: &Waves, l: usize, b: &IndexBox, index: &BoxIndex) -> (Flags, Vec<f32>) {
        let domain = self.level_domain(l);
        let grown = grow(b, BUFFER).intersect(&domain);
        let g = waves.gaussian(&grown);
        let t = THRESHOLDS[l];
        let mut raw: Vec<bool> = g.iter().map(|&v| v > t).collect();
        dilate(&mut raw, grown.dims, BUFFER);
        let flag_g = extract(&raw, &grown, b);
        let g_b = extract(&g, &grown, b);
        // Covered cells around b (outside the domain counts as covered).
        let halo = grow(b, NESTING);
        let mut cov: Vec<bool> = vec![false; halo.cells() as usize];
        for_each_cell(&halo, |c, o| {
            if !domain.contains_box(&IndexBox::new(c, [1; 3])) {
                cov[o] = true;
            }
        });
        for &n in &index.query(&halo) {
            let x = index.boxes[n].intersect(&halo);
            for_each_cell(&x, |c, _| cov[halo.offset(c)] = true);
        }
        // Erode: allowed where every cell within NESTING is covered.
        let mut anti: Vec<bool> = cov.iter().map(|&c| !c).collect();
        dilate(&mut anti, halo.dims, NESTING);
        let allowed: Vec<bool> = extract(&anti, &halo, b).into_iter().map(|a| !a).collect();
        let flag = flag_g.iter().zip(&allowed).map(|(&f, &a)| f && a).collect();
        (Flags { region: *b, flag, allowed }, g_b)
    }
}

/// Level `l`'s modes as per-axis factors over a region of cells (see
/// [`Turbulence::waves`]); `g` of any box inside it is a sum of their
/// products, the same numbers for every box the cell lies in.
pub struct Waves {
    region: IndexBox,
    m: usize,
    /// `(re, im)` per cell and mode, cell-major.
    x: (Vec<f32>, Vec<f32>),
    /// As `x`.
    y: (Vec<f32>, Vec<f32>),
    /// `(re, im)` per mode and cell, mode-major.
    z: (Vec<f32>, Vec<f32>),
}

impl Waves {
    /// `g` at the cell centres of `b` (inside the region; C order, x slowest).
    pub fn gaussian(&self, b: &IndexBox) -> Vec<f32> {
        assert!(self.region.contains_box(b), "box {b:?} outside the waves' region {:?}", self.region);
        let mut out = vec![0f32; b.cells() as usize];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above). Only the vector
            // width changes, not the operations (no FMA): every cell gets
            // the same sums as on the plain path.
            unsafe { self.sum_avx2(b, &mut out) };
            return out;
        }
        self.sum(b, &mut out);
        out
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sum_avx2(&self, b: &IndexBox, out: &mut [f32]) {
        self.sum(b, out)
    }

    /// `Σ_q Re(X_q(i) Y_q(j) Z_q(k))`, mode by mode in the same order for
    /// every cell, so the result does not depend on the box.
    #[inline(always)]
    fn sum(&self, b: &IndexBox, out: &mut [f32]) {
        let m = self.m;
        let off = [0, 1, 2].map(|a| (b.lo[a] - self.region.lo[a]) as usize);
        let [nx, ny, nz] = b.dims.map(|d| d as usize);
        let zlen = self.region.dims[2] as usize;
        let mut pr = vec![0f32; m];
        let mut pi = vec![0f32; m];
        for i in 0..nx {
            let (xr, xi) = (&self.x.0[(off[0] + i) * m..][..m], &self.x.1[(off[0] + i) * m..][..m]);
            for j in 0..ny {
                let (yr, yi) = (&self.y.0[(off[1] + j) * m..][..m], &self.y.1[(off[1] + j) * m..][..m]);
                for q in 0..m {
                    let (a, bb, c, d) = (xr[q], xi[q], yr[q], yi[q]);
                    pr[q] = a * c - bb * d;
                    pi[q] = a * d + bb * c;
                }
                let acc = &mut out[(i * ny + j) * nz..][..nz];
                for q in 0..m {
                    let (a, bb) = (pr[q], pi[q]);
                    let (r, s) = (&self.z.0[q * zlen + off[2]..][..nz], &self.z.1[q * zlen + off[2]..][..nz]);
                    for k in 0..nz {
                        acc[k] += a * r[k] - bb * s[k];
                    }
                }
            }
        }
    }
}

/// `b` grown by `w` cells on every side.
fn grow(b: &IndexBox, w: i64) -> IndexBox {
    IndexBox::new(b.lo.map(|v| v - w), b.dims.map(|d| d + 2 * w))
}

fn for_each_cell(b: &IndexBox, mut f: impl FnMut([i64; 3], usize)) {
    let hi = b.hi();
    let mut o = 0;
    for i in b.lo[0]..hi[0] {
        for j in b.lo[1]..hi[1] {
            for k in b.lo[2]..hi[2] {
                f([i, j, k], o);
                o += 1;
            }
        }
    }
}

/// The part `inner` of values stored over `outer`.
fn extract<T: Copy>(v: &[T], outer: &IndexBox, inner: &IndexBox) -> Vec<T> {
    let mut out = Vec::with_capacity(inner.cells() as usize);
    for_each_cell(inner, |c, _| out.push(v[outer.offset(c)]));
    out
}

/// Boolean dilation by a (2w+1)³ cube, axis by axis (separable).
fn dilate(v: &mut [bool], dims: [i64; 3], w: i64) {
    let d = dims.map(|x| x as usize);
    let strides = [d[1] * d[2], d[2], 1];
    for a in 0..3 {
        let src = v.to_vec();
        for (o, out) in v.iter_mut().enumerate() {
            let c = (o / strides[a]) % d[a];
            let lo = c.saturating_sub(w as usize);
            let hi = (c + w as usize).min(d[a] - 1);
            let base = o - c * strides[a];
            *out = (lo..=hi).any(|cc| src[base + cc * strides[a]]);
        }
    }
}

/// ρ from g.
fn density(g: f32) -> f32 {
    (SIGMA * g as f64 - 0.5 * SIGMA * SIGMA).exp() as f32
}

/// Builds `synthetic:turbulence:N` up to level `max_level` (all four by default).
pub fn generate(n: i64, max_level: Option<usize>) -> anyhow::Result<Hierarchy> {
    let mut h = start(n)?;
    generate_levels(n, max_level, |ratio, boxes, values| {
        h.levels.push(Level { ratio, boxes });
        h.fields[0].levels.push(values);
        Ok(())
    })?;
    Ok(h)
}

/// How many levels `synthetic:turbulence` is made with up to `max_level`
/// (at most, the finest may stay empty).
pub fn level_count(max_level: Option<usize>) -> usize {
    max_level.map_or(LEVELS, |m| (m + 1).min(LEVELS))
}

/// `synthetic:turbulence:N` without its levels: the unit-cube domain of
/// N³ root cells and the density field's name and units.
pub fn start(n: i64) -> anyhow::Result<Hierarchy> {
    if n < 8 {
        bail!("synthetic:turbulence:{n}: N must be at least 8");
    }
    Ok(Hierarchy {
        domain_left: [0.0; 3],
        domain_right: [1.0; 3],
        domain_dims: [n; 3],
        length_unit: "code_length".into(),
        levels: Vec::new(),
        fields: vec![Field {
            info: FieldInfo { name: "density".into(), units: "code_density".into() },
            levels: Vec::new(),
        }],
        source: "synthetic:turbulence".into(),
    })
}

/// Makes the levels of `synthetic:turbulence:N` one after the other and
/// hands each to `sink` (its refinement ratio, boxes and density values,
/// one vector per box) as soon as it is made, keeping nothing of it: a
/// level's cells are flagged to place the next level's patches before it
/// goes, so a converter can write a level while the next is made and never
/// hold the whole field ([`crate::vdbio::LevelWriter`]).
pub fn generate_levels(
    n: i64,
    max_level: Option<usize>,
    mut sink: impl FnMut(i64, Vec<IndexBox>, Vec<Vec<f32>>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    start(n)?;
    let levels = level_count(max_level);
    let t = Turbulence::new(n);
    let mut root = Vec::new();
    for i in (0..n).step_by(ROOT_BLOCK as usize) {
        for j in (0..n).step_by(ROOT_BLOCK as usize) {
            for k in (0..n).step_by(ROOT_BLOCK as usize) {
                root.push(IndexBox::new([i, j, k], [i, j, k].map(|v| ROOT_BLOCK.min(n - v))));
            }
        }
    }
    let mut boxes = root;
    let mut bytes: u128 = 0;
    for l in 0..levels {
        // Level by level, and box by box below (a 10⁹-cell level takes
        // minutes): a stop the monitor asks for ends the making part-way.
        crate::monitor::check()?;
        let cells: u64 = boxes.iter().map(|b| b.cells()).sum();
        bytes += cells as u128 * 4;
        limits::check_memory(bytes, format_args!("synthetic:turbulence:{n} up to level {l} ({cells} cells on it)"))?;
        // The whole level's per-axis factors, once (a few MB at 10⁹ cells).
        let waves = t.waves(l, &t.level_domain(l));
        let ratio = if l == 0 { 1 } else { 2 };
        if l + 1 < levels {
            let index = BoxIndex::new(boxes.clone());
            let done: Vec<(Vec<f32>, Vec<IndexBox>)> = boxes
                .par_iter()
                .map(|b| {
                    if crate::monitor::cancelled() {
                        return (Vec::new(), Vec::new()); // dropped below
                    }
                    let (f, g) = t.flags_in(&waves, l, b, &index);
                    let kids = cluster(&f, &CLUSTER).into_iter().map(|c| c.refine(2)).collect();
                    (g.into_iter().map(density).collect(), kids)
                })
                .collect();
            drop(index);
            crate::monitor::check()?;
            let (v, kids): (Vec<_>, Vec<_>) = done.into_iter().unzip();
            let next: Vec<IndexBox> = kids.into_iter().flatten().collect();
            sink(ratio, std::mem::replace(&mut boxes, next), v)?;
            if boxes.is_empty() {
                break;
            }
        } else {
            let v = boxes
                .par_iter()
                .map(|b| {
                    if crate::monitor::cancelled() {
                        return Vec::new(); // dropped below
                    }
                    waves.gaussian(b).into_iter().map(density).collect()
                })
                .collect();
            crate::monitor::check()?;
            sink(ratio, std::mem::take(&mut boxes), v)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn octaves_reach_the_finest_level() {
        assert_eq!(octaves(32, LEVELS - 1), 5);
        assert_eq!(octaves(16, LEVELS - 1), 4);
        assert_eq!(octaves(48, LEVELS - 1), 5);
    }

    #[test]
    fn values_are_cell_averages_of_one_field() {
        let t = Turbulence::new(16);
        let big = IndexBox::new([3, 4, 5], [9, 7, 11]);
        let small = IndexBox::new([5, 6, 9], [3, 2, 4]);
        let a = t.gaussian(1, &big);
        let b = t.gaussian(1, &small);
        assert_eq!(extract(&a, &big, &small), b, "a cell's value does not depend on its box");
        // Nor on the region its factors were tabled over, nor on the
        // vector width of the sum.
        let level = t.waves(1, &t.level_domain(1));
        assert_eq!(level.gaussian(&small), b, "tabled over the level");
        let mut plain = vec![0f32; small.cells() as usize];
        level.sum(&small, &mut plain);
        assert_eq!(plain, b, "the plain sum");
        // Each parent is the mean of its eight children (conservative
        // restriction, as AMR codes keep coarse cells), and of a 4^3
        // midpoint quadrature of the field inside it.
        let fine = t.gaussian(2, &small.refine(2));
        let dx = 1.0 / 32.0;
        let mut worst = (0f64, 0f64);
        for_each_cell(&small, |c, o| {
            let kids = IndexBox::new(c.map(|v| 2 * v), [2; 3]);
            let mean: f64 = extract(&fine, &small.refine(2), &kids).iter().map(|&v| v as f64).sum::<f64>() / 8.0;
            let mut quad = 0.0;
            for q in 0..64 {
                let x = [q / 16, (q / 4) % 4, q % 4].map(|s| s as f64);
                let p: [f64; 3] = [0, 1, 2].map(|a| (c[a] as f64 + (x[a] + 0.5) / 4.0) * dx);
                quad += t
                    .modes
                    .iter()
                    .map(|m| m.amp * (m.k[0] * p[0] + m.k[1] * p[1] + m.k[2] * p[2] + m.phase).cos())
                    .sum::<f64>()
                    / 64.0;
            }
            worst.0 = worst.0.max((b[o] as f64 - mean).abs());
            worst.1 = worst.1.max((b[o] as f64 - quad).abs());
        });
        println!("parent vs mean of children {:.2e}, vs 4^3 quadrature {:.2e}", worst.0, worst.1);
        assert!(worst.0 < 1e-4, "{worst:?}");
        assert!(worst.1 < 0.05, "{worst:?}");
    }

    #[test]
    fn unit_variance_and_power_law() {
        let t = Turbulence::new(32);
        let var: f64 = t.modes.iter().map(|m| m.amp * m.amp / 2.0).sum();
        assert!((var - 1.0).abs() < 1e-12);
        // Power per octave falls as 2^((3 - n) o).
        let per: Vec<f64> =
            t.modes.chunks(MODES_PER_OCTAVE).map(|c| c.iter().map(|m| m.amp * m.amp / 2.0).sum::<f64>()).collect();
        for w in per.windows(2) {
            let r = (w[1] / w[0]).log2();
            assert!((r - (3.0 - SPECTRAL_INDEX)).abs() < 0.25, "octave power ratio 2^{r}");
        }
        // Sample variance of g over a level-2 box is near 1 minus the
        // missing top octave, and the mean near 0.
        let b = IndexBox::new([0; 3], [128, 128, 4]);
        let g = t.gaussian(2, &b);
        let mean = g.iter().map(|&v| v as f64).sum::<f64>() / g.len() as f64;
        let v = g.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / g.len() as f64;
        println!("level-2 slab: mean {mean:.3}, variance {v:.3}");
        assert!(mean.abs() < 0.3 && (0.5..1.3).contains(&v), "mean {mean}, variance {v}");
    }
}
