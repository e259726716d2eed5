//! Evaluation of a run against the ground truth of a synthetic recording: the library
//! side of `stereoservo evaluate SUMMARY RECORDING [--plots DIR]`.
//!
//! [`evaluate`] (or [`evaluate_with`], which also takes the image size) compares a
//! [`Summary`] with the recording's [`Truth`] and gives an [`Evaluation`]: the error of
//! the calibrated p, the centroid error in pixels, the error of the estimated r_pq
//! (overall, per axis and by the end-effector's true depth), whether each skipped frame
//! was rightly skipped, and when PBVS took over. It serialises to JSON and renders as a
//! Markdown report ([`Evaluation::to_markdown`]). [`write_plots`] draws the paper's
//! figures (Fig. 6: relative depth against depth; Fig. 8: the approach trajectory).
//!
//! The parts: `scoring` (the statistics and the matching of summary to truth frames),
//! `report` (the Markdown report), `plots` (the figures).
//!
//! Choices where the brief is silent:
//! - Frames are matched by frame number. A summary frame without a truth frame is left
//!   out of every error statistic.
//! - Statistics: percentiles interpolate linearly between order statistics (numpy's
//!   default, [`crate::stats`]); the median is the 0.5 percentile.
//! - A marker is "fully visible" in truth when its truth frame exists, both cameras have
//!   finite pixels, and those are at least [`BORDER_MARGIN_PX`] inside the image. Without a
//!   known image size ([`evaluate`]) the size is taken as twice camera 1's principal
//!   point, and the report says so.
//! - A skip is *justified* unless truth shows both markers fully visible; then it is
//!   *unexplained*. A *missed skip* is a frame that was used although its truth frame
//!   shows a marker not fully visible.
//! - "Step" counts commands, from 1, as the simulator's `pbvs_from_step` does: the first
//!   PBVS step is 1 + the number of frames with a command before the first PBVS frame.
//! - Depth bins are 100 mm wide, `[k·100, (k+1)·100)` of the end-effector's true Zq.
//! - `truth.json` has pixels for both markers in every truth frame, so a marker is "not
//!   visible" in truth when its frame is missing or its pixels are within the border
//!   margin or outside the image. (Should the truth format gain null pixels for an unseen
//!   marker, only `truth_marker_px` needs to change.)
//! - Plots: `trajectory.png` shows r_pq = P − Q per axis against the step, taking the
//!   last frame of each step; `depth*.png` use every used frame with truth and an
//!   estimate. They are drawn by plotters with the bundled DejaVu Sans (pure Rust
//!   `ab_glyph`, no system fonts) into a buffer and encoded by the `image` crate.

mod identity;
mod plots;
mod report;
mod scoring;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use self::plots::{DEPTH_ERROR_PLOT_SIZE, DEPTH_PLOT_SIZE, TRAJECTORY_PLOT_SIZE};
pub use self::scoring::{
    AxisError, CentroidErrors, DepthBin, FinalError, ParamError, PbvsReport, RpqErrors, RpqRobotErrors, SkipReport,
    SkippedFrame, Stats, rotation_angle_deg,
};
use self::scoring::{
    FrameScores, final_error, image_size, param_errors, pbvs_report, r_pq_robot_errors, rotation_error_deg, truth_index,
};
use crate::recording::{RecordingError, RecordingSource, Truth, TruthFrame, open_recording};
use crate::summary::{Summary, SummaryError};

/// How far inside the image (px) a truth pixel must be for its marker to count as fully
/// visible.
pub const BORDER_MARGIN_PX: f64 = 3.0;

/// Width of the depth bins of the r_pq error, mm.
pub const DEPTH_BIN_MM: f64 = 100.0;

/// Names of the parameters p1..p7, as in the paper.
pub const PARAM_NAMES: [&str; 7] = ["u'10", "v10", "u'20", "v20", "ku", "D'ku/Zp", "D'ku"];

/// Errors of the evaluation. Each message is one line naming the file.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    /// The summary could not be read.
    #[error(transparent)]
    Summary(#[from] SummaryError),
    /// The recording could not be opened.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The first argument is a directory or a recording: a recording given where the
    /// summary goes.
    #[error(
        "SUMMARY {} is {what}, not a summary JSON: the arguments are SUMMARY then RECORDING (swapped?)",
        path.display()
    )]
    SummaryIsRecording {
        /// The argument.
        path: PathBuf,
        /// "a directory" or "a recording".
        what: &'static str,
    },
    /// The second argument is a summary: a summary given where the recording goes.
    #[error(
        "RECORDING {} is a summary JSON, not a recording (a directory or .mcap): the arguments are SUMMARY then RECORDING (swapped?)",
        path.display()
    )]
    RecordingIsSummary {
        /// The argument.
        path: PathBuf,
    },
    /// The summary was made from another recording.
    #[error("{} is not a summary of {}: {why}", summary.display(), recording.display())]
    OtherRecording {
        /// The summary.
        summary: PathBuf,
        /// The recording.
        recording: PathBuf,
        /// What does not match (one line).
        why: String,
    },
    /// The recording has no ground truth.
    #[error("{}: no truth.json (only synthetic recordings can be evaluated)", path.display())]
    NoTruth {
        /// The recording.
        path: PathBuf,
    },
    /// A directory could not be created.
    #[error("cannot create directory {}: {error}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// Why (part of the message, not a source).
        error: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("{}: cannot draw plot: {message}", path.display())]
    Plot {
        /// The plot file.
        path: PathBuf,
        /// Why (one line).
        message: String,
    },
    /// A PNG could not be written.
    #[error("cannot write {}: {source}", path.display())]
    WritePng {
        /// The file.
        path: PathBuf,
        /// Why.
        source: image::ImageError,
    },
}

