//! The MCAP form: ROS 2 messages (CDR) on `/stereo/{left,right}/image_raw[/compressed]`
//! and `/robot/end_effector`, and a `stereo-recording` metadata record.
//!
//! Reading streams the file twice. Opening reads it through once, keeping only the small
//! records, the robot readings and each image's header stamp, and pairs left and right
//! frames by header stamp (nearest, within half a frame period); iterating reads it again
//! and decodes each image as it comes, yielding the frames in stamp order, numbered from
//! 0, and holding only the images of frames not yet complete. A file cut short yields every message before the cut and
//! then a [`RecordingEvent::Truncated`]. The truth of a synthetic recording travels as an
//! MCAP attachment named `truth.json`.

mod channels;
mod meta;
mod pairing;
mod read;
mod write;

pub(crate) use channels::{ChannelRegistry, SchemaDef, ros2_schema};
pub(crate) use read::{McapFrames, open};
pub use write::{McapWriteOptions, McapWriter};

use crate::rig::Side;

/// The metadata record's name.
pub const METADATA_NAME: &str = "stereo-recording";
/// The attachment that carries `truth.json`.
pub const TRUTH_ATTACHMENT: &str = "truth.json";
/// Topic of the robot's end-effector position.
pub const ROBOT_TOPIC: &str = "/robot/end_effector";

/// The image topic of camera `side`: `/stereo/{left,right}/image_raw[/compressed]`.
pub(crate) fn image_topic(side: Side, compressed: bool) -> String {
    format!(
        "/stereo/{}/image_raw{}",
        side.name(),
        if compressed { "/compressed" } else { "" }
    )
}
