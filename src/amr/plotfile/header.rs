//! The plotfile `Header`: its parser and AMReX's box notation.

use std::fmt;
use std::fs;
use std::path::{Component, Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use super::PLOTFILE_VERSION;
use crate::amr::IndexBox;

/// Largest box corner coordinate accepted (AMReX's own are 32-bit).
const MAX_COORD: i64 = 1 << 48;

/// A box as AMReX writes it: inclusive corners and an index type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct AmrexBox {
    pub(super) lo: [i64; 3],
    pub(super) hi: [i64; 3],
    pub(super) typ: [i64; 3],
}

impl AmrexBox {
    pub(super) fn dims(&self) -> [i64; 3] {
        [0, 1, 2].map(|a| self.hi[a] - self.lo[a] + 1)
    }

    pub(super) fn grow(&self, g: [i64; 3]) -> AmrexBox {
        AmrexBox { lo: [0, 1, 2].map(|a| self.lo[a] - g[a]), hi: [0, 1, 2].map(|a| self.hi[a] + g[a]), typ: self.typ }
    }

    pub(super) fn from_index_box(b: &IndexBox) -> AmrexBox {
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
pub(super) struct PhysGrid {
    pub(super) lo: [f64; 3],
    pub(super) hi: [f64; 3],
    pub(super) line: usize,
}

pub(super) struct HeaderLevel {
    pub(super) level: usize,
    /// Line of `lev ngrids time`.
    pub(super) line: usize,
    pub(super) grids: Vec<PhysGrid>,
    /// The MultiFab path relative to the plotfile, e.g. `Level_1/Cell`.
    pub(super) mf_path: String,
}

pub(super) struct PlotHeader {
    pub(super) path: PathBuf,
    pub(super) names: Vec<String>,
    pub(super) prob_lo: [f64; 3],
    pub(super) prob_hi: [f64; 3],
    pub(super) domain_dims: [i64; 3],
    /// Each level's domain box as written (its `lo` may be non-zero).
    pub(super) domains: Vec<AmrexBox>,
    /// Ratio to the next coarser level (1 for level 0).
    pub(super) ratios: Vec<i64>,
    pub(super) levels: Vec<HeaderLevel>,
}

impl PlotHeader {
    pub(super) fn cell_size(&self, l: usize) -> [f64; 3] {
        let d = self.domains[l].dims();
        [0, 1, 2].map(|a| (self.prob_hi[a] - self.prob_lo[a]) / d[a] as f64)
    }
}

pub(super) enum HeaderDepth {
    /// Only the variable names.
    Names,
    /// Everything up to the given level (all levels for `None`).
    Levels(Option<usize>),
}

pub(super) struct Lines<'a> {
    path: &'a Path,
    lines: Vec<&'a str>,
    next: usize,
}

impl<'a> Lines<'a> {
    pub(super) fn new(path: &'a Path, text: &'a str) -> Self {
        Lines { path, lines: text.lines().collect(), next: 0 }
    }

    /// The next line and its 1-based number.
    pub(super) fn next(&mut self, what: &str) -> Result<(usize, &'a str)> {
        let n = self.next;
        match self.lines.get(n) {
            Some(l) => {
                self.next += 1;
                Ok((n + 1, l))
            }
            None => bail!("{}: line {}: the file ends here; expected {what}", self.path.display(), n + 1),
        }
    }

    pub(super) fn err(&self, line: usize, msg: impl fmt::Display) -> anyhow::Error {
        anyhow!("{}: line {line}: {msg}", self.path.display())
    }

    pub(super) fn int<T: std::str::FromStr>(&mut self, what: &str) -> Result<(usize, T)> {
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

pub(super) fn looks_like_version(line: &str) -> bool {
    let l = line.trim();
    !l.is_empty()
        && l.len() <= 64
        && l.bytes().all(|b| b.is_ascii_graphic())
        && l.find("-V").is_some_and(|i| l[i + 2..].starts_with(|c: char| c.is_ascii_digit()))
}

/// A line cut for quoting in an error message.
pub(super) fn clip(s: &str) -> String {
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

pub(super) fn parse_header(dir: &Path, depth: HeaderDepth) -> Result<PlotHeader> {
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
pub(super) struct Cur<'a> {
    s: &'a [u8],
    i: usize,
}

impl<'a> Cur<'a> {
    pub(super) fn new(s: &'a str) -> Self {
        Cur { s: s.as_bytes(), i: 0 }
    }

    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    pub(super) fn at_end(&mut self) -> bool {
        self.ws();
        self.i >= self.s.len()
    }

    pub(super) fn found(&self) -> String {
        match self.s.get(self.i) {
            None => "the end of the line".into(),
            Some(_) => {
                let rest = String::from_utf8_lossy(&self.s[self.i..]);
                format!("{:?}", clip(&rest))
            }
        }
    }

    pub(super) fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at column {}, found {}", c as char, self.i + 1, self.found()))
        }
    }

    pub(super) fn int(&mut self) -> std::result::Result<i64, String> {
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
    pub(super) fn intvect(&mut self) -> std::result::Result<[i64; 3], String> {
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
    pub(super) fn amrex_box(&mut self) -> std::result::Result<AmrexBox, String> {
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
    pub(super) fn desc_array(&mut self) -> std::result::Result<Vec<i64>, String> {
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
