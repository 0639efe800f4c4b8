use std::marker::PhantomData;
use std::ptr::NonNull;

use crate::error::{check, cstring, take_string, Error, Result};
use crate::ffi;

/// A metadata value of one of the common OpenVDB types.
#[derive(Debug, Clone, PartialEq)]
pub enum MetaValue {
    String(String),
    Bool(bool),
    Int32(i32),
    Int64(i64),
    Float(f32),
    Double(f64),
    Vec3i([i32; 3]),
    Vec3d([f64; 3]),
    /// Another OpenVDB metadata type, by its type name (e.g. "mat4d").
    Other(String),
}

impl From<&str> for MetaValue {
    fn from(s: &str) -> Self {
        MetaValue::String(s.to_string())
    }
}
impl From<String> for MetaValue {
    fn from(s: String) -> Self {
        MetaValue::String(s)
    }
}
impl From<bool> for MetaValue {
    fn from(v: bool) -> Self {
        MetaValue::Bool(v)
    }
}
impl From<i32> for MetaValue {
    fn from(v: i32) -> Self {
        MetaValue::Int32(v)
    }
}
impl From<i64> for MetaValue {
    fn from(v: i64) -> Self {
        MetaValue::Int64(v)
    }
}
impl From<f64> for MetaValue {
    fn from(v: f64) -> Self {
        MetaValue::Double(v)
    }
}
impl From<[f64; 3]> for MetaValue {
    fn from(v: [f64; 3]) -> Self {
        MetaValue::Vec3d(v)
    }
}
impl From<[i32; 3]> for MetaValue {
    fn from(v: [i32; 3]) -> Self {
        MetaValue::Vec3i(v)
    }
}

impl MetaValue {
    pub fn as_str(&self) -> Option<&str> {
        match self {
            MetaValue::String(s) => Some(s),
            _ => None,
        }
    }
    /// Any integer type, widened.
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            MetaValue::Int32(v) => Some(v as i64),
            MetaValue::Int64(v) => Some(v),
            _ => None,
        }
    }
    /// Any floating-point type, widened.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            MetaValue::Float(v) => Some(v as f64),
            MetaValue::Double(v) => Some(v),
            _ => None,
        }
    }
}

/// An owned `openvdb::MetaMap` (file-level metadata).
pub struct MetaMap {
    ptr: NonNull<ffi::avdb_metamap>,
}

// SAFETY: the map handle is owned by this value alone; OpenVDB metadata maps have no thread affinity.
unsafe impl Send for MetaMap {}

impl Drop for MetaMap {
    fn drop(&mut self) {
        // SAFETY: the handle is owned by this value (non-null since construction) and Drop runs once, so it is freed exactly once.
        unsafe { ffi::avdb_metamap_free(self.ptr.as_ptr()) }
    }
}

impl MetaMap {
    pub fn new() -> Result<Self> {
        crate::initialize();
        // SAFETY: the constructor has no preconditions; a null result is turned into an error by from_raw.
        Self::from_raw(unsafe { ffi::avdb_metamap_new() }, "create MetaMap")
    }

    pub(crate) fn from_raw(p: *mut ffi::avdb_metamap, op: &str) -> Result<Self> {
        NonNull::new(p).map(|ptr| MetaMap { ptr }).ok_or_else(|| Error::last(op, 1))
    }

    pub(crate) fn as_ptr(&self) -> *const ffi::avdb_metamap {
        self.ptr.as_ptr()
    }

    pub fn view(&self) -> MetaMapRef<'_> {
        MetaMapRef::borrowed(self.ptr.as_ptr())
    }

    pub fn get(&self, key: &str) -> Result<Option<MetaValue>> {
        self.view().get(key)
    }

    pub fn entries(&self) -> Result<Vec<(String, MetaValue)>> {
        self.view().entries()
    }

    pub fn insert(&mut self, key: &str, value: impl Into<MetaValue>) -> Result<()> {
        insert(self.ptr.as_ptr(), key, &value.into())
    }
}

/// A read-only view of a metadata map owned by someone else (a grid, a file).
#[derive(Clone, Copy)]
pub struct MetaMapRef<'a> {
    ptr: *const ffi::avdb_metamap,
    _owner: PhantomData<&'a ()>,
}

impl<'a> MetaMapRef<'a> {
    pub(crate) fn borrowed(ptr: *const ffi::avdb_metamap) -> Self {
        MetaMapRef { ptr, _owner: PhantomData }
    }

