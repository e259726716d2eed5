//! Target `manifest`: batch manifests (`batch::Manifest`), CSV and JSON lines.
//!
//! Bases: 1 to 4 valid entries (safe names; the recording `rec.mcap` beside the manifest,
//! a 30-frame MCAP recording, written as `rec.mcap`, `./rec.mcap` or `sub/../rec.mcap`;
//! no config, an empty one, or `cfg.toml` beside it), as CSV (`name,recording,config`)
//! or JSON lines, in a file named `.csv`, `.jsonl`, `.ndjson`, `.txt` or without an
//! extension.
//!
//! Mutations: names empty, `.`, `..`, hidden, with `/`, `\`, a space, a comma, a quote,
//! NUL, a line break, non-ASCII, 128 and 129 characters, or another entry's; recordings
//! empty, blank, missing, absolute, a folder, the manifest itself, 4096 characters, with
//! NUL; configs missing, not TOML, a folder. CSV: the header's columns renamed, reordered,
//! dropped, added, upper-cased, spaced, with a BOM or a lone CR; cells added or removed;
//! quotes unbalanced; blank lines (spaces, tabs) inserted; lines duplicated, removed,
//! swapped; CRLF or CR line ends. JSON lines: values of the wrong type (number, array,
//! object, null, bool), keys missing, unknown or twice, not an object, 10 000-deep
//! nesting, `\u0000` and lone surrogates, trailing garbage; a line of CSV among them.
//! Then byte havoc (invalid UTF-8 included).
//!
//! Checks: `Manifest::read` is `Ok` or a one-line error; when `Ok`: entries numbered
//! 0, 1, … in order, names that `name_problem` accepts and unique, recordings not empty.
//! 1 in 4 of those run their entry 0 (`run_batch`, shard 0 of N): a one-line error, or
//! an outcome per entry taken, a failure's message one line. 1 in 16 run `stereoservo
//! batch` on it: exit 0 or 1 (some recording failed), or 2 with one line.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use serde_json::{Value, json};
use stereoservo::batch::{BatchOptions, Manifest, OutcomeKind, Shard, name_problem, run_batch};
use stereoservo::config::AppConfig;

use crate::Depth;
use crate::common::{Input, fixture, note, one_line, reach, run_cli_allowing, work_dir};
use crate::mutate::{Rng, havoc, odd_string};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// 1 in 4 cases is the control share: a base unchanged (valid entries, see the module's
/// text; no havoc, its file named for its format), which reads: p ≥ 1/4. Its entry 0
/// names `rec.mcap`, a valid recording, with no config or a valid one, so when the case's
/// digest is a multiple of 4 (the FNV hash taken as a fair four-sided die) the batch
/// processes it: 1/16.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "read",
        p_min: 0.25,
    },
    Depth {
        name: "processed a recording",
        p_min: 1.0 / 16.0,
    },
];

const GOOD_NAMES: &[&str] = &["a", "rec-1", "B_2.x", "z+y", "0", "run.2026-12-23"];
const GOOD_RECORDINGS: &[&str] = &["rec.mcap", "./rec.mcap", "sub/../rec.mcap"];
const GOOD_CONFIGS: &[&str] = &["", "", "cfg.toml"];

const BAD_NAMES: &[&str] = &[
    "", " ", ".", "..", ".hidden", "a/b", "a\\b", "sp ace", "a,b", "a\"b", "a\0b", "a\nb", "a\rb", "é", "😀", "CON",
    "+", "-", "_", "a\tb", "../x",
];

const BAD_RECORDINGS: &[&str] = &[
    "",
    " ",
    "missing.mcap",
    "/nonexistent/x.mcap",
    "/etc/passwd",
    "/",
    ".",
    "..",
    "sub",
    "m.csv",
    "rec.mcap\0",
    "rec.mcap\n",
    "C:\\x.mcap",
    "\\\\server\\share",
    "~/x.mcap",
];

const BAD_CONFIGS: &[&str] = &["missing.toml", "rec.mcap", "sub", "/dev/null", " ", "cfg.toml\0", "\n"];

const FILE_NAMES: &[&str] = &["m.csv", "m.jsonl", "m.ndjson", "m.txt", "manifest", "m.JSONL"];

