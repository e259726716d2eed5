//! Tests of the temporal and size rules of [`MarkerTracker`] on synthetic pairs: the
//! yellow ball and the red mark at a disparity of 60 px, with extra red discs.

use nalgebra::{Matrix3, Vector3};

use super::{H, RED, RED_AT, W, YELLOW, YELLOW_AT, background, paint_sphere};
use crate::model::{ParamVector, PixelUv};
use crate::vision::{FrameCandidates, Marker, MarkerError, MarkerTracker, MotionModel, TrackInput, VisionConfig};

/// Disparity of every disc of these pairs, pixels.
const DISPARITY_PX: f64 = 60.0;

/// The nominal rig of the image-based law (ku 1000 px, depth 1500 mm).
fn nominal() -> MotionModel {
    MotionModel::Nominal {
        ku_px: 1000.0,
        depth_mm: 1500.0,
        centre_px: PixelUv::new(W as f64 / 2.0, H as f64 / 2.0),
    }
}

/// A calibration of a parallel rig whose principal points are the image centre: the
/// disparity d' of a disc is then u_left − u_right = 60 px for every disc here.
fn calibrated() -> MotionModel {
    let (ku, depth_mm) = (1000.0, 1500.0);
    let p7 = DISPARITY_PX * depth_mm; // D'ku, px·mm
    MotionModel::Calibrated(ParamVector([
        W as f64 / 2.0,
        H as f64 / 2.0,
        W as f64 / 2.0,
        H as f64 / 2.0,
        ku,
        p7 / depth_mm,
        p7,
    ]))
}

fn input(seq: u64, robot_x_mm: Option<f64>, motion: MotionModel) -> TrackInput {
    TrackInput {
        seq,
        robot_mm: robot_x_mm.map(|x| Vector3::new(x, 0.0, 0.0)),
        rig_from_robot: Matrix3::identity(),
        motion,
    }
}

/// A pair with the yellow ball at [`YELLOW_AT`], the red mark at `red_at` (left view,
/// radius 20 px), when given, and extra red discs (u, v, radius) of the left view, every
/// disc at the disparity [`DISPARITY_PX`].
fn pair(seed: u64, red_at: Option<PixelUv>, extra_red: &[(f64, f64, f64)]) -> FrameCandidates {
    let draw = |seed: u64, du: f64| {
        let mut img = background(seed);
        paint_sphere(&mut img, YELLOW_AT.u + du, YELLOW_AT.v, 40.0, &YELLOW);
        if let Some(q) = red_at {
            paint_sphere(&mut img, q.u + du, q.v, 20.0, &RED);
        }
        for &(u, v, r) in extra_red {
            paint_sphere(&mut img, u + du, v, r, &RED);
        }
        img
    };
    let (left, right) = (draw(seed, 0.0), draw(seed + 1, -DISPARITY_PX));
    FrameCandidates::of(&left, &right, &VisionConfig::default())
}

fn end_effector_left(d: &crate::vision::MarkerDetections) -> PixelUv {
    d.end_effector_left.centroid
}

#[test]
fn of_two_round_red_discs_the_predicted_one_is_chosen_and_without_history_it_is_ambiguous() {
    let cfg = VisionConfig::default();
    // The distractor: the mark's size and disparity, on another row of the image.
    let distractor = [(470.0, 380.0, 20.0)];
    let two = pair(50, Some(RED_AT), &distractor);
    let err = two.choose_whole_image(&cfg).unwrap_err();
    assert_eq!(err.marker, Marker::EndEffector);
    assert!(err.to_string().contains("ambiguous: 2 round red candidates"), "{err}");
    // A tracker that saw the mark alone in the previous frame, the robot still.
    let mut tracker = MarkerTracker::new();
    tracker
        .choose(&pair(52, Some(RED_AT), &[]), &input(0, Some(0.0), nominal()), &cfg)
        .unwrap();
    let d = tracker.choose(&two, &input(1, Some(0.0), nominal()), &cfg).unwrap();
    assert!(
        end_effector_left(&d).distance(&RED_AT) < 0.3,
        "{:?}",
        end_effector_left(&d)
    );
    // The robot moved 90 mm along x: through the nominal rig the mark moves by ku X / Z =
    // 60 px, which is where it is; the distractor stays.
    let moved = PixelUv::new(RED_AT.u + 60.0, RED_AT.v);
    let two = pair(54, Some(moved), &distractor);
    let d = tracker.choose(&two, &input(2, Some(90.0), nominal()), &cfg).unwrap();
    assert!(
        end_effector_left(&d).distance(&moved) < 0.3,
        "{:?}",
        end_effector_left(&d)
    );
    // Without the robot's reading no prediction of Q is made: the whole image decides.
    let moved_again = PixelUv::new(moved.u + 60.0, moved.v);
    let two = pair(56, Some(moved_again), &distractor);
    let err = tracker.choose(&two, &input(3, None, nominal()), &cfg).unwrap_err();
    assert!(err.to_string().contains("ambiguous: 2 round red candidates"), "{err}");
}

