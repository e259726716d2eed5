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
//! Choices where the brief is silent:
//! - Frames are matched by frame number. A summary frame without a truth frame is left
//!   out of every error statistic.
//! - Statistics: percentiles interpolate linearly between order statistics (numpy's
//!   default); the median is the 50th percentile.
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

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::control::Mode;
use crate::recording::{RecordingError, RecordingSource, Truth, TruthFrame, open_recording};
use crate::summary::{SimulationSummary, StereoPxJson, Summary, SummaryError};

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
    #[error("{0}")]
    Summary(#[from] SummaryError),
    /// The recording could not be opened.
    #[error("{0}")]
    Recording(#[from] RecordingError),
    /// The recording has no ground truth.
    #[error("{}: no truth.json (only synthetic recordings can be evaluated)", path.display())]
    NoTruth {
        /// The recording.
        path: PathBuf,
    },
    /// A directory could not be created.
    #[error("cannot create directory {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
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
            median: percentile_sorted(&v, 50.0),
            p95: percentile_sorted(&v, 95.0),
            max: v.last().copied(),
            mean,
        }
    }
}

/// Percentile `q` (0..=100) of sorted values, linear interpolation; `None` when empty.
fn percentile_sorted(v: &[f64], q: f64) -> Option<f64> {
    match v.len() {
        0 => None,
        1 => Some(v[0]),
        n => {
            let pos = q / 100.0 * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            let t = pos - lo as f64;
            Some(v[lo] + (v[hi] - v[lo]) * t)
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

/// True r_pq = P − Q of a truth frame, mm.
pub fn true_r_pq(truth: &Truth, tf: &TruthFrame) -> [f64; 3] {
    std::array::from_fn(|i| truth.target_rig_mm[i] - tf.end_effector_rig_mm[i])
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn norm3(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i] - b[i])
}

fn centroid_errors(est: Option<&StereoPxJson>, truth: Option<&StereoPxJson>, out: &mut Vec<f64>) {
    if let (Some(e), Some(t)) = (est, truth) {
        out.push(dist2(e.left, t.left));
        out.push(dist2(e.right, t.right));
    }
}

/// Frame number → truth frame.
fn truth_index(truth: &Truth) -> HashMap<u64, &TruthFrame> {
    truth.frames.iter().map(|f| (f.frame, f)).collect()
}

/// Compares a summary with the truth; the image size is taken as twice camera 1's
/// principal point (see [`evaluate_with`] to give it).
pub fn evaluate(summary: &Summary, truth: &Truth, r_star_rig_mm: [f64; 3]) -> Evaluation {
    evaluate_with(summary, truth, r_star_rig_mm, &EvaluateOptions::default())
}

/// Compares a summary with the truth, with options.
pub fn evaluate_with(summary: &Summary, truth: &Truth, r_star_rig_mm: [f64; 3], opts: &EvaluateOptions) -> Evaluation {
    let (image_size_px, image_size_known) = match opts.image_size_px {
        Some(s) => (s, true),
        None => {
            let w = (2.0 * truth.rig.u10).round().clamp(1.0, u32::MAX as f64) as u32;
            let h = (2.0 * truth.rig.v10).round().clamp(1.0, u32::MAX as f64) as u32;
            ([w, h], false)
        }
    };
    let size = [image_size_px[0] as f64, image_size_px[1] as f64];
    let by_frame = truth_index(truth);

    // Parameters.
    let params = match (summary.calibration.valid, summary.calibration.p) {
        (true, Some(p)) => Some(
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
        ),
        _ => None,
    };

    let mut target_px_err = Vec::new();
    let mut ee_px_err = Vec::new();
    let mut rpq_norm = Vec::new();
    let mut rpq_axis: [Vec<f64>; 3] = Default::default();
    let mut bins: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    let mut frames_without_truth = 0;
    let mut skipped = Vec::new();
    let mut missed_frames = Vec::new();

    for f in &summary.frames {
        let tf = by_frame.get(&f.frame).copied();
        if tf.is_none() {
            frames_without_truth += 1;
        }
        let (t_px, q_px) = match tf {
            Some(tf) => truth_marker_px(tf),
            None => (None, None),
        };
        let t_vis = tf.is_some() && marker_visible(t_px, size);
        let q_vis = tf.is_some() && marker_visible(q_px, size);

        if let Some(reason) = &f.skipped {
            let (justified, truth_says) = match (tf, t_vis, q_vis) {
                (None, _, _) => (true, "no truth for this frame".to_string()),
                (Some(_), true, true) => (false, "both markers fully visible".to_string()),
                (Some(_), false, false) => (true, "neither marker fully visible".to_string()),
                (Some(_), false, true) => (true, "target not fully visible".to_string()),
                (Some(_), true, false) => (true, "end-effector not fully visible".to_string()),
            };
            skipped.push(SkippedFrame {
                frame: f.frame,
                reason: reason.clone(),
                justified,
                truth_says,
            });
            continue;
        }
        if tf.is_some() && !(t_vis && q_vis) {
            missed_frames.push(f.frame);
        }

        centroid_errors(f.target_px.as_ref(), t_px, &mut target_px_err);
        centroid_errors(f.end_effector_px.as_ref(), q_px, &mut ee_px_err);

        if let (Some(est), Some(tf)) = (f.r_pq_rig_mm, tf) {
            let e = sub3(est, true_r_pq(truth, tf));
            let n = norm3(e);
            rpq_norm.push(n);
            for (axis, v) in rpq_axis.iter_mut().zip(e) {
                axis.push(v);
            }
            let zq = tf.end_effector_rig_mm[2];
            if zq.is_finite() {
                bins.entry((zq / DEPTH_BIN_MM).floor() as i64).or_default().push(n);
            }
        }
    }

    let axes = ["X", "Y", "Z"]
        .iter()
        .zip(&rpq_axis)
        .map(|(name, v)| AxisError {
            axis: name.to_string(),
            signed: Stats::of(v),
            absolute: Stats::of(&v.iter().map(|x| x.abs()).collect::<Vec<_>>()),
        })
        .collect();
    let by_depth = bins
        .iter()
        .map(|(&k, v)| DepthBin {
            zq_from_mm: k as f64 * DEPTH_BIN_MM,
            zq_to_mm: (k + 1) as f64 * DEPTH_BIN_MM,
            error_mm: Stats::of(v),
        })
        .collect();

    let unexplained_frames: Vec<u64> = skipped.iter().filter(|s| !s.justified).map(|s| s.frame).collect();
    let skips = SkipReport {
        count: skipped.len(),
        justified: skipped.len() - unexplained_frames.len(),
        unexplained: unexplained_frames.len(),
        unexplained_frames,
        missed: missed_frames.len(),
        missed_frames,
        frames: skipped,
    };

    let pbvs = pbvs_report(summary);
    let final_error = final_error(summary, truth, &by_frame, r_star_rig_mm);

    Evaluation {
        frames_total: summary.frames.len(),
        frames_used: summary.frames.iter().filter(|f| f.skipped.is_none()).count(),
        frames_without_truth,
        image_size_px,
        image_size_known,
        r_star_rig_mm,
        calibration_valid: summary.calibration.valid,
        calibration_at_frame: summary.calibration.at_frame,
        params,
        centroids: CentroidErrors {
            target: Stats::of(&target_px_err),
            end_effector: Stats::of(&ee_px_err),
        },
        r_pq: RpqErrors {
            norm_mm: Stats::of(&rpq_norm),
            axes,
            by_depth,
        },
        skips,
        pbvs,
        final_error,
    }
}

fn pbvs_report(summary: &Summary) -> PbvsReport {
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

fn final_error(
    summary: &Summary,
    truth: &Truth,
    by_frame: &HashMap<u64, &TruthFrame>,
    r_star: [f64; 3],
) -> Option<FinalError> {
    // The last summary frame that has truth; else the last truth frame.
    let (frame, tf, est) = summary
        .frames
        .iter()
        .rev()
        .find_map(|f| by_frame.get(&f.frame).map(|tf| (f.frame, *tf, f.r_pq_rig_mm)))
        .or_else(|| truth.frames.last().map(|tf| (tf.frame, tf, None)))?;
    Some(FinalError {
        frame,
        true_error_mm: norm3(sub3(true_r_pq(truth, tf), r_star)),
        estimated_error_mm: est.map(|e| norm3(sub3(e, r_star))),
    })
}

/// Reads `summary_path` and the truth of the recording at `recording_path` (a directory
/// or .mcap) and evaluates, with the recording's image size. Also returns the truth, for
/// [`write_plots`].
pub fn evaluate_files(
    summary_path: &Path,
    recording_path: &Path,
    r_star_rig_mm: [f64; 3],
) -> Result<(Evaluation, Summary, Truth), EvaluateError> {
    let summary = Summary::read(summary_path)?;
    let rec = open_recording(recording_path)?;
    let meta = rec.meta();
    let opts = EvaluateOptions {
        image_size_px: Some([meta.image_width, meta.image_height]),
    };
    let truth = rec.truth().cloned().ok_or_else(|| EvaluateError::NoTruth {
        path: recording_path.to_path_buf(),
    })?;
    let ev = evaluate_with(&summary, &truth, r_star_rig_mm, &opts);
    Ok((ev, summary, truth))
}

fn opt(x: Option<f64>, digits: usize) -> String {
    match x {
        Some(v) => format!("{v:.digits$}"),
        None => "–".to_string(),
    }
}

fn stats_row(name: &str, s: &Stats, digits: usize) -> String {
    format!(
        "| {name} | {} | {} | {} | {} |\n",
        s.count,
        opt(s.median, digits),
        opt(s.p95, digits),
        opt(s.max, digits)
    )
}

fn frame_list(frames: &[u64]) -> String {
    const SHOWN: usize = 50;
    let mut s = frames
        .iter()
        .take(SHOWN)
        .map(|f| f.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    if frames.len() > SHOWN {
        let _ = write!(s, ", … ({} more)", frames.len() - SHOWN);
    }
    s
}

impl Evaluation {
    /// The evaluation as a Markdown report.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let _ = writeln!(md, "# Evaluation against ground truth\n");
        let _ = writeln!(
            md,
            "Frames: {} total, {} used, {} without truth. Image {}×{} px ({}). r* = [{:.1}, {:.1}, {:.1}] mm.\n",
            self.frames_total,
            self.frames_used,
            self.frames_without_truth,
            self.image_size_px[0],
            self.image_size_px[1],
            if self.image_size_known {
                "from the recording"
            } else {
                "inferred from the principal point"
            },
            self.r_star_rig_mm[0],
            self.r_star_rig_mm[1],
            self.r_star_rig_mm[2],
        );

        let _ = writeln!(md, "## Calibration\n");
        match &self.params {
            None => {
                let _ = writeln!(md, "No valid calibration: parameter errors not available.\n");
            }
            Some(ps) => {
                let _ = writeln!(
                    md,
                    "Latest valid estimate at frame {}.\n",
                    self.calibration_at_frame.map_or("?".to_string(), |f| f.to_string())
                );
                md.push_str("| param | meaning | true | estimate | error | relative |\n|---|---|---|---|---|---|\n");
                for p in ps {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {:.4} | {:.4} | {:+.4} | {} |",
                        p.param,
                        p.name,
                        p.truth,
                        p.estimate,
                        p.error,
                        p.relative_error
                            .map_or("–".to_string(), |r| format!("{:+.3} %", 100.0 * r)),
                    );
                }
                md.push('\n');
            }
        }

        let _ = writeln!(md, "## Centroid error (px, both cameras pooled)\n");
        md.push_str("| marker | n | median | p95 | max |\n|---|---|---|---|---|\n");
        md.push_str(&stats_row("target", &self.centroids.target, 3));
        md.push_str(&stats_row("end-effector", &self.centroids.end_effector, 3));
        md.push('\n');

        let _ = writeln!(md, "## r_pq error (mm)\n");
        md.push_str("| quantity | n | median | p95 | max |\n|---|---|---|---|---|\n");
        md.push_str(&stats_row("‖error‖", &self.r_pq.norm_mm, 2));
        for a in &self.r_pq.axes {
            md.push_str(&stats_row(&format!("|error {}|", a.axis), &a.absolute, 2));
        }
        md.push('\n');
        md.push_str("Bias (mean signed error): ");
        md.push_str(
            &self
                .r_pq
                .axes
                .iter()
                .map(|a| format!("{} {} mm", a.axis, opt(a.signed.mean, 2)))
                .collect::<Vec<_>>()
                .join(", "),
        );
        md.push_str("\n\n");
        if !self.r_pq.by_depth.is_empty() {
            md.push_str(
                "By true end-effector depth Zq:\n\n| Zq (mm) | n | median | p95 | max |\n|---|---|---|---|---|\n",
            );
            for b in &self.r_pq.by_depth {
                md.push_str(&stats_row(
                    &format!("{:.0}–{:.0}", b.zq_from_mm, b.zq_to_mm),
                    &b.error_mm,
                    2,
                ));
            }
            md.push('\n');
        }

        let s = &self.skips;
        let _ = writeln!(md, "## Skipped frames\n");
        let _ = writeln!(
            md,
            "{} skipped: {} justified, {} unexplained (truth shows both markers ≥ {BORDER_MARGIN_PX} px inside the image).",
            s.count, s.justified, s.unexplained
        );
        if s.unexplained > 0 {
            let _ = writeln!(md, "Unexplained: {}.", frame_list(&s.unexplained_frames));
        }
        let _ = writeln!(
            md,
            "Missed skips (used although a marker was not fully visible): {}.",
            s.missed
        );
        if s.missed > 0 {
            let _ = writeln!(md, "Missed: {}.", frame_list(&s.missed_frames));
        }
        md.push('\n');
        if !s.frames.is_empty() {
            md.push_str("| frame | reason | truth | verdict |\n|---|---|---|---|\n");
            for f in s.frames.iter().take(100) {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} |",
                    f.frame,
                    f.reason.replace('|', "\\|").replace('\n', " "),
                    f.truth_says,
                    if f.justified { "justified" } else { "unexplained" }
                );
            }
            if s.frames.len() > 100 {
                let _ = writeln!(md, "| … | {} more | | |", s.frames.len() - 100);
            }
            md.push('\n');
        }

        let p = &self.pbvs;
        let _ = writeln!(md, "## Control\n");
        match (p.first_frame, p.from_step) {
            (Some(f), Some(st)) => {
                let _ = writeln!(
                    md,
                    "PBVS took over at frame {f}, step {st} ({} commands in all).",
                    p.commanded_frames
                );
            }
            _ => {
                let _ = writeln!(md, "PBVS never took over ({} commands in all).", p.commanded_frames);
            }
        }
        if let Some(sim) = &p.simulation {
            let _ = writeln!(
                md,
                "Simulation: {} steps, {}, final true error {:.2} mm, PBVS from step {}{}.",
                sim.steps,
                if sim.converged { "converged" } else { "did not converge" },
                sim.final_true_error_mm,
                sim.pbvs_from_step.map_or("–".to_string(), |s| s.to_string()),
                match p.agrees_with_simulation {
                    Some(false) => " (disagrees with the frames)",
                    _ => "",
                }
            );
        }
        if let Some(fe) = &self.final_error {
            let _ = writeln!(
                md,
                "At the last frame ({}): ‖true r_pq − r*‖ = {:.2} mm, ‖estimated r_pq − r*‖ = {} mm.",
                fe.frame,
                fe.true_error_mm,
                opt(fe.estimated_error_mm, 2)
            );
        }
        md
    }
}

