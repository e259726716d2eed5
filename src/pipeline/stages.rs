//! The pipeline's processing stages, each a struct built from its own configuration with
//! one `process` method, testable alone: [`DecodeStage`] (encoded images → RGB),
//! [`SegmentStage`] (RGB pair → every scored marker candidate, stateless) and
//! [`ControlStage`] (candidates and the robot reading → the markers chosen with the
//! temporal and size rules, the self-calibration and the mixed controller's decision).

use std::sync::Arc;

use image::RgbImage;
use nalgebra::{Matrix3, Vector3};

use super::FrameOutcome;
use super::side_worker::SideWorker;
use super::source::{Feedback, SourceImage, SourcePair};
use crate::calibration::{CalibrationConfig, CalibrationEstimate};
use crate::codec::{FrameIssue, Limits, decode_image_owned};
use crate::control::{ControlConfig, ControllerKind, MixedController};
use crate::model::PixelUv;
use crate::recording::BufferPool;
use crate::summary::{CalibrationSummary, FrameSummary};
use crate::vision::{
    Blob, FrameCandidates, ImageCandidates, MAX_HISTORY_FRAMES, MarkerDetections, MarkerTracker, MotionModel,
    TrackInput, VisionConfig,
};

/// A decoded stereo pair (left, right).
pub type ImagePair = [Arc<RgbImage>; 2];

/// `f` of the left and of the right item; with `on_two_threads` the right one runs on a
/// scoped second thread while the calling thread does the left (a panic in either reaches
/// the caller, as it would on one thread). For a closed-loop source, which has one pair in
/// flight, this halves a stage's latency on two cores; a throughput run keeps one thread
/// per pair and its workers busy on other pairs.
pub fn both_sides<I: Send, T: Send>(on_two_threads: bool, [left, right]: [I; 2], f: impl Fn(I) -> T + Sync) -> [T; 2] {
    if !on_two_threads {
        return [f(left), f(right)];
    }
    std::thread::scope(|s| {
        let right = s.spawn(|| f(right));
        let left = f(left);
        match right.join() {
            Ok(right) => [left, right],
            Err(payload) => std::panic::resume_unwind(payload),
        }
    })
}

/// Decodes both images of a pair, checking their size before decoding.
#[derive(Debug, Clone)]
pub struct DecodeStage {
    limits: Limits,
    on_two_threads: bool,
}

impl DecodeStage {
    /// A decoder that refuses images beyond `limits`.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            on_two_threads: false,
        }
    }

    /// The same decoder, decoding the right image on a second thread (see [`both_sides`]).
    pub fn on_two_threads(self, yes: bool) -> Self {
        Self {
            on_two_threads: yes,
            ..self
        }
    }

    fn one(&self, img: SourceImage) -> Result<Arc<RgbImage>, FrameIssue> {
        match img {
            SourceImage::Decoded(i) => Ok(i),
            SourceImage::Failed(reason) => Err(FrameIssue::new(reason)),
            SourceImage::Encoded(e) => decode_image_owned(e, &self.limits).map(Arc::new),
        }
    }

    /// Both images, or why the pair cannot be used (the skip reason). The pair gives its
    /// images up (raw pixels move into the decoded image, not copied); they are left
    /// [`SourceImage::Failed`] with an empty reason.
    pub fn process(&self, pair: &mut SourcePair) -> Result<ImagePair, FrameIssue> {
        let take = |img: &mut SourceImage| std::mem::replace(img, SourceImage::Failed(String::new()));
        let images = [take(&mut pair.left), take(&mut pair.right)];
        let [left, right] = both_sides(self.on_two_threads, images, |img| self.one(img));
        match (left, right) {
            (Ok(l), Ok(r)) if l.dimensions() == r.dimensions() => Ok([l, r]),
            (Ok(l), Ok(r)) => Err(FrameIssue(format!(
                "left image {:?} and right image {:?} differ in size",
                l.dimensions(),
                r.dimensions()
            ))),
            (Err(e), _) | (_, Err(e)) => Err(e),
        }
    }
}