#[test]
fn a_disc_too_large_for_its_disparity_is_refused_once_the_size_is_known() {
    let cfg = VisionConfig::default();
    // A red disc 3× the mark's radius at the mark's disparity, and the mark elsewhere:
    // by area the large disc wins and the mark (1/9 of it) is no rival.
    let far = PixelUv::new(150.0, 400.0);
    let frame = |seed| pair(seed, Some(far), &[(300.0, 300.0, 60.0)]);
    let d = frame(60).choose_whole_image(&cfg).unwrap();
    assert!(end_effector_left(&d).distance(&PixelUv::new(300.0, 300.0)) < 0.5);
    // Calibrated, without size samples: the same.
    let mut tracker = MarkerTracker::new();
    let d = tracker.choose(&frame(60), &input(0, None, calibrated()), &cfg).unwrap();
    assert!(end_effector_left(&d).distance(&PixelUv::new(300.0, 300.0)) < 0.5);
    // Learn the mark's size from frames where it is alone (r / d' = 20 / 60).
    let mut tracker = MarkerTracker::new();
    for seq in 0..crate::vision::track::SIZE_MIN_SAMPLES as u64 {
        assert!(!tracker.size_known(Marker::EndEffector));
        tracker
            .choose(
                &pair(70 + seq, Some(RED_AT), &[]),
                &input(seq, None, calibrated()),
                &cfg,
            )
            .unwrap();
    }
    assert!(tracker.size_known(Marker::EndEffector));
    // Now the large disc is refused and the mark, moved away from its prediction, found.
    let d = tracker
        .choose(&frame(62), &input(10, None, calibrated()), &cfg)
        .unwrap();
    assert!(
        end_effector_left(&d).distance(&far) < 0.3,
        "{:?}",
        end_effector_left(&d)
    );
    // Alone, the large disc is skipped with the reason.
    let big_alone = pair(64, None, &[(300.0, 300.0, 60.0)]);
    let err = tracker
        .choose(&big_alone, &input(11, None, calibrated()), &cfg)
        .unwrap_err();
    assert_eq!(err.marker, Marker::EndEffector);
    assert!(
        matches!(err.reason, MarkerError::WrongSize { radius_px, expected_radius_px }
            if (radius_px / expected_radius_px - 3.0).abs() < 0.3),
        "{err}"
    );
    assert!(err.to_string().contains("wrong size for its disparity"), "{err}");
    // Without a valid calibration (the nominal rig) the size rule does not apply.
    assert!(tracker.choose(&big_alone, &input(12, None, nominal()), &cfg).is_ok());
}

#[test]
fn when_the_prediction_fails_the_whole_image_still_finds_the_lone_mark() {
    let cfg = VisionConfig::default();
    let mut tracker = MarkerTracker::new();
    tracker
        .choose(&pair(80, Some(RED_AT), &[]), &input(0, Some(0.0), nominal()), &cfg)
        .unwrap();
    // The mark jumps 200 px (a motion the robot did not report): it is outside the
    // region of interest, alone in the image, and found there.
    let jumped = PixelUv::new(RED_AT.u + 200.0, RED_AT.v + 150.0);
    let d = tracker
        .choose(&pair(82, Some(jumped), &[]), &input(1, Some(0.0), nominal()), &cfg)
        .unwrap();
    assert!(
        end_effector_left(&d).distance(&jumped) < 0.3,
        "{:?}",
        end_effector_left(&d)
    );
    // With the mark gone and two red discs of its size elsewhere, outside the region of
    // interest, the whole-image rules decide: ambiguous, not silently one of them.
    let err = tracker
        .choose(
            &pair(84, None, &[(300.0, 420.0, 20.0), (520.0, 100.0, 20.0)]),
            &input(2, Some(0.0), nominal()),
            &cfg,
        )
        .unwrap_err();
    assert!(err.to_string().contains("ambiguous: 2 round red candidates"), "{err}");
}

