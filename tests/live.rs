//! End to end over Zenoh: `stereoservo plant` (the rendered simulator as the robot) and
//! `stereoservo run` as two processes on 127.0.0.1, a free port each time. Every wait is
//! bounded (a hang guard, not a timing assertion) and every child is killed in `Drop`.
#![cfg(feature = "live")]

use std::path::Path;
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "support/live.rs"]
mod support;
use support::{BIN, Guard, HANG_GUARD, RIG_FROM_ROBOT, free_port, publish_lockstep};

/// The tests run one at a time (each starts real-time processes; the machine has 2 cores).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
        .display()
        .to_string()
}

fn read_json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// `run` listening on `port`, with the rendered scenarios' goal (fixtures/pre-grasp.toml).
fn run_args(port: u16, summary: &Path, extra: &[&str]) -> Vec<String> {
    run_args_rotation(port, summary, extra, Some(RIG_FROM_ROBOT))
}

/// [`run_args`] with `--rig-from-robot` as given (`None`: not given at all).
fn run_args_rotation(port: u16, summary: &Path, extra: &[&str], rotation: Option<&str>) -> Vec<String> {
    let mut a = s(&["run", "--zenoh-listen"]);
    a.push(format!("tcp/127.0.0.1:{port}"));
    if let Some(r) = rotation {
        a.extend(s(&["--rig-from-robot", r]));
    }
    a.push("--config".into());
    a.push(fixture("pre-grasp.toml"));
    a.push("--summary".into());
    a.push(summary.display().to_string());
    a.extend(s(extra));
    a
}

fn plant_args(port: u16, scenario: &str, seed: u64, report: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = s(&["plant", "--zenoh-connect"]);
    a.push(format!("tcp/127.0.0.1:{port}"));
    a.extend(s(&["--scenario", scenario, "--seed"]));
    a.push(seed.to_string());
    a.push("--report".into());
    a.push(report.display().to_string());
    a.extend(s(extra));
    a
}

struct Outcome {
    run_status: ExitStatus,
    plant_status: ExitStatus,
    summary: Value,
    report: Value,
    log: String,
}

/// One approach: `run` first, then the plant; both must end by themselves.
fn approach(dir: &Path, scenario: &str, seed: u64, plant_extra: &[&str]) -> Outcome {
    approach_rotation(dir, scenario, seed, plant_extra, Some(RIG_FROM_ROBOT))
}

/// [`approach`] with `run` told `rotation` (`None`: no `--rig-from-robot`).
fn approach_rotation(dir: &Path, scenario: &str, seed: u64, plant_extra: &[&str], rotation: Option<&str>) -> Outcome {
    let port = free_port();
    let (summary, report) = (
        dir.join(format!("{scenario}-{seed}-summary.json")),
        dir.join(format!("{scenario}-{seed}-plant.json")),
    );
    let mut run = Guard::spawn(
        "run",
        &run_args_rotation(port, &summary, &["--max-seconds", "90"], rotation),
    );
    let mut plant = Guard::spawn(
        "plant",
        &plant_args(
            port,
            scenario,
            seed,
            &report,
            &[&["--max-seconds", "90"], plant_extra].concat(),
        ),
    );
    let (run_status, run_log) = run.wait(HANG_GUARD);
    let (plant_status, plant_log) = plant.wait(Duration::from_secs(10));
    let log = format!("{run_log}\n{plant_log}");
    Outcome {
        run_status,
        plant_status,
        summary: read_json(&summary),
        report: read_json(&report),
        log,
    }
}

/// The target: ≤ 12 steps and ≤ 2 mm final true error (plant's truth).
fn assert_converged(o: &Outcome, what: &str) {
    assert_eq!(o.run_status.code(), Some(0), "{what}: run exit\n{}", o.log);
    assert_eq!(o.plant_status.code(), Some(0), "{what}: plant exit\n{}", o.log);
    let steps = o.report["steps"].as_u64().expect("steps");
    let err = o.report["final_true_error_mm"].as_f64().expect("error");
    assert!((1..=12).contains(&steps), "{what}: {steps} steps\n{}", o.log);
    eprintln!(
        "{what}: {steps} steps, final true error {err:.3} mm, latency p50 {} ms p99 {} ms",
        o.summary["live"]["latency_ms"]["p50"], o.summary["live"]["latency_ms"]["p99"]
    );
    assert!(err <= 2.0, "{what}: final true error {err} mm\n{}", o.log);
    assert_eq!(o.summary["format"], "stereo-summary/1");
    assert_eq!(o.summary["live"]["ended"], "arrived");
    assert!(
        o.summary["live"]["latency_ms"]["p99"].as_f64().is_some(),
        "{}",
        o.summary["live"]
    );
    // Every published command reached the plant, and the plant counted each step it made.
    assert!(o.report["commands_received"].as_u64().unwrap() >= steps);
}

