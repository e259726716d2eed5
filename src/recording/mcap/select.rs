//! Which topics of an MCAP recording are the left images, the right images and the robot
//! pose, and — for an ordinary ROS 2 bag, without the project's `stereo-recording`
//! record — the metadata the recording does not carry: image size from the first left
//! image, frame rate from the left stamps, hand-eye rotation and marker colours from the
//! [`RecordingOptions`].
//!
//! Choices:
//! - A topic given by name must exist and carry the right kind of message. Without a name,
//!   the left (right) topic is the only `sensor_msgs/msg/Image` or `CompressedImage` topic
//!   with messages whose name contains `left` (`right`), case ignored; the robot topic is
//!   the only `PointStamped`, `PoseStamped` or `TransformStamped` topic with messages — or,
//!   with `tf_parent` and `tf_child`, the only `tf2_msgs/msg/TFMessage` topic that has
//!   that transform. None or several is an error listing the candidates.
//! - A bag with the topic [`LOG_STATE_TOPIC`] is one of the project's own MCAP logs
//!   (`process --mcap`, `run --mcap`): it has two image topics a side, the raw frames on
//!   `/stereo/{left,right}/image_raw/compressed` and the same frames with the marks drawn
//!   in on `/stereo/{left,right}/annotated/compressed`, and three `PointStamped` topics.
//!   Without a name, its raw images and its robot readings ([`ROBOT_TOPIC`]) are taken, and
//!   without a rotation given, the run's rig_from_robot from its `/tf_static`
//!   (`robot_base → stereo_rig`); the note says so; a name or a rotation given still wins.
//! - The frame rate is 10⁹ / the median of the positive differences of the sorted left
//!   stamps (ns), rounded to 0.001 Hz (a dropped frame or jitter does not move it); with
//!   fewer than two left stamps it is the default 25 Hz.
//! - Poses are in metres, as ROS has them; only the position is used (of a `/tf`
//!   transform, the translation of the child in the parent, given directly — chains of
//!   transforms are not composed).

use super::index::{PoseKind, TopicData, TopicKind};
use super::pairing::ImgRec;
use super::scan::MessageFetcher;
use super::{LOG_STATE_TOPIC, ROBOT_TOPIC, image_topic};
use crate::recording::options::RecordingOptions;
use crate::recording::ros2::{self, CompressedImage, ImageView};
use crate::recording::{FRAME_RATE_HZ, Markers, RecordingMeta};
use crate::rig::Side;

/// The topics chosen (indices into the pass's topics).
pub(super) struct Chosen {
    /// The left image topics (the project form has a raw and a compressed name per side).
    pub(super) left: Vec<usize>,
    /// The right image topics.
    pub(super) right: Vec<usize>,
    /// The robot pose topic.
    pub(super) robot: Option<usize>,
    /// Whether the bag was read as one of the project's own logs ([`is_project_log`]).
    pub(super) project_log: bool,
}

impl Chosen {
    /// Whether topic `k` is one of them.
    pub(super) fn uses(&self, k: usize) -> bool {
        self.left.contains(&k) || self.right.contains(&k) || self.robot == Some(k)
    }
}

/// The project's own topics, by name.
pub(super) fn project_topics(topics: &[TopicData]) -> Chosen {
    let named = |names: &[String]| -> Vec<usize> {
        (0..topics.len())
            .filter(|&k| names.iter().any(|n| **n == *topics[k].name))
            .collect()
    };
    let side = |s: Side| named(&[image_topic(s, false), image_topic(s, true)]);
    Chosen {
        left: side(Side::Left),
        right: side(Side::Right),
        robot: named(&[ROBOT_TOPIC.to_string()]).first().copied(),
        project_log: false,
    }
}

/// Whether a bag without the `stereo-recording` record is one of the project's own MCAP
/// logs: it has the per-frame state topic only they write.
fn is_project_log(topics: &[TopicData]) -> bool {
    topics.iter().any(|t| *t.name == *LOG_STATE_TOPIC)
}

/// The topic named `name` if it is one `ok` accepts and it has messages.
fn present(topics: &[TopicData], name: &str, ok: impl Fn(&TopicData) -> bool) -> Option<usize> {
    topics.iter().position(|t| *t.name == *name && ok(t) && t.messages > 0)
}

fn is_image(t: &TopicData) -> bool {
    matches!(t.kind, Some(TopicKind::Image { .. }))
}

