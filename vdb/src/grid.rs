use std::ptr::NonNull;

use crate::error::{check, cstring, take_string, Error, Result};
use crate::ffi;
use crate::meta::MetaMapRef;

/// Voxels per leaf edge (OpenVDB's `LeafNode<float, 3>`).
pub const LEAF_DIM: usize = 8;
/// Voxels per leaf.
pub const LEAF_VOXELS: usize = LEAF_DIM * LEAF_DIM * LEAF_DIM;

/// `openvdb::GridClass`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridClass {
    Unknown,
    LevelSet,
    FogVolume,
    Staggered,
}

/// One leaf node's data: origin (its minimum voxel), values in OpenVDB's
/// order (x slowest, z fastest) and which voxels are active.
#[derive(Debug, Clone)]
pub struct Leaf {
    pub origin: [i32; 3],
    pub values: Box<[f32; LEAF_VOXELS]>,
    pub active: Box<[u64; LEAF_VOXELS / 64]>,
}

impl Leaf {
    pub fn is_active(&self, i: usize) -> bool {
        self.active[i / 64] >> (i % 64) & 1 == 1
    }
}

/// An owned `openvdb::FloatGrid` (or, when read as metadata only, possibly
/// another grid type whose voxel calls then fail with a type error).
pub struct FloatGrid {
    ptr: NonNull<ffi::avdb_grid>,
}

// OpenVDB grids may move between threads; the `&self` methods only read
// through const accessors, which OpenVDB documents as thread-safe (delayed
// leaf loading included, which it guards with its own mutex).
// SAFETY: the grid handle is owned by this value alone and OpenVDB grids have no thread affinity, so moving it to another thread is sound.
unsafe impl Send for FloatGrid {}
// SAFETY: every `&self` method calls a const shim function that only reads the grid (OpenVDB grids are safe to read from several threads; accessors are created per call).
unsafe impl Sync for FloatGrid {}

impl Drop for FloatGrid {
    fn drop(&mut self) {
        // SAFETY: the handle is owned by this value (non-null since construction) and Drop runs once, so it is freed exactly once.
        unsafe { ffi::avdb_grid_free(self.ptr.as_ptr()) }
    }
}

impl std::fmt::Debug for FloatGrid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FloatGrid").field("name", &self.name()).finish()
    }
}

fn check_box(dims: [i32; 3], len: usize, op: &str) -> Result<()> {
    if dims.iter().any(|&d| d <= 0) {
        return Err(Error::new(op, format!("box dimensions {dims:?} must be positive"), 1));
    }
    // Checked: a wrapped product (e.g. [2^22, 2^21, 2^21] → 0 on 64 bits)
    // would pass an empty slice with a huge box to C++.
    let Some(n) = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d as usize)) else {
        return Err(Error::new(op, format!("box dimensions {dims:?} hold more values than memory can address"), 1));
    };
    if n != len {
        return Err(Error::new(op, format!("buffer holds {len} values but the box {dims:?} has {n}"), 1));
    }
    Ok(())
}

impl FloatGrid {
    /// A new empty grid whose inactive voxels read as `background`.
    pub fn new(background: f32) -> Result<Self> {
        crate::initialize();
        // SAFETY: the constructor has no preconditions; a null result is turned into an error by from_raw.
        Self::from_raw(unsafe { ffi::avdb_grid_new(background) }, "create FloatGrid")
    }

    pub(crate) fn from_raw(p: *mut ffi::avdb_grid, op: &str) -> Result<Self> {
        NonNull::new(p).map(|ptr| FloatGrid { ptr }).ok_or_else(|| Error::last(op, 1))
    }

    fn raw(&self) -> *const ffi::avdb_grid {
        self.ptr.as_ptr()
    }

    pub fn name(&self) -> String {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        take_string(unsafe { ffi::avdb_grid_name(self.raw()) }).unwrap_or_default()
    }

