//! AMReX / BoxLib native plotfiles ("HyperCLaw-V1.1"): reader and writer.
//!
//! A plotfile is a directory:
//!
//! ```text
//! plt00000/Header            global header (text)
//! plt00000/Level_0/Cell_H    VisMF header of level 0's MultiFab (text)
//! plt00000/Level_0/Cell_D_00000 ...  FAB data files (text header line + binary)
//! ```
//!
//! The layout, as AMReX's `WriteGenericPlotfileHeader` (AMReX_PlotFileUtil.cpp)
//! and `VisMF::Write` / `FArrayBox::writeOn` (AMReX_VisMF.cpp,
//! AMReX_FArrayBox.cpp) produce it and yt's `frontends/amrex` reads it:
//!
//! - `Header`: version line; number of variables; one name per line; space
//!   dimension; time; finest level; prob_lo and prob_hi (one line each);
//!   ref_ratio per level above 0 (one line); each level's domain box
//!   `((lo) (hi) (type))` (one line); level steps (one line); cell sizes
//!   (one line per level); coordinate system; boundary width `0`; then per
//!   level `lev ngrids time`, the level step, per grid one `lo hi` line of
//!   physical coordinates per axis, and the level's MultiFab path
//!   (`Level_L/Cell`). Reals are printed with 17 significant digits.
//! - `Level_L/Cell_H`: VisMF version (1), how (1 = NFiles), components,
//!   ghost width, the box array `(n 0` / one box a line / `)`, `n`, then
//!   `FabOnDisk: Cell_D_NNNNN offset` per box, then per-box minima and maxima
//!   (`n,ncomp` and one `v,v,` row per box, scientific with 16 decimals).
//! - `Cell_D_NNNNN`: at each offset a FAB, an ASCII line
//!   `FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((lo) (hi) (0,0,0)) ncomp`
//!   (the real format and byte order, the box incl. ghost cells, the
//!   component count) followed by the values, Fortran order (x fastest),
//!   one component after another. Byte order `(8 7 ... 1)` is little endian,
//!   `(1 2 ... 8)` big endian; `(32 8 23 0 1 9 0 127)` is an IEEE float.
//!
//! AMReX's boxes have inclusive upper corners and may start at a non-zero
//! domain corner; [`Hierarchy`] boxes are half-open with the level's domain
//! at the origin, so the reader shifts and converts.

use std::fmt;
use std::fs::{self, File};
use std::io::{BufRead, BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{anyhow, bail, Context, Result};
use rayon::prelude::*;

use crate::amr::{Field, FieldInfo, Hierarchy, IndexBox, Level, Selection};

/// The version line AMReX's `WriteMultiLevelPlotfile` writes by default.
pub const PLOTFILE_VERSION: &str = "HyperCLaw-V1.1";

/// Largest box corner coordinate accepted (AMReX's own are 32-bit).
const MAX_COORD: i64 = 1 << 48;

const IEEE_DOUBLE: [i64; 8] = [64, 11, 52, 0, 1, 12, 0, 1023];
const IEEE_FLOAT: [i64; 8] = [32, 8, 23, 0, 1, 9, 0, 127];

/// The on-disk real type of FAB data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RealKind {
    /// IEEE double, what a default (double precision) AMReX build writes.
    F64,
    /// IEEE float (`fab.format = NATIVE_32` or a single precision build).
    F32,
}

impl RealKind {
    fn bytes(self) -> usize {
        match self {
            RealKind::F64 => 8,
            RealKind::F32 => 4,
        }
    }
}

/// Byte order of FAB data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// AMReX's "reverse order" `(8 7 6 5 4 3 2 1)`, what x86 and ARM write.
    Little,
    /// AMReX's "normal order" `(1 2 3 4 5 6 7 8)` (also `fab.format = IEEE_32`).
    Big,
}

/// How [`write_plotfile_with`] lays the data out.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteOptions {
    pub real: RealKind,
    pub byte_order: ByteOrder,
    /// FABs per `Cell_D_NNNNN` file; 0 puts a level's FABs in one file, as a
    /// serial AMReX run does (a parallel run writes one file per writer).
    pub fabs_per_file: usize,
    /// The simulation time written to the Header.
    pub time: f64,
}

impl Default for WriteOptions {
    /// What AMReX's `WriteMultiLevelPlotfile` writes from a serial double
    /// precision run on a little-endian machine.
    fn default() -> Self {
        WriteOptions { real: RealKind::F64, byte_order: ByteOrder::Little, fabs_per_file: 0, time: 0.0 }
    }
}

/// True when `path` is a directory with a `Header` whose first line is a
/// plotfile version (`HyperCLaw-V1.1`, `NavierStokes-V1.1`, ...) and whose
/// second line is the variable count.
pub fn is_plotfile(path: &Path) -> bool {
    if !path.is_dir() {
        return false;
    }
    let Ok(f) = File::open(path.join("Header")) else { return false };
    let mut head = Vec::new();
    if f.take(4096).read_to_end(&mut head).is_err() {
        return false;
    }
    let text = String::from_utf8_lossy(&head);
    let mut lines = text.lines();
    let (Some(version), Some(nvars)) = (lines.next(), lines.next()) else { return false };
    looks_like_version(version) && nvars.trim().parse::<usize>().is_ok()
}

/// The variables a plotfile holds (reads the first lines of its Header only).
/// Plotfiles carry no units, so every `units` is "".
pub fn plotfile_fields(dir: &Path) -> Result<Vec<FieldInfo>> {
    let hdr = parse_header(dir, HeaderDepth::Names)?;
    Ok(hdr.names.into_iter().map(|name| FieldInfo { name, units: String::new() }).collect())
}

