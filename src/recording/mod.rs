//! Stereo recordings: reading and writing the two forms of the data contract
//! `docs/recording-format.md` (a directory of PNG/JPEG frames with `frames.csv`, or one
//! MCAP file of ROS 2 messages), and converting one into the other.
//!
//! [`open_recording`] opens either form and gives a [`Recording`], an iterator of
//! [`RecordingEvent`]s in frame order. Each frame is a [`RawPair`] of still-encoded
//! images; [`decode_image`] decodes one (the pipeline does that in a worker stage).
//! A bad frame (missing or unsafe file, no partner image, a bad row of `frames.csv`, …) is
//! reported in the pair as a [`FrameIssue`], never as an error; only a recording that
//! cannot be read at all (bad `recording.json`, a `frames.csv` with the wrong header or a
//! row with the wrong number of cells, not an MCAP file) is a [`RecordingError`].
//!
//! Choices where the spec is silent:
//! - `recording.json`: `image_width`/`image_height` are required; `fps` defaults to 25
//!   and must lie in [0.1, 1000],
//!   `rig_from_robot` to identity (it must be a rotation to 1e-3), `markers` to red
//!   end-effector / yellow target. Unknown fields are ignored. The marker colour names are
//!   read as they are; `process` maps them onto the vision stage's colour classes
//!   (`VisionConfig::for_marker_colours`, in the layer above) and refuses a colour
//!   without a preset there.
//! - `frames.csv`: the header must be exactly the spec's and every row must have its seven
//!   cells; cells are trimmed. A row that breaks the spec otherwise is one bad frame
//!   ([`read_frames_csv`], [`FrameRow`]): a frame number out of order or already taken
//!   (the spec's "strictly increasing"), a `t_s` that is not a finite number or goes back,
//!   or a non-empty robot cell that is not a finite number makes the frame skipped with
//!   the reason and its line (its images are not read); order is checked against the rows
//!   that kept their number. A row whose frame number is not a whole number has no frame
//!   to skip: it is a [`RecordingEvent::Note`] naming its line. An empty robot cell makes
//!   that frame's `robot_mm` `None`; an empty image path is a frame issue.
//! - Image size: checked in [`decode_image`] from the header (limit 8192×8192 and the
//!   recording's size, so left and right match); directory image files over 256 MiB are
//!   refused unread.
//! - MCAP reading streams the file: an index pass at open pairs the frames by stamp, and
//!   the images are read as the frames are yielded (the `mcap` module's doc). Frames
//!   are numbered by index in stamp order, so frame numbers with gaps and a first `t_s` ≠ 0
//!   are not kept through directory → MCAP → directory. An unpaired image becomes a frame
//!   with the other side's issue. Messages whose CDR does not decode keep their frame (at
//!   log time) with an issue; a robot message that does not decode is a
//!   [`RecordingEvent::Note`]. A file without a data-end record is reported truncated.
//! - MCAP writing: metadata record first (a cut file keeps it), 1 MiB chunks, no
//!   compression, ROS 2 profile; truth as the attachment `truth.json`; stamps are `t_s`
//!   from 0 (not wall-clock time); frame ids `stereo_left`, `stereo_right`, `robot_base`.
//! - A `truth.json` (or truth attachment) that does not read is a
//!   [`RecordingEvent::Note`]: the recording is processed without ground truth.
//! - Writers refuse to overwrite an existing recording / file.
//! - [`convert`] leaves out frames with an unreadable side (listed in the report); raw
//!   MCAP images become PNG files.

mod convert;
mod directory;
mod error;
pub(crate) mod mcap;
mod meta;
mod options;
mod pool;
pub(crate) mod ros2;
mod truth;
mod writer;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

pub use crate::codec::{CompressedFormat, EncodedImage, FrameIssue, Limits, decode_image, encode_png};
pub use convert::{ConvertReport, convert};
pub use directory::{DirectoryWriter, read_frames_csv};
pub use error::RecordingError;
pub(crate) use error::printable;
pub use mcap::{METADATA_NAME, McapWriteOptions, McapWriter, ROBOT_TOPIC, TRUTH_ATTACHMENT};
pub use meta::{
    DEFAULT_T0_UNIX_NS, FORMAT_V1, FRAME_RATE_HZ, FrameEntry, FrameRow, ImageRef, Markers, RecordingMeta,
    UNKNOWN_ROTATION,
};
pub use options::{RecordingOptions, StatedRigFromRobot};
pub use pool::{BufferPool, MAX_POOLED_BUFFERS, MAX_POOLED_BYTES};
pub use truth::{Truth, TruthFrame, TruthRig};
pub use writer::{EncodedFrame, FrameWriter, create_writer};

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
    /// One MCAP file with the project's `stereo-recording` metadata record (or a rosbag2
    /// folder of such files).
    Mcap,
    /// An ordinary ROS 2 bag — an `.mcap` file or a rosbag2 folder (`metadata.yaml` and
    /// its MCAP files) — without that record: topics, hand-eye rotation and marker
    /// colours from the [`RecordingOptions`], image size and frame rate from the messages.
    Bag,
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
    Mcap(Box<mcap::McapFrames>),
}

