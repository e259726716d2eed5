//! A moved rig is detected and recalibrated; a rig that stays put is never declared moved.

use std::sync::{Arc, Mutex};

use stereoservo::config::AppConfig;

#[path = "support/rendered.rs"]
mod support;
use stereoservo::control::{ControllerKind, Mode};
use stereoservo::pipeline::{FrameOutcome, FrameSink, SinkError, process_recording};
use stereoservo::sim::closed_loop::{
    PRE_GRASP_EXCITATION_MM, PRE_GRASP_R_STAR_MM, RecordTo, RenderScenario, RenderedRunOptions, run_rendered,
};
use stereoservo::sim::point::{Scenario, SimConfig, simulate};
use stereoservo::summary::Summary;

/// Per frame: (frame, mode, whether a command was sent, the frame of the calibration the
/// position-based law used).
type Decisions = Arc<Mutex<Vec<(u64, Mode, bool, Option<u64>)>>>;

/// Collects the controller's decisions of a run.
struct DecisionLog(Decisions);

impl FrameSink for DecisionLog {
    fn name(&self) -> &str {
        "decisions"
    }
    fn frame(&mut self, o: &FrameOutcome) -> Result<(), SinkError> {
        if let (Some(d), Ok(mut log)) = (o.decision.as_ref(), self.0.lock()) {
            log.push((o.frame, d.mode, d.command_robot_mm.is_some(), d.calibration_frame));
        }
        Ok(())
    }
    fn finish(&mut self, _: &Summary) -> Result<(), SinkError> {
        Ok(())
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One rendered run of `bumped-rig` (first approach, retreat of 300 mm, the rig moved by
/// (30, −20, 90) mm, second approach), recorded and replayed; every figure of the issue
/// asserted on it. About 40 s in debug.
#[test]
fn a_bumped_rig_is_detected_at_once_and_recalibrated_and_the_replay_agrees() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bumped");
    let scn = RenderScenario::by_name("bumped-rig").expect("scenario");
    let log: Decisions = Arc::default();
    let opts = RenderedRunOptions {
        seed: 3,
        max_steps: 40,
        record: Some(RecordTo::Directory(path.clone())),
        ..RenderedRunOptions::default()
    };
    let sinks: Vec<Box<dyn FrameSink>> = vec![Box::new(DecisionLog(log.clone()))];
    let run = run_rendered(&scn, AppConfig::default().stages(), ControllerKind::Mixed, &opts, sinks).expect("run");
    let summary = &run.report.summary;
    assert!(run.simulation.converged, "{:?}", run.simulation);

    // The bump: the first frame whose true target differs from the first frame's.
    let bump_frame = support::bump_frame(&run.truth);
    assert_eq!(summary.rig_changes.len(), 1, "{:?}", summary.rig_changes);
    let change = summary.rig_changes[0];
    let frames_per_step = AppConfig::default().control.frames_per_step as u64;
    assert!(
        change.frame >= bump_frame && change.frame < bump_frame + 3 * frames_per_step,
        "bump at frame {bump_frame}, detected at {}",
        change.frame
    );
    assert!(change.statistic > change.threshold);

    // No position-based command from the calibration made before the detection; and the
    // second approach does reach position-based control with the new one.
    let decisions = log.lock().expect("log").clone();
    let after: Vec<_> = decisions.iter().filter(|d| d.0 >= change.frame).collect();
    let stale = after
        .iter()
        .filter(|d| d.1 == Mode::Pbvs && d.2 && d.3.is_none_or(|f| f < change.frame))
        .count();
    assert_eq!(stale, 0, "{after:?}");
    assert!(
        after.iter().any(|d| d.1 == Mode::Pbvs && d.2),
        "no PBVS after the change"
    );

    // The final calibration is the moved rig's: p6 = D'ku/Zp within 1 %.
    let p = summary.calibration.p.expect("a valid calibration at the end");
    let true_p = run.truth.frames.last().and_then(|f| f.p).expect("per-frame p");
    let p6_error = (p[5] / true_p[5] - 1.0).abs();
    assert!(
        p6_error <= 0.01,
        "p6 {} against {} ({:.2} %)",
        p[5],
        true_p[5],
        100.0 * p6_error
    );
    let first_p = run.truth.frames[0].p.expect("per-frame p");
    assert!((true_p[5] / first_p[5] - 1.0).abs() > 0.03, "the bump changes p6");

    // r_pq over the second half of the second approach, against each frame's truth.
    let second: Vec<_> = summary.frames.iter().filter(|f| f.frame >= change.frame).collect();
    let errors: Vec<f64> = second[second.len() / 2..]
        .iter()
        .map(|f| {
            let truth = run.truth.frames.iter().find(|t| t.frame == f.frame).expect("truth");
            let r_true = truth.r_pq_rig_mm(run.truth.target_rig_mm);
            let r = f.r_pq_rig_mm.expect("r_pq in the second half");
            (0..3).map(|k| (r[k] - r_true[k]).powi(2)).sum::<f64>().sqrt()
        })
        .collect();
    assert!(median(errors.clone()) <= 2.0, "r_pq errors {errors:?}");

    // The recording replays through `process` to the same detection and calibration.
    let mut cfg = AppConfig::default();
    cfg.control.r_star_rig_mm = PRE_GRASP_R_STAR_MM;
    cfg.control.ibvs_excitation_mm = PRE_GRASP_EXCITATION_MM;
    let replay = process_recording(&path, cfg.stages(), false, Vec::new(), None).expect("replay");
    assert_eq!(replay.summary.rig_changes, summary.rig_changes);
    assert_eq!(replay.summary.calibration, summary.calibration);
}

/// The point simulator's approaches (the paper's scene, Table III's noise levels, with
/// and without actuation noise) over many seeds: the rig never moves, and no change is
/// declared. Under a second.
#[test]
fn no_change_is_declared_when_the_rig_stays_put() {
    let mut tested_runs = 0;
    for noise_px in [0.25, 0.5, 1.0, 2.0] {
        for actuation_noise_mm in [0.0, 1.0] {
            for seed in 0..25 {
                let cfg = SimConfig {
                    noise_px,
                    actuation_noise_mm,
                    seed,
                    ..SimConfig::default()
                };
                let r = simulate(&Scenario::paper(), ControllerKind::Mixed, &cfg);
                let s = r.summary();
                assert!(
                    s.rig_changes.is_empty(),
                    "noise {noise_px} px, actuation {actuation_noise_mm} mm, seed {seed}: {:?}",
                    s.rig_changes
                );
                tested_runs += usize::from(s.calibration.valid);
            }
        }
    }
    // The test only means something when the runs calibrate (the test needs a valid p).
    assert!(tested_runs >= 150, "{tested_runs} runs calibrated");
}

/// One station off by itself is no moved rig: the point simulator's approaches with the
/// end-effector's right-view u off by 1–3 px on all the frames of one station (the 7th),
/// 0.25 px of noise. Its step fails the test (χ²₄ in the hundreds), but the step over it,
/// from the station before to the next, does not: no change is declared and the approach
/// converges with its calibration. Before (the first station over the threshold was a
/// change) such runs declared one (the first: 1 px, seed 6, χ²₄ 49 at frame 69).
#[test]
fn one_station_off_by_itself_is_no_rig_change() {
    for du in [1.0, -2.0, 3.0] {
        for seed in 0..8 {
            let cfg = SimConfig {
                noise_px: 0.25,
                seed,
                biased_station: Some((6, du)),
                ..SimConfig::default()
            };
            let r = simulate(&Scenario::paper(), ControllerKind::Mixed, &cfg);
            let s = r.summary();
            assert!(
                s.rig_changes.is_empty(),
                "bias {du} px, seed {seed}: {:?}",
                s.rig_changes
            );
            assert!(
                r.converged && s.calibration.valid,
                "bias {du} px, seed {seed}: {} steps",
                r.steps
            );
        }
    }
}

/// A rig moved mid-run: the change is declared within three stations of the bump, the
/// window restarts with the moved rig's stations, and the approach after the change
/// takes ≤ 12 steps to ≤ 2 mm; with `p6_bar`, the
/// moved rig's p6 within 1 % too. Returns (steps after the change, final error).
fn moved_and_recalibrated(name: &str, seed: u64, p6_bar: bool) -> (usize, f64) {
    let scn = RenderScenario::by_name(name).expect("scenario");
    let opts = RenderedRunOptions {
        seed,
        max_steps: 60,
        ..RenderedRunOptions::default()
    };
    let run = run_rendered(
        &scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &opts,
        Vec::new(),
    )
    .expect("run");
    let summary = &run.report.summary;
    let bump = support::bump_frame(&run.truth);
    let frames_per_step = AppConfig::default().control.frames_per_step as u64;
    assert_eq!(
        summary.rig_changes.len(),
        1,
        "{name} seed {seed}: {:?}",
        summary.rig_changes
    );
    let change = summary.rig_changes[0].frame;
    assert!(
        change >= bump && change < bump + 3 * frames_per_step,
        "{name} seed {seed}: bump at frame {bump}, detected at {change}"
    );
    let after = summary
        .frames
        .iter()
        .filter(|f| f.frame >= change && f.command_robot_mm.is_some())
        .count();
    let sim = &run.simulation;
    let p = summary.calibration.p.expect("a valid calibration at the end");
    let true_p = run.truth.frames.last().and_then(|f| f.p).expect("per-frame p");
    let p6 = (p[5] / true_p[5] - 1.0).abs();
    eprintln!(
        "{name} seed {seed}: bump {bump}, change {change}, {} steps ({after} after it), final {:.2} mm, p6 {:.2} %",
        sim.steps,
        sim.final_true_error_mm,
        100.0 * p6
    );
    assert!(
        sim.converged && sim.final_true_error_mm <= 2.0,
        "{name} seed {seed}: {sim:?}"
    );
    assert!(after <= 12, "{name} seed {seed}: {after} steps after the change");
    assert!(
        !p6_bar || p6 <= 0.01,
        "{name} seed {seed}: p6 off by {:.2} %",
        100.0 * p6
    );
    (after, sim.final_true_error_mm)
}

/// A rig moved during the approach's 6th step (`bumped-mid-approach`): the change is
/// declared at frame 70, one station after the bump, and the window restarts near the
/// goal with the prior the calibration before the change carries (p1..p5 and p7: see
/// `carried_prior`). Seeds 0–9 (release): 14 steps (7 after the change), 0.90–0.94 mm,
/// p6 0.03–0.18 % off the moved rig's. Before the carried prior, the short window's p6
/// was 2.16 % and 1.19 % off on seeds 7 and 9 (17 steps, 1.26–1.37 mm).
#[test]
fn a_rig_moved_while_a_step_is_under_way_is_detected_and_recalibrated() {
    // Seeds 0–2 by default; `STEREOSERVO_BUMP_SEEDS=10` for ten.
    for seed in 0..bump_seeds() {
        moved_and_recalibrated("bumped-mid-approach", seed, true);
    }
}

/// A rig moved during the 4th step (`bumped-early`), when the calibration in force has
/// four stations, fewer than an ordinary test needs ([calibration.rig_change]
/// min_stations = 6): the window's next fit misfits (its stations no longer fit one rig),
/// which admits the test of the step against that calibration; the change is declared at
/// frame 50, one station after the bump. Seeds 0–9 (release): 12 steps, 0.49–0.55 mm, p6
/// 0.02–0.39 % off. Before, the change went undetected: the fits over old and new
/// stations failed on their residual until the old ones left the 30-station window
/// (39–40 steps).
#[test]
fn a_rig_moved_before_the_calibration_has_six_stations_is_detected_and_recalibrated() {
    for seed in 0..bump_seeds().min(2) {
        moved_and_recalibrated("bumped-early", seed, true);
    }
}

/// `STEREOSERVO_BUMP_SEEDS` (default 3).
fn bump_seeds() -> u64 {
    std::env::var("STEREOSERVO_BUMP_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
}

/// A rig knocked while the robot is away and holds still (`bumped-rig-still`: four frames
/// into the retreat's last station, not with a move): the marks settle at their new place
/// under the held reading, a new station starts there, and the change is declared and
/// recalibrated as after `bumped-rig`. Before: every frame after the knock was "moving"
/// (off its station's marks under a held reading), no station settled, and the loop held
/// for good 300 mm from the goal (no change declared). Seeds 0 and 1: the change at frame
/// 176, 22 steps, 0.85 / 0.87 mm.
#[test]
fn a_rig_knocked_while_the_robot_holds_still_is_detected_and_recalibrated() {
    for seed in 0..2 {
        moved_and_recalibrated("bumped-rig-still", seed, true);
    }
}