/// Reads the selected fields and levels of a plotfile. Levels above
/// `sel.max_level` are not read at all (neither their Header section nor
/// their Cell_H); of a FAB only the selected components are read (an empty
/// field list reads no FAB). Values are converted to `f32`. Every size is
/// checked (Header grids against Cell_H boxes, FAB headers against Cell_H,
/// data lengths against the files) and the result validated; errors name
/// the file and the line or byte offset.
pub fn read_plotfile(dir: &Path, sel: &Selection) -> Result<Hierarchy> {
    if !dir.is_dir() {
        if dir.exists() {
            bail!("{}: not a directory; an AMReX plotfile is a directory with a Header", dir.display());
        }
        bail!("{}: no such plotfile directory", dir.display());
    }
    let hdr = parse_header(dir, HeaderDepth::Levels(sel.max_level))?;
    let wanted = sel.pick_fields(&hdr.names, &dir.display().to_string())?;
    let comps: Vec<usize> =
        wanted.iter().map(|w| hdr.names.iter().position(|n| n == w).expect("pick_fields checked it")).collect();

    let mut levels = Vec::with_capacity(hdr.levels.len());
    let mut fields: Vec<Field> = wanted
        .iter()
        .map(|name| Field { info: FieldInfo { name: name.clone(), units: String::new() }, levels: Vec::new() })
        .collect();
    for hl in &hdr.levels {
        let l = hl.level;
        let mf = read_cell_h(dir, &hdr, hl)?;
        // The Header's physical grid extents must agree with Cell_H's boxes.
        let h = hdr.cell_size(l);
        for (g, (bx, phys)) in mf.boxes.iter().zip(&hl.grids).enumerate() {
            for a in 0..3 {
                let lo = hdr.prob_lo[a] + h[a] * bx.lo[a] as f64;
                let hi = hdr.prob_lo[a] + h[a] * (bx.lo[a] + bx.dims[a]) as f64;
                let tol = 0.25 * h[a];
                if (phys.lo[a] - lo).abs() > tol || (phys.hi[a] - hi).abs() > tol {
                    bail!(
                        "{}: line {}: grid {g} of level {l} spans {} .. {} along {}, but {} gives its box as {} \
                         (physical {lo} .. {hi}); the Header and Cell_H disagree about this box",
                        hdr.path.display(),
                        phys.line + a,
                        phys.lo[a],
                        phys.hi[a],
                        ["x", "y", "z"][a],
                        mf.path.display(),
                        mf.raw[g],
                    );
                }
            }
        }
        let cells: u64 = mf.boxes.iter().map(|b| b.cells()).sum();
        crate::amr::limits::check_memory(
            cells as u128 * comps.len() as u128 * 4,
            format_args!(
                "{}: level {l}'s {} boxes ({cells} cells) x {} fields of 4-byte values",
                mf.path.display(),
                mf.boxes.len(),
                comps.len()
            ),
        )?;
        let data: Vec<Vec<Vec<f32>>> = if comps.is_empty() {
            vec![Vec::new(); mf.boxes.len()]
        } else {
            (0..mf.boxes.len()).into_par_iter().map(|b| read_fab(&mf, b, &comps)).collect::<Result<_>>()?
        };
        for f in fields.iter_mut() {
            f.levels.push(Vec::with_capacity(mf.boxes.len()));
        }
        for per_box in data {
            for (f, v) in fields.iter_mut().zip(per_box) {
                f.levels.last_mut().expect("pushed above").push(v);
            }
        }
        levels.push(Level { ratio: hdr.ratios[l], boxes: mf.boxes });
    }

    let h = Hierarchy {
        domain_left: hdr.prob_lo,
        domain_right: hdr.prob_hi,
        domain_dims: hdr.domain_dims,
        length_unit: "code_length".into(),
        levels,
        fields,
        source: "amrex".into(),
    };
    h.validate().map_err(anyhow::Error::new).with_context(|| format!("{}: invalid AMR hierarchy", dir.display()))?;
    Ok(h)
}

/// Writes `h` as a plotfile in the format of AMReX's
/// `WriteMultiLevelPlotfile` (serial run, double precision, little endian):
/// see [`write_plotfile_with`].
pub fn write_plotfile(h: &Hierarchy, dir: &Path) -> Result<()> {
    write_plotfile_with(h, dir, &WriteOptions::default())
}

/// Writes `h` as a plotfile directory `dir` (its f32 values as `opts.real`).
/// The plotfile is built in a temporary sibling directory and renamed into
/// place; an existing `dir` is replaced only if it is a plotfile or empty.
///
/// Boxes are written as they are. AMReX's own fine boxes always start and
/// end on coarse cell boundaries; boxes that do not are valid here and read
/// back exactly, but yt (with its default `reconstruct_index`) snaps such
/// grids' edges to the parent's cells.
pub fn write_plotfile_with(h: &Hierarchy, dir: &Path, opts: &WriteOptions) -> Result<()> {
    h.validate()
        .map_err(anyhow::Error::new)
        .with_context(|| format!("{}: refusing to write an invalid hierarchy", dir.display()))?;
    check_writable(h, dir)?;
    if dir.exists() && !(is_plotfile(dir) || is_empty_dir(dir)) {
        bail!("{}: exists and is not a plotfile; refusing to replace it", dir.display());
    }
    let name = dir
        .file_name()
        .with_context(|| format!("{}: output path has no directory name", dir.display()))?
        .to_string_lossy()
        .into_owned();
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let tag = format!("{}-{}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed));
    let tmp = TempDir(parent.join(format!(".{name}.tmp-{tag}")));
    if tmp.0.exists() {
        fs::remove_dir_all(&tmp.0).with_context(|| format!("cannot remove stale {}", tmp.0.display()))?;
    }
    fs::create_dir(&tmp.0).with_context(|| format!("cannot create {}", tmp.0.display()))?;

    for l in 0..h.levels.len() {
        write_level(h, l, &tmp.0, opts)?;
    }
    let header = header_text(h, opts.time);
    write_file(&tmp.0.join("Header"), header.as_bytes())?;

    if dir.exists() {
        let old = TempDir(parent.join(format!(".{name}.old-{tag}")));
        fs::rename(dir, &old.0)
            .with_context(|| format!("cannot move the existing {} out of the way", dir.display()))?;
        if let Err(e) = fs::rename(&tmp.0, dir) {
            let _ = fs::rename(&old.0, dir);
            return Err(e).with_context(|| format!("cannot move {} to {}", tmp.0.display(), dir.display()));
        }
        drop(old); // removes the replaced plotfile
    } else {
        fs::rename(&tmp.0, dir).with_context(|| format!("cannot move {} to {}", tmp.0.display(), dir.display()))?;
    }
    tmp.keep();
    Ok(())
}

// ---------------------------------------------------------------------------
// Header

/// A box as AMReX writes it: inclusive corners and an index type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct AmrexBox {
    lo: [i64; 3],
    hi: [i64; 3],
    typ: [i64; 3],
}

impl AmrexBox {
    fn dims(&self) -> [i64; 3] {
        [0, 1, 2].map(|a| self.hi[a] - self.lo[a] + 1)
    }

    fn grow(&self, g: [i64; 3]) -> AmrexBox {
        AmrexBox { lo: [0, 1, 2].map(|a| self.lo[a] - g[a]), hi: [0, 1, 2].map(|a| self.hi[a] + g[a]), typ: self.typ }
    }

    fn from_index_box(b: &IndexBox) -> AmrexBox {
        let hi = b.hi();
        AmrexBox { lo: b.lo, hi: [hi[0] - 1, hi[1] - 1, hi[2] - 1], typ: [0; 3] }
    }
}

impl fmt::Display for AmrexBox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = |x: &[i64; 3]| format!("({},{},{})", x[0], x[1], x[2]);
        write!(f, "({} {} {})", v(&self.lo), v(&self.hi), v(&self.typ))
    }
}

/// A grid's physical extent from the Header, with the line of its x entry.
struct PhysGrid {
    lo: [f64; 3],
    hi: [f64; 3],
    line: usize,
}

struct HeaderLevel {
    level: usize,
    /// Line of `lev ngrids time`.
    line: usize,
    grids: Vec<PhysGrid>,
    /// The MultiFab path relative to the plotfile, e.g. `Level_1/Cell`.
    mf_path: String,
}

