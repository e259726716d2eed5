//! The last stage: the summary is built here and every log writer ([`FrameSink`]) is fed
//! each frame in order.

use std::path::{Path, PathBuf};

use super::FrameOutcome;
use crate::summary::{CalibrationSummary, FrameSummary, Summary};

/// Why a log writer failed.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    /// The log file could not be created or written.
    #[error("{}: {message}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

impl SinkError {
    /// A write error on `path`.
    pub fn write(path: &Path, message: impl std::fmt::Display) -> Self {
        SinkError::Write {
            path: path.to_path_buf(),
            message: message.to_string(),
        }
    }
}

/// A writer of per-frame logs (Rerun, MCAP, ...), run in the sink stage.
pub trait FrameSink: Send {
    /// A short name for error messages.
    fn name(&self) -> &str;
    /// One frame, in order.
    fn frame(&mut self, outcome: &FrameOutcome) -> Result<(), SinkError>;
    /// The end of the run, with the summary.
    fn finish(&mut self, summary: &Summary) -> Result<(), SinkError>;
}

/// A sink that failed, named. The sink's error is part of the message, not a source.
#[derive(Debug, thiserror::Error)]
#[error("{sink}: {error}")]
pub struct NamedSinkError {
    /// The sink's name.
    pub sink: String,
    /// What went wrong.
    pub error: SinkError,
}

/// Collects the frames of the summary and feeds the log writers.
pub struct SinkStage {
    sinks: Vec<Box<dyn FrameSink>>,
    frames: Vec<FrameSummary>,
    rig_changes: Vec<crate::calibration::RigChange>,
}

impl SinkStage {
    /// A sink stage writing to `sinks` (none: the summary only).
    pub fn new(sinks: Vec<Box<dyn FrameSink>>) -> Self {
        Self {
            sinks,
            frames: Vec::new(),
            rig_changes: Vec::new(),
        }
    }

    /// Whether any log writer is attached (and so whether the images are needed).
    pub fn has_writers(&self) -> bool {
        !self.sinks.is_empty()
    }

    /// One frame, in order: to every log writer, then into the summary.
    pub fn process(&mut self, outcome: FrameOutcome) -> Result<(), NamedSinkError> {
        for s in self.sinks.iter_mut() {
            s.frame(&outcome).map_err(|error| NamedSinkError {
                sink: s.name().to_string(),
                error,
            })?;
        }
        self.rig_changes
            .extend(outcome.decision.as_ref().and_then(|d| d.rig_change));
        // Frames found, at this one, to have been taken in transit.
        let earlier = outcome
            .decision
            .as_ref()
            .map_or([None, None], |d| [d.earlier_moving, d.paired_moving]);
        for earlier in earlier.into_iter().flatten() {
            if let Some(f) = self.frames.iter_mut().rev().find(|f| f.frame == earlier) {
                f.moving = true;
            }
        }
        self.frames.push(outcome.summary);
        Ok(())
    }

    /// The summary of the run, handed to every log writer to close its file.
    pub fn finish(mut self, calibration: CalibrationSummary) -> Result<Summary, NamedSinkError> {
        let mut summary = Summary::new(std::mem::take(&mut self.frames), calibration);
        summary.rig_changes = std::mem::take(&mut self.rig_changes);
        for s in self.sinks.iter_mut() {
            s.finish(&summary).map_err(|error| NamedSinkError {
                sink: s.name().to_string(),
                error,
            })?;
        }
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Counting {
        frames: usize,
        fail_at: Option<u64>,
    }

    impl FrameSink for Counting {
        fn name(&self) -> &str {
            "counting"
        }
        fn frame(&mut self, o: &FrameOutcome) -> Result<(), SinkError> {
            if Some(o.seq) == self.fail_at {
                return Err(SinkError::write(Path::new("log.mcap"), "disk full"));
            }
            self.frames += 1;
            Ok(())
        }
        fn finish(&mut self, s: &Summary) -> Result<(), SinkError> {
            assert_eq!(s.frames_total, self.frames);
            Ok(())
        }
    }

    fn outcome(seq: u64) -> FrameOutcome {
        FrameOutcome {
            seq,
            frame: seq,
            t_s: seq as f64 / crate::recording::FRAME_RATE_HZ,
            robot_mm: None,
            images: None,
            detections: None,
            decision: None,
            calibration: None,
            truth: None,
            summary: FrameSummary::skipped(seq, "no robot reading"),
        }
    }

    fn no_calibration() -> CalibrationSummary {
        CalibrationSummary {
            valid: false,
            at_frame: None,
            p: None,
            k1: None,
            k2: None,
            ..Default::default()
        }
    }

    #[test]
    fn frames_reach_every_writer_and_the_summary_in_order() {
        let mut stage = SinkStage::new(vec![Box::new(Counting {
            frames: 0,
            fail_at: None,
        })]);
        assert!(stage.has_writers());
        for seq in 0..3 {
            stage.process(outcome(seq)).expect("frame");
        }
        let s = stage.finish(no_calibration()).expect("finish");
        assert_eq!(s.frames.iter().map(|f| f.frame).collect::<Vec<_>>(), vec![0, 1, 2]);
    }

    #[test]
    fn a_failing_writer_is_named_with_its_cause_once() {
        let mut stage = SinkStage::new(vec![Box::new(Counting {
            frames: 0,
            fail_at: Some(1),
        })]);
        stage.process(outcome(0)).expect("frame 0");
        let e = stage.process(outcome(1)).unwrap_err().to_string();
        assert_eq!(e, "counting: log.mcap: disk full");
    }
}
