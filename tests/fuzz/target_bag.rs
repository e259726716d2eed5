//! Target `ros2_bag`: ordinary ROS 2 bag folders (rosbag2: `metadata.yaml` and the MCAP
//! files it lists, without the project's metadata record), read with the options of
//! `[recording]` / `process`'s flags.
//!
//! Bases: `fixtures/ros2-bag-tf` (two files, raw `sensor_msgs/msg/Image` frames, the
//! robot pose on `/tf`, read with `--tf-parent base_link --tf-child tool0`); a bag of
//! one file under `fixtures/ros2-bag`'s `metadata.yaml` (its 60 frames of 640×480 are
//! too slow to decode per case, so the file is a 30-frame 64×48 recording of the `mcap`
//! target with its `stereo-recording` record renamed, which makes it a bag: PNG
//! `CompressedImage` topics, the robot on a `PointStamped` topic); and that recording
//! split over two files (frames 0–14, 15–29) under the tf fixture's `metadata.yaml`
//! form. An `options` file (one `key = value` a line) holds the case's options.
//!
//! Mutations. `metadata.yaml`: `relative_file_paths` entries to paths out of the folder
//! (`..`, absolute, a link out of it), missing, a folder, empty, quoted, commented,
//! prefixed by the folder's name, duplicated, reordered, removed; the list in flow form,
//! unterminated, a scalar, empty; `storage_identifier` (sqlite3, empty, upper case),
//! `compression_mode` (file, FILE, message); the top mapping's key renamed or indented;
//! indentation with tabs, CRLF or lone CR line ends, a BOM, lines removed, duplicated,
//! swapped, 1 MiB long; the text cut; byte havoc. Files: one changed as the `mcap` target
//! changes its files (record structure, CDR payloads, the `/tf` messages — translations
//! NaN/inf, rotations not unit, frame ids swapped or renamed, counts lying — and havoc),
//! cut (the last or an earlier one), emptied, left out, replaced by another, an extra
//! file not listed. Options: the topics named (right, wrong, swapped, empty), the tf
//! frames (right, swapped, another child, half a pair), `rig_from_robot` (identity, a
//! rotation, a reflection, not orthonormal).
//!
//! Checks: options that do not validate give a one-line message (and the case ends);
//! `open_recording_with` gives a one-line error or reads through as for the other
//! recordings (every image decoded or a one-line issue, the frame count as announced, a
//! cut reported last); half of the opened ones through the pipeline with those options;
//! 1 in 32 through `stereoservo process` with the options as flags.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use stereoservo::recording::RecordingOptions;

use crate::Depth;
use crate::common::{
    Input, fixture, note, one_line, reach, reach_read, read_through_with, run_cli, run_pipeline_on, work_dir,
};
use crate::mutate::{Rng, havoc, odd_string};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// 1 in 5 cases is a base unchanged with its own options (the tf fixture with its tf
/// frames; the others with none): it opens, yields frames and decodes their images (the
/// fixtures' tests and the `mcap` target's bases show it): p ≥ 1/5. The pipeline runs on
/// an opened case whose digest is even (the FNV hash taken as a fair coin): 1/10.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "opened",
        p_min: 0.2,
    },
    Depth {
        name: "yielded a frame",
        p_min: 0.2,
    },
    Depth {
        name: "decoded an image",
        p_min: 0.2,
    },
    Depth {
        name: "ran the pipeline",
        p_min: 0.1,
    },
];

/// The folder a case is written to: its name is what `metadata.yaml` paths may be
/// prefixed with.
const FOLDER: &str = "bag";

struct Base {
    /// `metadata.yaml`.
    meta: String,
    /// The files, as listed.
    files: Vec<(String, Vec<u8>)>,
    /// The options it is read with.
    options: String,
}

/// A recording of the `mcap` target without its `stereo-recording` record (renamed, same
/// length, so every offset stays): a bag.
fn as_bag(mut bytes: Vec<u8>) -> Vec<u8> {
    let from = b"stereo-recording";
    let to = b"stereo-recordinX";
    let mut i = 0;
    while i + from.len() <= bytes.len() {
        if &bytes[i..i + from.len()] == from {
            bytes[i..i + from.len()].copy_from_slice(to);
            i += from.len();
        } else {
            i += 1;
        }
    }
    bytes
}