struct PlotHeader {
    path: PathBuf,
    names: Vec<String>,
    prob_lo: [f64; 3],
    prob_hi: [f64; 3],
    domain_dims: [i64; 3],
    /// Each level's domain box as written (its `lo` may be non-zero).
    domains: Vec<AmrexBox>,
    /// Ratio to the next coarser level (1 for level 0).
    ratios: Vec<i64>,
    levels: Vec<HeaderLevel>,
}

impl PlotHeader {
    fn cell_size(&self, l: usize) -> [f64; 3] {
        let d = self.domains[l].dims();
        [0, 1, 2].map(|a| (self.prob_hi[a] - self.prob_lo[a]) / d[a] as f64)
    }
}

enum HeaderDepth {
    /// Only the variable names.
    Names,
    /// Everything up to the given level (all levels for `None`).
    Levels(Option<usize>),
}

struct Lines<'a> {
    path: &'a Path,
    lines: Vec<&'a str>,
    next: usize,
}

impl<'a> Lines<'a> {
    fn new(path: &'a Path, text: &'a str) -> Self {
        Lines { path, lines: text.lines().collect(), next: 0 }
    }

    /// The next line and its 1-based number.
    fn next(&mut self, what: &str) -> Result<(usize, &'a str)> {
        let n = self.next;
        match self.lines.get(n) {
            Some(l) => {
                self.next += 1;
                Ok((n + 1, l))
            }
            None => bail!("{}: line {}: the file ends here; expected {what}", self.path.display(), n + 1),
        }
    }

    fn err(&self, line: usize, msg: impl fmt::Display) -> anyhow::Error {
        anyhow!("{}: line {line}: {msg}", self.path.display())
    }

    fn int<T: std::str::FromStr>(&mut self, what: &str) -> Result<(usize, T)> {
        let (n, l) = self.next(what)?;
        match l.trim().parse::<T>() {
            Ok(v) => Ok((n, v)),
            Err(_) => Err(self.err(n, format!("expected {what}, found {:?}", clip(l)))),
        }
    }

    fn reals(&mut self, count: usize, what: &str) -> Result<(usize, Vec<f64>)> {
        let (n, l) = self.next(what)?;
        match reals_in(l) {
            Some(v) if v.len() >= count => Ok((n, v)),
            _ => Err(self.err(n, format!("expected {what} ({count} numbers), found {:?}", clip(l)))),
        }
    }
}

fn looks_like_version(line: &str) -> bool {
    let l = line.trim();
    !l.is_empty()
        && l.len() <= 64
        && l.bytes().all(|b| b.is_ascii_graphic())
        && l.find("-V").is_some_and(|i| l[i + 2..].starts_with(|c: char| c.is_ascii_digit()))
}

/// A line cut for quoting in an error message.
fn clip(s: &str) -> String {
    if s.chars().count() > 80 {
        format!("{}...", s.chars().take(80).collect::<String>())
    } else {
        s.to_string()
    }
}

fn parse_real(tok: &str) -> Option<f64> {
    tok.parse::<f64>().ok().or_else(|| tok.replace(['d', 'D'], "e").parse::<f64>().ok())
}

fn reals_in(line: &str) -> Option<Vec<f64>> {
    line.split_whitespace().map(parse_real).collect()
}

fn ints_in(line: &str) -> Option<Vec<i64>> {
    line.split_whitespace().map(|t| t.parse::<i64>().ok()).collect()
}

