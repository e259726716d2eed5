//! Errors that make a recording unreadable or unwritable.

use std::path::{Path, PathBuf};

/// An error that makes a recording unreadable (or unwritable). Its message is one line
/// naming the file and, where it applies, the line.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be read, written or created. The I/O error is part of the
    /// message, not a [`std::error::Error::source`] (each cause is printed once).
    #[error("{what} {}: {error}", path.display())]
    Io {
        /// What was being done ("cannot read", …).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// A file's content is not valid (bad JSON, wrong format string, bad MCAP, …).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A line of `frames.csv` is malformed.
    #[error("{} line {line}: {message}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// A writer was used wrongly (frame numbers not increasing, unknown extension, …).
    #[error("{}: {message}", path.display())]
    Write {
        /// The output.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl RecordingError {
    pub(crate) fn io(what: &'static str, path: &Path, error: std::io::Error) -> Self {
        RecordingError::Io {
            what,
            path: path.to_path_buf(),
            error,
        }
    }

    pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> Self {
        RecordingError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    pub(crate) fn write(path: &Path, message: impl Into<String>) -> Self {
        RecordingError::Write {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
