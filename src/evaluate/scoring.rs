//! Scoring a run against truth: the error statistics ([`Stats`]), the error of each
//! calibrated parameter, the centroid and r_pq errors of the frames matched to truth by
//! frame number, the verdict on each skipped frame, the PBVS takeover and the final
//! distance to the goal.

use std::collections::{BTreeMap, HashMap};

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::Serialize;

use super::{BORDER_MARGIN_PX, DEPTH_BIN_MM, EvaluateOptions, PARAM_NAMES, true_r_pq};
use crate::control::Mode;
use crate::recording::{Truth, TruthFrame};
use crate::stats::percentile_sorted;
use crate::summary::{FrameSummary, SimulationSummary, StereoPxJson, Summary};

/// Median, 95th percentile, maximum and count of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Number of values.
    pub count: usize,
    /// Median (null when empty).
    pub median: Option<f64>,
    /// 95th percentile (null when empty).
    pub p95: Option<f64>,
    /// Maximum (null when empty).
    pub max: Option<f64>,
    /// Mean (null when empty).
    pub mean: Option<f64>,
}

impl Stats {
    /// The statistics of `values` (non-finite values are left out).
    pub fn of(values: &[f64]) -> Stats {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let mean = (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        Stats {
            count: v.len(),
            median: percentile_sorted(&v, 0.5),
            p95: percentile_sorted(&v, 0.95),
            max: v.last().copied(),
            mean,
        }
    }
}

/// The error of one parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamError {
    /// "p1".."p7".
    pub param: String,
    /// Its meaning (u'10, …).
    pub name: String,
    /// True value.
    pub truth: f64,
    /// Estimated value.
    pub estimate: f64,
    /// Estimated − true.
    pub error: f64,
    /// (Estimated − true) / true; null when the true value is 0.
    pub relative_error: Option<f64>,
}

/// Centroid errors, px: distance between the summary's and the truth's pixel, both
/// cameras pooled.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CentroidErrors {
    /// The target P.
    pub target: Stats,
    /// The end-effector mark Q.
    pub end_effector: Stats,
}

/// The error of the estimated r_pq on one axis (estimated − true, mm).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisError {
    /// "X", "Y" or "Z".
    pub axis: String,
    /// Signed error: its mean is the bias.
    pub signed: Stats,
    /// Absolute error.
    pub absolute: Stats,
}

/// The r_pq error in one depth bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthBin {
    /// Lower edge of the bin (true Zq), mm.
    pub zq_from_mm: f64,
    /// Upper edge, mm.
    pub zq_to_mm: f64,
    /// ‖estimated − true r_pq‖ in the bin, mm.
    pub error_mm: Stats,
}

/// Errors of the estimated r_pq.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RpqErrors {
    /// ‖estimated r_pq − true r_pq‖, mm, over frames with an estimate and truth.
    pub norm_mm: Stats,
    /// Per axis.
    pub axes: Vec<AxisError>,
    /// By the end-effector's true depth Zq, 100 mm bins, ascending.
    pub by_depth: Vec<DepthBin>,
}

/// One skipped frame and whether truth explains it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkippedFrame {
    /// Frame number.
    pub frame: u64,
    /// The summary's reason.
    pub reason: String,
    /// Whether the skip was justified.
    pub justified: bool,
    /// What truth says ("target not fully visible", "no truth for this frame", "both
    /// markers visible", …).
    pub truth_says: String,
}

/// The skipped frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkipReport {
    /// Frames skipped.
    pub count: usize,
    /// Skips that truth explains (or cannot contradict).
    pub justified: usize,
    /// Skips of frames whose truth shows both markers fully visible.
    pub unexplained: usize,
    /// Frame numbers of the unexplained skips.
    pub unexplained_frames: Vec<u64>,
    /// Frames used although truth shows a marker not fully visible.
    pub missed: usize,
    /// Frame numbers of the missed skips.
    pub missed_frames: Vec<u64>,
    /// Every skipped frame.
    pub frames: Vec<SkippedFrame>,
}

/// When PBVS took over.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PbvsReport {
    /// The first frame with mode `pbvs`.
    pub first_frame: Option<u64>,
    /// Its step: 1 + the commands issued before it (the simulator's convention).
    pub from_step: Option<usize>,
    /// Frames with a command.
    pub commanded_frames: usize,
    /// The summary's `simulation` object, when present.
    pub simulation: Option<SimulationSummary>,
    /// Whether `from_step` agrees with `simulation.pbvs_from_step` (null without it).
    pub agrees_with_simulation: Option<bool>,
}