/// Options of [`evaluate_with`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EvaluateOptions {
    /// Image width and height, px (from the recording's metadata). `None`: twice camera
    /// 1's principal point.
    pub image_size_px: Option<[u32; 2]>,
}

/// The result of [`evaluate`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Frames in the summary.
    pub frames_total: usize,
    /// Frames the summary used.
    pub frames_used: usize,
    /// Summary frames without a truth frame.
    pub frames_without_truth: usize,
    /// Image size used for the visibility test, px.
    pub image_size_px: [u32; 2],
    /// Whether that size is known (`true`) or inferred from the principal point.
    pub image_size_known: bool,
    /// The goal r*, rig frame, mm.
    pub r_star_rig_mm: [f64; 3],
    /// Whether the summary's calibration is valid.
    pub calibration_valid: bool,
    /// The frame of the latest valid calibration.
    pub calibration_at_frame: Option<u64>,
    /// Error of p1..p7; null when the calibration is invalid.
    pub params: Option<Vec<ParamError>>,
    /// Centroid errors, px.
    pub centroids: CentroidErrors,
    /// r_pq errors, mm.
    pub r_pq: RpqErrors,
    /// Skipped frames.
    pub skips: SkipReport,
    /// PBVS takeover.
    pub pbvs: PbvsReport,
    /// Distance to the goal at the end.
    pub final_error: Option<FinalError>,
    /// The angle of R_est · R_trueᵀ, degrees: how far the summary's hand-eye rotation
    /// (`calibration.rig_from_robot`) is from the truth's (`truth.json`'s
    /// `rig_from_robot`). Only when both have one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rig_from_robot_error_deg: Option<f64>,
    /// Errors of the robot-frame r_pq (`frames[].r_pq_robot_mm`) against the true r_pq
    /// turned by the TRUE rotation (r_robot = Rᵀ r_rig), mm. Only when the summary has
    /// them and the truth has the rotation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r_pq_robot: Option<RpqRobotErrors>,
}

/// True r_pq = P − Q of a truth frame, mm.
pub fn true_r_pq(truth: &Truth, tf: &TruthFrame) -> [f64; 3] {
    tf.r_pq_rig_mm(truth.target_rig_mm)
}

/// Compares a summary with the truth; the image size is taken as twice camera 1's
/// principal point (see [`evaluate_with`] to give it).
///
/// ```
/// use stereoservo::control::Mode;
/// use stereoservo::evaluate::evaluate;
/// use stereoservo::recording::{Truth, TruthFrame};
/// use stereoservo::rig::StereoRig;
/// use stereoservo::summary::{CalibrationSummary, FrameSummary, StereoPxJson, Summary};
///
/// // One truth frame: the target P at Z = 1900 mm, the end-effector mark Q at 1000 mm.
/// let mut truth = Truth::from_rig(&StereoRig::paper_nominal(), [40.0, 30.0, 1900.0]);
/// truth.frames.push(TruthFrame {
///     frame: 0,
///     end_effector_rig_mm: [10.0, -5.0, 1000.0],
///     target_px: StereoPxJson { left: [300.0, 200.0], right: [250.0, 200.0] },
///     end_effector_px: StereoPxJson { left: [320.0, 260.0], right: [280.0, 260.0] },
///     target_rig_mm: None,
///     p: None,
/// });
/// // A run that found P 0.5 px off in camera 1 and estimated r_pq 2 mm long in Z.
/// let frame = FrameSummary {
///     frame: 0,
///     mode: Mode::Ibvs,
///     target_px: Some(StereoPxJson { left: [300.5, 200.0], right: [250.0, 200.0] }),
///     end_effector_px: Some(StereoPxJson { left: [320.0, 260.0], right: [280.0, 260.0] }),
///     r_pq_rig_mm: Some([30.0, 35.0, 902.0]),
///     r_pq_robot_mm: None,
///     command_robot_mm: Some([1.0, 0.0, 0.0]),
///     skipped: None,
///     end_effector_provisional: false,
///     moving: false,
/// };
/// let calibration = CalibrationSummary { valid: true, at_frame: Some(0), p: Some(truth.p), k1: None, k2: None, ..Default::default() };
/// let ev = evaluate(&Summary::new(vec![frame], calibration), &truth, [0.0, 0.0, 100.0]);
/// assert_eq!(ev.frames_used, 1);
/// assert_eq!(ev.centroids.target.max, Some(0.5));
/// assert_eq!(ev.r_pq.norm_mm.median, Some(2.0));
/// assert_eq!(ev.skips.count, 0);
/// assert!(ev.to_markdown().starts_with("# Evaluation against ground truth"));
/// ```
pub fn evaluate(summary: &Summary, truth: &Truth, r_star_rig_mm: [f64; 3]) -> Evaluation {
    evaluate_with(summary, truth, r_star_rig_mm, &EvaluateOptions::default())
}

