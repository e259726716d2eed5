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
//! - *segment*: marker segmentation and sub-pixel centroids ([`crate::vision`]), in
//!   parallel;
//! - *control*: re-orders by `seq`, then runs the self-calibration and the mixed controller,
//!   which own the state (sequential, hence deterministic whatever the thread timing);
//! - *sink*: builds the summary and feeds the log writers ([`FrameSink`]).
//!
//! A bad frame is skipped with a reason and the run goes on; a stage that fails ends the
//! run: every other stage sees its channel close and stops, all threads are joined, and
//! the error names the stage.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, bounded};
use image::RgbImage;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationEstimate;
use crate::config::AppConfig;
use crate::control::{ControllerKind, Decision, MixedController};
use crate::recording::{EncodedImage, Limits, TruthFrame, decode_image};
use crate::summary::{CalibrationSummary, FrameSummary, Summary};
use crate::vision::{MarkerDetections, detect_markers};

/// Threads and channels of the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineSettings {
    /// Decode worker threads (default 2).
    pub decode_workers: usize,
    /// Segmentation worker threads (default 2).
    pub segment_workers: usize,
    /// Capacity of each channel, in pairs (default 8): bounds the memory in flight.
    pub channel_capacity: usize,
}

impl Default for PipelineSettings {
    fn default() -> Self {
        Self {
            decode_workers: 2,
            segment_workers: 2,
            channel_capacity: 8,
        }
    }
}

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
#[derive(Debug, Clone)]
pub enum SourceEvent {
    /// A pair.
    Pair(SourcePair),
    /// A note about the recording (reported, not fatal).
    Note(String),
    /// The recording was cut here (reported; everything before was sent).
    Truncated(String),
}

/// What the control stage tells a closed-loop source after each frame.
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
}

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

/// A writer of per-frame logs (Rerun, MCAP, ...), run in the sink stage.
pub trait FrameSink: Send {
    /// A short name for error messages.
    fn name(&self) -> &str;
    /// One frame, in order.
    fn frame(&mut self, outcome: &FrameOutcome) -> Result<(), String>;
    /// The end of the run, with the summary.
    fn finish(&mut self, summary: &Summary) -> Result<(), String>;
}

/// A failed run.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A stage failed.
    #[error("stage {stage} failed: {message}")]
    Stage {
        /// Which stage.
        stage: &'static str,
        /// Why.
        message: String,
    },
}

/// Per-stage timing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageStats {
    /// Stage name.
    pub name: &'static str,
    /// Frames through the stage.
    pub frames: usize,
    /// Median time per frame, ms.
    pub p50_ms: f64,
    /// 99th percentile of the time per frame, ms.
    pub p99_ms: f64,
}

/// What a run reports besides the summary.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The summary.
    pub summary: Summary,
    /// Per-stage timing.
    pub stages: Vec<StageStats>,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Pairs per second over the whole run.
    pub pairs_per_s: f64,
    /// Latency from a decoded pair to its decision: p50 and p99, ms.
    pub latency_ms: (f64, f64),
    /// Frames whose decision came later than their real-time deadline (with `realtime`).
    pub missed_deadlines: usize,
    /// Notes from the source.
    pub notes: Vec<String>,
    /// Where the recording was cut, if it was.
    pub truncated: Option<String>,
}

impl RunReport {
    /// The per-stage table as text.
    pub fn stage_table(&self) -> String {
        let mut s = format!("{:<10} {:>7} {:>10} {:>10}\n", "stage", "frames", "p50 ms", "p99 ms");
        for st in &self.stages {
            s += &format!(
                "{:<10} {:>7} {:>10.3} {:>10.3}\n",
                st.name, st.frames, st.p50_ms, st.p99_ms
            );
        }
        s += &format!(
            "{} pairs in {:.2} s: {:.1} pairs/s; decoded pair to decision p50 {:.3} ms, p99 {:.3} ms",
            self.summary.frames_total, self.wall_s, self.pairs_per_s, self.latency_ms.0, self.latency_ms.1
        );
        s
    }
}

