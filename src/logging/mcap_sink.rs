//! [`McapLogSink`]: the intermediates of a run as ROS 2 messages in an MCAP file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::mcap_msgs::{
    self, McapLogOptions, RIG_FRAME, ROBOT_FRAME, annotations, camera_frame, camera_info, plumb_bob_d, state_of,
};
use super::true_r_pq;
use crate::codec::encode_png_fast;
use crate::model::ParamVector;
use crate::pipeline::{FrameOutcome, FrameSink, SinkError};
use crate::recording::mcap::{ChannelRegistry, TF_STATIC_TOPIC, image_topic, ros2_schema};
use crate::recording::ros2::{
    self, Bytes, CompressedImage, Header, Point, PointStamped, StringMsg, Time, Vector3, Vector3Stamped,
};
use crate::rig::Side;
use crate::summary::Summary;

/// Topic of the per-frame state: `std_msgs/msg/String` holding a JSON object.
pub const STATE_TOPIC: &str = crate::recording::mcap::LOG_STATE_TOPIC;
/// Schema name of the per-frame state.
pub const STATE_SCHEMA_NAME: &str = ros2::STRING_NAME;
/// Topic of the run's summary line (`std_msgs/msg/String`, once, at the end).
pub const SUMMARY_TOPIC: &str = "/stereoservo/summary";

/// The camera frames are republished on `/tf_static` when the calibrated baseline moves
/// by more than this from the one last published, m.
const TF_BASELINE_STEP_M: f64 = 1e-3;

/// Writes the intermediates of a run as ROS 2 messages in an MCAP file by the ROS 2
/// profile (schemas `ros2msg`, messages `cdr`, `offered_qos_profiles` on every channel),
/// streaming (chunks of 1 MiB, so memory stays bounded whatever the length of the run).
/// Log time = publish time = header stamp = t0 + round(`t_s`·1e9) ns, t0 from
/// [`McapLogOptions::t0_unix_ns`] (the source's own time).
///
/// Topics (see `docs/logging.md`):
/// - `/tf_static` — `tf2_msgs/TFMessage`: `robot_base → stereo_rig → stereo_{left,right}`;
/// - `/stereo/{left,right}/image_raw/compressed` — `sensor_msgs/CompressedImage`, PNG;
/// - `/stereo/{left,right}/camera_info` — `sensor_msgs/CameraInfo` of the unrectified
///   images from the latest valid calibration, once there is one;
/// - `/stereo/{left,right}/annotations` — `foxglove_msgs/ImageAnnotations`: the marker
///   blobs (circles, points, labels) in the image's pixels;
/// - `/stereo/{left,right}/annotated/compressed` — `sensor_msgs/CompressedImage`, PNG: the
///   frame with the same marks drawn in (a ring and a cross), for viewers that import no
///   2-D annotation message (`rerun mcap convert`);
/// - `/robot/end_effector` — `geometry_msgs/PointStamped`, metres, the frame's robot reading;
/// - `/rig/estimate/r_pq`, `/rig/truth/r_pq` — `geometry_msgs/PointStamped`, metres,
///   frame `stereo_rig`;
/// - `/control/command` — `geometry_msgs/Vector3Stamped`, metres, frame `robot_base`;
/// - [`STATE_TOPIC`], [`SUMMARY_TOPIC`] — `std_msgs/String` (JSON; a text line).
pub struct McapLogSink {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: ChannelRegistry,
    options: McapLogOptions,
    latest_valid: Option<(ParamVector, [f64; 2])>,
    /// The first frame with a valid calibration in force.
    first_valid_frame: Option<u64>,
    /// The stamp of the first frame (of every `/tf_static` header).
    first_stamp: Option<Time>,
    /// The baseline last published on `/tf_static`, m.
    tf_baseline_m: Option<f64>,
    /// The stamp of the last frame, ns.
    last_ns: u64,
    messages: usize,
}

