//! The framing of a `.vdb` file — the lengths and offsets its header,
//! metadata and grid records declare — checked against the file's size
//! before OpenVDB reads it. OpenVDB trusts what it reads: a file cut inside
//! its metadata made it allocate 12.7 GB (for a 200-byte file) before it
//! failed, enough to get the process killed on a loaded machine.
//!
//! Layout of file format 224 (OpenVDB 10, what `convert` writes): the magic
//! number (8 bytes), the format and library versions (3 × u32), a byte for
//! "has grid offsets", the UUID (36 characters); the file metadata (an i32
//! count, then per entry a name, a type name and a value, each a u32
//! length and its bytes); the grid count (i32), then per grid a descriptor
//! (name, type and instance-parent strings, then three i64 offsets: grid,
//! blocks and end) followed by the grid itself, up to its end offset.
//! Other versions, and files without grid offsets, are left to OpenVDB.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use anyhow::bail;

const MAGIC: i64 = 0x5644_4220;
const FORMAT: u32 = 224;
/// Bytes before the file metadata.
const HEADER: u64 = 8 + 12 + 1 + 36;

/// Refuses `path` if a length or offset it declares points past its end;
/// files it cannot judge (another format version, not an OpenVDB file at
/// all) pass, for OpenVDB to report.
pub(super) fn check(path: &Path) -> anyhow::Result<()> {
    let Ok(mut f) = File::open(path) else { return Ok(()) };
    let len = f.metadata()?.len();
    let mut head = [0u8; HEADER as usize];
    if f.read_exact(&mut head).is_err() {
        return Ok(());
    }
    let magic = i64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
    let format = u32::from_le_bytes(head[8..12].try_into().expect("4 bytes"));
    if magic != MAGIC || format != FORMAT {
        return Ok(());
    }
    let mut r = Reader { f, pos: HEADER, len, path };
    let entries = r.count("metadata entries", 12)?;
    for i in 0..entries {
        for part in ["name", "type", "value"] {
            r.skip_sized(&format!("metadata entry {i}'s {part}"))?;
        }
    }
    if head[20] == 0 {
        return Ok(());
    }
    let grids = r.count("grids", 36)?;
    for g in 0..grids {
        for part in ["name", "type", "instance parent"] {
            r.skip_sized(&format!("grid {g}'s {part}"))?;
        }
        let mut offsets = [0i64; 3];
        for o in &mut offsets {
            *o = r.i64(&format!("grid {g}'s offsets"))?;
        }
        let [grid, blocks, end] = offsets;
        if !(r.pos as i64 <= grid && grid <= blocks && blocks <= end && end as u64 <= len) {
            bail!(
                "{}: truncated or corrupt: grid {g} claims bytes {grid}..{end} (blocks at {blocks}); the file has {len}",
                path.display()
            );
        }
        r.seek(end as u64)?;
    }
    Ok(())
}

/// Reads lengths and skips what they cover, never past the end.
struct Reader<'a> {
    f: File,
    pos: u64,
    len: u64,
    path: &'a Path,
}

impl Reader<'_> {
    fn bytes<const N: usize>(&mut self, what: &str) -> anyhow::Result<[u8; N]> {
        let mut b = [0u8; N];
        if self.pos + N as u64 > self.len || self.f.read_exact(&mut b).is_err() {
            bail!("{}: truncated: the file ends (at {} bytes) inside {what}", self.path.display(), self.len);
        }
        self.pos += N as u64;
        Ok(b)
    }

    fn i64(&mut self, what: &str) -> anyhow::Result<i64> {
        Ok(i64::from_le_bytes(self.bytes(what)?))
    }

    /// A count of records at least `min_bytes` long each.
    fn count(&mut self, what: &str, min_bytes: u64) -> anyhow::Result<u64> {
        let n = i32::from_le_bytes(self.bytes(&format!("the count of {what}"))?);
        let room = (self.len - self.pos) / min_bytes;
        if n < 0 || n as u64 > room {
            bail!(
                "{}: truncated or corrupt: {n} {what} declared at byte {} but the file ends at {}",
                self.path.display(),
                self.pos - 4,
                self.len
            );
        }
        Ok(n as u64)
    }

    /// A u32 length and the bytes it covers.
    fn skip_sized(&mut self, what: &str) -> anyhow::Result<()> {
        let n = u32::from_le_bytes(self.bytes(&format!("the length of {what}"))?) as u64;
        if n > self.len - self.pos {
            bail!(
                "{}: truncated or corrupt: {what} claims {n} bytes at byte {} but the file ends at {}",
                self.path.display(),
                self.pos,
                self.len
            );
        }
        self.seek(self.pos + n)
    }

    fn seek(&mut self, to: u64) -> anyhow::Result<()> {
        self.f.seek(SeekFrom::Start(to))?;
        self.pos = to;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every cut of a real file inside its framing is refused, the whole
    /// file passes, and so does a file that is not an OpenVDB file at all.
    #[test]
    fn cuts_are_refused_and_whole_files_pass() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("g.vdb");
        let h = crate::amr::synthetic::generate("gauss:8", &crate::amr::Selection::all()).unwrap();
        super::super::write_vdb(&h, &p, &Default::default()).unwrap();
        check(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = d.path().join("cut.vdb");
        for n in (HEADER as usize + 1..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
            std::fs::write(&cut, &bytes[..n]).unwrap();
            let e = check(&cut).expect_err(&format!("cut at {n} of {} bytes passed", bytes.len()));
            assert!(format!("{e}").contains("cut.vdb: truncated"), "{e}");
        }
        std::fs::write(&cut, b"not a vdb at all, just text").unwrap();
        check(&cut).unwrap();
    }
}