/// Finds every candidate of the two markers in both images ([`FrameCandidates::of`]);
/// the choice among them is the control stage's, in frame order.
#[derive(Debug, Clone)]
pub struct SegmentStage {
    vision: Arc<VisionConfig>,
    /// The persistent thread the right image is searched on, when the stage has one pair
    /// in flight (see [`SegmentStage::on_two_threads`]).
    side: Option<Arc<SideWorker>>,
}

impl SegmentStage {
    /// A segmenter with the colour classes and blob limits of `vision`.
    pub fn new(vision: VisionConfig) -> Self {
        Self {
            vision: Arc::new(vision),
            side: None,
        }
    }

    /// The same segmenter, searching the right image on a persistent second thread while
    /// the calling one searches the left (the same candidates, sooner: for a closed loop,
    /// which has one pair in flight and a core to spare). When no thread can be started it
    /// stays on one.
    pub fn on_two_threads(self, yes: bool) -> Self {
        Self {
            side: if yes {
                SideWorker::start("segment-right").map(Arc::new)
            } else {
                None
            },
            ..self
        }
    }

    /// The candidates of both markers in both images.
    pub fn process(&self, images: &ImagePair) -> Result<FrameCandidates, FrameIssue> {
        let [l, r] = images;
        let right = self.side.as_ref().map(|side| {
            let (image, vision) = (Arc::clone(r), Arc::clone(&self.vision));
            side.submit(move || ImageCandidates::of(&image, &vision))
        });
        let left = ImageCandidates::of(l, &self.vision);
        let right = match right {
            Some(pending) => pending.wait(),
            None => ImageCandidates::of(r, &self.vision),
        };
        Ok(FrameCandidates::from_sides(left, right, &self.vision))
    }
}

/// What the control stage is built from.
#[derive(Debug, Clone)]
pub struct ControlStageConfig {
    /// Which controller.
    pub controller: ControllerKind,
    /// Control laws.
    pub control: ControlConfig,
    /// Self-calibration.
    pub calibration: CalibrationConfig,
    /// The stated hand-eye rotation of the recording; `None` when it is unknown.
    pub rig_from_robot: Option<Matrix3<f64>>,
    /// Image size (width, height), px.
    pub image_size_px: (u32, u32),
    /// Whether `image_size_px` is provisional: the stage is rebuilt for the first
    /// decoded pair's size when it differs (a live run started before its first frame).
    pub size_from_first_images: bool,
    /// Whether the decoded images travel on in the outcome (only a log writer uses them).
    pub keep_images: bool,
    /// The vision settings the candidates were found with (ambiguity ratio).
    pub vision: VisionConfig,
    /// How late the robot's readings are, s, when known (`[recording] robot_lag_s`);
    /// `None`: found from the moves.
    pub robot_lag_s: Option<f64>,
}

/// One frame as it reaches the control stage: the pair, its images and its marker
/// candidates (or why each is missing).
pub struct ControlInput {
    /// Position in the run, from 0.
    pub seq: u64,
    /// The pair as the source sent it.
    pub pair: SourcePair,
    /// The decoded images.
    pub images: Result<ImagePair, FrameIssue>,
    /// The candidates of the markers.
    pub candidates: Result<FrameCandidates, FrameIssue>,
}