fn bases() -> &'static [Base] {
    static B: OnceLock<Vec<Base>> = OnceLock::new();
    B.get_or_init(|| {
        let tf = fixture("ros2-bag-tf");
        let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("fixture {}: {e}", p.display()));
        let tf_meta = String::from_utf8(read(tf.join("metadata.yaml"))).expect("UTF-8");
        let one_meta = String::from_utf8(read(fixture("ros2-bag").join("metadata.yaml"))).expect("UTF-8");
        let scratch = work_dir().join("bag-bases");
        std::fs::create_dir_all(&scratch).expect("scratch folder");
        let whole = as_bag(crate::target_mcap::write_frames(&scratch.join("whole.mcap"), 0, 0..30));
        let first = as_bag(crate::target_mcap::write_frames(&scratch.join("a.mcap"), 0, 0..15));
        let second = as_bag(crate::target_mcap::write_frames(&scratch.join("b.mcap"), 0, 15..30));
        let split_meta = tf_meta
            .replace("ros2-bag-tf_0.mcap", "part_0.mcap")
            .replace("ros2-bag-tf_1.mcap", "part_1.mcap");
        vec![
            Base {
                meta: tf_meta,
                files: vec![
                    ("ros2-bag-tf_0.mcap".into(), read(tf.join("ros2-bag-tf_0.mcap"))),
                    ("ros2-bag-tf_1.mcap".into(), read(tf.join("ros2-bag-tf_1.mcap"))),
                ],
                options: "tf_parent = base_link\ntf_child = tool0\n".into(),
            },
            Base {
                meta: one_meta,
                files: vec![("ros2-bag.mcap".into(), whole)],
                options: String::new(),
            },
            Base {
                meta: split_meta,
                files: vec![("part_0.mcap".into(), first), ("part_1.mcap".into(), second)],
                options: String::new(),
            },
        ]
    })
}

// ---- metadata.yaml ----------------------------------------------------------------

fn odd_path(rng: &mut Rng, files: &[String]) -> String {
    let f = files.first().cloned().unwrap_or_else(|| "x.mcap".into());
    match rng.below(18) {
        0 => format!("../{f}"),
        1 => "/etc/passwd".into(),
        2 => format!("/{f}"),
        3 => "escape.mcap".into(),
        4 => "missing.mcap".into(),
        5 => "sub".into(),
        6 => "''".into(),
        7 => format!("'{f}'"),
        8 => format!("\"{f}\""),
        9 => format!("{f} # a comment"),
        10 => format!("{FOLDER}/{f}"),
        11 => format!("./{f}"),
        12 => format!("{f}/"),
        13 => format!("sub/../{f}"),
        14 => "x".repeat(*rng.pick(&[255usize, 4096])),
        15 => format!("{f}\0"),
        16 => odd_string(rng),
        _ => format!("'{f}"),
    }
}

fn mutate_meta(rng: &mut Rng, lines: &mut Vec<String>, files: &[String]) {
    let n = lines.len();
    let find = |lines: &[String], key: &str| lines.iter().position(|l| l.trim_start().starts_with(key));
    let list = find(lines, "relative_file_paths:");
    match rng.below(14) {
        0..=2 => {
            // An entry of the list.
            if let Some(k) = list {
                let items: Vec<usize> = (k + 1..n)
                    .take_while(|&i| lines[i].trim_start().starts_with('-'))
                    .collect();
                if let Some(&i) = items.get(rng.below(items.len().max(1))) {
                    let indent = lines[i].len() - lines[i].trim_start().len();
                    lines[i] = format!("{}- {}", " ".repeat(indent), odd_path(rng, files));
                }
            }
        }
        3 => {
            if let Some(k) = list {
                let items: Vec<usize> = (k + 1..n)
                    .take_while(|&i| lines[i].trim_start().starts_with('-'))
                    .collect();
                match (rng.below(3), items.len()) {
                    (_, 0) => {}
                    (0, m) => {
                        let l = lines[items[rng.below(m)]].clone();
                        lines.insert(items[0], l);
                    }
                    (1, m) => {
                        lines.remove(items[rng.below(m)]);
                    }
                    (_, m) => lines.swap(items[0], items[m - 1]),
                }
            }
        }
        4 => {
            // The list in another form.
            if let Some(k) = list {
                let indent = lines[k].len() - lines[k].trim_start().len();
                let items: Vec<usize> = (k + 1..n)
                    .take_while(|&i| lines[i].trim_start().starts_with('-'))
                    .collect();
                let names: Vec<String> = items
                    .iter()
                    .map(|&i| lines[i].trim_start().trim_start_matches('-').trim().to_string())
                    .collect();
                for &i in items.iter().rev() {
                    lines.remove(i);
                }
                let value = match rng.below(5) {
                    0 => format!("[{}]", names.join(", ")),
                    1 => format!("[{}", names.join(", ")),
                    2 => names.first().cloned().unwrap_or_default(),
                    3 => "[]".into(),
                    _ => format!(
                        "[{}]",
                        names.iter().map(|s| format!("\"{s}\"")).collect::<Vec<_>>().join(",")
                    ),
                };
                lines[k] = format!("{}relative_file_paths: {value}", " ".repeat(indent));
            }
        }
        5 => {
            if let Some(k) = find(lines, "storage_identifier:") {
                let v = rng.pick(&["sqlite3", "''", "MCAP", "'mcap'", "mcap # x", "\"\""]);
                lines[k] = format!("  storage_identifier: {v}");
            }
        }
        6 => {
            if let Some(k) = find(lines, "compression_mode:") {
                let v = rng.pick(&["file", "FILE", "message", "'file'", "''"]);
                lines[k] = format!("  compression_mode: {v}");
            }
        }
        7 => {
            if let Some(k) = find(lines, "rosbag2_bagfile_information:") {
                lines[k] = rng
                    .pick(&[
                        " rosbag2_bagfile_information:",
                        "rosbag2_bagfile_info:",
                        "rosbag2_bagfile_information: {}",
                        "",
                    ])
                    .to_string();
            }
        }
        8 if n > 1 => {
            let i = rng.range(1, n - 1);
            lines[i] = lines[i].replacen("  ", "\t", 1);
        }
        9 if n > 0 => {
            lines.remove(rng.below(n));
        }
        10 if n > 0 => {
            let l = lines[rng.below(n)].clone();
            lines.insert(rng.below(n + 1), l);
        }
        11 if n > 1 => lines.swap(rng.below(n), rng.below(n)),
        12 => lines.insert(rng.below(n + 1), format!("  custom: {}", "y".repeat(1 << 20))),
        _ => lines.insert(rng.below(n + 1), "# a comment".into()),
    }
}

