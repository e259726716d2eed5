//! Filmed while it moves, second part: late robot readings. The rendered scenarios
//! `transit-lag1` and `transit-lag2` are `transit` (three frames in transit per move) with
//! every robot reading the pose of one or two frames earlier; `transit-blur` is
//! `transit-lag1` with the moving mark smeared by a shutter open the whole frame. From the recording alone
//! the lag is found to the frame, each reading is paired with the image it belongs to,
//! and the calibration and the loop meet the bars of the readings on time.
//!
//! Seeds 0–2 by default; `STEREOSERVO_LAG_SEEDS=10` for ten.

use stereoservo::config::AppConfig;
use stereoservo::pipeline::process_recording;
use stereoservo::recording::FRAME_RATE_HZ;
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario, RenderedRun};
use stereoservo::summary::Summary;

#[path = "support/filmed.rs"]
mod filmed;
#[path = "support/rendered.rs"]
mod support;
use filmed::{replay, settled_r_pq};

fn seeds() -> u64 {
    filmed::seeds("STEREOSERVO_LAG_SEEDS", 3)
}

/// One rendered run of `scn` with the mixed controller, recorded into `rec`.
fn run(scn: &RenderScenario, seed: u64, rec: &std::path::Path) -> RenderedRun {
    support::run_scenario(scn, seed, Some(RecordTo::Directory(rec.to_path_buf())))
}

/// The lag a summary reports, in frames of the recording's 25 Hz (to the microsecond:
/// the summary rounds it so).
fn lag_frames(s: &Summary) -> Option<f64> {
    s.calibration.robot_lag_s.map(|l| l * FRAME_RATE_HZ)
}

/// Before: there were no scenarios `transit-lag1` / `transit-lag2` (by_name None), and
/// the summary had no `robot_lag_s`. With the readings paired as they come (the lag given
/// as 0, what the code did before), `transit-lag1` and `transit-lag2` ran the 60 steps of
/// `simulate` without converging, 40 mm from the goal, the calibration invalid at the end.
/// The bars are the issue's: the lag found to the frame; valid by the first half of the
/// run, r_pq on settled frames median ≤ 2 mm and p95 ≤ 5 mm; ≤ 12 steps to ≤ 2 mm; and
/// the recording alone gives the loop's frames.
#[test]
fn late_readings_are_paired_with_their_images_and_the_loop_converges() {
    // `transit-blur`: `transit-lag1` filmed with the shutter open the whole frame, the
    // moving mark smeared over 40 ms of its path (up to 13 px a frame on the first moves).
    for (name, lag) in [("transit-lag1", 1usize), ("transit-lag2", 2), ("transit-blur", 1)] {
        let scn = RenderScenario::by_name(name).expect("scenario");
        assert_eq!((scn.transit_frames, scn.reading_lag_frames), (3, lag));
        for seed in 0..seeds() {
            let dir = tempfile::tempdir().unwrap();
            let rec = dir.path().join("run");
            let run = run(&scn, seed, &rec);
            let sim = &run.simulation;
            assert!(sim.converged && sim.steps <= 12, "{name} seed {seed}: {sim:?}");
            assert!(sim.final_true_error_mm <= 2.0, "{name} seed {seed}: {sim:?}");
            let live = &run.report.summary;
            assert!(
                live.frames.iter().all(|f| !f.moving || f.command_robot_mm.is_none()),
                "{name} seed {seed}: a command in transit"
            );
            let s = replay(&scn, AppConfig::default(), &rec);
            assert_eq!(s.frames.len(), live.frames.len(), "{name} seed {seed}");
            for (a, b) in live.frames.iter().zip(&s.frames) {
                assert!(a == b, "{name} seed {seed}: frame {} differs in the replay", a.frame);
            }
            let found = lag_frames(&s).expect("robot_lag_s");
            assert!(
                (found - lag as f64).abs() < 1e-3,
                "{name} seed {seed}: lag {found} frames"
            );
            assert!(s.calibration.valid, "{name} seed {seed}");
            // Every move is filmed three times in transit, and those frames (paired with
            // their own, later readings) are moving; the settled ones are not.
            let moving = s.frames.iter().filter(|f| f.moving).count();
            assert_eq!(moving, 3 * sim.steps, "{name} seed {seed}");
            // Smeared or not, each mark in transit is measured.
            assert!(
                s.frames
                    .iter()
                    .filter(|f| f.moving)
                    .all(|f| f.end_effector_px.is_some()),
                "{name} seed {seed}: a frame in transit without its mark"
            );
            let (median, p95, first) = settled_r_pq(&s, &rec);
            eprintln!(
                "{name} seed {seed}: lag {found:.0} frames; {} steps to {:.2} mm; valid from frame {first} of {}; settled r_pq median {median:.2} p95 {p95:.2} mm; {moving} moving",
                sim.steps,
                sim.final_true_error_mm,
                s.frames.len()
            );
            assert!(first <= s.frames.len() / 2, "{name} seed {seed}: valid from {first}");
            assert!(
                median <= 2.0 && p95 <= 5.0,
                "{name} seed {seed}: median {median}, p95 {p95}"
            );
        }
    }
}

