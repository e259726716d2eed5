//! Output stability: every summary, recording and MCAP log the command line writes on the
//! bundled fixtures (the folder form, the ROS 2 bags), the rendered scenarios (the photo
//! and bumped-rig ones included), a batch with its reports, and (feature `live`) a live
//! replay of `fixtures/paper` into `run` is byte-identical to the digests kept in
//! `tests/golden/digests.txt` (`digests-live.txt` for the live replay).
//!
//! A change that alters an output on purpose re-blesses the digests, and only with the
//! number-by-number comparison of the outputs before and after in its commit message:
//!
//! ```sh
//! git stash && STEREOSERVO_GOLDEN_KEEP=/tmp/before cargo test --all-features --test golden; git stash pop
//! STEREOSERVO_GOLDEN_KEEP=/tmp/after cargo test --all-features --test golden   # fails: what changed
//! tools/compare-summaries /tmp/before /tmp/after                              # every number that moved
//! STEREOSERVO_BLESS=1 cargo test --all-features --test golden                 # rewrites the digests
//! ```
//!
//! Only `STEREOSERVO_BLESS=1` blesses (any other value compares), and never with `CI` set:
//! CI always compares. `STEREOSERVO_GOLDEN_KEEP=DIR` keeps the outputs in DIR (emptied
//! first) instead of a temporary folder. A restructuring must leave the digests untouched.
//! The Rerun `.rrd` log is not covered: it carries a random recording id and wall-clock
//! times by design (its content is checked by the logging tests). Wall times, rates and
//! latencies (the keys of [`MACHINE_KEYS`]) and the output folder's path are taken out of
//! the JSON documents that carry them (batch results and reports, the live summary)
//! before they are digested.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const DIGESTS: &str = "tests/golden/digests.txt";
#[cfg(feature = "live")]
const DIGESTS_LIVE: &str = "tests/golden/digests-live.txt";

/// Keys whose values depend on the machine and its load, not on the run's results.
const MACHINE_KEYS: &[&str] = &["wall_s", "wall_change_s", "pairs_per_s", "latency_ms", "dir"];

/// Whether to rewrite the kept digests: only `STEREOSERVO_BLESS=1`, and never under CI.
fn bless_requested(bless: Option<&str>, ci: Option<&str>) -> Result<bool, String> {
    match (bless, ci) {
        (Some("1"), Some(_)) => Err("STEREOSERVO_BLESS=1 with CI set: digests are blessed on a \
                                     developer's machine, with the comparison in the commit, never in CI"
            .into()),
        (Some("1"), None) => Ok(true),
        _ => Ok(false),
    }
}

