//! Running a shard: its recordings `jobs` at a time, each in its own pipeline, each
//! result written atomically, one failure never stopping the others.

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::Serialize;

use super::{Manifest, ManifestEntry, RESULT_FORMAT, RecordingResult, Shard, TruthScores};
use crate::config::{AppConfig, PipelineSettings};
use crate::evaluate::{EvaluateOptions, evaluate_with};
use crate::recording::{RecordingSource, open_recording};
use crate::summary::Summary;

/// What is called as each recording ends.
pub type OnDone = Box<dyn Fn(&RecordingOutcome) + Send + Sync>;

/// How a shard runs.
pub struct BatchOptions {
    /// The output directory: one folder per recording.
    pub out: PathBuf,
    /// Which entries of the manifest.
    pub shard: Shard,
    /// Recordings in parallel (at least 1).
    pub jobs: usize,
    /// Redo recordings that have a summary already.
    pub force: bool,
    /// The configuration of entries that name none.
    pub config: AppConfig,
    /// When given, replaces every recording's `[pipeline]` settings (worker threads,
    /// channel capacity): the parallelism of a batch is across recordings.
    pub pipeline: Option<PipelineSettings>,
    /// Called (from a worker thread) as each recording ends.
    pub on_done: Option<OnDone>,
}

/// How one recording ended.
#[derive(Debug, Clone, PartialEq)]
pub enum OutcomeKind {
    /// Processed; its summary and result are written.
    Done,
    /// It had a summary already (not redone without `force`).
    Skipped,
    /// It failed; the message (one line) is in its `error.txt`.
    Failed(String),
}

/// One recording of the shard.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingOutcome {
    /// The manifest's name.
    pub name: String,
    /// How it ended.
    pub kind: OutcomeKind,
    /// Wall time spent on it, s (0 when skipped).
    pub wall_s: f64,
}

/// What a shard did, in manifest order.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchOutcome {
    /// The shard.
    pub shard: Shard,
    /// Its recordings.
    pub outcomes: Vec<RecordingOutcome>,
    /// Wall time of the whole shard, s.
    pub wall_s: f64,
}

/// The counts a shard leaves in its marker file ([`shard_marker`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
struct ShardCounts {
    shard: usize,
    shards: usize,
    done: usize,
    skipped: usize,
    failed: usize,
}

impl BatchOutcome {
    fn count(&self, f: impl Fn(&OutcomeKind) -> bool) -> usize {
        self.outcomes.iter().filter(|o| f(&o.kind)).count()
    }

    /// Recordings processed.
    pub fn done(&self) -> usize {
        self.count(|k| *k == OutcomeKind::Done)
    }

    /// Recordings skipped (done before).
    pub fn skipped(&self) -> usize {
        self.count(|k| *k == OutcomeKind::Skipped)
    }

    /// Recordings that failed.
    pub fn failed(&self) -> usize {
        self.count(|k| matches!(k, OutcomeKind::Failed(_)))
    }

    /// 0 when every recording is done, 1 when some failed.
    pub fn exit_code(&self) -> u8 {
        u8::from(self.failed() > 0)
    }
}

/// The output directory could not be used.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// A directory could not be created (the I/O error is part of the message).
    #[error("cannot create {}: {error}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
}

/// The file a shard writes in `out` when it has gone through all its recordings
/// (whether or not some failed): `.shard-I-of-N.json`, with its counts. A final report
/// step can wait for all N of them.
pub fn shard_marker(out: &Path, shard: Shard) -> PathBuf {
    out.join(format!(".shard-{}-of-{}.json", shard.index, shard.count))
}

/// Runs the entries of `manifest` that `opts.shard` takes. Fails only when the output
/// directory cannot be created; a recording that fails is an [`OutcomeKind::Failed`].
pub fn run_batch(manifest: &Manifest, opts: &BatchOptions) -> Result<BatchOutcome, BatchError> {
    let start = Instant::now();
    std::fs::create_dir_all(&opts.out).map_err(|error| BatchError::CreateDir {
        path: opts.out.clone(),
        error,
    })?;
    let mine: Vec<&ManifestEntry> = manifest.entries.iter().filter(|e| opts.shard.takes(e.index)).collect();
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<RecordingOutcome>>> = Mutex::new(vec![None; mine.len()]);
    let workers = opts.jobs.clamp(1, mine.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(entry) = mine.get(k) else { break };
                    let outcome = run_entry(entry, opts);
                    if let Some(f) = &opts.on_done {
                        f(&outcome);
                    }
                    if let Ok(mut s) = slots.lock() {
                        s[k] = Some(outcome);
                    }
                }
            });
        }
    });
    let slots = slots.into_inner().unwrap_or_else(|p| p.into_inner());
    let outcomes = slots
        .into_iter()
        .zip(&mine)
        .map(|(o, e)| {
            o.unwrap_or_else(|| RecordingOutcome {
                name: e.name.clone(),
                kind: OutcomeKind::Failed("the worker running it stopped".into()),
                wall_s: 0.0,
            })
        })
        .collect();
    let outcome = BatchOutcome {
        shard: opts.shard,
        outcomes,
        wall_s: start.elapsed().as_secs_f64(),
    };
    let counts = ShardCounts {
        shard: opts.shard.index,
        shards: opts.shard.count,
        done: outcome.done(),
        skipped: outcome.skipped(),
        failed: outcome.failed(),
    };
    let text = serde_json::to_string_pretty(&counts).unwrap_or_default() + "\n";
    // The marker is a convenience for a report step; failing to write it does not undo
    // the recordings.
    let _ = write_atomic(&shard_marker(&opts.out, opts.shard), &text);
    Ok(outcome)
}