/// The lag of 0–3 frames is found to the frame from the recordings: filmed in transit
/// (3 frames per move) with readings on time and 3 frames late, and stop-and-go with the
/// readings 2 frames late. Before: no lag was estimated (nothing wrote `robot_lag_s`).
#[test]
fn a_lag_of_0_to_3_frames_is_found_to_the_frame() {
    let transit = RenderScenario::by_name("transit").expect("scenario");
    let cases = [
        ("transit", transit.clone()),
        (
            "transit, lag 3",
            RenderScenario {
                reading_lag_frames: 3,
                ..transit
            },
        ),
        (
            "paper, lag 2",
            RenderScenario {
                reading_lag_frames: 2,
                ..RenderScenario::by_name("paper").expect("scenario")
            },
        ),
    ];
    for (what, scn) in cases {
        for seed in 0..seeds() {
            let dir = tempfile::tempdir().unwrap();
            let rec = dir.path().join("run");
            let sim = run(&scn, seed, &rec).simulation;
            let s = replay(&scn, AppConfig::default(), &rec);
            let found = lag_frames(&s).expect("robot_lag_s");
            let (median, p95, _) = settled_r_pq(&s, &rec);
            eprintln!(
                "{what} seed {seed}: lag {found:.0} frames; {} steps to {:.2} mm; settled r_pq median {median:.2} p95 {p95:.2} mm",
                sim.steps, sim.final_true_error_mm
            );
            let lag = scn.reading_lag_frames as f64;
            assert!((found - lag).abs() < 1e-3, "{what} seed {seed}: lag {found} frames");
            assert!(
                sim.converged && sim.final_true_error_mm <= 2.0,
                "{what} seed {seed}: {sim:?}"
            );
        }
    }
}

/// `[recording] robot_lag_s` gives the lag: it is used as it is (not estimated) and
/// reported. Given right, the recording meets the bars; given as 0 on readings 2 frames
/// late, it is reported as 0 (what was given), not what the moves show.
#[test]
fn a_given_lag_is_used_and_reported() {
    let scn = RenderScenario::by_name("transit-lag2").expect("scenario");
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run");
    run(&scn, 0, &rec);
    let given = |lag_s: f64| {
        let mut cfg = AppConfig::default();
        cfg.recording.robot_lag_s = Some(lag_s);
        replay(&scn, cfg, &rec)
    };
    let right = given(0.08);
    assert_eq!(right.calibration.robot_lag_s, Some(0.08));
    assert!(right.calibration.valid);
    let (median, p95, first) = settled_r_pq(&right, &rec);
    assert!(
        first <= right.frames.len() / 2 && median <= 2.0 && p95 <= 5.0,
        "{median} {p95} {first}"
    );
    assert_eq!(given(0.0).calibration.robot_lag_s, Some(0.0));
}

/// A recording with readings on time and no frame in transit reports no lag: its summary
/// is what it was (the bundled stop-and-go recording).
#[test]
fn a_stop_and_go_recording_on_time_reports_no_lag() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let s = process_recording(
        &root.join("fixtures/paper"),
        AppConfig::default().stages(),
        false,
        Vec::new(),
        None,
    )
    .expect("fixtures/paper")
    .summary;
    assert_eq!(s.calibration.robot_lag_s, None);
    assert!(s.frames.iter().all(|f| !f.moving));
}