fn list(topics: &[TopicData], ks: &[usize]) -> String {
    if ks.is_empty() {
        return "none".into();
    }
    ks.iter()
        .map(|&k| topics[k].name.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The topic `name` if it is of an acceptable kind, or why not.
fn named(
    topics: &[TopicData],
    name: &str,
    flag: &str,
    ok: impl Fn(&TopicData) -> bool,
    what: &str,
) -> Result<usize, String> {
    let found = topics.iter().position(|t| *t.name == *name);
    match found {
        Some(k) if ok(&topics[k]) => Ok(k),
        Some(k) => Err(format!(
            "--{flag} {name}: is {}, not {what}",
            if topics[k].schema.is_empty() {
                "without a schema".to_string()
            } else {
                topics[k].schema.clone()
            }
        )),
        None => {
            let all: Vec<usize> = (0..topics.len()).filter(|&k| ok(&topics[k])).collect();
            Err(format!(
                "--{flag} {name}: no such topic ({what} topics: {})",
                list(topics, &all)
            ))
        }
    }
}

/// The image topic of `side`: named, or the only one with messages whose name has the
/// side's name.
fn image_side(topics: &[TopicData], side: Side, given: Option<&str>, log: bool) -> Result<usize, String> {
    let flag = format!("{}-topic", side.name());
    if let Some(name) = given {
        return named(
            topics,
            name,
            &flag,
            is_image,
            "an image (sensor_msgs/msg/Image or CompressedImage)",
        );
    }
    // A log of the project's own: its raw frames, not the annotated ones.
    if let Some(k) = log
        .then(|| present(topics, &image_topic(side, true), is_image))
        .flatten()
    {
        return Ok(k);
    }
    let images: Vec<usize> = (0..topics.len())
        .filter(|&k| is_image(&topics[k]) && topics[k].messages > 0)
        .collect();
    let matching: Vec<usize> = images
        .iter()
        .copied()
        .filter(|&k| topics[k].name.to_ascii_lowercase().contains(side.name()))
        .collect();
    match matching.as_slice() {
        [k] => Ok(*k),
        [] => Err(format!(
            "no image topic with \"{}\" in its name: give --{flag} (image topics: {})",
            side.name(),
            list(topics, &images)
        )),
        _ => Err(format!(
            "{} image topics have \"{}\" in their names ({}): choose one with --{flag}",
            matching.len(),
            side.name(),
            list(topics, &matching)
        )),
    }
}

/// The robot pose topic: named, or the only one.
fn robot_topic(topics: &[TopicData], opts: &RecordingOptions, log: bool) -> Result<usize, String> {
    let is_pose = |t: &TopicData| matches!(t.kind, Some(TopicKind::Pose(_)));
    let is_tf = |t: &TopicData| t.kind == Some(TopicKind::Pose(PoseKind::Tf));
    let tf = opts.tf_parent.as_deref().zip(opts.tf_child.as_deref());
    if let Some(name) = opts.robot_topic.as_deref() {
        let k = named(
            topics,
            name,
            "robot-topic",
            is_pose,
            "a robot pose (geometry_msgs/msg/PointStamped, PoseStamped, TransformStamped or tf2_msgs/msg/TFMessage)",
        )?;
        return match (is_tf(&topics[k]), tf) {
            (true, None) => Err(format!(
                "--robot-topic {name}: a tf topic needs --tf-parent and --tf-child (e.g. base_link, tool0)"
            )),
            _ => Ok(k),
        };
    }
    if let Some((parent, child)) = tf {
        let tfs: Vec<usize> = (0..topics.len()).filter(|&k| is_tf(&topics[k])).collect();
        let with: Vec<usize> = tfs.iter().copied().filter(|&k| !topics[k].poses.is_empty()).collect();
        return match with.as_slice() {
            [k] => Ok(*k),
            [] => Err(format!(
                "no tf message has the transform {parent} → {child} (tf topics: {})",
                list(topics, &tfs)
            )),
            _ => Err(format!(
                "{} tf topics have the transform {parent} → {child} ({}): choose one with --robot-topic",
                with.len(),
                list(topics, &with)
            )),
        };
    }
    // A log of the project's own: the frames' robot readings, not the estimate or the truth.
    if let Some(k) = log.then(|| present(topics, ROBOT_TOPIC, is_pose)).flatten() {
        return Ok(k);
    }
    let poses: Vec<usize> = (0..topics.len())
        .filter(|&k| is_pose(&topics[k]) && !is_tf(&topics[k]) && topics[k].messages > 0)
        .collect();
    match poses.as_slice() {
        [k] => Ok(*k),
        [] => {
            let tfs: Vec<usize> = (0..topics.len()).filter(|&k| is_tf(&topics[k])).collect();
            Err(format!(
                "no robot pose topic (geometry_msgs/msg/PointStamped, PoseStamped or TransformStamped): give --robot-topic{}",
                if tfs.is_empty() {
                    String::new()
                } else {
                    format!(", or --tf-parent and --tf-child for {}", list(topics, &tfs))
                }
            ))
        }
        _ => Err(format!(
            "{} robot pose topics ({}): choose one with --robot-topic",
            poses.len(),
            list(topics, &poses)
        )),
    }
}

/// The topics of a bag without the project's metadata, from the options or picked.
pub(super) fn bag_topics(topics: &[TopicData], opts: &RecordingOptions) -> Result<Chosen, String> {
    let log = is_project_log(topics);
    let left = image_side(topics, Side::Left, opts.left_topic.as_deref(), log)?;
    let right = image_side(topics, Side::Right, opts.right_topic.as_deref(), log)?;
    if left == right {
        return Err(format!(
            "the left and the right images are the same topic {}",
            topics[left].name
        ));
    }
    let robot = robot_topic(topics, opts, log)?;
    Ok(Chosen {
        left: vec![left],
        right: vec![right],
        robot: Some(robot),
        project_log: log,
    })
}

/// The frame rate from the left stamps (sorted), and the median interval in ns when
/// there is one.
pub(super) fn fps_from_stamps(lefts: &[ImgRec]) -> (f64, Option<i64>) {
    let mut diffs: Vec<i64> = lefts
        .windows(2)
        .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
        .filter(|&d| d > 0)
        .collect();
    if diffs.is_empty() {
        return (FRAME_RATE_HZ, None);
    }
    diffs.sort_unstable();
    let n = diffs.len();
    let median = if n % 2 == 1 {
        diffs[n / 2]
    } else {
        diffs[n / 2 - 1] + (diffs[n / 2] - diffs[n / 2 - 1]) / 2
    };
    ((1e9 / median as f64 * 1000.0).round() / 1000.0, Some(median))
}

/// The size of the first of `recs` (in order) whose message reads, and which topic.
pub(super) fn image_size(fetcher: &mut MessageFetcher, recs: &[&ImgRec]) -> Result<(u32, u32), String> {
    const TRIES: usize = 8;
    let mut why = String::from("no image message");
    for rec in recs.iter().filter(|r| r.bad.is_none()).take(TRIES) {
        let compressed = rec.compressed;
        let size = fetcher
            .fetch(rec.loc, |data| {
                if compressed {
                    let m = ros2::decode::<CompressedImage>(data)?;
                    image::ImageReader::new(std::io::Cursor::new(&m.data.0))
                        .with_guessed_format()
                        .map_err(|e| e.to_string())?
                        .into_dimensions()
                        .map_err(|e| format!("compressed image header: {e}"))
                } else {
                    ros2::decode::<ImageView>(data).map(|m| (m.width, m.height))
                }
            })
            .and_then(|r| r);
        match size {
            Ok((w, h)) if w > 0 && h > 0 => return Ok((w, h)),
            Ok((w, h)) => why = format!("{} image at stamp {} ns is {w}×{h}", rec.topic, rec.stamp_ns),
            Err(e) => why = format!("{} image at stamp {} ns: {e}", rec.topic, rec.stamp_ns),
        }
    }
    Err(format!("cannot tell the image size from the first images ({why})"))
}

/// The metadata of a bag without the project's record (`log_rotation`: rig_from_robot
/// read from one of the project's own logs, used when the options give none).
pub(super) fn bag_meta(
    size: (u32, u32),
    fps: f64,
    opts: &RecordingOptions,
    log_rotation: Option<nalgebra::Matrix3<f64>>,
) -> RecordingMeta {
    let mut meta = RecordingMeta::new(size.0, size.1);
    meta.fps = fps;
    // Given (a matrix or "unknown"), else the log's own, else the identity.
    meta.rig_from_robot = opts.rig_from_robot_or(log_rotation.or(meta.rig_from_robot));
    let defaults = Markers::default();
    meta.markers = Markers {
        end_effector: opts.end_effector_colour.clone().unwrap_or(defaults.end_effector),
        target: opts.target_colour.clone().unwrap_or(defaults.target),
    };
    meta
}

/// A 3×3 matrix as the command line takes it: nine numbers, row-major.
fn row_major(m: &nalgebra::Matrix3<f64>) -> String {
    let v: Vec<String> = (0..3)
        .flat_map(|r| (0..3).map(move |c| (r, c)))
        .map(|(r, c)| format!("{}", m[(r, c)]))
        .collect();
    v.join(",")
}

/// What the reader made of a bag, for the note said before its frames.
pub(super) fn describe(
    topics: &[TopicData],
    chosen: &Chosen,
    meta: &RecordingMeta,
    median_ns: Option<i64>,
    log_rotation: bool,
) -> String {
    let robot = chosen.robot.map_or_else(
        || "none".to_string(),
        |k| format!("{} ({}, m → mm)", topics[k].name, topics[k].schema),
    );
    let rate = match median_ns {
        Some(ns) => format!(
            "{} Hz from the left stamps (median interval {:.3} ms)",
            meta.fps,
            ns as f64 / 1e6
        ),
        None => format!("{} Hz (the default: fewer than two left stamps)", meta.fps),
    };
    let form = if chosen.project_log {
        let rotation = match (log_rotation, &meta.rig_from_robot) {
            (true, Some(r)) => format!("; rig_from_robot {} from its /tf_static", row_major(r)),
            _ => String::new(),
        };
        format!(
            "read as a stereoservo MCAP log (it has {LOG_STATE_TOPIC}; no \"{}\" metadata; unless named, its raw images and its robot readings are taken, not the annotated images, the estimate or the truth{rotation})",
            super::METADATA_NAME
        )
    } else {
        format!("read as a ROS 2 bag (no \"{}\" metadata)", super::METADATA_NAME)
    };
    format!(
        "{form}: left {}, right {}, robot {robot}; {}×{} from the first left image; {rate}",
        list(topics, &chosen.left),
        list(topics, &chosen.right),
        meta.image_width,
        meta.image_height,
    )
}
