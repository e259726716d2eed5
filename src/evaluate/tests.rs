use std::path::Path;

use nalgebra::Vector3;

use super::*;
use crate::control::Mode;
use crate::recording::TruthFrame;
use crate::rig::StereoRig;
use crate::summary::{CalibrationSummary, FrameSummary, SimulationSummary, StereoPxJson};

const OFFSET_PX: f64 = 0.3;
const R_ERR: [f64; 3] = [3.0, 4.0, 0.0];

fn px(left: [f64; 2], right: [f64; 2]) -> StereoPxJson {
    StereoPxJson { left, right }
}

/// Ten frames; Q moves from Z = 1000 to 1900 mm while the target is fixed.
/// Frame 7 is missing from truth; in frame 8 the target is 1 px from the border;
/// in frame 9 the end-effector is 1 px from the right border.
fn truth() -> Truth {
    let mut t = Truth::from_rig(&StereoRig::paper_nominal(), [40.0, 30.0, 1900.0]);
    for i in 0..10u64 {
        if i == 7 {
            continue;
        }
        let k = i as f64;
        let mut target = px([300.0 + k, 200.0], [250.0 + k, 200.0]);
        let mut ee = px([320.0 - k, 260.0 + k], [280.0 - k, 260.0 + k]);
        if i == 8 {
            target.left = [1.0, 200.0];
        }
        if i == 9 {
            ee.right = [639.0, 260.0];
        }
        t.frames.push(TruthFrame {
            frame: i,
            end_effector_rig_mm: [10.0 + k, -5.0, 1000.0 + 100.0 * k + 50.0],
            end_effector_px: ee,
            target_px: target,
            target_rig_mm: None,
            p: None,
        });
    }
    t
}

fn shifted(p: &StereoPxJson) -> StereoPxJson {
    StereoPxJson {
        left: [p.left[0] + OFFSET_PX, p.left[1]],
        right: [p.right[0], p.right[1] - OFFSET_PX],
    }
}

/// A summary with known errors: every pixel 0.3 px off, r_pq off by (3, 4, 0),
/// p7 1 % high; frames 4, 7 and 8 skipped; PBVS from frame 5.
fn summary(truth: &Truth) -> Summary {
    let mut frames = Vec::new();
    for i in 0..10u64 {
        if [4, 7, 8].contains(&i) {
            frames.push(FrameSummary::skipped(i, "marker not found"));
            continue;
        }
        let tf = truth.frames.iter().find(|f| f.frame == i).unwrap();
        let r = true_r_pq(truth, tf);
        frames.push(FrameSummary {
            frame: i,
            mode: if i >= 5 { Mode::Pbvs } else { Mode::Ibvs },
            target_px: Some(shifted(&tf.target_px)),
            end_effector_px: Some(shifted(&tf.end_effector_px)),
            r_pq_rig_mm: Some(std::array::from_fn(|k| r[k] + R_ERR[k])),
            r_pq_robot_mm: None,
            command_robot_mm: (i < 9).then_some([1.0, 0.0, 0.0]),
            skipped: None,
            end_effector_provisional: false,
            moving: false,
        });
    }
    let mut p = truth.p;
    p[6] *= 1.01;
    let mut s = Summary::new(
        frames,
        CalibrationSummary {
            valid: true,
            at_frame: Some(2),
            p: Some(p),
            k1: None,
            k2: None,
            ..Default::default()
        },
    );
    s.simulation = Some(SimulationSummary {
        steps: 8,
        converged: true,
        final_true_error_mm: 2.0,
        pbvs_from_step: Some(5),
    });
    s
}

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-9)
}

