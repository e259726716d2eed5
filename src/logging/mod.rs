//! Log writers of a run: every intermediate of every frame (images, marker masks, blobs,
//! calibration state, the rig estimate against the truth, the controller's mode and
//! commands), for inspection after the fact.
//!
//! - [`RrdSink`]: a Rerun recording (`.rrd`) written with the `rerun` SDK, for the Rerun
//!   viewer (no viewer is started);
//! - [`McapLogSink`]: ROS 2 messages (CDR) in an MCAP file by the ROS 2 profile, for
//!   Foxglove, `ros2 bag`, rosbags and the like.
//!
//! Both implement [`crate::pipeline::FrameSink`]; hand them to
//! [`crate::pipeline::process_recording`] or a closed-loop simulation. The entity paths
//! and topics are listed in `docs/logging.md`.
//!
//! Conventions common to both:
//! - the frame's time is the recording's `t_s` (seconds since the start of the run); the
//!   MCAP log stamps it t0 + `t_s` with t0 the source's wall-clock time of `t_s = 0`;
//! - rig positions (P, Q, r_pq) are in the rig frame, commands in the rig frame (Rerun)
//!   or the robot base frame (MCAP), as the summary has them;
//! - "estimated P − Q" is the controller's r_pq estimate (`Decision::r_pq_rig_mm`); the
//!   "true P − Q" is the truth target minus the truth end-effector of the frame.

mod mcap_msgs;
mod mcap_sink;
mod overlay;
mod rerun_api;
mod rrd_layout;
mod rrd_rig;
mod rrd_sink;

#[cfg(test)]
mod tests;

pub use crate::pipeline::SinkError;
pub use mcap_msgs::{McapLogOptions, RIG_FRAME, ROBOT_FRAME, camera_frame};
pub use mcap_sink::{McapLogSink, STATE_SCHEMA_NAME, STATE_TOPIC, SUMMARY_TOPIC, annotations_topic};
pub use rrd_rig::{recording_id_of, recording_name_of};
pub use rrd_sink::{FRAME_TIMELINE, IMAGE_PLANE_DISTANCE_MM, RrdImageEncoding, RrdOptions, RrdSink, TIME_TIMELINE};

use crate::pipeline::FrameOutcome;

/// True P − Q of a frame (rig frame, mm): the truth target minus the truth end-effector.
pub(crate) fn true_r_pq(outcome: &FrameOutcome, target_truth: Option<[f64; 3]>) -> Option<[f64; 3]> {
    Some(outcome.truth.as_ref()?.r_pq_rig_mm(target_truth?))
}

/// The warning logged when the controller detects that the rig moved.
pub(crate) fn rig_change_message(change: &crate::calibration::RigChange) -> String {
    format!(
        "frame {}: the rig moved (test statistic {:.1} > {:.1}, step residual {:.2} px): \
         {} stations and the calibration dropped, image-based control until it recalibrates",
        change.frame, change.statistic, change.threshold, change.residual_rms_px, change.stations_dropped
    )
}
