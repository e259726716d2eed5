//! Writing the MCAP form of a recording.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use image::RgbImage;
use mcap::records::Metadata;
use nalgebra::Vector3;

use super::channels::{ChannelRegistry, ros2_schema};
use super::meta::meta_to_map;
use super::{METADATA_NAME, ROBOT_TOPIC, TRUTH_ATTACHMENT, image_topic};
use crate::recording::directory::{check_encoded, check_order};
use crate::recording::ros2::{self, Bytes, CompressedImage, Header, Image, Point, PointStamped, Time};
use crate::recording::{EncodedFrame, EncodedImage, RecordingError, RecordingMeta, Truth};
use crate::rig::Side;

/// Options of the [`McapWriter`].
#[derive(Debug, Clone, Copy)]
pub struct McapWriteOptions {
    /// Chunk size in bytes; `None` writes no chunks. Smaller chunks lose less of a file
    /// that is cut short (a cut chunk is lost whole). Default 1 MiB.
    pub chunk_size: Option<u64>,
    /// Chunk compression (default none: the frames are PNG/JPEG already).
    pub compression: Option<mcap::Compression>,
}

impl Default for McapWriteOptions {
    fn default() -> Self {
        McapWriteOptions {
            chunk_size: Some(1 << 20),
            compression: None,
        }
    }
}

/// Writes a recording in the MCAP form by the ROS 2 profile, frame by frame: schemas
/// `ros2msg`, messages `cdr`, `offered_qos_profiles` on every channel, log and publish
/// time = header stamp = t0 + `t_s`·1e9 ns, t0 the recording's `t0_unix_ns` or else the
/// fixed epoch ([`RecordingMeta::t0_ns`]). The metadata record is written first, so a
/// file cut short still has it.
pub struct McapWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: ChannelRegistry,
    last: Option<(u64, f64)>,
    frames: usize,
    /// Stamp of `t_s = 0`, ns since the Unix epoch.
    t0_ns: i64,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> RecordingError {
    RecordingError::write(path, e.to_string())
}

impl McapWriter {
    /// Creates the file (refusing one that exists) and writes the metadata record.
    pub fn create(path: &Path, meta: &RecordingMeta) -> Result<Self, RecordingError> {
        Self::create_with_options(path, meta, McapWriteOptions::default())
    }

    /// [`create`](Self::create) with options.
    pub fn create_with_options(
        path: &Path,
        meta: &RecordingMeta,
        options: McapWriteOptions,
    ) -> Result<Self, RecordingError> {
        meta.validate(path)?;
        let file = File::create_new(path).map_err(|e| RecordingError::io("cannot create", path, e))?;
        let opts = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(options.compression)
            .use_chunks(options.chunk_size.is_some())
            .chunk_size(options.chunk_size);
        let mut writer = opts.create(BufWriter::new(file)).map_err(|e| mcap_err(path, e))?;
        writer
            .write_metadata(&Metadata {
                name: METADATA_NAME.into(),
                metadata: meta_to_map(meta),
            })
            .map_err(|e| mcap_err(path, e))?;
        Ok(McapWriter {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: ChannelRegistry::default(),
            last: None,
            frames: 0,
            t0_ns: meta.t0_ns(),
        })
    }

    /// The number of frames written so far.
    pub fn frames_written(&self) -> usize {
        self.frames
    }

