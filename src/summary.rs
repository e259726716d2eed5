//! The summary JSON of a run (`stereo-summary/1`, docs/recording-format.md): what
//! `process` and `simulate` write with `--summary FILE`, and what `evaluate` reads.

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use crate::calibration::RigChange;
use crate::control::{Decision, Mode};
use crate::model::MarkerPixels;

/// The format tag of a summary.
pub const SUMMARY_FORMAT: &str = "stereo-summary/1";

pub use crate::model::StereoPxJson;

/// The calibration part of a summary.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CalibrationSummary {
    /// Whether a valid estimate was made during the run.
    pub valid: bool,
    /// The frame at which the latest valid estimate was made.
    pub at_frame: Option<u64>,
    /// The latest valid p, or null.
    pub p: Option<[f64; 7]>,
    /// The radial distortion k1 of the latest valid estimate (normalised coordinates,
    /// shared by both cameras, about the effective principal points with f = p5), or null.
    #[serde(default)]
    pub k1: Option<f64>,
    /// Its k2 (held at the configured nominal value, not estimated), or null.
    #[serde(default)]
    pub k2: Option<f64>,
    /// The hand-eye rotation the latest valid estimate is made with (row-major 3x3,
    /// v_rig = R v_robot), whether stated or estimated; absent without a valid estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig_from_robot: Option<[[f64; 3]; 3]>,
    /// Whether that rotation was estimated (else held as stated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig_from_robot_estimated: Option<bool>,
    /// kv/ku of the latest valid estimate (1 for square pixels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kv_over_ku: Option<f64>,
    /// How late the robot's readings were behind the images, s (given, or found from the
    /// moves); written when given, found other than 0, or when the run had frames in
    /// transit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_lag_s: Option<f64>,
}

impl CalibrationSummary {
    /// The latest valid estimate of a calibrator, or `valid: false` when there was none.
    pub fn latest_valid(calibrator: &crate::calibration::OnlineCalibrator) -> Self {
        match calibrator.latest_valid() {
            Some((est, frame)) => {
                let r = est.frame().rig_from_robot;
                Self {
                    valid: true,
                    at_frame: Some(frame),
                    p: est.reported_p().map(|p| p.0),
                    k1: est.valid_distortion().map(|d| d.k1),
                    k2: est.valid_distortion().map(|d| d.k2),
                    rig_from_robot: Some(std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]))),
                    rig_from_robot_estimated: Some(est.hand_eye.rotation_estimated),
                    kv_over_ku: Some(est.frame().kv_over_ku),
                    robot_lag_s: None,
                }
            }
            None => Self {
                valid: false,
                at_frame: None,
                p: None,
                k1: None,
                k2: None,
                rig_from_robot: None,
                rig_from_robot_estimated: None,
                kv_over_ku: None,
                robot_lag_s: None,
            },
        }
    }
}

/// One frame of a summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSummary {
    /// Frame number.
    pub frame: u64,
    /// `ibvs`, `pbvs` or `none`.
    pub mode: Mode,
    /// Target pixels, when found.
    pub target_px: Option<StereoPxJson>,
    /// End-effector pixels, when found.
    pub end_effector_px: Option<StereoPxJson>,
    /// Estimated target minus end-effector, rig frame, mm; null before calibration.
    pub r_pq_rig_mm: Option<[f64; 3]>,
    /// The same r_pq in the robot base frame, turned by the rotation in use (r_robot =
    /// Rᵀ r_rig); absent where r_pq_rig_mm is null.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_pq_robot_mm: Option<[f64; 3]>,
    /// The incremental move issued this frame, robot base frame, mm.
    pub command_robot_mm: Option<[f64; 3]>,
    /// Why the frame was not used, or null.
    pub skipped: Option<String>,
    /// Whether the end-effector was chosen among same-hue candidates before motion could
    /// tell them apart (written only when true).
    #[serde(default, skip_serializing_if = "is_false")]
    pub end_effector_provisional: bool,
    /// Whether the frame was taken while the robot moved (its reading changing from frame
    /// to frame, or the marks moving in the images with the reading still): it keeps its
    /// centroids and r_pq but is not used for the calibration (written only when true).
    #[serde(default, skip_serializing_if = "is_false")]
    pub moving: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl FrameSummary {
    /// A skipped frame.
    pub fn skipped(frame: u64, reason: impl Into<String>) -> Self {
        Self {
            frame,
            mode: Mode::None,
            target_px: None,
            end_effector_px: None,
            r_pq_rig_mm: None,
            r_pq_robot_mm: None,
            command_robot_mm: None,
            skipped: Some(reason.into()),
            end_effector_provisional: false,
            moving: false,
        }
    }

    /// A used frame: its pixels and the controller's decision.
    pub fn used(frame: u64, obs: &MarkerPixels, decision: &Decision) -> Self {
        Self {
            frame,
            mode: decision.mode,
            target_px: Some(obs.target.into()),
            end_effector_px: Some(obs.end_effector.into()),
            r_pq_rig_mm: decision.r_pq_rig_mm.map(|r| [r.x, r.y, r.z]),
            r_pq_robot_mm: decision.r_pq_robot_mm.map(|r| [r.x, r.y, r.z]),
            command_robot_mm: decision.command_robot_mm.map(|u| [u.x, u.y, u.z]),
            skipped: None,
            end_effector_provisional: false,
            moving: decision.moving,
        }
    }
}