#[derive(Clone)]
struct Entry {
    name: String,
    recording: String,
    config: Option<String>,
}

fn base_entries(rng: &mut Rng) -> Vec<Entry> {
    let n = rng.range(1, 4);
    let mut names: Vec<&str> = GOOD_NAMES.to_vec();
    (0..n)
        .map(|_| {
            let name = names.remove(rng.below(names.len())).to_string();
            Entry {
                name,
                recording: rng.pick(GOOD_RECORDINGS).to_string(),
                config: Some(rng.pick(GOOD_CONFIGS).to_string()).filter(|c| !c.is_empty() || rng.one_in(2)),
            }
        })
        .collect()
}

fn odd_value(rng: &mut Rng, pool: &[&str]) -> String {
    match rng.below(5) {
        0 => odd_string(rng),
        1 => "x".repeat(*rng.pick(&[128usize, 129, 4096])),
        _ => rng.pick(pool).to_string(),
    }
}

fn mutate_entries(rng: &mut Rng, entries: &mut Vec<Entry>) {
    let n = entries.len();
    let i = rng.below(n.max(1));
    match rng.below(6) {
        0 | 1 if n > 0 => entries[i].name = odd_value(rng, BAD_NAMES),
        2 if n > 1 => entries[i].name = entries[(i + 1) % n].name.clone(),
        3 if n > 0 => entries[i].recording = odd_value(rng, BAD_RECORDINGS),
        4 if n > 0 => entries[i].config = Some(odd_value(rng, BAD_CONFIGS)),
        _ => {
            if rng.one_in(2) && n > 0 {
                entries.remove(i);
            } else if n > 0 {
                let e = entries[i].clone();
                entries.insert(rng.below(n + 1), e);
            }
        }
    }
}

/// A CSV cell: quoted when it must be (or sometimes anyway).
fn cell(rng: &mut Rng, v: &str) -> String {
    if v.contains([',', '"', '\n', '\r']) || rng.one_in(6) {
        format!("\"{}\"", v.replace('"', "\"\""))
    } else {
        v.to_string()
    }
}

fn csv_lines(rng: &mut Rng, entries: &[Entry]) -> Vec<String> {
    let mut lines = vec!["name,recording,config".to_string()];
    for e in entries {
        lines.push(format!(
            "{},{},{}",
            cell(rng, &e.name),
            cell(rng, &e.recording),
            cell(rng, e.config.as_deref().unwrap_or(""))
        ));
    }
    lines
}

fn mutate_csv(rng: &mut Rng, lines: &mut Vec<String>) {
    let n = lines.len();
    match rng.below(8) {
        0 => {
            lines[0] = rng
                .pick(&[
                    "name,recording",
                    "name,recording,config,extra",
                    "recording,name,config",
                    "Name,Recording,Config",
                    " name , recording , config ",
                    "\u{feff}name,recording,config",
                    "name\r,recording,config",
                    "name,recording,\"config\"",
                    "name;recording;config",
                    "",
                    "\"name,recording,config",
                ])
                .to_string()
        }
        1 if n > 1 => {
            let i = rng.range(1, n - 1);
            if rng.one_in(2) {
                lines[i].push_str(",extra");
            } else if let Some(k) = lines[i].rfind(',') {
                lines[i].truncate(k);
            }
        }
        2 if n > 1 => {
            let i = rng.range(1, n - 1);
            let at = lines[i].floor_char_boundary(rng.below(lines[i].len() + 1));
            lines[i].insert(at, '"');
        }
        3 => {
            let blank = rng.pick(&["", " ", "\t", " ,  , ", ",,"]).to_string();
            lines.insert(rng.range(1, n), blank);
        }
        4 if n > 1 => {
            let l = lines[rng.range(1, n - 1)].clone();
            lines.insert(rng.range(1, n), l);
        }
        5 if n > 1 => {
            lines.remove(rng.range(1, n - 1));
        }
        6 => lines.swap(rng.below(n), rng.below(n)),
        _ => lines.push("{\"name\": \"j\", \"recording\": \"rec.mcap\"}".into()),
    }
}

fn json_value(e: &Entry) -> Value {
    let mut v = json!({"name": e.name, "recording": e.recording});
    if let Some(c) = &e.config {
        v["config"] = json!(c);
    }
    v
}

