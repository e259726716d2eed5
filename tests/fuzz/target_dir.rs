//! Target `recording_dir`: the text files of a directory recording — `frames.csv`,
//! `recording.json` and sometimes `truth.json` — beside the images of `fixtures/paper`
//! (copied once per process, with a few odd files: empty, text, a directory, a JPEG, a
//! PNG of another size, one over the size limit, a sparse file over 256 MiB, a symlink
//! out of the folder).
//!
//! frames.csv: a window of the fixture's rows, then cells set to NaN/inf/huge/negative
//! numbers, empty, very long, quoted, multi-line; image paths with `..`, absolute, with
//! NUL, backslashes, to the odd files; rows swapped, duplicated, removed, reversed,
//! repeated; cells added or removed; the header's columns renamed, reordered, dropped;
//! CRLF line ends, a BOM; then sometimes byte-level havoc. recording.json: fps 0, 1e-300,
//! 1e308, 1000.0000001, wrong types; image sizes 0, huge, negative, fractional, strings;
//! format wrong or missing; rig_from_robot not a rotation, the wrong shape, a
//! reflection; markers of the wrong type; keys removed or unknown; deep nesting; text
//! cut or flipped. truth.json: value or byte mutations.
//!
//! Checks: `open_recording` gives a one-line error or reads through (every frame's
//! images decoded with the recording's limits or skipped with a one-line issue); in
//! some cases the pipeline runs on it (clean error, or a summary with one-line skip
//! reasons and commands within the clamp), in a few the command line (`process`: exit 0,
//! or 2 with one line).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use serde_json::{Value, json};
use stereoservo::codec::encode_jpeg;

use crate::Depth;
use crate::common::{Input, fixture, reach, reach_read, read_through_with, run_cli, run_pipeline_on, work_dir};
use crate::mutate::{NUMBER_TEXTS, Rng, havoc, interesting_f64, odd_string};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// `generate` draws `focus` in 0..20. Focus 17..19 (p = 3/20) leaves `frames.csv` a window
/// of 1, 5, 12 or 20 unchanged fixture rows and `recording.json` the fixture's; only
/// `truth.json` is damaged, which the contract makes a note ("processed without ground
/// truth"), not a refusal: such a case opens, yields its frames and decodes their images
/// (fixture images, fixture size).
/// Focus 0..7 (p = 8/20) keeps `recording.json` and mutates `frames.csv` with k = 1..4
/// changes (uniform). A change keeps the file openable when it is a "readable" one (p =
/// 1/2: rows stay rows of seven cells) or one of `mutate_rows`' 12 kinds that keep the
/// cell count and the header (clear, swap, duplicate, remove, reverse, frame numbers and
/// times: 6 of 12; a new cell value: 4 of 12, counted as not safe): p ≥ 1/2 + 1/2 · 6/12 =
/// 3/4, so E[(3/4)^k] = (0.75 + 0.5625 + 0.4219 + 0.3164) / 4 = 0.5127. Times no byte
/// havoc (4/5) and no BOM (19/20): 0.4 · 0.5127 · 0.8 · 0.95 = 0.1559. The contract makes
/// every other bad row a skipped frame, not a refusal.
/// - opened: 0.15, plus 0.1559 · 8/9 (a window of at least one row; a header alone is not
///   counted) = 0.1386: 0.2886, taken as 0.28;
/// - yielded a frame: focus 17..19 (0.15), plus focus 0..7 with a window of ≥ 5 rows
///   (5 of the 9 counts; `start` ≤ 115 of the 120 rows: 115/120), whose ≤ 4 changes leave
///   a numbered row: 0.1559 · 5/9 · 115/120 = 0.083; 0.233, taken as 0.23;
/// - decoded an image: focus 17..19 alone, 0.15;
/// - ran the pipeline: those, when the input's digest is even (the FNV hash taken as a
///   fair coin) and they have ≤ 24 frames (all of them: 1 to 20): 0.075.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "opened",
        p_min: 0.28,
    },
    Depth {
        name: "yielded a frame",
        p_min: 0.23,
    },
    Depth {
        name: "decoded an image",
        p_min: 0.15,
    },
    Depth {
        name: "ran the pipeline",
        p_min: 0.075,
    },
];

