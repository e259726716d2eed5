//! The command line: exit codes and one-line errors.

use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stereoservo"))
}

fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
        .display()
        .to_string()
}

fn one_line(stderr: &[u8]) -> String {
    let text = String::from_utf8_lossy(stderr).to_string();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(!lines.is_empty(), "no error message");
    lines[0].to_string()
}

#[test]
fn process_on_the_bundled_recording_succeeds_with_skipped_frames() {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("out").join("s.json");
    let out = bin()
        .args(["process", &fixture("bad-input"), "--summary"])
        .arg(&summary)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("pairs/s") && stdout.contains("decode") && stdout.contains("segment"),
        "{stdout}"
    );
    assert!(stdout.contains("6 skipped"), "{stdout}");
    assert!(summary.exists());
}

#[test]
fn a_missing_recording_exits_2_with_one_line_naming_it() {
    let out = bin().args(["process", "/nonexistent/recording"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_line(&out.stderr);
    assert!(
        line.starts_with("error:") && line.contains("/nonexistent/recording"),
        "{line}"
    );
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1);
}

#[test]
fn an_unreadable_recording_json_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("recording.json"), "{ not json").unwrap();
    std::fs::write(
        dir.path().join("frames.csv"),
        "frame,t_s,left,right,robot_x_mm,robot_y_mm,robot_z_mm\n",
    )
    .unwrap();
    let out = bin().arg("process").arg(dir.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(one_line(&out.stderr).contains("recording.json"));
}

#[test]
fn an_mcap_with_no_readable_frame_exits_2_naming_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.mcap");
    // The magic, then a header record claiming 2^40 bytes in a 20-byte file.
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.push(0x01);
    bytes.extend_from_slice(&(1u64 << 40).to_le_bytes());
    bytes.extend_from_slice(b"abc");
    std::fs::write(&path, &bytes).unwrap();
    let out = bin().arg("process").arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_line(&out.stderr);
    assert!(
        line.contains("tiny.mcap") && line.contains("claims 1099511627776 bytes"),
        "{line}"
    );
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1);
}

#[test]
fn wrong_arguments_exit_2() {
    for args in [
        vec!["process"],
        vec!["simulate", "--controller", "nonsense"],
        vec!["simulate", "--noise-px", "abc"],
        vec!["simulate", "--render", "--scenario", "mars"],
        vec!["evaluate", "a.json", "b", "--r-star", "1,2"],
        vec!["frobnicate"],
    ] {
        let out = bin().args(&args).output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(!one_line(&out.stderr).is_empty());
    }
}

#[test]
fn a_bad_config_exits_2_naming_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("cfg.toml");
    std::fs::write(&cfg, "[control]\nmax_stp_mm = 3\n").unwrap();
    let out = bin()
        .args(["process", &fixture("bad-input"), "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_line(&out.stderr);
    assert!(line.contains("cfg.toml") && line.contains("max_stp_mm"), "{line}");
}

#[test]
fn simulate_prints_steps_error_and_takeover_and_writes_the_spec_summary() {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("s.json");
    let out = bin()
        .args([
            "simulate",
            "--controller",
            "mixed",
            "--noise-px",
            "1.0",
            "--seed",
            "7",
            "--summary",
        ])
        .arg(&summary)
        .output()
        .unwrap();
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("steps:") && stdout.contains("final true error:") && stdout.contains("PBVS"),
        "{stdout}"
    );
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(json["format"], "stereo-summary/1");
    assert!(json["simulation"]["steps"].as_u64().is_some());
    assert!(json["simulation"]["converged"].as_bool().unwrap());
}

#[test]
fn help_shows_an_example() {
    let out = bin().args(["process", "--help"]).output().unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("Example"));
}

#[test]
fn process_writes_both_logs_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let (rrd, mcap) = (
        dir.path().join("logs").join("run.rrd"),
        dir.path().join("logs").join("run.mcap"),
    );
    let out = bin()
        .args(["process", &fixture("bad-input"), "--rrd"])
        .arg(&rrd)
        .arg("--mcap")
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::metadata(&rrd).unwrap().len() > 1000);
    assert!(std::fs::metadata(&mcap).unwrap().len() > 1000);
    // A second run refuses to overwrite them.
    let again = bin()
        .args(["process", &fixture("bad-input"), "--mcap"])
        .arg(&mcap)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
}