#[test]
fn reports_exactly_the_injected_errors() {
    let truth = truth();
    let s = summary(&truth);
    let opts = EvaluateOptions {
        image_size_px: Some([640, 480]),
    };
    let ev = evaluate_with(&s, &truth, [0.0, 0.0, 100.0], &opts);

    let params = ev.params.as_ref().unwrap();
    assert!(close(params[6].relative_error, 0.01), "{:?}", params[6]);
    assert!((params[6].error - 0.01 * truth.p[6]).abs() < 1e-6);
    for p in &params[..6] {
        assert_eq!(p.error, 0.0);
    }

    // Frames 0,1,2,3,5,6,9 used with truth: 7 frames × 2 cameras.
    for c in [&ev.centroids.target, &ev.centroids.end_effector] {
        assert_eq!(c.count, 14);
        assert!(close(c.median, OFFSET_PX) && close(c.p95, OFFSET_PX) && close(c.max, OFFSET_PX));
    }

    assert_eq!(ev.r_pq.norm_mm.count, 7);
    assert!(close(ev.r_pq.norm_mm.median, 5.0) && close(ev.r_pq.norm_mm.p95, 5.0));
    assert!(close(ev.r_pq.axes[0].signed.mean, 3.0));
    assert!(close(ev.r_pq.axes[1].absolute.median, 4.0));
    assert!(close(ev.r_pq.axes[2].absolute.max, 0.0));
    let bins: Vec<(f64, usize)> = ev
        .r_pq
        .by_depth
        .iter()
        .map(|b| (b.zq_from_mm, b.error_mm.count))
        .collect();
    assert_eq!(
        bins,
        vec![
            (1000.0, 1),
            (1100.0, 1),
            (1200.0, 1),
            (1300.0, 1),
            (1500.0, 1),
            (1600.0, 1),
            (1900.0, 1)
        ]
    );
    assert!(close(ev.r_pq.by_depth[0].error_mm.median, 5.0));

    assert_eq!(ev.skips.count, 3);
    assert_eq!(ev.skips.justified, 2);
    assert_eq!(ev.skips.unexplained, 1);
    assert_eq!(ev.skips.unexplained_frames, vec![4]);
    let verdict: Vec<(u64, bool)> = ev.skips.frames.iter().map(|f| (f.frame, f.justified)).collect();
    assert_eq!(verdict, vec![(4, false), (7, true), (8, true)]);
    assert_eq!(ev.skips.missed_frames, vec![9]);
    assert_eq!(ev.frames_without_truth, 1);

    assert_eq!(ev.pbvs.first_frame, Some(5));
    assert_eq!(ev.pbvs.from_step, Some(5));
    assert_eq!(ev.pbvs.commanded_frames, 6);
    assert_eq!(ev.pbvs.agrees_with_simulation, Some(true));

    let fe = ev.final_error.as_ref().unwrap();
    assert_eq!(fe.frame, 9);
    let tf9 = truth.frames.last().unwrap();
    let r = true_r_pq(&truth, tf9);
    assert!((fe.true_error_mm - (Vector3::from(r) - Vector3::new(0.0, 0.0, 100.0)).norm()).abs() < 1e-9);

    let json = serde_json::to_string(&ev).unwrap();
    assert!(json.contains("\"unexplained_frames\":[4]"), "{json}");
    let md = ev.to_markdown();
    for needle in [
        "| p7 | D'ku |",
        "+1.000 %",
        "| target | 14 | 0.300 |",
        "| ‖error‖ | 7 | 5.00 |",
        "1 unexplained",
        "Unexplained: 4.",
        "PBVS took over at frame 5, step 5",
    ] {
        assert!(md.contains(needle), "{needle} missing in\n{md}");
    }
}

#[test]
fn invalid_calibration_and_inferred_image_size() {
    let truth = truth();
    let mut s = summary(&truth);
    s.calibration = CalibrationSummary {
        valid: false,
        at_frame: None,
        p: None,
        k1: None,
        k2: None,
        ..Default::default()
    };
    s.simulation = None;
    let ev = evaluate(&s, &truth, [0.0; 3]);
    assert!(ev.params.is_none());
    assert_eq!(ev.image_size_px, [640, 480]);
    assert!(!ev.image_size_known);
    // With the inferred 640×480 the verdicts are the same.
    assert_eq!(ev.skips.unexplained_frames, vec![4]);
    assert_eq!(ev.pbvs.agrees_with_simulation, None);
    assert!(ev.to_markdown().contains("No valid calibration"));
}

