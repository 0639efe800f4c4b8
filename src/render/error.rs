//! The render core's error type: what a caller of the core can branch on.

/// An error of the render core.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The hierarchy has no such field loaded.
    #[error(transparent)]
    NoField(#[from] crate::amr::MissingField),
    /// Reading the input (a `.vdb`, cells of a region) failed; the source
    /// says what and where.
    #[error(transparent)]
    Read(Box<dyn std::error::Error + Send + Sync>),
    /// The camera cannot be rendered the way asked (e.g. an ODS eye in
    /// batches under a memory budget).
    #[error("{0}")]
    Unsupported(String),
}

impl Error {
    /// A read error from any error type (anyhow's included).
    pub fn read(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Error {
        Error::Read(e.into())
    }
}

/// The render core's result type.
pub type Result<T> = std::result::Result<T, Error>;