/// Distance to the goal r* at the last frame with truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FinalError {
    /// The frame.
    pub frame: u64,
    /// ‖true r_pq − r*‖, mm.
    pub true_error_mm: f64,
    /// ‖estimated r_pq − r*‖, mm, when estimated at that frame.
    pub estimated_error_mm: Option<f64>,
}

/// Visibility of one marker according to truth.
fn marker_visible(px: Option<&StereoPxJson>, size: [f64; 2]) -> bool {
    let Some(px) = px else { return false };
    [px.left, px.right].iter().all(|&[u, v]| {
        u.is_finite()
            && v.is_finite()
            && u >= BORDER_MARGIN_PX
            && v >= BORDER_MARGIN_PX
            && u <= size[0] - BORDER_MARGIN_PX
            && v <= size[1] - BORDER_MARGIN_PX
    })
}

/// The truth pixels of (target, end-effector). Kept as options so that a truth format
/// with null pixels for an unseen marker needs no change here.
fn truth_marker_px(tf: &TruthFrame) -> (Option<&StereoPxJson>, Option<&StereoPxJson>) {
    (Some(&tf.target_px), Some(&tf.end_effector_px))
}

/// Distance between two points, in their unit.
fn distance3(a: [f64; 3], b: [f64; 3]) -> f64 {
    (Vector3::from(a) - Vector3::from(b)).norm()
}

/// Distance between two pixels, px.
fn distance2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (Vector2::from(a) - Vector2::from(b)).norm()
}

fn centroid_errors(est: Option<&StereoPxJson>, truth: Option<&StereoPxJson>, out: &mut Vec<f64>) {
    if let (Some(e), Some(t)) = (est, truth) {
        out.push(distance2(e.left, t.left));
        out.push(distance2(e.right, t.right));
    }
}

/// Frame number → truth frame.
pub(super) fn truth_index(truth: &Truth) -> HashMap<u64, &TruthFrame> {
    truth.frames.iter().map(|f| (f.frame, f)).collect()
}

/// The image size for the visibility test and whether it is known: the option's, else
/// twice camera 1's principal point.
pub(super) fn image_size(opts: &EvaluateOptions, truth: &Truth) -> ([u32; 2], bool) {
    match opts.image_size_px {
        Some(s) => (s, true),
        None => {
            let w = (2.0 * truth.rig.u10).round().clamp(1.0, u32::MAX as f64) as u32;
            let h = (2.0 * truth.rig.v10).round().clamp(1.0, u32::MAX as f64) as u32;
            ([w, h], false)
        }
    }
}

/// The errors of the robot-frame r_pq, mm.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RpqRobotErrors {
    /// ‖error‖.
    pub norm_mm: Stats,
    /// Per robot axis (X, Y, Z): the signed and absolute error.
    pub axes: Vec<AxisError>,
}

/// The angle of a rotation matrix `m`, degrees, in [0, 180]: atan2 of the sine (half
/// the norm of the skew part) over the cosine ((trace − 1)/2), accurate near 0 and π,
/// where acos of the trace alone loses digits.
pub fn rotation_angle_deg(m: &Matrix3<f64>) -> f64 {
    let skew = Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]);
    (0.5 * skew.norm()).atan2(0.5 * (m.trace() - 1.0)).to_degrees()
}

/// The angle of R_est · R_trueᵀ, degrees, when the summary and the truth both have the
/// hand-eye rotation.
pub(super) fn rotation_error_deg(summary: &Summary, truth: &Truth) -> Option<f64> {
    let est = summary.calibration.rig_from_robot?;
    let r_true = truth.rig_from_robot_matrix()?;
    let r_est = Matrix3::from_fn(|i, j| est[i][j]);
    Some(rotation_angle_deg(&(r_est * r_true.transpose())))
}

