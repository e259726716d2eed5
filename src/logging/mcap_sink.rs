//! [`McapLogSink`]: the intermediates of a run as ROS 2 messages in an MCAP file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::true_r_pq;
use crate::calibration::CalibrationEstimate;
use crate::codec::encode_png_fast;
use crate::model::ParamVector;
use crate::pipeline::{FrameOutcome, FrameSink, SinkError};
use crate::recording::mcap::{ChannelRegistry, SchemaDef, image_topic, ros2_schema};
use crate::recording::ros2::{
    self, Bytes, CameraInfo, CompressedImage, Header, Point, PointStamped, RegionOfInterest, Time, Vector3,
    Vector3Stamped,
};
use crate::rig::Side;
use crate::summary::Summary;
use crate::vision::Blob;

/// Topic of the per-frame state (JSON).
pub const STATE_TOPIC: &str = "/stereoservo/state";
/// Schema name of the per-frame state (JSON schema).
pub const STATE_SCHEMA_NAME: &str = "stereoservo/State";

const RIG_FRAME: &str = "stereo_rig";
const ROBOT_FRAME: &str = "robot_base";

/// The definition of a schema of the log: the JSON state's, or a ROS 2 message's.
fn schema_def(name: &'static str) -> Option<SchemaDef> {
    if name == STATE_SCHEMA_NAME {
        Some(SchemaDef {
            encoding: "jsonschema",
            message_encoding: "json",
            text: STATE_SCHEMA.to_string(),
        })
    } else {
        ros2_schema(name)
    }
}

/// The JSON schema of [`STATE_TOPIC`].
const STATE_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "stereoservo/State",
  "description": "Calibration state and controller mode of one frame",
  "type": "object",
  "properties": {
    "frame": { "type": "integer", "description": "frame number" },
    "t_s": { "type": "number", "description": "seconds since the start" },
    "mode": { "type": "string", "enum": ["ibvs", "pbvs", "none"] },
    "t_p": { "type": ["array", "null"], "items": { "type": "boolean" }, "minItems": 3, "maxItems": 3,
             "description": "per axis (x, y, z): true = position-based" },
    "valid": { "type": "boolean", "description": "the calibration in force is valid" },
    "invalidity": { "type": ["string", "null"], "description": "why the calibration is not valid" },
    "p": { "type": ["array", "null"], "items": { "type": "number" }, "minItems": 7, "maxItems": 7,
           "description": "the estimate of p1..p7 in force (valid or not)" },
    "residual_px": { "type": ["number", "null"], "description": "RMS residual of eq. (23), px" },
    "rel_sigma_zp": { "type": ["number", "null"], "description": "predicted relative sigma of Zp" },
    "skipped": { "type": ["string", "null"], "description": "why the frame was not used" },
    "rig_change": { "type": "object", "description": "present at the frame where the rig was found moved: frame, statistic, threshold, residual_rms_px, stations_dropped, stale_calibration_frame" },
    "warning": { "type": "string", "description": "a warning of this frame (the rig moved)" }
  },
  "required": ["frame", "t_s", "mode", "t_p", "valid", "invalidity", "p", "residual_px", "rel_sigma_zp", "skipped"]
}
"#;

/// One message of [`STATE_TOPIC`].
#[derive(Debug, Serialize)]
struct State<'a> {
    frame: u64,
    t_s: f64,
    mode: &'static str,
    t_p: Option<[bool; 3]>,
    valid: bool,
    invalidity: Option<String>,
    p: Option<[f64; 7]>,
    residual_px: Option<f64>,
    rel_sigma_zp: Option<f64>,
    skipped: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rig_change: Option<crate::calibration::RigChange>,
    #[serde(skip_serializing_if = "Option::is_none")]
    warning: Option<String>,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Writes the intermediates of a run as ROS 2 messages (CDR, schemas `ros2msg`) and a