impl McapLogSink {
    /// Creates the file (refusing one that exists), with the default options but the
    /// true target (see [`McapLogOptions`]; stamps from the fixed epoch).
    pub fn create(path: &Path, target_truth: Option<[f64; 3]>) -> Result<Self, SinkError> {
        let options = McapLogOptions {
            target_truth,
            ..Default::default()
        };
        Self::create_with_options(path, options)
    }

    /// Creates the file (refusing one that exists) for a recording described by
    /// `options` (its t0, hand-eye rotation and true target).
    pub fn create_with_options(path: &Path, options: McapLogOptions) -> Result<Self, SinkError> {
        let file = File::create_new(path).map_err(|e| SinkError::write(path, format!("cannot create: {e}")))?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(None)
            .use_chunks(true)
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(file))
            .map_err(|e| SinkError::write(path, e))?;
        Ok(McapLogSink {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: ChannelRegistry::default(),
            options,
            latest_valid: None,
            first_valid_frame: None,
            first_stamp: None,
            tf_baseline_m: None,
            last_ns: 0,
            messages: 0,
        })
    }

    /// Messages written so far.
    pub fn messages_written(&self) -> usize {
        self.messages
    }

    fn write_cdr<T: Serialize>(
        &mut self,
        topic: &str,
        schema: &'static str,
        stamp_ns: u64,
        msg: &T,
    ) -> Result<(), String> {
        let data = ros2::encode(msg)?;
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| "writer already finished".to_string())?;
        self.channels
            .write(writer, topic, schema, ros2_schema, stamp_ns, &data)
            .map_err(|e| e.to_string())?;
        self.messages += 1;
        Ok(())
    }

    /// The stamp of `t_s`: t0 + round(t_s·1e9) ns, when it is a ROS time.
    fn stamp_of(&self, frame: u64, t_s: f64) -> Result<Stamp, String> {
        let ns = self.options.t0_unix_ns as f64 + (t_s * 1e9).round();
        let time = (t_s.is_finite() && (0.0..=f64::from(i32::MAX) * 1e9).contains(&ns))
            .then(|| self.options.t0_unix_ns.saturating_add((t_s * 1e9).round() as i64))
            .and_then(|ns| Time::from_ns(ns).map(|time| (ns, time)));
        let (ns, time) = time.ok_or_else(|| format!("frame {frame}: t_s {t_s} out of range for a ROS time"))?;
        Ok(Stamp { ns: ns as u64, time })
    }

    fn frame_inner(&mut self, o: &FrameOutcome) -> Result<(), String> {
        let stamp = self.stamp_of(o.frame, o.t_s)?;
        self.last_ns = stamp.ns;
        if let Some(cal) = o.calibration.as_deref()
            && let Some(p) = cal.valid_p()
        {
            let k = cal.valid_distortion().map_or([0.0; 2], |d| [d.k1, d.k2]);
            self.latest_valid = Some((*p, k));
            self.first_valid_frame.get_or_insert(o.frame);
        }
        self.write_tf(&stamp)?;
        self.write_images(o, &stamp)?;
        self.write_markers(o, &stamp)?;
        self.write_rig(o, &stamp)?;
        // State, every frame.
        let data = serde_json::to_string(&state_of(o)).map_err(|e| e.to_string())?;
        self.write_cdr(STATE_TOPIC, STATE_SCHEMA_NAME, stamp.ns, &StringMsg { data })
    }

    /// `/tf_static`: the whole tree at the first frame (camera frames at the rig origin
    /// until a calibration is valid), then the camera frames again whenever the
    /// calibrated baseline moves by more than [`TF_BASELINE_STEP_M`]; every header
    /// stamped with the first frame's time.
    fn write_tf(&mut self, stamp: &Stamp) -> Result<(), String> {
        let baseline = self.latest_valid.map(|(p, _)| mcap_msgs::baseline_m(&p));
        let first = *self.first_stamp.get_or_insert(stamp.time);
        let mut transforms = Vec::new();
        if self.tf_baseline_m.is_none()
            && let Some(r) = &self.options.rig_from_robot
        {
            transforms.push(mcap_msgs::tf_rig(first, r));
        }
        let moved = match (self.tf_baseline_m, baseline) {
            (None, _) => true,
            (Some(old), Some(new)) => (new - old).abs() > TF_BASELINE_STEP_M,
            (Some(_), None) => false,
        };
        if moved {
            let d = baseline.unwrap_or(0.0);
            transforms.extend(mcap_msgs::tf_cameras(first, d));
            self.tf_baseline_m = Some(d);
            let msg = mcap_msgs::tf_message(transforms);
            self.write_cdr(TF_STATIC_TOPIC, ros2::TF_MESSAGE_NAME, stamp.ns, &msg)?;
        }
        Ok(())
    }

    /// Images, and the camera models of the latest valid calibration.
    fn write_images(&mut self, o: &FrameOutcome, stamp: &Stamp) -> Result<(), String> {
        let Some(images) = &o.images else { return Ok(()) };
        for (side, img) in Side::BOTH.into_iter().zip(images.iter()) {
            let msg = CompressedImage {
                header: stamp.header(&camera_frame(side)),
                format: "png".into(),
                data: Bytes(encode_png_fast(img).map_err(|e| e.to_string())?),
            };
            self.write_cdr(&image_topic(side, true), ros2::COMPRESSED_NAME, stamp.ns, &msg)?;
            if let Some((p, k)) = self.latest_valid {
                let header = stamp.header(&camera_frame(side));
                let info = camera_info(side, &p, plumb_bob_d(k), img.width(), img.height(), header);
                let topic = format!("/stereo/{}/camera_info", side.name());
                self.write_cdr(&topic, ros2::CAMERA_INFO_NAME, stamp.ns, &info)?;
            }
        }
        Ok(())
    }

    /// The marker blobs as image annotations of each camera.
    fn write_markers(&mut self, o: &FrameOutcome, stamp: &Stamp) -> Result<(), String> {
        let Some(d) = &o.detections else { return Ok(()) };
        for (side, target, end_effector) in [
            (Side::Left, &d.target_left, &d.end_effector_left),
            (Side::Right, &d.target_right, &d.end_effector_right),
        ] {
            let msg = annotations(stamp.time, target, end_effector);
            let topic = annotations_topic(side);
            self.write_cdr(&topic, ros2::IMAGE_ANNOTATIONS_NAME, stamp.ns, &msg)?;
            // The same marks drawn into the frame, for viewers without 2-D annotations.
            if let Some(images) = &o.images {
                let img = &images[side.index()];
                let drawn = super::overlay::annotated(img, target, end_effector);
                let msg = CompressedImage {
                    header: stamp.header(&camera_frame(side)),
                    format: "png".into(),
                    data: Bytes(encode_png_fast(&drawn).map_err(|e| e.to_string())?),
                };
                self.write_cdr(&annotated_topic(side), ros2::COMPRESSED_NAME, stamp.ns, &msg)?;
            }
        }
        Ok(())
    }

    /// The rig: estimated and true P − Q and the command, metres.
    fn write_rig(&mut self, o: &FrameOutcome, stamp: &Stamp) -> Result<(), String> {
        let point_m = |v: [f64; 3]| Point {
            x: v[0] / 1000.0,
            y: v[1] / 1000.0,
            z: v[2] / 1000.0,
        };
        // The robot's reading, as a recording has it: the log replays with `process`.
        if let Some(r) = o.robot_mm {
            let msg = PointStamped {
                header: stamp.header(ROBOT_FRAME),
                point: point_m([r.x, r.y, r.z]),
            };
            self.write_cdr(crate::recording::ROBOT_TOPIC, ros2::POINT_STAMPED_NAME, stamp.ns, &msg)?;
        }
        if let Some(r) = o.decision.as_ref().and_then(|d| d.r_pq_rig_mm) {
            let msg = PointStamped {
                header: stamp.header(RIG_FRAME),
                point: point_m([r.x, r.y, r.z]),
            };
            self.write_cdr("/rig/estimate/r_pq", ros2::POINT_STAMPED_NAME, stamp.ns, &msg)?;
        }
        if let Some(r) = true_r_pq(o, self.options.target_truth) {
            let msg = PointStamped {
                header: stamp.header(RIG_FRAME),
                point: point_m(r),
            };
            self.write_cdr("/rig/truth/r_pq", ros2::POINT_STAMPED_NAME, stamp.ns, &msg)?;
        }
        if let Some(u) = o.decision.as_ref().and_then(|d| d.command_robot_mm) {
            let msg = Vector3Stamped {
                header: stamp.header(ROBOT_FRAME),
                vector: Vector3 {
                    x: u.x / 1000.0,
                    y: u.y / 1000.0,
                    z: u.z / 1000.0,
                },
            };
            self.write_cdr("/control/command", ros2::VECTOR3_STAMPED_NAME, stamp.ns, &msg)?;
        }
        Ok(())
    }

    /// The summary line: frames, used frames, commands, and the calibration (from which
    /// frame one was valid, and the frame of the latest valid estimate).
    fn summary_text(&self, summary: &Summary) -> String {
        let commands = summary.frames.iter().filter(|f| f.command_robot_mm.is_some()).count();
        let calibration = match (self.first_valid_frame, summary.calibration.at_frame) {
            (Some(first), Some(latest)) => {
                format!("calibration valid from frame {first} (latest valid estimate at frame {latest})")
            }
            (Some(first), None) => format!("calibration valid from frame {first}"),
            _ => "calibration never valid".to_string(),
        };
        format!(
            "{} frames, {} used, {commands} commands; {calibration}",
            summary.frames_total, summary.frames_used
        )
    }
}

