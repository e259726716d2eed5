//! Stereo recordings: reading and writing the two forms of the data contract
//! `spec/recording-format.md` (a directory of PNG/JPEG frames with `frames.csv`, or one
//! MCAP file of ROS 2 messages), and converting one into the other.
//!
//! [`open_recording`] opens either form and gives a [`Recording`], an iterator of
//! [`RecordingEvent`]s in frame order. Each frame is a [`RawPair`] of still-encoded
//! images; [`decode_image`] decodes one (the pipeline does that in a worker stage).
//! A bad frame (missing or unsafe file, no partner image, …) is reported in the pair as a
//! [`FrameIssue`], never as an error; only a recording that cannot be read at all (bad
//! `recording.json`, malformed `frames.csv`, not an MCAP file) is a [`RecordingError`].
//!
//! Choices where the spec is silent:
//! - `recording.json`: `image_width`/`image_height` are required; `fps` defaults to 25,
//!   `rig_from_robot` to identity (it must be a rotation to 1e-3), `markers` to red
//!   end-effector / yellow target. Unknown fields are ignored.
//! - `frames.csv`: the header must be exactly the spec's; cells are trimmed; `t_s` must not
//!   go back; a non-empty robot cell that is not a number is an error, an empty one makes
//!   that frame's `robot_mm` `None`. An empty image path is a frame issue.
//! - Image size: checked in [`decode_image`] from the header (limit 8192×8192 and the
//!   recording's size, so left and right match); directory image files over 256 MiB are
//!   refused unread.
//! - MCAP reading loads the whole file and pairs at open (memory ≈ 2× the file). Frames
//!   are numbered by index in stamp order, so frame numbers with gaps and a first `t_s` ≠ 0
//!   are not kept through directory → MCAP → directory. An unpaired image becomes a frame
//!   with the other side's issue. Messages whose CDR does not decode keep their frame (at
//!   log time) with an issue; a robot message that does not decode is a
//!   [`RecordingEvent::Note`]. A file without a data-end record is reported truncated.
//! - MCAP writing: metadata record first (a cut file keeps it), 1 MiB chunks, no
//!   compression, ROS 2 profile; truth as the attachment `truth.json`; stamps are `t_s`
//!   from 0 (not wall-clock time); frame ids `stereo_left`, `stereo_right`, `robot_base`.
//! - Writers refuse to overwrite an existing recording / file.
//! - [`convert`] leaves out frames with an unreadable side (listed in the report); raw
//!   MCAP images become PNG files.

mod directory;
pub(crate) mod mcap;
pub(crate) mod ros2;
mod truth;

use std::fmt;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{ImageFormat, ImageReader, RgbImage};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

pub use directory::{DirectoryWriter, read_frames_csv};
pub use mcap::{METADATA_NAME, McapWriteOptions, McapWriter, ROBOT_TOPIC, TRUTH_ATTACHMENT};
pub use truth::{Truth, TruthFrame, TruthPixels, TruthRig};

/// The `format` value of version 1 of the recording format.
pub const FORMAT_V1: &str = "stereo-recording/1";

/// The frame rate of a recording that does not say (PAL video, 25 Hz), and of the
/// simulators' frames.
pub const FRAME_RATE_HZ: f64 = 25.0;

