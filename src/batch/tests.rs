//! Tests of the batch module that need no recording: verdicts, and a shard's failures.

use super::*;

fn row(name: &str) -> ReportRow {
    ReportRow {
        name: name.into(),
        status: Status::Ok,
        frames_total: Some(100),
        frames_used: Some(100),
        calibration_valid: Some(true),
        p: Some([320.0, 240.0, 320.0, 240.0, 1000.0, 100.0, 150_000.0]),
        commands: Some(10),
        simulation: None,
        truth: Some(TruthScores {
            r_star_rig_mm: [0.0, 110.0, 0.0],
            r_pq_frames: 100,
            r_pq_error_median_mm: Some(2.0),
            r_pq_error_p95_mm: Some(4.0),
            final_true_error_mm: Some(3.0),
            p_max_rel_error: Some(0.01),
        }),
        wall_s: Some(1.0),
    }
}

fn judged(now: ReportRow, base: ReportRow) -> Verdict {
    compare(&[now], &[base], &Thresholds::default()).remove(0)
}

#[test]
fn an_identical_run_is_ok_and_each_threshold_flags_just_beyond_itself() {
    let v = judged(row("a"), row("a"));
    assert_eq!((v.verdict, v.regressed), ("ok", false));
    // Frames: 2 % of 100 frames is 2: a drop of 2 passes, of 3 regresses.
    let with_used = |u| ReportRow {
        frames_used: Some(u),
        ..row("a")
    };
    assert!(!judged(with_used(98), row("a")).regressed);
    assert!(judged(with_used(97), row("a")).regressed);
    // p: 1 % of p1 = 320 is 3.2 px.
    let with_p1 = |p1| {
        let mut r = row("a");
        r.p = r.p.map(|mut p| {
            p[0] = p1;
            p
        });
        r
    };
    assert!(!judged(with_p1(323.0), row("a")).regressed);
    assert!(judged(with_p1(323.5), row("a")).regressed);
    // r_pq: baseline median 2 mm, so max(0.5, 0.4) = 0.5 mm of growth is allowed.
    let with_median = |m| {
        let mut r = row("a");
        if let Some(t) = r.truth.as_mut() {
            t.r_pq_error_median_mm = Some(m);
        }
        r
    };
    assert!(!judged(with_median(2.45), row("a")).regressed);
    assert!(judged(with_median(2.55), row("a")).regressed);
    assert!(!judged(with_median(0.1), row("a")).regressed, "an improvement is ok");
    let invalid = ReportRow {
        calibration_valid: Some(false),
        p: None,
        ..row("a")
    };
    let v = judged(invalid, row("a"));
    assert!(
        v.regressed && v.reasons.iter().any(|r| r.contains("not valid")),
        "{v:?}"
    );
    // Time is never judged.
    assert!(
        !judged(
            ReportRow {
                wall_s: Some(50.0),
                ..row("a")
            },
            row("a")
        )
        .regressed
    );
}

#[test]
fn failures_missing_and_new_recordings() {
    let failed = |n: &str| ReportRow {
        status: Status::Failed("boom".into()),
        ..row(n)
    };
    assert!(judged(failed("a"), row("a")).regressed);
    assert!(
        !judged(failed("a"), failed("a")).regressed,
        "still failing is not a new regression"
    );
    assert!(!judged(row("a"), failed("a")).regressed);
    let vs = compare(&[row("new"), failed("newbad")], &[row("gone")], &Thresholds::default());
    let by = |n: &str| vs.iter().find(|v| v.name == n).map(|v| (v.verdict, v.regressed));
    assert_eq!(by("gone"), Some(("regressed", true)));
    assert_eq!(by("new"), Some(("new", false)));
    assert_eq!(by("newbad"), Some(("regressed", true)));
}

#[test]
fn a_missing_recording_fails_alone_with_its_error_line_and_the_shard_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = Manifest::parse(
        "name,recording,config\nnope,does-not-exist,\nbadcfg,also-missing,missing.toml\n",
        &dir.path().join("m.csv"),
    )
    .unwrap();
    let opts = BatchOptions {
        out: dir.path().join("out"),
        shard: Shard::ALL,
        jobs: 2,
        force: false,
        config: crate::config::AppConfig::default(),
        pipeline: None,
        on_done: None,
    };
    let outcome = run_batch(&manifest, &opts).unwrap();
    assert_eq!((outcome.failed(), outcome.exit_code()), (2, 1));
    let line = std::fs::read_to_string(dir.path().join("out/nope/error.txt")).unwrap();
    assert!(line.contains("does-not-exist") && line.lines().count() == 1, "{line}");
    let line = std::fs::read_to_string(dir.path().join("out/badcfg/error.txt")).unwrap();
    assert!(line.contains("missing.toml"), "{line}");
    assert!(shard_marker(&opts.out, Shard::ALL).is_file());
    let report = BatchReport::read(&opts.out).unwrap();
    assert_eq!(report.rows.len(), 2);
    assert!(report.to_markdown().contains("failed: "));
    let json = report.to_json();
    assert!(
        json.contains("\"status\": \"failed\"") && json.contains("\"error\""),
        "{json}"
    );
}

#[test]
fn an_atomic_write_replaces_the_file_and_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("summary.json");
    super::run::write_atomic(&path, "old\n").unwrap();
    super::run::write_atomic(&path, "new\n").unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "new\n");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["summary.json"]);
    // A write into a folder that is gone fails and leaves nothing behind.
    assert!(super::run::write_atomic(&dir.path().join("gone/summary.json"), "x").is_err());
}