// ---------------------------------------------------------------------------------------
// Plots

/// Size of `depth.png`, px.
pub const DEPTH_PLOT_SIZE: (u32, u32) = (900, 560);
/// Size of `depth_error.png`, px.
pub const DEPTH_ERROR_PLOT_SIZE: (u32, u32) = (900, 420);
/// Size of `trajectory.png`, px.
pub const TRAJECTORY_PLOT_SIZE: (u32, u32) = (900, 1000);

/// DejaVu Sans (Bitstream Vera licence, `assets/DejaVuSans.LICENSE`), bundled so that
/// plots need no system fonts.
static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FONT: &str = "sans-serif";

fn register_font() -> bool {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, plotters::style::FontStyle::Normal, FONT_BYTES).is_ok())
}

/// A one-line message from a plotters error.
fn plot_err(path: &Path, e: impl std::fmt::Display) -> EvaluateError {
    EvaluateError::Plot {
        path: path.to_path_buf(),
        message: e.to_string().replace('\n', " "),
    }
}

/// A tick label: no decimals for large values, up to two for small ones.
fn tick(v: f64) -> String {
    if v.abs() < 1e-9 {
        "0".to_string()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A padded axis range covering `values` (0..1 when there are none).
fn axis_range<'a>(values: impl IntoIterator<Item = &'a f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in values {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return 0.0..1.0;
    }
    let pad = if hi - lo > 1e-9 {
        0.06 * (hi - lo)
    } else {
        1.0_f64.max(lo.abs() * 0.05)
    };
    (lo - pad)..(hi + pad)
}

/// (true Zq, true dZ, estimated dZ) of every used frame with truth and an estimate,
/// sorted by Zq.
fn depth_points(summary: &Summary, truth: &Truth) -> Vec<(f64, f64, f64)> {
    let by_frame = truth_index(truth);
    let mut pts: Vec<(f64, f64, f64)> = summary
        .frames
        .iter()
        .filter(|f| f.skipped.is_none())
        .filter_map(|f| {
            let tf = by_frame.get(&f.frame)?;
            let est = f.r_pq_rig_mm?;
            let zq = tf.end_effector_rig_mm[2];
            Some((zq, truth.target_rig_mm[2] - zq, est[2]))
        })
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// Per step (the robot positions of the run, from 0: a new step starts where the true
/// end-effector position changes): the true and the estimated r_pq of the last frame of
/// that step that has them.
type StepSeries = BTreeMap<usize, [f64; 3]>;

fn trajectory_points(summary: &Summary, truth: &Truth) -> (StepSeries, StepSeries) {
    let by_frame = truth_index(truth);
    let (mut tru, mut est) = (BTreeMap::new(), BTreeMap::new());
    let mut step = 0usize;
    let mut last_q: Option<[f64; 3]> = None;
    for f in &summary.frames {
        if let Some(tf) = by_frame.get(&f.frame) {
            let q = tf.end_effector_rig_mm;
            if let Some(prev) = last_q {
                let moved = (0..3).map(|k| (q[k] - prev[k]).powi(2)).sum::<f64>().sqrt();
                if moved > 1e-6 {
                    step += 1;
                }
            }
            last_q = Some(q);
            tru.insert(step, true_r_pq(truth, tf));
        }
        if let (None, Some(r)) = (&f.skipped, f.r_pq_rig_mm) {
            est.insert(step, r);
        }
    }
    (tru, est)
}

/// Draws a figure of `size` pixels with `draw` on a white canvas and saves it as PNG.
fn draw_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(
        &plotters::drawing::DrawingArea<plotters::prelude::BitMapBackend<'_>, plotters::coord::Shift>,
    ) -> Result<(), EvaluateError>,
) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        draw(&root)?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    save_png(path, size, buf)
}