/// An error that makes a recording unreadable (or unwritable). Its message is one line
/// naming the file and, where it applies, the line.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be read, written or created.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// What was being done ("cannot read", …).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file's content is not valid (bad JSON, wrong format string, bad MCAP, …).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A line of `frames.csv` is malformed.
    #[error("{} line {line}: {message}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header is line 1).
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// A writer was used wrongly (frame numbers not increasing, unknown extension, …).
    #[error("{}: {message}", path.display())]
    Write {
        /// The output.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl RecordingError {
    pub(crate) fn io(what: &'static str, path: &Path, source: std::io::Error) -> Self {
        RecordingError::Io {
            what,
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> Self {
        RecordingError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    pub(crate) fn write(path: &Path, message: impl Into<String>) -> Self {
        RecordingError::Write {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// Which colour marks which point.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Markers {
    /// Colour of the end-effector mark Q (e.g. "red").
    pub end_effector: String,
    /// Colour of the target P (e.g. "yellow").
    pub target: String,
}

impl Default for Markers {
    /// The paper's set-up: a red end-effector mark and a yellow target ball.
    fn default() -> Self {
        Markers {
            end_effector: "red".into(),
            target: "yellow".into(),
        }
    }
}

/// The metadata of a recording (`recording.json`, or the MCAP `stereo-recording`
/// metadata record).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMeta {
    /// Frame rate, Hz (default 25, PAL).
    pub fps: f64,
    /// Image width, pixels; every frame must have it.
    pub image_width: u32,
    /// Image height, pixels; every frame must have it.
    pub image_height: u32,
    /// Hand-eye rotation: v_rig = R · v_robot (identity when absent).
    pub rig_from_robot: Matrix3<f64>,
    /// Marker colours.
    pub markers: Markers,
}

impl RecordingMeta {
    /// Metadata with the defaults (25 Hz, identity hand-eye rotation, red/yellow markers).
    pub fn new(image_width: u32, image_height: u32) -> Self {
        RecordingMeta {
            fps: FRAME_RATE_HZ,
            image_width,
            image_height,
            rig_from_robot: Matrix3::identity(),
            markers: Markers::default(),
        }
    }

    /// Checks the values: positive finite fps, non-zero size, `rig_from_robot` a
    /// rotation (orthonormal with determinant +1, to 1e-3). `path` names the source.
    pub fn validate(&self, path: &Path) -> Result<(), RecordingError> {
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(RecordingError::invalid(
                path,
                format!("fps must be a positive number, not {}", self.fps),
            ));
        }
        if self.image_width == 0 || self.image_height == 0 {
            return Err(RecordingError::invalid(
                path,
                "image_width and image_height must be positive",
            ));
        }
        let r = &self.rig_from_robot;
        let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
        if !r.iter().all(|x| x.is_finite()) || ortho > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
            return Err(RecordingError::invalid(
                path,
                "rig_from_robot is not a rotation matrix (orthonormal, determinant +1)",
            ));
        }
        Ok(())
    }

    /// Parses `recording.json` text; `path` names the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, RecordingError> {
        let raw: RawMetaJson = serde_json::from_str(text).map_err(|e| RecordingError::invalid(path, e.to_string()))?;
        if raw.format != FORMAT_V1 {
            return Err(RecordingError::invalid(
                path,
                format!("format is \"{}\", expected \"{FORMAT_V1}\"", raw.format),
            ));
        }
        let meta = RecordingMeta {
            fps: raw.fps.unwrap_or(FRAME_RATE_HZ),
            image_width: raw.image_width,
            image_height: raw.image_height,
            rig_from_robot: raw
                .rig_from_robot
                .map(|m| Matrix3::from_fn(|i, j| m[i][j]))
                .unwrap_or_else(Matrix3::identity),
            markers: raw.markers.unwrap_or_default(),
        };
        meta.validate(path)?;
        Ok(meta)
    }

    /// The `recording.json` text.
    pub fn to_json(&self) -> String {
        let r = &self.rig_from_robot;
        let raw = RawMetaJson {
            format: FORMAT_V1.into(),
            fps: Some(self.fps),
            image_width: self.image_width,
            image_height: self.image_height,
            rig_from_robot: Some(std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]))),
            markers: Some(self.markers.clone()),
        };
        // Plain numbers and strings always serialise.
        serde_json::to_string_pretty(&raw).unwrap_or_default()
    }
}

#[derive(Serialize, Deserialize)]
struct RawMetaJson {
    format: String,
    #[serde(default)]
    fps: Option<f64>,
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    rig_from_robot: Option<[[f64; 3]; 3]>,
    #[serde(default)]
    markers: Option<Markers>,
}

/// An image path as written in `frames.csv`, relative to the recording directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageRef(pub String);

impl fmt::Display for ImageRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// One row of `frames.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// Frame number (strictly increasing).
    pub frame: u64,
    /// Seconds since the start of the recording.
    pub t_s: f64,
    /// End-effector position, robot base frame, mm; `None` when any cell is empty.
    pub robot_mm: Option<Vector3<f64>>,
    /// Left image path.
    pub left: ImageRef,
    /// Right image path.
    pub right: ImageRef,
}

/// Why one image (or one frame) cannot be used: a short human reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameIssue(pub String);

impl FrameIssue {
    /// An issue from its text.
    pub fn new(reason: impl Into<String>) -> Self {
        FrameIssue(reason.into())
    }
}

impl fmt::Display for FrameIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FrameIssue {}

/// The compressed formats a frame may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompressedFormat {
    /// PNG.
    Png,
    /// JPEG.
    Jpeg,
}