const HEADER: [&str; 7] = [
    "frame",
    "t_s",
    "left",
    "right",
    "robot_x_mm",
    "robot_y_mm",
    "robot_z_mm",
];

struct Base {
    rows: Vec<Vec<String>>,
    json: Value,
    truth: Vec<u8>,
    dir: PathBuf,
}

fn base() -> &'static Base {
    static B: OnceLock<Base> = OnceLock::new();
    B.get_or_init(|| {
        let src = fixture("paper");
        let csv = std::fs::read_to_string(src.join("frames.csv")).expect("fixture frames.csv");
        let rows: Vec<Vec<String>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect();
        let json: Value =
            serde_json::from_str(&std::fs::read_to_string(src.join("recording.json")).expect("fixture json"))
                .expect("fixture json parses");
        let truth = std::fs::read(src.join("truth.json")).expect("fixture truth");
        let dir = work_dir().join("rec");
        for side in ["left", "right"] {
            std::fs::create_dir_all(dir.join(side)).expect("work folder");
            for row in &rows {
                let rel = &row[if side == "left" { 2 } else { 3 }];
                std::fs::copy(src.join(rel), dir.join(rel)).expect("copy a fixture image");
            }
        }
        let odd = dir.join("left");
        let png0 = std::fs::read(odd.join("000000.png")).expect("image");
        let img = image::load_from_memory(&png0).expect("decodes").into_rgb8();
        std::fs::write(odd.join("as.jpg"), encode_jpeg(&img, 90).expect("jpeg")).expect("write");
        std::fs::write(odd.join("empty.png"), b"").expect("write");
        std::fs::write(odd.join("text.png"), b"not an image\n").expect("write");
        std::fs::create_dir_all(odd.join("dir.png")).expect("mkdir");
        let small = image::imageops::resize(&img, 64, 48, image::imageops::FilterType::Nearest);
        std::fs::write(
            odd.join("small.png"),
            stereoservo::codec::encode_png(&small).expect("png"),
        )
        .expect("write");
        let wide = image::RgbImage::new(8193, 1);
        std::fs::write(
            odd.join("wide.png"),
            stereoservo::codec::encode_png(&wide).expect("png"),
        )
        .expect("write");
        let sparse = std::fs::File::create(odd.join("sparse.png")).expect("create");
        sparse.set_len(300 << 20).expect("sparse file");
        let _ = std::os::unix::fs::symlink("/etc/hostname", odd.join("escape.png"));
        Base { rows, json, truth, dir }
    })
}

const PATHS: &[&str] = &[
    "../outside.png",
    "left/../left/000000.png",
    "left/../../etc/passwd",
    "/etc/passwd",
    "\\\\server\\share\\x.png",
    "C:\\x.png",
    "./left/000001.png",
    "left//000002.png",
    "left/000000.png\0",
    "left\\000000.png",
    "left",
    "left/",
    "",
    " ",
    "left/as.jpg",
    "left/empty.png",
    "left/text.png",
    "left/dir.png",
    "left/small.png",
    "left/wide.png",
    "left/sparse.png",
    "left/escape.png",
    "left/missing.png",
    "right/000000.png",
];

fn cell_value(rng: &mut Rng, col: usize) -> String {
    match (col, rng.below(4)) {
        (2 | 3, 0 | 1) => rng.pick(PATHS).to_string(),
        (2 | 3, 2) => format!("left/{}", "a".repeat(*rng.pick(&[255usize, 4096, 70_000]))),
        (_, 0) if rng.one_in(3) => format!("\"{}\nnext line\"", rng.pick(NUMBER_TEXTS)),
        (_, 0) => odd_string(rng),
        (_, 1) => format!("{}", interesting_f64(rng)),
        _ => rng.pick(NUMBER_TEXTS).to_string(),
    }
}

