//! The stage pipeline: threaded stages connected by bounded crossbeam channels.
//!
//! ```text
//! source ──► decode (N workers) ──► segment (M workers) ──► control (1, in order) ──► sink
//!   ▲                                                           │
//!   └──────────────── feedback (closed-loop simulation only) ◄──┘
//! ```
//!
//! - *source*: reads a recording (or renders frames, in a closed-loop simulation) and
//!   numbers the pairs in order (`seq`);
//! - *decode*: PNG/JPEG/raw → RGB, in parallel;
//! - *segment*: marker segmentation, every scored candidate of each marker with its
//!   sub-pixel centroid ([`crate::vision::FrameCandidates`]), in parallel and stateless;
//! - *control*: re-orders by `seq`, then chooses the markers among the candidates with
//!   the temporal and size rules ([`crate::vision::MarkerTracker`]) and runs the
//!   self-calibration and the mixed controller, which own the state (sequential, hence
//!   deterministic whatever the thread timing);
//! - *sink*: builds the summary and feeds the log writers ([`FrameSink`]).
//!
//! Memory: the channels bound the pairs in flight by count, and the source reads a pair
//! only when its decoded images fit in the in-flight budget (`[pipeline] in_flight_mb`,
//! `in_flight.rs`) with those of the pairs already in flight.
//!
//! A bad frame is skipped with a reason and the run goes on; a stage that fails ends the
//! run: every other stage sees its channel close and stops, all threads are joined, and
//! the error names the stage.

mod clock;
mod guard;
mod in_flight;
mod report;
mod side_worker;
mod sink;
mod source;
mod stages;

pub use clock::{AsFastAsPossible, Clock, RealTime};
use in_flight::{Closer, InFlight, Ticket};
pub use report::{RunReport, StageStats};
pub use side_worker::{Pending, SideWorker};
pub use sink::{FrameSink, NamedSinkError, SinkError, SinkStage};
pub use source::{Feedback, Flow, ReplaySource, Source, SourceError, SourceEvent, SourceImage, SourcePair};
pub use stages::{
    ControlInput, ControlStage, ControlStageConfig, DecodeStage, ImagePair, SegmentStage, both_sides, feedback_of,
};

use std::collections::BTreeMap;
use std::sync::Arc;
use std::thread::ScopedJoinHandle;
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender, bounded};
use image::RgbImage;
use nalgebra::{Matrix3, Vector3};

use crate::calibration::CalibrationEstimate;
use crate::codec::FrameIssue;
use crate::config::{PipelineSettings, StageConfigs};
use crate::control::{ControllerKind, Decision};
use crate::recording::{Limits, TruthFrame};
use crate::summary::{CalibrationSummary, FrameSummary};
use crate::vision::{FrameCandidates, MarkerDetections};

/// Everything known about one frame after the control stage: what the summary and the
/// logs are made of.
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    /// Position in the run, from 0.
    pub seq: u64,
    /// Frame number.
    pub frame: u64,
    /// Seconds since the start.
    pub t_s: f64,
    /// The robot's reading, robot base frame, mm.
    pub robot_mm: Option<Vector3<f64>>,
    /// The decoded images (left, right), when both decoded.
    pub images: Option<[Arc<RgbImage>; 2]>,
    /// The four blobs, when all were found.
    pub detections: Option<MarkerDetections>,
    /// The controller's decision, when the frame was used.
    pub decision: Option<Decision>,
    /// The calibration estimate in force at this frame (valid or not).
    pub calibration: Option<Arc<CalibrationEstimate>>,
    /// Ground truth, when known.
    pub truth: Option<TruthFrame>,
    /// The frame's summary entry (mode, pixels, r_pq, command, skip reason).
    pub summary: FrameSummary,
}

/// A failed run. The failing stage's error is part of the message, not a source (each
/// cause is printed once).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The source failed.
    #[error("stage source failed: {0}")]
    Source(SourceError),
    /// A log writer failed.
    #[error("stage sink failed: {0}")]
    Sink(NamedSinkError),
    /// A stage's thread panicked (a bug): the run is not complete.
    #[error("stage {stage} panicked ({message}): the run is incomplete")]
    Panicked {
        /// Which stage.
        stage: &'static str,
        /// What it panicked with.
        message: String,
    },
}