/// JSON state channel to an MCAP file, streaming (chunks of 1 MiB, so memory stays
/// bounded whatever the length of the run). Log and publish time = header stamp =
/// the frame's `t_s`.
///
/// Topics (see `docs/logging.md`):
/// - `/stereo/{left,right}/image_raw/compressed` — `sensor_msgs/CompressedImage`, PNG;
/// - `/stereo/{left,right}/camera_info` — `sensor_msgs/CameraInfo` from the latest valid
///   calibration, once there is one;
/// - `/markers/{left,right}/{target,end_effector}` — `geometry_msgs/PointStamped`, the
///   blob centroid in **pixels**: x = u, y = v, z = 0;
/// - `/rig/estimate/r_pq`, `/rig/truth/r_pq` — `geometry_msgs/PointStamped`, metres,
///   frame `stereo_rig`;
/// - `/control/command` — `geometry_msgs/Vector3Stamped`, metres, frame `robot_base`;
/// - [`STATE_TOPIC`] — JSON (schema encoding `jsonschema`).
pub struct McapLogSink {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: ChannelRegistry,
    target_truth: Option<[f64; 3]>,
    latest_valid: Option<(ParamVector, [f64; 2])>,
    messages: usize,
}

impl McapLogSink {
    /// Creates the file (refusing one that exists). `target_truth` is the true target
    /// position P in the rig frame, mm (`Truth::target_rig_mm`), when known: with it and
    /// the per-frame truth, `/rig/truth/r_pq` is written.
    pub fn create(path: &Path, target_truth: Option<[f64; 3]>) -> Result<Self, SinkError> {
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
            target_truth,
            latest_valid: None,
            messages: 0,
        })
    }

    /// Messages written so far.
    pub fn messages_written(&self) -> usize {
        self.messages
    }

    fn write(&mut self, topic: &str, schema: &'static str, stamp_ns: u64, data: &[u8]) -> Result<(), String> {
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| "writer already finished".to_string())?;
        self.channels
            .write(writer, topic, schema, schema_def, stamp_ns, data)
            .map_err(|e| e.to_string())?;
        self.messages += 1;
        Ok(())
    }

    fn write_cdr<T: Serialize>(
        &mut self,
        topic: &str,
        schema: &'static str,
        stamp_ns: u64,
        msg: &T,
    ) -> Result<(), String> {
        let data = ros2::encode(msg)?;
        self.write(topic, schema, stamp_ns, &data)
    }

    fn frame_inner(&mut self, o: &FrameOutcome) -> Result<(), String> {
        let ns = (o.t_s * 1e9).round();
        if !(0.0..=f64::from(i32::MAX) * 1e9).contains(&ns) {
            return Err(format!("frame {}: t_s {} out of range for a ROS time", o.frame, o.t_s));
        }
        let stamp = Stamp {
            ns: ns as u64,
            time: Time::from_ns(ns as i64).unwrap_or_default(),
        };
        if let Some(cal) = o.calibration.as_deref()
            && let Some(p) = cal.valid_p()
        {
            let k = cal.valid_distortion().map_or([0.0; 2], |d| [d.k1, d.k2]);
            self.latest_valid = Some((*p, k));
        }
        self.write_images(o, &stamp)?;
        self.write_markers(o, &stamp)?;
        self.write_rig(o, &stamp)?;
        // State, every frame.
        let state = state_of(o);
        let json = serde_json::to_vec(&state).map_err(|e| e.to_string())?;
        self.write(STATE_TOPIC, STATE_SCHEMA_NAME, stamp.ns, &json)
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
                let mut info = camera_info(side, &p, img.width(), img.height(), stamp.header(&camera_frame(side)));
                info.d = plumb_bob_d(k);
                let topic = format!("/stereo/{}/camera_info", side.name());
                self.write_cdr(&topic, ros2::CAMERA_INFO_NAME, stamp.ns, &info)?;
            }
        }
        Ok(())
    }

    /// Marker centroids, pixels.
    fn write_markers(&mut self, o: &FrameOutcome, stamp: &Stamp) -> Result<(), String> {
        let Some(d) = &o.detections else { return Ok(()) };
        let blobs: [(Side, &str, &Blob); 4] = [
            (Side::Left, "target", &d.target_left),
            (Side::Left, "end_effector", &d.end_effector_left),
            (Side::Right, "target", &d.target_right),
            (Side::Right, "end_effector", &d.end_effector_right),
        ];
        for (side, name, blob) in blobs {
            let msg = PointStamped {
                header: stamp.header(&camera_frame(side)),
                point: Point {
                    x: blob.centroid.u,
                    y: blob.centroid.v,
                    z: 0.0,
                },
            };
            let topic = format!("/markers/{}/{name}", side.name());
            self.write_cdr(&topic, ros2::POINT_STAMPED_NAME, stamp.ns, &msg)?;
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
        if let Some(r) = o.decision.as_ref().and_then(|d| d.r_pq_rig_mm) {
            let msg = PointStamped {
                header: stamp.header(RIG_FRAME),
                point: point_m([r.x, r.y, r.z]),
            };
            self.write_cdr("/rig/estimate/r_pq", ros2::POINT_STAMPED_NAME, stamp.ns, &msg)?;
        }
        if let Some(r) = true_r_pq(o, self.target_truth) {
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

fn camera_frame(side: Side) -> String {
    format!("stereo_{}", side.name())
}

fn state_of(o: &FrameOutcome) -> State<'_> {
    let cal: Option<&CalibrationEstimate> = o.calibration.as_deref();
    State {
        frame: o.frame,
        t_s: o.t_s,
        mode: o.summary.mode.name(),
        t_p: o.decision.as_ref().map(|d| d.t_p),
        valid: cal.is_some_and(|c| c.is_valid()),
        invalidity: match cal {
            None => Some("no calibration attempted yet".into()),
            Some(c) => c.invalidity.as_ref().map(|i| i.to_string()),
        },
        p: cal.and_then(|c| c.p).map(|p| p.0),
        residual_px: cal.and_then(|c| finite(c.rms_residual_px)),
        rel_sigma_zp: cal.and_then(|c| finite(c.rel_sigma_zp)),
        skipped: o.summary.skipped.as_deref(),
        rig_change: o.decision.as_ref().and_then(|d| d.rig_change),
        warning: o
            .decision
            .as_ref()
            .and_then(|d| d.rig_change)
            .map(|c| format!("WARN {}", super::rig_change_message(&c))),
    }
}

/// The `plumb_bob` D vector [k1, k2, t1, t2, k3] of the estimated radial distortion
/// [k1, k2] (no tangential terms, no k3). Its normalisation (fx = p5, centre (cx, cy))
/// is the one the calibration undistorts with.
pub(crate) fn plumb_bob_d([k1, k2]: [f64; 2]) -> Vec<f64> {
    vec![k1, k2, 0.0, 0.0, 0.0]
}

/// `sensor_msgs/CameraInfo` of one camera from p: K = [p5 0 cx; 0 p5 cy; 0 0 1] with
/// (cx, cy) = (p1, p2) on the left and (p3, p4) on the right; D = 0 (`plumb_bob`; the
/// sink puts the estimated distortion in with [`plumb_bob_d`]); R = I; P = [K | t] with t = 0 on the left and Tx = −p5·D' on
/// the right, D' = p7/p5 the equivalent baseline in **metres** (ROS convention), i.e.
/// Tx = −p7 / 1000.
pub(crate) fn camera_info(side: Side, p: &ParamVector, width: u32, height: u32, header: Header) -> CameraInfo {
    let f = p.p5();
    let (cx, cy, tx) = match side {
        Side::Left => (p.p1(), p.p2(), 0.0),
        Side::Right => (p.p3(), p.p4(), -p.p7() / 1000.0),
    };
    CameraInfo {
        header,
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [f, 0.0, cx, tx, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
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
        let mut writer = self.writer.take().ok_or_else(|| fail(&"writer already finished"))?;
        let json = summary.to_json();
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: "summary.json".into(),
                media_type: "application/json".into(),
                data: std::borrow::Cow::Borrowed(json.as_bytes()),
            })
            .map_err(|e| fail(&e))?;
        writer.finish().map_err(|e| fail(&e))?;
        writer.into_inner().flush().map_err(|e| fail(&e))
    }
}