/// What a closed-loop simulation adds, since it knows the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulationSummary {
    /// Commands issued.
    pub steps: usize,
    /// Whether the controller declared arrival.
    pub converged: bool,
    /// ‖true r_pq − r*‖ at the end, mm.
    pub final_true_error_mm: f64,
    /// First step that was position-based on all axes, or null.
    pub pbvs_from_step: Option<usize>,
}

/// The whole summary document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Always `stereo-summary/1`.
    pub format: String,
    /// Frames in the recording (or simulated).
    pub frames_total: usize,
    /// Frames not skipped.
    pub frames_used: usize,
    /// The calibration.
    pub calibration: CalibrationSummary,
    /// Every frame, in order.
    pub frames: Vec<FrameSummary>,
    /// The changes of the rig detected during the run, in order (frame, test statistic,
    /// …): at each, the stations seen before were dropped and the calibration in force
    /// with them. Empty when the rig stayed put.
    #[serde(default)]
    pub rig_changes: Vec<RigChange>,
    /// Present for closed-loop simulations only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulation: Option<SimulationSummary>,
    /// Present for live runs (`stereoservo run`) only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveSummary>,
}

/// Frame stamp → command published, ms (wall clock against the frame's header stamp).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyMs {
    /// Median (null without a decision).
    pub p50: Option<f64>,
    /// 99th percentile (null without a decision).
    pub p99: Option<f64>,
}

/// What a live run measured and how it ended (the summary's `live` object).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LiveSummary {
    /// Frame stamp (header, set from the publisher's wall clock) → the decision's
    /// messages published (this process's wall clock), over every decision.
    pub latency_ms: LatencyMs,
    /// Images dropped because no image of the other side matched within half a frame.
    pub pairs_dropped: u64,
    /// Pairs dropped, oldest first, because frames came faster than they were processed
    /// (and image messages dropped, oldest first, before they were read).
    pub frames_dropped: u64,
    /// Holds published by the watchdog (no frame for `watchdog_ms`).
    pub watchdog_holds: u64,
    /// Every hold published (frames without a command, the watchdog's, the final one).
    pub holds: u64,
    /// Non-zero commands published.
    pub commands: u64,
    /// Frames whose robot reading was missing or not within half a frame of the frame.
    pub stale_readings: u64,
    /// Messages that could not be read (bad CDR, unknown image format), each skipped.
    pub bad_messages: u64,
    /// Steps the workspace box or the step clamp shortened.
    pub clamped: u64,
    /// Why the run ended: `arrived`, `lost source`, `max seconds`, `signal`.
    pub ended: String,
    /// Seconds from the start to the end of the run (wall clock).
    pub wall_s: f64,
}

/// Errors reading or writing a summary.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    /// The file could not be read or written (the I/O error is part of the message, not
    /// a source).
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
    },
    /// The file is not a summary.
    #[error("{path}: not a stereo-summary/1 document: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

impl Summary {
    /// A summary from its frames and calibration; counts are derived from the frames.
    pub fn new(frames: Vec<FrameSummary>, calibration: CalibrationSummary) -> Self {
        Self {
            format: SUMMARY_FORMAT.to_string(),
            frames_total: frames.len(),
            frames_used: frames.iter().filter(|f| f.skipped.is_none()).count(),
            calibration,
            frames,
            rig_changes: Vec::new(),
            simulation: None,
            live: None,
        }
    }

    /// The step at which PBVS took over (commands counted from 1), if it did.
    pub fn pbvs_from_step(&self) -> Option<usize> {
        crate::control::pbvs_from_step(self.frames.iter().map(|f| (f.mode, f.command_robot_mm.is_some())))
    }

    /// The document as pretty JSON, with a final newline. Deterministic.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
        s.push('\n');
        s
    }

    /// Writes the document to `path`.
    pub fn write(&self, path: &Path) -> Result<(), SummaryError> {
        std::fs::write(path, self.to_json()).map_err(|error| SummaryError::Io {
            path: path.display().to_string(),
            error,
        })
    }

    /// Reads a summary from `path`.
    pub fn read(path: &Path) -> Result<Self, SummaryError> {
        let text = std::fs::read_to_string(path).map_err(|error| SummaryError::Io {
            path: path.display().to_string(),
            error,
        })?;
        let s: Summary = serde_json::from_str(&text).map_err(|e| SummaryError::Invalid {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        if s.format != SUMMARY_FORMAT {
            return Err(SummaryError::Invalid {
                path: path.display().to_string(),
                message: format!("format is {:?}", s.format),
            });
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_round_trips_and_matches_the_spec_field_names() {
        let mut s = Summary::new(
            vec![FrameSummary::skipped(0, "left image left/000000.png: missing file")],
            CalibrationSummary {
                valid: false,
                at_frame: None,
                p: None,
                k1: None,
                k2: None,
                ..Default::default()
            },
        );
        s.simulation = Some(SimulationSummary {
            steps: 3,
            converged: true,
            final_true_error_mm: 1.5,
            pbvs_from_step: None,
        });
        let json = s.to_json();
        for key in [
            "\"format\": \"stereo-summary/1\"",
            "\"frames_total\": 1",
            "\"frames_used\": 0",
            "\"mode\": \"none\"",
            "\"skipped\": \"left image",
            "\"pbvs_from_step\": null",
            "\"p\": null",
        ] {
            assert!(json.contains(key), "{key} missing in {json}");
        }
        let back: Summary = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
    }
}