impl From<SourceError> for PipelineError {
    fn from(e: SourceError) -> Self {
        PipelineError::Source(e)
    }
}

impl From<NamedSinkError> for PipelineError {
    fn from(e: NamedSinkError) -> Self {
        PipelineError::Sink(e)
    }
}

/// What the run needs besides its source and its log writers.
pub struct RunOptions {
    /// Configuration of every stage.
    pub stages: StageConfigs,
    /// Which controller.
    pub controller: ControllerKind,
    /// The stated hand-eye rotation of the recording; `None` when it is unknown.
    pub rig_from_robot: Option<Matrix3<f64>>,
    /// Image size (width, height).
    pub image_size_px: (u32, u32),
    /// Decode limits (size checks before decoding).
    pub limits: Limits,
    /// When pairs are due ([`AsFastAsPossible`] or [`RealTime`]).
    pub clock: Box<dyn Clock>,
    /// Called after every frame reaches the sink (progress).
    pub progress: Option<Box<dyn Fn(u64) + Send + Sync>>,
}

/// What the source thread hands the sequencer: a pair with its share of the in-flight
/// budget, or a note.
enum FromSource {
    Pair(SourcePair, Ticket),
    Other(SourceEvent),
}

struct Decoded {
    seq: u64,
    pair: SourcePair,
    images: Result<ImagePair, crate::codec::FrameIssue>,
    decoded_at: Instant,
    ticket: Ticket,
}

struct Segmented {
    decoded: Decoded,
    candidates: Result<FrameCandidates, crate::codec::FrameIssue>,
}

enum ControlOut {
    /// A decided frame, with its ticket while the outcome still holds the images.
    Frame(Box<FrameOutcome>, Option<Ticket>),
    End(Box<CalibrationSummary>),
}

/// What the control thread measured.
#[derive(Default)]
struct ControlTimes {
    times_ms: Vec<f64>,
    latencies_ms: Vec<f64>,
    missed_deadlines: usize,
}

fn join<T>(stage: &'static str, h: ScopedJoinHandle<'_, T>) -> Result<T, PipelineError> {
    h.join().map_err(|payload| PipelineError::Panicked {
        stage,
        message: guard::panic_message(payload.as_ref()),
    })
}

/// The source thread: takes a pair's ticket of the in-flight budget before each read,
/// pulls events and, in a closed loop, waits for the control stage's feedback after each
/// pair.
fn run_source(
    source: &mut dyn Source,
    tx: Sender<FromSource>,
    feedback: Option<Receiver<Feedback>>,
    budget: &Arc<InFlight>,
) -> Result<(), SourceError> {
    loop {
        let ticket = budget.admit();
        let Some(ev) = source.next_event()? else { break };
        let (is_pair, item) = match ev {
            SourceEvent::Pair(pair) => (true, FromSource::Pair(pair, ticket)),
            other => (false, FromSource::Other(other)),
        };
        if tx.send(item).is_err() {
            break; // downstream stopped
        }
        if let (true, Some(fb_rx)) = (is_pair, &feedback) {
            let Ok(fb) = fb_rx.recv() else { break };
            if source.feedback(&fb)? == Flow::Stop {
                break;
            }
        }
    }
    drop(tx);
    source.finish()
}

/// The sequencer: numbers the pairs in source order (`seq`) as the clock makes them due,
/// and passes notes aside.
fn run_sequencer(
    rx: Receiver<FromSource>,
    tx: Sender<(u64, SourcePair, Ticket)>,
    notes: Sender<SourceEvent>,
    clock: &dyn Clock,
) {
    let mut seq = 0u64;
    for item in rx {
        match item {
            FromSource::Pair(pair, ticket) => {
                clock.wait_until_due(seq);
                if tx.send((seq, pair, ticket)).is_err() {
                    break;
                }
                seq += 1;
            }
            FromSource::Other(other) => {
                let _ = notes.send(other);
            }
        }
    }
}

