//! The ROS 2 messages of the MCAP form, as serde structs for CDR (`re_cdr`), and their
//! `ros2msg` definitions for MCAP schemas.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub(crate) struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch (or recording start); `None` out of range.
    pub fn from_ns(ns: i64) -> Option<Time> {
        let sec = i32::try_from(ns.div_euclid(1_000_000_000)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(1_000_000_000)).ok()?;
        Some(Time { sec, nanosec })
    }

    pub fn ns(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// A `uint8[]` written and read as one byte block rather than element by element.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Bytes(pub Vec<u8>);

impl Serialize for Bytes {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for Bytes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Bytes;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a byte sequence")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Bytes, E> {
                Ok(Bytes(v))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Bytes, A::Error> {
                let mut out = Vec::new();
                while let Some(b) = seq.next_element::<u8>()? {
                    out.push(b);
                }
                Ok(Bytes(out))
            }
        }
        d.deserialize_byte_buf(V)
    }
}

/// A `uint8[]` borrowed from the message, never copied by the decoding: the index pass
/// reads over it, a raw image copies it where it wants ([`ImageView::into_image`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct BorrowedBytes<'a>(pub &'a [u8]);

impl<'de: 'a, 'a> Deserialize<'de> for BorrowedBytes<'a> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = &'de [u8];
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a borrowed byte sequence")
            }
            fn visit_borrowed_bytes<E: serde::de::Error>(self, v: &'de [u8]) -> Result<&'de [u8], E> {
                Ok(v)
            }
        }
        d.deserialize_bytes(V).map(BorrowedBytes)
    }
}

/// [`CompressedImage`] with its data borrowed, not copied: decodes (and fails) exactly as
/// it does.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[allow(dead_code)]
pub(crate) struct CompressedHead<'a> {
    pub header: Header,
    pub format: String,
    #[serde(borrow)]
    pub data: BorrowedBytes<'a>,
}

/// [`Image`] with its pixels still in the message (borrowed, not copied): decodes (and
/// fails) exactly as `Image` does. The index pass reads its header and size; the fetch
/// reads the image with [`ImagePrefix`].
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
pub(crate) struct ImageView<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(borrow)]
    pub data: BorrowedBytes<'a>,
}

/// The fields of an [`Image`] before its pixels, and the pixels' length: decodes as
/// [`ImageView`] does up to there. A raw image is read with it into a buffer of the
/// caller's (a reused one: see `recording::pool`), from the message or straight from the
/// file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
pub(crate) struct ImagePrefix {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    /// The length of the byte sequence `data`.
    pub data_len: u32,
}

impl ImagePrefix {
    /// The head of the raw image message `data` (or of its first bytes), and where its
    /// pixels are in the message (not checked against `data`'s length).
    pub(crate) fn decode(data: &[u8]) -> Result<(Self, std::ops::Range<usize>), String> {
        let (head, from) = decode_prefix::<Self>(data)?;
        let to = from + head.data_len as usize;
        Ok((head, from..to))
    }

    /// The message as an [`Image`] with `data` as its pixels.
    pub(crate) fn into_image(self, data: Vec<u8>) -> Image {
        Image {
            header: self.header,
            height: self.height,
            width: self.width,
            encoding: self.encoding,
            is_bigendian: self.is_bigendian,
            step: self.step,
            data: Bytes(data),
        }
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: Bytes,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Bytes,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct PointStamped {
    pub header: Header,
    pub point: Point,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[allow(dead_code)]
pub(crate) struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped` (only its position is used).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3Stamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Vector3Stamped {
    pub header: Header,
    pub vector: Vector3,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo` (fixed-size arrays are CDR arrays: no length prefix).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct StringMsg {
    pub data: String,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`: the pose of the child frame in the parent frame,
/// metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id` (as a robot pose, only its translation is used).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `foxglove_msgs/msg/Point2`: image coordinates, pixels, origin at the top-left corner
/// of the top-left pixel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Point2 {
    pub x: f64,
    pub y: f64,
}

/// `foxglove_msgs/msg/Color` (RGBA in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

/// `foxglove_msgs/msg/CircleAnnotation`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct CircleAnnotation {
    pub timestamp: Time,
    pub position: Point2,
    pub diameter: f64,
    pub thickness: f64,
    pub fill_color: Color,
    pub outline_color: Color,
}

/// `PointsAnnotation.type` POINTS.
pub(crate) const POINTS_ANNOTATION_POINTS: u8 = 1;

/// `foxglove_msgs/msg/PointsAnnotation`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct PointsAnnotation {
    pub timestamp: Time,
    #[serde(rename = "type")]
    pub kind: u8,
    pub points: Vec<Point2>,
    pub outline_color: Color,
    pub outline_colors: Vec<Color>,
    pub fill_color: Color,
    pub thickness: f64,
}

/// `foxglove_msgs/msg/TextAnnotation`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct TextAnnotation {
    pub timestamp: Time,
    pub position: Point2,
    pub text: String,
    pub font_size: f64,
    pub text_color: Color,
    pub background_color: Color,
}