fn bless_from_env() -> bool {
    let var = |k: &str| std::env::var(k).ok();
    bless_requested(var("STEREOSERVO_BLESS").as_deref(), var("CI").as_deref()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn only_bless_1_outside_ci_blesses() {
    assert_eq!(bless_requested(None, None), Ok(false));
    for v in ["0", "", "true", "yes", "11", " 1"] {
        assert_eq!(bless_requested(Some(v), None), Ok(false), "STEREOSERVO_BLESS={v:?}");
        assert_eq!(
            bless_requested(Some(v), Some("true")),
            Ok(false),
            "STEREOSERVO_BLESS={v:?} CI"
        );
    }
    assert_eq!(bless_requested(Some("1"), None), Ok(true));
    for ci in ["true", "1", ""] {
        assert!(bless_requested(Some("1"), Some(ci)).is_err(), "CI={ci:?}");
    }
}

/// The folder the outputs go to: `STEREOSERVO_GOLDEN_KEEP` (emptied), else a temporary one.
fn output_dir(sub: &str) -> (Option<tempfile::TempDir>, PathBuf) {
    match std::env::var_os("STEREOSERVO_GOLDEN_KEEP") {
        Some(keep) => {
            let dir = PathBuf::from(keep).join(sub);
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
            (None, dir)
        }
        None => {
            let tmp = tempfile::tempdir().expect("tempdir");
            let dir = tmp.path().to_path_buf();
            (Some(tmp), dir)
        }
    }
}

/// Compares `got` with the digests kept in `file`, or rewrites them when blessing.
fn check_digests(file: &str, got: &BTreeMap<String, u64>) {
    let text: String = got.iter().map(|(k, v)| format!("{v:016x} {k}\n")).collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    if bless_from_env() {
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        std::fs::write(&path, &text).expect("write digests");
        return;
    }
    let kept = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{file}: {e} (bless it first)"));
    let kept: BTreeMap<String, String> = kept
        .lines()
        .filter_map(|l| l.split_once(' ').map(|(h, k)| (k.to_string(), h.to_string())))
        .collect();
    let mut differ = Vec::new();
    for (k, v) in got {
        match kept.get(k) {
            Some(h) if *h == format!("{v:016x}") => {}
            Some(_) => differ.push(format!("{k}: differs")),
            None => differ.push(format!("{k}: not in the kept digests")),
        }
    }
    for k in kept.keys().filter(|k| !got.contains_key(*k)) {
        differ.push(format!("{k}: no longer produced"));
    }
    assert!(
        differ.is_empty(),
        "outputs changed (compare them with tools/compare-summaries, see tests/golden.rs):\n{}",
        differ.join("\n")
    );
}

/// A JSON document with the machine's keys taken out and the given paths replaced by
/// placeholders, digested.
fn stable_json(path: &Path, paths: &[(&Path, &str)]) -> u64 {
    let mut text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    for (p, name) in paths {
        text = text.replace(&*p.to_string_lossy(), name);
    }
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.retain(|k, _| !MACHINE_KEYS.contains(&k.as_str()));
                m.values_mut().for_each(strip);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    fnv1a(v.to_string().as_bytes())
}

/// FNV-1a, 64 bits: enough to tell two outputs apart, no dependency.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Digest of a file, or of every file below a folder (relative names included, sorted).
fn digest(path: &Path) -> u64 {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .expect("read_dir")
            .map(|e| e.expect("entry").path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p
                    .strip_prefix(root)
                    .expect("below root")
                    .to_string_lossy()
                    .replace('\\', "/");
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    if path.is_dir() {
        let mut files = Vec::new();
        walk(path, path, &mut files);
        let mut all = Vec::new();
        for (name, bytes) in files {
            all.extend_from_slice(name.as_bytes());
            all.push(0);
            all.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            all.extend_from_slice(&bytes);
        }
        fnv1a(&all)
    } else {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        fnv1a(mcap_data_section(&bytes).unwrap_or(&bytes))
    }
}

/// An MCAP file up to its summary section: the header, every record of the data section
/// and the data-end record with its CRC. The summary section after it is an index whose
/// record order the mcap crate takes from a hash map, so it differs from run to run while
/// the data does not.
fn mcap_data_section(bytes: &[u8]) -> Option<&[u8]> {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    if !bytes.starts_with(MAGIC) || !bytes.ends_with(MAGIC) || bytes.len() < 2 * MAGIC.len() + 29 {
        return None;
    }
    // Footer record: opcode, length (u64), summary_start (u64), summary_offset_start
    // (u64), summary_crc (u32), then the closing magic.
    let footer = bytes.len() - MAGIC.len() - 29;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().ok()?) as usize;
    (start > 0 && start <= footer).then(|| &bytes[..start])
}

fn run(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_stereoservo"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run stereoservo");
    assert!(
        out.status.success(),
        "stereoservo {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Lines of stdout that carry results, not timings (the stage table and rates vary).
fn stable_stdout(text: &str) -> String {
    text.lines()
        .filter(|l| {
            !(l.contains(" ms")
                || l.contains("pairs/s")
                || l.starts_with("stage ")
                || l.starts_with("decode ")
                || l.starts_with("segment ")
                || l.starts_with("control ")
                || l.starts_with("sink "))
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn outputs(dir: &Path) -> BTreeMap<String, u64> {
    let mut d = BTreeMap::new();
    let p = |name: &str| -> PathBuf { dir.join(name) };
    let s = |path: PathBuf| path.to_string_lossy().into_owned();

    // process: every bundled fixture, with its MCAP log on the main one.
    for fx in ["paper", "distortion", "bad-input"] {
        let summary = p(&format!("process-{fx}.json"));
        let mut args = vec![
            "process".to_string(),
            format!("fixtures/{fx}"),
            "--summary".into(),
            s(summary.clone()),
        ];
        if fx == "paper" {
            args.extend(["--mcap".into(), s(p("process-paper-log.mcap"))]);
        }
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let stdout = run(&argv);
        d.insert(format!("process {fx} summary"), digest(&summary));
        d.insert(format!("process {fx} stdout"), fnv1a(stable_stdout(&stdout).as_bytes()));
    }
    d.insert("process paper mcap log".into(), digest(&p("process-paper-log.mcap")));

    // process: the ordinary ROS 2 bags (topics picked; the robot pose from /tf).
    for (fx, extra) in [
        ("ros2-bag", ["--rig-from-robot", "0,-1,0,0,0,-1,1,0,0"].as_slice()),
        (
            "ros2-bag-tf",
            ["--tf-parent", "base_link", "--tf-child", "tool0"].as_slice(),
        ),
    ] {
        let summary = p(&format!("process-{fx}.json"));
        let mut args = vec!["process", &format!("fixtures/{fx}")]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>();
        args.extend(extra.iter().map(|a| a.to_string()));
        args.extend(["--summary".into(), s(summary.clone())]);
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let stdout = run(&argv);
        d.insert(format!("process {fx} summary"), digest(&summary));
        d.insert(format!("process {fx} stdout"), fnv1a(stable_stdout(&stdout).as_bytes()));
    }

    // convert: folder -> MCAP -> folder, and the MCAP form processed.
    run(&["convert", "fixtures/paper", &s(p("paper.mcap"))]);
    d.insert("convert paper to mcap".into(), digest(&p("paper.mcap")));
    run(&["convert", &s(p("paper.mcap")), &s(p("paper-again"))]);
    d.insert("convert mcap to folder".into(), digest(&p("paper-again")));
    run(&[
        "process",
        &s(p("paper.mcap")),
        "--summary",
        &s(p("process-paper-mcap.json")),
    ]);
    d.insert(
        "process paper.mcap summary".into(),
        digest(&p("process-paper-mcap.json")),
    );

    // evaluate: the report and its JSON.
    let ev = run(&[
        "evaluate",
        &s(p("process-paper.json")),
        "fixtures/paper",
        "--r-star",
        "0,110,0",
        "--json",
        &s(p("evaluate.json")),
    ]);
    d.insert("evaluate paper stdout".into(), fnv1a(ev.as_bytes()));
    d.insert("evaluate paper json".into(), digest(&p("evaluate.json")));

    // simulate: the point simulator with every controller.
    for c in ["mixed", "ibvs", "ibvs-literal", "pbvs-true"] {
        let summary = p(&format!("simulate-{c}.json"));
        let stdout = run(&[
            "simulate",
            "--controller",
            c,
            "--noise-px",
            "1",
            "--seed",
            "3",
            "--summary",
            &s(summary.clone()),
        ]);
        d.insert(format!("simulate {c} summary"), digest(&summary));
        d.insert(format!("simulate {c} stdout"), fnv1a(stable_stdout(&stdout).as_bytes()));
    }

    // simulate --render: every scenario, recorded (folder and MCAP) with its log.
    for scn in [
        "paper",
        "second-rig",
        "distortion",
        "cluttered-jpeg",
        "photo",
        "bumped-rig",
    ] {
        let rec = p(&format!("render-{scn}"));
        let summary = p(&format!("render-{scn}.json"));
        let log = p(&format!("render-{scn}-log.mcap"));
        let stdout = run(&[
            "simulate",
            "--render",
            "--scenario",
            scn,
            "--seed",
            "1",
            "--record",
            &s(rec.clone()),
            "--summary",
            &s(summary.clone()),
            "--mcap",
            &s(log.clone()),
        ]);
        d.insert(format!("render {scn} recording"), digest(&rec));
        d.insert(format!("render {scn} summary"), digest(&summary));
        d.insert(format!("render {scn} mcap log"), digest(&log));
        d.insert(format!("render {scn} stdout"), fnv1a(stable_stdout(&stdout).as_bytes()));
    }
    let rec = p("render-paper.mcap");
    run(&[
        "simulate",
        "--render",
        "--scenario",
        "paper",
        "--seed",
        "2",
        "--record",
        &s(rec.clone()),
    ]);
    d.insert("render paper mcap recording".into(), digest(&rec));

    // batch: fixtures and rendered recordings (with truth), one with its own config, and
    // the report against itself as the baseline.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::write(p("bag.toml"), "[recording]\nrig_from_robot = [0,-1,0, 0,0,-1, 1,0,0]\n").expect("bag.toml");
    let fixture = |name: &str| s(repo.join("fixtures").join(name));
    let manifest = format!(
        "name,recording,config\npaper,{},\nbag,{},bag.toml\ndistortion,{},\ncluttered-jpeg,render-cluttered-jpeg,\n\
         bumped-rig,render-bumped-rig,\n",
        fixture("paper"),
        fixture("ros2-bag"),
        fixture("distortion"),
    );
    std::fs::write(p("manifest.csv"), manifest).expect("manifest");
    run(&["batch", &s(p("manifest.csv")), "--out", &s(p("batch")), "--jobs", "1"]);
    let placeholders = [(dir, "$OUT"), (repo, "$REPO")];
    for name in ["paper", "bag", "distortion", "cluttered-jpeg", "bumped-rig"] {
        let rec = p("batch").join(name);
        d.insert(format!("batch {name} summary"), digest(&rec.join("summary.json")));
        d.insert(
            format!("batch {name} result"),
            stable_json(&rec.join("result.json"), &placeholders),
        );
    }
    run(&[
        "report",
        &s(p("batch")),
        "--baseline",
        &s(p("batch")),
        "--json",
        &s(p("report.json")),
    ]);
    d.insert(
        "batch report json".into(),
        stable_json(&p("report.json"), &placeholders),
    );

    // experiments: the paper's tables (two seeds).
    let ex = run(&["experiments", "--seeds", "2"]);
    d.insert("experiments stdout".into(), fnv1a(ex.as_bytes()));
    d
}

#[test]
fn every_output_is_byte_identical_to_the_kept_digests() {
    let (_tmp, dir) = output_dir("cli");
    check_digests(DIGESTS, &outputs(&dir));
}

#[cfg(feature = "live")]
#[path = "support/live.rs"]
mod support;

/// A live replay: `fixtures/paper` published frame by frame into `run` over Zenoh (on
/// 127.0.0.1, a free port), each frame's decision awaited before the next. The summary,
/// with its `live` object cut to what does not depend on the machine's timing (why it
/// ended, the commands issued), is digested.
#[cfg(feature = "live")]
#[test]
fn a_live_replay_is_byte_identical_to_the_kept_digests() {
    let (_tmp, dir) = output_dir("live");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let port = support::free_port();
    let summary = dir.join("live-paper.json");
    let args: Vec<String> = [
        "run",
        "--zenoh-listen",
        &format!("tcp/127.0.0.1:{port}"),
        "--rig-from-robot",
        support::RIG_FROM_ROBOT,
        "--lost-after",
        "1",
        "--max-seconds",
        "100",
        "--summary",
        &summary.to_string_lossy(),
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let mut run = support::Guard::spawn("run", &args);
    let peer = support::publish_lockstep(port, &repo.join("fixtures/paper"));
    let (status, log) = run.wait(support::HANG_GUARD);
    assert_eq!(status.code(), Some(if peer.arrived { 0 } else { 3 }), "{log}");
    let text = std::fs::read_to_string(&summary).unwrap_or_else(|e| panic!("{}: {e}\n{log}", summary.display()));
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("summary JSON");
    let live = v
        .as_object_mut()
        .and_then(|m| m.remove("live"))
        .expect("a live summary has a live object");
    v["live"] = serde_json::json!({"ended": live["ended"], "commands": live["commands"]});
    let stable = dir.join("live-paper-stable.json");
    std::fs::write(&stable, v.to_string()).expect("write");
    let mut d = BTreeMap::new();
    d.insert(
        "live paper summary".to_string(),
        stable_json(&stable, &[(repo, "$REPO")]),
    );
    d.insert(
        "live paper frames published".to_string(),
        fnv1a(peer.published.to_string().as_bytes()),
    );
    check_digests(DIGESTS_LIVE, &d);
}
