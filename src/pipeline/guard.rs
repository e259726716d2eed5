//! Containing a panic (a bug) to the frame it happened on, or to the run.
//!
//! The stateless stages (decode, segmentation) run each frame under [`guarded`]: a panic
//! there skips that frame with a reason naming the stage and the panic, and the run goes
//! on. A panic in a stateful stage (source, control, sinks) ends the run with
//! [`PipelineError::Panicked`](super::PipelineError::Panicked) naming the stage — never a
//! short summary that looks complete.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};

use crate::codec::FrameIssue;

/// The message a panic was raised with, when it was a string.
pub(crate) fn panic_message(payload: &(dyn Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Runs one frame's work of `stage`; a panic becomes that frame's issue.
pub(crate) fn guarded<T>(stage: &str, f: impl FnOnce() -> Result<T, FrameIssue>) -> Result<T, FrameIssue> {
    // The stage's state is read-only (`&self`): nothing is left half-updated by the panic.
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        Err(FrameIssue(format!(
            "internal error in the {stage} stage on this frame ({}); frame skipped — please report it",
            panic_message(payload.as_ref())
        )))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_the_frames_issue_naming_the_stage() {
        let ok: Result<u8, FrameIssue> = guarded("decode", || Ok(3));
        assert_eq!(ok, Ok(3));
        let bad: Result<u8, FrameIssue> = guarded("segment", || panic!("index 7 out of range"));
        let issue = bad.unwrap_err().0;
        assert!(
            issue.contains("segment stage") && issue.contains("index 7 out of range"),
            "{issue}"
        );
        let formatted: Result<u8, FrameIssue> = guarded("decode", || panic!("{} apples", 2));
        assert!(formatted.unwrap_err().0.contains("2 apples"));
    }
}