fn read_text(path: &Path) -> Result<String> {
    let bytes = fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

fn parse_header(dir: &Path, depth: HeaderDepth) -> Result<PlotHeader> {
    let path = dir.join("Header");
    if !path.exists() && dir.is_dir() {
        bail!("{}: no Header file; not an AMReX plotfile directory", dir.display());
    }
    let text = read_text(&path)?;
    let mut r = Lines::new(&path, &text);

    let (n, version) = r.next("the plotfile version (e.g. HyperCLaw-V1.1)")?;
    if version.chars().any(|c| c == '\u{fffd}' || (c.is_control() && c != '\t')) {
        return Err(r.err(n, "binary data where the plotfile version line (e.g. HyperCLaw-V1.1) should be"));
    }
    if !looks_like_version(version) {
        return Err(
            r.err(n, format!("{:?} is not a plotfile version line (expected e.g. {PLOTFILE_VERSION})", clip(version)))
        );
    }
    let (_, nvars) = r.int::<usize>("the number of variables")?;
    let mut names: Vec<String> = Vec::new();
    for i in 0..nvars {
        let (n, name) = r.next(&format!("the name of variable {i} of {nvars}"))?;
        let name = name.trim();
        if name.is_empty() {
            return Err(r.err(n, format!("variable {i} has an empty name")));
        }
        if names.iter().any(|x| x == name) {
            return Err(r.err(n, format!("variable {name:?} is listed twice")));
        }
        names.push(name.to_string());
    }
    let mut hdr = PlotHeader {
        path: path.clone(),
        names,
        prob_lo: [0.0; 3],
        prob_hi: [0.0; 3],
        domain_dims: [0; 3],
        domains: Vec::new(),
        ratios: Vec::new(),
        levels: Vec::new(),
    };
    let max_level = match depth {
        HeaderDepth::Names => return Ok(hdr),
        HeaderDepth::Levels(m) => m,
    };

    let (n, dim) = r.int::<i64>("the space dimension")?;
    if dim != 3 {
        return Err(r.err(n, format!("a {dim}-dimensional plotfile; only 3-dimensional data is supported")));
    }
    let (n, time) = r.next("the time")?;
    if parse_real(time.trim()).is_none() {
        return Err(r.err(n, format!("expected the time (a number), found {:?}", clip(time))));
    }
    let (n, finest) = r.int::<usize>("the finest level")?;
    if finest > 64 {
        return Err(r.err(n, format!("finest level {finest} is implausible (more than 64 levels)")));
    }
    let (_, lo) = r.reals(3, "prob_lo, the domain's lower corner")?;
    let (_, hi) = r.reals(3, "prob_hi, the domain's upper corner")?;
    hdr.prob_lo = [lo[0], lo[1], lo[2]];
    hdr.prob_hi = [hi[0], hi[1], hi[2]];
    let (n, rr) = r.next("the refinement ratios")?;
    let listed = ints_in(rr).ok_or_else(|| {
        r.err(n, format!("expected the refinement ratios (integers, one per level above 0), found {:?}", clip(rr)))
    })?;
    let (dn, dline) = r.next("the level domain boxes")?;
    let mut cur = Cur::new(dline);
    for l in 0..=finest {
        let b = cur.amrex_box().map_err(|e| r.err(dn, format!("level {l}'s domain box: {e}")))?;
        if b.typ != [0; 3] {
            return Err(r.err(dn, format!("level {l}'s domain {b} is not cell-centred")));
        }
        if b.dims().iter().any(|&d| d <= 0) {
            return Err(r.err(dn, format!("level {l}'s domain {b} is empty")));
        }
        hdr.domains.push(b);
    }
    if !cur.at_end() {
        return Err(r.err(dn, format!("more than the {} domain boxes of levels 0..={finest}", finest + 1)));
    }
    hdr.domain_dims = hdr.domains[0].dims();
    hdr.ratios.push(1);
    for l in 1..=finest {
        let (c, f) = (hdr.domains[l - 1], hdr.domains[l]);
        let ratio = match listed.get(l - 1) {
            Some(&v) => v,
            None => f.dims()[0] / c.dims()[0],
        };
        if !(2..=1024).contains(&ratio) {
            return Err(r.err(n, format!("level {l} has refinement ratio {ratio}; expected an integer in 2..=1024")));
        }
        let refined = (0..3).all(|a| f.lo[a] == c.lo[a] * ratio && f.dims()[a] == c.dims()[a] * ratio);
        if !refined {
            return Err(r.err(
                dn,
                format!(
                    "level {l}'s domain {f} is not level {}'s domain {c} refined by {ratio} on every axis \
                     (anisotropic refinement is not supported)",
                    l - 1
                ),
            ));
        }
        hdr.ratios.push(ratio);
    }
    r.next("the level steps")?;
    for l in 0..=finest {
        let (n, dx) = r.reals(3, &format!("level {l}'s cell size"))?;
        let want = hdr.cell_size(l);
        for a in 0..3 {
            let close = (dx[a] - want[a]).abs() <= 1e-6 * want[a].abs(); // false for NaN
            if !close {
                return Err(r.err(
                    n,
                    format!(
                        "level {l}'s cell size {:?} does not match the domain ({} / {} cells = {} along {})",
                        &dx[..3],
                        hdr.prob_hi[a] - hdr.prob_lo[a],
                        hdr.domains[l].dims()[a],
                        want[a],
                        ["x", "y", "z"][a]
                    ),
                ));
            }
        }
    }
    let (n, coord) = r.int::<i64>("the coordinate system")?;
    if coord != 0 {
        let what = match coord {
            1 => "cylindrical",
            2 => "spherical",
            _ => "unknown",
        };
        return Err(r.err(n, format!("coordinate system {coord} ({what}); only Cartesian (0) is supported")));
    }
    r.int::<i64>("the boundary width (0)")?;

    let last = max_level.map_or(finest, |m| m.min(finest));
    for l in 0..=last {
        let (ln, line) = r.next(&format!("level {l}'s `level ngrids time` line"))?;
        let toks: Vec<&str> = line.split_whitespace().collect();
        let parsed = match toks.as_slice() {
            [a, b, t] => a.parse::<usize>().ok().zip(b.parse::<usize>().ok()).filter(|_| parse_real(t).is_some()),
            _ => None,
        };
        let Some((lev, ngrids)) = parsed else {
            return Err(r.err(ln, format!("expected `{l} <number of grids> <time>`, found {:?}", clip(line))));
        };
        if lev != l {
            return Err(r.err(ln, format!("expected level {l}'s section, found level {lev}'s")));
        }
        r.int::<i64>(&format!("level {l}'s step"))?;
        let mut grids = Vec::new();
        for g in 0..ngrids {
            let mut pg = PhysGrid { lo: [0.0; 3], hi: [0.0; 3], line: 0 };
            for a in 0..3 {
                let what = format!("grid {g} of level {l}: its lower and upper {} coordinates", ["x", "y", "z"][a]);
                let (n, s) = r.next(&what)?;
                match reals_in(s).as_deref() {
                    Some(&[lo, hi]) => {
                        pg.lo[a] = lo;
                        pg.hi[a] = hi;
                        if a == 0 {
                            pg.line = n;
                        }
                    }
                    _ => {
                        return Err(r.err(
                            n,
                            format!(
                                "expected {what} (two numbers), found {:?}; line {ln} says level {l} has \
                                 {ngrids} grids, is that count wrong?",
                                clip(s)
                            ),
                        ))
                    }
                }
            }
            grids.push(pg);
        }
        let (n, mf) = r.next(&format!("level {l}'s MultiFab path (like Level_{l}/Cell)"))?;
        let mf = mf.trim();
        if reals_in(mf).is_some_and(|v| v.len() == 2) {
            return Err(r.err(
                n,
                format!(
                    "expected level {l}'s MultiFab path (like Level_{l}/Cell), found the numbers {mf:?}: \
                     line {ln} says level {l} has {ngrids} grids, but more are listed"
                ),
            ));
        }
        let p = Path::new(mf);
        if mf.is_empty() || p.components().any(|c| !matches!(c, Component::Normal(_))) {
            return Err(r.err(n, format!("{mf:?} is not a relative path inside the plotfile")));
        }
        hdr.levels.push(HeaderLevel { level: l, line: ln, grids, mf_path: mf.to_string() });
    }
    Ok(hdr)
}

/// A cursor over AMReX's parenthesised notation, skipping whitespace as
/// C++'s `operator>>` does.
struct Cur<'a> {
    s: &'a [u8],
    i: usize,
}

impl<'a> Cur<'a> {
    fn new(s: &'a str) -> Self {
        Cur { s: s.as_bytes(), i: 0 }
    }

    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn at_end(&mut self) -> bool {
        self.ws();
        self.i >= self.s.len()
    }

    fn found(&self) -> String {
        match self.s.get(self.i) {
            None => "the end of the line".into(),
            Some(_) => {
                let rest = String::from_utf8_lossy(&self.s[self.i..]);
                format!("{:?}", clip(&rest))
            }
        }
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at column {}, found {}", c as char, self.i + 1, self.found()))
        }
    }

    fn int(&mut self) -> std::result::Result<i64, String> {
        self.ws();
        let start = self.i;
        if matches!(self.s.get(self.i), Some(b'-' | b'+')) {
            self.i += 1;
        }
        while self.s.get(self.i).is_some_and(|b| b.is_ascii_digit()) {
            self.i += 1;
        }
        std::str::from_utf8(&self.s[start..self.i]).ok().and_then(|t| t.parse::<i64>().ok()).ok_or_else(|| {
            self.i = start;
            format!("expected an integer at column {}, found {}", start + 1, self.found())
        })
    }

    /// `(a,b,c)`
    fn intvect(&mut self) -> std::result::Result<[i64; 3], String> {
        self.expect(b'(')?;
        let a = self.int()?;
        self.expect(b',')?;
        let b = self.int()?;
        self.expect(b',')?;
        let c = self.int()?;
        self.expect(b')')?;
        Ok([a, b, c])
    }

    /// `((lo) (hi) (type))`
    fn amrex_box(&mut self) -> std::result::Result<AmrexBox, String> {
        self.expect(b'(')?;
        let at = self.i;
        let lo = self.intvect()?;
        let hi = self.intvect()?;
        let typ = self.intvect()?;
        self.expect(b')')?;
        // Keeps box arithmetic (sizes, ghost cells, shifts) far from overflow.
        if lo.iter().chain(&hi).any(|v| v.abs() > MAX_COORD) {
            return Err(format!("box at column {} has a corner beyond +-2^48: {lo:?} {hi:?}", at + 1));
        }
        Ok(AmrexBox { lo, hi, typ })
    }

    /// `(n, (v v v ...))`, RealDescriptor's array notation.
    fn desc_array(&mut self) -> std::result::Result<Vec<i64>, String> {
        self.expect(b'(')?;
        let n = self.int()?;
        if !(0..=64).contains(&n) {
            return Err(format!("implausible array length {n}"));
        }
        self.expect(b',')?;
        self.expect(b'(')?;
        let v = (0..n).map(|_| self.int()).collect::<std::result::Result<Vec<_>, _>>()?;
        self.expect(b')')?;
        self.expect(b')')?;
        Ok(v)
    }
}