/// A change that keeps the file readable: extreme but finite robot readings, paths to
/// odd files, empty robot cells, equal times, gaps in the frame numbers.
fn mutate_rows_readable(rng: &mut Rng, rows: &mut [Vec<String>]) {
    let n = rows.len();
    if n == 0 {
        return;
    }
    let r = rng.below(n);
    let set = |row: &mut Vec<String>, c: usize, v: String| {
        if let Some(cell) = row.get_mut(c) {
            *cell = v;
        }
    };
    match rng.below(5) {
        0 => {
            let c = rng.range(4, 6);
            let v = rng.pick(&["1e300", "-1e300", "1e-300", "0", "1e15", "-0", "1.7976931348623157e308"]);
            set(&mut rows[r], c, v.to_string());
        }
        1 => {
            let c = rng.range(2, 3);
            let v = rng.pick(PATHS).to_string();
            set(&mut rows[r], c, v);
        }
        2 => {
            let c = rng.range(4, 6);
            set(&mut rows[r], c, String::new());
        }
        3 => {
            for row in rows[r..].iter_mut() {
                set(row, 1, "1e308".into());
            }
        }
        _ => {
            let base: u64 = *rng.pick(&[1u64 << 40, u64::MAX - 200, 1 << 63]);
            for (k, row) in rows[r..].iter_mut().enumerate() {
                set(row, 0, base.wrapping_add(k as u64).to_string());
            }
        }
    }
}

fn mutate_rows(rng: &mut Rng, header: &mut Vec<String>, rows: &mut Vec<Vec<String>>) {
    let n = rows.len();
    match rng.below(12) {
        0..=3 if n > 0 => {
            let r = rng.below(n);
            let c = rng.below(rows[r].len().max(1));
            if let Some(cell) = rows[r].get_mut(c) {
                *cell = cell_value(rng, c);
            }
        }
        4 if n > 0 => {
            let r = rng.below(n);
            let c = rng.below(rows[r].len().max(1));
            if let Some(cell) = rows[r].get_mut(c) {
                cell.clear();
            }
        }
        5 if n > 1 => rows.swap(rng.below(n), rng.below(n)),
        6 if n > 0 => {
            let r = rows[rng.below(n)].clone();
            for _ in 0..*rng.pick(&[1usize, 1, 2, 50]) {
                rows.insert(rng.below(rows.len() + 1), r.clone());
            }
        }
        7 if n > 0 => {
            rows.remove(rng.below(n));
        }
        8 => rows.reverse(),
        9 if n > 0 => {
            let r = rng.below(n);
            if rng.one_in(2) {
                rows[r].push(cell_value(rng, 9));
            } else {
                let keep = rng.below(rows[r].len());
                rows[r].truncate(keep);
            }
        }
        10 => match rng.below(4) {
            0 => header.swap(rng.below(7), rng.below(7)),
            1 => {
                header.remove(rng.below(header.len().max(1)).min(header.len().saturating_sub(1)));
            }
            2 => header.push("extra".into()),
            _ => {
                let i = rng.below(header.len().max(1));
                if let Some(h) = header.get_mut(i) {
                    *h = h.to_uppercase();
                }
            }
        },
        _ if n > 0 => {
            // Frame numbers or times out of order, huge, equal.
            let r = rng.below(n);
            let c = rng.below(2);
            let other = rows[n - 1 - r].get(c).cloned().unwrap_or_default();
            let v = match (c, rng.below(3)) {
                (0, 0) => "18446744073709551615".into(),
                (_, 0) => "1e308".into(),
                _ => other,
            };
            if let Some(cell) = rows[r].get_mut(c) {
                *cell = v;
            }
        }
        _ => {}
    }
}

