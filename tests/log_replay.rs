//! A log written by `process --mcap` replays through `process` as written in docs/live.md
//! and docs/logging.md: without flags, on its raw images, its robot readings and the run's
//! hand-eye rotation from its `/tf_static`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stereoservo"))
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// `fixtures/paper`'s `rig_from_robot` (recording.json), as `--rig-from-robot` takes it.
const PAPER_RIG_FROM_ROBOT: &str = "0,-1,0,0,0,-1,1,0,0";

fn run(args: &[&std::ffi::OsStr]) -> Output {
    let out = bin().args(args).output().expect("start stereoservo");
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Every frame's command and skip reason, as the summary has them (JSON text, so equal
/// means byte-identical numbers).
fn commands(summary: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(summary).expect("read summary");
    let v: serde_json::Value = serde_json::from_str(&text).expect("summary is JSON");
    v["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .map(|f| (f["command_robot_mm"].to_string(), f["skipped"].to_string()))
        .collect()
}

#[test]
fn a_process_log_replays_without_flags_with_the_same_commands() {
    let dir = tempfile::tempdir().unwrap();
    let (log, first, replay) = (
        dir.path().join("run-log.mcap"),
        dir.path().join("first.json"),
        dir.path().join("replay.json"),
    );
    let config = repo("fixtures/pre-grasp.toml");
    let paper = repo("fixtures/paper");
    run(&[
        "process".as_ref(),
        paper.as_os_str(),
        "--config".as_ref(),
        config.as_os_str(),
        "--summary".as_ref(),
        first.as_os_str(),
        "--mcap".as_ref(),
        log.as_os_str(),
    ]);
    // Before: exit 2, "2 image topics have "left" in their names (…image_raw/compressed,
    // …annotated/compressed): choose one with --left-topic".
    // Without --rig-from-robot (before: identity, so every command came out in the wrong
    // axes) the rotation is the run's, from the log's /tf_static.
    let out = run(&[
        "process".as_ref(),
        log.as_os_str(),
        "--config".as_ref(),
        config.as_os_str(),
        "--summary".as_ref(),
        replay.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("read as a stereoservo MCAP log")
            && stderr.contains(&format!("rig_from_robot {PAPER_RIG_FROM_ROBOT} from its /tf_static"))
            && stderr.contains("left /stereo/left/image_raw/compressed, right /stereo/right/image_raw/compressed, robot /robot/end_effector"),
        "the note says what was chosen: {stderr}"
    );
    let (a, b) = (commands(&first), commands(&replay));
    assert_eq!(a.len(), 120, "fixtures/paper has 120 frames");
    assert!(a.iter().any(|(c, _)| c != "null"), "the run issued commands");
    assert_eq!(
        a, b,
        "per-frame commands and skip reasons of the run and of its log's replay"
    );

    // A topic or a rotation given still wins over the log's own.
    let out = run(&[
        "process".as_ref(),
        log.as_os_str(),
        "--left-topic".as_ref(),
        "/stereo/left/annotated/compressed".as_ref(),
        "--rig-from-robot".as_ref(),
        "1,0,0,0,1,0,0,0,1".as_ref(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("left /stereo/left/annotated/compressed, right /stereo/right/image_raw/compressed")
            && !stderr.contains("from its /tf_static"),
        "{stderr}"
    );
}