/// The topic of camera `side`'s frames with the marks drawn in:
/// `/stereo/{left,right}/annotated/compressed` (`sensor_msgs/CompressedImage`, PNG).
pub fn annotated_topic(side: Side) -> String {
    format!("/stereo/{}/annotated/compressed", side.name())
}

/// The image-annotation topic of camera `side`: `/stereo/{left,right}/annotations`.
pub fn annotations_topic(side: Side) -> String {
    format!("/stereo/{}/annotations", side.name())
}

/// A frame's stamp: nanoseconds for the MCAP log time, and the ROS time of the headers.
struct Stamp {
    ns: u64,
    time: Time,
}

impl Stamp {
    fn header(&self, frame_id: &str) -> Header {
        Header {
            stamp: self.time,
            frame_id: frame_id.into(),
        }
    }
}

impl FrameSink for McapLogSink {
    fn name(&self) -> &str {
        "mcap log"
    }

    fn frame(&mut self, outcome: &FrameOutcome) -> Result<(), SinkError> {
        self.frame_inner(outcome)
            .map_err(|e| SinkError::write(&self.path, format!("frame {}: {e}", outcome.frame)))
    }

    fn finish(&mut self, summary: &Summary) -> Result<(), SinkError> {
        let path = self.path.clone();
        let fail = |e: &dyn std::fmt::Display| SinkError::write(&path, e);
        let text = StringMsg {
            data: self.summary_text(summary),
        };
        let at = if self.first_stamp.is_some() {
            self.last_ns
        } else {
            self.options.t0_unix_ns.max(0) as u64
        };
        self.write_cdr(SUMMARY_TOPIC, ros2::STRING_NAME, at, &text)
            .map_err(|e| fail(&e))?;
        let mut writer = self.writer.take().ok_or_else(|| fail(&"writer already finished"))?;
        let json = summary.to_json();
        writer
            .attach(&mcap::Attachment {
                log_time: at,
                create_time: at,
                name: "summary.json".into(),
                media_type: "application/json".into(),
                data: std::borrow::Cow::Borrowed(json.as_bytes()),
            })
            .map_err(|e| fail(&e))?;
        writer.finish().map_err(|e| fail(&e))?;
        writer.into_inner().flush().map_err(|e| fail(&e))
    }
}
