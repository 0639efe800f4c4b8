use std::ffi::CStr;
use std::fmt;

/// A failed OpenVDB call: what amrcast asked for, and OpenVDB's own message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Error {
    /// What was being done, e.g. `read grid "density"`.
    pub op: String,
    /// The message of the C++ exception (or of the shim).
    pub message: String,
    /// The shim's status code (`AVDB_ERROR`, `AVDB_NOT_FOUND`, `AVDB_WRONG_TYPE`).
    pub code: i32,
}

pub type Result<T> = std::result::Result<T, Error>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "OpenVDB: {}: {}", self.op, self.message)
    }
}

impl std::error::Error for Error {}

impl Error {
    pub(crate) fn new(op: impl Into<String>, message: impl Into<String>, code: i32) -> Self {
        Error { op: op.into(), message: message.into(), code }
    }

    /// The error left by the last failed shim call on this thread.
    pub(crate) fn last(op: impl Into<String>, code: i32) -> Self {
        let msg = unsafe { CStr::from_ptr(crate::ffi::avdb_last_error()) };
        let msg = msg.to_string_lossy();
        let msg = if msg.is_empty() { "failed".to_string() } else { msg.into_owned() };
        Error::new(op, msg, code)
    }

    pub fn is_not_found(&self) -> bool {
        self.code == crate::ffi::AVDB_NOT_FOUND as i32
    }
}

/// Turns a shim status into a `Result`.
pub(crate) fn check(code: i32, op: impl FnOnce() -> String) -> Result<()> {
    if code == crate::ffi::AVDB_OK as i32 {
        Ok(())
    } else {
        Err(Error::last(op(), code))
    }
}

/// Takes ownership of a malloc'd C string from the shim.
pub(crate) fn take_string(p: *mut std::os::raw::c_char) -> Option<String> {
    if p.is_null() {
        return None;
    }
    let s = unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned();
    unsafe { crate::ffi::avdb_string_free(p) };
    Some(s)
}

pub(crate) fn cstring(s: &str, what: &str) -> Result<std::ffi::CString> {
    std::ffi::CString::new(s).map_err(|_| Error::new(what, format!("{s:?} contains a NUL byte"), 1))
}
