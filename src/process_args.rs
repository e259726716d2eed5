//! The arguments of `stereoservo process` (part of the binary, `src/main.rs`, not of the
//! library): the recording, the outputs, and how to read a ROS 2 bag that does not carry
//! the project's metadata.

use std::path::PathBuf;

use stereoservo::recording::{RecordingOptions, StatedRigFromRobot};

/// `process`'s arguments.
#[derive(clap::Args)]
pub(crate) struct ProcessArgs {
    /// The recording: a folder (recording.json, frames.csv, left/, right/), an .mcap file,
    /// or a rosbag2 folder (metadata.yaml and its .mcap files).
    pub(crate) recording: PathBuf,
    /// Write the summary JSON here.
    #[arg(long)]
    pub(crate) summary: Option<PathBuf>,
    /// Configuration file (TOML: [vision], [calibration], [control], [pipeline], [recording]).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Replay at the recording's frame rate instead of as fast as possible.
    #[arg(long)]
    pub(crate) realtime: bool,
    /// Save every intermediate as a Rerun recording (.rrd) here.
    #[arg(long)]
    pub(crate) rrd: Option<PathBuf>,
    /// Save every intermediate as ROS 2 messages in an MCAP file here.
    #[arg(long)]
    pub(crate) mcap: Option<PathBuf>,
    /// How to read a ROS 2 bag without the project's metadata.
    #[command(flatten)]
    pub(crate) bag: BagArgs,
}

/// How to read a ROS 2 bag without the project's `stereo-recording` metadata (override
/// the configuration's `[recording]` table; unused for a recording with its own metadata).
#[derive(clap::Args)]
#[command(next_help_heading = "ROS 2 bags without the project's metadata")]
pub(crate) struct BagArgs {
    /// Left image topic (sensor_msgs/msg/Image or CompressedImage) [default: the only image
    /// topic whose name contains "left"].
    #[arg(long)]
    pub(crate) left_topic: Option<String>,
    /// Right image topic [default: the only image topic whose name contains "right"].
    #[arg(long)]
    pub(crate) right_topic: Option<String>,
    /// End-effector position topic, metres (geometry_msgs/msg/PointStamped, PoseStamped,
    /// TransformStamped, or /tf with --tf-parent and --tf-child) [default: the only one].
    #[arg(long)]
    pub(crate) robot_topic: Option<String>,
    /// Parent frame of the robot pose on /tf (e.g. base_link).
    #[arg(long, requires = "tf_child")]
    pub(crate) tf_parent: Option<String>,
    /// Child frame of the robot pose on /tf (e.g. tool0).
    #[arg(long, requires = "tf_parent")]
    pub(crate) tf_child: Option<String>,
    /// Hand-eye rotation v_rig = R · v_robot, nine numbers row-major: r11,r12,...,r33, or
    /// "unknown" (found from the robot's motion) [default: identity].
    #[arg(long, value_parser = parse_rotation, allow_hyphen_values = true)]
    pub(crate) rig_from_robot: Option<StatedRigFromRobot>,
    /// Colour of the target P [default: yellow].
    #[arg(long)]
    pub(crate) target_colour: Option<String>,
    /// Colour of the end-effector mark Q [default: red].
    #[arg(long)]
    pub(crate) end_effector_colour: Option<String>,
}

impl BagArgs {
    /// The options given on the command line.
    pub(crate) fn options(&self) -> RecordingOptions {
        RecordingOptions {
            left_topic: self.left_topic.clone(),
            right_topic: self.right_topic.clone(),
            robot_topic: self.robot_topic.clone(),
            tf_parent: self.tf_parent.clone(),
            tf_child: self.tf_child.clone(),
            rig_from_robot: self.rig_from_robot,
            target_colour: self.target_colour.clone(),
            end_effector_colour: self.end_effector_colour.clone(),
            robot_lag_s: None,
        }
    }
}

/// `unknown`, or nine finite numbers separated by commas that make a rotation (to 1e-3).
pub(crate) fn parse_rotation(text: &str) -> Result<StatedRigFromRobot, String> {
    StatedRigFromRobot::parse(text)
}
