//! The MCAP form (work in progress).

use std::path::Path;

use super::{RecordingError, RecordingEvent, RecordingMeta, Truth};

/// Options of the MCAP writer.
#[derive(Debug, Clone, Default)]
pub struct McapWriteOptions {}

/// Writes the MCAP form.
pub struct McapWriter {}

pub(crate) struct McapFrames {}

impl McapFrames {
    pub(crate) fn len(&self) -> usize {
        0
    }
}

impl Iterator for McapFrames {
    type Item = RecordingEvent;
    fn next(&mut self) -> Option<RecordingEvent> {
        None
    }
}

pub(crate) fn open(
    path: &Path,
) -> Result<(RecordingMeta, Option<Truth>, McapFrames), RecordingError> {
    Err(RecordingError::invalid(
        path,
        "MCAP reading not yet implemented",
    ))
}