impl CompressedFormat {
    /// The file extension written for it ("png", "jpg").
    pub fn extension(self) -> &'static str {
        match self {
            CompressedFormat::Png => "png",
            CompressedFormat::Jpeg => "jpg",
        }
    }

    /// The `sensor_msgs/CompressedImage` format string ("png", "jpeg").
    pub fn ros_format(self) -> &'static str {
        match self {
            CompressedFormat::Png => "png",
            CompressedFormat::Jpeg => "jpeg",
        }
    }

    /// From a file extension (case-insensitive: png, jpg, jpeg).
    pub fn from_extension(ext: &str) -> Option<Self> {
        match ext.to_ascii_lowercase().as_str() {
            "png" => Some(CompressedFormat::Png),
            "jpg" | "jpeg" => Some(CompressedFormat::Jpeg),
            _ => None,
        }
    }

    /// From the leading bytes of the data (magic numbers).
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        match image::guess_format(bytes).ok()? {
            ImageFormat::Png => Some(CompressedFormat::Png),
            ImageFormat::Jpeg => Some(CompressedFormat::Jpeg),
            _ => None,
        }
    }

    fn image_format(self) -> ImageFormat {
        match self {
            CompressedFormat::Png => ImageFormat::Png,
            CompressedFormat::Jpeg => ImageFormat::Jpeg,
        }
    }
}

/// One image as read from the recording, not yet decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum EncodedImage {
    /// PNG or JPEG bytes (a file, or a `sensor_msgs/CompressedImage`).
    Compressed {
        /// The format, from the data's magic bytes.
        format: CompressedFormat,
        /// The encoded bytes.
        bytes: Vec<u8>,
        /// Where it came from, for messages (e.g. "left image left/000003.png").
        source: String,
    },
    /// Raw 8-bit RGB pixels, rows packed (a `sensor_msgs/Image`, bgr8 already swapped).
    Rgb8 {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// width·height·3 bytes, row-major, R G B.
        pixels: Vec<u8>,
        /// Where it came from, for messages.
        source: String,
    },
}

impl EncodedImage {
    /// Where the image came from (e.g. "left image left/000003.png").
    pub fn source(&self) -> &str {
        match self {
            EncodedImage::Compressed { source, .. } | EncodedImage::Rgb8 { source, .. } => source,
        }
    }
}

/// Limits checked before an image is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest accepted width, pixels.
    pub max_width: u32,
    /// Largest accepted height, pixels.
    pub max_height: u32,
    /// The size every frame must have (`recording.json`'s image_width × image_height).
    pub expected: Option<(u32, u32)>,
    /// Largest image file read from a directory recording, bytes.
    pub max_file_bytes: u64,
}

impl Default for Limits {
    /// 8192×8192, no expected size, 256 MiB files.
    fn default() -> Self {
        Limits {
            max_width: 8192,
            max_height: 8192,
            expected: None,
            max_file_bytes: 256 << 20,
        }
    }
}

impl Limits {
    /// The default limits, expecting the recording's image size.
    pub fn for_meta(meta: &RecordingMeta) -> Self {
        Limits {
            expected: Some((meta.image_width, meta.image_height)),
            ..Limits::default()
        }
    }

    fn check(&self, source: &str, w: u32, h: u32) -> Result<(), FrameIssue> {
        if w > self.max_width || h > self.max_height {
            return Err(FrameIssue(format!(
                "{source}: image {w}×{h} exceeds limit {}×{}",
                self.max_width, self.max_height
            )));
        }
        if let Some((ew, eh)) = self.expected
            && (w, h) != (ew, eh)
        {
            return Err(FrameIssue(format!(
                "{source}: image is {w}×{h}, recording says {ew}×{eh}"
            )));
        }
        Ok(())
    }
}

/// Decodes one image to 8-bit RGB. The size is checked against `limits` from the
/// header before any pixel is decompressed; anything wrong is a [`FrameIssue`].
pub fn decode_image(image: &EncodedImage, limits: &Limits) -> Result<RgbImage, FrameIssue> {
    match image {
        EncodedImage::Rgb8 {
            width,
            height,
            pixels,
            source,
        } => {
            limits.check(source, *width, *height)?;
            RgbImage::from_raw(*width, *height, pixels.clone()).ok_or_else(|| {
                FrameIssue(format!(
                    "{source}: {} bytes of pixels do not fill {width}×{height} rgb8",
                    pixels.len()
                ))
            })
        }
        EncodedImage::Compressed { format, bytes, source } => {
            let corrupt = |e: image::ImageError| FrameIssue(format!("{source}: truncated or corrupt: {e}"));
            let (w, h) = ImageReader::with_format(Cursor::new(bytes), format.image_format())
                .into_dimensions()
                .map_err(corrupt)?;
            limits.check(source, w, h)?;
            let mut reader = ImageReader::with_format(Cursor::new(bytes), format.image_format());
            let mut lim = image::Limits::default();
            lim.max_image_width = Some(limits.max_width);
            lim.max_image_height = Some(limits.max_height);
            lim.max_alloc = Some(u64::from(limits.max_width) * u64::from(limits.max_height) * 8);
            reader.limits(lim);
            Ok(reader.decode().map_err(corrupt)?.into_rgb8())
        }
    }
}

