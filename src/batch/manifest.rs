//! The manifest of a batch: one recording a line, as CSV (`name,recording,config`) or as
//! JSON lines with the same keys.
//!
//! - The format is JSON lines when the file name ends in `.jsonl` or `.ndjson`, or when
//!   its first non-blank line starts with `{`; CSV otherwise.
//! - CSV: the header must be exactly `name,recording,config` (spaces around the names
//!   are allowed); `config` may be empty. JSON lines: an object a line with `name`,
//!   `recording` and optionally `config` (a string, empty or null), nothing else.
//! - Blank lines are skipped and do not count: entry `k` is the `k`-th recording line
//!   (from 0), which is what shards select on ([`crate::batch::Shard`]).
//! - Relative paths (recording, config) are relative to the manifest's folder.
//! - A name is one safe path component: 1 to 128 characters of `A–Z a–z 0–9 . _ - +`,
//!   not starting with `.` (so neither `.`, `..` nor a hidden file); names are unique.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The longest name, in bytes.
pub const MAX_NAME_LEN: usize = 128;

/// One recording of a manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ManifestEntry {
    /// Position among the manifest's recordings, from 0.
    pub index: usize,
    /// The result folder's name under the output directory.
    pub name: String,
    /// The recording (folder or .mcap), resolved against the manifest's folder.
    pub recording: PathBuf,
    /// Its configuration file, resolved, when given.
    pub config: Option<PathBuf>,
}

/// A manifest: its entries in file order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Manifest {
    /// The file it was read from.
    pub path: PathBuf,
    /// The recordings.
    pub entries: Vec<ManifestEntry>,
}

/// A manifest that cannot be used (exit code 2). Each message names the file and, where
/// there is one, the line.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The file could not be read (the I/O error is part of the message, not a source).
    #[error("manifest {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
    },
    /// The CSV header is not `name,recording,config`.
    #[error("manifest {path}: the header must be `name,recording,config`, got `{found}`")]
    Header {
        /// The file.
        path: String,
        /// The header found.
        found: String,
    },
    /// A line is not a valid entry.
    #[error("manifest {path} line {line}: {message}")]
    Line {
        /// The file.
        path: String,
        /// The line, from 1.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The manifest has no recording.
    #[error("manifest {path}: no recording")]
    Empty {
        /// The file.
        path: String,
    },
}

/// A JSON-lines entry.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonEntry {
    name: String,
    recording: String,
    #[serde(default)]
    config: Option<String>,
}

/// Why `name` is not a safe result-folder name, or `None` when it is.
pub fn name_problem(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("the name is empty".into());
    }
    if name.len() > MAX_NAME_LEN {
        return Some(format!("the name is longer than {MAX_NAME_LEN} characters"));
    }
    if name.starts_with('.') {
        return Some(format!("the name {name:?} starts with '.'"));
    }
    let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-' | '+');
    if let Some(c) = name.chars().find(|&c| !ok(c)) {
        return Some(format!(
            "the name {name:?} has {c:?}: a name is one path component of A-Z a-z 0-9 . _ - +"
        ));
    }
    None
}

impl Manifest {
    /// Reads and checks a manifest.
    pub fn read(path: &Path) -> Result<Self, ManifestError> {
        let text = std::fs::read_to_string(path).map_err(|error| ManifestError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::parse(&text, path)
    }

    /// Parses a manifest's text; `path` names it and gives the folder relative paths are
    /// resolved against.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ManifestError> {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let first = text.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("");
        let json = matches!(ext, "jsonl" | "ndjson") || first.starts_with('{');
        let raw = if json {
            parse_json_lines(text, path)?
        } else {
            parse_csv(text, path)?
        };
        let base = path.parent().unwrap_or(Path::new(""));
        let resolve = |p: &str| {
            let p = Path::new(p);
            if p.is_absolute() { p.to_path_buf() } else { base.join(p) }
        };
        let mut seen = HashSet::new();
        let mut entries = Vec::with_capacity(raw.len());
        for (index, (line, name, recording, config)) in raw.into_iter().enumerate() {
            let bad = |message: String| ManifestError::Line {
                path: path.display().to_string(),
                line,
                message,
            };
            if let Some(problem) = name_problem(&name) {
                return Err(bad(problem));
            }
            if !seen.insert(name.clone()) {
                return Err(bad(format!("the name {name:?} is used twice")));
            }
            if recording.trim().is_empty() {
                return Err(bad(format!("{name}: the recording is empty")));
            }
            let config = config.filter(|c| !c.trim().is_empty());
            entries.push(ManifestEntry {
                index,
                name,
                recording: resolve(recording.trim()),
                config: config.map(|c| resolve(c.trim())),
            });
        }
        if entries.is_empty() {
            return Err(ManifestError::Empty {
                path: path.display().to_string(),
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            entries,
        })
    }
}

/// (line, name, recording, config) of each entry.
type RawEntry = (usize, String, String, Option<String>);

fn parse_json_lines(text: &str, path: &Path) -> Result<Vec<RawEntry>, ManifestError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let e: JsonEntry = serde_json::from_str(line).map_err(|e| ManifestError::Line {
            path: path.display().to_string(),
            line: i + 1,
            message: format!("not a {{\"name\", \"recording\", \"config\"}} object: {e}"),
        })?;
        out.push((i + 1, e.name, e.recording, e.config));
    }
    Ok(out)
}