fn seeds(scenario: &str) {
    let dir = tempfile::tempdir().unwrap();
    // Two approaches at a time (two processes each, on two cores).
    for pair in [[0u64, 1], [2, 3], [4, 5]] {
        let handles: Vec<_> = pair
            .iter()
            .copied()
            .filter(|s| *s < 5)
            .map(|seed| {
                let (d, sc) = (dir.path().to_path_buf(), scenario.to_string());
                std::thread::spawn(move || (seed, approach(&d, &sc, seed, &[])))
            })
            .collect();
        for h in handles {
            let (seed, o) = h.join().expect("approach thread");
            assert_converged(&o, &format!("{scenario} seed {seed}"));
        }
    }
}

#[test]
fn paper_converges_over_zenoh_for_five_seeds() {
    let _serial = serial();
    seeds("paper");
}

#[test]
fn paper_converges_over_zenoh_with_no_rotation_given() {
    // No --rig-from-robot: the rotation is unknown, found from three exploratory moves of
    // 30 mm and refined; the bar for it is 16 steps with the exploration.
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let o = approach_rotation(dir.path(), "paper", 0, &[], None);
    assert_eq!(o.run_status.code(), Some(0), "run exit\n{}", o.log);
    let steps = o.report["steps"].as_u64().expect("steps");
    let err = o.report["final_true_error_mm"].as_f64().expect("error");
    eprintln!("paper, no rotation given: {steps} steps, final true error {err:.3} mm");
    assert!(
        (4..=16).contains(&steps) && err <= 2.0,
        "{steps} steps, {err} mm\n{}",
        o.log
    );
    assert_eq!(o.summary["live"]["ended"], "arrived");
}

#[test]
fn cluttered_jpeg_converges_over_zenoh_for_five_seeds() {
    let _serial = serial();
    // The 2 mm. In process (`simulate --render --scenario cluttered-jpeg`, seeds
    // 0–9) the final true error is 0.8–1.7 mm in 12 steps: arrival is at an estimated 1 mm
    // (fixtures/pre-grasp.toml), and on 4:2:0 JPEG frames the estimate's own error at
    // arrival is under 1 mm.
    seeds("cluttered-jpeg");
}

#[test]
fn a_hidden_mark_makes_holds_then_the_approach_resumes_and_arrives() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let o = approach(dir.path(), "paper", 0, &["--hide-mark", "40:10"]);
    assert_converged(&o, "hidden mark");
    assert_eq!(o.report["frames_hidden"], 10);
    let frames = o.summary["frames"].as_array().unwrap();
    let lost = frames
        .iter()
        .filter(|f| f["skipped"].as_str().is_some_and(|r| !r.is_empty()))
        .count();
    assert!(lost >= 10, "{lost} frames skipped\n{}", o.log);
}

#[test]
fn killing_the_plant_makes_a_watchdog_hold_and_ends_with_exit_3() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (dir.path().join("summary.json"), dir.path().join("plant.json"));
    let mut run = Guard::spawn(
        "run",
        &run_args(port, &summary, &["--max-seconds", "60", "--lost-after", "1"]),
    );
    let mut plant = Guard::spawn(
        "plant",
        &plant_args(port, "paper", 0, &report, &["--max-seconds", "60"]),
    );
    // Wait for the first frames to reach `run` (its MCAP-free summary is written only at
    // the end, so give the plant a few seconds of frames).
    std::thread::sleep(Duration::from_secs(3));
    plant.kill();
    let killed_at = Instant::now();
    let (status, log) = run.wait(HANG_GUARD);
    let took = killed_at.elapsed();
    assert_eq!(status.code(), Some(3), "{log}");
    let live = &read_json(&summary)["live"];
    assert!(live["watchdog_holds"].as_u64().unwrap() >= 1, "{live}");
    assert_eq!(live["ended"], "lost source", "{live}");
    // --lost-after 1 + 1 s, with a generous margin for a loaded machine (hang guard).
    assert!(
        took < Duration::from_secs(10),
        "run took {took:?} to end after the plant was killed"
    );
}

