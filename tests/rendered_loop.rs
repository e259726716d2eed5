//! The closed loop with rendered images: every frame rendered, through the real
//! vision front end, self-calibration and mixed control; recorded runs replay exactly.

use stereoservo::config::AppConfig;
use stereoservo::pipeline::process_recording;
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario};

#[path = "support/rendered.rs"]
mod support;
use support::run_mixed as run;

// The convergence claims (≤ 12 steps, ≤ 2 mm, PBVS from step 3, no frame lost, no rig
// change) of every scenario, and the 4:2:0 bars of `cluttered-jpeg`, are held on seeds 0–4
// in `tests/readme_claims.rs`.

#[test]
fn a_recorded_run_replays_to_the_same_per_frame_estimates() {
    let dir = tempfile::tempdir().unwrap();
    for target in [
        RecordTo::Directory(dir.path().join("run")),
        RecordTo::Mcap(dir.path().join("run.mcap")),
    ] {
        let path = match &target {
            RecordTo::Directory(p) | RecordTo::Mcap(p) => p.clone(),
        };
        let live = run("paper", 5, Some(target));
        // The replay runs with the loop's goal: r*, the arrival tolerance and the excitation
        // of the pre-grasp scenarios.
        let mut cfg = AppConfig::default();
        RenderScenario::by_name("paper")
            .expect("scenario")
            .set_goal(&mut cfg.control);
        let replay = process_recording(&path, cfg.stages(), false, Vec::new(), None).expect("replay");
        let (a, b) = (&live.report.summary, &replay.summary);
        assert_eq!(a.frames.len(), b.frames.len(), "{}", path.display());
        for (fa, fb) in a.frames.iter().zip(&b.frames) {
            assert!(
                fa == fb,
                "{}: frame {} differs between the loop and its replay",
                path.display(),
                fa.frame
            );
        }
        assert_eq!(a.calibration, b.calibration);
    }
}

#[test]
fn fixtures_pre_grasp_toml_is_the_rendered_scenarios_goal() {
    // A live run or a replay with fixtures/pre-grasp.toml decides as the rendered loop does.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/pre-grasp.toml");
    let from_file = AppConfig::read(&path).expect("fixtures/pre-grasp.toml");
    for name in stereoservo::sim::closed_loop::SCENARIO_NAMES {
        let mut cfg = AppConfig::default();
        RenderScenario::by_name(name)
            .expect("scenario")
            .set_goal(&mut cfg.control);
        assert_eq!(cfg.control, from_file.control, "{name}");
    }
}