/// One frame to write: both images encoded (`*_ext` "png", "jpg" or "jpeg", matching
/// the bytes) and the robot reading.
#[derive(Debug, Clone, Copy)]
pub struct EncodedFrame<'a> {
    /// Frame number; must increase from frame to frame.
    pub frame: u64,
    /// Seconds since the start; must not go back.
    pub t_s: f64,
    /// End-effector position reported by the robot, robot base frame, mm.
    pub robot_mm: Option<Vector3<f64>>,
    /// Left image, encoded.
    pub left: &'a [u8],
    /// Its file extension.
    pub left_ext: &'a str,
    /// Right image, encoded.
    pub right: &'a [u8],
    /// Its file extension.
    pub right_ext: &'a str,
}

/// A writer of recordings, either form: [`DirectoryWriter`] or [`McapWriter`].
pub trait FrameWriter: Send {
    /// Writes one frame of encoded images and the robot reading.
    fn write_encoded_frame(&mut self, frame: &EncodedFrame<'_>) -> Result<(), RecordingError>;

    /// Finishes the recording (with `truth.json` when given) and returns its path.
    fn finish_boxed(self: Box<Self>, truth: Option<&Truth>) -> Result<PathBuf, RecordingError>;
}

macro_rules! impl_frame_writer {
    ($t:ty) => {
        impl FrameWriter for $t {
            fn write_encoded_frame(&mut self, frame: &EncodedFrame<'_>) -> Result<(), RecordingError> {
                self.write_frame(frame)
            }

            fn finish_boxed(self: Box<Self>, truth: Option<&Truth>) -> Result<PathBuf, RecordingError> {
                (*self).finish(truth)
            }
        }
    };
}
impl_frame_writer!(DirectoryWriter);
impl_frame_writer!(McapWriter);

/// Creates a writer for `path`: an `.mcap` path gives the MCAP form, anything else a
/// folder in the directory form.
pub fn create_writer(path: &Path, meta: &RecordingMeta) -> Result<Box<dyn FrameWriter>, RecordingError> {
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap")) {
        Ok(Box::new(McapWriter::create(path, meta)?))
    } else {
        Ok(Box::new(DirectoryWriter::create(path, meta)?))
    }
}

/// One stereo frame as read, images still encoded.
#[derive(Debug, Clone, PartialEq)]
pub struct RawPair {
    /// Frame number (frames.csv's; in MCAP the index in stamp order, from 0).
    pub frame: u64,
    /// Seconds since the start of the recording.
    pub t_s: f64,
    /// End-effector position reported by the controller, robot base frame, mm.
    pub robot_mm: Option<Vector3<f64>>,
    /// The left image, or why there is none.
    pub left: Result<EncodedImage, FrameIssue>,
    /// The right image, or why there is none.
    pub right: Result<EncodedImage, FrameIssue>,
}

/// What a [`Recording`] yields.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordingEvent {
    /// The next frame.
    Frame(RawPair),
    /// Something not tied to one frame was unreadable and left out (e.g. an MCAP message
    /// whose CDR did not decode); reading goes on.
    Note(String),
    /// The file ends early (a cut MCAP): everything before the cut has been yielded;
    /// this says where it was cut. Always the last event.
    Truncated(String),
}

/// Which form a recording has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingForm {
    /// A directory with recording.json and frames.csv.
    Directory,
    /// One MCAP file.
    Mcap,
}

/// A source of stereo frames the pipeline iterates.
pub trait RecordingSource: Iterator<Item = RecordingEvent> + Send {
    /// The recording's metadata.
    fn meta(&self) -> &RecordingMeta;
    /// The ground truth, when the recording is synthetic.
    fn truth(&self) -> Option<&Truth>;
    /// The number of frames, when known in advance.
    fn frame_count(&self) -> Option<usize>;
}

enum Inner {
    Dir(directory::DirFrames),
    Mcap(mcap::McapFrames),
}

/// An opened recording: its metadata, and an iterator of its frames in order.
pub struct Recording {
    path: PathBuf,
    form: RecordingForm,
    meta: RecordingMeta,
    truth: Option<Truth>,
    inner: Inner,
}

impl Recording {
    /// The path it was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Directory or MCAP.
    pub fn form(&self) -> RecordingForm {
        self.form
    }