#[test]
fn run_started_before_the_plant_waits_then_works_and_max_seconds_without_plant_ends_with_3() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    // No plant at all: the bounded wait ends with exit 3 and a summary.
    let port = free_port();
    let summary = dir.path().join("alone.json");
    let mut run = Guard::spawn("run", &run_args(port, &summary, &["--max-seconds", "1"]));
    let (status, log) = run.wait(HANG_GUARD);
    assert_eq!(status.code(), Some(3), "{log}");
    let alone = read_json(&summary);
    assert_eq!(alone["frames_total"], 0);
    assert_eq!(alone["live"]["ended"], "max seconds");
    // `run` first, the plant 2 s later: the run waits, then the approach arrives.
    let port = free_port();
    let (summary, report) = (dir.path().join("late.json"), dir.path().join("late-plant.json"));
    let mut run = Guard::spawn("run", &run_args(port, &summary, &["--max-seconds", "90"]));
    std::thread::sleep(Duration::from_secs(2));
    let mut plant = Guard::spawn(
        "plant",
        &plant_args(port, "paper", 1, &report, &["--max-seconds", "90"]),
    );
    let (status, log) = run.wait(HANG_GUARD);
    let (plant_status, plant_log) = plant.wait(Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "{log}\n{plant_log}");
    assert_eq!(plant_status.code(), Some(0), "{plant_log}");
    assert_eq!(read_json(&report)["arrived"], true);
}

#[test]
fn sigterm_ends_the_run_with_a_final_hold_exit_3_and_a_summary() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let summary = dir.path().join("term.json");
    let mut run = Guard::spawn("run", &run_args(port, &summary, &["--max-seconds", "60"]));
    // Listen to the run's status as a peer: the final hold must come.
    let session = stereoservo::live::ZenohOptions {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    }
    .open()
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let _sub = {
        use zenoh::Wait;
        session
            .declare_subscriber(stereoservo::live::messages::STATUS_KEY)
            .callback(move |sample| {
                let _ = tx.send(sample.payload().to_bytes().to_vec());
            })
            .wait()
            .unwrap()
    };
    std::thread::sleep(Duration::from_secs(2));
    let pid = run.pid().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let (status, log) = run.wait(HANG_GUARD);
    assert_eq!(status.code(), Some(3), "{log}");
    let live = &read_json(&summary)["live"];
    assert_eq!(live["ended"], "signal", "{live}");
    let hold = rx.recv_timeout(Duration::from_secs(5)).expect("the final hold");
    let hold = stereoservo::live::messages::decode_status(&hold).unwrap();
    assert_eq!((hold.mode.as_str(), hold.moving, hold.frame), ("hold", false, None));
    assert!(hold.reason.unwrap_or_default().contains("signal"));
}