fn meta_text(rng: &mut Rng, meta: &str, files: &[String]) -> Vec<u8> {
    let mut lines: Vec<String> = meta.lines().map(str::to_string).collect();
    for _ in 0..rng.range(1, 3) {
        mutate_meta(rng, &mut lines, files);
    }
    let end = *rng.pick(&["\n", "\n", "\n", "\r\n", "\r"]);
    let mut text = lines.join(end);
    if rng.one_in(20) {
        text.insert(0, '\u{feff}');
    }
    let mut bytes = text.into_bytes();
    if rng.one_in(8) {
        bytes.truncate(rng.below(bytes.len() + 1));
    }
    if rng.one_in(8) {
        havoc(rng, &mut bytes, 3);
    }
    bytes
}

// ---- options ------------------------------------------------------------------------

fn options_text(rng: &mut Rng, base: &str) -> String {
    let mut lines: Vec<String> = base.lines().map(str::to_string).collect();
    match rng.below(8) {
        0 => lines.clear(),
        1 => lines = vec!["tf_parent = tool0".into(), "tf_child = base_link".into()],
        2 => lines = vec!["tf_parent = base_link".into(), "tf_child = elbow".into()],
        3 => lines = vec!["tf_parent = base_link".into()],
        4 => {
            let key = *rng.pick(&["left_topic", "right_topic", "robot_topic"]);
            let value = rng.pick(&[
                "/stereo_cam/left/image",
                "/stereo_cam/right/image",
                "/stereo/left/image_raw/compressed",
                "/stereo/right/image_raw/compressed",
                "/robot/end_effector",
                "/tf",
                "/missing",
                "",
            ]);
            lines.push(format!("{key} = {value}"));
        }
        5 => {
            let m = rng.pick(&[
                "1,0,0,0,1,0,0,0,1",
                "0,-1,0,0,0,-1,1,0,0",
                "1,0,0,0,1,0,0,0,-1",
                "1.01,0,0,0,1,0,0,0,1",
                "nan,0,0,0,1,0,0,0,1",
            ]);
            lines.push(format!("rig_from_robot = {m}"));
        }
        6 => lines.push(format!(
            "target_colour = {}",
            rng.pick(&["yellow", "green", "", "purple"])
        )),
        _ => {}
    }
    lines.join("\n") + "\n"
}