/// The stateful part of the run, in frame order: the choice of the markers among the
/// candidates ([`MarkerTracker`]), self-calibration and the mixed controller (Fig. 4 of
/// the paper), one frame at a time.
pub struct ControlStage {
    controller: MixedController,
    calibration: Option<Arc<CalibrationEstimate>>,
    keep_images: bool,
    tracker: MarkerTracker,
    vision: VisionConfig,
    /// The rotation the tracker predicts Q's image motion with: the stated one, the
    /// identity when it is unknown (a wrong prediction only costs the region of interest:
    /// the whole-image rules decide then).
    rig_from_robot: Matrix3<f64>,
    nominal: MotionModel,
    /// The configuration to rebuild from at the first decoded pair, when the size given
    /// was provisional (taken at that pair).
    provisional: Option<ControlStageConfig>,
    /// Where the images' buffers go when no log writer keeps them.
    recycle: Option<Arc<BufferPool>>,
    /// The frames since the first one whose end-effector was chosen provisionally, until
    /// motion decides it.
    span: Option<ProvisionalSpan>,
    /// The given lag of the robot's readings, s.
    robot_lag_s: Option<f64>,
    /// The first frame's number and time, s.
    first_frame_time: Option<(u64, f64)>,
    /// The latest frame's number and time, s (after the first).
    last_frame_time: Option<(u64, f64)>,
}

/// The frames given to the controller since the end-effector was first chosen
/// provisionally (among same-hue points, before motion could tell them apart): when
/// motion decides it and a frame had another point, the controller is rebuilt from its
/// state before the span with the decided mark's points, so that no wrong station stays
/// in the calibration window.
struct ProvisionalSpan {
    /// The controller before the span's first frame.
    before: MixedController,
    /// The frames it was given since: (position, frame, robot reading, blobs).
    frames: Vec<(u64, u64, Vector3<f64>, MarkerDetections)>,
}