/// A decode worker: `decode` is the decode stage's work on one pair, run guarded (a panic
/// skips that frame). The pair's ticket is settled at the bytes its images hold.
fn run_decoder(
    decode: impl Fn(&mut SourcePair) -> Result<ImagePair, FrameIssue>,
    rx: Receiver<(u64, SourcePair, Ticket)>,
    tx: Sender<Decoded>,
) -> Vec<f64> {
    let mut times = Vec::new();
    for (seq, mut pair, mut ticket) in rx {
        let t0 = Instant::now();
        let images = guard::guarded("decode", || decode(&mut pair));
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        ticket.settle(images.as_ref().map_or(0, |[l, r]| l.as_raw().len() + r.as_raw().len()));
        let decoded = Decoded {
            seq,
            pair,
            images,
            decoded_at: Instant::now(),
            ticket,
        };
        if tx.send(decoded).is_err() {
            break;
        }
    }
    times
}

/// A segmentation worker: `segment` is the stage's work on one decoded pair, run guarded.
fn run_segmenter(
    segment: impl Fn(&ImagePair) -> Result<FrameCandidates, FrameIssue>,
    rx: Receiver<Decoded>,
    tx: Sender<Segmented>,
) -> Vec<f64> {
    let mut times = Vec::new();
    for decoded in rx {
        let t0 = Instant::now();
        let candidates = match &decoded.images {
            Ok(images) => {
                let d = guard::guarded("segment", || segment(images));
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                d
            }
            Err(e) => Err(e.clone()),
        };
        if tx.send(Segmented { decoded, candidates }).is_err() {
            break;
        }
    }
    times
}

/// The control thread: re-orders by `seq`, then runs the stateful stage in order. It
/// holds `_closer` so that its end, however it comes, lets the source go on.
fn run_control(
    _closer: Closer,
    mut stage: ControlStage,
    rx: Receiver<Segmented>,
    tx: Sender<ControlOut>,
    feedback: Option<Sender<Feedback>>,
    clock: &dyn Clock,
) -> ControlTimes {
    let mut pending: BTreeMap<u64, Segmented> = BTreeMap::new();
    let mut next = 0u64;
    let mut t = ControlTimes::default();
    'frames: for item in rx {
        pending.insert(item.decoded.seq, item);
        while let Some(Segmented { decoded, candidates }) = pending.remove(&next) {
            let t0 = Instant::now();
            let ticket = decoded.ticket;
            let outcome = stage.process(ControlInput {
                seq: decoded.seq,
                pair: decoded.pair,
                images: decoded.images,
                candidates,
            });
            t.times_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            t.latencies_ms.push(decoded.decoded_at.elapsed().as_secs_f64() * 1e3);
            if clock.missed_deadline(decoded.seq) {
                t.missed_deadlines += 1;
            }
            if let Some(fb) = &feedback {
                // An error means the closed-loop source has finished.
                let _ = fb.send(feedback_of(&outcome));
            }
            // Without a log writer the images were let go (or given back to the source's
            // pool) here: so is the ticket.
            let ticket = outcome.images.is_some().then_some(ticket);
            if tx.send(ControlOut::Frame(Box::new(outcome), ticket)).is_err() {
                break 'frames;
            }
            next += 1;
        }
    }
    let _ = tx.send(ControlOut::End(Box::new(stage.finish())));
    t
}

/// What the sink stage (on the calling thread) ends with.
struct SinkResult {
    stage: SinkStage,
    calibration: Option<CalibrationSummary>,
    times_ms: Vec<f64>,
    error: Option<SinkFailure>,
}

/// Why the sink stage stopped early.
enum SinkFailure {
    Error(NamedSinkError),
    Panicked(String),
}