/// Compares a summary with the truth, with options.
pub fn evaluate_with(summary: &Summary, truth: &Truth, r_star_rig_mm: [f64; 3], opts: &EvaluateOptions) -> Evaluation {
    let (image_size_px, image_size_known) = image_size(opts, truth);
    let size = [image_size_px[0] as f64, image_size_px[1] as f64];
    let by_frame = truth_index(truth);
    let scores = FrameScores::gather(summary, truth, &by_frame, size);
    Evaluation {
        frames_total: summary.frames.len(),
        frames_used: summary.frames.iter().filter(|f| f.skipped.is_none()).count(),
        frames_without_truth: scores.frames_without_truth,
        image_size_px,
        image_size_known,
        r_star_rig_mm,
        calibration_valid: summary.calibration.valid,
        calibration_at_frame: summary.calibration.at_frame,
        params: param_errors(summary, truth),
        centroids: scores.centroids(),
        r_pq: scores.r_pq(),
        pbvs: pbvs_report(summary),
        final_error: final_error(summary, truth, &by_frame, r_star_rig_mm),
        rig_from_robot_error_deg: rotation_error_deg(summary, truth),
        r_pq_robot: r_pq_robot_errors(summary, truth, &by_frame),
        skips: scores.into_skips(),
    }
}

/// Reads `summary_path` and the truth of the recording at `recording_path` (a directory
/// or .mcap) and evaluates, with the recording's image size. Also returns the truth, for
/// [`write_plots`]. The arguments the wrong way round, and a summary of another recording
/// (its number of frames, its frame numbers or its target's pixels do not match the
/// recording's), are refused.
pub fn evaluate_files(
    summary_path: &Path,
    recording_path: &Path,
    r_star_rig_mm: [f64; 3],
) -> Result<(Evaluation, Summary, Truth), EvaluateError> {
    let not_a_summary = |what| EvaluateError::SummaryIsRecording {
        path: summary_path.to_path_buf(),
        what,
    };
    if summary_path.is_dir() {
        return Err(not_a_summary("a directory"));
    }
    let summary = Summary::read(summary_path).map_err(|e| match e {
        SummaryError::Invalid { .. } if open_recording(summary_path).is_ok() => not_a_summary("a recording"),
        e => e.into(),
    })?;
    let rec = open_recording(recording_path).map_err(|e| {
        if recording_path.is_file() && Summary::read(recording_path).is_ok() {
            EvaluateError::RecordingIsSummary {
                path: recording_path.to_path_buf(),
            }
        } else {
            e.into()
        }
    })?;
    let meta = rec.meta();
    let opts = EvaluateOptions {
        image_size_px: Some([meta.image_width, meta.image_height]),
    };
    let truth = rec.truth().cloned().ok_or_else(|| EvaluateError::NoTruth {
        path: recording_path.to_path_buf(),
    })?;
    identity::check_same_recording(&summary, &truth, rec.frame_count(), summary_path, recording_path)?;
    let ev = evaluate_with(&summary, &truth, r_star_rig_mm, &opts);
    Ok((ev, summary, truth))
}

/// Writes `depth.png` (Fig. 6: true and estimated dZ against true Zq), `depth_error.png`
/// (dZ error against true Zq) and `trajectory.png` (Fig. 8: each axis of the true and
/// estimated r_pq against the step) into `dir`, creating it. Returns the files written.
pub fn write_plots(summary: &Summary, truth: &Truth, dir: &Path) -> Result<Vec<PathBuf>, EvaluateError> {
    write_plots_with_goal(summary, truth, dir, None)
}

/// [`write_plots`], also drawing the goal r* (rig frame, mm) in the trajectory.
pub fn write_plots_with_goal(
    summary: &Summary,
    truth: &Truth,
    dir: &Path,
    r_star_rig_mm: Option<[f64; 3]>,
) -> Result<Vec<PathBuf>, EvaluateError> {
    std::fs::create_dir_all(dir).map_err(|error| EvaluateError::CreateDir {
        path: dir.to_path_buf(),
        error,
    })?;
    plots::write_figures(summary, truth, dir, r_star_rig_mm)
}

#[cfg(test)]
mod tests;
