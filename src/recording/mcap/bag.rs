//! A rosbag2 folder (what `ros2 bag record` writes): `metadata.yaml` and the storage
//! files it lists, read here as one MCAP recording over several files.
//!
//! Only what is needed is read from `metadata.yaml`, by a small line reader rather than a
//! YAML parser: `rosbag2_bagfile_information.storage_identifier` (must be `mcap` when it is
//! given), `compression_mode` (file compression is refused: decompress with `ros2 bag
//! convert` first) and `relative_file_paths` (a block list `- a.mcap` or a flow list
//! `[a.mcap, b.mcap]`, quotes allowed), in order. A path that leaves the folder (absolute,
//! `..`, or a link out of it) is refused.

use std::path::{Component, Path, PathBuf};

use crate::recording::RecordingError;

/// The metadata file of a rosbag2 folder.
pub(crate) const BAG_METADATA: &str = "metadata.yaml";

/// The largest `metadata.yaml` read (a bag of thousands of files is still far below).
const MAX_METADATA_BYTES: u64 = 16 << 20;

/// Whether `dir` is a rosbag2 folder (it has a `metadata.yaml`).
pub(crate) fn is_bag_dir(dir: &Path) -> bool {
    dir.join(BAG_METADATA).is_file()
}

/// The storage files of the rosbag2 folder `dir`, in the order `metadata.yaml` lists them,
/// each checked to be a file inside the folder.
pub(crate) fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, RecordingError> {
    let meta_path = dir.join(BAG_METADATA);
    let len = std::fs::metadata(&meta_path)
        .map_err(|e| RecordingError::io("cannot read", &meta_path, e))?
        .len();
    if len > MAX_METADATA_BYTES {
        return Err(RecordingError::invalid(
            &meta_path,
            format!("{len} bytes: larger than the {MAX_METADATA_BYTES} a metadata.yaml may have"),
        ));
    }
    let bytes = std::fs::read(&meta_path).map_err(|e| RecordingError::io("cannot read", &meta_path, e))?;
    let text = String::from_utf8_lossy(&bytes);
    let info = parse_metadata(&text).map_err(|m| RecordingError::invalid(&meta_path, m))?;
    if let Some(storage) = info.storage.as_deref().filter(|s| !s.is_empty() && *s != "mcap") {
        return Err(RecordingError::invalid(
            &meta_path,
            format!("storage_identifier is {storage:?}: only mcap bags are read (convert with `ros2 bag convert`)"),
        ));
    }
    if let Some(mode) = info
        .compression_mode
        .as_deref()
        .filter(|m| m.eq_ignore_ascii_case("file"))
    {
        return Err(RecordingError::invalid(
            &meta_path,
            format!(
                "compression_mode is {mode:?}: compressed bag files are not read (decompress with `ros2 bag convert`)"
            ),
        ));
    }
    if info.files.is_empty() {
        return Err(RecordingError::invalid(
            &meta_path,
            "rosbag2_bagfile_information.relative_file_paths lists no file",
        ));
    }
    let root = std::fs::canonicalize(dir).map_err(|e| RecordingError::io("cannot open", dir, e))?;
    info.files.iter().map(|f| inside(&root, dir, f, &meta_path)).collect()
}

/// `rel` resolved inside the (canonical) folder `root`, or why not.
fn inside(root: &Path, dir: &Path, rel: &str, meta_path: &Path) -> Result<PathBuf, RecordingError> {
    let p = Path::new(rel);
    let refuse =
        |why: &str| RecordingError::invalid(meta_path, format!("relative_file_paths entry {rel:?} {why}: refused"));
    if rel.is_empty()
        || !p
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(refuse("leaves the bag folder"));
    }
    // rosbag2 writes the paths either bare or prefixed by the folder's own name.
    let joined = root.join(p);
    let candidate = match (joined.exists(), dir.file_name(), p.components().next()) {
        (false, Some(name), Some(Component::Normal(first))) if first == name => {
            root.join(p.strip_prefix(first).unwrap_or(p))
        }
        _ => joined,
    };
    let canon = std::fs::canonicalize(&candidate).map_err(|e| RecordingError::io("cannot open", &candidate, e))?;
    if !canon.starts_with(root) {
        return Err(refuse("leaves the bag folder (through a link)"));
    }
    if !canon.is_file() {
        return Err(refuse("is not a file"));
    }
    Ok(canon)
}

/// What is read of `metadata.yaml`.
#[derive(Debug, Default, PartialEq)]
struct BagInfo {
    storage: Option<String>,
    compression_mode: Option<String>,
    files: Vec<String>,
}

/// A YAML scalar without its quotes.
fn scalar(text: &str) -> String {
    let t = text.trim();
    let unquoted = t
        .strip_prefix('\'')
        .and_then(|s| s.strip_suffix('\''))
        .or_else(|| t.strip_prefix('"').and_then(|s| s.strip_suffix('"')));
    match unquoted {
        Some(s) => s.to_string(),
        // A comment after a plain scalar.
        None => t.split(" #").next().unwrap_or("").trim().to_string(),
    }
}