/// `foxglove_msgs/msg/ImageAnnotations`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub(crate) struct ImageAnnotations {
    pub circles: Vec<CircleAnnotation>,
    pub points: Vec<PointsAnnotation>,
    pub texts: Vec<TextAnnotation>,
}

/// Schema names and their `ros2msg` definitions (with dependencies, as ROS 2 bags
/// store them).
pub(crate) const IMAGE_NAME: &str = "sensor_msgs/msg/Image";
pub(crate) const COMPRESSED_NAME: &str = "sensor_msgs/msg/CompressedImage";
pub(crate) const POINT_STAMPED_NAME: &str = "geometry_msgs/msg/PointStamped";
pub(crate) const VECTOR3_STAMPED_NAME: &str = "geometry_msgs/msg/Vector3Stamped";
pub(crate) const CAMERA_INFO_NAME: &str = "sensor_msgs/msg/CameraInfo";
pub(crate) const STRING_NAME: &str = "std_msgs/msg/String";
pub(crate) const TF_MESSAGE_NAME: &str = "tf2_msgs/msg/TFMessage";
pub(crate) const IMAGE_ANNOTATIONS_NAME: &str = "foxglove_msgs/msg/ImageAnnotations";

const SEP: &str = "================================================================================\n";
const HEADER_DEF: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME_DEF: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

pub(crate) fn image_definition() -> String {
    format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}"
    )
}

pub(crate) fn compressed_definition() -> String {
    format!("std_msgs/Header header\nstring format\nuint8[] data\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}")
}

pub(crate) fn point_stamped_definition() -> String {
    format!(
        "std_msgs/Header header\ngeometry_msgs/Point point\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}{SEP}MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    )
}

pub(crate) fn vector3_stamped_definition() -> String {
    format!(
        "std_msgs/Header header\ngeometry_msgs/Vector3 vector\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}{SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    )
}

pub(crate) fn camera_info_definition() -> String {
    format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}{SEP}MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    )
}

pub(crate) fn tf_message_definition() -> String {
    format!(
        "geometry_msgs/TransformStamped[] transforms\n{SEP}MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n{SEP}{HEADER_DEF}{SEP}{TIME_DEF}{SEP}MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n{SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n{SEP}MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
    )
}

pub(crate) fn image_annotations_definition() -> String {
    const POINT2: &str = "MSG: foxglove_msgs/Point2\nfloat64 x\nfloat64 y\n";
    const COLOR: &str = "MSG: foxglove_msgs/Color\nfloat64 r\nfloat64 g\nfloat64 b\nfloat64 a\n";
    format!(
        "foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\nfoxglove_msgs/TextAnnotation[] texts\n\
         {SEP}MSG: foxglove_msgs/CircleAnnotation\nbuiltin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\nfloat64 thickness\nfoxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n\
         {SEP}{TIME_DEF}{SEP}{POINT2}{SEP}{COLOR}\
         {SEP}MSG: foxglove_msgs/PointsAnnotation\nbuiltin_interfaces/Time timestamp\nuint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\nuint8 LINE_LIST=4\nuint8 type\nfoxglove_msgs/Point2[] points\nfoxglove_msgs/Color outline_color\nfoxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\nfloat64 thickness\n\
         {SEP}MSG: foxglove_msgs/TextAnnotation\nbuiltin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\nfloat64 font_size\nfoxglove_msgs/Color text_color\nfoxglove_msgs/Color background_color\n"
    )
}

/// The `ros2msg` definition of a schema name known here.
pub(crate) fn definition(name: &str) -> Option<String> {
    Some(match name {
        IMAGE_NAME => image_definition(),
        COMPRESSED_NAME => compressed_definition(),
        POINT_STAMPED_NAME => point_stamped_definition(),
        VECTOR3_STAMPED_NAME => vector3_stamped_definition(),
        CAMERA_INFO_NAME => camera_info_definition(),
        STRING_NAME => "string data\n".to_string(),
        TF_MESSAGE_NAME => tf_message_definition(),
        IMAGE_ANNOTATIONS_NAME => image_annotations_definition(),
        _ => return None,
    })
}