/// The segments of an error line, "error: a: b: c" → ["a", "b", "c"].
fn causes(line: &str) -> Vec<&str> {
    line.strip_prefix("error: ")
        .unwrap_or_else(|| panic!("not an error line: {line}"))
        .split(": ")
        .collect()
}

#[test]
fn every_failure_is_one_line_that_prints_each_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let no_frames = dir.path().join("no-frames");
    std::fs::create_dir(&no_frames).unwrap();
    std::fs::copy(
        Path::new(&fixture("paper")).join("recording.json"),
        no_frames.join("recording.json"),
    )
    .unwrap();
    let bad_value = dir.path().join("bad.toml");
    std::fs::write(&bad_value, "[control]\nmax_step_mm = -1.0\n").unwrap();
    let not_mcap = dir.path().join("x.mcap");
    std::fs::write(&not_mcap, b"hello").unwrap();
    let s = |p: &Path| p.display().to_string();
    let paper = fixture("paper");
    let cases: Vec<Vec<String>> = vec![
        vec!["process".into(), "/nonexistent/recording".into()],
        vec!["process".into(), s(&no_frames)],
        vec![
            "process".into(),
            paper.clone(),
            "--config".into(),
            "/nonexistent/cfg.toml".into(),
        ],
        vec!["process".into(), paper.clone(), "--config".into(), s(&bad_value)],
        vec!["process".into(), s(&not_mcap)],
        vec!["evaluate".into(), "/nonexistent/s.json".into(), paper.clone()],
        vec!["evaluate".into(), format!("{paper}/truth.json"), paper.clone()],
    ];
    for args in cases {
        let out = bin().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
        let line = stderr.trim_end();
        let segments = causes(line);
        for (i, a) in segments.iter().enumerate() {
            assert!(
                !segments[i + 1..].contains(a),
                "{args:?}: \"{a}\" printed twice in: {line}"
            );
        }
    }
}

/// Copies a fixture folder (files and one level of sub-folders) to `to`.
fn copy_fixture(name: &str, to: &Path) {
    let from = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name);
    for entry in std::fs::read_dir(&from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            std::fs::create_dir_all(&dest).unwrap();
            for f in std::fs::read_dir(&p).unwrap() {
                let f = f.unwrap().path();
                std::fs::copy(&f, dest.join(f.file_name().unwrap())).unwrap();
            }
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

#[test]
fn bad_rows_of_frames_csv_are_skipped_frames_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    copy_fixture("paper", &rec);
    let csv = rec.join("frames.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // Line k + 2 holds frame k (the header is line 1).
    let set = |lines: &mut Vec<String>, frame: usize, cell: usize, value: &str| {
        let mut cells: Vec<String> = lines[frame + 1].split(',').map(str::to_string).collect();
        cells[cell] = value.to_string();
        lines[frame + 1] = cells.join(",");
    };
    set(&mut lines, 7, 4, "nan"); // line 9
    set(&mut lines, 30, 1, "0.40"); // line 32, after frame 29's t_s
    set(&mut lines, 41, 0, "40"); // line 43
    set(&mut lines, 45, 0, "abc"); // line 47: no frame number
    set(&mut lines, 50, 0, "45"); // line 52: 45 is free, but comes after 49
    let t29 = lines[30].split(',').nth(1).unwrap().to_string();
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();

    let summary = dir.path().join("s.json");
    let out = bin()
        .arg("process")
        .arg(&rec)
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("frames.csv line 47: frame \"abc\" is not a whole number"),
        "{stderr}"
    );
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(json["frames_total"], 119);
    let skipped: Vec<(u64, &str)> = frames
        .iter()
        .filter_map(|f| Some((f["frame"].as_u64()?, f["skipped"].as_str()?)))
        .collect();
    assert_eq!(
        skipped,
        vec![
            (7, "non-finite robot reading x_mm \"nan\" (line 9)"),
            (
                30,
                format!("t_s 0.40 before the previous row's {t29} (line 32)").as_str()
            ),
            (40, "duplicate frame number 40 (line 43)"),
            (45, "frame 45 out of order (after 49, line 52)"),
        ]
    );
    assert_eq!(json["frames_used"], 115);
    assert_eq!(json["calibration"]["valid"], true);
}

