//! Filmed while it moves, third part: interlaced frames. `transit-interlaced` is
//! `transit-lag1` (three frames in transit per move, readings a frame late) filmed by an
//! interlaced camera: the even rows of each frame a field (20 ms) before its odd rows, so
//! the moving mark is combed on the frames in transit. Its marks are measured per field,
//! at the frame's mid time; settled frames are as before.
//!
//! Seeds 0–1 by default; `STEREOSERVO_INTERLACE_SEEDS=10` for ten.

use stereoservo::config::AppConfig;
use stereoservo::recording::{FRAME_RATE_HZ, RecordingSource, open_recording};
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario};
use stereoservo::summary::Summary;
use stereoservo::vision::Interlace;

#[path = "support/filmed.rs"]
mod filmed;
#[path = "support/rendered.rs"]
mod support;
use filmed::{quantile, replay, settled_r_pq};

fn seeds() -> u64 {
    filmed::seeds("STEREOSERVO_INTERLACE_SEEDS", 2)
}

/// Per frame of `s` the end-effector's centroid error against the truth (the larger of
/// its two views, px; `None` where it was not measured), and whether the frame moved.
fn centroid_errors(s: &Summary, rec: &std::path::Path) -> Vec<(bool, Option<f64>)> {
    let opened = open_recording(rec).unwrap();
    let truth = opened.truth().expect("truth.json");
    s.frames
        .iter()
        .map(|f| {
            let tf = truth.frames.iter().find(|t| t.frame == f.frame);
            let e = f.end_effector_px.as_ref().zip(tf).map(|(m, t)| {
                let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
                d(m.left, t.end_effector_px.left).max(d(m.right, t.end_effector_px.right))
            });
            (f.moving, e)
        })
        .collect()
}

/// Before: there was no interlaced rendering; measured as progressive frames
/// (`interlaced = false`), the combed mark of a frame in transit is no disc and that frame
/// is skipped or measured off its mid time (asserted below). The bars are the issue's: the
/// lag found to the frame, valid by the first half of the run, r_pq on settled frames
/// median ≤ 2 mm and p95 ≤ 5 mm, ≤ 12 steps to ≤ 2 mm; and the moving frames measured at
/// their mid time, within the 0.4 px that sampling a still disc on every other row
/// leaves (`vision::interlace`).
#[test]
fn combed_frames_in_transit_are_measured_at_their_mid_time_and_the_loop_converges() {
    let scn = RenderScenario::by_name("transit-interlaced").expect("scenario");
    assert!(scn.interlaced && scn.transit_frames == 3 && scn.reading_lag_frames == 1);
    for seed in 0..seeds() {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("run");
        let run = support::run_scenario(&scn, seed, Some(RecordTo::Directory(rec.clone())));
        let sim = &run.simulation;
        assert!(sim.converged && sim.steps <= 12, "seed {seed}: {sim:?}");
        assert!(sim.final_true_error_mm <= 2.0, "seed {seed}: {sim:?}");

        let s = replay(&scn, AppConfig::default(), &rec);
        let lag = s
            .calibration
            .robot_lag_s
            .map(|l| l * FRAME_RATE_HZ)
            .expect("robot_lag_s");
        assert!((lag - 1.0).abs() < 1e-3, "seed {seed}: lag {lag} frames");
        assert!(s.calibration.valid, "seed {seed}");
        let errors = centroid_errors(&s, &rec);
        let moving: Vec<Option<f64>> = errors.iter().filter(|e| e.0).map(|e| e.1).collect();
        assert_eq!(
            moving.len(),
            3 * sim.steps,
            "seed {seed}: every move filmed three times in transit"
        );
        let mut measured: Vec<f64> = moving.iter().flatten().copied().collect();
        assert_eq!(
            measured.len(),
            moving.len(),
            "seed {seed}: a moving frame without its mark"
        );
        let worst = quantile(&mut measured, 1.0);
        let median = quantile(&mut measured, 0.5);
        let (r_median, r_p95, first) = settled_r_pq(&s, &rec);
        eprintln!(
            "seed {seed}: {} steps to {:.2} mm; lag {lag:.0}; moving frames' centroids median {median:.3} worst {worst:.3} px; valid from {first} of {}; settled r_pq median {r_median:.2} p95 {r_p95:.2} mm",
            sim.steps,
            sim.final_true_error_mm,
            s.frames.len()
        );
        assert!(
            worst <= 0.4,
            "seed {seed}: a moving frame's mark {worst:.3} px off its mid time"
        );
        assert!(first <= s.frames.len() / 2, "seed {seed}: valid from {first}");
        assert!(
            r_median <= 2.0 && r_p95 <= 5.0,
            "seed {seed}: r_pq {r_median} / {r_p95}"
        );

        // The same recording measured as progressive frames: the combed marks are lost
        // or off their mid time on the moves that comb them.
        let mut cfg = AppConfig::default();
        cfg.vision.interlaced = Interlace::Never;
        let p = replay(&scn, cfg, &rec);
        let worse = centroid_errors(&p, &rec)
            .iter()
            .zip(&errors)
            .filter(|(_, e)| e.0)
            .filter(|(p, _)| p.1.is_none_or(|x| x > 0.4))
            .count();
        eprintln!("seed {seed}: measured as progressive, {worse} of the moving frames lost or over 0.4 px");
        assert!(
            worse > 0,
            "seed {seed}: progressive measurement of the combed frames as good"
        );
    }
}
