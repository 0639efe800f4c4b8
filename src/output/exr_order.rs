//! The header attributes of a written EXR file put in name order, so that
//! one scene gives the same file bytes on every run.
//!
//! The exr crate keeps custom attributes in a `HashMap` and writes them in
//! its iteration order, which is seeded per map: two runs (or two frames of
//! one run) wrote the same attributes in different orders. OpenEXR itself
//! writes a header's attributes sorted by name (its `Header` is a
//! `std::map`). Reordering the attributes inside a header keeps its length,
//! so the offset tables and pixel data after it stay where they are: the
//! header bytes are rewritten in place.

use std::fs::OpenOptions;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};

/// `0x762f3101`, little-endian: the first four bytes of every EXR file.
const MAGIC: [u8; 4] = [0x76, 0x2f, 0x31, 0x01];
/// Version-field flag of a multi-part file (several headers, then an empty one).
const MULTIPART: u32 = 0x1000;
/// The most header bytes read: far beyond any header amrcast writes (a
/// few kB), and a bound on a corrupt size field.
const MAX_HEADER_BYTES: usize = 1 << 24;

/// Rewrites the headers of the EXR file at `path` with their attributes in
/// name order (byte-wise, as OpenEXR's). The pixel data is not touched.
pub fn sort_header_attributes(path: &Path) -> Result<()> {
    let mut file = OpenOptions::new().read(true).write(true).open(path).context("reopening the EXR file")?;
    let Headers { attrs: headers, bytes: mut buf, end, .. } = read_headers(&mut file)?;
    // Only the headers are rewritten: the bytes read past them stay as they are.
    buf.truncate(end);
    let mut out = buf.clone();
    for mut attrs in headers {
        let mut at = attrs.first().map_or(0, |a| a.start);
        attrs.sort_by(|a, b| buf[a.name.clone()].cmp(&buf[b.name.clone()]));
        for a in &attrs {
            let bytes = &buf[a.start..a.end];
            out[at..at + bytes.len()].copy_from_slice(bytes);
            at += bytes.len();
        }
    }
    if out != buf {
        file.seek(SeekFrom::Start(8))?;
        file.write_all(&out).context("rewriting the EXR header")?;
        file.sync_data().ok();
    }
    Ok(())
}

/// Where the offset tables of the EXR file at `path` begin (the byte after
/// its headers), and whether it is a multi-part file.
pub(crate) fn offset_tables(path: &Path) -> Result<(u64, bool)> {
    let h = read_headers(&mut std::fs::File::open(path)?)?;
    Ok((8 + h.end as u64, h.flags & MULTIPART != 0))
}

/// An EXR file's headers as read from its start.
struct Headers {
    /// The version field's flags.
    flags: u32,
    /// Each header's attributes, as positions in `bytes`.
    attrs: Vec<Vec<Attr>>,
    /// Bytes read after the version field: the headers, and perhaps more.
    bytes: Vec<u8>,
    /// Where the headers end in `bytes`.
    end: usize,
}

/// Reads `file`'s magic number, version field and headers: grows the buffer
/// until every header parses.
fn read_headers(file: &mut impl Read) -> Result<Headers> {
    let mut head = [0u8; 8];
    file.read_exact(&mut head).context("reading the EXR version field")?;
    ensure!(head[..4] == MAGIC, "not an EXR file (magic {:02x?})", &head[..4]);
    let flags = u32::from_le_bytes([head[4], head[5], head[6], head[7]]);
    let mut bytes = Vec::new();
    let mut chunk = 1 << 16;
    loop {
        let want = bytes.len() + chunk;
        let got = file.by_ref().take(chunk as u64).read_to_end(&mut bytes)?;
        match parse_headers(&bytes, flags & MULTIPART != 0) {
            Ok((attrs, end)) => return Ok(Headers { flags, attrs, bytes, end }),
            Err(Incomplete) if got == chunk && want < MAX_HEADER_BYTES => chunk *= 2,
            Err(Incomplete) => bail!("EXR header longer than the file or than {MAX_HEADER_BYTES} bytes"),
        }
    }
}

/// One attribute's bytes in the buffer: the whole record and its name.
struct Attr {
    start: usize,
    end: usize,
    name: std::ops::Range<usize>,
}

/// The buffer ended inside a header.
struct Incomplete;

/// The attributes of each header in `buf` (the bytes after the version
/// field): one header, or for a multi-part file headers up to an empty one;
/// and where the headers end in `buf`.
fn parse_headers(buf: &[u8], multipart: bool) -> std::result::Result<(Vec<Vec<Attr>>, usize), Incomplete> {
    let mut at = 0;
    let mut headers = Vec::new();
    loop {
        let mut attrs = Vec::new();
        loop {
            let start = at;
            let name_end = at + buf.get(at..).ok_or(Incomplete)?.iter().position(|&b| b == 0).ok_or(Incomplete)?;
            if name_end == at {
                at += 1; // the header's terminating zero
                break;
            }
            let type_at = name_end + 1;
            let type_end =
                type_at + buf.get(type_at..).ok_or(Incomplete)?.iter().position(|&b| b == 0).ok_or(Incomplete)?;
            let size_at = type_end + 1;
            let size = buf.get(size_at..size_at + 4).ok_or(Incomplete)?;
            let size = i32::from_le_bytes([size[0], size[1], size[2], size[3]]);
            let end = size_at + 4 + usize::try_from(size).map_err(|_| Incomplete)?;
            if end > buf.len() {
                return Err(Incomplete);
            }
            attrs.push(Attr { start, end, name: start..name_end });
            at = end;
        }
        let empty = attrs.is_empty();
        if !(multipart && empty) {
            headers.push(attrs);
        }
        if !multipart || empty {
            return Ok((headers, at));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A header record: name, type, value.
    fn record(name: &str, ty: &str, value: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        v.extend_from_slice(name.as_bytes());
        v.push(0);
        v.extend_from_slice(ty.as_bytes());
        v.push(0);
        v.extend_from_slice(&(value.len() as i32).to_le_bytes());
        v.extend_from_slice(value);
        v
    }

    #[test]
    fn attributes_are_sorted_in_place_and_the_rest_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.exr");
        let recs = [
            record("zeta", "int", &7i32.to_le_bytes()),
            record("alpha", "string", b"xy"),
            record("mid", "float", &[0; 4]),
        ];
        let mut file = MAGIC.to_vec();
        file.extend_from_slice(&2u32.to_le_bytes());
        for r in &recs {
            file.extend_from_slice(r);
        }
        file.push(0);
        file.extend_from_slice(b"offsets and pixels");
        std::fs::write(&path, &file).unwrap();
        sort_header_attributes(&path).unwrap();
        let mut want = MAGIC.to_vec();
        want.extend_from_slice(&2u32.to_le_bytes());
        for i in [1, 2, 0] {
            want.extend_from_slice(&recs[i]);
        }
        want.push(0);
        want.extend_from_slice(b"offsets and pixels");
        assert_eq!(std::fs::read(&path).unwrap(), want);
        // A second pass changes nothing; a file cut inside its header is refused.
        sort_header_attributes(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), want);
        std::fs::write(&path, &want[..20]).unwrap();
        assert!(sort_header_attributes(&path).is_err());
    }
}