#[test]
fn two_discs_inside_the_region_of_interest_stay_ambiguous() {
    let cfg = VisionConfig::default();
    let mut tracker = MarkerTracker::new();
    tracker
        .choose(&pair(90, Some(RED_AT), &[]), &input(0, Some(0.0), nominal()), &cfg)
        .unwrap();
    // A second disc of the mark's size 25 px away, inside the region of interest
    // (8 + 20 px): the prediction cannot tell them apart.
    let d = PixelUv::new(RED_AT.u + 25.0, RED_AT.v);
    let mut two = pair(92, Some(PixelUv::new(RED_AT.u - 22.0, RED_AT.v)), &[(d.u, d.v, 20.0)]);
    let err = tracker.choose(&two, &input(1, Some(0.0), nominal()), &cfg).unwrap_err();
    assert!(err.to_string().contains("ambiguous: 2 round red candidates"), "{err}");
    // A forgotten tracker (the rig moved) judges by the whole image alone.
    tracker.forget();
    two = pair(94, Some(RED_AT), &[]);
    assert!(tracker.choose(&two, &input(2, Some(0.0), nominal()), &cfg).is_ok());
}

#[test]
fn the_calibrated_shift_of_a_point_matches_its_projection() {
    // A point of a parallel rig (baseline 150 mm, ku 1000 px, principal points (320,
    // 240) and (330, 238)) moved by a few millimetres: the first-order shift agrees with
    // the exact projections to second order in the motion.
    let (ku, base_mm) = (1000.0, 150.0);
    let (c1, c2) = (PixelUv::new(320.0, 240.0), PixelUv::new(330.0, 238.0));
    let project = |x: Vector3<f64>| {
        [
            PixelUv::new(c1.u + ku * x.x / x.z, c1.v + ku * x.y / x.z),
            PixelUv::new(c2.u + ku * (x.x - base_mm) / x.z, c2.v + ku * x.y / x.z),
        ]
    };
    let p = ParamVector([c1.u, c1.v, c2.u, c2.v, ku, ku * base_mm / 1500.0, ku * base_mm]);
    let q = Vector3::new(-120.0, 80.0, 1200.0);
    let dq = Vector3::new(4.0, -3.0, 10.0);
    let (before, after) = (project(q), project(q + dq));
    let shift = MotionModel::Calibrated(p).shift_px(before, &dq).unwrap();
    for k in 0..2 {
        let exact = PixelUv::new(after[k].u - before[k].u, after[k].v - before[k].v);
        // Second-order term ≈ |shift| × dZ / Z ≈ 4 px × 1 % = 0.04 px.
        assert!(
            (shift[k].u - exact.u).abs() < 0.06 && (shift[k].v - exact.v).abs() < 0.06,
            "view {k}: {:?} vs {:?}",
            shift[k],
            exact
        );
    }
    // Behind the rig (negative disparity) there is no depth: no prediction.
    let behind = [PixelUv::new(100.0, 100.0), PixelUv::new(400.0, 100.0)];
    assert!(MotionModel::Calibrated(p).shift_px(behind, &dq).is_none());
}

/// A pair with red discs `red` and yellow discs `yellow` (left-view u, v, radius), every
/// disc at the disparity [`DISPARITY_PX`].
fn scene(seed: u64, red: &[(f64, f64, f64)], yellow: &[(f64, f64, f64)]) -> FrameCandidates {
    let draw = |seed: u64, du: f64| {
        let mut img = background(seed);
        for &(u, v, r) in yellow {
            paint_sphere(&mut img, u + du, v, r, &YELLOW);
        }
        for &(u, v, r) in red {
            paint_sphere(&mut img, u + du, v, r, &RED);
        }
        img
    };
    let (left, right) = (draw(seed, 0.0), draw(seed + 1, -DISPARITY_PX));
    FrameCandidates::of(&left, &right, &VisionConfig::default())
}

