//! The index pass over the MCAP file(s) of a recording: every image message's stamp and
//! location and every robot pose, by topic, and the small records (the
//! `stereo-recording` metadata, the truth attachment) — never the pixels. Which topics
//! are the left, right and robot ones is decided after the pass ([`super::select`]).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::pairing::ImgRec;
use super::scan::Loc;
use super::{LOG_RIG_FRAME, LOG_ROBOT_FRAME, METADATA_NAME, ROBOT_TOPIC, TF_STATIC_TOPIC, TRUTH_ATTACHMENT};
use crate::recording::ros2::{self, CompressedHead, ImageView, PointStamped, PoseStamped, TfMessage, TransformStamped};
use crate::recording::{RecordingError, Truth};
use crate::rig::Side;

/// Which robot pose message a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PoseKind {
    /// `geometry_msgs/msg/PointStamped`.
    Point,
    /// `geometry_msgs/msg/PoseStamped` (its position).
    Pose,
    /// `geometry_msgs/msg/TransformStamped` (its translation).
    Transform,
    /// `tf2_msgs/msg/TFMessage`: the translation of one parent → child transform.
    Tf,
}

/// What a topic carries, from its schema (or, for the project's own topics, its name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TopicKind {
    /// `sensor_msgs/msg/Image` (raw) or `CompressedImage`.
    Image {
        /// A `CompressedImage`.
        compressed: bool,
    },
    /// A robot pose.
    Pose(PoseKind),
}

impl TopicKind {
    /// The kind of the topic `topic` with the schema `schema` (empty when it has none).
    /// The project's own topics keep the kinds their names give them (as they always did);
    /// any other topic is known by its schema name, ROS 2 (`pkg/msg/Type`) or ROS 1 style.
    fn of(topic: &str, schema: &str) -> Option<TopicKind> {
        if topic == ROBOT_TOPIC {
            return Some(TopicKind::Pose(PoseKind::Point));
        }
        let project_image = Side::BOTH
            .into_iter()
            .any(|side| topic == super::image_topic(side, false) || topic == super::image_topic(side, true));
        if project_image {
            let compressed = if schema.is_empty() {
                topic.ends_with("/compressed")
            } else {
                schema.contains("CompressedImage")
            };
            return Some(TopicKind::Image { compressed });
        }
        let name = schema.replace("/msg/", "/");
        Some(match name.as_str() {
            "sensor_msgs/CompressedImage" => TopicKind::Image { compressed: true },
            "sensor_msgs/Image" => TopicKind::Image { compressed: false },
            "geometry_msgs/PointStamped" => TopicKind::Pose(PoseKind::Point),
            "geometry_msgs/PoseStamped" => TopicKind::Pose(PoseKind::Pose),
            "geometry_msgs/TransformStamped" => TopicKind::Pose(PoseKind::Transform),
            "tf2_msgs/TFMessage" => TopicKind::Pose(PoseKind::Tf),
            _ => return None,
        })
    }
}

/// What the pass keeps of one topic.
pub(crate) struct TopicData {
    /// The topic name.
    pub(crate) name: Arc<str>,
    /// Its schema name (empty when it has none).
    pub(crate) schema: String,
    /// What it carries, when it is an image or pose topic.
    pub(crate) kind: Option<TopicKind>,
    /// Messages seen on it.
    pub(crate) messages: usize,
    /// Its image messages (image topics).
    pub(crate) images: Vec<ImgRec>,
    /// Its poses, header stamp and position in mm (pose topics; on a tf topic, those of
    /// the parent → child pair asked for).
    pub(crate) poses: Vec<(i64, Vector3<f64>)>,
    non_cdr_noted: bool,
}

/// What the index pass gathers, file after file.
pub(crate) struct IndexPass<'a> {
    /// The file being read, for messages.
    path: &'a Path,
    file: u32,
    /// The parent → child frames of the robot pose on tf topics, if asked for.
    tf_pair: Option<(String, String)>,
    /// Per file: schema id → name.
    schemas: HashMap<u16, String>,
    /// Per file: channel id → topic (index into `topics`) and, when it is not CDR, its
    /// message encoding.
    channels: HashMap<u16, (usize, Option<String>)>,
    /// Every topic seen, in order of first sight.
    pub(crate) topics: Vec<TopicData>,
    by_name: HashMap<Arc<str>, usize>,
    pub(crate) meta_map: Option<BTreeMap<String, String>>,
    pub(crate) truth: Option<Truth>,
    /// rig_from_robot from the first `/tf_static` transform `robot_base → stereo_rig` (the
    /// project's own logs write it: robot_from_rig = rig_from_robotᵀ).
    pub(crate) log_rig_from_robot: Option<Matrix3<f64>>,
    /// Notes in the order they arose, with the topic they are about (kept only when that
    /// topic is used).
    pub(crate) notes: Vec<(Option<usize>, String)>,
    /// Per file: messages read, the last log time, whether the data-end record was seen.
    messages: usize,
    last_log_ns: Option<u64>,
    data_end: bool,
}