#[test]
fn percentiles_interpolate() {
    let s = Stats::of(&[4.0, 1.0, 3.0, 2.0, f64::NAN]);
    assert_eq!(s.count, 4);
    assert!(close(s.median, 2.5));
    assert!(close(s.p95, 3.85));
    assert!(close(s.max, 4.0));
    let e = Stats::of(&[]);
    assert_eq!((e.count, e.median), (0, None));
}

#[test]
fn plots_are_png_files_of_the_expected_size() {
    let truth = truth();
    let s = summary(&truth);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plots");
    let files = write_plots_with_goal(&s, &truth, &out, Some([0.0, 0.0, 100.0])).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["depth.png", "depth_error.png", "trajectory.png"]);
    let sizes = [DEPTH_PLOT_SIZE, DEPTH_ERROR_PLOT_SIZE, TRAJECTORY_PLOT_SIZE];
    for (f, (w, h)) in files.iter().zip(sizes) {
        let img = image::open(f).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (w, h), "{}", f.display());
        // Not blank: some pixels are the estimate's red.
        assert!(img.pixels().any(|p| p.0 == [214, 39, 40]), "{}", f.display());
    }
    if let Ok(keep) = std::env::var("STEREOSERVO_KEEP_PLOTS") {
        for f in &files {
            std::fs::copy(f, Path::new(&keep).join(f.file_name().unwrap())).unwrap();
        }
    }
    // Empty data still gives valid plots.
    let empty = Summary::new(Vec::new(), s.calibration.clone());
    assert_eq!(write_plots(&empty, &truth, &out).unwrap().len(), 3);
}

#[test]
fn errors_are_one_line_and_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.json");
    let e = evaluate_files(&missing, dir.path(), [0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("nope.json") && !e.contains('\n'), "{e}");
    let summary = dir.path().join("summary.json");
    Summary::new(
        Vec::new(),
        CalibrationSummary {
            valid: false,
            at_frame: None,
            p: None,
            k1: None,
            k2: None,
            ..Default::default()
        },
    )
    .write(&summary)
    .unwrap();
    let e = evaluate_files(&summary, &dir.path().join("rec"), [0.0; 3])
        .unwrap_err()
        .to_string();
    assert!(e.contains("rec") && !e.contains('\n'), "{e}");
    // A file where the plot directory should be.
    let e = write_plots(
        &Summary::new(
            Vec::new(),
            CalibrationSummary {
                valid: false,
                at_frame: None,
                p: None,
                k1: None,
                k2: None,
                ..Default::default()
            },
        ),
        &truth(),
        &summary,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("cannot create directory") && e.contains("summary.json"),
        "{e}"
    );
}