/// The robot's motion along x that moves a point by `px` pixels through [`nominal`]
/// (ku X / Z with ku 1000 px and Z 1500 mm), mm.
fn mm_for_px(px: f64) -> f64 {
    px * 1500.0 / 1000.0
}

#[test]
fn the_end_effector_is_the_red_disc_that_moves_with_the_robot_not_the_larger_still_one() {
    let cfg = VisionConfig::default();
    let ball = (470.0, 330.0, 32.0); // a still red ball, larger than the mark: it wins by size
    let yellow = [(YELLOW_AT.u, YELLOW_AT.v, 40.0)];
    let mark = |du: f64| (RED_AT.u + du, RED_AT.v, 20.0);
    let mut tracker = MarkerTracker::new();
    // Before any move motion cannot decide: the rules take the ball, provisionally.
    for seq in 0..3 {
        let c = tracker.choose_frame(
            &scene(100 + 2 * seq, &[mark(0.0), ball], &yellow),
            &input(seq, Some(0.0), nominal()),
            &cfg,
        );
        let d = c.detections.unwrap();
        assert!(end_effector_left(&d).distance(&PixelUv::new(ball.0, ball.1)) < 0.5);
        assert!(c.end_effector_provisional && c.end_effector_correction.is_none());
    }
    // The robot moves the mark by 60 px: the ball stays, the mark is decided, and its
    // points on the earlier frames come back as the correction.
    let x1 = mm_for_px(60.0);
    let c = tracker.choose_frame(
        &scene(110, &[mark(60.0), ball], &yellow),
        &input(3, Some(x1), nominal()),
        &cfg,
    );
    let d = c.detections.unwrap();
    assert!(end_effector_left(&d).distance(&PixelUv::new(RED_AT.u + 60.0, RED_AT.v)) < 0.3);
    assert!(!c.end_effector_provisional);
    let track = c.end_effector_correction.expect("the decided mark's track");
    assert_eq!(track.iter().map(|t| t.0).collect::<Vec<_>>(), [0, 1, 2, 3]);
    for (seq, [l, _]) in &track[..3] {
        assert!(l.centroid.distance(&RED_AT) < 0.3, "frame {seq}: {:?}", l.centroid);
    }
    // Hidden behind something for two frames while the robot moves on: the ball is not
    // taken instead, the frame is skipped with the reason.
    for (seq, px) in [(4, 60.0), (5, 120.0)] {
        let err = tracker
            .choose_frame(
                &scene(120 + seq, &[ball], &yellow),
                &input(seq, Some(mm_for_px(px)), nominal()),
                &cfg,
            )
            .detections
            .unwrap_err();
        assert_eq!(err.reason, MarkerError::NotAtPrediction, "{err}");
        assert_eq!(
            err.to_string(),
            "end-effector not at its predicted position in left image"
        );
    }
    // It reappears where the reported motion puts it (120 px from its first place).
    let c = tracker.choose_frame(
        &scene(130, &[mark(120.0), ball], &yellow),
        &input(6, Some(mm_for_px(120.0)), nominal()),
        &cfg,
    );
    let d = c.detections.unwrap();
    assert!(end_effector_left(&d).distance(&PixelUv::new(RED_AT.u + 120.0, RED_AT.v)) < 0.3);
    assert!(!c.end_effector_provisional && c.end_effector_correction.is_none());
}