/// What the run needs besides its source.
pub struct RunOptions {
    /// Configuration of every stage.
    pub config: AppConfig,
    /// Which controller.
    pub controller: ControllerKind,
    /// Hand-eye rotation of the recording.
    pub rig_from_robot: Matrix3<f64>,
    /// Image size (width, height).
    pub image_size_px: (u32, u32),
    /// Decode limits (size checks before decoding).
    pub limits: Limits,
    /// Replay at this rate (frames/s) instead of as fast as possible.
    pub realtime_fps: Option<f64>,
    /// Called after every frame reaches the sink (progress).
    pub progress: Option<Box<dyn Fn(u64) + Send + Sync>>,
}

struct Decoded {
    seq: u64,
    pair: SourcePair,
    images: Result<[Arc<RgbImage>; 2], String>,
    decoded_at: Instant,
}

struct Segmented {
    decoded: Decoded,
    detections: Result<MarkerDetections, String>,
}

enum ControlOut {
    Frame(Box<FrameOutcome>),
    End(CalibrationSummary),
}

fn decode_one(img: &SourceImage, limits: &Limits) -> Result<Arc<RgbImage>, String> {
    match img {
        SourceImage::Decoded(i) => Ok(Arc::clone(i)),
        SourceImage::Failed(reason) => Err(reason.clone()),
        SourceImage::Encoded(e) => decode_image(e, limits).map(Arc::new).map_err(|e| e.to_string()),
    }
}

fn percentile_ms(v: &mut [f64], q: f64) -> f64 {
    crate::stats::percentile(v, q)
}

fn stats(name: &'static str, mut v: Vec<f64>) -> StageStats {
    StageStats {
        name,
        frames: v.len(),
        p50_ms: percentile_ms(&mut v, 0.5),
        p99_ms: percentile_ms(&mut v, 0.99),
    }
}