/// An opened recording: its metadata, and an iterator of its frames in order.
pub struct Recording {
    path: PathBuf,
    form: RecordingForm,
    meta: RecordingMeta,
    truth: Option<Truth>,
    /// Said before the first frame (how the rotation was orthonormalised at load, options
    /// not used), in order.
    load_notes: std::vec::IntoIter<String>,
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
        self.meta.limits()
    }

    /// Where its metadata was read, for messages: `<dir>/recording.json`,
    /// `<file.mcap>: metadata "stereo-recording"`, or for a bag the options.
    pub fn meta_origin(&self) -> String {
        match self.form {
            RecordingForm::Directory => self.path.join("recording.json").display().to_string(),
            RecordingForm::Mcap => format!("{}: metadata \"{METADATA_NAME}\"", self.path.display()),
            RecordingForm::Bag => format!(
                "{} (a ROS 2 bag: --target-colour / --end-effector-colour or [recording])",
                self.path.display()
            ),
        }
    }

    /// Where the images' buffers go back once a frame is done with, for the reader to
    /// fill again ([`BufferPool`]): the MCAP forms' raw images are read into them. `None`
    /// for the directory form, whose files are decoded into fresh images.
    pub fn buffer_pool(&self) -> Option<std::sync::Arc<BufferPool>> {
        match &self.inner {
            Inner::Dir(_) => None,
            Inner::Mcap(m) => Some(m.buffer_pool()),
        }
    }
}

impl Iterator for Recording {
    type Item = RecordingEvent;

    fn next(&mut self) -> Option<RecordingEvent> {
        if let Some(note) = self.load_notes.next() {
            return Some(RecordingEvent::Note(printable(&note)));
        }
        let event = match &mut self.inner {
            Inner::Dir(d) => d.next(),
            Inner::Mcap(m) => m.next(),
        };
        // Notes and cuts may quote what the file holds (topic names, paths): one line.
        match event? {
            RecordingEvent::Note(n) => Some(RecordingEvent::Note(printable(&n))),
            RecordingEvent::Truncated(t) => Some(RecordingEvent::Truncated(printable(&t))),
            frame => Some(frame),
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

/// Opens a recording: a directory with `recording.json` is the directory form, a
/// directory with `metadata.yaml` a rosbag2 bag, a `.mcap` file the MCAP form (or, without
/// the project's metadata record, a ROS 2 bag read with the default options: topics
/// picked by name and type). [`open_recording_with`] gives the options.
///
/// ```
/// use stereoservo::recording::{RecordingEvent, RecordingSource, open_recording};
/// let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/paper");
/// let recording = open_recording(&dir).expect("the bundled recording");
/// assert_eq!((recording.meta().image_width, recording.meta().image_height), (640, 480));
/// let frames = recording.filter(|e| matches!(e, RecordingEvent::Frame(_))).count();
/// assert!(frames > 0);
/// ```
pub fn open_recording(path: &Path) -> Result<Recording, RecordingError> {
    open_recording_with(path, &RecordingOptions::default())
}

/// Opens a recording as [`open_recording`] does; a ROS 2 bag without the project's
/// metadata is read with `opts` (topics, hand-eye rotation, marker colours). A recording
/// with its own metadata keeps it: `opts` are not used, and a note says so when any is
/// set.
pub fn open_recording_with(path: &Path, opts: &RecordingOptions) -> Result<Recording, RecordingError> {
    let md = std::fs::metadata(path).map_err(|e| RecordingError::io("cannot open", path, e))?;
    // A folder without recording.json nor metadata.yaml is the directory form, to be
    // refused naming the recording.json it lacks.
    let is_dir_form = md.is_dir() && (path.join("recording.json").exists() || !mcap::is_bag_dir(path));
    let (form, mut meta, truth, inner) = if is_dir_form {
        let (meta, truth, frames) = directory::open(path)?;
        (RecordingForm::Directory, meta, truth, Inner::Dir(frames))
    } else if md.is_dir() || is_mcap_path(path) {
        let (meta, truth, frames, own_meta) = mcap::open(path, opts)?;
        let form = if own_meta {
            RecordingForm::Mcap
        } else {
            RecordingForm::Bag
        };
        (form, meta, truth, Inner::Mcap(Box::new(frames)))
    } else {
        return Err(RecordingError::invalid(
            path,
            "not a recording: expected a directory or a .mcap file",
        ));
    };
    let mut load_notes = Vec::new();
    if form != RecordingForm::Bag && !opts.is_empty() {
        load_notes.push(format!(
            "{}: the recording has its own metadata; --{} (or [recording]) not used",
            path.display(),
            opts.set_names().join(", --")
        ));
    }
    // The hand-eye rotation only has to be orthonormal to 1e-3 to load; what the
    // controller and the calibration use is the nearest rotation.
    let moved = meta.orthonormalise();
    if moved > 0.0 {
        load_notes.push(format!(
            "{}: rig_from_robot orthonormalised to the nearest rotation (largest element change {moved:.1e})",
            path.display()
        ));
    }
    Ok(Recording {
        path: path.to_path_buf(),
        form,
        meta,
        truth,
        load_notes: load_notes.into_iter(),
        inner,
    })
}

fn is_mcap_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

#[cfg(test)]
mod tests;
