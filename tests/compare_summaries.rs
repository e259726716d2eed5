//! `tools/compare-summaries`, the number-by-number comparison a re-bless of the golden
//! digests needs (tests/golden.rs): it must see every number that moved beyond its
//! tolerance, and only those. Runs the script with the machine's `python3` (standard
//! library only), as the golden workflow does.

use std::path::Path;
use std::process::{Command, Output};

fn compare(before: &Path, after: &Path, extra: &[&str]) -> Output {
    Command::new("python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/compare-summaries"))
        .arg(before)
        .arg(after)
        .args(extra)
        .output()
        .expect("python3 runs tools/compare-summaries")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn write(dir: &Path, rel: &str, json: &str) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, json).unwrap();
}

const SUMMARY: &str = r#"{"format":"stereo-summary/1","frames_total":2,
  "calibration":{"valid":true,"p":[320.0,240.0,320.0,240.0,1000.0,78.9,150000.0]},
  "frames":[{"frame":0,"mode":"ibvs","r_pq_rig_mm":null,"skipped":null},
            {"frame":1,"mode":"pbvs","r_pq_rig_mm":[1.0,2.0,3.0],"skipped":null}],
  "wall_s":1.5}"#;

#[test]
fn identical_outputs_compare_equal_and_exit_0() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for d in [a.path(), b.path()] {
        write(d, "x/summary.json", SUMMARY);
    }
    let o = compare(a.path(), b.path(), &[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    // frames_total, 7 of p, 2 frame numbers, 3 of r_pq = 13 numbers (wall_s left out).
    assert!(text(&o).contains("1 file(s), 13 numbers compared"), "{}", text(&o));
    assert!(text(&o).contains("nothing moved"), "{}", text(&o));
}

#[test]
fn a_number_that_moved_beyond_the_tolerance_is_named_with_its_path() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write(a.path(), "s.json", SUMMARY);
    // p5 moves by 1e-6 relative, r_pq Z by 1e-12 relative, the wall time by a lot.
    let moved = SUMMARY
        .replace("1000.0", "1000.001")
        .replace("3.0]", "3.000000000003]")
        .replace("1.5}", "9.5}");
    write(b.path(), "s.json", &moved);
    let o = compare(a.path(), b.path(), &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(t.contains("s.json: /calibration/p/4: 1000.0 -> 1000.001"), "{t}");
    assert!(!t.contains("/frames/1/r_pq_rig_mm/2"), "within 1e-9 relative: {t}");
    assert!(!t.contains("wall_s"), "a machine key: {t}");
    assert!(t.contains("1 moved"), "{t}");
    // A looser tolerance lets p5 through.
    let o = compare(a.path(), b.path(), &["--rel", "1e-5"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
}

#[test]
fn structure_changes_are_reported() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write(a.path(), "s.json", SUMMARY);
    write(a.path(), "gone.json", "{}");
    let changed = SUMMARY
        .replace(r#""mode":"pbvs""#, r#""mode":"none""#)
        .replace(r#""frames_total":2,"#, "")
        .replace(r#""r_pq_rig_mm":null"#, r#""r_pq_rig_mm":[0.0,0.0,0.0]"#);
    write(b.path(), "s.json", &changed);
    write(b.path(), "new.json", "{}");
    let o = compare(a.path(), b.path(), &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    for line in [
        r#"s.json: /frames/1/mode: "pbvs" -> "none""#,
        "s.json: /frames_total: only before",
        "s.json: /frames/0/r_pq_rig_mm: null -> [0.0, 0.0, 0.0] (another type)",
        "gone.json: /: only before",
        "new.json: /: only after",
    ] {
        assert!(t.contains(line), "missing {line:?} in:\n{t}");
    }
}

#[test]
fn paths_below_the_two_folders_match_and_bad_arguments_exit_2() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for d in [a.path(), b.path()] {
        write(d, "r.json", &format!(r#"{{"recording":"{}/rec"}}"#, d.display()));
    }
    let o = compare(a.path(), b.path(), &[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let o = compare(&a.path().join("missing"), b.path(), &[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("missing: no such file or folder"), "{}", text(&o));
    write(a.path(), "bad.json", "{not json");
    let o = compare(&a.path().join("bad.json"), &b.path().join("r.json"), &[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}