/// The sink stage: holds `_closer` so that its end (a failed log writer ends the run)
/// lets the source go on.
fn run_sinks(
    _closer: Closer,
    mut stage: SinkStage,
    rx: Receiver<ControlOut>,
    progress: Option<&(dyn Fn(u64) + Send + Sync)>,
) -> SinkResult {
    let (mut calibration, mut times_ms, mut error) = (None, Vec::new(), None);
    for out in rx.iter() {
        match out {
            ControlOut::Frame(outcome, _ticket) => {
                let t0 = Instant::now();
                let seq = outcome.seq;
                // A sink is the caller's code: its panic ends the run, named, rather than
                // unwinding through the pipeline's threads.
                let done = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| stage.process(*outcome)));
                match done {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => {
                        error = Some(SinkFailure::Error(e));
                        break; // closing the channel stops the stages upstream
                    }
                    Err(payload) => {
                        error = Some(SinkFailure::Panicked(guard::panic_message(payload.as_ref())));
                        break;
                    }
                }
                if let Some(p) = progress {
                    p(seq + 1);
                }
                times_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            ControlOut::End(cal) => calibration = Some(*cal),
        }
    }
    SinkResult {
        stage,
        calibration,
        times_ms,
        error,
    }
}

/// The channels between the stages, each bounded by the configured capacity.
struct Channels {
    cap: usize,
}

impl Channels {
    fn new(settings: &PipelineSettings) -> Self {
        Self {
            cap: settings.channel_capacity.max(1),
        }
    }

    fn make<T>(&self) -> (Sender<T>, Receiver<T>) {
        bounded(self.cap)
    }
}

/// Runs the pipeline: `source` on its own thread (told each pair's [`Feedback`] when it
/// is a closed loop), decode and segmentation workers, the control stage in frame order,
/// and the sink stage with `sinks` on the calling thread.
pub fn run_pipeline(
    source: &mut dyn Source,
    opts: RunOptions,
    sinks: Vec<Box<dyn FrameSink>>,
) -> Result<RunReport, PipelineError> {
    let settings = opts.stages.pipeline.clone();
    let ch = Channels::new(&settings);
    let (src_tx, src_rx) = ch.make::<FromSource>();
    let (seq_tx, seq_rx) = ch.make::<(u64, SourcePair, Ticket)>();
    let budget = InFlight::new(
        settings.in_flight_mb.saturating_mul(1 << 20),
        InFlight::pair_bytes(opts.image_size_px),
    );
    let (dec_tx, dec_rx) = ch.make::<Decoded>();
    let (seg_tx, seg_rx) = ch.make::<Segmented>();
    let (ctl_tx, ctl_rx) = ch.make::<ControlOut>();
    let (fb_tx, fb_rx) = match source.closed_loop() {
        true => {
            let (t, r) = ch.make::<Feedback>();
            (Some(t), Some(r))
        }
        false => (None, None),
    };
    let (note_tx, note_rx) = crossbeam_channel::unbounded::<SourceEvent>();
    let start = Instant::now();
    // A closed loop, or a recording paced at its frame rate, has one pair in flight: its
    // two images are decoded on two threads (1–3 ms an image). The segmentation's halves
    // are ~0.5 ms: they are split for a closed loop (the simulators; live, where the
    // plant's process keeps the cores awake), not for a recording paced by the clock,
    // where a second thread idle for a frame period costs this machine more to wake than
    // it saves (docs/benchmarks.md, "Decision latency, fourth round").
    let paced = opts.clock.paced();
    let decode = DecodeStage::new(opts.limits).on_two_threads(source.closed_loop() || paced);
    let segment = SegmentStage::new(opts.stages.vision.clone()).on_two_threads(source.closed_loop() && !paced);
    let sink_stage = SinkStage::new(sinks);
    let control = ControlStage::new(ControlStageConfig {
        controller: opts.controller,
        control: opts.stages.control.clone(),
        calibration: opts.stages.calibration.clone(),
        rig_from_robot: opts.rig_from_robot,
        image_size_px: opts.image_size_px,
        size_from_first_images: source.image_size_provisional(),
        keep_images: sink_stage.has_writers(),
        vision: opts.stages.vision.clone(),
        robot_lag_s: opts.stages.recording.robot_lag_s,
    })
    .recycling_into(source.buffer_pool());
    let clock: &dyn Clock = opts.clock.as_ref();

    std::thread::scope(|scope| {
        let source_h = scope.spawn(|| run_source(source, src_tx, fb_rx, &budget));
        let sequencer_h = scope.spawn(move || run_sequencer(src_rx, seq_tx, note_tx, clock));
        let decode_h: Vec<_> = (0..settings.decode_workers.max(1))
            .map(|_| {
                let (rx, tx, stage) = (seq_rx.clone(), dec_tx.clone(), &decode);
                scope.spawn(move || run_decoder(|pair| stage.process(pair), rx, tx))
            })
            .collect();
        drop((seq_rx, dec_tx));
        let segment_h: Vec<_> = (0..settings.segment_workers.max(1))
            .map(|_| {
                let (rx, tx, stage) = (dec_rx.clone(), seg_tx.clone(), &segment);
                scope.spawn(move || run_segmenter(|images| stage.process(images), rx, tx))
            })
            .collect();
        drop((dec_rx, seg_tx));
        let closer = budget.closer();
        let control_h = scope.spawn(move || run_control(closer, control, seg_rx, ctl_tx, fb_tx, clock));
        let sinks = run_sinks(budget.closer(), sink_stage, ctl_rx, opts.progress.as_deref());

        let source_result = join("source", source_h)?;
        join("sequencer", sequencer_h)?;
        let mut decode_ms = Vec::new();
        for h in decode_h {
            decode_ms.extend(join("decode", h)?);
        }
        let mut segment_ms = Vec::new();
        for h in segment_h {
            segment_ms.extend(join("segment", h)?);
        }
        let control = join("control", control_h)?;
        match sinks.error {
            Some(SinkFailure::Error(e)) => return Err(e.into()),
            Some(SinkFailure::Panicked(message)) => return Err(PipelineError::Panicked { stage: "sink", message }),
            None => {}
        }
        source_result?;
        let calibration = sinks.calibration.ok_or_else(|| PipelineError::Panicked {
            stage: "control",
            message: "it ended without its calibration".into(),
        })?;
        let summary = sinks.stage.finish(calibration)?;
        let wall_s = start.elapsed().as_secs_f64();
        let (mut notes, mut truncated) = (Vec::new(), None);
        for ev in note_rx.try_iter() {
            match ev {
                SourceEvent::Note(n) => notes.push(n),
                SourceEvent::Truncated(t) => truncated = Some(t),
                SourceEvent::Pair(_) => {}
            }
        }
        let lat = &control.latencies_ms;
        Ok(RunReport {
            stages: vec![
                StageStats::of("decode", &decode_ms),
                StageStats::of("segment", &segment_ms),
                StageStats::of("control", &control.times_ms),
                StageStats::of("sink", &sinks.times_ms),
            ],
            wall_s,
            pairs_per_s: summary.frames_total as f64 / wall_s.max(1e-9),
            latency_ms: (crate::stats::percentile(lat, 0.5), crate::stats::percentile(lat, 0.99)),
            missed_deadlines: control.missed_deadlines,
            in_flight_peak_mb: budget.peak_bytes() as f64 / f64::from(1 << 20),
            notes,
            truncated,
            summary,
        })
    })
}

