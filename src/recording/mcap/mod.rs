//! The MCAP form: ROS 2 messages (CDR) on `/stereo/{left,right}/image_raw[/compressed]`
//! and `/robot/end_effector`, and a `stereo-recording` metadata record.
//!
//! Reading streams the file, then seeks in it. Opening reads it through once (every other
//! chunk read and checked ahead on a helper thread: `prefetch`), keeping only
//! the small records, the robot readings and each image's header stamp and location (the
//! offset of the top-level record that holds it), and pairs left and right frames by header
//! stamp (nearest, within half a frame period); iterating yields the frames in stamp order,
//! numbered from 0, reading each image by seeking to its record when its frame is yielded —
//! so memory does not grow with the file's length or depend on its message order (a few
//! open cursors and the frame being yielded). Every record length is bounded by what is
//! left of the file and by a cap of 64 MiB a record; a file cut or damaged yields every
//! message before the damage and then a [`RecordingEvent::Truncated`]; one with no image
//! message before the damage is an error. The truth of a synthetic recording travels as an
//! MCAP attachment named `truth.json`.

mod bag;
mod channels;
mod chunk;
mod index;
mod meta;
mod pairing;
mod prefetch;
mod read;
mod scan;
mod select;
mod write;

pub(crate) use bag::is_bag_dir;
#[cfg(test)]
pub(crate) use channels::QOS_KEY;
pub(crate) use channels::{ChannelRegistry, TF_STATIC_TOPIC, ros2_schema};
#[cfg(feature = "live")]
pub(crate) use read::decode_image_message;
pub(crate) use read::{McapFrames, open};
pub use write::{McapWriteOptions, McapWriter};

use crate::rig::Side;

/// The metadata record's name.
pub const METADATA_NAME: &str = "stereo-recording";
/// The attachment that carries `truth.json`.
pub const TRUTH_ATTACHMENT: &str = "truth.json";
/// Topic of the robot's end-effector position.
pub const ROBOT_TOPIC: &str = "/robot/end_effector";
/// Topic of the per-frame state in the project's own MCAP logs (`logging::McapLogSink`,
/// one message a frame): a bag that has it, and no `stereo-recording` record, is read as
/// such a log (its raw images and its robot readings are picked).
pub const LOG_STATE_TOPIC: &str = "/stereoservo/state";
/// Frame id of the robot base in the logs' `/tf_static` (root of their transform tree).
pub const LOG_ROBOT_FRAME: &str = "robot_base";
/// Frame id of the stereo rig in the logs' `/tf_static`: `robot_base → stereo_rig` has the
/// rotation robot_from_rig = rig_from_robotᵀ of the run.
pub const LOG_RIG_FRAME: &str = "stereo_rig";

/// The image topic of camera `side`: `/stereo/{left,right}/image_raw[/compressed]`.
pub(crate) fn image_topic(side: Side, compressed: bool) -> String {
    format!(
        "/stereo/{}/image_raw{}",
        side.name(),
        if compressed { "/compressed" } else { "" }
    )
}