fn save_png(path: &Path, (w, h): (u32, u32), buf: Vec<u8>) -> Result<(), EvaluateError> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| plot_err(path, "pixel buffer has the wrong size"))?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| EvaluateError::WritePng {
            path: path.to_path_buf(),
            source,
        })
}

const EST_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(214, 39, 40);
const TRUE_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(31, 119, 180);
const GOAL_COLOR: plotters::style::RGBColor = plotters::style::RGBColor(120, 120, 120);

fn draw_depth(path: &Path, pts: &[(f64, f64, f64)]) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    draw_png(path, DEPTH_PLOT_SIZE, |root| {
        let xr = axis_range(pts.iter().map(|p| &p.0));
        let yr = axis_range(pts.iter().flat_map(|p| [&p.1, &p.2]));
        let mut chart = ChartBuilder::on(root)
            .caption("Relative depth dZ = Zp − Zq against the end-effector depth", (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(xr, yr)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("true Zq (mm)")
            .y_desc("dZ (mm)")
            .label_style((FONT, 15))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| tick(*y))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                TRUE_COLOR.stroke_width(2),
            ))
            .map_err(|e| plot_err(path, e))?
            .label("true dZ")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TRUE_COLOR.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.2)), EST_COLOR))
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(pts.iter().map(|p| Circle::new((p.0, p.2), 3, EST_COLOR.filled())))
            .map_err(|e| plot_err(path, e))?
            .label("estimated dZ")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, EST_COLOR.filled()));
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        Ok(())
    })
}