impl<'a> IndexPass<'a> {
    /// A pass that keeps the poses of the `tf_pair` (parent, child) transform on tf topics.
    pub(crate) fn new(path: &'a Path, tf_pair: Option<(String, String)>) -> Self {
        Self {
            path,
            file: 0,
            tf_pair: tf_pair.map(|(p, c)| (frame_name(&p).to_string(), frame_name(&c).to_string())),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            topics: Vec::new(),
            by_name: HashMap::new(),
            meta_map: None,
            truth: None,
            log_rig_from_robot: None,
            notes: Vec::new(),
            messages: 0,
            last_log_ns: None,
            data_end: false,
        }
    }

    /// Starts file number `file` (ids of schemas and channels are the file's own).
    pub(crate) fn start_file(&mut self, path: &'a Path, file: u32) {
        self.path = path;
        self.file = file;
        self.schemas.clear();
        self.channels.clear();
        self.messages = 0;
        self.last_log_ns = None;
        self.data_end = false;
    }

    fn note(&mut self, topic: Option<usize>, text: String) {
        self.notes.push((topic, text));
    }

    pub(crate) fn record(&mut self, record: Record<'_>, loc: Loc) -> Result<(), RecordingError> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let topic: Arc<str> = c.topic.into();
                let k = match self.by_name.get(&topic) {
                    Some(&k) => k,
                    None => {
                        self.topics.push(TopicData {
                            name: topic.clone(),
                            kind: TopicKind::of(&topic, &schema),
                            schema,
                            messages: 0,
                            images: Vec::new(),
                            poses: Vec::new(),
                            non_cdr_noted: false,
                        });
                        self.by_name.insert(topic, self.topics.len() - 1);
                        self.topics.len() - 1
                    }
                };
                // A channel that is not CDR is noted (once) when its messages come.
                let not_cdr = (!c.message_encoding.eq_ignore_ascii_case("cdr")).then_some(c.message_encoding);
                self.channels.insert(c.id, (k, not_cdr));
            }
            Record::Metadata(m) if m.name == METADATA_NAME => self.meta_map = Some(m.metadata),
            Record::Attachment { header, data, .. } if header.name == TRUTH_ATTACHMENT => {
                // The estimator never needs the truth: one that does not read is reported
                // and the recording is processed without it.
                let text = String::from_utf8_lossy(&data);
                match Truth::from_json(&text, &self.path.join(TRUTH_ATTACHMENT)) {
                    Ok(t) => self.truth = Some(t),
                    Err(e) => self.note(None, format!("{e}; processed without ground truth")),
                }
            }
            Record::DataEnd(_) => self.data_end = true,
            Record::Message { header, data } => self.message(header.channel_id, header.log_time, &data, loc),
            _ => {}
        }
        Ok(())
    }

    fn message(&mut self, channel_id: u16, log_time: u64, data: &[u8], loc: Loc) {
        self.messages += 1;
        self.last_log_ns = Some(log_time);
        let Some((k, not_cdr)) = self.channels.get(&channel_id) else {
            return;
        };
        let k = *k;
        let Some(t) = self.topics.get_mut(k) else { return };
        t.messages += 1;
        let Some(kind) = t.kind else { return };
        if let Some(encoding) = not_cdr {
            if !t.non_cdr_noted {
                t.non_cdr_noted = true;
                let text = format!(
                    "{}: topic {} has message encoding \"{encoding}\", not cdr; its messages are left out",
                    self.path.display(),
                    t.name
                );
                self.note(Some(k), text);
            }
            return;
        }
        let log_ns = i64::try_from(log_time).unwrap_or(i64::MAX);
        match kind {
            TopicKind::Image { compressed } => {
                let head = if compressed {
                    ros2::decode::<CompressedHead>(data).map(|m| m.header)
                } else {
                    ros2::decode::<ImageView>(data).map(|m| m.header)
                };
                let (stamp_ns, bad) = match head {
                    Ok(h) => (h.stamp.ns(), None),
                    Err(e) => (log_ns, Some(e)),
                };
                let topic = t.name.clone();
                t.images.push(ImgRec {
                    loc,
                    stamp_ns,
                    topic,
                    compressed,
                    bad,
                    data_len: u32::try_from(data.len()).unwrap_or(0),
                });
            }
            TopicKind::Pose(pose) => self.pose(k, pose, data, log_ns),
        }
    }

    /// Reads one pose message of topic `k` (metres, kept in mm).
    fn pose(&mut self, k: usize, kind: PoseKind, data: &[u8], log_ns: i64) {
        let read: Result<Vec<(i64, [f64; 3])>, String> = match kind {
            PoseKind::Point => ros2::decode::<PointStamped>(data)
                .map(|m| vec![(m.header.stamp.ns(), [m.point.x, m.point.y, m.point.z])]),
            PoseKind::Pose => ros2::decode::<PoseStamped>(data).map(|m| {
                let p = m.pose.position;
                vec![(m.header.stamp.ns(), [p.x, p.y, p.z])]
            }),
            PoseKind::Transform => ros2::decode::<TransformStamped>(data).map(|m| vec![translation(&m)]),
            PoseKind::Tf => {
                if self.log_rig_from_robot.is_none() && *self.topics[k].name == *TF_STATIC_TOPIC {
                    self.log_rig_from_robot = log_rig_from_robot(data);
                }
                let Some((parent, child)) = &self.tf_pair else {
                    return; // no pair asked for: the tf topic is not read
                };
                ros2::decode::<TfMessage>(data).map(|m| {
                    m.transforms
                        .iter()
                        .filter(|t| frame_name(&t.header.frame_id) == parent && frame_name(&t.child_frame_id) == child)
                        .map(translation)
                        .collect()
                })
            }
        };
        let name = self.topics[k].name.clone();
        match read {
            Ok(poses) => {
                for (stamp_ns, p) in poses {
                    let v = Vector3::new(p[0], p[1], p[2]) * 1000.0;
                    if v.iter().all(|x| x.is_finite()) {
                        self.topics[k].poses.push((stamp_ns, v));
                    } else {
                        let text = format!(
                            "{name} at stamp {:.3} s: position is not finite, left out",
                            stamp_ns as f64 / 1e9
                        );
                        self.note(Some(k), text);
                    }
                }
            }
            Err(e) => {
                let text = format!("{name} message logged at {:.3} s: {e}; left out", log_ns as f64 / 1e9);
                self.note(Some(k), text);
            }
        }
    }

    /// Where the file being read was cut, if it was, given the read error that stopped
    /// the pass.
    pub(crate) fn cut(&mut self, error: Option<String>, file_len: u64) -> Option<String> {
        let messages = self.messages;
        match error {
            Some(e) => {
                let where_ = match self.last_log_ns {
                    Some(t) => format!("after {messages} messages (last logged at {:.3} s)", t as f64 / 1e9),
                    None => format!("after {messages} messages"),
                };
                let msg = format!(
                    "{} ({file_len} bytes): file cut or damaged {where_}: {e}",
                    self.path.display()
                );
                if self.data_end {
                    self.note(None, format!("{msg} (in the summary section; all messages were read)"));
                    None
                } else {
                    Some(msg)
                }
            }
            None if !self.data_end => Some(format!(
                "{}: file ends without its data-end record after {messages} messages (cut short?)",
                self.path.display()
            )),
            None => None,
        }
    }
}