    pub fn set_name(&mut self, name: &str) -> Result<()> {
        let c = cstring(name, "set grid name")?;
        // SAFETY: `self.ptr` is a live handle owned by this grid; the pointer arguments address live data of the sizes the C header documents (NUL-terminated strings, 3-vectors).
        check(unsafe { ffi::avdb_grid_set_name(self.ptr.as_ptr(), c.as_ptr()) }, || "set grid name".into())
    }

    pub fn grid_class(&self) -> GridClass {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        match unsafe { ffi::avdb_grid_class(self.raw()) } as u32 {
            ffi::AVDB_CLASS_LEVEL_SET => GridClass::LevelSet,
            ffi::AVDB_CLASS_FOG_VOLUME => GridClass::FogVolume,
            ffi::AVDB_CLASS_STAGGERED => GridClass::Staggered,
            _ => GridClass::Unknown,
        }
    }

    pub fn set_grid_class(&mut self, class: GridClass) -> Result<()> {
        let c = match class {
            GridClass::Unknown => ffi::AVDB_CLASS_UNKNOWN,
            GridClass::LevelSet => ffi::AVDB_CLASS_LEVEL_SET,
            GridClass::FogVolume => ffi::AVDB_CLASS_FOG_VOLUME,
            GridClass::Staggered => ffi::AVDB_CLASS_STAGGERED,
        };
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        check(unsafe { ffi::avdb_grid_set_class(self.ptr.as_ptr(), c as i32) }, || "set grid class".into())
    }

    pub fn background(&self) -> f32 {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        unsafe { ffi::avdb_grid_background(self.raw()) }
    }

    /// Sets the linear transform `world = index * scale + translation`
    /// (per axis). OpenVDB refuses scales whose product is below ~3e-15.
    pub fn set_transform(&mut self, scale: [f64; 3], translation: [f64; 3]) -> Result<()> {
        // SAFETY: `self.ptr` is a live handle owned by this grid; the pointer arguments address live data of the sizes the C header documents (NUL-terminated strings, 3-vectors).
        check(unsafe { ffi::avdb_grid_set_transform(self.ptr.as_ptr(), scale.as_ptr(), translation.as_ptr()) }, || {
            format!("set transform (voxel size {scale:?}, origin {translation:?})")
        })
    }

    /// The transform as a 4x4 matrix in OpenVDB's row-vector convention
    /// (`world = [i j k 1] * M`, translation in the last row), and whether
    /// the transform is linear.
    pub fn transform_matrix(&self) -> Result<([[f64; 4]; 4], bool)> {
        let mut m = [0.0f64; 16];
        let mut lin = 0;
        // SAFETY: `self.raw()` is a live handle owned by this grid; the out-pointers address local arrays/values of the sizes the C header documents.
        check(unsafe { ffi::avdb_grid_transform_matrix(self.raw(), m.as_mut_ptr(), &mut lin) }, || {
            "read transform".into()
        })?;
        let mut out = [[0.0; 4]; 4];
        for (r, row) in out.iter_mut().enumerate() {
            row.copy_from_slice(&m[r * 4..r * 4 + 4]);
        }
        Ok((out, lin != 0))
    }

    pub fn voxel_size(&self) -> Result<[f64; 3]> {
        let mut v = [0.0; 3];
        // SAFETY: `self.raw()` is a live handle owned by this grid; the out-pointers address local arrays/values of the sizes the C header documents.
        check(unsafe { ffi::avdb_grid_voxel_size(self.raw(), v.as_mut_ptr()) }, || "read voxel size".into())?;
        Ok(v)
    }

    pub fn index_to_world(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
        let mut out = vec![[0.0; 3]; points.len()];
        check(
            // SAFETY: `self.raw()` is a live handle; `points` and `out` both hold `points.len()` triples, the count passed.
            unsafe {
                ffi::avdb_grid_index_to_world(self.raw(), points.as_ptr().cast(), out.as_mut_ptr().cast(), points.len())
            },
            || "index to world".into(),
        )?;
        Ok(out)
    }

