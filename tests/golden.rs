//! Output stability: every summary, recording and MCAP log the command line writes on the
//! bundled fixtures and the rendered scenarios is byte-identical to the digests kept in
//! `tests/golden/digests.txt`.
//!
//! A change that alters an output on purpose regenerates the digests with
//! `STEREOSERVO_BLESS=1 cargo test --test golden` and says why in its commit; a
//! restructuring must leave them untouched. The Rerun `.rrd` log is not covered: it carries
//! a random recording id and wall-clock times by design (its content is checked by the
//! logging tests).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const DIGESTS: &str = "tests/golden/digests.txt";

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
    for scn in ["paper", "second-rig", "distortion", "cluttered-jpeg"] {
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

    // experiments: the paper's tables (two seeds).
    let ex = run(&["experiments", "--seeds", "2"]);
    d.insert("experiments stdout".into(), fnv1a(ex.as_bytes()));
    d
}

#[test]
fn every_output_is_byte_identical_to_the_kept_digests() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let got = outputs(tmp.path());
    let text: String = got.iter().map(|(k, v)| format!("{v:016x} {k}\n")).collect();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DIGESTS);
    if std::env::var_os("STEREOSERVO_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        std::fs::write(&path, &text).expect("write digests");
        return;
    }
    let kept = std::fs::read_to_string(&path).expect("tests/golden/digests.txt (bless it first)");
    let kept: BTreeMap<String, String> = kept
        .lines()
        .filter_map(|l| l.split_once(' ').map(|(h, k)| (k.to_string(), h.to_string())))
        .collect();
    let mut differ = Vec::new();
    for (k, v) in &got {
        match kept.get(k) {
            Some(h) if *h == format!("{v:016x}") => {}
            Some(_) => differ.push(format!("{k}: differs")),
            None => differ.push(format!("{k}: not in the kept digests")),
        }
    }
    for k in kept.keys().filter(|k| !got.contains_key(*k)) {
        differ.push(format!("{k}: no longer produced"));
    }
    assert!(differ.is_empty(), "outputs changed:\n{}", differ.join("\n"));
}