/// The hand-eye part: before, `evaluate` had no word on the rotation or on r_pq in the
/// robot frame. A summary whose rotation is 2.5° off the truth's (about an oblique
/// axis) and whose robot-frame r_pq is the true one turned by the TRUE rotation plus a
/// known robot-frame error gets exactly those back; the rig-frame figures are untouched.
#[test]
fn reports_the_rotation_error_and_the_robot_frame_r_pq_errors() {
    use nalgebra::{Rotation3, Unit};
    let mut truth = truth();
    let r_true = crate::sim::point::paper_rig_from_robot();
    truth.rig_from_robot = Some(std::array::from_fn(|i| std::array::from_fn(|j| r_true[(i, j)])));
    let mut s = summary(&truth);
    let off = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, -2.0, 0.5)), 2.5f64.to_radians());
    let r_est = off.into_inner() * r_true;
    s.calibration.rig_from_robot = Some(std::array::from_fn(|i| std::array::from_fn(|j| r_est[(i, j)])));
    s.calibration.rig_from_robot_estimated = Some(true);
    // Robot-frame error (1, −2, 2): norm 3 mm, on every used frame with truth.
    let robot_err = Vector3::new(1.0, -2.0, 2.0);
    for f in s.frames.iter_mut().filter(|f| f.skipped.is_none()) {
        if let Some(tf) = truth.frames.iter().find(|t| t.frame == f.frame) {
            let r = r_true.transpose() * Vector3::from(true_r_pq(&truth, tf)) + robot_err;
            f.r_pq_robot_mm = Some([r.x, r.y, r.z]);
        }
    }
    let ev = evaluate(&s, &truth, [0.0, 0.0, 100.0]);
    assert!(
        close(ev.rig_from_robot_error_deg, 2.5),
        "{:?}",
        ev.rig_from_robot_error_deg
    );
    let r = ev.r_pq_robot.as_ref().expect("robot-frame errors");
    // Frames 0,1,2,3,5,6,9 are used and have truth (as for the rig-frame r_pq).
    assert_eq!(r.norm_mm.count, 7);
    assert!(close(r.norm_mm.median, 3.0) && close(r.norm_mm.p95, 3.0) && close(r.norm_mm.max, 3.0));
    for (a, want) in r.axes.iter().zip(robot_err.iter()) {
        assert!(close(a.signed.mean, *want), "{a:?}");
    }
    assert!(close(ev.r_pq.norm_mm.median, 5.0));
    let md = ev.to_markdown();
    assert!(md.contains("Rotation error (angle of R_est · R_trueᵀ): 2.500°"), "{md}");
    assert!(md.contains("| ‖error‖ | 7 | 3.00 | 3.00 | 3.00 |"), "{md}");
    let json = serde_json::to_value(&ev).unwrap();
    assert!((json["rig_from_robot_error_deg"].as_f64().unwrap() - 2.5).abs() < 1e-9);
    assert_eq!(json["r_pq_robot"]["norm_mm"]["count"], 7);
}

/// Without the true rotation, or without the summary's, nothing of it is reported: the
/// JSON and the Markdown are what they were.
#[test]
fn without_a_rotation_on_either_side_nothing_is_added() {
    let mut truth = truth();
    let mut s = summary(&truth);
    let plain = evaluate(&s, &truth, [0.0, 0.0, 100.0]);
    for f in s.frames.iter_mut() {
        f.r_pq_robot_mm = f.r_pq_rig_mm;
    }
    s.calibration.rig_from_robot = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    // The summary has both, the truth neither.
    let ev = evaluate(&s, &truth, [0.0, 0.0, 100.0]);
    assert_eq!(ev, plain);
    let json = serde_json::to_string(&ev).unwrap();
    assert!(
        !json.contains("rig_from_robot_error_deg") && !json.contains("r_pq_robot"),
        "{json}"
    );
    assert_eq!(ev.to_markdown(), plain.to_markdown());
    // The truth has it, the summary neither.
    truth.rig_from_robot = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let bare = summary(&truth);
    let ev = evaluate(&bare, &truth, [0.0, 0.0, 100.0]);
    assert_eq!((ev.rig_from_robot_error_deg, ev.r_pq_robot.is_none()), (None, true));
}

#[test]
fn the_rotation_angle_is_accurate_near_0_and_180_degrees() {
    use nalgebra::{Rotation3, Unit};
    let axis = Unit::new_normalize(Vector3::new(0.3, 1.0, -0.2));
    for deg in [0.0, 1e-6, 0.5, 6.0, 90.0, 179.9, 180.0] {
        let m = Rotation3::from_axis_angle(&axis, f64::to_radians(deg)).into_inner();
        let got = rotation_angle_deg(&m);
        assert!((got - deg).abs() < 1e-9, "{deg}: {got}");
    }
}
