use std::path::Path;
use std::ptr::NonNull;

use crate::error::{check, cstring, take_string, Error, Result};
use crate::ffi;
use crate::grid::FloatGrid;
use crate::meta::MetaMap;

/// How grids are compressed on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    None,
    /// zlib, plus OpenVDB's active-mask compression.
    Zip,
    /// Blosc (LZ4), plus active-mask compression: OpenVDB's default.
    #[default]
    Blosc,
}

impl Compression {
    fn flags(self) -> u32 {
        match self {
            Compression::None => ffi::AVDB_COMPRESS_NONE,
            Compression::Zip => ffi::AVDB_COMPRESS_ZIP | ffi::AVDB_COMPRESS_ACTIVE_MASK,
            Compression::Blosc => ffi::AVDB_COMPRESS_BLOSC | ffi::AVDB_COMPRESS_ACTIVE_MASK,
        }
    }
}

fn path_str(path: &Path) -> Result<std::ffi::CString> {
    let s = path.to_str().ok_or_else(|| Error::new("open file", format!("{path:?} is not UTF-8"), 1))?;
    cstring(s, "open file")
}

/// Writes `grids` and the file-level metadata to `path` in one call.
/// (Callers wanting atomic files write to a temporary path and rename.)
pub fn write_grids(
    path: impl AsRef<Path>,
    grids: &[&FloatGrid],
    meta: &MetaMap,
    compression: Compression,
) -> Result<()> {
    let path = path.as_ref();
    let c = path_str(path)?;
    let ptrs: Vec<*mut ffi::avdb_grid> = grids.iter().map(|g| g.as_ptr()).collect();
    // SAFETY: `c` is a NUL-terminated path alive for the call; `ptrs` holds `ptrs.len()` live grid handles borrowed from `grids`; `meta` is a live map.
    check(unsafe { ffi::avdb_write(c.as_ptr(), ptrs.as_ptr(), ptrs.len(), meta.as_ptr(), compression.flags()) }, || {
        format!("write {}", path.display())
    })
}

/// A `.vdb` file open for reading.
pub struct VdbFile {
    ptr: NonNull<ffi::avdb_file>,
    path: String,
}

// SAFETY: the file handle is owned by this value alone and used through `&mut self` or under a lock, never from two threads at once.
unsafe impl Send for VdbFile {}

impl Drop for VdbFile {
    fn drop(&mut self) {
        // SAFETY: the handle is owned by this value (non-null since construction) and Drop runs once, so it is freed exactly once.
        unsafe { ffi::avdb_file_close(self.ptr.as_ptr()) }
    }
}

impl VdbFile {
    /// Opens `path`. With `delayed_load`, voxel data is read from disk only
    /// when a leaf is first touched, so loading a grid to read its metadata
    /// or one box of it stays cheap.
    pub fn open(path: impl AsRef<Path>, delayed_load: bool) -> Result<Self> {
        crate::initialize();
        let path = path.as_ref();
        let c = path_str(path)?;
        // SAFETY: `c` is a NUL-terminated path alive for the call; a null result is turned into an error below.
        let p = unsafe { ffi::avdb_file_open(c.as_ptr(), delayed_load as i32) };
        NonNull::new(p)
            .map(|ptr| VdbFile { ptr, path: path.display().to_string() })
            .ok_or_else(|| Error::last(format!("open {}", path.display()), 1))
    }

    /// The OpenVDB file-format version string, e.g. "10.0/224".
    pub fn version(&self) -> String {
        // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
        take_string(unsafe { ffi::avdb_file_version(self.ptr.as_ptr()) }).unwrap_or_default()
    }

    pub fn grid_names(&self) -> Vec<String> {
        // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
        let n = unsafe { ffi::avdb_file_grid_count(self.ptr.as_ptr()) };
        // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
        (0..n).filter_map(|i| take_string(unsafe { ffi::avdb_file_grid_name(self.ptr.as_ptr(), i) })).collect()
    }

    /// The grid's value/tree type, e.g. "Tree_float_5_4_3".
    pub fn grid_type(&self, name: &str) -> Result<String> {
        let c = cstring(name, "grid type")?;
        // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
        take_string(unsafe { ffi::avdb_file_grid_type(self.ptr.as_ptr(), c.as_ptr()) })
            .ok_or_else(|| Error::last(format!("read type of grid \"{name}\" in {}", self.path), 1))
    }

    /// A copy of the file-level metadata.
    pub fn metadata(&self) -> Result<MetaMap> {
        MetaMap::from_raw(
            // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
            unsafe { ffi::avdb_file_metadata(self.ptr.as_ptr()) },
            &format!("read file metadata of {}", self.path),
        )
    }

    /// The grid's metadata and transform, without voxels.
    pub fn read_grid_metadata(&self, name: &str) -> Result<FloatGrid> {
        let c = cstring(name, "read grid")?;
        FloatGrid::from_raw(
            // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
            unsafe { ffi::avdb_file_read_grid_metadata(self.ptr.as_ptr(), c.as_ptr()) },
            &format!("read metadata of grid \"{name}\" in {}", self.path),
        )
    }

    /// The whole grid; an error if it is missing or not a FloatGrid.
    pub fn read_grid(&mut self, name: &str) -> Result<FloatGrid> {
        let c = cstring(name, "read grid")?;
        FloatGrid::from_raw(
            // SAFETY: `self.ptr` is a live file handle owned by this value; any name passed is a NUL-terminated CString alive for the call.
            unsafe { ffi::avdb_file_read_grid(self.ptr.as_ptr(), c.as_ptr()) },
            &format!("read grid \"{name}\" in {}", self.path),
        )
    }
}