/// Processes a recording end to end (`stereoservo process`): replays it through the
/// pipeline with the mixed controller, as fast as possible or (`realtime`) at its frame
/// rate.
///
/// ```
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// use stereoservo::config::AppConfig;
/// let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/paper");
/// let report = stereoservo::process_recording(&dir, AppConfig::default().stages(), false, Vec::new(), None)?;
/// assert!(report.summary.calibration.valid);
/// assert_eq!(report.summary.frames_total, report.summary.frames.len());
/// # Ok(())
/// # }
/// ```
pub fn process_recording(
    path: &std::path::Path,
    stages: StageConfigs,
    realtime: bool,
    sinks: Vec<Box<dyn FrameSink>>,
    progress: Option<Box<dyn Fn(u64) + Send + Sync>>,
) -> Result<RunReport, ProcessError> {
    use crate::recording::RecordingSource;
    let mut stages = stages;
    let recording = crate::recording::open_recording_with(path, &stages.recording)?;
    stages.vision = vision_for_recording(&stages.vision, &recording)?;
    // A plain bag carries no hand-eye rotation: without one given it is the identity.
    let rotation_not_given =
        recording.form() == crate::recording::RecordingForm::Bag && stages.recording.rig_from_robot.is_none();
    let meta = recording.meta().clone();
    let clock: Box<dyn Clock> = match realtime.then(|| RealTime::new(meta.fps)).flatten() {
        Some(c) => Box::new(c),
        None => Box::new(AsFastAsPossible),
    };
    let opts = RunOptions {
        stages,
        controller: ControllerKind::Mixed,
        rig_from_robot: meta.rig_from_robot,
        image_size_px: (meta.image_width, meta.image_height),
        limits: recording.limits(),
        clock,
        progress,
    };
    let mut report = run_pipeline(&mut ReplaySource::new(recording), opts, sinks)?;
    if rotation_not_given && !report.summary.calibration.valid {
        report.notes.push(missing_rotation_hint(path));
    }
    Ok(report)
}