    pub fn world_to_index(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>> {
        let mut out = vec![[0.0; 3]; points.len()];
        check(
            // SAFETY: `self.raw()` is a live handle; `points` and `out` both hold `points.len()` triples, the count passed.
            unsafe {
                ffi::avdb_grid_world_to_index(self.raw(), points.as_ptr().cast(), out.as_mut_ptr().cast(), points.len())
            },
            || "world to index".into(),
        )?;
        Ok(out)
    }

    /// Writes the box `[min, min + dims)` from `data` (x slowest, z fastest)
    /// and marks every voxel of the box active, whatever its value.
    pub fn copy_from_dense(&mut self, min: [i32; 3], dims: [i32; 3], data: &[f32]) -> Result<()> {
        check_box(dims, data.len(), "copy from dense")?;
        check(
            // SAFETY: `self.ptr` is a live owned handle; check_box above proved `data.len()` equals the product of the positive `dims` (without overflow), so the shim reads exactly the buffer.
            unsafe { ffi::avdb_grid_copy_from_dense(self.ptr.as_ptr(), min.as_ptr(), dims.as_ptr(), data.as_ptr()) },
            || format!("copy dense box {min:?}+{dims:?} into grid \"{}\"", self.name()),
        )
    }

    /// Reads the box `[min, min + dims)` into `out` (x slowest, z fastest);
    /// voxels outside the active set read as the background.
    pub fn copy_to_dense(&self, min: [i32; 3], dims: [i32; 3], out: &mut [f32]) -> Result<()> {
        check_box(dims, out.len(), "copy to dense")?;
        check(
            // SAFETY: `self.raw()` is a live handle; check_box above proved `out.len()` equals the product of the positive `dims` (without overflow), so the shim writes exactly the buffer.
            unsafe { ffi::avdb_grid_copy_to_dense(self.raw(), min.as_ptr(), dims.as_ptr(), out.as_mut_ptr()) },
            || format!("copy dense box {min:?}+{dims:?} out of grid \"{}\"", self.name()),
        )
    }

    /// The inclusive bounding box of the active voxels, `None` when empty.
    pub fn active_bbox(&self) -> Result<Option<([i32; 3], [i32; 3])>> {
        let (mut lo, mut hi, mut empty) = ([0i32; 3], [0i32; 3], 0);
        // SAFETY: `self.raw()` is a live handle owned by this grid; the out-pointers address local arrays/values of the sizes the C header documents.
        check(unsafe { ffi::avdb_grid_active_bbox(self.raw(), lo.as_mut_ptr(), hi.as_mut_ptr(), &mut empty) }, || {
            "active bounding box".into()
        })?;
        Ok(if empty != 0 { None } else { Some((lo, hi)) })
    }

    pub fn active_voxel_count(&self) -> u64 {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        unsafe { ffi::avdb_grid_active_voxel_count(self.raw()) }
    }

    pub fn memory_usage(&self) -> u64 {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        unsafe { ffi::avdb_grid_memory_usage(self.raw()) }
    }

    /// Minimum and maximum over the active values (OpenVDB's `tools::minMax`).
    pub fn min_max(&self) -> Result<(f32, f32)> {
        let (mut lo, mut hi) = (0.0f32, 0.0f32);
        // SAFETY: `self.raw()` is a live handle owned by this grid; the out-pointers address local arrays/values of the sizes the C header documents.
        check(unsafe { ffi::avdb_grid_eval_min_max(self.raw(), &mut lo, &mut hi) }, || "min/max".into())?;
        Ok((lo, hi))
    }

    /// Every leaf node, copied out in one call. Active tiles (regions that
    /// OpenVDB stores as one constant value) are not leaves and not included.
    pub fn leaves(&self) -> Result<Vec<Leaf>> {
        // SAFETY: `self.raw()` is a live handle owned by this grid (non-null since construction, freed only in Drop).
        let n = unsafe { ffi::avdb_grid_leaf_count(self.raw()) } as usize;
        let mut origins = vec![0i32; 3 * n];
        let mut values = vec![0.0f32; LEAF_VOXELS * n];
        let mut masks = vec![0u64; LEAF_VOXELS / 64 * n];
        check(
            // SAFETY: `self.raw()` is a live handle; the three buffers were sized above for `n` leaves (3 ints, 512 floats, 8 mask words each), as the shim writes.
            unsafe {
                ffi::avdb_grid_copy_leaves(
                    self.raw(),
                    n as u64,
                    origins.as_mut_ptr(),
                    values.as_mut_ptr(),
                    masks.as_mut_ptr(),
                )
            },
            || "copy leaves".into(),
        )?;
        Ok((0..n)
            .map(|i| Leaf {
                origin: [origins[3 * i], origins[3 * i + 1], origins[3 * i + 2]],
                values: values[i * LEAF_VOXELS..(i + 1) * LEAF_VOXELS].try_into().map(Box::new).unwrap(),
                active: masks[i * 8..(i + 1) * 8].try_into().map(Box::new).unwrap(),
            })
            .collect())
    }

    /// Samples at index-space points (voxel centres at integers): nearest
    /// voxel (`trilinear = false`) or trilinear, in parallel inside OpenVDB.
    pub fn sample_index(&self, points: &[[f64; 3]], trilinear: bool) -> Result<Vec<f32>> {
        self.sample(points, 0, trilinear)
    }

    /// Samples at world-space points.
    pub fn sample_world(&self, points: &[[f64; 3]], trilinear: bool) -> Result<Vec<f32>> {
        self.sample(points, 1, trilinear)
    }

    fn sample(&self, points: &[[f64; 3]], space: i32, trilinear: bool) -> Result<Vec<f32>> {
        let mut out = vec![0.0f32; points.len()];
        check(
            // SAFETY: `self.raw()` is a live handle; `points` holds `points.len()` triples and `out` as many floats, the count passed.
            unsafe {
                ffi::avdb_grid_sample(
                    self.raw(),
                    points.as_ptr().cast(),
                    points.len(),
                    space,
                    trilinear as i32,
                    out.as_mut_ptr(),
                )
            },
            || "sample".into(),
        )?;
        Ok(out)
    }

    /// The grid's metadata (read-only view).
    pub fn metadata(&self) -> MetaMapRef<'_> {
        // SAFETY: `self` is a live handle; the borrowed map it returns lives as long as the grid, which the returned view borrows.
        MetaMapRef::borrowed(unsafe { ffi::avdb_grid_metadata_const(self.raw()) })
    }