/// Runs the pipeline. `source` runs on its own thread and sends [`SourceEvent`]s until it
/// is done or its channel closes; in a closed loop it also receives a [`Feedback`] after
/// every pair (pass `closed_loop = true`). `sinks` run in the sink stage.
pub fn run_pipeline<S>(
    source: S,
    closed_loop: bool,
    opts: RunOptions,
    mut sinks: Vec<Box<dyn FrameSink>>,
) -> Result<RunReport, PipelineError>
where
    S: FnOnce(Sender<SourceEvent>, Option<Receiver<Feedback>>) -> Result<(), String> + Send,
{
    let settings = opts.config.pipeline.clone();
    let cap = settings.channel_capacity.max(1);
    let (src_tx, src_rx) = bounded::<SourceEvent>(cap);
    let (dec_tx, dec_rx) = bounded::<Decoded>(cap);
    let (seg_tx, seg_rx) = bounded::<Segmented>(cap);
    let (ctl_tx, ctl_rx) = bounded::<ControlOut>(cap);
    let (fb_tx, fb_rx) = if closed_loop {
        let (t, r) = bounded::<Feedback>(cap);
        (Some(t), Some(r))
    } else {
        (None, None)
    };
    let (note_tx, note_rx) = crossbeam_channel::unbounded::<SourceEvent>();
    let start = Instant::now();
    let limits = opts.limits;
    let vision = opts.config.vision.clone();
    let realtime = opts.realtime_fps.filter(|f| *f > 0.0);

    std::thread::scope(|scope| {
        // Source.
        let source_handle = scope.spawn(move || -> Result<(), PipelineError> {
            source(src_tx, fb_rx).map_err(|message| PipelineError::Stage {
                stage: "source",
                message,
            })
        });
        // Sequencer + decode workers: the first worker to take an event numbers it. A
        // single numbering thread keeps `seq` in source order.
        let (seq_tx, seq_rx) = bounded::<(u64, SourcePair)>(cap);
        let sequencer = scope.spawn(move || {
            let mut seq = 0u64;
            for ev in src_rx {
                match ev {
                    SourceEvent::Pair(pair) => {
                        if let Some(fps) = realtime {
                            let due = start + Duration::from_secs_f64(seq as f64 / fps);
                            let now = Instant::now();
                            if due > now {
                                std::thread::sleep(due - now);
                            }
                        }
                        if seq_tx.send((seq, pair)).is_err() {
                            break;
                        }
                        seq += 1;
                    }
                    other => {
                        let _ = note_tx.send(other);
                    }
                }
            }
        });
        let mut decode_handles = Vec::new();
        for _ in 0..settings.decode_workers.max(1) {
            let rx = seq_rx.clone();
            let tx = dec_tx.clone();
            decode_handles.push(scope.spawn(move || {
                let mut times = Vec::new();
                for (seq, pair) in rx {
                    let t0 = Instant::now();
                    let left = decode_one(&pair.left, &limits);
                    let right = decode_one(&pair.right, &limits);
                    let images = match (left, right) {
                        (Ok(l), Ok(r)) => {
                            if l.dimensions() == r.dimensions() {
                                Ok([l, r])
                            } else {
                                Err(format!(
                                    "left image {:?} and right image {:?} differ in size",
                                    l.dimensions(),
                                    r.dimensions()
                                ))
                            }
                        }
                        (Err(e), _) | (_, Err(e)) => Err(e),
                    };
                    let decode_ms = t0.elapsed().as_secs_f64() * 1e3;
                    times.push(decode_ms);
                    if tx
                        .send(Decoded {
                            seq,
                            pair,
                            images,
                            decoded_at: Instant::now(),
                        })
                        .is_err()
                    {
                        break;
                    }
                }
                times
            }));
        }
        drop(seq_rx);
        drop(dec_tx);
        let mut segment_handles = Vec::new();
        for _ in 0..settings.segment_workers.max(1) {
            let rx = dec_rx.clone();
            let tx = seg_tx.clone();
            let vision = vision.clone();
            segment_handles.push(scope.spawn(move || {
                let mut times = Vec::new();
                for decoded in rx {
                    let t0 = Instant::now();
                    let detections = match &decoded.images {
                        Ok([l, r]) => detect_markers(l, r, &vision).map_err(|e| e.to_string()),
                        Err(e) => Err(e.clone()),
                    };
                    let segment_ms = t0.elapsed().as_secs_f64() * 1e3;
                    if decoded.images.is_ok() {
                        times.push(segment_ms);
                    }
                    if tx.send(Segmented { decoded, detections }).is_err() {
                        break;
                    }
                }
                times
            }));
        }
        drop(dec_rx);
        drop(seg_tx);
        // Control: re-order, then the stateful part.
        let ctl_cfg = opts.config.clone();
        let kind = opts.controller;
        let rig_from_robot = opts.rig_from_robot;
        let image_size = opts.image_size_px;
        let keep_images = !sinks.is_empty();
        let control = scope.spawn(move || -> (Vec<f64>, Vec<f64>, usize) {
            let mut controller = MixedController::new(
                kind,
                ctl_cfg.control.clone(),
                ctl_cfg.calibration.clone(),
                rig_from_robot,
                image_size,
            );
            let mut pending: BTreeMap<u64, Segmented> = BTreeMap::new();
            let mut next = 0u64;
            let mut times = Vec::new();
            let mut latencies = Vec::new();
            let mut missed = 0usize;
            let mut calibration: Option<Arc<CalibrationEstimate>> = None;
            'outer: for item in seg_rx {
                pending.insert(item.decoded.seq, item);
                while let Some(item) = pending.remove(&next) {
                    let t0 = Instant::now();
                    let Segmented { decoded, detections } = item;
                    let Decoded {
                        seq,
                        pair,
                        images,
                        decoded_at,
                    } = decoded;
                    let mut outcome = FrameOutcome {
                        seq,
                        frame: pair.frame,
                        t_s: pair.t_s,
                        robot_mm: pair.robot_mm,
                        // The images travel on only when a log writer will use them.
                        images: if keep_images { images.ok() } else { None },
                        detections: detections.as_ref().ok().copied(),
                        decision: None,
                        calibration: None,
                        truth: pair.truth,
                        summary: FrameSummary::skipped(pair.frame, ""),
                    };
                    outcome.summary = match (&detections, pair.robot_mm) {
                        (Err(reason), _) => FrameSummary::skipped(pair.frame, reason.clone()),
                        (Ok(_), None) => FrameSummary::skipped(pair.frame, "no robot reading"),
                        (Ok(det), Some(robot)) if robot.iter().all(|x| x.is_finite()) => {
                            let obs = det.pixels();
                            let decision = controller.on_frame(pair.frame, &obs, robot);
                            let summary = FrameSummary::used(pair.frame, &obs, &decision);
                            outcome.decision = Some(decision);
                            summary
                        }
                        (Ok(_), Some(_)) => FrameSummary::skipped(pair.frame, "robot reading is not finite"),
                    };
                    if let Some(est) = controller.calibration() {
                        let fresh = calibration.as_ref().is_none_or(|c| !same_estimate(c, est));
                        if fresh {
                            calibration = Some(Arc::new(est.clone()));
                        }
                    }
                    outcome.calibration = calibration.clone();
                    let elapsed = t0.elapsed().as_secs_f64() * 1e3;
                    times.push(elapsed);
                    latencies.push(decoded_at.elapsed().as_secs_f64() * 1e3);
                    if let Some(fps) = realtime {
                        let deadline = start + Duration::from_secs_f64((seq + 1) as f64 / fps);
                        if Instant::now() > deadline {
                            missed += 1;
                        }
                    }
                    if let Some(tx) = &fb_tx {
                        let d = outcome.decision.as_ref();
                        let fb = Feedback {
                            seq,
                            command_robot_mm: d.and_then(|d| d.command_robot_mm),
                            arrived: d.is_some_and(|d| d.arrived),
                            used: d.is_some(),
                        };
                        if tx.send(fb).is_err() {
                            // The closed-loop source has finished.
                        }
                    }
                    if ctl_tx.send(ControlOut::Frame(Box::new(outcome))).is_err() {
                        break 'outer;
                    }
                    next += 1;
                }
            }
            let cal = CalibrationSummary::latest_valid(controller.calibrator());
            let _ = ctl_tx.send(ControlOut::End(cal));
            drop(fb_tx);
            (times, latencies, missed)
        });
        // Sink (this thread).
        let mut frames = Vec::new();
        let mut sink_times = Vec::new();
        let mut calibration = None;
        let mut sink_error: Option<PipelineError> = None;
        for out in ctl_rx.iter() {
            match out {
                ControlOut::Frame(outcome) => {
                    let t0 = Instant::now();
                    if sink_error.is_none() {
                        for s in sinks.iter_mut() {
                            if let Err(message) = s.frame(&outcome) {
                                sink_error = Some(PipelineError::Stage {
                                    stage: "sink",
                                    message: format!("{}: {message}", s.name()),
                                });
                                break;
                            }
                        }
                    }
                    if sink_error.is_some() {
                        break; // closing the channel stops the stages upstream
                    }
                    if let Some(p) = &opts.progress {
                        p(outcome.seq + 1);
                    }
                    frames.push(outcome.summary);
                    sink_times.push(t0.elapsed().as_secs_f64() * 1e3);
                }
                ControlOut::End(cal) => calibration = Some(cal),
            }
        }
        drop(ctl_rx);
        let source_result = source_handle.join();
        let _ = sequencer.join();
        let decode_times: Vec<f64> = decode_handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect();
        let segment_times: Vec<f64> = segment_handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect();
        let (control_times, latencies, missed) = control.join().unwrap_or_default();
        if let Some(e) = sink_error {
            return Err(e);
        }
        match source_result {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(PipelineError::Stage {
                    stage: "source",
                    message: "thread panicked".into(),
                });
            }
        }
        let Some(calibration) = calibration else {
            return Err(PipelineError::Stage {
                stage: "control",
                message: "ended without a final state".into(),
            });
        };
        let summary = Summary::new(frames, calibration);
        for s in sinks.iter_mut() {
            s.finish(&summary).map_err(|message| PipelineError::Stage {
                stage: "sink",
                message: format!("{}: {message}", s.name()),
            })?;
        }
        let wall_s = start.elapsed().as_secs_f64();
        let mut notes = Vec::new();
        let mut truncated = None;
        for ev in note_rx.try_iter() {
            match ev {
                SourceEvent::Note(n) => notes.push(n),
                SourceEvent::Truncated(t) => truncated = Some(t),
                SourceEvent::Pair(_) => {}
            }
        }
        let mut lat = latencies;
        let n = summary.frames_total;
        Ok(RunReport {
            stages: vec![
                stats("decode", decode_times),
                stats("segment", segment_times),
                stats("control", control_times),
                stats("sink", sink_times),
            ],
            wall_s,
            pairs_per_s: n as f64 / wall_s.max(1e-9),
            latency_ms: (percentile_ms(&mut lat, 0.5), percentile_ms(&mut lat, 0.99)),
            missed_deadlines: missed,
            notes,
            truncated,
            summary,
        })
    })
}