// ---------------------------------------------------------------------------
// Cell_H and FABs

struct FabOnDisk {
    file: PathBuf,
    offset: u64,
}

/// One level's MultiFab as its VisMF header describes it.
struct MultiFab {
    path: PathBuf,
    ncomp: usize,
    ngrow: [i64; 3],
    /// Boxes as written (for messages and the FAB header check).
    raw: Vec<AmrexBox>,
    /// The same boxes in the model's convention (shifted to the domain origin).
    boxes: Vec<IndexBox>,
    fabs: Vec<FabOnDisk>,
}

fn read_cell_h(dir: &Path, hdr: &PlotHeader, hl: &HeaderLevel) -> Result<MultiFab> {
    let l = hl.level;
    let path = dir.join(format!("{}_H", hl.mf_path));
    let bytes = fs::read(&path).with_context(|| {
        format!(
            "cannot read {} (level {l}'s VisMF header, named on {} line {})",
            path.display(),
            hdr.path.display(),
            hl.line + 2 + 3 * hl.grids.len()
        )
    })?;
    let text = String::from_utf8_lossy(&bytes);
    let level_dir = path.parent().expect("joined onto dir").to_path_buf();
    let mut r = Lines::new(&path, &text);

    let (n, vers) = r.int::<i64>("the VisMF version")?;
    match vers {
        1 => {}
        2..=4 => {
            return Err(r.err(
                n,
                format!("VisMF version {vers} (FABs without their own headers) is not supported; only version 1"),
            ))
        }
        _ => return Err(r.err(n, format!("unknown VisMF version {vers}; expected 1"))),
    }
    let (n, how) = r.int::<i64>("how the data was written (0 or 1)")?;
    if !(0..=1).contains(&how) {
        return Err(r.err(n, format!("unknown VisMF `how` {how}; expected 0 (one file per CPU) or 1 (NFiles)")));
    }
    let (n, ncomp) = r.int::<usize>("the number of components")?;
    if ncomp != hdr.names.len() {
        return Err(
            r.err(n, format!("{ncomp} components, but {} lists {} variables", hdr.path.display(), hdr.names.len()))
        );
    }
    let (n, g) = r.next("the ghost width")?;
    let ngrow = match g.trim().parse::<i64>() {
        Ok(v) => [v; 3],
        Err(_) => {
            let mut c = Cur::new(g);
            c.intvect().map_err(|e| r.err(n, format!("the ghost width: {e}")))?
        }
    };
    if ngrow.iter().any(|&v| !(0..=1024).contains(&v)) {
        return Err(r.err(n, format!("ghost width {ngrow:?}; expected 0..=1024 cells")));
    }
    let (n, open) = r.next("the box array's `(n 0` line")?;
    let count = {
        let mut c = Cur::new(open);
        let v = c.expect(b'(').and_then(|_| c.int()).and_then(|n| c.int().map(|_| n));
        v.map_err(|e| r.err(n, format!("the box array's `(n 0` line: {e}")))?
    };
    let ngrids = hl.grids.len();
    if count < 0 || count as usize != ngrids {
        return Err(r.err(
            n,
            format!(
                "lists {count} boxes, but {} line {} says level {l} has {ngrids} grids",
                hdr.path.display(),
                hl.line
            ),
        ));
    }
    let shift = hdr.domains[l].lo;
    let mut raw = Vec::with_capacity(ngrids);
    let mut boxes = Vec::with_capacity(ngrids);
    for i in 0..ngrids {
        let (n, s) = r.next(&format!("box {i} of {ngrids}"))?;
        let mut c = Cur::new(s);
        let b = c.amrex_box().map_err(|e| r.err(n, format!("box {i}: {e}")))?;
        if b.typ != [0; 3] {
            return Err(r.err(
                n,
                format!("box {i} {b} has index type {:?}: nodal or face-centred data is not supported, only cell-centred (0,0,0)", b.typ),
            ));
        }
        let dims = b.dims();
        if dims.iter().any(|&d| d <= 0) {
            return Err(r.err(n, format!("box {i} {b} is empty")));
        }
        raw.push(b);
        boxes.push(IndexBox::new([0, 1, 2].map(|a| b.lo[a] - shift[a]), dims));
    }
    let (n, close) = r.next("the box array's closing `)`")?;
    if close.trim() != ")" {
        return Err(
            r.err(n, format!("expected the box array's closing `)` after {ngrids} boxes, found {:?}", clip(close)))
        );
    }
    let (n, nfod) = r.int::<usize>("the number of FabOnDisk entries")?;
    if nfod != ngrids {
        return Err(r.err(n, format!("{nfod} FabOnDisk entries for {ngrids} boxes")));
    }
    let mut fabs = Vec::with_capacity(ngrids);
    for i in 0..ngrids {
        let (n, s) = r.next(&format!("FabOnDisk entry {i}"))?;
        let toks: Vec<&str> = s.split_whitespace().collect();
        let ok = match toks.as_slice() {
            ["FabOnDisk:", name, off] => off.parse::<u64>().ok().map(|o| (*name, o)),
            _ => None,
        };
        let Some((name, offset)) = ok else {
            return Err(r.err(n, format!("expected `FabOnDisk: <file> <offset>` for box {i}, found {:?}", clip(s))));
        };
        if Path::new(name).components().count() != 1
            || !matches!(Path::new(name).components().next(), Some(Component::Normal(_)))
        {
            return Err(r.err(n, format!("FAB file name {name:?} is not a plain file name")));
        }
        fabs.push(FabOnDisk { file: level_dir.join(name), offset });
    }
    Ok(MultiFab { path, ncomp, ngrow, raw, boxes, fabs })
}

/// The parsed first line of a FAB.
struct FabHeader {
    kind: RealKind,
    order: ByteOrder,
    bx: AmrexBox,
    ncomp: usize,
}

