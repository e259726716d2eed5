//! Many recordings: a manifest run as shards on an existing batch engine (Kubernetes
//! Indexed Jobs, Slurm job arrays, or one machine), and one report over the results.
//!
//! - [`Manifest`] (`manifest.rs`): the recordings, CSV or JSON lines;
//! - [`Shard`] (`shard.rs`): which entries a process takes, from `--shard I/N` or the
//!   engine's environment;
//! - [`run_batch`] (`run.rs`): a shard's recordings, `jobs` at a time on plain threads,
//!   each through its own pipeline ([`crate::process_recording`]), each writing
//!   `OUT/<name>/run.log`, `result.json`, then `summary.json` (write to a temporary file
//!   in the same folder, then rename), or `OUT/<name>/error.txt` when it fails;
//! - [`BatchReport`] (`report.rs`, `compare.rs`): the table over an output directory, and
//!   its differences with a baseline directory and their verdicts.
//!
//! `summary.json` is the marker of a finished recording: it is written last, so a
//! recording with a summary has its result too, and a re-run (after a preempted pod, a
//! killed shard) skips exactly those. `result.json` holds what the report needs besides
//! the summary, timing included; the summaries alone are what two runs must agree on.

mod compare;
mod manifest;
mod report;
mod run;
mod shard;

pub use compare::{Thresholds, Verdict, compare};
pub use manifest::{MAX_NAME_LEN, Manifest, ManifestEntry, ManifestError, name_problem};
pub use report::{BatchReport, ReportError, ReportRow, Status};
pub use run::{BatchError, BatchOptions, BatchOutcome, OnDone, OutcomeKind, RecordingOutcome, run_batch, shard_marker};
pub use shard::{Shard, ShardError};

use serde::{Deserialize, Serialize};

/// The format tag of `result.json`.
pub const RESULT_FORMAT: &str = "stereo-batch-result/1";

/// `OUT/<name>/result.json`: what a recording's run measured besides its summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingResult {
    /// Always `stereo-batch-result/1`.
    pub format: String,
    /// The manifest's name.
    pub name: String,
    /// The recording, as resolved from the manifest.
    pub recording: String,
    /// The configuration file, when the manifest gave one.
    pub config: Option<String>,
    /// Wall time of the pipeline run, s.
    pub wall_s: f64,
    /// Pairs per second of that run.
    pub pairs_per_s: f64,
    /// Scores against the recording's truth, when it has one.
    pub truth: Option<TruthScores>,
}

/// A run scored against the truth in its recording ([`crate::evaluate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthScores {
    /// The goal r* the final error is measured from (the configuration's
    /// `control.r_star_rig_mm`), rig frame, mm.
    pub r_star_rig_mm: [f64; 3],
    /// Frames with both an estimated r_pq and truth.
    pub r_pq_frames: usize,
    /// Median of ‖estimated − true r_pq‖ over those frames, mm.
    pub r_pq_error_median_mm: Option<f64>,
    /// Its 95th percentile, mm.
    pub r_pq_error_p95_mm: Option<f64>,
    /// ‖true r_pq − r*‖ at the last frame with truth: where the recorded robot ended up,
    /// mm (a property of the recording, not of this run's commands).
    pub final_true_error_mm: Option<f64>,
    /// Largest error of p1..p7 relative to the truth, when the calibration is valid.
    pub p_max_rel_error: Option<f64>,
}

#[cfg(test)]
mod tests;