#[test]
fn a_red_disc_moving_by_itself_is_not_the_end_effector_and_a_yellow_one_moving_with_the_robot_not_the_target() {
    let cfg = VisionConfig::default();
    let mut tracker = MarkerTracker::new();
    // A cloth (a red disc the mark's size) swinging 15 px a frame while the robot holds
    // still, then moving up 40 px while the robot moves the mark right by 60 px; and a
    // second yellow disc, larger than the target, riding on the robot 100 px below the
    // mark.
    let cloth = |k: f64| (380.0 + 15.0 * k, 420.0, 22.0);
    let rider = |du: f64| (RED_AT.u + du, RED_AT.v + 130.0, 45.0);
    let target = (YELLOW_AT.u, YELLOW_AT.v, 40.0);
    for seq in 0..4u64 {
        let c = tracker.choose_frame(
            &scene(
                200 + 2 * seq,
                &[(RED_AT.u, RED_AT.v, 20.0), cloth(seq as f64)],
                &[target, rider(0.0)],
            ),
            &input(seq, Some(0.0), nominal()),
            &cfg,
        );
        assert!(c.end_effector_provisional || c.detections.is_err());
    }
    let moved = PixelUv::new(RED_AT.u + 60.0, RED_AT.v);
    let c = tracker.choose_frame(
        &scene(
            220,
            &[(moved.u, moved.v, 20.0), (cloth(3.0).0, 380.0, 22.0)],
            &[target, rider(60.0)],
        ),
        &input(4, Some(mm_for_px(60.0)), nominal()),
        &cfg,
    );
    let d = c.detections.unwrap();
    assert!(
        end_effector_left(&d).distance(&moved) < 0.3,
        "{:?}",
        end_effector_left(&d)
    );
    assert!(
        d.target_left.centroid.distance(&YELLOW_AT) < 0.3,
        "{:?}",
        d.target_left.centroid
    );
    assert!(!c.end_effector_provisional);
}

/// A pair with discs (left-view u, v, radius, disparity) of red and the yellow ball at
/// [`YELLOW_AT`] (disparity [`DISPARITY_PX`]).
fn scene_at_depths(seed: u64, red: &[(f64, f64, f64, f64)]) -> FrameCandidates {
    let draw = |seed: u64, right: bool| {
        let mut img = background(seed);
        let du = |d: f64| if right { -d } else { 0.0 };
        paint_sphere(&mut img, YELLOW_AT.u + du(DISPARITY_PX), YELLOW_AT.v, 40.0, &YELLOW);
        for &(u, v, r, d) in red {
            paint_sphere(&mut img, u + du(d), v, r, &RED);
        }
        img
    };
    FrameCandidates::of(&draw(seed, false), &draw(seed + 1, true), &VisionConfig::default())
}

#[test]
fn before_any_move_the_nearest_red_point_is_the_provisional_end_effector() {
    let cfg = VisionConfig::default();
    // The mark at a disparity of 80 px (≈ 1.1 m for the nominal rig's 60 px at 1.5 m);
    // a still red ball larger and rounder than it farther away (50 px, ≈ 1.8 m), which
    // the rules' order by size and shape takes; and a red disc of about the mark's size at
    // its height, farther still (40 px): the pair of that disc's left view with the mark's
    // right view passes the pair rules with the largest disparity of all (≈ 280 px), and
    // is no stereo match.
    let mark = (RED_AT.u, RED_AT.v, 20.0, 80.0);
    let ball = (470.0, 360.0, 30.0, 50.0);
    let twin = (RED_AT.u + 200.0, RED_AT.v, 23.0, 40.0);
    let mut tracker = MarkerTracker::new();
    for seq in 0..3 {
        let c = tracker.choose_frame(
            &scene_at_depths(300 + 2 * seq, &[mark, ball, twin]),
            &input(seq, Some(0.0), nominal()),
            &cfg,
        );
        assert!(c.end_effector_provisional, "frame {seq}");
        let d = c.detections.unwrap();
        assert!(
            end_effector_left(&d).distance(&RED_AT) < 0.5,
            "frame {seq}: {:?}",
            end_effector_left(&d)
        );
        assert!(
            (d.end_effector_right.centroid.u - (RED_AT.u - 80.0)).abs() < 0.5,
            "frame {seq}: {:?}",
            d.end_effector_right.centroid
        );
    }
    // By size and shape alone, the ball.
    let d = scene_at_depths(310, &[mark, ball, twin])
        .choose_whole_image(&cfg)
        .map(|d| end_effector_left(&d));
    assert!(
        d.as_ref().is_err() || d.as_ref().is_ok_and(|q| q.distance(&RED_AT) > 50.0),
        "{d:?}"
    );
}