    /// The grid's metadata, for adding entries.
    pub fn metadata_mut(&mut self) -> crate::meta::MetaMapMut<'_> {
        // SAFETY: `self` is a live handle; the borrowed map it returns lives as long as the grid, which the returned view borrows.
        crate::meta::MetaMapMut::borrowed(unsafe { ffi::avdb_grid_metadata(self.ptr.as_ptr()) })
    }

    pub(crate) fn as_ptr(&self) -> *mut ffi::avdb_grid {
        self.ptr.as_ptr()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_box_refuses_products_that_overflow() {
        // 2^22 · 2^21 · 2^21 = 2^64: wraps to 0 with unchecked arithmetic.
        let huge = [1 << 22, 1 << 21, 1 << 21];
        let e = check_box(huge, 0, "copy").unwrap_err().to_string();
        assert!(e.contains("more values than memory can address"), "{e}");
        assert!(check_box([2, 3, 4], 24, "copy").is_ok());
        assert!(check_box([2, 3, 4], 23, "copy").is_err());
        assert!(check_box([0, 3, 4], 0, "copy").is_err());
        // Through the public API: no C++ call with an empty buffer.
        let g = FloatGrid::new(0.0).unwrap();
        assert!(g.copy_to_dense([0; 3], huge, &mut []).is_err());
    }
}