fn odd_json(rng: &mut Rng) -> Value {
    match rng.below(8) {
        0 => json!(null),
        1 => json!(7),
        2 => json!(["rec.mcap"]),
        3 => json!({"path": "rec.mcap"}),
        4 => json!(true),
        5 => json!(-1.5e308),
        6 => json!(""),
        _ => json!(odd_string(rng)),
    }
}

fn json_lines(rng: &mut Rng, entries: &[Entry]) -> Vec<String> {
    entries
        .iter()
        .map(|e| json_value(e).to_string())
        .map(|l| if rng.one_in(8) { format!("  {l}  ") } else { l })
        .collect()
}

fn mutate_json(rng: &mut Rng, lines: &mut Vec<String>, entries: &[Entry]) {
    let n = lines.len();
    if n == 0 {
        lines.push(String::new());
        return;
    }
    let i = rng.below(n);
    let mut v = entries.get(i).map(json_value).unwrap_or_else(|| json!({}));
    match rng.below(9) {
        0 | 1 => {
            let key = *rng.pick(&["name", "recording", "config"]);
            v[key] = odd_json(rng);
            lines[i] = v.to_string();
        }
        2 => {
            if let Some(o) = v.as_object_mut() {
                o.remove(*rng.pick(&["name", "recording", "config"]));
            }
            lines[i] = v.to_string();
        }
        3 => {
            v["extra"] = json!(1);
            lines[i] = v.to_string();
        }
        4 => {
            // A key twice: the later one wins in serde_json, or it is refused.
            lines[i] = lines[i].replacen('{', "{\"name\": \"twice\", ", 1);
        }
        5 => {
            lines[i] = match rng.below(5) {
                0 => "[]".into(),
                1 => "\"a string\"".into(),
                2 => format!("{}{}", "[".repeat(10_000), "]".repeat(10_000)),
                3 => "{\"name\": \"a\\u0000b\", \"recording\": \"rec.mcap\"}".into(),
                _ => "{\"name\": \"\\ud800\", \"recording\": \"rec.mcap\"}".into(),
            }
        }
        6 => {
            let tail = *rng.pick(&[" trailing", "}", ",", " {}"]);
            lines[i].push_str(tail);
        }
        7 => lines.insert(rng.below(n + 1), "name,recording,config".into()),
        _ => lines.insert(rng.below(n + 1), rng.pick(&["", " ", "\t"]).to_string()),
    }
}

pub fn generate(rng: &mut Rng) -> Input {
    let mut entries = base_entries(rng);
    let json = rng.one_in(2);
    let file = if json {
        *rng.pick(&["m.jsonl", "m.ndjson", "m.jsonl", "manifest", "m.txt"])
    } else {
        *rng.pick(&["m.csv", "m.csv", "manifest", "m.txt"])
    };
    let control = rng.one_in(4);
    let lines = if control {
        if json {
            json_lines(rng, &entries)
        } else {
            csv_lines(rng, &entries)
        }
    } else {
        for _ in 0..rng.range(0, 2) {
            mutate_entries(rng, &mut entries);
        }
        if json {
            let mut l = json_lines(rng, &entries);
            for _ in 0..rng.range(0, 2) {
                mutate_json(rng, &mut l, &entries);
            }
            l
        } else {
            let mut l = csv_lines(rng, &entries);
            for _ in 0..rng.range(0, 2) {
                mutate_csv(rng, &mut l);
            }
            l
        }
    };
    let end = if control {
        "\n"
    } else {
        *rng.pick(&["\n", "\n", "\n", "\r\n", "\r"])
    };
    let mut text = lines.join(end);
    if !control || rng.one_in(2) {
        text.push_str(end);
    }
    let mut bytes = text.into_bytes();
    if !control && rng.one_in(5) {
        havoc(rng, &mut bytes, 3);
    }
    let file = if !control && rng.one_in(10) {
        rng.pick(FILE_NAMES)
    } else {
        file
    };
    Input::Files(vec![(file.to_string(), bytes)])
}

