//! Errors that make a recording unreadable or unwritable.

use std::path::{Path, PathBuf};

/// An error that makes a recording unreadable (or unwritable). Its message is one line
/// naming the file and, where it applies, the line.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be read, written or created. The I/O error is part of the
    /// message, not a [`std::error::Error::source`] (each cause is printed once).
    #[error("{what} {}: {error}", shown(path))]
    Io {
        /// What was being done ("cannot read", …).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// A file's content is not valid (bad JSON, wrong format string, bad MCAP, …).
    #[error("{}: {}", shown(path), printable(message))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A line of `frames.csv` is malformed.
    #[error("{} line {line}: {}", shown(path), printable(message))]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// A writer was used wrongly (frame numbers not increasing, unknown extension, …).
    #[error("{}: {message}", shown(path))]
    Write {
        /// The output.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A path as the messages show it: its control characters (a line break, a CR in a file
/// name from `metadata.yaml`, …) escaped, so that the message stays one line; any other
/// path exactly as `Path::display` shows it.
fn shown(path: &Path) -> String {
    printable(&path.display().to_string())
}

/// `text` with its control characters (line breaks, CRs, tabs, …) escaped as `\n`, `\r`,
/// …, so that a message quoting what a file holds (a topic name, a path, a header) stays
/// one line; any other text exactly as it was.
pub(crate) fn printable(text: &str) -> String {
    if !text.chars().any(char::is_control) {
        return text.to_string();
    }
    text.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_debug().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_with_line_breaks_is_shown_on_one_line() {
        // Found by the `ros2_bag` fuzz target (tests/fuzz_corpus/ros2_bag/777-2955/): a
        // `relative_file_paths` entry holding a CR gave "cannot open …" on two lines.
        let e = RecordingError::io(
            "cannot open",
            Path::new("bag/a\rb\nc.mcap"),
            std::io::Error::from(std::io::ErrorKind::NotFound),
        );
        let text = e.to_string();
        assert!(!text.contains(['\n', '\r']), "{text:?}");
        assert!(text.starts_with("cannot open bag/a\\rb\\nc.mcap: "), "{text}");
        // A message quoting a file's text (here topic names), too.
        let topics = RecordingError::invalid(Path::new("bag"), "2 robot pose topics (a\nb\r\nc, /robot): choose one");
        assert_eq!(
            topics.to_string(),
            "bag: 2 robot pose topics (a\\nb\\r\\nc, /robot): choose one"
        );
        // Any other path exactly as before.
        let plain = RecordingError::invalid(Path::new("/data/rec é/frames.csv"), "bad");
        assert_eq!(plain.to_string(), "/data/rec é/frames.csv: bad");
    }
}