impl ControlStage {
    /// A controller in its initial state.
    pub fn new(cfg: ControlStageConfig) -> Self {
        let provisional = cfg.size_from_first_images.then(|| cfg.clone());
        let (w, h) = cfg.image_size_px;
        let nominal = MotionModel::Nominal {
            ku_px: cfg.control.nominal.ku_px,
            depth_mm: cfg.control.nominal.target_depth_mm,
            centre_px: PixelUv::new(0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0)),
        };
        Self {
            controller: MixedController::new(
                cfg.controller,
                cfg.control,
                cfg.calibration,
                cfg.rig_from_robot,
                cfg.image_size_px,
            ),
            calibration: None,
            keep_images: cfg.keep_images,
            tracker: MarkerTracker::new(),
            vision: cfg.vision,
            rig_from_robot: cfg.rig_from_robot.unwrap_or_else(Matrix3::identity),
            nominal,
            provisional,
            recycle: None,
            span: None,
            robot_lag_s: cfg.robot_lag_s,
            first_frame_time: None,
            last_frame_time: None,
        }
    }

    /// Notes frame `frame`'s time: the first and the latest frame's, and at the second
    /// frame (before its reading, the first that can belong to an earlier image) a given
    /// lag of the robot's readings in frames of the period the two give.
    fn note_time(&mut self, frame: u64, t_s: f64) {
        if !t_s.is_finite() {
            return;
        }
        let Some((f0, t0)) = self.first_frame_time else {
            self.first_frame_time = Some((frame, t_s));
            return;
        };
        if frame <= f0 || t_s <= t0 {
            return;
        }
        // The given lag is set at the second frame, the first with a last time.
        if self.last_frame_time.replace((frame, t_s)).is_none()
            && let Some(lag) = self.robot_lag_s
        {
            let period = (t_s - t0) / (frame - f0) as f64;
            self.controller.set_robot_lag_frames((lag / period).round() as usize);
        }
    }

    /// The frame period, s: the mean over the frames seen (a recording's own, a live
    /// run's as the stamps came), 1/25 s before two frames.
    fn frame_period_s(&self) -> f64 {
        match (self.first_frame_time, self.last_frame_time) {
            (Some((f0, t0)), Some((f1, t1))) => (t1 - t0) / (f1 - f0) as f64,
            _ => 1.0 / crate::recording::FRAME_RATE_HZ,
        }
    }

    /// Gives each frame's image buffers back to `pool` once the frame is decided, when no
    /// log writer keeps the images (and nothing else holds them).
    pub fn recycling_into(mut self, pool: Option<Arc<BufferPool>>) -> Self {
        self.recycle = pool;
        self
    }

    /// The images of a decided frame: kept for the log writers, else their buffers given
    /// back to the pool (when there is one).
    fn release(&self, images: Result<ImagePair, FrameIssue>) -> Option<ImagePair> {
        if self.keep_images {
            return images.ok();
        }
        if let (Some(pool), Ok(images)) = (&self.recycle, images) {
            for image in images {
                if let Ok(image) = Arc::try_unwrap(image) {
                    pool.give(image.into_raw());
                }
            }
        }
        None
    }

    /// At the first decoded pair of a run whose size was provisional: rebuilt for the
    /// pair's size if it differs (nothing has been learnt yet).
    fn settle_size(&mut self, images: &Result<ImagePair, FrameIssue>) {
        let Ok([left, _]) = images else { return };
        let Some(cfg) = self.provisional.take() else { return };
        if left.dimensions() != cfg.image_size_px {
            let recycle = self.recycle.take();
            *self = Self::new(ControlStageConfig {
                image_size_px: left.dimensions(),
                size_from_first_images: false,
                ..cfg
            })
            .recycling_into(recycle);
        }
    }

    /// The markers of the frame `seq` chosen among `candidates` with the rules learnt so
    /// far: the prediction mapped through the valid calibration in force, else the
    /// nominal rig; and whether the end-effector's choice is provisional. At the frame
    /// motion decides the end-effector, the frames of the provisional span are recomputed
    /// from the decided mark's points when any had another.
    fn choose(
        &mut self,
        seq: u64,
        robot_mm: Option<Vector3<f64>>,
        candidates: &Result<FrameCandidates, FrameIssue>,
    ) -> (Result<MarkerDetections, FrameIssue>, bool) {
        let cands = match candidates {
            Ok(c) => c,
            Err(e) => return (Err(e.clone()), false),
        };
        let motion = match self.calibration.as_ref().and_then(|c| c.valid_p()) {
            Some(p) => MotionModel::Calibrated(*p),
            None => self.nominal,
        };
        let input = TrackInput {
            seq,
            robot_mm: robot_mm.filter(|r| r.iter().all(|x| x.is_finite())),
            // The rotation in force (estimated, found from the first motions, or stated).
            rig_from_robot: self.controller.rotation_in_force().unwrap_or(self.rig_from_robot),
            motion,
        };
        let choice = self.tracker.choose_frame(cands, &input, &self.vision);
        if let Some(track) = &choice.end_effector_correction {
            self.correct_span(track);
        }
        let provisional = choice.end_effector_provisional && choice.detections.is_ok();
        if provisional && self.span.is_none() {
            self.span = Some(ProvisionalSpan {
                before: self.controller.clone(),
                frames: Vec::new(),
            });
        }
        (choice.detections.map_err(|e| FrameIssue(e.to_string())), provisional)
    }

    /// Ends the provisional span at the frame motion decided the end-effector, whose
    /// points on the earlier frames are `track` (by position): when a frame of the span
    /// had another point, the controller is rebuilt from its state before the span with
    /// the frames of the span the decided mark was seen on, with its points.
    fn correct_span(&mut self, track: &[(u64, [Blob; 2])]) {
        let Some(span) = self.span.take() else { return };
        let mark_at = |seq: u64| track.iter().find(|(s, _)| *s == seq).map(|(_, b)| *b);
        let agrees = span.frames.iter().all(|(seq, _, _, det)| {
            mark_at(*seq).is_some_and(|[l, r]| {
                l.centroid == det.end_effector_left.centroid && r.centroid == det.end_effector_right.centroid
            })
        });
        if agrees {
            return;
        }
        let mut controller = span.before;
        for (seq, frame, robot, det) in span.frames {
            if let Some([l, r]) = mark_at(seq) {
                let det = MarkerDetections {
                    end_effector_left: l,
                    end_effector_right: r,
                    ..det
                };
                controller.on_frame(frame, &det.pixels(), robot);
            }
        }
        self.controller = controller;
        // What is in force now is the recomputed estimate (none is not a rig change).
        self.calibration = self.controller.calibration().cloned().map(Arc::new);
    }

    /// The frame's outcome: its decision when it is usable, else its skip reason.
    pub fn process(&mut self, input: ControlInput) -> FrameOutcome {
        let ControlInput {
            seq,
            pair,
            images,
            candidates,
        } = input;
        self.settle_size(&images);
        self.note_time(pair.frame, pair.t_s);
        let (detections, provisional) = self.choose(seq, pair.robot_mm, &candidates);
        let mut outcome = FrameOutcome {
            seq,
            frame: pair.frame,
            t_s: pair.t_s,
            robot_mm: pair.robot_mm,
            images: self.release(images),
            detections: detections.as_ref().ok().copied(),
            decision: None,
            calibration: None,
            truth: pair.truth,
            summary: FrameSummary::skipped(pair.frame, ""),
        };
        outcome.summary = match (&detections, pair.robot_mm) {
            (Err(reason), robot) => {
                // Only a mark the image border clips has left the view; a hidden one (an
                // occlusion, a bad image) is waited for.
                let out_of_view = reason.0.contains("clipped by the image border");
                let back = robot
                    .filter(|r| out_of_view && r.iter().all(|x| x.is_finite()))
                    .and_then(|_| self.controller.on_lost());
                match back {
                    // The last move carried a mark out of view: move back by it.
                    Some(u) => {
                        let mut s =
                            FrameSummary::skipped(pair.frame, format!("{}; moving back by the last move", reason.0));
                        s.mode = crate::control::Mode::Ibvs;
                        s.command_robot_mm = Some([u.x, u.y, u.z]);
                        outcome.decision = Some(crate::control::Decision::moving_back(u));
                        s
                    }
                    None => FrameSummary::skipped(pair.frame, reason.0.clone()),
                }
            }
            (Ok(_), None) => FrameSummary::skipped(pair.frame, "no robot reading"),
            (Ok(det), Some(robot)) if robot.iter().all(|x| x.is_finite()) => {
                let obs = det.pixels();
                let decision = self.controller.on_frame(pair.frame, &obs, robot);
                if let Some(span) = &mut self.span {
                    if span.frames.len() < MAX_HISTORY_FRAMES {
                        span.frames.push((seq, pair.frame, robot, *det));
                    } else {
                        // Too long to correct: what was chosen stays.
                        self.span = None;
                    }
                }
                let mut summary = FrameSummary::used(pair.frame, &obs, &decision);
                summary.end_effector_provisional = provisional;
                outcome.decision = Some(decision);
                summary
            }
            (Ok(_), Some(_)) => FrameSummary::skipped(pair.frame, "robot reading is not finite"),
        };
        match self.controller.calibration() {
            Some(est) if self.calibration.as_ref().is_none_or(|c| !same_estimate(c, est)) => {
                self.calibration = Some(Arc::new(est.clone()));
            }
            Some(_) => {}
            // Dropped (the rig moved): nothing is in force until the next estimate, and the
            // markers' tracks and sizes are forgotten.
            None => {
                if self.calibration.take().is_some() {
                    self.tracker.forget();
                    self.span = None;
                }
            }
        }
        outcome.calibration = self.calibration.clone();
        outcome
    }

    /// The calibration part of the summary at the end of the run.
    pub fn finish(&self) -> CalibrationSummary {
        let mut summary = CalibrationSummary::latest_valid(self.controller.calibrator());
        // In seconds, to the microsecond (the frame period from the frames' times).
        let period = self.frame_period_s();
        summary.robot_lag_s = self
            .controller
            .robot_lag_frames()
            .map(|l| (l as f64 * period * 1e6).round() / 1e6);
        summary
    }
}

