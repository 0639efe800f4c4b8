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
        // SAFETY: avdb_last_error returns a non-null, NUL-terminated thread-local buffer that stays valid until the next shim call on this thread; it is copied at once.
        let msg = unsafe { CStr::from_ptr(crate::ffi::avdb_last_error()) };
        let msg = tidy(msg.to_bytes());
        let msg = if msg.is_empty() { "failed".to_string() } else { msg };
        Error::new(op, msg, code)
    }

    pub fn is_not_found(&self) -> bool {
        self.code == crate::ffi::AVDB_NOT_FOUND as i32
    }
}

/// Longest exception message kept (bytes).
const MAX_MESSAGE: usize = 500;

/// OpenVDB quotes what it read in some messages (a grid type, a map name);
/// from a truncated or corrupt file that can be a gigabyte of junk, so runs
/// of whitespace and control bytes become one space and the message is cut
/// at [`MAX_MESSAGE`] bytes.
fn tidy(msg: &[u8]) -> String {
    let mut out = Vec::with_capacity(msg.len().min(MAX_MESSAGE + 3));
    for &b in msg {
        if b.is_ascii_whitespace() || b.is_ascii_control() {
            if out.last().is_some_and(|&l| l != b' ') {
                out.push(b' ');
            }
        } else {
            out.push(b);
        }
        if out.len() >= MAX_MESSAGE {
            out.extend_from_slice(b"...");
            break;
        }
    }
    String::from_utf8_lossy(&out).trim_end().to_string()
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
    // SAFETY: `p` is non-null (checked above) and a NUL-terminated string the shim allocated for us.
    let s = unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned();
    // SAFETY: `p` came from the shim, is freed exactly once, and is not used afterwards.
    unsafe { crate::ffi::avdb_string_free(p) };
    Some(s)
}

pub(crate) fn cstring(s: &str, what: &str) -> Result<std::ffi::CString> {
    std::ffi::CString::new(s).map_err(|_| Error::new(what, format!("{s:?} contains a NUL byte"), 1))
}

#[cfg(test)]
mod tests {
    #[test]
    fn junk_in_messages_is_squeezed_and_cut() {
        let mut m = b"Cannot read grid. Grid type ".to_vec();
        m.extend(std::iter::repeat_n(b' ', 1 << 20));
        m.extend_from_slice(b"is not registered.");
        assert_eq!(super::tidy(&m), "Cannot read grid. Grid type is not registered.");
        assert_eq!(super::tidy(&[b'x'; 2000]).len(), super::MAX_MESSAGE + 3);
    }
}