fn csv_text(rng: &mut Rng) -> Vec<u8> {
    let b = base();
    let start = rng.below(b.rows.len());
    let count = *rng.pick(&[0usize, 1, 2, 3, 5, 8, 12, 12, 20]);
    let mut rows: Vec<Vec<String>> = b.rows[start..(start + count).min(b.rows.len())].to_vec();
    let mut header: Vec<String> = HEADER.iter().map(|s| s.to_string()).collect();
    for _ in 0..rng.range(1, 4) {
        if rng.one_in(2) {
            mutate_rows_readable(rng, &mut rows);
        } else {
            mutate_rows(rng, &mut header, &mut rows);
        }
    }
    let end = if rng.one_in(8) { "\r\n" } else { "\n" };
    let mut text = String::new();
    if rng.one_in(20) {
        text.push('\u{feff}');
    }
    text.push_str(&header.join(","));
    text.push_str(end);
    for r in &rows {
        text.push_str(&r.join(","));
        text.push_str(end);
    }
    let mut bytes = text.into_bytes();
    if rng.one_in(5) {
        havoc(rng, &mut bytes, 3);
    }
    bytes
}

fn odd_json(rng: &mut Rng) -> Value {
    match rng.below(12) {
        0 => json!(null),
        1 => json!(true),
        2 => json!("25"),
        3 => json!([]),
        4 => json!({}),
        5 => json!(-1),
        6 => json!(1.5),
        7 => json!(4_294_967_296u64),
        8 => json!(u64::MAX),
        9 => json!(i64::MIN),
        10 => json!(odd_string(rng)),
        _ => json!(1e308),
    }
}

