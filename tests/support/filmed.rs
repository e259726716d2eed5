//! What the tests of frames filmed in motion share (`transit`, `reading_lag`,
//! `interlaced`): how many seeds, the quantile, the replay of a recording and the settled
//! frames' r_pq errors against its truth.

use stereoservo::config::AppConfig;
use stereoservo::evaluate::true_r_pq;
use stereoservo::pipeline::process_recording;
use stereoservo::recording::{RecordingSource, open_recording};
use stereoservo::sim::closed_loop::RenderScenario;
use stereoservo::summary::Summary;

/// The seeds to run: `var`'s value, else `default`.
pub fn seeds(var: &str, default: u64) -> u64 {
    std::env::var(var).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// The q-quantile of `v` (nearest rank).
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// The recording `rec` processed alone with `cfg` and the scenario's goal.
pub fn replay(scn: &RenderScenario, mut cfg: AppConfig, rec: &std::path::Path) -> Summary {
    scn.set_goal(&mut cfg.control);
    process_recording(rec, cfg.stages(), false, Vec::new(), None)
        .expect("replay")
        .summary
}

/// The settled frames' r_pq errors against the truth (median, p95), mm, and the frame
/// from which r_pq is given.
pub fn settled_r_pq(s: &Summary, rec: &std::path::Path) -> (f64, f64, usize) {
    let opened = open_recording(rec).unwrap();
    let truth = opened.truth().expect("truth.json");
    let mut settled: Vec<f64> = s
        .frames
        .iter()
        .filter(|f| !f.moving)
        .filter_map(|f| {
            let r = f.r_pq_rig_mm?;
            let t = true_r_pq(truth, truth.frames.iter().find(|t| t.frame == f.frame)?);
            Some((0..3).map(|k| (r[k] - t[k]).powi(2)).sum::<f64>().sqrt())
        })
        .collect();
    assert!(!settled.is_empty(), "no r_pq on a settled frame");
    let first = s
        .frames
        .iter()
        .position(|f| f.r_pq_rig_mm.is_some())
        .expect("r_pq once valid");
    (quantile(&mut settled, 0.5), quantile(&mut settled, 0.95), first)
}