fn draw_depth_error(path: &Path, pts: &[(f64, f64, f64)]) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    draw_png(path, DEPTH_ERROR_PLOT_SIZE, |root| {
        let errs: Vec<f64> = pts.iter().map(|p| p.2 - p.1).chain([0.0]).collect();
        let xr = axis_range(pts.iter().map(|p| &p.0));
        let yr = axis_range(&errs);
        let (x0, x1) = (xr.start, xr.end);
        let mut chart = ChartBuilder::on(root)
            .caption("Error of the estimated dZ against the end-effector depth", (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(xr, yr)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("true Zq (mm)")
            .y_desc("estimated − true dZ (mm)")
            .label_style((FONT, 15))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| tick(*y))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(LineSeries::new([(x0, 0.0), (x1, 0.0)], GOAL_COLOR))
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.2 - p.1)), EST_COLOR))
            .map_err(|e| plot_err(path, e))?;
        chart
            .draw_series(pts.iter().map(|p| Circle::new((p.0, p.2 - p.1), 3, EST_COLOR.filled())))
            .map_err(|e| plot_err(path, e))?;
        Ok(())
    })
}

fn draw_trajectory(
    path: &Path,
    tru: &StepSeries,
    est: &StepSeries,
    r_star: Option<[f64; 3]>,
) -> Result<(), EvaluateError> {
    use plotters::prelude::*;
    draw_png(path, TRAJECTORY_PLOT_SIZE, |root| {
        let root = root
            .titled("Approach trajectory: r_pq = P − Q in the rig frame", (FONT, 22))
            .map_err(|e| plot_err(path, e))?;
        let panels = root.split_evenly((3, 1));
        let steps: Vec<f64> = tru.keys().chain(est.keys()).map(|&s| s as f64).collect();
        for (axis, (panel, name)) in panels.iter().zip(["X", "Y", "Z"]).enumerate() {
            let tv: Vec<(f64, f64)> = tru.iter().map(|(&s, r)| (s as f64, r[axis])).collect();
            let ev: Vec<(f64, f64)> = est.iter().map(|(&s, r)| (s as f64, r[axis])).collect();
            let goal = r_star.map(|g| g[axis]);
            let xr = axis_range(&steps);
            let (x0, x1) = (xr.start, xr.end);
            let yr = axis_range(tv.iter().chain(&ev).map(|p| &p.1).chain(goal.as_ref()));
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(75)
                .build_cartesian_2d(xr, yr)
                .map_err(|e| plot_err(path, e))?;
            chart
                .configure_mesh()
                .x_desc("step (robot positions so far)")
                .y_desc(format!("{name} of r_pq (mm)"))
                .label_style((FONT, 14))
                // Steps are whole numbers: no label on fractional ticks.
                .x_label_formatter(&|x| {
                    if (x - x.round()).abs() < 1e-6 {
                        format!("{x:.0}")
                    } else {
                        String::new()
                    }
                })
                .y_label_formatter(&|y| tick(*y))
                .draw()
                .map_err(|e| plot_err(path, e))?;
            if let Some(g) = goal {
                chart
                    .draw_series(DashedLineSeries::new([(x0, g), (x1, g)], 8, 5, BLACK.stroke_width(1)))
                    .map_err(|e| plot_err(path, e))?
                    .label("goal r*")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
            }
            chart
                .draw_series(LineSeries::new(tv.iter().copied(), TRUE_COLOR.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label("true")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TRUE_COLOR.stroke_width(2)));
            chart
                .draw_series(LineSeries::new(ev.iter().copied(), EST_COLOR))
                .map_err(|e| plot_err(path, e))?;
            chart
                .draw_series(ev.iter().map(|&p| Circle::new(p, 3, EST_COLOR.filled())))
                .map_err(|e| plot_err(path, e))?
                .label("estimated")
                .legend(|(x, y)| Circle::new((x + 10, y), 3, EST_COLOR.filled()));
            chart
                .configure_series_labels()
                .label_font((FONT, 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| plot_err(path, e))?;
        }
        Ok(())
    })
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
    std::fs::create_dir_all(dir).map_err(|source| EvaluateError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let depth = dir.join("depth.png");
    let depth_error = dir.join("depth_error.png");
    let trajectory = dir.join("trajectory.png");
    if !register_font() {
        return Err(plot_err(
            &depth,
            "the bundled font assets/DejaVuSans.ttf is not a valid font",
        ));
    }
    let pts = depth_points(summary, truth);
    draw_depth(&depth, &pts)?;
    draw_depth_error(&depth_error, &pts)?;
    let (tru, est) = trajectory_points(summary, truth);
    draw_trajectory(&trajectory, &tru, &est, r_star_rig_mm)?;
    Ok(vec![depth, depth_error, trajectory])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::TruthFrame;
    use crate::rig::StereoRig;
    use crate::summary::{CalibrationSummary, FrameSummary};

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
                command_robot_mm: (i < 9).then_some([1.0, 0.0, 0.0]),
                skipped: None,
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
        assert!((fe.true_error_mm - norm3(sub3(r, [0.0, 0.0, 100.0]))).abs() < 1e-9);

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
}
