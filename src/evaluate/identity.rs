//! Whether a summary was made from the recording it is scored against: a summary of
//! another recording is refused, not scored.
//!
//! Two checks, both on what every summary already carries (no field of its own names the
//! recording):
//! - **Frames.** The summary has one entry per frame of the recording (`frames_total`), so
//!   it must have the recording's number of frames when that is known, and its frame
//!   numbers must meet the truth's.
//! - **The target's pixels.** Two recordings may have the same number of frames and image
//!   size (`fixtures/paper` and `fixtures/distortion` both have 120 frames of 640×480), so
//!   the target's pixels the summary found are compared with the truth's, frame by frame.
//!   A centroid of the target's blob lies inside the target's silhouette, so within its
//!   image radius ku·R/Zp of the true centre (R the rendered target's radius, 35 mm, Zp
//!   its depth): the pixels of a summary of this recording are within it in every frame
//!   where the target was found (in practice within a fraction of a pixel), while another
//!   scene's target is elsewhere. The median over the used frames is compared, so that a
//!   few frames of a wrong blob (a distractor taken for the target) do not refuse a run.

use super::{EvaluateError, Truth};
use crate::stats::median;
use crate::summary::Summary;

/// The radius of the rendered target sphere, mm (the renderer's default `[render] target`).
fn target_radius_mm() -> f64 {
    crate::sim::render::RenderConfig::default().target.radius_mm
}

/// Refuses `summary` when it was not made from the recording of `truth` (with
/// `frame_count` frames, when known). `summary_path` and `recording_path` name both in the
/// error.
pub(super) fn check_same_recording(
    summary: &Summary,
    truth: &Truth,
    frame_count: Option<usize>,
    summary_path: &std::path::Path,
    recording_path: &std::path::Path,
) -> Result<(), EvaluateError> {
    let refuse = |why: String| EvaluateError::OtherRecording {
        summary: summary_path.to_path_buf(),
        recording: recording_path.to_path_buf(),
        why,
    };
    if let Some(n) = frame_count.filter(|&n| n != summary.frames_total) {
        return Err(refuse(format!(
            "it has {} frames, the recording {n}",
            summary.frames_total
        )));
    }
    let by_frame = super::scoring::truth_index(truth);
    if !summary.frames.is_empty() && summary.frames.iter().all(|f| !by_frame.contains_key(&f.frame)) {
        return Err(refuse(
            "none of its frame numbers is a frame of the recording's truth".into(),
        ));
    }
    let mut offsets = Vec::new();
    let mut radii = Vec::new();
    for f in &summary.frames {
        let (Some(found), Some(tf)) = (&f.target_px, by_frame.get(&f.frame)) else {
            continue;
        };
        let t = &tf.target_px;
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        offsets.push(d(found.left, t.left).max(d(found.right, t.right)));
        let zp = tf.target_rig_mm.map_or(truth.target_rig_mm[2], |p| p[2]);
        radii.push(truth.rig.ku * target_radius_mm() / zp);
    }
    if offsets.iter().chain(&radii).any(|v| !v.is_finite()) || offsets.is_empty() {
        return Ok(());
    }
    let (offset, radius) = (median(&offsets), median(&radii));
    if offset > radius {
        return Err(refuse(format!(
            "its target is a median {offset:.1} px from the truth's, beyond the target's image radius of {radius:.1} px"
        )));
    }
    Ok(())
}
