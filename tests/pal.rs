//! PAL frames with kv/ku estimated (by default: `[calibration] estimate_kv_over_ku =
//! "auto"` estimates it on a BT.601 frame size such as these 720×576),
//! pixels 59:54 wide (ku/kv = 54/59), the chroma low-passed along rows as a composite
//! signal's is. Still (`pal`), and filmed while it moves (`pal-transit-lag2`: interlaced,
//! three frames in transit per move, the readings two frames late).
//!
//! The yellow target's image is 9 % taller than wide there. Before the weak-luma arcs of a
//! rim were filled with the blob's own ellipse (`vision::refine::outline`), they were
//! filled with a disc of its area: the target's right-view centroid was 0.21–0.25 px off
//! (median), a disparity bias of 0.13 px, 2 mm of r_pq at 1.5 m, and `pal` seed 2 ended
//! 2.73 mm from its goal.
//!
//! Seeds 0–2 (`pal`) and 0 and 9 (`pal-transit-lag2`) by default;
//! `STEREOSERVO_PAL_SEEDS=10` for ten of each.

use stereoservo::config::AppConfig;
use stereoservo::control::{ControllerKind, Mode};
use stereoservo::recording::{FRAME_RATE_HZ, RecordingSource, open_recording};
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario, RenderedRunOptions, run_rendered};
use stereoservo::summary::Summary;

#[path = "support/filmed.rs"]
mod filmed;
use filmed::{quantile, replay, settled_r_pq};

/// The median centroid error allowed per view for the still target, px: half the issues'
/// 0.2 px centroid bar, and under the 0.13 px disparity bias that cost 2 mm of r_pq.
const MAX_TARGET_MEDIAN_PX: f64 = 0.1;

/// The target's centroid errors against the truth over the frames of `s`, per view
/// (left, right), px.
fn target_errors(s: &Summary, rec: &std::path::Path) -> [Vec<f64>; 2] {
    let opened = open_recording(rec).unwrap();
    let truth = opened.truth().expect("truth.json");
    let mut out = [Vec::new(), Vec::new()];
    for f in &s.frames {
        let Some(tf) = truth.frames.iter().find(|t| t.frame == f.frame) else {
            continue;
        };
        let Some(m) = f.target_px.as_ref() else { continue };
        let t = &tf.target_px;
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        out[0].push(d(m.left, t.left));
        out[1].push(d(m.right, t.right));
    }
    out
}

/// The closed loop of `name` on `seed` and its recording replayed: the bars of the issues
/// ("any rig", "filmed while it moves"): ≤ 12 steps to ≤ 2 mm; valid by the first half
/// of the run; r_pq on settled frames median ≤ 2 mm, p95 ≤ 5 mm; the lag found to the
/// frame; no rig change; and the target's centroid under [`MAX_TARGET_MEDIAN_PX`].
fn meets_the_bars(name: &str, seed: u64, lag_frames: f64) {
    let scn = RenderScenario::by_name(name).expect("scenario");
    // The default configuration: kv/ku is estimated because the frames are 720×576.
    let cfg = AppConfig::default();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run");
    let opts = RenderedRunOptions {
        seed,
        record: Some(RecordTo::Directory(rec.clone())),
        ..RenderedRunOptions::default()
    };
    let run = run_rendered(&scn, cfg.stages(), ControllerKind::Mixed, &opts, Vec::new()).expect("rendered run");
    let sim = &run.simulation;
    let s = replay(&scn, cfg, &rec);
    let (r_median, r_p95, first) = settled_r_pq(&s, &rec);
    let [mut left, mut right] = target_errors(&s, &rec);
    let (tl, tr) = (quantile(&mut left, 0.5), quantile(&mut right, 0.5));
    let lag = s.calibration.robot_lag_s.unwrap_or(0.0) * FRAME_RATE_HZ;
    eprintln!(
        "{name} seed {seed}: {} steps to {:.2} mm; valid from {first} of {}; settled r_pq median {r_median:.2} p95 {r_p95:.2} mm; \
         target centroid median {tl:.3} / {tr:.3} px; lag {lag:.2} frames; kv/ku {:?}",
        sim.steps,
        sim.final_true_error_mm,
        s.frames.len(),
        s.calibration.kv_over_ku
    );
    assert!(sim.converged && sim.steps <= 12, "{name} seed {seed}: {sim:?}");
    assert!(sim.final_true_error_mm <= 2.0, "{name} seed {seed}: {sim:?}");
    assert!(
        s.calibration.valid && first <= s.frames.len() / 2,
        "{name} seed {seed}: valid from {first}"
    );
    assert!(
        r_median <= 2.0 && r_p95 <= 5.0,
        "{name} seed {seed}: r_pq {r_median} / {r_p95}"
    );
    assert!((lag - lag_frames).abs() < 1e-3, "{name} seed {seed}: lag {lag} frames");
    assert!(s.rig_changes.is_empty(), "{name} seed {seed}: {:?}", s.rig_changes);
    // Once position-based, the loop stays so: an estimate that crosses an uncertainty
    // bound by a hair near the goal leaves the valid one in force.
    let first_pbvs = s
        .frames
        .iter()
        .position(|f| f.mode == Mode::Pbvs)
        .expect("a PBVS command");
    let back: Vec<u64> = s.frames[first_pbvs..]
        .iter()
        .filter(|f| f.mode == Mode::Ibvs)
        .map(|f| f.frame)
        .collect();
    assert!(
        back.is_empty(),
        "{name} seed {seed}: image-based again at frames {back:?}"
    );
    assert!(
        tl <= MAX_TARGET_MEDIAN_PX && tr <= MAX_TARGET_MEDIAN_PX,
        "{name} seed {seed}: target centroid median {tl:.3} / {tr:.3} px"
    );
}

#[test]
fn pal_frames_calibrate_and_converge() {
    for seed in 0..filmed::seeds("STEREOSERVO_PAL_SEEDS", 3) {
        meets_the_bars("pal", seed, 0.0);
    }
}

/// Seeds 0 and 9 by default: seed 9 is the one of ten whose estimate near the goal went
/// over the bound on σ of r* through kv/ku (0.51–0.62 mm against 0.5) after a valid one;
/// the loop went back to image-based control, 40 mm away, and took 16 steps.
#[test]
fn pal_frames_filmed_while_they_move_calibrate_and_converge() {
    let seeds: Vec<u64> = match std::env::var("STEREOSERVO_PAL_SEEDS") {
        Ok(_) => (0..filmed::seeds("STEREOSERVO_PAL_SEEDS", 2)).collect(),
        Err(_) => vec![0, 9],
    };
    for seed in seeds {
        meets_the_bars("pal-transit-lag2", seed, 2.0);
    }
}