/// The folder the manifests are written to, with `rec.mcap`, `cfg.toml` and `sub/`.
fn folder() -> &'static Path {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| {
        let d = work_dir().join("manifest");
        std::fs::create_dir_all(d.join("sub")).expect("manifest folder");
        std::fs::copy(crate::target_mcap::small_recording(), d.join("rec.mcap")).expect("rec.mcap");
        std::fs::copy(fixture("fixture.toml"), d.join("cfg.toml")).expect("cfg.toml");
        d
    })
}

fn check_manifest(m: &Manifest) -> Result<(), String> {
    if m.entries.is_empty() {
        return Err("a manifest read with no entry".into());
    }
    let mut names = std::collections::HashSet::new();
    for (k, e) in m.entries.iter().enumerate() {
        if e.index != k {
            return Err(format!("entry {k} has index {}", e.index));
        }
        if let Some(p) = name_problem(&e.name) {
            return Err(format!("entry {k}: name accepted but {p}"));
        }
        if !names.insert(e.name.clone()) {
            return Err(format!("entry {k}: name {:?} twice", e.name));
        }
        if e.recording.as_os_str().is_empty() {
            return Err(format!("entry {k}: empty recording"));
        }
    }
    Ok(())
}

pub fn execute(input: &Input) -> Result<(), String> {
    let Input::Files(files) = input else {
        return Err("a manifest case is a folder of one file".into());
    };
    let Some((name, bytes)) = files.first() else {
        return Err("a manifest case without its file".into());
    };
    let dir = folder();
    // Only a plain file name: a saved case is replayed from its own folder.
    let name = Path::new(name)
        .file_name()
        .map_or("m.csv".into(), |n| n.to_string_lossy().into_owned());
    let path = dir.join(&name);
    std::fs::write(&path, bytes).map_err(|e| format!("write {}: {e}", path.display()))?;
    let digest = input.digest();
    let read = Manifest::read(&path);
    let result = match &read {
        Err(e) => {
            note("manifest refused", 1);
            one_line("Manifest::read error", &e.to_string())
        }
        Ok(m) => {
            note("manifest read", 1);
            reach(1);
            check_manifest(m)?;
            if digest.is_multiple_of(4) {
                run_entry_0(m, dir)?;
            }
            Ok(())
        }
    };
    if result.is_ok() && digest % 16 == 5 {
        let out = dir.join("out-cli");
        let _ = std::fs::remove_dir_all(&out);
        let shard = format!("0/{}", read.as_ref().map_or(1, |m| m.entries.len().max(1)));
        let args = [
            "batch".as_ref(),
            path.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--jobs".as_ref(),
            "1".as_ref(),
            "--shard".as_ref(),
            shard.as_ref(),
        ];
        let allowed: &[i32] = if read.is_ok() { &[1] } else { &[] };
        let code = run_cli_allowing(args, Duration::from_secs(10), allowed)?;
        if read.is_err() && code != 2 {
            return Err(format!(
                "stereoservo batch on a manifest that does not read: exit {code}"
            ));
        }
    }
    result
}

/// Runs the manifest's entry 0 (shard 0 of N).
fn run_entry_0(m: &Manifest, dir: &Path) -> Result<(), String> {
    let out = dir.join("out");
    let _ = std::fs::remove_dir_all(&out);
    let shard = Shard::new(0, m.entries.len() as i64, "fuzz").map_err(|e| e.to_string())?;
    let opts = BatchOptions {
        out,
        shard,
        jobs: 1,
        force: true,
        config: AppConfig::default(),
        pipeline: None,
        on_done: None,
    };
    match run_batch(m, &opts) {
        Err(e) => {
            note("batch refused", 1);
            one_line("run_batch error", &e.to_string())
        }
        Ok(outcome) => {
            if outcome.outcomes.len() != 1 {
                return Err(format!(
                    "shard 0/{} ran {} entries",
                    m.entries.len(),
                    outcome.outcomes.len()
                ));
            }
            for o in &outcome.outcomes {
                match &o.kind {
                    OutcomeKind::Done => {
                        note("batch recording done", 1);
                        reach(2);
                    }
                    OutcomeKind::Skipped => return Err("skipped although forced".into()),
                    OutcomeKind::Failed(e) => {
                        note("batch recording failed", 1);
                        one_line("batch failure", e)?;
                    }
                }
            }
            Ok(())
        }
    }
}