fn mutate_json(rng: &mut Rng, v: &mut Value) {
    let Some(obj) = v.as_object_mut() else { return };
    match rng.below(9) {
        0 | 1 => {
            obj.insert(
                "fps".into(),
                match rng.below(3) {
                    0 => json!(*rng.pick(&[0.0, 1e-300, 1e308, -1.0, 0.1, 0.0999999, 1000.0, 1000.0000001, 5e-324])),
                    _ => odd_json(rng),
                },
            );
        }
        2 | 3 => {
            let key = *rng.pick(&["image_width", "image_height"]);
            let value = match rng.below(3) {
                0 => json!(*rng.pick(&[0u64, 1, 8192, 8193, 65535, 65536, 4_294_967_295])),
                _ => odd_json(rng),
            };
            obj.insert(key.into(), value);
        }
        4 => {
            let value = match rng.below(6) {
                0 => json!([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
                1 => json!([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                2 => json!([[1.0005, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
                3 => json!([[1e308, 0.0, 0.0], [0.0, 1e308, 0.0], [0.0, 0.0, 1e308]]),
                4 => json!([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                _ => odd_json(rng),
            };
            obj.insert("rig_from_robot".into(), value);
        }
        5 => {
            let value = match rng.below(3) {
                0 => json!({"end_effector": "blue", "target": "green"}),
                1 => json!({"end_effector": 5}),
                _ => odd_json(rng),
            };
            obj.insert("markers".into(), value);
        }
        6 => {
            let keys: Vec<String> = obj.keys().cloned().collect();
            if !keys.is_empty() {
                obj.remove(&keys[rng.below(keys.len())]);
            }
        }
        7 => {
            obj.insert(
                "format".into(),
                json!(*rng.pick(&["stereo-recording/2", "", "STEREO-RECORDING/1"])),
            );
        }
        _ => {
            obj.insert("unknown".into(), odd_json(rng));
        }
    }
}

/// A change that keeps recording.json valid: frame rates at the ends of their range,
/// another image size (every frame then mismatches), another rotation, other colours.
fn mutate_json_valid(rng: &mut Rng, v: &mut Value) {
    let Some(obj) = v.as_object_mut() else { return };
    match rng.below(4) {
        0 => {
            obj.insert("fps".into(), json!(*rng.pick(&[0.1, 1000.0, 0.5, 999.9])));
        }
        1 => {
            let (w, h) = *rng.pick(&[(480u32, 640u32), (64, 48), (1, 1), (640, 481)]);
            obj.insert("image_width".into(), json!(w));
            obj.insert("image_height".into(), json!(h));
        }
        2 => {
            obj.insert(
                "rig_from_robot".into(),
                json!([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
            );
        }
        _ => {
            obj.insert("markers".into(), json!({"end_effector": "blue", "target": "green"}));
        }
    }
}

fn json_text(rng: &mut Rng) -> Vec<u8> {
    let mut v = base().json.clone();
    for _ in 0..rng.range(1, 3) {
        if rng.one_in(3) {
            mutate_json_valid(rng, &mut v);
        } else {
            mutate_json(rng, &mut v);
        }
    }
    let mut text = if rng.one_in(2) {
        serde_json::to_string_pretty(&v).expect("serialises")
    } else {
        serde_json::to_string(&v).expect("serialises")
    };
    match rng.below(12) {
        0 => {
            let to = *rng.pick(&["NaN", "1e999", "-1e999", "0x19", "+25"]);
            text = text.replacen("25.0", to, 1);
        }
        1 => text = format!("{}{}", "[".repeat(rng.range(100, 50_000)), text),
        2 => text.push_str(" trailing"),
        3 => text = text.replacen("\"fps\"", "\"fps\": 1, \"fps\"", 1),
        _ => {}
    }
    let mut bytes = text.into_bytes();
    if rng.one_in(6) {
        havoc(rng, &mut bytes, 3);
    }
    bytes
}

fn unchanged_csv(rng: &mut Rng) -> Vec<u8> {
    let b = base();
    let start = rng.below(b.rows.len());
    let count = *rng.pick(&[1usize, 5, 12, 20]);
    let mut text = HEADER.join(",") + "\n";
    for r in &b.rows[start..(start + count).min(b.rows.len())] {
        text.push_str(&r.join(","));
        text.push('\n');
    }
    text.into_bytes()
}

pub fn generate(rng: &mut Rng) -> Input {
    // Mostly one file changed at a time, so that the other one does not refuse the case.
    let focus = rng.below(20);
    let csv = if focus < 12 { csv_text(rng) } else { unchanged_csv(rng) };
    let json = if (8..17).contains(&focus) {
        json_text(rng)
    } else {
        serde_json::to_vec_pretty(&base().json).expect("serialises")
    };
    let mut files = vec![("frames.csv".to_string(), csv), ("recording.json".to_string(), json)];
    if focus >= 17 || rng.one_in(10) {
        let mut t = base().truth.clone();
        havoc(rng, &mut t, 3);
        files.push(("truth.json".to_string(), t));
    }
    Input::Files(files)
}

fn put(dir: &Path, name: &str, bytes: Option<&[u8]>) -> Result<(), String> {
    let p = dir.join(name);
    match bytes {
        Some(b) => std::fs::write(&p, b).map_err(|e| format!("write {}: {e}", p.display())),
        None => {
            let _ = std::fs::remove_file(&p);
            Ok(())
        }
    }
}

pub fn execute(input: &Input) -> Result<(), String> {
    let dir = &base().dir;
    for name in ["frames.csv", "recording.json", "truth.json"] {
        put(dir, name, input.file(name))?;
    }
    let digest = input.digest();
    let read = read_through_with(dir, &Default::default())?;
    reach_read(read);
    if let Some(r) = read
        && r.frames <= 24
        && digest.is_multiple_of(2)
        && run_pipeline_on(dir, stereoservo::config::AppConfig::default().stages())?
    {
        reach(4);
    }
    if digest % 32 == 9 {
        run_cli(["process".as_ref(), dir.as_os_str()], Duration::from_secs(8))?;
    }
    Ok(())
}