    pub fn len(&self) -> usize {
        // SAFETY: `self.ptr` is a live map handle for the lifetime of this view; indices are below the count the shim reported.
        unsafe { ffi::avdb_meta_count(self.ptr) }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn keys(&self) -> Vec<String> {
        // SAFETY: `self.ptr` is a live map handle for the lifetime of this view; indices are below the count the shim reported.
        (0..self.len()).filter_map(|i| take_string(unsafe { ffi::avdb_meta_key(self.ptr, i) })).collect()
    }

    /// The value under `key`, `None` when absent.
    pub fn get(&self, key: &str) -> Result<Option<MetaValue>> {
        let c = cstring(key, "read metadata")?;
        let k = c.as_ptr();
        let p = self.ptr;
        let op = || format!("read metadata \"{key}\"");
        // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
        let kind = unsafe { ffi::avdb_meta_kind(p, k) } as u32;
        let v = match kind {
            ffi::AVDB_META_NONE => return Ok(None),
            ffi::AVDB_META_STRING => {
                let (mut s, mut len) = (std::ptr::null_mut(), 0usize);
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_string(p, k, &mut s, &mut len) }, op)?;
                // SAFETY: avdb_meta_get_string succeeded, so `s` points to `len` initialised bytes that stay valid until freed below.
                let bytes = unsafe { std::slice::from_raw_parts(s as *const u8, len) }.to_vec();
                // SAFETY: `s` came from avdb_meta_get_string, was copied above, is freed exactly once and not used afterwards.
                unsafe { ffi::avdb_string_free(s) };
                MetaValue::String(String::from_utf8_lossy(&bytes).into_owned())
            }
            ffi::AVDB_META_BOOL => {
                let mut v = 0;
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_bool(p, k, &mut v) }, op)?;
                MetaValue::Bool(v != 0)
            }
            ffi::AVDB_META_INT32 => {
                let mut v = 0;
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_int32(p, k, &mut v) }, op)?;
                MetaValue::Int32(v)
            }
            ffi::AVDB_META_INT64 => {
                let mut v = 0;
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_int64(p, k, &mut v) }, op)?;
                MetaValue::Int64(v)
            }
            ffi::AVDB_META_FLOAT => {
                let mut v = 0.0;
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_float(p, k, &mut v) }, op)?;
                MetaValue::Float(v)
            }
            ffi::AVDB_META_DOUBLE => {
                let mut v = 0.0;
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_double(p, k, &mut v) }, op)?;
                MetaValue::Double(v)
            }
            ffi::AVDB_META_VEC3I => {
                let mut v = [0i32; 3];
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_vec3i(p, k, v.as_mut_ptr()) }, op)?;
                MetaValue::Vec3i(v)
            }
            ffi::AVDB_META_VEC3D => {
                let mut v = [0f64; 3];
                // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
                check(unsafe { ffi::avdb_meta_get_vec3d(p, k, v.as_mut_ptr()) }, op)?;
                MetaValue::Vec3d(v)
            }
            // SAFETY: `p` is a live map handle and `k` a NUL-terminated key alive for the call; out-pointers address locals of the type the C header gives.
            _ => MetaValue::Other(take_string(unsafe { ffi::avdb_meta_type_name(p, k) }).unwrap_or_default()),
        };
        Ok(Some(v))
    }

    /// All entries, sorted by key (OpenVDB keeps them in a std::map).
    pub fn entries(&self) -> Result<Vec<(String, MetaValue)>> {
        let mut out = Vec::new();
        for k in self.keys() {
            if let Some(v) = self.get(&k)? {
                out.push((k, v));
            }
        }
        Ok(out)
    }
}

/// A writable view of a grid's metadata.
pub struct MetaMapMut<'a> {
    ptr: *mut ffi::avdb_metamap,
    _owner: PhantomData<&'a mut ()>,
}

impl<'a> MetaMapMut<'a> {
    pub(crate) fn borrowed(ptr: *mut ffi::avdb_metamap) -> Self {
        MetaMapMut { ptr, _owner: PhantomData }
    }

    pub fn view(&self) -> MetaMapRef<'_> {
        MetaMapRef::borrowed(self.ptr)
    }

    /// Inserts or replaces an entry.
    pub fn insert(&mut self, key: &str, value: impl Into<MetaValue>) -> Result<()> {
        insert(self.ptr, key, &value.into())
    }
}

fn insert(p: *mut ffi::avdb_metamap, key: &str, value: &MetaValue) -> Result<()> {
    let c = cstring(key, "write metadata")?;
    let k = c.as_ptr();
    // SAFETY: `p` is a live map handle, `k` a NUL-terminated key alive for the call, and each value pointer addresses data of the length passed (strings with their byte length, vectors of 3).
    let rc = unsafe {
        match value {
            MetaValue::String(s) => ffi::avdb_meta_set_string(p, k, s.as_ptr().cast(), s.len()),
            MetaValue::Bool(v) => ffi::avdb_meta_set_bool(p, k, *v as i32),
            MetaValue::Int32(v) => ffi::avdb_meta_set_int32(p, k, *v),
            MetaValue::Int64(v) => ffi::avdb_meta_set_int64(p, k, *v),
            MetaValue::Float(v) => ffi::avdb_meta_set_float(p, k, *v),
            MetaValue::Double(v) => ffi::avdb_meta_set_double(p, k, *v),
            MetaValue::Vec3i(v) => ffi::avdb_meta_set_vec3i(p, k, v.as_ptr()),
            MetaValue::Vec3d(v) => ffi::avdb_meta_set_vec3d(p, k, v.as_ptr()),
            MetaValue::Other(t) => {
                return Err(Error::new(format!("write metadata \"{key}\""), format!("cannot write type {t}"), 1))
            }
        }
    };
    check(rc, || format!("write metadata \"{key}\""))
}