fn parse_options(text: &str) -> Result<RecordingOptions, String> {
    let mut o = RecordingOptions::default();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let (k, value) = line.split_once('=').ok_or("an options line without =")?;
        let value = value.trim();
        let v = Some(value.to_string());
        match k.trim() {
            "left_topic" => o.left_topic = v,
            "right_topic" => o.right_topic = v,
            "robot_topic" => o.robot_topic = v,
            "tf_parent" => o.tf_parent = v,
            "tf_child" => o.tf_child = v,
            "target_colour" => o.target_colour = v,
            "rig_from_robot" => {
                let n: Vec<f64> = value
                    .split(',')
                    .map(|x| x.trim().parse::<f64>().map_err(|e| e.to_string()))
                    .collect::<Result<_, _>>()?;
                let n: [f64; 9] = n.try_into().map_err(|_| "nine numbers")?;
                o.rig_from_robot = Some(stereoservo::recording::StatedRigFromRobot::Rotation(n));
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    Ok(o)
}

// ---- the case ---------------------------------------------------------------------------

pub fn generate(rng: &mut Rng) -> Input {
    let b = &bases()[rng.below(bases().len())];
    let names: Vec<String> = b.files.iter().map(|f| f.0.clone()).collect();
    let mut files: Vec<(String, Vec<u8>)> = b.files.clone();
    if rng.one_in(5) {
        // The control share: the base as it is, with its own options.
        files.push(("metadata.yaml".into(), b.meta.clone().into_bytes()));
        files.push(("options".into(), b.options.clone().into_bytes()));
        return Input::Files(files);
    }
    let meta = if rng.one_in(2) {
        meta_text(rng, &b.meta, &names)
    } else {
        b.meta.clone().into_bytes()
    };
    let options = if rng.one_in(4) {
        options_text(rng, &b.options)
    } else {
        b.options.clone()
    };
    if files.is_empty() || rng.one_in(2) {
        // The metadata or the options alone.
    } else {
        let n = files.len();
        let i = rng.below(n);
        match rng.below(8) {
            0..=3 => {
                let bytes = std::mem::take(&mut files[i].1);
                files[i].1 = crate::target_mcap::mutate(rng, bytes);
            }
            4 => {
                let len = files[i].1.len();
                files[i].1.truncate(rng.below(len + 1));
            }
            5 => files[i].1.clear(),
            6 => {
                if rng.one_in(2) {
                    files.remove(i);
                } else {
                    let other = files[(i + 1) % n].1.clone();
                    files[i].1 = other;
                }
            }
            _ => files.push(("extra.mcap".into(), files[i].1.clone())),
        }
    }
    files.push(("metadata.yaml".into(), meta));
    files.push(("options".into(), options.into_bytes()));
    Input::Files(files)
}

/// Writes the case's files into a clean `bag/` folder (with `sub/` and a link out of it).
fn write_case(files: &[(String, Vec<u8>)]) -> Result<PathBuf, String> {
    let dir = work_dir().join(FOLDER);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("sub")).map_err(|e| e.to_string())?;
    let _ = std::os::unix::fs::symlink("/etc/hostname", dir.join("escape.mcap"));
    for (name, bytes) in files.iter().filter(|(n, _)| n != "options") {
        let Some(file) = Path::new(name).file_name() else {
            continue;
        };
        let p = dir.join(file);
        std::fs::write(&p, bytes).map_err(|e| format!("write {}: {e}", p.display()))?;
    }
    Ok(dir)
}

/// The options as `process` flags.
fn flags(o: &RecordingOptions) -> Vec<String> {
    let mut v = Vec::new();
    let mut add = |flag: &str, value: &Option<String>| {
        if let Some(x) = value {
            v.push(format!("--{flag}={x}"));
        }
    };
    add("left-topic", &o.left_topic);
    add("right-topic", &o.right_topic);
    add("robot-topic", &o.robot_topic);
    add("tf-parent", &o.tf_parent);
    add("tf-child", &o.tf_child);
    add("target-colour", &o.target_colour);
    if let Some(m) = o.rig_from_robot {
        v.push(format!("--rig-from-robot={m}"));
    }
    v
}

pub fn execute(input: &Input) -> Result<(), String> {
    let Input::Files(files) = input else {
        return Err("a bag case is a folder".into());
    };
    let options = input.file("options").map(String::from_utf8_lossy).unwrap_or_default();
    let opts = parse_options(&options).map_err(|e| format!("the case's options file: {e}"))?;
    if let Err(e) = opts.validate() {
        note("options refused", 1);
        return one_line("RecordingOptions::validate", &e);
    }
    let dir = write_case(files)?;
    let digest = input.digest();
    let read = read_through_with(&dir, &opts)?;
    reach_read(read);
    if read.is_some() && digest.is_multiple_of(2) {
        let mut stages = stereoservo::config::AppConfig::default().stages();
        stages.recording = opts.clone();
        if run_pipeline_on(&dir, stages)? {
            reach(4);
        }
    }
    if digest % 32 == 7 {
        let mut args = vec!["process".to_string(), dir.display().to_string()];
        args.extend(flags(&opts));
        run_cli(args, Duration::from_secs(10))?;
    }
    Ok(())
}