/// What a plain bag's run lacks when it ends without a valid calibration and no hand-eye
/// rotation was given: the calibration solves eqs. (24)–(27) for the end-effector's
/// moves in the rig frame, R·(robot moves), so with R = identity (the default) a rig that
/// is turned against the robot's base gives stations no p fits.
fn missing_rotation_hint(path: &std::path::Path) -> String {
    format!(
        "{}: the calibration is not valid, and the bag carries no hand-eye rotation: it was read as the identity. \
         Give the rotation v_rig = R · v_robot with --rig-from-robot (nine numbers, row-major, e.g. \
         0,-1,0,0,0,-1,1,0,0) or [recording] rig_from_robot",
        path.display()
    )
}

/// The vision configuration for `recording`: the colours its `markers` name mapped onto
/// the marker classes ([`crate::vision::VisionConfig::for_marker_colours`]). An unsupported colour is a
/// [`ProcessError::Markers`] naming where the metadata was read.
pub fn vision_for_recording(
    vision: &crate::vision::VisionConfig,
    recording: &crate::recording::Recording,
) -> Result<crate::vision::VisionConfig, ProcessError> {
    use crate::recording::RecordingSource;
    let markers = &recording.meta().markers;
    vision
        .for_marker_colours(&markers.target, &markers.end_effector)
        .map_err(|error| ProcessError::Markers {
            origin: recording.meta_origin(),
            error,
        })
}

/// Why `process` failed.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The recording could not be opened (exit code 2).
    #[error(transparent)]
    Recording(#[from] crate::recording::RecordingError),
    /// The recording names a marker colour the vision stage has no class for (exit code
    /// 2).
    #[error("{origin}: {error}")]
    Markers {
        /// Where the metadata was read (the recording.json, or the MCAP file's record).
        origin: String,
        /// Which key, which colour (part of the message, not a source).
        error: crate::vision::MarkerColourError,
    },
    /// The run failed (exit code 1).
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A decode worker whose stage panics on one frame: that frame comes out with an issue
    /// naming the stage, and every other frame still comes out (no `seq` goes missing, so
    /// the control stage, which runs in `seq` order, never waits for it).
    #[test]
    fn a_worker_panic_skips_that_frame_only() {
        let (in_tx, in_rx) = bounded::<(u64, SourcePair, Ticket)>(8);
        let budget = InFlight::new(usize::MAX, 0);
        let (out_tx, out_rx) = bounded::<Decoded>(8);
        for seq in 0..5u64 {
            let pair = SourcePair {
                frame: seq,
                t_s: seq as f64 * 0.04,
                robot_mm: None,
                left: SourceImage::Failed("none".into()),
                right: SourceImage::Failed("none".into()),
                truth: None,
            };
            in_tx.send((seq, pair, budget.admit())).unwrap();
        }
        drop(in_tx);
        let decode = |pair: &mut SourcePair| -> Result<ImagePair, FrameIssue> {
            assert!(pair.frame != 2, "decoder bug on frame 2");
            Err(FrameIssue::new("no image"))
        };
        run_decoder(decode, in_rx, out_tx);
        let out: Vec<Decoded> = out_rx.iter().collect();
        assert_eq!(out.iter().map(|d| d.seq).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);
        let issue = out[2].images.as_ref().err().map(|e| e.0.clone()).unwrap_or_default();
        assert!(
            issue.contains("decode stage") && issue.contains("decoder bug on frame 2"),
            "{issue}"
        );
        assert!(out[3].images.as_ref().err().is_some_and(|e| e.0 == "no image"));
    }
}