#[test]
fn bad_live_arguments_exit_2_with_one_line() {
    let _serial = serial();
    let out = Command::new(BIN)
        .args(["run", "--zenoh-listen", "127.0.0.1:7447", "--max-seconds", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("127.0.0.1:7447") && err.lines().count() == 1, "{err}");
    let out = Command::new(BIN)
        .args(["plant", "--scenario", "nowhere"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
}

/// Before: `tcp/127.0.0.1:notaport` passed the flag check, and zenoh::open refused it with
/// exit 1 and a source path of zenoh-link-commons; `plant --scenario` listed `photo` but
/// not the `photo-NAME` it also accepts.
#[test]
fn a_bad_endpoint_or_scenario_exits_2_with_one_line_naming_flag_value_and_choices() {
    let _serial = serial();
    for flag in ["--zenoh-listen", "--zenoh-connect"] {
        let out = Command::new(BIN)
            .args(["run", flag, "tcp/127.0.0.1:notaport", "--max-seconds", "1"])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{flag}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(flag) && err.contains("tcp/127.0.0.1:notaport"), "{err}");
        assert!(!err.contains(".rs:") && !err.contains(".cargo"), "{err}");
    }
    let out = Command::new(BIN)
        .args(["plant", "--scenario", "nowhere"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    let listed = err.rsplit_once("one of ").map_or("", |(_, l)| l.trim());
    let listed: Vec<&str> = listed.split(", ").collect();
    // Every name `simulate --render` accepts, the bumped ones too (the plant scripts
    // their retreat and the rig's move).
    for name in stereoservo::sim::accepted_scenario_names() {
        assert!(listed.contains(&name.as_str()), "{name} in {err}");
    }
    assert!(
        listed.contains(&"photo-rocket") && listed.contains(&"bumped-rig"),
        "{err}"
    );
}

/// The contract the Python peer (tools/live_peer.py) checks, from Rust: `fixtures/paper`
/// published frame by frame (pose, left, right, each stamped at the frame), waiting for
/// that frame's status before the next; the per-frame commands of `run` equal those of
/// `process` on the recording, and each decision comes as increment, target, status.
#[test]
fn a_peer_publishing_fixtures_paper_gets_the_commands_of_process() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/paper");
    let expected = stereoservo::process_recording(
        &paper,
        stereoservo::AppConfig::default().stages(),
        false,
        Vec::new(),
        None,
    )
    .unwrap()
    .summary;
    let port = free_port();
    let summary = dir.path().join("peer.json");
    let mut args = s(&["run", "--zenoh-listen"]);
    args.push(format!("tcp/127.0.0.1:{port}"));
    args.extend(s(&[
        "--rig-from-robot",
        RIG_FROM_ROBOT,
        "--lost-after",
        "1",
        "--max-seconds",
        "100",
    ]));
    args.extend(["--summary".to_string(), summary.display().to_string()]);
    let mut run = Guard::spawn("run", &args);

    let peer = publish_lockstep(port, &paper);
    let (status, log) = run.wait(HANG_GUARD);
    // Exit 0 on arrival; else the source is lost after the last frame.
    assert_eq!(status.code(), Some(if peer.arrived { 0 } else { 3 }), "{log}");
    let live: stereoservo::summary::Summary = serde_json::from_value(read_json(&summary)).unwrap();
    // One summary frame per frame published, no more, no fewer: up to the arrival, else
    // every frame of the recording.
    assert!(peer.published > 0);
    if !peer.arrived {
        assert_eq!(peer.published, expected.frames.len(), "{log}");
    }
    assert_eq!(live.frames.len(), peer.published, "{log}");
    // Positions travel in metres: mm → m → mm rounds in the last bits only.
    let tol_mm = 1e-9;
    for (a, b) in live.frames.iter().zip(&expected.frames) {
        assert_eq!(a.skipped, b.skipped, "frame {}", b.frame);
        match (a.command_robot_mm, b.command_robot_mm) {
            (Some(x), Some(y)) => {
                assert!(
                    x.iter().zip(&y).all(|(p, q)| (p - q).abs() <= tol_mm),
                    "frame {}: {x:?} vs {y:?}",
                    b.frame
                );
                let u = peer.increments[&b.frame];
                // The published increment (metres on the wire) is the command.
                assert!(
                    (0..3).all(|k| (u[k] - y[k]).abs() <= 1e-6),
                    "frame {}: {u:?} vs {y:?}",
                    b.frame
                );
            }
            (x, y) => assert_eq!(x.is_some(), y.is_some(), "frame {}: {x:?} vs {y:?}", b.frame),
        }
    }
}

/// Filmed while it moves, over Zenoh: the plant films each move (`--transit-frames 3`)
/// and publishes the pose late (`--reading-lag-frames`); `run` finds the lag from the
/// moves (its summary's `calibration.robot_lag_s`, over the frame period the stamps give,
/// to the frame) and meets the bars of the readings on time (≤ 12 steps, ≤ 2 mm). Before:
/// the plant refused a scenario with frames in transit and had neither flag.
#[test]
fn transit_with_late_readings_converges_over_zenoh() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    for (scenario, lag, extra) in [
        ("transit-lag1", 1.0, &[][..]),
        // The same filmed with the shutter open the whole frame (motion blur).
        ("transit-blur", 1.0, &[][..]),
        (
            "paper",
            2.0,
            &["--transit-frames", "3", "--reading-lag-frames", "2"][..],
        ),
    ] {
        let o = approach(dir.path(), scenario, 0, extra);
        let what = format!("{scenario} {extra:?}");
        assert_converged(&o, &what);
        let found = o.summary["calibration"]["robot_lag_s"].as_f64().expect("robot_lag_s");
        // In frames of the plant's own period (its wall time over the frames it published:
        // 40 ms at --fps 25 when it keeps up, longer on a loaded machine, where a late tick
        // moves the grid); its start-up is in the wall time too, a few per cent of it, far
        // less than the half frame that would round to another lag.
        let period = o.report["wall_s"].as_f64().unwrap() / o.report["frames_published"].as_f64().unwrap();
        let frames = found / period;
        eprintln!(
            "{what}: robot_lag_s {found} ({frames:.2} frames of {:.1} ms); frames dropped {}",
            period * 1e3,
            o.summary["live"]["frames_dropped"]
        );
        assert!((frames - lag).abs() < 0.5, "{what}: lag {found} s\n{}", o.log);
        let moving = o.summary["frames"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|f| f["moving"] == true)
            .count();
        assert!(
            moving >= 3 * o.report["steps"].as_u64().unwrap() as usize,
            "{what}: {moving} moving"
        );
    }
}

/// A rig bumped between two approaches, live: `plant --scenario bumped-rig…` plays the
/// first approach, backs the arm away 300 mm in three scripted moves, moves the rig with
/// the last of them (30, −20, 90 mm; 100 mm the other way; or the first turned 3° about
/// its Y axis; or four frames after the arm has stopped, the robot still) and lets the
/// second approach follow; `run --approaches 2` servoes both.
/// The bars: one rig change, each approach ≤ 12 steps, ≤ 2 mm at the end, and the final
/// calibration the moved rig's (p6 within 1 %). Before: the plant refused the bumped
/// scenarios, and `run` ended at the first arrival.
#[test]
fn a_rig_bumped_between_two_approaches_is_recalibrated_over_zenoh() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    for scenario in ["bumped-rig", "bumped-rig-turned", "bumped-rig-still"] {
        let port = free_port();
        let (summary, report) = (
            dir.path().join(format!("{scenario}-summary.json")),
            dir.path().join(format!("{scenario}-plant.json")),
        );
        let mut run = Guard::spawn(
            "run",
            &run_args(port, &summary, &["--max-seconds", "120", "--approaches", "2"]),
        );
        let mut plant = Guard::spawn(
            "plant",
            &plant_args(port, scenario, 0, &report, &["--max-seconds", "120"]),
        );
        let (run_status, run_log) = run.wait(HANG_GUARD);
        let (plant_status, plant_log) = plant.wait(Duration::from_secs(10));
        let log = format!("{run_log}\n{plant_log}");
        let (summary, report) = (read_json(&summary), read_json(&report));
        assert_eq!(run_status.code(), Some(0), "{scenario}: run exit\n{log}");
        assert_eq!(plant_status.code(), Some(0), "{scenario}: plant exit\n{log}");
        let approaches: Vec<u64> = report["approach_steps"]
            .as_array()
            .expect("approach_steps")
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        let err = report["final_true_error_mm"].as_f64().expect("error");
        let changes = summary["rig_changes"].as_array().expect("rig_changes");
        let p6 = summary["calibration"]["p"][5]
            .as_f64()
            .expect("a valid calibration at the end");
        let true_p6 = report["true_p"][5].as_f64().expect("true_p");
        eprintln!(
            "{scenario}: steps per approach {approaches:?}, {} retreat moves, final true error {err:.3} mm, rig changes {changes:?}, p6 {p6:.3} against {true_p6:.3}",
            report["retreat_moves"]
        );
        assert_eq!(report["retreat_moves"], 3, "{scenario}\n{log}");
        assert!(
            approaches.len() == 2 && approaches.iter().all(|&n| (1..=12).contains(&n)),
            "{scenario}: {approaches:?}\n{log}"
        );
        assert!(err <= 2.0, "{scenario}: final true error {err} mm\n{log}");
        assert_eq!(changes.len(), 1, "{scenario}: {changes:?}");
        assert!(
            (p6 / true_p6 - 1.0).abs() <= 0.01,
            "{scenario}: p6 {p6} against {true_p6}"
        );
        assert_eq!(summary["live"]["ended"], "arrived");
    }
}
