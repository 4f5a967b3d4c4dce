//! Typed errors of the core. Each kind maps to one Python exception class in
//! the binding (`InputError` extends `ValueError`, `Cancelled`, ...), and to
//! a distinct exit status in the CLI.

use thiserror::Error;

/// Every error the core returns. Messages say what is wrong and how to fix it.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// The caller's data is unusable (NaN, out-of-range index, empty or
    /// mismatched arrays, ...). Raised before any work starts.
    #[error("{0}")]
    Input(String),
    /// A file could not be read or written.
    #[error("{0}")]
    Io(String),
    /// A file was read but its content is malformed (truncated glTF, bad PNG).
    #[error("{0}")]
    Format(String),
    /// The job's cancel flag was raised; partial results were discarded.
    #[error("cancelled")]
    Cancelled,
    /// An optimisation or solve failed numerically (diverged, singular system).
    #[error("{0}")]
    Numerical(String),
    /// A pretrained-network provider failed or returned malformed data.
    #[error("{0}")]
    Provider(String),
}

/// Shorthand used across the crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Builds an [`Error::Input`] from anything displayable.
    pub fn input(msg: impl Into<String>) -> Self {
        Error::Input(msg.into())
    }
    /// Builds an [`Error::Format`] from anything displayable.
    pub fn format(msg: impl Into<String>) -> Self {
        Error::Format(msg.into())
    }
    /// Builds an [`Error::Io`] naming the path that failed.
    pub fn io(path: &std::path::Path, err: impl std::fmt::Display) -> Self {
        Error::Io(format!("{}: {err}", path.display()))
    }
    /// Builds an [`Error::Numerical`].
    pub fn numerical(msg: impl Into<String>) -> Self {
        Error::Numerical(msg.into())
    }
}
