//! The live messages: key expressions and their ROS 2 types, encoded and decoded with the
//! project's CDR code (`recording::ros2`, 4-byte encapsulation header, CDR_LE).
//!
//! A key expression is the ROS 2 topic without its leading slash (how
//! zenoh-bridge-ros2dds maps topics). Positions on the wire are in metres, robot base frame;
//! inside the program in mm.

use nalgebra::Vector3;
use serde::Serialize;

use crate::codec::{EncodedImage, FrameIssue};
use crate::logging::ROBOT_FRAME;
use crate::recording::ros2::{
    self, Header, Point, PointStamped, Pose, PoseStamped, Quaternion, StringMsg, Time, Vector3Stamped,
};
use crate::rig::Side;

/// Default key of the left images (`sensor_msgs/msg/CompressedImage`).
pub const LEFT_KEY: &str = "stereo/left/image_raw/compressed";
/// Default key of the right images.
pub const RIGHT_KEY: &str = "stereo/right/image_raw/compressed";
/// Default key of the robot's end-effector pose (`geometry_msgs/msg/PoseStamped`).
pub const ROBOT_KEY: &str = "arm/tool_pose";
/// The next end-effector position (`geometry_msgs/msg/PointStamped`, robot base, m).
pub const TARGET_KEY: &str = "stereoservo/command/target";
/// The increment (`geometry_msgs/msg/Vector3Stamped`, robot base, m).
pub const INCREMENT_KEY: &str = "stereoservo/command/increment";
/// The status (`std_msgs/msg/String` holding one JSON object, [`Status`]).
pub const STATUS_KEY: &str = "stereoservo/status";

/// A ROS 2 topic name (`/stereo/left/...`) or key expression as a key expression (the
/// leading slashes dropped).
pub fn key_of_topic(topic: &str) -> String {
    topic.trim_start_matches('/').to_string()
}

/// Whether images on `key` are `CompressedImage` (the image_transport convention: the
/// key ends in `/compressed`) rather than `Image`.
pub fn is_compressed_key(key: &str) -> bool {
    key.ends_with("/compressed")
}

/// Which message type the robot's pose comes as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMsgType {
    /// `geometry_msgs/msg/PoseStamped` (only the position is used).
    Pose,
    /// `geometry_msgs/msg/PointStamped`.
    Point,
}

/// The wall clock, ns since the Unix epoch (the stamp of live messages).
pub fn wall_clock_ns() -> i64 {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH);
    now.map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

fn header(stamp_ns: i64, frame_id: &str) -> Header {
    Header {
        stamp: Time::from_ns(stamp_ns).unwrap_or_default(),
        frame_id: frame_id.to_string(),
    }
}

/// Encoding failed (a value CDR cannot hold).
#[derive(Debug, thiserror::Error)]
#[error("cannot encode {what}: {why}")]
pub struct EncodeError {
    /// Which message.
    pub what: &'static str,
    /// Why.
    pub why: String,
}

fn encode<T: Serialize>(what: &'static str, msg: &T) -> Result<Vec<u8>, EncodeError> {
    ros2::encode(msg).map_err(|why| EncodeError { what, why })
}

/// A robot reading: its header stamp and the position, robot base frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotReading {
    /// Header stamp, ns.
    pub stamp_ns: i64,
    /// Position, robot base frame, mm.
    pub position_robot_mm: Vector3<f64>,
}

/// Decodes a robot pose message (metres → mm, as the bag reader does); a non-finite
/// position is an error.
pub fn decode_robot(kind: RobotMsgType, data: &[u8]) -> Result<RobotReading, String> {
    let (stamp_ns, p) = match kind {
        RobotMsgType::Pose => {
            let m = ros2::decode::<PoseStamped>(data)?;
            (m.header.stamp.ns(), m.pose.position)
        }
        RobotMsgType::Point => {
            let m = ros2::decode::<PointStamped>(data)?;
            (m.header.stamp.ns(), m.point)
        }
    };
    let position_robot_mm = Vector3::new(p.x, p.y, p.z) * 1000.0;
    if !position_robot_mm.iter().all(|v| v.is_finite()) {
        return Err("position is not finite".into());
    }
    Ok(RobotReading {
        stamp_ns,
        position_robot_mm,
    })
}