    /// The default decoding limits for this recording (expects its image size).
    pub fn limits(&self) -> Limits {
        Limits::for_meta(&self.meta)
    }
}

impl Iterator for Recording {
    type Item = RecordingEvent;

    fn next(&mut self) -> Option<RecordingEvent> {
        match &mut self.inner {
            Inner::Dir(d) => d.next(),
            Inner::Mcap(m) => m.next(),
        }
    }
}

impl RecordingSource for Recording {
    fn meta(&self) -> &RecordingMeta {
        &self.meta
    }

    fn truth(&self) -> Option<&Truth> {
        self.truth.as_ref()
    }

    fn frame_count(&self) -> Option<usize> {
        Some(match &self.inner {
            Inner::Dir(d) => d.len(),
            Inner::Mcap(m) => m.len(),
        })
    }
}

/// Opens a recording: a directory is the directory form, a `.mcap` file the MCAP form.
pub fn open_recording(path: &Path) -> Result<Recording, RecordingError> {
    let md = std::fs::metadata(path).map_err(|e| RecordingError::io("cannot open", path, e))?;
    if md.is_dir() {
        let (meta, truth, frames) = directory::open(path)?;
        Ok(Recording {
            path: path.to_path_buf(),
            form: RecordingForm::Directory,
            meta,
            truth,
            inner: Inner::Dir(frames),
        })
    } else if is_mcap_path(path) {
        let (meta, truth, frames) = mcap::open(path)?;
        Ok(Recording {
            path: path.to_path_buf(),
            form: RecordingForm::Mcap,
            meta,
            truth,
            inner: Inner::Mcap(frames),
        })
    } else {
        Err(RecordingError::invalid(
            path,
            "not a recording: expected a directory or a .mcap file",
        ))
    }
}

fn is_mcap_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// Encodes an image as PNG.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image
        .write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
        .map_err(|e| format!("cannot encode PNG: {e}"))?;
    Ok(out)
}

#[cfg(test)]
mod tests;

/// What [`convert`] did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConvertReport {
    /// Frames written to the output.
    pub frames_written: usize,
    /// Of those, frames with a robot reading.
    pub robot_readings: usize,
    /// Frames left out, with the reason ("frame 3: left image …: missing file").
    pub skipped: Vec<String>,
    /// Other things reported while reading (messages left out, …).
    pub notes: Vec<String>,
    /// Where the input was cut, when it was.
    pub truncated: Option<String>,
    /// Whether ground truth was carried over.
    pub truth_copied: bool,
}

#[allow(clippy::large_enum_variant)] // one per conversion
enum Sink {
    Dir(DirectoryWriter),
    Mcap(McapWriter),
}

/// Converts a recording into the other form: a directory into `output` as an MCAP file
/// (when `output` ends in `.mcap`), an MCAP file into `output` as a directory. (A path
/// ending in `.mcap` always gets the MCAP form, any other the directory form.) Frames
/// whose images cannot be read are left out and listed in the report; the truth is
/// carried over (as the `truth.json` attachment in MCAP). Refuses to overwrite.
pub fn convert(input: &Path, output: &Path) -> Result<ConvertReport, RecordingError> {
    let mut rec = open_recording(input)?;
    let meta = rec.meta().clone();
    let truth = rec.truth.take();
    let mut sink = if is_mcap_path(output) {
        Sink::Mcap(McapWriter::create(output, &meta)?)
    } else {
        Sink::Dir(DirectoryWriter::create(output, &meta)?)
    };
    let mut report = ConvertReport::default();
    for event in rec {
        match event {
            RecordingEvent::Frame(pair) => {
                let (left, right) = match (&pair.left, &pair.right) {
                    (Ok(l), Ok(r)) => (l, r),
                    (Err(e), _) | (_, Err(e)) => {
                        report.skipped.push(format!("frame {}: {e}", pair.frame));
                        continue;
                    }
                };
                match &mut sink {
                    Sink::Dir(w) => w.write_encoded(pair.frame, pair.t_s, pair.robot_mm, left, right)?,
                    Sink::Mcap(w) => w.write_encoded(pair.frame, pair.t_s, pair.robot_mm, left, right)?,
                }
                report.frames_written += 1;
                report.robot_readings += usize::from(pair.robot_mm.is_some());
            }
            RecordingEvent::Note(n) => report.notes.push(n),
            RecordingEvent::Truncated(t) => report.truncated = Some(t),
        }
    }
    report.truth_copied = truth.is_some();
    match sink {
        Sink::Dir(w) => w.finish(truth.as_ref())?,
        Sink::Mcap(w) => w.finish(truth.as_ref())?,
    };
    Ok(report)
}