/// The robot-frame r_pq errors of the used frames that have `r_pq_robot_mm` and a truth
/// frame, the truth turned by the true rotation: r_robot = Rᵀ r_rig. `None` without the
/// true rotation or without a single such frame.
pub(super) fn r_pq_robot_errors(
    summary: &Summary,
    truth: &Truth,
    by_frame: &HashMap<u64, &TruthFrame>,
) -> Option<RpqRobotErrors> {
    let robot_from_rig = truth.rig_from_robot_matrix()?.transpose();
    let mut norm = Vec::new();
    let mut axes: [Vec<f64>; 3] = Default::default();
    for f in summary.frames.iter().filter(|f| f.skipped.is_none()) {
        let (Some(est), Some(tf)) = (f.r_pq_robot_mm, by_frame.get(&f.frame)) else {
            continue;
        };
        let r_true = robot_from_rig * Vector3::from(true_r_pq(truth, tf));
        let e = Vector3::from(est) - r_true;
        norm.push(e.norm());
        for (axis, v) in axes.iter_mut().zip(e.iter()) {
            axis.push(*v);
        }
    }
    if norm.is_empty() {
        return None;
    }
    let axes = ["X", "Y", "Z"]
        .iter()
        .zip(&axes)
        .map(|(name, v)| AxisError {
            axis: name.to_string(),
            signed: Stats::of(v),
            absolute: Stats::of(&v.iter().map(|x| x.abs()).collect::<Vec<_>>()),
        })
        .collect();
    Some(RpqRobotErrors {
        norm_mm: Stats::of(&norm),
        axes,
    })
}

/// The error of each of p1..p7 when the summary's calibration is valid.
pub(super) fn param_errors(summary: &Summary, truth: &Truth) -> Option<Vec<ParamError>> {
    let (true, Some(p)) = (summary.calibration.valid, summary.calibration.p) else {
        return None;
    };
    Some(
        (0..7)
            .map(|i| {
                let error = p[i] - truth.p[i];
                ParamError {
                    param: format!("p{}", i + 1),
                    name: PARAM_NAMES[i].to_string(),
                    truth: truth.p[i],
                    estimate: p[i],
                    error,
                    relative_error: (truth.p[i] != 0.0).then(|| error / truth.p[i]),
                }
            })
            .collect(),
    )
}

/// Whether a skip was justified and what truth says, from whether the frame has truth
/// and whether each marker (target, end-effector) is fully visible in it.
fn skip_verdict(has_truth: bool, target_visible: bool, end_effector_visible: bool) -> (bool, String) {
    let (justified, says) = match (has_truth, target_visible, end_effector_visible) {
        (false, _, _) => (true, "no truth for this frame"),
        (true, true, true) => (false, "both markers fully visible"),
        (true, false, false) => (true, "neither marker fully visible"),
        (true, false, true) => (true, "target not fully visible"),
        (true, true, false) => (true, "end-effector not fully visible"),
    };
    (justified, says.to_string())
}

/// The errors of the summary's frames against their truth frames, gathered frame by
/// frame.
#[derive(Debug, Default)]
pub(super) struct FrameScores {
    /// Summary frames without a truth frame.
    pub frames_without_truth: usize,
    target_px: Vec<f64>,
    end_effector_px: Vec<f64>,
    rpq_norm: Vec<f64>,
    rpq_axis: [Vec<f64>; 3],
    /// ‖r_pq error‖ by depth bin index.
    rpq_by_bin: BTreeMap<i64, Vec<f64>>,
    skipped: Vec<SkippedFrame>,
    missed_frames: Vec<u64>,
}

impl FrameScores {
    /// Scores every frame of `summary` against its truth frame (`by_frame`), the
    /// visibility tested in an image of `size` px.
    pub fn gather(summary: &Summary, truth: &Truth, by_frame: &HashMap<u64, &TruthFrame>, size: [f64; 2]) -> Self {
        let mut scores = Self::default();
        for f in &summary.frames {
            scores.add(f, by_frame.get(&f.frame).copied(), truth, size);
        }
        scores
    }