/// Encodes a robot reading (mm → metres) as `kind`, frame `robot_base`.
pub fn encode_robot(kind: RobotMsgType, reading: &RobotReading) -> Result<Vec<u8>, EncodeError> {
    let m = reading.position_robot_mm / 1000.0;
    let point = Point { x: m.x, y: m.y, z: m.z };
    let header = header(reading.stamp_ns, ROBOT_FRAME);
    match kind {
        RobotMsgType::Pose => encode(
            "PoseStamped",
            &PoseStamped {
                header,
                pose: Pose {
                    position: point,
                    orientation: Quaternion {
                        w: 1.0,
                        ..Quaternion::default()
                    },
                },
            },
        ),
        RobotMsgType::Point => encode("PointStamped", &PointStamped { header, point }),
    }
}

/// Decodes an image message of `key` (compressed or raw by the key's name).
pub fn decode_image(side: Side, key: &str, data: &[u8]) -> Result<(i64, EncodedImage), FrameIssue> {
    crate::recording::mcap::decode_image_message(side, key, is_compressed_key(key), data)
}

/// Encodes a PNG/JPEG image as `sensor_msgs/msg/CompressedImage` (`format` "png" or "jpeg").
pub fn encode_compressed_image(
    stamp_ns: i64,
    frame_id: &str,
    format: &str,
    bytes: &[u8],
) -> Result<Vec<u8>, EncodeError> {
    let msg = ros2::CompressedImage {
        header: header(stamp_ns, frame_id),
        format: format.to_string(),
        data: ros2::Bytes(Vec::new()),
    };
    encode_image("CompressedImage", &msg, bytes)
}

/// An image message whose `data` (empty in `msg`) is `data`, copied once.
fn encode_image<T: Serialize>(what: &'static str, msg: &T, data: &[u8]) -> Result<Vec<u8>, EncodeError> {
    ros2::encode_with_trailing_bytes(msg, data).map_err(|why| EncodeError { what, why })
}

/// Encodes RGB pixels as `sensor_msgs/msg/Image` (rgb8, rows packed).
pub fn encode_raw_image(stamp_ns: i64, frame_id: &str, image: &image::RgbImage) -> Result<Vec<u8>, EncodeError> {
    let msg = ros2::Image {
        header: header(stamp_ns, frame_id),
        height: image.height(),
        width: image.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: image.width() * 3,
        data: ros2::Bytes(Vec::new()),
    };
    encode_image("Image", &msg, image.as_raw())
}

/// Encodes the target: the next end-effector position, robot base frame (mm → m).
pub fn encode_target(stamp_ns: i64, target_robot_mm: &Vector3<f64>) -> Result<Vec<u8>, EncodeError> {
    let m = target_robot_mm / 1000.0;
    let msg = PointStamped {
        header: header(stamp_ns, ROBOT_FRAME),
        point: Point { x: m.x, y: m.y, z: m.z },
    };
    encode("PointStamped", &msg)
}

/// Decodes a target (m → mm): its stamp and position.
pub fn decode_target(data: &[u8]) -> Result<(i64, Vector3<f64>), String> {
    let m = ros2::decode::<PointStamped>(data)?;
    Ok((
        m.header.stamp.ns(),
        Vector3::new(m.point.x, m.point.y, m.point.z) * 1000.0,
    ))
}

/// Encodes the increment, robot base frame (mm → m).
pub fn encode_increment(stamp_ns: i64, increment_robot_mm: &Vector3<f64>) -> Result<Vec<u8>, EncodeError> {
    let m = increment_robot_mm / 1000.0;
    let msg = Vector3Stamped {
        header: header(stamp_ns, ROBOT_FRAME),
        vector: ros2::Vector3 { x: m.x, y: m.y, z: m.z },
    };
    encode("Vector3Stamped", &msg)
}

