//! Sources of stereo pairs: what the pipeline's first stage pulls from.
//!
//! A [`Source`] yields [`SourceEvent`]s one at a time. An open-loop source (a recording
//! being replayed, a live feed) ignores what the pipeline decides; a closed-loop source
//! (the rendered simulator) is told the control stage's [`Feedback`] after each pair
//! before it is asked for the next, and moves its robot by the command.

use std::collections::HashMap;
use std::sync::Arc;

use image::RgbImage;
use nalgebra::Vector3;

use crate::recording::{
    BufferPool, EncodedImage, Recording, RecordingError, RecordingEvent, RecordingSource, TruthFrame,
};

/// One image of a pair as the source hands it over.
#[derive(Debug, Clone)]
pub enum SourceImage {
    /// Still encoded (read from a recording).
    Encoded(EncodedImage),
    /// Already decoded (rendered).
    Decoded(Arc<RgbImage>),
    /// Unavailable, and why.
    Failed(String),
}

/// One stereo pair from the source.
#[derive(Debug, Clone)]
pub struct SourcePair {
    /// Frame number.
    pub frame: u64,
    /// Seconds since the start.
    pub t_s: f64,
    /// The robot's reading, robot base frame, mm.
    pub robot_mm: Option<Vector3<f64>>,
    /// Left image.
    pub left: SourceImage,
    /// Right image.
    pub right: SourceImage,
    /// Ground truth of this frame, when known.
    pub truth: Option<TruthFrame>,
}

/// What a source sends.
// Pairs are nearly every event and travel by value through a bounded channel; boxing
// them would add an allocation per frame to save a few bytes on the rare notes.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum SourceEvent {
    /// A pair.
    Pair(SourcePair),
    /// A note about the recording (reported, not fatal).
    Note(String),
    /// The recording was cut here (reported; everything before was sent).
    Truncated(String),
}

/// What the control stage tells a closed-loop source after each pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Feedback {
    /// The pair's sequence number.
    pub seq: u64,
    /// The command issued, robot base frame, mm.
    pub command_robot_mm: Option<Vector3<f64>>,
    /// Whether the controller declared arrival.
    pub arrived: bool,
    /// Whether the frame was used (both markers found, a robot reading).
    pub used: bool,
    /// The frame's mode (`none` when it issued no command).
    pub mode: crate::control::Mode,
    /// Whether the calibration in force at this frame is valid.
    pub calibration_valid: bool,
    /// Why the frame was skipped, when it was.
    pub skipped: Option<String>,
}

/// Whether a closed-loop source goes on after a [`Feedback`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Ask for the next pair.
    Continue,
    /// The run is over (arrival, the step budget, lost markers).
    Stop,
}

/// Why a source failed (the run ends with this error).
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A recording could not be read or written.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The source could not produce a frame.
    #[error("{0}")]
    Failed(String),
}

/// The pipeline's first stage: a producer of stereo pairs.
pub trait Source: Send {
    /// The next event, `Ok(None)` at the end.
    fn next_event(&mut self) -> Result<Option<SourceEvent>, SourceError>;

    /// Whether the source waits for the control stage's [`Feedback`] after every pair
    /// (a closed loop). Default: no.
    fn closed_loop(&self) -> bool {
        false
    }

    /// Whether the run's `image_size_px` is only provisional, the first decoded pair's
    /// size to be taken instead (a live source, started before any frame has come).
    /// Default: no, the size is known.
    fn image_size_provisional(&self) -> bool {
        false
    }

    /// A closed loop's feedback for the pair just sent. Default: go on.
    fn feedback(&mut self, _feedback: &Feedback) -> Result<Flow, SourceError> {
        Ok(Flow::Continue)
    }

    /// Where the pipeline gives the images' buffers back once a frame is done with (and
    /// no log writer keeps them), for the source to fill again. Default: none.
    fn buffer_pool(&self) -> Option<Arc<BufferPool>> {
        None
    }

    /// Called once when the source will be asked for nothing more (a recording being
    /// written is finished here). Default: nothing to do.
    fn finish(&mut self) -> Result<(), SourceError> {
        Ok(())
    }
}

/// A recording replayed: every pair with its images still encoded, and its truth.
pub struct ReplaySource {
    recording: Recording,
    truth: HashMap<u64, TruthFrame>,
}

impl ReplaySource {
    /// Replays `recording` from its first frame.
    pub fn new(recording: Recording) -> Self {
        let truth = recording
            .truth()
            .map(|t| t.frames.iter().map(|f| (f.frame, *f)).collect())
            .unwrap_or_default();
        Self { recording, truth }
    }
}

impl Source for ReplaySource {
    fn next_event(&mut self) -> Result<Option<SourceEvent>, SourceError> {
        let image = |side: Result<EncodedImage, crate::recording::FrameIssue>| {
            side.map_or_else(|e| SourceImage::Failed(e.to_string()), SourceImage::Encoded)
        };
        Ok(self.recording.next().map(|ev| match ev {
            RecordingEvent::Frame(raw) => SourceEvent::Pair(SourcePair {
                frame: raw.frame,
                t_s: raw.t_s,
                robot_mm: raw.robot_mm,
                truth: self.truth.get(&raw.frame).copied(),
                left: image(raw.left),
                right: image(raw.right),
            }),
            RecordingEvent::Note(n) => SourceEvent::Note(n),
            RecordingEvent::Truncated(t) => SourceEvent::Truncated(t),
        }))
    }

    fn buffer_pool(&self) -> Option<Arc<BufferPool>> {
        self.recording.buffer_pool()
    }
}