/// Reads the keys of `rosbag2_bagfile_information` this reader needs.
fn parse_metadata(text: &str) -> Result<BagInfo, String> {
    let lines: Vec<&str> = text.lines().collect();
    let top = lines
        .iter()
        .position(|l| l.trim_end() == "rosbag2_bagfile_information:")
        .ok_or("no rosbag2_bagfile_information mapping: not a rosbag2 metadata.yaml")?;
    let indent_of = |l: &str| l.len() - l.trim_start().len();
    let mut info = BagInfo::default();
    let mut key_indent = None;
    let mut k = top + 1;
    while k < lines.len() {
        let line = lines[k];
        k += 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let indent = indent_of(line);
        if indent == 0 {
            break; // the end of the mapping
        }
        let ki = *key_indent.get_or_insert(indent);
        if indent != ki {
            continue; // inside some other key's value
        }
        let Some((key, value)) = t.split_once(':') else {
            continue;
        };
        match key.trim() {
            "storage_identifier" => info.storage = Some(scalar(value)),
            "compression_mode" => info.compression_mode = Some(scalar(value)),
            "relative_file_paths" => {
                let v = value.trim();
                if let Some(flow) = v.strip_prefix('[') {
                    let body = flow
                        .strip_suffix(']')
                        .ok_or("relative_file_paths: a flow list must end on its line with ]")?;
                    info.files = body.split(',').map(scalar).filter(|s| !s.is_empty()).collect();
                } else if !v.is_empty() {
                    return Err(format!("relative_file_paths: expected a list, found {v:?}"));
                } else {
                    while k < lines.len() {
                        let item = lines[k].trim();
                        if item.is_empty() {
                            k += 1;
                            continue;
                        }
                        match item.strip_prefix("- ").or_else(|| (item == "-").then_some("")) {
                            Some(entry) if indent_of(lines[k]) >= ki => {
                                info.files.push(scalar(entry));
                                k += 1;
                            }
                            _ => break,
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok(info)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROSBAGS: &str = "rosbag2_bagfile_information:\n  compression_format: ''\n  compression_mode: ''\n  custom_data: null\n  files:\n  - duration:\n      nanoseconds: 0\n    path: b_0.mcap\n  relative_file_paths:\n  - b_0.mcap\n  - 'b_1.mcap'\n  storage_identifier: mcap\n  topics_with_message_count:\n  - message_count: 1\n    topic_metadata:\n      name: /x\n  version: 9\n";

    #[test]
    fn the_file_list_storage_and_compression_are_read_in_order() {
        let info = parse_metadata(ROSBAGS).unwrap();
        assert_eq!(info.files, ["b_0.mcap", "b_1.mcap"]);
        assert_eq!(info.storage.as_deref(), Some("mcap"));
        assert_eq!(info.compression_mode.as_deref(), Some(""));
        let flow =
            "rosbag2_bagfile_information:\n  relative_file_paths: [a.mcap, \"b.mcap\"]\n  storage_identifier: mcap\n";
        assert_eq!(parse_metadata(flow).unwrap().files, ["a.mcap", "b.mcap"]);
        // ros2 bag's own indentation: the list items indented under the key.
        let ros2 = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n    - rosbag2_2024_0.mcap\n  duration:\n    nanoseconds: 1\n";
        assert_eq!(parse_metadata(ros2).unwrap().files, ["rosbag2_2024_0.mcap"]);
        assert!(parse_metadata("hello: world\n").is_err());
        assert!(parse_metadata("rosbag2_bagfile_information:\n  relative_file_paths: [a.mcap\n").is_err());
    }

    #[test]
    fn a_path_leaving_the_folder_or_another_storage_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bag");
        std::fs::create_dir(&dir).unwrap();
        std::fs::write(tmp.path().join("outside.mcap"), b"x").unwrap();
        std::fs::write(dir.join("in.mcap"), b"x").unwrap();
        for (list, why) in [
            ("[../outside.mcap]", "leaves the bag folder"),
            ("[/etc/passwd]", "leaves the bag folder"),
            ("[]", "lists no file"),
        ] {
            let text = format!("rosbag2_bagfile_information:\n  relative_file_paths: {list}\n");
            std::fs::write(dir.join(BAG_METADATA), text).unwrap();
            let e = bag_files(&dir).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains("metadata.yaml"), "{list}: {e}");
        }
        let sqlite = "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n  relative_file_paths: [in.mcap]\n";
        std::fs::write(dir.join(BAG_METADATA), sqlite).unwrap();
        assert!(bag_files(&dir).unwrap_err().to_string().contains("sqlite3"));
        let ok = "rosbag2_bagfile_information:\n  relative_file_paths:\n  - bag/in.mcap\n";
        std::fs::write(dir.join(BAG_METADATA), ok).unwrap();
        let files = bag_files(&dir).unwrap();
        assert_eq!(files.len(), 1);
        assert!(files[0].ends_with("in.mcap"));
    }
}