fn same_estimate(a: &CalibrationEstimate, b: &CalibrationEstimate) -> bool {
    a.p == b.p
        && a.stations == b.stations
        && a.invalidity == b.invalidity
        && a.rms_residual_px.to_bits() == b.rms_residual_px.to_bits()
}

/// A source that reads a recording: sends every pair with its images still encoded.
pub fn recording_source(
    recording: crate::recording::Recording,
) -> impl FnOnce(Sender<SourceEvent>, Option<Receiver<Feedback>>) -> Result<(), String> + Send {
    move |tx, _| {
        use crate::recording::{RecordingEvent, RecordingSource};
        let truth: std::collections::HashMap<u64, TruthFrame> = recording
            .truth()
            .map(|t| t.frames.iter().map(|f| (f.frame, *f)).collect())
            .unwrap_or_default();
        for ev in recording {
            let out = match ev {
                RecordingEvent::Frame(raw) => SourceEvent::Pair(SourcePair {
                    frame: raw.frame,
                    t_s: raw.t_s,
                    robot_mm: raw.robot_mm,
                    truth: truth.get(&raw.frame).cloned(),
                    left: raw
                        .left
                        .map_or_else(|e| SourceImage::Failed(e.to_string()), SourceImage::Encoded),
                    right: raw
                        .right
                        .map_or_else(|e| SourceImage::Failed(e.to_string()), SourceImage::Encoded),
                }),
                RecordingEvent::Note(n) => SourceEvent::Note(n),
                RecordingEvent::Truncated(t) => SourceEvent::Truncated(t),
            };
            if tx.send(out).is_err() {
                break; // downstream stopped
            }
        }
        Ok(())
    }
}

/// Processes a recording end to end (`stereoservo process`).
pub fn process_recording(
    path: &std::path::Path,
    config: AppConfig,
    realtime: bool,
    sinks: Vec<Box<dyn FrameSink>>,
    progress: Option<Box<dyn Fn(u64) + Send + Sync>>,
) -> Result<RunReport, ProcessError> {
    use crate::recording::RecordingSource;
    let recording = crate::recording::open_recording(path)?;
    let meta = recording.meta().clone();
    let opts = RunOptions {
        config,
        controller: ControllerKind::Mixed,
        rig_from_robot: meta.rig_from_robot,
        image_size_px: (meta.image_width, meta.image_height),
        limits: recording.limits(),
        realtime_fps: realtime.then_some(meta.fps),
        progress,
    };
    Ok(run_pipeline(recording_source(recording), false, opts, sinks)?)
}

/// Why `process` failed.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The recording could not be opened (exit code 2).
    #[error(transparent)]
    Recording(#[from] crate::recording::RecordingError),
    /// The run failed (exit code 1).
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}