#[test]
fn an_unsupported_marker_colour_exits_2_with_one_line_naming_file_key_value_and_the_choices() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir(&rec).unwrap();
    copy_fixture("bad-input", &rec);
    let json = rec.join("recording.json");
    let text = std::fs::read_to_string(&json).unwrap();
    std::fs::write(&json, text.replace("\"yellow\"", "\"purple\"")).unwrap();
    let out = bin().arg("process").arg(&rec).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert_eq!(
        stderr.trim_end(),
        format!(
            "error: {}: markers.target \"purple\" is not a supported marker colour (supported: red, yellow, green, blue)",
            json.display()
        )
    );
}

/// Before: the error listed `photo` but not the `photo-NAME` it also accepts.
#[test]
fn an_unknown_scenario_lists_every_accepted_name() {
    let out = bin()
        .args(["simulate", "--render", "--scenario", "nowhere"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_line(&out.stderr);
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1, "{line}");
    assert!(line.contains("--scenario") && line.contains("nowhere"), "{line}");
    let listed: Vec<&str> = line.rsplit_once("one of ").map_or("", |(_, l)| l).split(", ").collect();
    let accepted = stereoservo::sim::accepted_scenario_names();
    assert_eq!(listed, accepted, "{line}");
    for name in [
        "photo-astronaut",
        "photo-chelsea",
        "photo-rocket",
        "bumped-rig",
        "pal-transit",
        "bumped-early",
    ] {
        assert!(accepted.iter().any(|a| a == name), "{name}");
    }
    for name in &accepted {
        assert!(
            stereoservo::sim::closed_loop::RenderScenario::by_name(name).is_some(),
            "{name} listed but not accepted"
        );
    }
}

/// Before: exit 1, "renderer: background photo chelseaa: No such file or directory", no
/// valid names.
#[test]
fn a_bad_render_photo_exits_2_with_one_line_listing_the_bundled_photographs() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("photo.toml");
    std::fs::write(&config, "[render.photo]\nimage = \"chelseaa\"\n").unwrap();
    let out = bin()
        .args(["simulate", "--render", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let line = one_line(&out.stderr);
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1, "{line}");
    assert!(
        line.contains("photo.toml") && line.contains("[render.photo] image") && line.contains("chelseaa"),
        "{line}"
    );
    for (name, _) in stereoservo::sim::render::BUNDLED_PHOTOS {
        assert!(line.contains(name), "{name} not listed: {line}");
    }
}

/// Before: a plain bag without --rig-from-robot ended "calibration: not valid" with no
/// word on what was missing. Given the rotation, nothing is added (and stdout is as before).
#[test]
fn a_plain_bag_without_its_rotation_says_the_rotation_is_missing() {
    let out = bin().args(["process", &fixture("ros2-bag")]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stdout.contains("calibration: not valid"), "{stdout}");
    let hint: Vec<&str> = stderr.lines().filter(|l| l.contains("--rig-from-robot")).collect();
    assert_eq!(hint.len(), 1, "{stderr}");
    assert!(
        hint[0].starts_with("note: ") && hint[0].contains("hand-eye rotation") && hint[0].contains("identity"),
        "{stderr}"
    );
    let out = bin()
        .args([
            "process",
            &fixture("ros2-bag"),
            "--rig-from-robot",
            "0,-1,0,0,0,-1,1,0,0",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("calibration: valid"));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("hand-eye rotation"));
}

/// Runs `process RECORDING [--config pre-grasp] --summary DIR/NAME.json`; returns the summary.
fn summary_of(recording: &str, pre_grasp: bool, dir: &Path, name: &str) -> std::path::PathBuf {
    let summary = dir.join(format!("{name}.json"));
    let mut cmd = bin();
    cmd.args(["process", &fixture(recording), "--summary"]).arg(&summary);
    if pre_grasp {
        cmd.args(["--config", &fixture("pre-grasp.toml")]);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    summary
}

/// `evaluate --json` of `args`; returns the final true error, mm, and stderr.
fn final_true_error(args: &[&str], dir: &Path) -> (f64, String) {
    let json = dir.join("ev.json");
    let out = bin()
        .arg("evaluate")
        .args(args)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    let ev: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (ev["final_error"]["true_error_mm"].as_f64().unwrap(), stderr)
}

/// Before: `evaluate` took r* = 0 unless told, so the README's distortion example
/// (`process fixtures/distortion --config fixtures/pre-grasp.toml`) reported a final true
/// error of 110.97 mm, the goal's own 110 mm and more; there was no way to give the run's
/// config.
#[test]
fn evaluate_takes_the_goal_from_the_config_the_run_used() {
    let dir = tempfile::tempdir().unwrap();
    let s = summary_of("distortion", true, dir.path(), "distortion");
    let (s, rec, cfg) = (s.to_str().unwrap(), fixture("distortion"), fixture("pre-grasp.toml"));
    // The fixture is a rendered pre-grasp approach, which ends within 2 mm of r* (the bar
    // every rendered approach is held to, README): scored against its goal it must be.
    let (e, stderr) = final_true_error(&[s, &rec, "--config", &cfg], dir.path());
    assert!(e <= 2.0, "final true error {e} mm against the config's r*");
    assert!(!stderr.contains("note: r*"), "{stderr}");
    // --r-star overrides the config; without either, r* = 0, and stderr says so. r* = 0 is
    // 110 mm from the goal, so the error is at least 110 − 2 mm (triangle inequality).
    let (e0, _) = final_true_error(&[s, &rec, "--config", &cfg, "--r-star", "0,0,0"], dir.path());
    let (e_default, stderr) = final_true_error(&[s, &rec], dir.path());
    assert!(e0 >= 108.0 && e_default == e0, "{e0} {e_default}");
    assert!(
        stderr.contains("note: r* = 0,0,0") && stderr.contains("--config"),
        "{stderr}"
    );
}

/// Before: a summary of fixtures/paper was scored against fixtures/distortion (both 120
/// frames of 640×480) as if it were its own, and the arguments swapped gave only
/// "fixtures/paper: Is a directory (os error 21)".
#[test]
fn evaluate_refuses_a_summary_of_another_recording_and_says_which_argument_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let paper = summary_of("paper", false, dir.path(), "paper");
    let refused = |args: &[&str]| {
        let out = bin().arg("evaluate").args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(err.lines().count(), 1, "{err}");
        err
    };
    let p = paper.to_str().unwrap();
    // Its own recording is scored.
    assert!(
        bin()
            .args(["evaluate", p, &fixture("paper")])
            .output()
            .unwrap()
            .status
            .success()
    );
    let err = refused(&[p, &fixture("distortion")]);
    assert!(err.contains("is not a summary of") && err.contains("target"), "{err}");
    // The same summary cut to 60 frames: its count is not the recording's 120.
    let mut cut: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&paper).unwrap()).unwrap();
    cut["frames"].as_array_mut().unwrap().truncate(60);
    cut["frames_total"] = 60.into();
    let cut_path = dir.path().join("cut.json");
    std::fs::write(&cut_path, serde_json::to_string(&cut).unwrap()).unwrap();
    let err = refused(&[cut_path.to_str().unwrap(), &fixture("paper")]);
    assert!(err.contains("60 frames") && err.contains("120"), "{err}");
    // Swapped: each message names the wrong argument and what it should be.
    let err = refused(&[&fixture("paper"), p]);
    assert!(
        err.contains("SUMMARY") && err.contains("fixtures/paper") && err.contains("swapped"),
        "{err}"
    );
    assert!(!err.contains("os error"), "{err}");
    let err = refused(&[p, p]);
    assert!(
        err.contains("RECORDING") && err.contains("summary JSON") && err.contains("swapped"),
        "{err}"
    );
}