/// A tf frame name without the leading `/` of ROS 1 names.
fn frame_name(name: &str) -> &str {
    name.trim().trim_start_matches('/')
}

/// rig_from_robot from a `/tf_static` message with `robot_base → stereo_rig`, if it has
/// one with a finite, non-zero rotation.
fn log_rig_from_robot(data: &[u8]) -> Option<Matrix3<f64>> {
    let m = ros2::decode::<TfMessage>(data).ok()?;
    let t = m.transforms.iter().find(|t| {
        frame_name(&t.header.frame_id) == LOG_ROBOT_FRAME && frame_name(&t.child_frame_id) == LOG_RIG_FRAME
    })?;
    let q = t.transform.rotation;
    let q = nalgebra::Quaternion::new(q.w, q.x, q.y, q.z);
    if !q.coords.iter().all(|c| c.is_finite()) || q.norm() < 0.5 {
        return None;
    }
    let robot_from_rig = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    // The quaternion holds the rotation to f64 rounding (a few 1e-16: the permutation of
    // fixtures/paper comes back with entries of 6.7e-16 instead of 0). An entry within 1e-9
    // of 0 or ±1 is taken as exact, so that an axis-aligned rotation (the fixtures', the
    // docs', most rigs') is the run's to the bit and the replay repeats its commands exactly;
    // 1e-9 is far above that rounding and far below the 1e-3 to which a rotation is checked.
    const SNAP: f64 = 1e-9;
    Some(robot_from_rig.matrix().transpose().map(|v| {
        let r = v.round();
        if (v - r).abs() < SNAP { r + 0.0 } else { v }
    }))
}

fn translation(m: &TransformStamped) -> (i64, [f64; 3]) {
    let t = m.transform.translation;
    (m.header.stamp.ns(), [t.x, t.y, t.z])
}