fn parse_csv(text: &str, path: &Path) -> Result<Vec<RawEntry>, ManifestError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(false)
        .from_reader(text.as_bytes());
    // Its control characters escaped (a lone `\r`, where the CSV reader ends the header).
    let header_text = crate::recording::printable(text.lines().find(|l| !l.trim().is_empty()).unwrap_or("").trim());
    let header = reader.headers().map_err(|_| ManifestError::Header {
        path: path.display().to_string(),
        found: header_text.clone(),
    })?;
    let names: Vec<&str> = header.iter().map(str::trim).collect();
    if names != ["name", "recording", "config"] {
        return Err(ManifestError::Header {
            path: path.display().to_string(),
            found: header_text,
        });
    }
    let mut out = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| ManifestError::Line {
            path: path.display().to_string(),
            line: e.position().map_or(0, |p| p.line() as usize),
            message: format!("not three fields name,recording,config: {e}"),
        })?;
        let line = record.position().map_or(0, |p| p.line() as usize);
        if record.iter().all(|f| f.trim().is_empty()) {
            continue;
        }
        let field = |i: usize| record.get(i).unwrap_or("").trim().to_string();
        out.push((line, field(0), field(1), Some(field(2))));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, file: &str) -> Result<Manifest, ManifestError> {
        Manifest::parse(text, &Path::new("/data/sets").join(file))
    }

    #[test]
    fn csv_and_json_lines_give_the_same_entries_resolved_against_the_manifest() {
        let csv = "name,recording,config\nA,rec/a,\n\nb-2,/abs/b.mcap,cfg.toml\n";
        let jsonl = "{\"name\":\"A\",\"recording\":\"rec/a\"}\n\n{\"name\":\"b-2\",\"recording\":\"/abs/b.mcap\",\"config\":\"cfg.toml\"}\n";
        let a = parse(csv, "m.csv").unwrap();
        let b = parse(jsonl, "m.jsonl").unwrap();
        assert_eq!(a.entries, b.entries);
        assert_eq!(a.entries[0].recording, Path::new("/data/sets/rec/a"));
        assert_eq!(a.entries[0].config, None);
        assert_eq!(a.entries[1].index, 1);
        assert_eq!(a.entries[1].recording, Path::new("/abs/b.mcap"));
        assert_eq!(a.entries[1].config.as_deref(), Some(Path::new("/data/sets/cfg.toml")));
    }

    #[test]
    fn a_wrong_header_is_refused_naming_what_was_found() {
        let e = parse("name,path\nA,a\n", "m.csv").unwrap_err().to_string();
        assert!(e.contains("name,recording,config") && e.contains("name,path"), "{e}");
    }

    #[test]
    fn a_header_with_a_lone_carriage_return_is_refused_on_one_line() {
        // Found by the `manifest` fuzz target (tests/fuzz_corpus/manifest/): the CSV
        // reader ends the header at the `\r`, and the message quoted it as it was.
        let e = parse("name\r,recording,config\nA,a,\n", "m.csv")
            .unwrap_err()
            .to_string();
        assert!(!e.contains(['\n', '\r']), "{e:?}");
        assert!(e.contains("got `name\\r,recording,config`"), "{e}");
    }

    #[test]
    fn unsafe_and_duplicate_names_are_refused_with_their_line() {
        for (name, what) in [
            ("", "empty"),
            ("..", "starts with '.'"),
            (".hidden", "starts with '.'"),
            ("a/b", "'/'"),
            ("a\\b", "'\\\\'"),
            ("sp ace", "' '"),
        ] {
            let text = format!("name,recording,config\nok,r,\n\"{name}\",r,\n");
            let e = parse(&text, "m.csv").unwrap_err().to_string();
            assert!(e.contains("line 3") && e.contains(what), "{name:?}: {e}");
        }
        let e = parse("name,recording,config\nx,r1,\nx,r2,\n", "m.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("used twice"), "{e}");
        let e = parse("{\"name\":\"x\",\"recording\":\"r\",\"extra\":1}\n", "m.jsonl")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("extra"), "{e}");
    }

    #[test]
    fn an_empty_manifest_or_recording_is_refused() {
        assert!(matches!(
            parse("name,recording,config\n", "m.csv"),
            Err(ManifestError::Empty { .. })
        ));
        let e = parse("name,recording,config\nx,,\n", "m.csv").unwrap_err().to_string();
        assert!(e.contains("recording is empty"), "{e}");
    }
}