/// Before: `experiments` showed nothing on a terminal while it ran (80 s at --seeds 20).
/// Run under a pseudo-terminal (`script`, util-linux/bsdutils): its stderr shows the bar,
/// out of 3 noise levels × 4 controllers + 1 depth seed = 13 runs at --seeds 1, and
/// stdout (redirected to a file) is what it is without a terminal.
#[test]
fn experiments_shows_progress_on_a_terminal_and_leaves_stdout_alone() {
    let dir = tempfile::tempdir().unwrap();
    let on_tty = dir.path().join("tty-stdout.txt");
    let cmd = format!(
        "'{}' experiments --seeds 1 > '{}'",
        env!("CARGO_BIN_EXE_stereoservo"),
        on_tty.display()
    );
    let out = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .output()
        .expect("script (util-linux) runs the command under a pseudo-terminal");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let terminal = String::from_utf8_lossy(&out.stdout);
    // Which counts are drawn depends on the bar's refresh rate; the total is in each.
    assert!(
        terminal.contains("/13"),
        "no progress bar on the terminal: {terminal:?}"
    );
    let plain = bin().args(["experiments", "--seeds", "1"]).output().unwrap();
    assert!(plain.status.success() && plain.stderr.is_empty());
    assert_eq!(std::fs::read(&on_tty).unwrap(), plain.stdout);
}