/// Decodes an increment (m → mm): its stamp and vector.
pub fn decode_increment(data: &[u8]) -> Result<(i64, Vector3<f64>), String> {
    let m = ros2::decode::<Vector3Stamped>(data)?;
    Ok((
        m.header.stamp.ns(),
        Vector3::new(m.vector.x, m.vector.y, m.vector.z) * 1000.0,
    ))
}

/// The status published with every decision (the data of a `std_msgs/msg/String`, one
/// JSON object).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Status {
    /// The frame the decision was made at (null for a watchdog hold).
    pub frame: Option<u64>,
    /// The stamp of that frame (a watchdog hold: the time it was made), ns.
    pub stamp_ns: i64,
    /// `ibvs`, `pbvs` or `hold`.
    pub mode: String,
    /// Whether the calibration in force is valid.
    pub calibration_valid: bool,
    /// Whether the controller has declared arrival.
    pub arrived: bool,
    /// Whether this decision moves the robot (a non-zero increment).
    pub moving: bool,
    /// Why it does not move, or null.
    pub reason: Option<String>,
}

/// Encodes a status.
pub fn encode_status(status: &Status) -> Result<Vec<u8>, EncodeError> {
    let data = serde_json::to_string(status).map_err(|e| EncodeError {
        what: "status",
        why: e.to_string(),
    })?;
    encode("String", &StringMsg { data })
}

/// Decodes a status.
pub fn decode_status(data: &[u8]) -> Result<Status, String> {
    let m = ros2::decode::<StringMsg>(data)?;
    serde_json::from_str(&m.data).map_err(|e| format!("status is not the expected JSON: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_bridge_and_image_transport_conventions() {
        assert_eq!(key_of_topic("/stereo/left/image_raw/compressed"), LEFT_KEY);
        assert!(is_compressed_key(LEFT_KEY) && is_compressed_key(RIGHT_KEY));
        assert!(!is_compressed_key("stereo/left/image_raw"));
    }

    #[test]
    fn payloads_start_with_the_cdr_le_header_and_round_trip() {
        let reading = RobotReading {
            stamp_ns: 1_700_000_000_123_456_789,
            position_robot_mm: Vector3::new(412.5, -20.25, 300.0),
        };
        for kind in [RobotMsgType::Pose, RobotMsgType::Point] {
            let bytes = encode_robot(kind, &reading).unwrap();
            assert_eq!(bytes[..4], [0, 1, 0, 0]);
            let back = decode_robot(kind, &bytes).unwrap();
            assert_eq!(back.stamp_ns, reading.stamp_ns);
            // m → mm: one rounding of a division and a multiplication each way.
            assert!((back.position_robot_mm - reading.position_robot_mm).norm() < 1e-9);
        }
        let u = Vector3::new(1.5, -2.0, 0.25);
        let (s, back) = decode_increment(&encode_increment(42, &u).unwrap()).unwrap();
        assert_eq!(s, 42);
        assert!((back - u).norm() < 1e-12);
        let status = Status {
            frame: None,
            stamp_ns: 7,
            mode: "hold".into(),
            calibration_valid: false,
            arrived: false,
            moving: false,
            reason: Some("no frame for 200 ms".into()),
        };
        assert_eq!(decode_status(&encode_status(&status).unwrap()).unwrap(), status);
    }

    #[test]
    fn a_bad_payload_is_an_error_not_a_panic() {
        assert!(decode_robot(RobotMsgType::Pose, &[0, 1]).is_err());
        assert!(decode_status(&[0, 1, 0, 0, 9]).is_err());
        assert!(decode_image(Side::Left, LEFT_KEY, &[7; 3]).is_err());
    }
}
