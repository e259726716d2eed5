//! Conversion of a recording into the other form.

use std::path::Path;

use super::{
    DirectoryWriter, McapWriter, RecordingError, RecordingEvent, RecordingSource, is_mcap_path, open_recording,
};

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