fn parse_fab_header(line: &str) -> std::result::Result<FabHeader, String> {
    if line.starts_with("FAB:") {
        return Err("an old-style `FAB:` header (8-bit/ASCII FAB formats) is not supported".into());
    }
    let Some(rest) = line.strip_prefix("FAB ") else {
        return Err(format!("expected a FAB header line starting with \"FAB \", found {:?}", clip(line)));
    };
    let mut c = Cur::new(rest);
    c.expect(b'(')?;
    let fmt_arr = c.desc_array()?;
    c.expect(b',')?;
    let ord = c.desc_array()?;
    c.expect(b')')?;
    let bx = c.amrex_box()?;
    let ncomp = c.int()?;
    if !c.at_end() {
        return Err(format!("unexpected {} after the component count", c.found()));
    }
    let kind = if fmt_arr == IEEE_DOUBLE {
        RealKind::F64
    } else if fmt_arr == IEEE_FLOAT {
        RealKind::F32
    } else {
        return Err(format!(
            "unsupported real format {fmt_arr:?}; expected IEEE double {IEEE_DOUBLE:?} or float {IEEE_FLOAT:?}"
        ));
    };
    let nb = kind.bytes() as i64;
    let normal: Vec<i64> = (1..=nb).collect();
    let reverse: Vec<i64> = (1..=nb).rev().collect();
    let order = if ord == normal {
        ByteOrder::Big
    } else if ord == reverse {
        ByteOrder::Little
    } else {
        return Err(format!(
            "unsupported byte order {ord:?} for {nb}-byte reals; expected {normal:?} (big endian) or {reverse:?} (little endian)"
        ));
    };
    if ncomp < 0 {
        return Err(format!("negative component count {ncomp}"));
    }
    Ok(FabHeader { kind, order, bx, ncomp: ncomp as usize })
}

/// Reads components `comps` of FAB `b` into the model's layout (C order,
/// x slowest), dropping ghost cells.
fn read_fab(mf: &MultiFab, b: usize, comps: &[usize]) -> Result<Vec<Vec<f32>>> {
    let fod = &mf.fabs[b];
    let fp = &fod.file;
    let mut f =
        File::open(fp).with_context(|| format!("cannot open {} (FAB {b} of {})", fp.display(), mf.path.display()))?;
    let len = f.metadata().with_context(|| format!("cannot stat {}", fp.display()))?.len();
    if fod.offset >= len {
        bail!(
            "{}: FAB {b} should start at byte {} (as {} says) but the file has only {len} bytes; truncated?",
            fp.display(),
            fod.offset,
            mf.path.display()
        );
    }
    f.seek(SeekFrom::Start(fod.offset)).with_context(|| format!("cannot seek in {}", fp.display()))?;
    let mut line = Vec::new();
    BufReader::new((&mut f).take(4096))
        .read_until(b'\n', &mut line)
        .with_context(|| format!("cannot read {}", fp.display()))?;
    if line.last() != Some(&b'\n') {
        bail!(
            "{}: byte {}: no complete FAB header line (FAB {b} of {}); truncated or not a FAB?",
            fp.display(),
            fod.offset,
            mf.path.display()
        );
    }
    let text = String::from_utf8_lossy(&line[..line.len() - 1]);
    let fh = parse_fab_header(text.trim_end_matches('\r'))
        .map_err(|e| anyhow!("{}: byte {}: FAB {b}: {e}", fp.display(), fod.offset))?;
    if fh.bx.typ != [0; 3] {
        bail!(
            "{}: byte {}: FAB {b} box {} has index type {:?}: nodal or face-centred data is not supported",
            fp.display(),
            fod.offset,
            fh.bx,
            fh.bx.typ
        );
    }
    let want = mf.raw[b].grow(mf.ngrow);
    if fh.bx != want {
        bail!(
            "{}: byte {}: FAB {b} holds box {}, but {} gives box {}{}",
            fp.display(),
            fod.offset,
            fh.bx,
            mf.path.display(),
            mf.raw[b],
            if mf.ngrow == [0; 3] { String::new() } else { format!(" (with {:?} ghost cells: {want})", mf.ngrow) }
        );
    }
    if fh.ncomp != mf.ncomp {
        bail!(
            "{}: byte {}: FAB {b} has {} components, but {} says {}",
            fp.display(),
            fod.offset,
            fh.ncomp,
            mf.path.display(),
            mf.ncomp
        );
    }
    let gd = want.dims();
    let npts = (gd[0] as u64).checked_mul(gd[1] as u64).and_then(|v| v.checked_mul(gd[2] as u64));
    let bpr = fh.kind.bytes() as u64;
    let comp_bytes = npts.and_then(|n| n.checked_mul(bpr));
    let data_start = fod.offset + line.len() as u64;
    let end = comp_bytes.and_then(|c| c.checked_mul(fh.ncomp as u64)).and_then(|t| t.checked_add(data_start));
    let (Some(comp_bytes), Some(end)) = (comp_bytes, end) else {
        bail!("{}: byte {}: FAB {b} box {} is too large", fp.display(), fod.offset, fh.bx);
    };
    if end > len {
        bail!(
            "{}: truncated: FAB {b} (box {}, {} components of {bpr}-byte reals) needs bytes {data_start}..{end}, \
             but the file has {len} bytes",
            fp.display(),
            fh.bx,
            fh.ncomp
        );
    }
    let vb = mf.boxes[b].dims;
    let g = mf.ngrow;
    let (gx, gy) = (gd[0] as usize, gd[1] as usize);
    let (nx, ny, nz) = (vb[0] as usize, vb[1] as usize, vb[2] as usize);
    let mut buf = vec![0u8; comp_bytes as usize];
    let mut out = Vec::with_capacity(comps.len());
    for &c in comps {
        let at = data_start + c as u64 * comp_bytes;
        f.seek(SeekFrom::Start(at)).with_context(|| format!("cannot seek in {}", fp.display()))?;
        f.read_exact(&mut buf)
            .with_context(|| format!("{}: byte {at}: cannot read FAB {b} component {c}", fp.display()))?;
        let fortran = decode(&buf, fh.kind, fh.order);
        let mut v = vec![0f32; nx * ny * nz];
        for k in 0..nz {
            for j in 0..ny {
                let row = ((k + g[2] as usize) * gy + (j + g[1] as usize)) * gx + g[0] as usize;
                for (i, &x) in fortran[row..row + nx].iter().enumerate() {
                    v[(i * ny + j) * nz + k] = x as f32;
                }
            }
        }
        out.push(v);
    }
    Ok(out)
}

fn decode(buf: &[u8], kind: RealKind, order: ByteOrder) -> Vec<f64> {
    match (kind, order) {
        (RealKind::F64, ByteOrder::Little) => {
            buf.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect()
        }
        (RealKind::F64, ByteOrder::Big) => {
            buf.chunks_exact(8).map(|c| f64::from_be_bytes(c.try_into().expect("8 bytes"))).collect()
        }
        (RealKind::F32, ByteOrder::Little) => {
            buf.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64).collect()
        }
        (RealKind::F32, ByteOrder::Big) => {
            buf.chunks_exact(4).map(|c| f32::from_be_bytes(c.try_into().expect("4 bytes")) as f64).collect()
        }
    }
}

// ---------------------------------------------------------------------------
// Writer

/// Removes the directory on drop (unless forgotten).
struct TempDir(PathBuf);