/// CDR with its 4-byte encapsulation header (CDR_LE), as ROS 2 publishes it.
pub(crate) fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, String> {
    let body = re_cdr::to_vec::<T, re_cdr::LittleEndian>(msg).map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Encodes `msg`, whose last field is a byte sequence left empty, followed by `data` as
/// that sequence: the same bytes as [`encode`] with `data` in the field, written into one
/// buffer of the final size (an image's pixels are copied once, not three times).
pub(crate) fn encode_with_trailing_bytes<T: Serialize>(msg: &T, data: &[u8]) -> Result<Vec<u8>, String> {
    let body = re_cdr::to_vec::<T, re_cdr::LittleEndian>(msg).map_err(|e| e.to_string())?;
    // The empty sequence is the body's last 4 bytes: its length, 0.
    let Some(prefix) = body.len().checked_sub(4).filter(|&n| body[n..] == [0; 4]) else {
        return Err("the message does not end with an empty byte sequence".into());
    };
    let len = u32::try_from(data.len()).map_err(|_| format!("{} bytes do not fit a CDR sequence", data.len()))?;
    let mut out = Vec::with_capacity(4 + body.len() + data.len());
    out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    out.extend_from_slice(&body[..prefix]);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(data);
    Ok(out)
}

/// Decodes CDR with its encapsulation header (CDR_BE or CDR_LE; byte order from it).
pub(crate) fn decode<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<T, String> {
    decode_prefix(data).map(|(v, _)| v)
}

/// [`decode`], and the offset in `data` of the first byte after the value.
pub(crate) fn decode_prefix<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<(T, usize), String> {
    if data.len() < 4 {
        return Err("message shorter than the CDR header".into());
    }
    let body = &data[4..];
    let decoded = match (data[0], data[1]) {
        (0x00, 0x00) => re_cdr::from_bytes::<T, re_cdr::BigEndian>(body),
        (0x00, 0x01) => re_cdr::from_bytes::<T, re_cdr::LittleEndian>(body),
        (a, b) => return Err(format!("unsupported CDR encapsulation {a:#04x} {b:#04x}")),
    };
    decoded
        .map(|(v, used)| (v, 4 + used))
        .map_err(|e| format!("bad CDR: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The prefix decode finds the pixels where the whole message's decode finds them,
    /// for frame ids and encodings of every length modulo the CDR alignment, in both byte
    /// orders; a head longer than what was read is an error, not a guess.
    #[test]
    fn an_image_prefix_says_where_the_pixels_start_as_the_whole_message_does() {
        for id_len in 0..9 {
            for encoding in ["mono8", "rgb8", "bgr8", "16UC1", "rgba8x"] {
                let image = Image {
                    header: Header {
                        stamp: Time { sec: 5, nanosec: 9 },
                        frame_id: "f".repeat(id_len),
                    },
                    height: 2,
                    width: 3,
                    encoding: encoding.into(),
                    is_bigendian: 0,
                    step: 9,
                    data: Bytes((0..18u8).collect()),
                };
                let le = encode(&image).unwrap();
                let mut be = vec![0x00, 0x00, 0x00, 0x00];
                be.extend(re_cdr::to_vec::<Image, re_cdr::BigEndian>(&image).unwrap());
                for msg in [le, be] {
                    let view = decode::<ImageView>(&msg).unwrap();
                    let at = view.data.0.as_ptr() as usize - msg.as_ptr() as usize;
                    let (prefix, pixels) = ImagePrefix::decode(&msg[..at]).unwrap();
                    assert_eq!(pixels, at..msg.len(), "frame id of {id_len}, {encoding}");
                    assert_eq!(prefix.data_len as usize, view.data.0.len());
                    assert_eq!(prefix.into_image(view.data.0.to_vec()), image);
                    assert!(ImagePrefix::decode(&msg[..at - 1]).is_err(), "a cut head");
                }
            }
        }
    }

    #[test]
    fn trailing_bytes_encode_as_the_field_would() {
        let header = Header {
            stamp: Time { sec: 3, nanosec: 7 },
            frame_id: "left_camera_optical".into(),
        };
        let pixels: Vec<u8> = (0..=255u8).cycle().take(6 * 5 * 3 + 1).collect();
        let full = Image {
            header: header.clone(),
            height: 5,
            width: 6,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 18,
            data: Bytes(pixels.clone()),
        };
        let empty = Image {
            data: Bytes(Vec::new()),
            ..full.clone()
        };
        assert_eq!(
            encode_with_trailing_bytes(&empty, &pixels).unwrap(),
            encode(&full).unwrap()
        );
        let jpeg = CompressedImage {
            header,
            format: "jpeg".into(),
            data: Bytes(vec![9; 13]),
        };
        let hollow = CompressedImage {
            data: Bytes(Vec::new()),
            ..jpeg.clone()
        };
        assert_eq!(
            encode_with_trailing_bytes(&hollow, &[9; 13]).unwrap(),
            encode(&jpeg).unwrap()
        );
        // A message that does not end with an empty sequence is refused, not mangled.
        assert!(encode_with_trailing_bytes(&full, &pixels).is_err());
    }

    #[test]
    fn point_stamped_round_trips_and_has_ros_layout() {
        let msg = PointStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "a".into(),
            },
            point: Point { x: 1.0, y: 2.0, z: 3.0 },
        };
        let bytes = encode(&msg).unwrap();
        // header 4 + sec 4 + nanosec 4 + len 4 + "a\0" 2, pad to 8-aligned body offset 16, 3×8.
        assert_eq!(bytes.len(), 4 + 16 + 24);
        assert_eq!(decode::<PointStamped>(&bytes).unwrap(), msg);
        let img = Image {
            encoding: "rgb8".into(),
            data: Bytes(vec![1, 2, 3]),
            ..Default::default()
        };
        assert_eq!(decode::<Image>(&encode(&img).unwrap()).unwrap(), img);
    }
}
