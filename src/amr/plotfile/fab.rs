//! `Cell_H` (a level's VisMF header) and the FABs it points to.

use std::fs::{self, File};
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Component, Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use super::header::{clip, AmrexBox, Cur, HeaderLevel, Lines, PlotHeader};
use super::{ByteOrder, RealKind, IEEE_DOUBLE, IEEE_FLOAT};
use crate::amr::IndexBox;

struct FabOnDisk {
    file: PathBuf,
    offset: u64,
}

/// One level's MultiFab as its VisMF header describes it.
pub(super) struct MultiFab {
    pub(super) path: PathBuf,
    ncomp: usize,
    ngrow: [i64; 3],
    /// Boxes as written (for messages and the FAB header check).
    pub(super) raw: Vec<AmrexBox>,
    /// The same boxes in the model's convention (shifted to the domain origin).
    pub(super) boxes: Vec<IndexBox>,
    fabs: Vec<FabOnDisk>,
}

pub(super) fn read_cell_h(dir: &Path, hdr: &PlotHeader, hl: &HeaderLevel) -> Result<MultiFab> {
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
pub(super) struct FabHeader {
    pub(super) kind: RealKind,
    pub(super) order: ByteOrder,
    pub(super) bx: AmrexBox,
    pub(super) ncomp: usize,
}

pub(super) fn parse_fab_header(line: &str) -> std::result::Result<FabHeader, String> {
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
    let Some(kind) = [RealKind::F64, RealKind::F32].into_iter().find(|k| fmt_arr == k.format()) else {
        return Err(format!(
            "unsupported real format {fmt_arr:?}; expected IEEE double {IEEE_DOUBLE:?} or float {IEEE_FLOAT:?}"
        ));
    };
    let nb = kind.bytes();
    let Some(order) = [ByteOrder::Big, ByteOrder::Little].into_iter().find(|o| ord == o.order(nb)) else {
        return Err(format!(
            "unsupported byte order {ord:?} for {nb}-byte reals; expected {:?} (big endian) or {:?} (little endian)",
            ByteOrder::Big.order(nb),
            ByteOrder::Little.order(nb)
        ));
    };
    if ncomp < 0 {
        return Err(format!("negative component count {ncomp}"));
    }
    Ok(FabHeader { kind, order, bx, ncomp: ncomp as usize })
}

/// Reads components `comps` of FAB `b` into the model's layout (C order,
/// x slowest), dropping ghost cells.
pub(super) fn read_fab(mf: &MultiFab, b: usize, comps: &[usize]) -> Result<Vec<Vec<f32>>> {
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