    fn write_msg(
        &mut self,
        topic: &str,
        schema: &'static str,
        stamp_ns: i64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let path = &self.path;
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| RecordingError::write(path, "writer already finished"))?;
        self.channels
            .write(writer, topic, schema, ros2_schema, stamp_ns.max(0) as u64, data)
            .map_err(|e| RecordingError::write(path, e.to_string()))
    }

    fn header(side: Option<Side>, stamp_ns: i64) -> Header {
        Header {
            stamp: Time::from_ns(stamp_ns).unwrap_or_default(),
            frame_id: match side {
                Some(Side::Left) => "stereo_left",
                Some(Side::Right) => "stereo_right",
                None => "robot_base",
            }
            .into(),
        }
    }

    fn begin_frame(&mut self, frame: u64, t_s: f64) -> Result<i64, RecordingError> {
        check_order(&self.path, self.last, frame, t_s)?;
        self.stamp_ns(t_s).ok_or_else(|| {
            RecordingError::write(
                &self.path,
                format!("frame {frame}: t_s {t_s} out of range for a ROS time"),
            )
        })
    }

    /// The stamp of `t_s`: t0 + round(t_s·1e9) ns, when it is a ROS time (0 to 2^31 s).
    fn stamp_ns(&self, t_s: f64) -> Option<i64> {
        let ns = self.t0_ns as f64 + (t_s * 1e9).round();
        (t_s.is_finite() && (0.0..=f64::from(i32::MAX) * 1e9).contains(&ns))
            .then(|| self.t0_ns.saturating_add((t_s * 1e9).round() as i64))
    }

    fn end_frame(
        &mut self,
        frame: u64,
        t_s: f64,
        stamp_ns: i64,
        robot_mm: Option<Vector3<f64>>,
    ) -> Result<(), RecordingError> {
        if let Some(p) = robot_mm {
            let m = p / 1000.0;
            let msg = PointStamped {
                header: Self::header(None, stamp_ns),
                point: Point { x: m.x, y: m.y, z: m.z },
            };
            let data = ros2::encode(&msg).map_err(|e| RecordingError::write(&self.path, e))?;
            self.write_msg(ROBOT_TOPIC, ros2::POINT_STAMPED_NAME, stamp_ns, &data)?;
        }
        self.last = Some((frame, t_s));
        self.frames += 1;
        Ok(())
    }

    fn write_side(&mut self, side: Side, stamp_ns: i64, image: &EncodedImage) -> Result<(), RecordingError> {
        let header = Self::header(Some(side), stamp_ns);
        let (topic, schema, data) = match image {
            EncodedImage::Compressed { format, bytes, .. } => {
                let msg = CompressedImage {
                    header,
                    format: format.ros_format().into(),
                    data: Bytes(Vec::new()),
                };
                let data = ros2::encode_with_trailing_bytes(&msg, bytes);
                (image_topic(side, true), ros2::COMPRESSED_NAME, data)
            }
            EncodedImage::Rgb8 {
                width, height, pixels, ..
            } => {
                let msg = Image {
                    header,
                    height: *height,
                    width: *width,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: width * 3,
                    data: Bytes(Vec::new()),
                };
                let data = ros2::encode_with_trailing_bytes(&msg, pixels);
                (image_topic(side, false), ros2::IMAGE_NAME, data)
            }
        };
        let data = data.map_err(|e| RecordingError::write(&self.path, e))?;
        self.write_msg(&topic, schema, stamp_ns, &data)
    }

    /// Writes one frame of encoded images (`ext` "png", "jpg" or "jpeg", matching the
    /// bytes) as `sensor_msgs/CompressedImage`, and the robot reading (in metres) as a
    /// `geometry_msgs/PointStamped`, all stamped `t_s`. `frame` only has to increase:
    /// MCAP frame numbers are the index in stamp order.
    pub fn write_frame(&mut self, f: &EncodedFrame<'_>) -> Result<(), RecordingError> {
        let lf = check_encoded(&self.path, Side::Left, f.left, f.left_ext)?;
        let rf = check_encoded(&self.path, Side::Right, f.right, f.right_ext)?;
        let l = EncodedImage::Compressed {
            format: lf,
            bytes: f.left.to_vec(),
            source: String::new(),
        };
        let r = EncodedImage::Compressed {
            format: rf,
            bytes: f.right.to_vec(),
            source: String::new(),
        };
        self.write_encoded(f.frame, f.t_s, f.robot_mm, &l, &r)
    }

    /// Writes one frame of decoded images as raw `sensor_msgs/Image` rgb8.
    pub fn write_frame_rgb(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<(), RecordingError> {
        self.write_encoded(frame, t_s, robot_mm, &rgb8(left), &rgb8(right))
    }

    /// Writes one frame as read from another recording: compressed images as
    /// `CompressedImage`, raw ones as `Image` rgb8.
    pub fn write_encoded(
        &mut self,
        frame: u64,
        t_s: f64,
        robot_mm: Option<Vector3<f64>>,
        left: &EncodedImage,
        right: &EncodedImage,
    ) -> Result<(), RecordingError> {
        let stamp = self.begin_frame(frame, t_s)?;
        self.write_side(Side::Left, stamp, left)?;
        self.write_side(Side::Right, stamp, right)?;
        self.end_frame(frame, t_s, stamp, robot_mm)
    }

    /// Writes one image of one side alone, as raw `sensor_msgs/Image` rgb8 stamped `t_s`,
    /// for streams whose sides come separately: the reader pairs left and right by stamp,
    /// whatever the order of the messages in the file.
    pub fn write_image_rgb(&mut self, side: Side, t_s: f64, img: &RgbImage) -> Result<(), RecordingError> {
        let stamp = self.stamp_ns(t_s).ok_or_else(|| {
            RecordingError::write(
                &self.path,
                format!("{} image: t_s {t_s} out of range for a ROS time", side.name()),
            )
        })?;
        self.write_side(side, stamp, &rgb8(img))
    }

    /// Writes a single raw image message (tests: odd encodings, unpaired frames).
    #[cfg(test)]
    pub(crate) fn write_raw_message(&mut self, side: Side, t_s: f64, img: &Image) -> Result<(), RecordingError> {
        let stamp = self.t0_ns + (t_s * 1e9).round() as i64;
        let mut img = img.clone();
        img.header = Self::header(Some(side), stamp);
        let data = ros2::encode(&img).map_err(|e| RecordingError::write(&self.path, e))?;
        self.write_msg(&image_topic(side, false), ros2::IMAGE_NAME, stamp, &data)
    }

    /// Attaches `truth.json` when given, writes the summary and closes the file.
    pub fn finish(mut self, truth: Option<&Truth>) -> Result<PathBuf, RecordingError> {
        let path = self.path.clone();
        let mut writer = self
            .writer
            .take()
            .ok_or_else(|| RecordingError::write(&path, "writer already finished"))?;
        if let Some(truth) = truth {
            let json = truth.to_json();
            writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name: TRUTH_ATTACHMENT.into(),
                    media_type: "application/json".into(),
                    data: std::borrow::Cow::Borrowed(json.as_bytes()),
                })
                .map_err(|e| mcap_err(&path, e))?;
        }
        writer.finish().map_err(|e| mcap_err(&path, e))?;
        writer
            .into_inner()
            .flush()
            .map_err(|e| RecordingError::io("cannot write", &path, e))?;
        Ok(path)
    }
}

/// A decoded image as the raw rgb8 message content.
fn rgb8(img: &RgbImage) -> EncodedImage {
    EncodedImage::Rgb8 {
        width: img.width(),
        height: img.height(),
        pixels: img.as_raw().clone(),
        source: String::new(),
    }
}
