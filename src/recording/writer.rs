//! Writing recordings in either form, frame by frame.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::{DirectoryWriter, McapWriter, RecordingError, RecordingMeta, Truth};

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