/// One recording: skipped, done, or failed with its `error.txt`.
fn run_entry(entry: &ManifestEntry, opts: &BatchOptions) -> RecordingOutcome {
    let dir = opts.out.join(&entry.name);
    let outcome = |kind, wall_s| RecordingOutcome {
        name: entry.name.clone(),
        kind,
        wall_s,
    };
    if !opts.force && dir.join("summary.json").is_file() {
        return outcome(OutcomeKind::Skipped, 0.0);
    }
    let start = Instant::now();
    let result =
        std::panic::catch_unwind(AssertUnwindSafe(|| process_entry(entry, &dir, opts))).unwrap_or_else(|payload| {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(format!("panicked ({message}): the run is incomplete"))
        });
    let wall_s = start.elapsed().as_secs_f64();
    match result {
        Ok(()) => outcome(OutcomeKind::Done, wall_s),
        Err(message) => {
            let line = message.replace(['\n', '\r'], " ");
            // A stale summary (from a run this one was forced to redo) must not stand
            // for this failed run.
            for stale in ["summary.json", "result.json", "run.log"] {
                let _ = std::fs::remove_file(dir.join(stale));
            }
            let line = match std::fs::create_dir_all(&dir)
                .and_then(|()| write_atomic(&dir.join("error.txt"), &format!("{line}\n")))
            {
                Ok(()) => line,
                Err(e) => format!("{line} (and error.txt could not be written: {e})"),
            };
            outcome(OutcomeKind::Failed(line), wall_s)
        }
    }
}

/// Runs one recording and writes its log (stage timings, the source's notes), its
/// result, then its summary.
fn process_entry(entry: &ManifestEntry, dir: &Path, opts: &BatchOptions) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    remove_leftovers(dir);
    let config = match &entry.config {
        Some(path) => AppConfig::read(path).map_err(|e| e.to_string())?,
        None => opts.config.clone(),
    };
    let mut stages = config.stages();
    if let Some(p) = &opts.pipeline {
        stages.pipeline = p.clone();
    }
    let report = crate::pipeline::process_recording(&entry.recording, stages, false, Vec::new(), None)
        .map_err(|e| format!("{e:#}"))?;
    let result = RecordingResult {
        format: RESULT_FORMAT.into(),
        name: entry.name.clone(),
        recording: entry.recording.display().to_string(),
        config: entry.config.as_ref().map(|c| c.display().to_string()),
        wall_s: report.wall_s,
        pairs_per_s: report.pairs_per_s,
        truth: truth_scores(&entry.recording, &report.summary, config.control.r_star_rig_mm),
    };
    let json = serde_json::to_string_pretty(&result).map_err(|e| e.to_string())? + "\n";
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        write_atomic(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
    };
    let mut log = report.stage_table();
    log += &format!("{:.1} pairs/s, {:.3} s\n", report.pairs_per_s, report.wall_s);
    for n in &report.notes {
        log += &format!("note: {n}\n");
    }
    if let Some(t) = &report.truncated {
        log += &format!("warning: recording truncated: {t}\n");
    }
    write("run.log", &log)?;
    write("result.json", &json)?;
    write("summary.json", &report.summary.to_json())?;
    match std::fs::remove_file(dir.join("error.txt")) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(format!("cannot remove a stale error.txt: {e}")),
        _ => Ok(()),
    }
}

/// The run scored against the truth in the recording, when it has one.
fn truth_scores(recording: &Path, summary: &Summary, r_star_rig_mm: [f64; 3]) -> Option<TruthScores> {
    let rec = open_recording(recording).ok()?;
    let truth = rec.truth()?.clone();
    let meta = rec.meta();
    let opts = EvaluateOptions {
        image_size_px: Some([meta.image_width, meta.image_height]),
    };
    let ev = evaluate_with(summary, &truth, r_star_rig_mm, &opts);
    let p_max_rel_error = ev.params.as_ref().and_then(|ps| {
        ps.iter()
            .filter_map(|p| p.relative_error.map(f64::abs))
            .max_by(f64::total_cmp)
    });
    Some(TruthScores {
        r_star_rig_mm,
        r_pq_frames: ev.r_pq.norm_mm.count,
        r_pq_error_median_mm: ev.r_pq.norm_mm.median,
        r_pq_error_p95_mm: ev.r_pq.norm_mm.p95,
        final_true_error_mm: ev.final_error.map(|f| f.true_error_mm),
        p_max_rel_error,
    })
}

/// Removes the temporary files a killed run left in a recording's folder.
fn remove_leftovers(dir: &Path) {
    let Ok(listing) = std::fs::read_dir(dir) else { return };
    for entry in listing.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') && name.contains(".tmp-") {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Writes `text` to a temporary file next to `path`, flushes it to disk, then renames it
/// over `path`: a reader sees the old file or the new one, never part of one.
pub(crate) fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
