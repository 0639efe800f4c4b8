//! The plotfile writer.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{bail, Context, Result};

use super::header::AmrexBox;
use super::{is_plotfile, ByteOrder, RealKind, PLOTFILE_VERSION};
use crate::amr::Hierarchy;

/// How [`write_plotfile_with`] lays the data out.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteOptions {
    /// The real type the FABs hold (values are converted from f32).
    pub real: RealKind,
    /// The FABs' byte order.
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

/// Removes the directory on drop (unless forgotten).
///
/// Not [`crate::atomic::TempTarget`]: that reserves and removes a file and
/// commits with one rename over the target, while a plotfile is a directory
/// that replaces an existing one by two renames (old out of the way, new
/// in, old back on failure), and its temporary names carry a per-call
/// counter besides the process id, so that two writes of one path from one
/// process never share a temporary.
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

pub(super) fn fab_header_line(bx: &AmrexBox, ncomp: usize, opts: &WriteOptions) -> String {
    let fmt_arr = opts.real.format();
    let ord = opts.byte_order.order(opts.real.bytes());
    let join = |v: &[i64]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" ");
    format!("FAB (({}, ({})),({}, ({}))){bx} {ncomp}\n", fmt_arr.len(), join(&fmt_arr), ord.len(), join(&ord))
}

pub(super) fn encode(out: &mut Vec<u8>, x: f64, opts: &WriteOptions) {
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
}
