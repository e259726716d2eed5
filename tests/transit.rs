//! Filmed while it moves, first part: the rendered scenario `transit` films
//! three frames in transit per move (the paper's geometry, progressive frames, square
//! pixels, readings on time). From its recording alone the stations are found, the frames
//! in transit are marked `moving` and kept out of the calibration, and the loop converges.
//!
//! Seeds 0–2 by default; `STEREOSERVO_TRANSIT_SEEDS=10` for ten.

use stereoservo::config::AppConfig;
use stereoservo::evaluate::true_r_pq;
use stereoservo::pipeline::process_recording;
use stereoservo::recording::{RecordingSource, open_recording};
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario};

#[path = "support/rendered.rs"]
mod support;

fn seeds() -> u64 {
    std::env::var("STEREOSERVO_TRANSIT_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
}

/// The q-quantile of `v` (nearest rank).
fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// Before: there was no scenario `transit` (the loop could not film a move), and with
/// frames in transit each reading was a station of its own (see
/// `calibration::online::tests`). The bars are the issue's: valid by the first half of
/// the run, r_pq on settled frames median ≤ 2 mm and p95 ≤ 5 mm; ≤ 12 steps to ≤ 2 mm.
#[test]
fn a_run_filmed_in_transit_calibrates_from_its_settled_frames_and_converges() {
    let scn = RenderScenario::by_name("transit").expect("scenario transit");
    assert_eq!(scn.transit_frames, 3);
    let mut cfg = AppConfig::default();
    scn.set_goal(&mut cfg.control);
    for seed in 0..seeds() {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("run");
        let run = support::run_mixed("transit", seed, Some(RecordTo::Directory(rec.clone())));
        let sim = &run.simulation;
        eprintln!("seed {seed}: {sim:?}");
        assert!(sim.converged && sim.steps <= 12, "seed {seed}: {sim:?}");
        assert!(sim.final_true_error_mm <= 2.0, "seed {seed}: {sim:?}");
        let live = &run.report.summary;
        // Every move is filmed three times, and those frames are moving, not skipped.
        let moving = live.frames.iter().filter(|f| f.moving).count();
        assert_eq!(moving, 3 * sim.steps, "seed {seed}");
        assert!(live.frames.iter().all(|f| f.skipped.is_none()), "seed {seed}");
        // Commands only at settled stations.
        assert!(
            live.frames.iter().all(|f| !f.moving || f.command_robot_mm.is_none()),
            "seed {seed}"
        );

        // The recording alone: the same stations, the same frames.
        let replay = process_recording(&rec, cfg.stages(), false, Vec::new(), None).expect("replay");
        let s = &replay.summary;
        assert_eq!(s.frames.len(), live.frames.len(), "seed {seed}");
        for (a, b) in live.frames.iter().zip(&s.frames) {
            assert!(
                a == b,
                "seed {seed}: frame {} differs between the loop and its replay",
                a.frame
            );
        }
        assert!(s.calibration.valid, "seed {seed}");
        let first = s
            .frames
            .iter()
            .position(|f| f.r_pq_rig_mm.is_some())
            .expect("r_pq once valid");
        assert!(
            first <= s.frames.len() / 2,
            "seed {seed}: valid from frame {first} of {}",
            s.frames.len()
        );
        // Frames in transit keep their centroids and their r_pq once the calibration is valid.
        for f in s.frames[first..].iter().filter(|f| f.moving) {
            assert!(
                f.end_effector_px.is_some() && f.target_px.is_some(),
                "seed {seed}: frame {}",
                f.frame
            );
            assert!(f.r_pq_rig_mm.is_some(), "seed {seed}: frame {}", f.frame);
        }
        let opened = open_recording(&rec).unwrap();
        let truth = opened.truth().expect("truth.json");
        let error = |f: &stereoservo::summary::FrameSummary| {
            let r = f.r_pq_rig_mm?;
            let tf = truth.frames.iter().find(|t| t.frame == f.frame)?;
            let t = true_r_pq(truth, tf);
            Some((0..3).map(|k| (r[k] - t[k]).powi(2)).sum::<f64>().sqrt())
        };
        let mut settled: Vec<f64> = s.frames.iter().filter(|f| !f.moving).filter_map(error).collect();
        let mut in_transit: Vec<f64> = s.frames.iter().filter(|f| f.moving).filter_map(error).collect();
        let (median, p95) = (quantile(&mut settled, 0.5), quantile(&mut settled, 0.95));
        eprintln!(
            "seed {seed}: valid from frame {first} of {}; r_pq settled median {median:.2} p95 {p95:.2} mm ({} frames); in transit median {:.2} mm ({} frames)",
            s.frames.len(),
            settled.len(),
            quantile(&mut in_transit, 0.5),
            in_transit.len()
        );
        assert!(median <= 2.0 && p95 <= 5.0, "seed {seed}: median {median}, p95 {p95}");
    }
}