    fn add(&mut self, f: &FrameSummary, tf: Option<&TruthFrame>, truth: &Truth, size: [f64; 2]) {
        if tf.is_none() {
            self.frames_without_truth += 1;
        }
        let (t_px, q_px) = match tf {
            Some(tf) => truth_marker_px(tf),
            None => (None, None),
        };
        let t_vis = tf.is_some() && marker_visible(t_px, size);
        let q_vis = tf.is_some() && marker_visible(q_px, size);

        if let Some(reason) = &f.skipped {
            let (justified, truth_says) = skip_verdict(tf.is_some(), t_vis, q_vis);
            self.skipped.push(SkippedFrame {
                frame: f.frame,
                reason: reason.clone(),
                justified,
                truth_says,
            });
            return;
        }
        if tf.is_some() && !(t_vis && q_vis) {
            self.missed_frames.push(f.frame);
        }

        centroid_errors(f.target_px.as_ref(), t_px, &mut self.target_px);
        centroid_errors(f.end_effector_px.as_ref(), q_px, &mut self.end_effector_px);

        if let (Some(est), Some(tf)) = (f.r_pq_rig_mm, tf) {
            let e = Vector3::from(est) - Vector3::from(true_r_pq(truth, tf));
            let n = e.norm();
            self.rpq_norm.push(n);
            for (axis, v) in self.rpq_axis.iter_mut().zip(e.iter()) {
                axis.push(*v);
            }
            let zq = tf.end_effector_rig_mm[2];
            if zq.is_finite() {
                self.rpq_by_bin
                    .entry((zq / DEPTH_BIN_MM).floor() as i64)
                    .or_default()
                    .push(n);
            }
        }
    }

    /// The centroid error statistics.
    pub fn centroids(&self) -> CentroidErrors {
        CentroidErrors {
            target: Stats::of(&self.target_px),
            end_effector: Stats::of(&self.end_effector_px),
        }
    }

    /// The r_pq error statistics: overall, per axis and by depth bin.
    pub fn r_pq(&self) -> RpqErrors {
        let axes = ["X", "Y", "Z"]
            .iter()
            .zip(&self.rpq_axis)
            .map(|(name, v)| AxisError {
                axis: name.to_string(),
                signed: Stats::of(v),
                absolute: Stats::of(&v.iter().map(|x| x.abs()).collect::<Vec<_>>()),
            })
            .collect();
        let by_depth = self
            .rpq_by_bin
            .iter()
            .map(|(&k, v)| DepthBin {
                zq_from_mm: k as f64 * DEPTH_BIN_MM,
                zq_to_mm: (k + 1) as f64 * DEPTH_BIN_MM,
                error_mm: Stats::of(v),
            })
            .collect();
        RpqErrors {
            norm_mm: Stats::of(&self.rpq_norm),
            axes,
            by_depth,
        }
    }

    /// The skipped frames with their verdicts, and the missed skips.
    pub fn into_skips(self) -> SkipReport {
        let unexplained_frames: Vec<u64> = self.skipped.iter().filter(|s| !s.justified).map(|s| s.frame).collect();
        SkipReport {
            count: self.skipped.len(),
            justified: self.skipped.len() - unexplained_frames.len(),
            unexplained: unexplained_frames.len(),
            unexplained_frames,
            missed: self.missed_frames.len(),
            missed_frames: self.missed_frames,
            frames: self.skipped,
        }
    }
}

/// When PBVS took over: its first frame and step (1 + the commands issued before it).
pub(super) fn pbvs_report(summary: &Summary) -> PbvsReport {
    let mut commands_before = 0usize;
    let mut first = None;
    for f in &summary.frames {
        if f.mode == Mode::Pbvs && first.is_none() {
            first = Some((f.frame, commands_before + 1));
        }
        if f.command_robot_mm.is_some() {
            commands_before += 1;
        }
    }
    let simulation = summary.simulation.clone();
    let agrees_with_simulation = simulation.as_ref().map(|s| s.pbvs_from_step == first.map(|f| f.1));
    PbvsReport {
        first_frame: first.map(|f| f.0),
        from_step: first.map(|f| f.1),
        commanded_frames: commands_before,
        simulation,
        agrees_with_simulation,
    }
}

/// Distance to the goal r* at the last summary frame that has truth; else at the last
/// truth frame.
pub(super) fn final_error(
    summary: &Summary,
    truth: &Truth,
    by_frame: &HashMap<u64, &TruthFrame>,
    r_star: [f64; 3],
) -> Option<FinalError> {
    let (frame, tf, est) = summary
        .frames
        .iter()
        .rev()
        .find_map(|f| by_frame.get(&f.frame).map(|tf| (f.frame, *tf, f.r_pq_rig_mm)))
        .or_else(|| truth.frames.last().map(|tf| (tf.frame, tf, None)))?;
    Some(FinalError {
        frame,
        true_error_mm: distance3(true_r_pq(truth, tf), r_star),
        estimated_error_mm: est.map(|e| distance3(e, r_star)),
    })
}
