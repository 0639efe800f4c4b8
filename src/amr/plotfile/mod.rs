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

use std::fs::File;
use std::io::Read;
use std::path::Path;

use anyhow::{bail, Context, Result};
use rayon::prelude::*;

use crate::amr::{Field, FieldInfo, Hierarchy, Level, Selection};

mod fab;
mod header;
mod write;

use fab::{read_cell_h, read_fab};
use header::{looks_like_version, parse_header, HeaderDepth};
pub use write::{write_plotfile, write_plotfile_with, WriteOptions};

/// The version line AMReX's `WriteMultiLevelPlotfile` writes by default.
pub const PLOTFILE_VERSION: &str = "HyperCLaw-V1.1";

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

    /// The RealDescriptor format array a FAB header gives for this type.
    fn format(self) -> [i64; 8] {
        match self {
            RealKind::F64 => IEEE_DOUBLE,
            RealKind::F32 => IEEE_FLOAT,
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

impl ByteOrder {
    /// The RealDescriptor byte-order array a FAB header gives for
    /// `bytes`-byte reals: `(1 2 ... n)` big endian, reversed little endian.
    fn order(self, bytes: usize) -> Vec<i64> {
        let normal = 1..=bytes as i64;
        match self {
            ByteOrder::Big => normal.collect(),
            ByteOrder::Little => normal.rev().collect(),
        }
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
    let reader = PlotfileLevels::open(dir, sel)?;
    let mut h = reader.start.clone();
    for l in 0..reader.levels() {
        crate::monitor::check()?; // level by level, as long loops do
        let (level, values) = reader.level(l)?;
        h.levels.push(level);
        for (f, v) in h.fields.iter_mut().zip(values) {
            f.levels.push(v);
        }
    }
    h.validate().map_err(anyhow::Error::new).with_context(|| format!("{}: invalid AMR hierarchy", dir.display()))?;
    Ok(h)
}

/// A plotfile opened for reading level by level (each level is its own
/// `Level_L/Cell_H` and FAB files), so a converter holds one level at a
/// time ([`crate::vdbio::LevelWriter`]).
pub struct PlotfileLevels {
    dir: std::path::PathBuf,
    hdr: header::PlotHeader,
    comps: Vec<usize>,
    /// The hierarchy without levels: domain, source and the fields picked.
    pub start: Hierarchy,
}

impl PlotfileLevels {
    /// Parses `dir`'s Header (up to `sel`'s finest level) and picks the
    /// fields of `sel`.
    pub fn open(dir: &Path, sel: &Selection) -> Result<PlotfileLevels> {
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
        let fields = wanted
            .iter()
            .map(|name| Field { info: FieldInfo { name: name.clone(), units: String::new() }, levels: Vec::new() })
            .collect();
        let start = Hierarchy {
            domain_left: hdr.prob_lo,
            domain_right: hdr.prob_hi,
            domain_dims: hdr.domain_dims,
            length_unit: "code_length".into(),
            levels: Vec::new(),
            fields,
            source: "amrex".into(),
        };
        Ok(PlotfileLevels { dir: dir.to_path_buf(), hdr, comps, start })
    }

    /// How many levels the selection reads.
    pub fn levels(&self) -> usize {
        self.hdr.levels.len()
    }

    /// Level `l`: its refinement ratio and boxes and, per field, the values
    /// of each box (x slowest). The Header's grid extents are checked
    /// against Cell_H's boxes and the level's memory before it is read.
    pub fn level(&self, l: usize) -> Result<(Level, Vec<Vec<Vec<f32>>>)> {
        let (dir, hdr, comps) = (&self.dir, &self.hdr, &self.comps);
        let hl = &hdr.levels[l];
        let l = hl.level;
        let mf = read_cell_h(dir, hdr, hl)?;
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
            (0..mf.boxes.len()).into_par_iter().map(|b| read_fab(&mf, b, comps)).collect::<Result<_>>()?
        };
        let mut values: Vec<Vec<Vec<f32>>> = vec![Vec::with_capacity(mf.boxes.len()); comps.len()];
        for per_box in data {
            for (f, v) in values.iter_mut().zip(per_box) {
                f.push(v);
            }
        }
        Ok((Level { ratio: hdr.ratios[l], boxes: mf.boxes }, values))
    }
}

#[cfg(test)]
mod tests {
    use std::fs;

    use super::fab::parse_fab_header;
    use super::header::AmrexBox;
    use super::write::{encode, fab_header_line};
    use super::*;
    use crate::amr::IndexBox;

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