impl TempDir {
    /// Leaves the directory (now renamed into place) alone.
    fn keep(mut self) {
        self.0 = PathBuf::new();
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !self.0.as_os_str().is_empty() {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

fn is_empty_dir(p: &Path) -> bool {
    p.is_dir() && fs::read_dir(p).is_ok_and(|mut d| d.next().is_none())
}

fn check_writable(h: &Hierarchy, dir: &Path) -> Result<()> {
    if h.fields.is_empty() {
        bail!("{}: a plotfile needs at least one field; the hierarchy has none", dir.display());
    }
    for f in &h.fields {
        let n = &f.info.name;
        if n.is_empty() || n.trim() != n || n.contains(['\n', '\r']) {
            bail!("{}: field name {n:?} cannot be written to a plotfile Header (one trimmed line each)", dir.display());
        }
    }
    for (l, level) in h.levels.iter().enumerate() {
        if level.boxes.is_empty() {
            bail!("{}: level {l} has no boxes; every plotfile level has at least one grid", dir.display());
        }
        let d = h.level_domain(l).dims;
        if d.iter().any(|&v| v > i32::MAX as i64) {
            bail!("{}: level {l}'s domain {d:?} exceeds AMReX's 32-bit index range", dir.display());
        }
    }
    Ok(())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// `os << x` with `os.precision(17)` and default float formatting, i.e. C's `%.17g`.
fn fmt_g17(x: f64) -> String {
    if x.is_nan() {
        return if x.is_sign_negative() { "-nan".into() } else { "nan".into() };
    }
    if x.is_infinite() {
        return if x < 0.0 { "-inf".into() } else { "inf".into() };
    }
    if x == 0.0 {
        return if x.is_sign_negative() { "-0".into() } else { "0".into() };
    }
    const P: i32 = 17;
    let e = format!("{:.*e}", (P - 1) as usize, x);
    let (mant, exp) = e.split_once('e').expect("exponent");
    let exp: i32 = exp.parse().expect("exponent digits");
    if !(-4..P).contains(&exp) {
        let mant = strip_zeros(mant);
        format!("{mant}e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs())
    } else {
        strip_zeros(&format!("{:.*}", (P - 1 - exp) as usize, x)).to_string()
    }
}

fn strip_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// `os << x` with `std::scientific` and `precision(16)`, as in Cell_H min/max.
fn fmt_sci16(x: f64) -> String {
    if x.is_nan() {
        return if x.is_sign_negative() { "-nan".into() } else { "nan".into() };
    }
    if x.is_infinite() {
        return if x < 0.0 { "-inf".into() } else { "inf".into() };
    }
    let e = format!("{x:.16e}");
    let (mant, exp) = e.split_once('e').expect("exponent");
    let exp: i32 = exp.parse().expect("exponent digits");
    format!("{mant}e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs())
}

fn header_text(h: &Hierarchy, time: f64) -> String {
    use std::fmt::Write as _;
    let finest = h.levels.len() - 1;
    let mut s = String::new();
    let t = fmt_g17(time);
    let _ = writeln!(s, "{PLOTFILE_VERSION}");
    let _ = writeln!(s, "{}", h.fields.len());
    for f in &h.fields {
        let _ = writeln!(s, "{}", f.info.name);
    }
    let _ = writeln!(s, "3");
    let _ = writeln!(s, "{t}");
    let _ = writeln!(s, "{finest}");
    for edge in [&h.domain_left, &h.domain_right] {
        for v in edge {
            let _ = write!(s, "{} ", fmt_g17(*v));
        }
        s.push('\n');
    }
    for level in &h.levels[1..] {
        let _ = write!(s, "{} ", level.ratio);
    }
    s.push('\n');
    for l in 0..=finest {
        let _ = write!(s, "{} ", AmrexBox::from_index_box(&h.level_domain(l)));
    }
    s.push('\n');
    for _ in 0..=finest {
        s.push_str("0 ");
    }
    s.push('\n');
    for l in 0..=finest {
        for v in h.cell_size(l) {
            let _ = write!(s, "{} ", fmt_g17(v));
        }
        s.push('\n');
    }
    s.push_str("0\n0\n");
    for (l, level) in h.levels.iter().enumerate() {
        let _ = writeln!(s, "{l} {} {t}", level.boxes.len());
        s.push_str("0\n");
        let dx = h.cell_size(l);
        for b in &level.boxes {
            let hi = b.hi();
            for a in 0..3 {
                // RealBox(box, dx, prob_lo): lo = prob_lo + dx*lo, hi = prob_lo + dx*(bigEnd+1).
                let lo = h.domain_left[a] + dx[a] * b.lo[a] as f64;
                let hi = h.domain_left[a] + dx[a] * hi[a] as f64;
                let _ = writeln!(s, "{} {}", fmt_g17(lo), fmt_g17(hi));
            }
        }
        let _ = writeln!(s, "Level_{l}/Cell");
    }
    s
}

fn fab_header_line(bx: &AmrexBox, ncomp: usize, opts: &WriteOptions) -> String {
    let (fmt_arr, nb) = match opts.real {
        RealKind::F64 => (IEEE_DOUBLE, 8i64),
        RealKind::F32 => (IEEE_FLOAT, 4i64),
    };
    let ord: Vec<i64> = match opts.byte_order {
        ByteOrder::Big => (1..=nb).collect(),
        ByteOrder::Little => (1..=nb).rev().collect(),
    };
    let join = |v: &[i64]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" ");
    format!("FAB (({}, ({})),({}, ({}))){bx} {ncomp}\n", fmt_arr.len(), join(&fmt_arr), ord.len(), join(&ord))
}

fn encode(out: &mut Vec<u8>, x: f64, opts: &WriteOptions) {
    match (opts.real, opts.byte_order) {
        (RealKind::F64, ByteOrder::Little) => out.extend_from_slice(&x.to_le_bytes()),
        (RealKind::F64, ByteOrder::Big) => out.extend_from_slice(&x.to_be_bytes()),
        (RealKind::F32, ByteOrder::Little) => out.extend_from_slice(&(x as f32).to_le_bytes()),
        (RealKind::F32, ByteOrder::Big) => out.extend_from_slice(&(x as f32).to_be_bytes()),
    }
}

fn write_level(h: &Hierarchy, l: usize, root: &Path, opts: &WriteOptions) -> Result<()> {
    let level_dir = root.join(format!("Level_{l}"));
    fs::create_dir(&level_dir).with_context(|| format!("cannot create {}", level_dir.display()))?;
    let boxes = &h.levels[l].boxes;
    let ncomp = h.fields.len();
    let per_file = if opts.fabs_per_file == 0 { boxes.len() } else { opts.fabs_per_file };
    let mut fods: Vec<(String, u64)> = Vec::with_capacity(boxes.len());
    let mut mins = Vec::with_capacity(boxes.len());
    let mut maxs = Vec::with_capacity(boxes.len());
    for (file_no, chunk) in boxes.chunks(per_file).enumerate() {
        let name = format!("Cell_D_{file_no:05}");
        let path = level_dir.join(&name);
        let file = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = BufWriter::new(file);
        let mut offset = 0u64;
        for (k, bx) in chunk.iter().enumerate() {
            let b = file_no * per_file + k;
            let head = fab_header_line(&AmrexBox::from_index_box(bx), ncomp, opts);
            let [nx, ny, nz] = bx.dims.map(|d| d as usize);
            let mut bytes = Vec::with_capacity(head.len() + ncomp * nx * ny * nz * opts.real.bytes());
            bytes.extend_from_slice(head.as_bytes());
            let (mut mn, mut mx) = (Vec::with_capacity(ncomp), Vec::with_capacity(ncomp));
            for f in &h.fields {
                let v = &f.levels[l][b];
                let (mut lo, mut hi) = (f64::MAX, -f64::MAX);
                for kk in 0..nz {
                    for j in 0..ny {
                        for i in 0..nx {
                            let x = v[(i * ny + j) * nz + kk] as f64;
                            encode(&mut bytes, x, opts);
                            if x < lo {
                                lo = x;
                            }
                            if x > hi {
                                hi = x;
                            }
                        }
                    }
                }
                mn.push(lo);
                mx.push(hi);
            }
            w.write_all(&bytes).with_context(|| format!("cannot write {}", path.display()))?;
            fods.push((name.clone(), offset));
            offset += bytes.len() as u64;
            mins.push(mn);
            maxs.push(mx);
        }
        w.flush().with_context(|| format!("cannot write {}", path.display()))?;
    }

    use std::fmt::Write as _;
    let n = boxes.len();
    let mut s = String::new();
    let _ = write!(s, "1\n1\n{ncomp}\n0\n({n} 0\n");
    for b in boxes {
        let _ = writeln!(s, "{}", AmrexBox::from_index_box(b));
    }
    let _ = write!(s, ")\n{n}\n");
    for (name, off) in &fods {
        let _ = writeln!(s, "FabOnDisk: {name} {off}");
    }
    s.push('\n');
    for table in [&mins, &maxs] {
        let _ = writeln!(s, "{n},{ncomp}");
        for row in table.iter() {
            for v in row {
                let _ = write!(s, "{},", fmt_sci16(*v));
            }
            s.push('\n');
        }
        s.push('\n');
    }
    write_file(&level_dir.join("Cell_H"), s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn g17_matches_printf() {
        // Reference strings from printf("%.17g") (checked with Python's % operator).
        let cases = [
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (-1.0, "-1"),
            (0.5, "0.5"),
            (0.1, "0.10000000000000001"),
            (2.0 / 3.0, "0.66666666666666663"),
            (1e-5, "1.0000000000000001e-05"),
            (1e-4, "0.0001"),
            (123456.789, "123456.789"),
            (1e17, "1e+17"),
            (1e16, "10000000000000000"),
            (6.02214076e23, "6.0221407599999999e+23"),
            (-1.5e-300, "-1.5000000000000001e-300"),
        ];
        for (x, want) in cases {
            assert_eq!(fmt_g17(x), want, "{x:e}");
        }
    }

    #[test]
    fn sci16_matches_iostream() {
        assert_eq!(fmt_sci16(1.0), "1.0000000000000000e+00");
        assert_eq!(fmt_sci16(-0.1), "-1.0000000000000001e-01");
        assert_eq!(fmt_sci16(1e-300), "1.0000000000000000e-300");
        assert_eq!(fmt_sci16(f64::MAX), "1.7976931348623157e+308");
    }

    #[test]
    fn fab_header_round_trips() {
        let bx = AmrexBox { lo: [3, -1, 0], hi: [10, 4, 7], typ: [0; 3] };
        let opts = WriteOptions::default();
        let line = fab_header_line(&bx, 2, &opts);
        assert_eq!(line, "FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((3,-1,0) (10,4,7) (0,0,0)) 2\n");
        let fh = parse_fab_header(line.trim_end()).unwrap();
        assert_eq!((fh.kind, fh.order, fh.bx, fh.ncomp), (RealKind::F64, ByteOrder::Little, bx, 2));
        let o32 = WriteOptions { real: RealKind::F32, byte_order: ByteOrder::Big, ..opts };
        let line = fab_header_line(&bx, 1, &o32);
        assert_eq!(line, "FAB ((8, (32 8 23 0 1 9 0 127)),(4, (1 2 3 4)))((3,-1,0) (10,4,7) (0,0,0)) 1\n");
        let fh = parse_fab_header(line.trim_end()).unwrap();
        assert_eq!((fh.kind, fh.order), (RealKind::F32, ByteOrder::Big));
        let e =
            parse_fab_header("FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (2 1 4 3 6 5 8 7)))((0,0,0) (1,1,1) (0,0,0)) 1")
                .err()
                .unwrap();
        assert!(e.contains("byte order"), "{e}");
    }

    /// A FAB stored with ghost cells (ngrow 1): only the valid cells are kept.
    #[test]
    fn ghost_cells_are_dropped() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("plt");
        let bx = IndexBox::new([0; 3], [2, 3, 4]);
        let vals: Vec<f32> = (0..bx.cells()).map(|i| i as f32).collect();
        let h = Hierarchy {
            domain_left: [0.0; 3],
            domain_right: [1.0; 3],
            domain_dims: bx.dims,
            length_unit: "code_length".into(),
            levels: vec![Level { ratio: 1, boxes: vec![bx] }],
            fields: vec![Field {
                info: FieldInfo { name: "a".into(), units: String::new() },
                levels: vec![vec![vals]],
            }],
            source: "amrex".into(),
        };
        write_plotfile(&h, &dir).unwrap();
        // Rewrite the FAB with one ghost cell all round, ghosts set to -1.
        let g = AmrexBox::from_index_box(&bx).grow([1; 3]);
        let opts = WriteOptions::default();
        let mut bytes = fab_header_line(&g, 1, &opts).into_bytes();
        let gd = g.dims();
        for k in g.lo[2]..=g.hi[2] {
            for j in g.lo[1]..=g.hi[1] {
                for i in g.lo[0]..=g.hi[0] {
                    let inside = [i, j, k].iter().zip(bx.dims).all(|(&c, d)| (0..d).contains(&c));
                    let v = if inside { h.fields[0].levels[0][0][bx.offset([i, j, k])] as f64 } else { -1.0 };
                    encode(&mut bytes, v, &opts);
                }
            }
        }
        assert_eq!(bytes.len() as i64 - fab_header_line(&g, 1, &opts).len() as i64, gd.iter().product::<i64>() * 8);
        fs::write(dir.join("Level_0/Cell_D_00000"), bytes).unwrap();
        let cell_h = fs::read_to_string(dir.join("Level_0/Cell_H")).unwrap();
        let mut lines: Vec<&str> = cell_h.lines().collect();
        lines[3] = "1";
        fs::write(dir.join("Level_0/Cell_H"), lines.join("\n") + "\n").unwrap();
        let back = read_plotfile(&dir, &Selection::all()).unwrap();
        assert_eq!(back, h);
    }
}