/// What a closed-loop source is told about an outcome.
pub fn feedback_of(outcome: &FrameOutcome) -> Feedback {
    let d = outcome.decision.as_ref();
    Feedback {
        seq: outcome.seq,
        command_robot_mm: d.and_then(|d| d.command_robot_mm),
        arrived: d.is_some_and(|d| d.arrived),
        used: outcome.summary.skipped.is_none(),
        mode: outcome.summary.mode,
        calibration_valid: outcome.calibration.as_ref().is_some_and(|c| c.is_valid()),
        skipped: outcome.summary.skipped.clone(),
    }
}

fn same_estimate(a: &CalibrationEstimate, b: &CalibrationEstimate) -> bool {
    a.p == b.p
        && a.stations == b.stations
        && a.invalidity == b.invalidity
        && a.rms_residual_px.to_bits() == b.rms_residual_px.to_bits()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{CompressedFormat, EncodedImage};
    use nalgebra::Vector3;

    #[test]
    fn both_sides_on_two_threads_gives_the_same_results_in_order_and_passes_a_panic_on() {
        let f = |x: &u64| (0..=*x).sum::<u64>();
        assert_eq!(both_sides(true, [&10, &1000], f), both_sides(false, [&10, &1000], f));
        assert_eq!(both_sides(true, [&3, &4], f), [6, 10]);
        let caught = std::panic::catch_unwind(|| {
            both_sides(true, [&1u64, &2], |x: &u64| {
                assert!(*x != 2, "right side fails");
                *x
            })
        });
        assert!(caught.is_err());
    }

    fn pair(left: SourceImage, right: SourceImage, robot: Option<Vector3<f64>>) -> SourcePair {
        SourcePair {
            frame: 7,
            t_s: 0.28,
            robot_mm: robot,
            left,
            right,
            truth: None,
        }
    }

    fn grey(w: u32, h: u32) -> SourceImage {
        SourceImage::Decoded(Arc::new(RgbImage::from_pixel(w, h, image::Rgb([90, 90, 90]))))
    }

    #[test]
    fn decode_stage_reports_the_failing_side_and_size_mismatches() {
        let stage = DecodeStage::new(Limits::default());
        assert!(stage.process(&mut pair(grey(8, 6), grey(8, 6), None)).is_ok());
        let e = stage.process(&mut pair(grey(8, 6), grey(6, 8), None)).unwrap_err().0;
        assert!(e.contains("differ in size"), "{e}");
        let e = stage
            .process(&mut pair(
                grey(8, 6),
                SourceImage::Failed("right image: missing file".into()),
                None,
            ))
            .unwrap_err();
        assert_eq!(e.0, "right image: missing file");
        let corrupt = SourceImage::Encoded(EncodedImage::Compressed {
            format: CompressedFormat::Png,
            bytes: vec![0x89, b'P', b'N', b'G', 0, 0],
            source: "left image a.png".into(),
        });
        let e = stage.process(&mut pair(corrupt, grey(8, 6), None)).unwrap_err().0;
        assert!(e.contains("a.png"), "{e}");
        // Raw pixels move into the decoded image: the same allocation, not a copy.
        let pixels = vec![7u8; 8 * 6 * 3];
        let at = pixels.as_ptr();
        let raw = |pixels| {
            SourceImage::Encoded(EncodedImage::Rgb8 {
                width: 8,
                height: 6,
                pixels,
                source: "left image".into(),
            })
        };
        let mut p = pair(raw(pixels), grey(8, 6), None);
        let [l, _] = stage.process(&mut p).expect("decodes");
        assert_eq!(l.as_raw().as_ptr(), at);
        let e = stage
            .process(&mut pair(raw(vec![0; 10]), grey(8, 6), None))
            .unwrap_err()
            .0;
        assert_eq!(e, "left image: 10 bytes of pixels do not fill 8×6 rgb8");
    }

    #[test]
    fn segment_stage_skips_an_empty_scene_with_a_reason() {
        let stage = SegmentStage::new(VisionConfig::default());
        let SourceImage::Decoded(img) = grey(64, 48) else {
            unreachable!()
        };
        let cands = stage.process(&[Arc::clone(&img), img]).unwrap();
        let e = cands.choose_whole_image(&VisionConfig::default()).unwrap_err();
        assert!(!e.to_string().is_empty());
    }

    /// The default control stage for images of `image_size_px`.
    fn stage_config(image_size_px: (u32, u32), size_from_first_images: bool, keep_images: bool) -> ControlStageConfig {
        ControlStageConfig {
            controller: ControllerKind::Mixed,
            control: ControlConfig::default(),
            calibration: CalibrationConfig::default(),
            rig_from_robot: Some(Matrix3::identity()),
            image_size_px,
            size_from_first_images,
            keep_images,
            vision: VisionConfig::default(),
            robot_lag_s: None,
        }
    }

    #[test]
    fn a_provisional_size_is_replaced_by_the_first_decoded_pair_s() {
        let cfg = |provisional| stage_config((640, 480), provisional, false);
        let centre = |st: &ControlStage| match st.nominal {
            MotionModel::Nominal { centre_px, .. } => (centre_px.u, centre_px.v),
            MotionModel::Calibrated(_) => panic!("no calibration yet"),
        };
        let small = || Arc::new(RgbImage::new(320, 240));
        let mut stage = ControlStage::new(cfg(true));
        // A pair that did not decode settles nothing; the first decoded one does, once.
        stage.settle_size(&Err(FrameIssue::new("left image: corrupt")));
        assert_eq!(centre(&stage), (319.5, 239.5));
        stage.settle_size(&Ok([small(), small()]));
        assert_eq!(centre(&stage), (159.5, 119.5));
        stage.settle_size(&Ok([
            Arc::new(RgbImage::new(640, 480)),
            Arc::new(RgbImage::new(640, 480)),
        ]));
        assert_eq!(centre(&stage), (159.5, 119.5));
        // A known size is kept whatever the images.
        let mut known = ControlStage::new(cfg(false));
        known.settle_size(&Ok([small(), small()]));
        assert_eq!(centre(&known), (319.5, 239.5));
    }

    #[test]
    fn a_decided_frame_gives_its_buffers_back_unless_a_writer_keeps_them_or_another_holds_one() {
        let cfg = |keep_images| stage_config((64, 48), true, keep_images);
        let image = || Arc::new(RgbImage::new(64, 48));
        let pool = BufferPool::new();
        // settled to the first pair's size on the way: the pool is kept through the rebuild
        let mut stage = ControlStage::new(cfg(false)).recycling_into(Some(Arc::clone(&pool)));
        stage.settle_size(&Ok([Arc::new(RgbImage::new(32, 24)), image()]));
        let (left, right) = (image(), image());
        let ptrs = [left.as_raw().as_ptr(), right.as_raw().as_ptr()];
        assert!(stage.release(Ok([left, right])).is_none());
        assert_eq!(pool.held(), (2, 2 * 64 * 48 * 3));
        let back = pool.take(10);
        assert!(ptrs.contains(&back.as_ptr()), "an image's own allocation comes back");
        pool.give(back);
        // an image still held elsewhere (a sink, a worker) is left to its holder
        let held = image();
        assert!(stage.release(Ok([Arc::clone(&held), image()])).is_none());
        assert_eq!(pool.held().0, 3, "only the image nothing else holds");
        // a log writer keeps the images: nothing is given back
        let keeping = ControlStage::new(cfg(true)).recycling_into(Some(Arc::clone(&pool)));
        assert!(keeping.release(Ok([image(), image()])).is_some());
        assert_eq!(pool.held().0, 3);
    }

    /// A grey pair with discs (left-view u, v, radius, rgb) at a disparity of 60 px.
    fn discs(discs: &[(f64, f64, f64, [u8; 3])]) -> ImagePair {
        let draw = |du: f64| {
            let mut img = RgbImage::from_pixel(640, 480, image::Rgb([100, 100, 100]));
            for (x, y, p) in img.enumerate_pixels_mut() {
                for &(u, v, r, rgb) in discs {
                    if (x as f64 - u - du).hypot(y as f64 - v) <= r {
                        *p = image::Rgb(rgb);
                    }
                }
            }
            Arc::new(img)
        };
        [draw(0.0), draw(-60.0)]
    }

    #[test]
    fn a_wrong_provisional_end_effector_leaves_no_station_in_the_calibration_window() {
        // A still red ball larger than the mark: before the robot moves the rules take
        // it, provisionally; at the first move the mark (which moves by the nominal rig's
        // prediction: 60 px for 90 mm at ku 1000 px, depth 1500 mm) is decided, and the
        // first station is recomputed with it. Before the fix the window's first station
        // held the ball.
        let mut cfg = stage_config((640, 480), false, false);
        cfg.control.nominal.ku_px = 1000.0;
        cfg.control.nominal.target_depth_mm = 1500.0;
        cfg.control.frames_per_step = 3;
        let mut stage = ControlStage::new(cfg);
        let yellow = (420.0, 200.0, 40.0, [230, 200, 30]);
        let ball = (470.0, 380.0, 32.0, [200, 25, 25]);
        let mark = |du: f64| (210.0 + du, 240.0, 20.0, [200, 25, 25]);
        let segment = SegmentStage::new(VisionConfig::default());
        let mut feed = |seq: u64, robot_x: f64, du: f64| {
            let images = discs(&[yellow, ball, mark(du)]);
            let candidates = segment.process(&images);
            let mut p = pair(grey(8, 6), grey(8, 6), Some(Vector3::new(robot_x, 0.0, 0.0)));
            p.frame = seq;
            stage.process(ControlInput {
                seq,
                pair: p,
                images: Ok(images),
                candidates,
            })
        };
        for seq in 0..3 {
            let out = feed(seq, 0.0, 0.0);
            assert!(out.summary.end_effector_provisional, "frame {seq}");
            let q = out.summary.end_effector_px.expect("chosen").left;
            assert!(
                (q[0] - 470.0).abs() < 1.0,
                "frame {seq}: the rules take the ball, {q:?}"
            );
        }
        let out = feed(3, 90.0, 60.0);
        assert!(!out.summary.end_effector_provisional);
        let q = out.summary.end_effector_px.expect("chosen").left;
        assert!((q[0] - 270.0).abs() < 1.0, "{q:?}");
        let window = stage.controller.calibrator().window();
        let first = window.obs[0].end_effector.left;
        assert!(
            (first.u - 210.0).abs() < 1.0 && (first.v - 240.0).abs() < 1.0,
            "the first station holds {first:?}, not the mark"
        );
    }

    #[test]
    fn control_stage_skips_frames_without_a_usable_robot_reading() {
        let mut stage = ControlStage::new(stage_config((640, 480), false, false));
        let out = stage.process(ControlInput {
            seq: 0,
            pair: pair(grey(8, 6), grey(8, 6), None),
            images: Err(FrameIssue::new("left image: missing file")),
            candidates: Err(FrameIssue::new("left image: missing file")),
        });
        assert_eq!(out.summary.skipped.as_deref(), Some("left image: missing file"));
        assert!(out.images.is_none() && out.decision.is_none());
        assert!(!feedback_of(&out).used);
        assert!(!stage.finish().valid);
    }
}