/// A reflection (det −1) and a matrix orthonormal to only 1e-2 given on the command
/// line: exit 2, the first line naming the flag, the value and what a rotation must be.
/// Before: `process` reported "[recording] rig_from_robot (--rig-from-robot)", not
/// saying which of the two was wrong; `run` did the same.
#[test]
fn a_command_line_rotation_that_is_not_one_exits_2_naming_the_flag() {
    let mut commands = vec![vec!["process".to_string(), fixture("ros2-bag")]];
    if cfg!(feature = "live") {
        commands.push(vec!["run".to_string(), "--max-seconds".to_string(), "1".to_string()]);
    }
    for base in commands {
        for bad in ["1,0,0,0,1,0,0,0,-1", "1.01,0,0,0,1,0,0,0,1"] {
            let out = bin()
                .args(&base)
                .arg(format!("--rig-from-robot={bad}"))
                .output()
                .unwrap();
            assert_eq!(out.status.code(), Some(2), "{base:?} {bad}");
            let line = one_line(&out.stderr);
            assert!(
                line.contains("--rig-from-robot") && line.contains(bad) && line.contains("not a rotation"),
                "{base:?}: {line}"
            );
            assert!(!line.contains("[recording]"), "{line}");
        }
    }
}

/// The same matrix in a configuration's `[recording]` table: exit 2, one line naming the
/// file and the key. Before: the line said "(--rig-from-robot)" although no flag was given.
#[test]
fn a_recording_table_rotation_that_is_not_one_exits_2_naming_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bag.toml");
    for (value, says) in [
        ("[1,0,0, 0,1,0, 0,0,-1]", "must be a rotation"),
        ("\"unkown\"", "unkown"),
        ("[1,0,0, 0,1,0, 0,0]", "rig_from_robot"),
    ] {
        std::fs::write(&config, format!("[recording]\nrig_from_robot = {value}\n")).unwrap();
        let out = bin()
            .args(["process", &fixture("ros2-bag"), "--config"])
            .arg(&config)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains("bag.toml") && err.contains("rig_from_robot") && err.contains(says),
            "{value}: {err}"
        );
        assert!(!err.contains("--rig-from-robot"), "{err}");
    }
}

/// "unknown" is a value of both: `--rig-from-robot unknown` and `[recording]
/// rig_from_robot = "unknown"` run (the plain bag then carries no rotation, and the
/// note about the identity is not given: the user said it is unknown). Before: exit 2.
#[test]
fn an_unknown_rotation_is_taken_on_the_command_line_and_in_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("unknown.toml");
    std::fs::write(&config, "[recording]\nrig_from_robot = \"unknown\"\n").unwrap();
    let flag = ["--rig-from-robot", "unknown"];
    let table = ["--config", config.to_str().unwrap()];
    for extra in [flag, table] {
        let out = bin()
            .args(["process", &fixture("ros2-bag")])
            .args(extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{extra:?}: {stderr}");
        assert!(!stderr.contains("read as the identity"), "{stderr}");
    }
}

#[cfg(unix)]
#[test]
fn a_reader_that_closes_the_output_early_ends_the_program_without_a_panic() {
    // `stereoservo simulate | head -3`: the reader goes away after the first lines. Before,
    // the next println! panicked ("failed printing to stdout: Broken pipe").
    use std::io::Read;
    use std::os::unix::process::ExitStatusExt;
    let mut child = bin()
        .args(["simulate", "--max-steps", "60"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    drop(child.stdout.take());
    let mut err = String::new();
    child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut err)
        .expect("stderr");
    let status = child.wait().expect("wait");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        status.success() || status.signal() == Some(libc::SIGPIPE),
        "{status:?}: {err}"
    );
}
