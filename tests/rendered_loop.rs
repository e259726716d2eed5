//! The closed loop with rendered images: every frame rendered, through the real
//! vision front end, self-calibration and mixed control; recorded runs replay exactly.

use stereoservo::config::AppConfig;
use stereoservo::control::ControllerKind;
use stereoservo::pipeline::process_recording;
use stereoservo::sim::closed_loop::{
    PRE_GRASP_R_STAR_MM, RecordTo, RenderScenario, RenderedRun, RenderedRunOptions, run_rendered,
};

fn run(name: &str, seed: u64, record: Option<RecordTo>) -> RenderedRun {
    let scn = RenderScenario::by_name(name).expect("scenario");
    let opts = RenderedRunOptions {
        seed,
        record,
        ..RenderedRunOptions::default()
    };
    run_rendered(
        &scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &opts,
        Vec::new(),
    )
    .expect("rendered run")
}

#[test]
fn paper_scenario_converges_within_12_steps_to_2_mm_over_several_seeds() {
    for seed in 0..3 {
        let r = run("paper", seed, None);
        let s = &r.simulation;
        assert!(s.converged, "seed {seed}: {s:?}");
        assert!(s.steps <= 12, "seed {seed}: {} steps", s.steps);
        assert!(
            s.final_true_error_mm <= 2.0,
            "seed {seed}: {} mm",
            s.final_true_error_mm
        );
        assert!(
            s.pbvs_from_step.is_some_and(|k| k >= 2),
            "seed {seed}: {:?}",
            s.pbvs_from_step
        );
        assert_eq!(
            r.report.summary.frames_used, r.report.summary.frames_total,
            "no frame may be lost"
        );
        assert!(
            r.report.summary.rig_changes.is_empty(),
            "seed {seed}: the rig never moved"
        );
    }
}

#[test]
fn the_other_scenarios_converge_too() {
    // The bars: ≤ 12 steps, ≤ 2 mm. Measured (seed 0): second-rig 12 steps /
    // 1.0 mm, distortion 12 / 1.3 mm, cluttered-jpeg 12 / 1.2 mm (seeds 0–9: at most 1.2,
    // 1.5 and 1.7 mm). Arrival is at an estimated 1 mm (PRE_GRASP_ARRIVAL_TOLERANCE_MM), so
    // the estimate's own error at arrival (≤ 0.7 mm here) has to stay under 1 mm.
    for name in ["second-rig", "distortion", "cluttered-jpeg"] {
        let r = run(name, 0, None);
        let s = &r.simulation;
        assert!(s.converged, "{name}: {s:?}");
        assert!(s.steps <= 12, "{name}: {} steps", s.steps);
        assert!(s.final_true_error_mm <= 2.0, "{name}: {} mm", s.final_true_error_mm);
        assert!(
            r.report.summary.rig_changes.is_empty(),
            "{name}: the rig never moved: {:?}",
            r.report.summary.rig_changes
        );
    }
}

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
fn cluttered_4_2_0_jpeg_keeps_centroids_and_r_pq_unbiased() {
    // `cluttered-jpeg` writes 4:2:0 q85 (2×2 chroma, what cameras write) with six
    // distractors and a ±20 % lighting ramp. The bars: centroid error median
    // ≤ 0.15 px for each marker, r_pq error median ≤ 2 mm over every frame with an
    // estimate. Measured (seeds 0–4): centroid medians P 0.042–0.051 px, Q 0.080–0.107 px,
    // r_pq 0.4–1.2 mm; the RGB unmixing gave 0.27 / 0.15 px and 1.9–2.9 mm.
    use stereoservo::evaluate::evaluate;
    use stereoservo::sim::render::{ChromaSampling, ImageEncoding};
    let scn = RenderScenario::by_name("cluttered-jpeg").expect("scenario");
    assert_eq!(
        scn.render.encoding,
        ImageEncoding::Jpeg {
            quality: 85,
            chroma: ChromaSampling::Half
        }
    );
    let r = run("cluttered-jpeg", 2, None);
    let s = &r.simulation;
    assert!(s.converged && s.steps <= 12, "{s:?}");
    let ev = evaluate(&r.report.summary, &r.truth, PRE_GRASP_R_STAR_MM);
    let (p, q) = (ev.centroids.target.median, ev.centroids.end_effector.median);
    assert!(p.is_some_and(|m| m <= 0.15), "target centroid median {p:?} px");
    assert!(q.is_some_and(|m| m <= 0.15), "end-effector centroid median {q:?} px");
    let rpq = ev.r_pq.norm_mm.median;
    assert!(rpq.is_some_and(|m| m <= 2.0), "r_pq median {rpq:?} mm");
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
