//! The closed loop with images: every frame is rendered ([`crate::sim::render`]), passes
//! through the real pipeline (decode → segmentation → self-calibration and mixed control),
//! and the command moves the simulated robot. The loop closes through channels: the
//! pipeline's control stage sends a [`Feedback`] after each frame, and the render source
//! waits for it before it renders the next. The robot holds still for
//! `control.frames_per_step` frames per step, as a real controller at 25 Hz would; a
//! scenario with [`RenderScenario::transit_frames`] also films each move on its way.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Vector3;

use crate::config::StageConfigs;
use crate::control::ControllerKind;
use crate::model::StereoPxJson;
use crate::pipeline::{
    AsFastAsPossible, Feedback, Flow, FrameSink, PipelineError, RunOptions, RunReport, Source, SourceError,
    SourceEvent, SourceImage, SourcePair, run_pipeline,
};
use crate::recording::{
    CompressedFormat, EncodedFrame, EncodedImage, FRAME_RATE_HZ, FrameWriter, Limits, RecordingError, RecordingMeta,
    Truth, TruthFrame, create_writer,
};
use crate::rig::{Camera, StereoRig};
use crate::sim::point::Scenario;
use crate::sim::render::{
    BUNDLED_PHOTOS, ChromaSampling, ClutterConfig, DistractorSphere, ImageEncoding, LightingRamp, MarkerTruth,
    PhotoBackground, RenderConfig, RenderedPair, StereoRenderer, Swing,
};
use crate::sim::rng::SimRng;
use crate::summary::SimulationSummary;

mod bump;
mod filming;
mod scenarios;

pub use self::bump::{Retreat, RigBump};
pub use self::filming::{EXPOSURE_SAMPLES, filmed_exposures};

/// A rendered scenario: the geometry of the point simulator plus how the frames look and
/// the approach goal r*.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderScenario {
    /// The geometry (rig, hand-eye, target, start).
    pub scene: Scenario,
    /// How frames look.
    pub render: RenderConfig,
    /// The desired relative position r*_pq, rig frame, mm.
    pub r_star_rig_mm: [f64; 3],
    /// The lateral excitation of the image-based initialisation, mm (see
    /// [`crate::control::ControlConfig::ibvs_excitation_mm`]).
    pub ibvs_excitation_mm: f64,
    /// Arrival when the estimated ‖r_pq − r*‖ is below this, mm (see
    /// [`crate::control::ControlConfig::arrival_tolerance_mm`]).
    pub arrival_tolerance_mm: f64,
    /// A rig moved between two approaches, if any.
    pub bump: Option<RigBump>,
    /// Frames filmed while the robot moves, per commanded move (0: stop-and-go, the robot
    /// at its new station on the frame after the command). The end-effector is rendered,
    /// and the robot read, at the positions linear in the robot frame between the two
    /// stations: the k-th of N at k/(N + 1) of the way.
    pub transit_frames: usize,
    /// How many frames late the robot's readings are (0: on time): the reading written
    /// with frame k is the position of frame k − L (of the first frame before frame L),
    /// as a controller whose reading arrives a frame or two after the image it is paired
    /// with.
    pub reading_lag_frames: usize,
    /// Interlaced frames (PAL): the even rows exposed a field (20 ms) before the odd ones,
    /// so a move in transit is filmed a quarter of a frame's way before and after the
    /// frame's mid time, whose truth the frame carries. Settled frames are the same either
    /// way.
    pub interlaced: bool,
    /// How long the shutter is open on each frame (each field when interlaced), s: a mark
    /// in transit is smeared over the path it travels meanwhile (motion blur), the light
    /// of [`EXPOSURE_SAMPLES`] positions evenly over it integrated. 0: an instantaneous
    /// shutter. Settled frames are the same either way.
    pub shutter_s: f64,
}

/// The excitation the pre-grasp scenarios use, mm.
pub const PRE_GRASP_EXCITATION_MM: f64 = 40.0;

/// The arrival tolerance of the pre-grasp scenarios, mm: half the 2 mm of true error they
/// must reach. Arrival is judged on the estimate of r_pq, and the estimate's own error at
/// arrival is 0.3–0.7 mm on the rendered scenes (up to 1.2 mm over 4:2:0 JPEG before its
/// rim-shading correction); with the paper's gain Kp1 = 0.5 the last step leaves an
/// estimated error anywhere up to the tolerance, so a 2 mm tolerance ended at 2.1–2.6 mm
/// true on `photo-chelsea` and `cluttered-jpeg`. It costs one step (11 → 12).
pub const PRE_GRASP_ARRIVAL_TOLERANCE_MM: f64 = 1.0;

/// The pre-grasp goal of the rendered scenarios: the mark 110 mm above the ball's centre
/// (Y down), so that the two spheres never overlap in either image.
pub const PRE_GRASP_R_STAR_MM: [f64; 3] = [0.0, 110.0, 0.0];

/// The names of the rendered scenarios.
pub const SCENARIO_NAMES: [&str; 14] = [
    "paper",
    "second-rig",
    "distortion",
    "cluttered-jpeg",
    "photo",
    "bumped-rig",
    // Any rig: a hand-eye rotation stated off the truth or not at all, non-square pixels.
    "rough-hand-eye",
    "rough-hand-eye-10",
    "rough-hand-eye-x",
    "unknown-hand-eye",
    "pal",
    // Same-hue objects besides the mark: the end-effector is what moves with the robot.
    "same-hue-room",
    "same-hue-jpeg",
    "same-hue-workspace",
];

/// The other rendered scenarios [`RenderScenario::by_name`] accepts, kept out of the
/// rendered table ([`SCENARIO_NAMES`]): filmed while the arm moves (frames in transit, late
/// readings, PAL fields, motion blur) and the rig moved between or during approaches.
pub const FILMED_AND_BUMPED_SCENARIO_NAMES: [&str; 13] = [
    "transit",
    "transit-lag1",
    "transit-lag2",
    "transit-interlaced",
    "transit-blur",
    "pal-transit",
    "pal-transit-lag2",
    "pal-transit-progressive",
    "bumped-rig-100",
    "bumped-rig-turned",
    "bumped-rig-still",
    "bumped-mid-approach",
    "bumped-early",
];

/// Where to write the run as a recording.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordTo {
    /// The spec's directory form, with truth.json.
    Directory(PathBuf),
    /// The spec's MCAP form, with truth.json as an attachment.
    Mcap(PathBuf),
}

impl RecordTo {
    /// `.mcap` → MCAP, anything else → directory.
    pub fn from_path(path: &Path) -> Self {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap")) {
            RecordTo::Mcap(path.to_path_buf())
        } else {
            RecordTo::Directory(path.to_path_buf())
        }
    }
}

/// Settings of one rendered closed-loop run.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedRunOptions {
    /// Seed of the renderer and the robot noise.
    pub seed: u64,
    /// The longest run, in commands.
    pub max_steps: usize,
    /// Gaussian actuation noise per axis per step, mm.
    pub actuation_noise_mm: f64,
    /// Where to record the run, if anywhere.
    pub record: Option<RecordTo>,
}

impl Default for RenderedRunOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            max_steps: 40,
            actuation_noise_mm: 0.0,
            record: None,
        }
    }
}

/// The result of a rendered closed-loop run.
#[derive(Debug)]
pub struct RenderedRun {
    /// The pipeline's report (summary with its `simulation` object, stage timings).
    pub report: RunReport,
    /// The simulation's outcome.
    pub simulation: SimulationSummary,
    /// The ground truth of every frame.
    pub truth: Truth,
    /// Where the recording was written.
    pub recorded: Option<PathBuf>,
    /// Rendered pairs per second (render time only).
    pub render_pairs_per_s: f64,
}

/// Why a rendered run failed.
#[derive(Debug, thiserror::Error)]
pub enum ClosedLoopError {
    /// The render configuration is not usable.
    #[error("renderer: {0}")]
    Render(String),
    /// The recording could not be written.
    #[error(transparent)]
    Record(#[from] RecordingError),
    /// The pipeline failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

/// The simulated arm: where its end-effector is, robot base frame, and the Gaussian
/// actuation noise added to every move (seeded; the live plant uses it too).
#[derive(Debug, Clone)]
pub struct SimArm {
    /// The end-effector's position, robot base frame, mm.
    pub robot_mm: Vector3<f64>,
    /// Standard deviation of the noise per axis per move, mm.
    pub actuation_noise_mm: f64,
    rng: SimRng,
}

impl SimArm {
    /// An arm at `start_robot_mm` whose noise is drawn from the stream of `seed`.
    pub fn new(start_robot_mm: Vector3<f64>, seed: u64, actuation_noise_mm: f64) -> Self {
        Self {
            robot_mm: start_robot_mm,
            actuation_noise_mm,
            rng: SimRng::stream(seed, 2),
        }
    }

    /// Moves by `u_robot_mm` plus the actuation noise.
    pub fn execute(&mut self, u_robot_mm: &Vector3<f64>) {
        let noise = self.actuation_noise_mm;
        self.robot_mm += u_robot_mm + Vector3::from_fn(|_, _| self.rng.gaussian(noise));
    }
}

impl RenderScenario {
    /// The true error of the approach with the end-effector at `robot_mm`, once the rig
    /// has made `moved` (`None`: not moved): |(P − Q) − r*| seen from the rig as it is,
    /// r* in its frame, mm, as `simulate --render` reports it.
    pub fn true_error_mm(&self, robot_mm: &Vector3<f64>, moved: Option<&RigBump>) -> f64 {
        let q_rig = self.scene.rig_from_robot_point(robot_mm);
        let p_rig = self.scene.target_rig_mm();
        let (p_rig, q_rig) = match moved {
            Some(b) => (b.moved_rig_point(&p_rig), b.moved_rig_point(&q_rig)),
            None => (p_rig, q_rig),
        };
        ((p_rig - q_rig) - Vector3::from(self.r_star_rig_mm)).norm()
    }
}

/// A rendered pair as the pipeline takes it, with the encoded bytes when they are needed.
struct PairImages {
    left: SourceImage,
    right: SourceImage,
    encoded: Option<(Vec<u8>, Vec<u8>)>,
}

/// The rendered simulator as a closed-loop [`Source`]: renders each pair from the robot's
/// current position, records it when asked, and moves the robot by each command it is
/// told of (holding still for `frames_per_step` frames per step, as a real controller at
/// 25 Hz would).
struct RenderSource {
    scene: Scenario,
    target_rig: Vector3<f64>,
    renderer: StereoRenderer,
    encoding: ImageEncoding,
    writer: Option<Box<dyn FrameWriter>>,
    frames_per_step: usize,
    max_frames: u64,
    max_steps: usize,
    // State of the run.
    frame: u64,
    arm: SimArm,
    steps: usize,
    lost: usize,
    converged: bool,
    truth_frames: Vec<TruthFrame>,
    render_s: f64,
    bump: Option<BumpState>,
    /// Frames in transit per move.
    transit_frames: usize,
    /// The move under way: from, to (robot frame, mm), and the frames in transit filmed.
    transit: Option<(Vector3<f64>, Vector3<f64>, usize)>,
    /// How many frames late the readings are.
    reading_lag_frames: usize,
    /// The positions filmed on the last `reading_lag_frames + 1` frames, oldest first.
    filmed: std::collections::VecDeque<Vector3<f64>>,
    /// Whether the frames are interlaced.
    interlaced: bool,
    /// The shutter's time over the frame period.
    shutter_frames: f64,
}

/// Where a run with a moved rig is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BumpPhase {
    /// The first approach, before the rig moves.
    First,
    /// The scripted retreat, the rig not yet moved.
    Away(Retreat),
    /// The rig has moved: the second approach.
    Second,
}

/// The scripted part of a run with a moved rig.
#[derive(Debug, Clone, Copy)]
struct BumpState {
    bump: RigBump,
    phase: BumpPhase,
}

impl BumpState {
    /// Whether the rig has moved.
    fn moved(&self) -> bool {
        self.phase == BumpPhase::Second
    }
}

impl RenderSource {
    /// The pair's images as the pipeline takes them: encoded when the run is JPEG (the
    /// decoder must see the compression), decoded otherwise; and the encoded bytes when
    /// they are needed (JPEG or recording).
    fn images(&self, pair: RenderedPair, frame: u64) -> PairImages {
        let jpeg = matches!(self.encoding, ImageEncoding::Jpeg { .. });
        if !jpeg && self.writer.is_none() {
            return PairImages {
                left: SourceImage::Decoded(Arc::new(pair.left)),
                right: SourceImage::Decoded(Arc::new(pair.right)),
                encoded: None,
            };
        }
        let (l, r) = (self.renderer.encode(&pair.left), self.renderer.encode(&pair.right));
        if !jpeg {
            return PairImages {
                left: SourceImage::Decoded(Arc::new(pair.left)),
                right: SourceImage::Decoded(Arc::new(pair.right)),
                encoded: Some((l, r)),
            };
        }
        let enc = |bytes: Vec<u8>, side: &str| {
            SourceImage::Encoded(EncodedImage::Compressed {
                format: CompressedFormat::Jpeg,
                bytes,
                source: format!("rendered {side} frame {frame}"),
            })
        };
        // The bytes go to the decoder; a copy is kept only when they are also recorded.
        let encoded = self.writer.is_some().then(|| (l.clone(), r.clone()));
        PairImages {
            left: enc(l, "left"),
            right: enc(r, "right"),
            encoded,
        }
    }

    /// The rig-frame positions of the target and of Q now (after the move of the rig
    /// when it has moved).
    fn scene_now(&self) -> (Vector3<f64>, Vector3<f64>) {
        self.scene_at(&self.arm.robot_mm)
    }

    /// Where the end-effector is filmed and read on the next frame, robot frame, mm: on
    /// its way to the arm's new station while a move is in transit, else there.
    fn shown_robot_mm(&self) -> Vector3<f64> {
        match self.transit {
            Some((from, to, filmed)) if filmed < self.transit_frames => {
                let s = (filmed + 1) as f64 / (self.transit_frames + 1) as f64;
                from + (to - from) * s
            }
            _ => self.arm.robot_mm,
        }
    }

    /// What the next frame's exposures film of the end-effector (robot frame, mm), when
    /// a move is in transit and the frames are interlaced or the shutter is not
    /// instantaneous ([`filmed_exposures`]).
    fn exposures_robot_mm(&self) -> Option<Vec<Vec<Vector3<f64>>>> {
        match self.transit {
            Some((from, to, filmed))
                if (self.interlaced || self.shutter_frames > 0.0) && filmed < self.transit_frames =>
            {
                Some(filmed_exposures(
                    from,
                    to,
                    filmed,
                    self.transit_frames,
                    self.interlaced,
                    self.shutter_frames,
                ))
            }
            _ => None,
        }
    }

    /// The reading sent with the frame filmed at `robot_mm`: that position itself, or,
    /// with readings `reading_lag_frames` late, the one filmed that many frames before
    /// (the first frame's before there were so many).
    fn reading_of(&mut self, robot_mm: Vector3<f64>) -> Vector3<f64> {
        if self.reading_lag_frames == 0 {
            return robot_mm;
        }
        self.filmed.push_back(robot_mm);
        if self.filmed.len() > self.reading_lag_frames + 1 {
            self.filmed.pop_front();
        }
        self.filmed.front().copied().unwrap_or(robot_mm)
    }

    /// [`Self::scene_now`] with the end-effector at `robot_mm`.
    fn scene_at(&self, robot_mm: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let q_rig = self.scene.rig_from_robot_point(robot_mm);
        match self.bump {
            Some(b) if b.moved() => (b.bump.moved_rig_point(&self.target_rig), b.bump.moved_rig_point(&q_rig)),
            _ => (self.target_rig, q_rig),
        }
    }

    /// The feedback of a run with a moved rig, while it is scripted: `Some` with the flow
    /// when the source decided the frame (first arrival, retreat), `None` to obey it.
    fn scripted_feedback(&mut self, fb: &Feedback) -> Option<Flow> {
        let state = self.bump.as_mut()?;
        match state.phase {
            BumpPhase::First if fb.arrived && state.bump.with_step.is_none() => {
                state.phase = BumpPhase::Away(state.bump.retreat_start());
                Some(Flow::Continue)
            }
            BumpPhase::First | BumpPhase::Second => None,
            BumpPhase::Away(at) => {
                let (moves, next) = state.bump.retreat_frame(at, self.frames_per_step);
                if moves {
                    self.arm.robot_mm += self.scene.rig_from_robot.transpose() * state.bump.retreat_move_rig_mm();
                }
                state.phase = next.map_or(BumpPhase::Second, BumpPhase::Away);
                Some(Flow::Continue)
            }
        }
    }

    fn truth_frame(frame: u64, q_rig: Vector3<f64>, truth: &crate::sim::render::FrameTruth) -> TruthFrame {
        let px = |m: &MarkerTruth| m.projected_centre.map_or([f64::NAN; 2], |p| [p.u, p.v]);
        TruthFrame {
            frame,
            end_effector_rig_mm: [q_rig.x, q_rig.y, q_rig.z],
            end_effector_px: StereoPxJson {
                left: px(&truth.end_effector.left),
                right: px(&truth.end_effector.right),
            },
            target_px: StereoPxJson {
                left: px(&truth.target.left),
                right: px(&truth.target.right),
            },
            target_rig_mm: None,
            p: None,
        }
    }

    fn truth(&self) -> Truth {
        // The run's truth is the rig as it is at the end; each frame carries its own.
        let (t, _) = self.scene_now();
        let mut truth = Truth::from_rig(&self.scene.rig, [t.x, t.y, t.z]);
        // A rig turned by its move sees the robot's axes turned back by it.
        let r = match self.bump {
            Some(b) if b.moved() => {
                nalgebra::Rotation3::new(b.bump.rotation_rig_rad).inverse().into_inner() * self.scene.rig_from_robot
            }
            _ => self.scene.rig_from_robot,
        };
        truth.rig_from_robot = Some(std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])));
        truth.frames = self.truth_frames.clone();
        truth
    }
}

impl Source for RenderSource {
    fn next_event(&mut self) -> Result<Option<SourceEvent>, SourceError> {
        if self.frame >= self.max_frames {
            return Ok(None);
        }
        let frame = self.frame;
        let robot_mm = self.shown_robot_mm();
        let exposures = self.exposures_robot_mm();
        if let Some((_, _, filmed)) = self.transit.as_mut() {
            *filmed += 1;
            if *filmed > self.transit_frames {
                self.transit = None;
            }
        }
        let (target_rig, q_rig) = self.scene_at(&robot_mm);
        let reading_mm = self.reading_of(robot_mm);
        let t0 = std::time::Instant::now();
        let exposures: Vec<Vec<Vector3<f64>>> = exposures
            .unwrap_or_default()
            .iter()
            .map(|e| e.iter().map(|p| self.scene_at(p).1).collect())
            .collect();
        let pair = self.renderer.render_filmed(target_rig, q_rig, &exposures, frame);
        let t_s = frame as f64 / FRAME_RATE_HZ;
        let mut truth = Self::truth_frame(frame, q_rig, &pair.truth);
        if self.bump.is_some() {
            // The truth of each frame names its own rig: the target and p change with the move.
            truth.target_rig_mm = Some([target_rig.x, target_rig.y, target_rig.z]);
            truth.p = Some(self.scene.rig.p_vector(target_rig.z).0);
        }
        let PairImages {
            left,
            right,
            encoded: bytes,
        } = self.images(pair, frame);
        self.render_s += t0.elapsed().as_secs_f64();
        self.truth_frames.push(truth);
        if let (Some(w), Some((l, r))) = (self.writer.as_mut(), bytes.as_ref()) {
            let ext = self.encoding.extension();
            w.write_encoded_frame(&EncodedFrame {
                frame,
                t_s,
                robot_mm: Some(reading_mm),
                left: l,
                left_ext: ext,
                right: r,
                right_ext: ext,
            })?;
        }
        self.frame += 1;
        Ok(Some(SourceEvent::Pair(SourcePair {
            frame,
            t_s,
            robot_mm: Some(reading_mm),
            left,
            right,
            truth: Some(truth),
        })))
    }

    fn closed_loop(&self) -> bool {
        true
    }

    fn feedback(&mut self, fb: &Feedback) -> Result<Flow, SourceError> {
        self.lost = if fb.used { 0 } else { self.lost + 1 };
        if self.lost >= 3 * self.frames_per_step {
            return Ok(Flow::Stop); // the markers have been lost for three steps' worth of frames
        }
        if let Some(flow) = self.scripted_feedback(fb) {
            return Ok(flow);
        }
        if fb.arrived {
            self.converged = true;
            return Ok(Flow::Stop);
        }
        if let Some(u) = fb.command_robot_mm {
            if self.transit.is_some() {
                // A command while the robot moves (the controller commands only at settled
                // stations): not obeyed.
                return Ok(Flow::Continue);
            }
            let from = self.arm.robot_mm;
            self.arm.execute(&u);
            if self.transit_frames > 0 {
                self.transit = Some((from, self.arm.robot_mm, 0));
            }
            self.steps += 1;
            if let Some(b) = self.bump.as_mut()
                && b.phase == BumpPhase::First
                && b.bump.with_step.is_some_and(|k| self.steps >= k)
            {
                b.phase = BumpPhase::Second;
            }
            if self.steps >= self.max_steps {
                return Ok(Flow::Stop);
            }
        }
        Ok(Flow::Continue)
    }

    fn finish(&mut self) -> Result<(), SourceError> {
        if let Some(w) = self.writer.take() {
            w.finish_boxed(Some(&self.truth()))?;
        }
        Ok(())
    }
}

/// Runs one rendered closed-loop approach with the stage configurations `stages` (the
/// scenario sets the goal r*, the arrival tolerance and the IBVS excitation of
/// `stages.control`).
pub fn run_rendered(
    scn: &RenderScenario,
    mut stages: StageConfigs,
    controller: ControllerKind,
    opts: &RenderedRunOptions,
    sinks: Vec<Box<dyn FrameSink>>,
) -> Result<RenderedRun, ClosedLoopError> {
    scn.set_goal(&mut stages.control);
    let scene = scn.scene.clone();
    let renderer = StereoRenderer::new(&scene.rig, scn.render.clone(), opts.seed)
        .map_err(|e| ClosedLoopError::Render(e.to_string()))?;
    let mut meta = RecordingMeta::new(scn.render.width, scn.render.height);
    meta.rig_from_robot = scene.stated_rig_from_robot;
    let writer = match &opts.record {
        None => None,
        Some(RecordTo::Directory(p) | RecordTo::Mcap(p)) => Some(create_writer(p, &meta)?),
    };
    let frames_per_step = stages.control.frames_per_step.max(1);
    let mut source = RenderSource {
        target_rig: scene.target_rig_mm(),
        arm: SimArm::new(scene.start_robot_mm, opts.seed, opts.actuation_noise_mm),
        renderer,
        encoding: scn.render.encoding,
        writer,
        frames_per_step,
        max_frames: ((opts.max_steps + 1 + scn.bump.map_or(0, |b| b.retreat_steps + 1))
            * (frames_per_step + scn.transit_frames)
            * 3) as u64,
        max_steps: opts.max_steps,
        frame: 0,
        steps: 0,
        lost: 0,
        converged: false,
        truth_frames: Vec::new(),
        render_s: 0.0,
        bump: scn.bump.map(|bump| BumpState {
            bump,
            phase: BumpPhase::First,
        }),
        transit_frames: scn.transit_frames,
        transit: None,
        reading_lag_frames: scn.reading_lag_frames,
        interlaced: scn.interlaced,
        shutter_frames: scn.shutter_s * FRAME_RATE_HZ,
        filmed: std::collections::VecDeque::new(),
        scene,
    };
    let run_opts = RunOptions {
        stages,
        controller,
        rig_from_robot: scn.scene.stated_rig_from_robot,
        image_size_px: (scn.render.width, scn.render.height),
        limits: Limits::default(),
        clock: Box::new(AsFastAsPossible),
        progress: None,
    };
    let mut report = run_pipeline(&mut source, run_opts, sinks).map_err(|e| match e {
        PipelineError::Source(SourceError::Recording(e)) => ClosedLoopError::Record(e),
        other => ClosedLoopError::Pipeline(other),
    })?;
    let (final_target, final_q) = source.scene_now();
    let r_star = Vector3::from(scn.r_star_rig_mm);
    let simulation = SimulationSummary {
        steps: source.steps,
        converged: source.converged,
        final_true_error_mm: ((final_target - final_q) - r_star).norm(),
        pbvs_from_step: report.summary.pbvs_from_step(),
    };
    report.summary.simulation = Some(simulation.clone());
    Ok(RenderedRun {
        report,
        simulation,
        truth: source.truth(),
        recorded: opts.record.as_ref().map(|r| match r {
            RecordTo::Directory(p) | RecordTo::Mcap(p) => p.clone(),
        }),
        render_pairs_per_s: source.truth_frames.len() as f64 / source.render_s.max(1e-9),
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Rotation3};

    use super::*;
    use crate::model::PixelUv;

    fn angle_deg(m: &Matrix3<f64>) -> f64 {
        crate::evaluate::rotation_angle_deg(m)
    }

    /// Before: none of these names existed. Each states what its doc says: the angle
    /// and axis between the stated and the true rotation, the rig, and for `pal` the
    /// size, the pixel aspect and the chroma low-pass.
    #[test]
    fn the_any_rig_scenarios_state_what_they_say() {
        let paper = RenderScenario::by_name("paper").unwrap();
        let second = RenderScenario::by_name("second-rig").unwrap();
        let eq39 = crate::sim::point::paper_rig_from_robot();
        for (name, deg, axis, rig) in [
            ("rough-hand-eye", 6.0, Vector3::y(), &paper.scene.rig),
            (
                "rough-hand-eye-10",
                10.0,
                Vector3::new(1.0, 0.0, 1.0).normalize(),
                &second.scene.rig,
            ),
            ("rough-hand-eye-x", 6.0, Vector3::x(), &second.scene.rig),
        ] {
            let s = RenderScenario::by_name(name).unwrap().scene;
            assert_eq!(s.stated_rig_from_robot, Some(eq39), "{name}");
            assert_eq!(&s.rig, rig, "{name}");
            // truth = Δ · stated, Δ a rotation about `axis` of the rig frame.
            let delta = s.rig_from_robot * eq39.transpose();
            assert!((angle_deg(&delta) - deg).abs() < 1e-9, "{name}: {}", angle_deg(&delta));
            let (got_axis, _) = Rotation3::from_matrix(&delta).axis_angle().unwrap();
            assert!((got_axis.into_inner() - axis).norm() < 1e-9, "{name}: {got_axis:?}");
            // The target stays where the paper's scene has it in the rig frame.
            assert!(
                (s.target_rig_mm() - paper.scene.target_rig_mm()).norm() < 1e-9,
                "{name}"
            );
        }
        let unknown = RenderScenario::by_name("unknown-hand-eye").unwrap();
        assert_eq!(unknown.scene.stated_rig_from_robot, None);
        assert_eq!(unknown.scene.rig_from_robot, eq39);
        let pal = RenderScenario::by_name("pal").unwrap();
        assert_eq!((pal.render.width, pal.render.height), (720, 576));
        assert_eq!(pal.scene.image_size_px, (720, 576));
        assert_eq!(pal.render.chroma_row_sigma_px, 1.6);
        for cam in [pal.scene.rig.left, pal.scene.rig.right] {
            assert!((cam.ku / cam.kv - 54.0 / 59.0).abs() < 1e-12);
        }
        // Every other scenario is told the truth.
        for name in &SCENARIO_NAMES[..6] {
            let s = RenderScenario::by_name(name).unwrap().scene;
            assert_eq!(s.stated_rig_from_robot, Some(s.rig_from_robot), "{name}");
        }
    }

    /// The scenarios filmed while the arm moves are their base scenes filmed so, and the
    /// bumped ones differ from `bumped-rig` only in the rig's move.
    #[test]
    fn the_filmed_and_bumped_variants_are_their_bases_but_for_what_they_name() {
        for (name, base, lag, interlaced, shutter_s) in [
            ("transit-interlaced", "paper", 1, true, 0.0),
            ("transit-blur", "paper", 1, false, 0.040),
            ("pal-transit", "pal", 1, true, 0.020),
            ("pal-transit-lag2", "pal", 2, true, 0.020),
            ("pal-transit-progressive", "pal", 1, false, 0.020),
        ] {
            let (s, b) = (
                RenderScenario::by_name(name).unwrap(),
                RenderScenario::by_name(base).unwrap(),
            );
            assert_eq!(
                (s.transit_frames, s.reading_lag_frames, s.interlaced, s.shutter_s),
                (3, lag, interlaced, shutter_s),
                "{name}"
            );
            assert_eq!(
                (s.scene.rig, s.scene.image_size_px),
                (b.scene.rig, b.scene.image_size_px),
                "{name}"
            );
            assert_eq!(s.render, b.render, "{name}");
            assert_eq!(s.scene.name, name);
        }
        let bump = |name: &str| RenderScenario::by_name(name).unwrap().bump.unwrap();
        let (first, far, turned) = (bump("bumped-rig"), bump("bumped-rig-100"), bump("bumped-rig-turned"));
        assert!((far.translation_rig_mm.norm() - 99.0).abs() < 1.0 && far.rotation_rig_rad == Vector3::zeros());
        assert_eq!(turned.translation_rig_mm, first.translation_rig_mm);
        assert!((turned.rotation_rig_rad - Vector3::new(0.0, 3.0_f64.to_radians(), 0.0)).norm() < 1e-15);
        assert_eq!(
            (far.retreat_mm, turned.retreat_steps),
            (first.retreat_mm, first.retreat_steps)
        );
    }

    /// The start and the goal of each new scenario are in view of both cameras, with
    /// the marks' image radius of margin.
    #[test]
    fn the_any_rig_scenarios_start_and_end_in_view() {
        for name in [
            "rough-hand-eye",
            "rough-hand-eye-10",
            "rough-hand-eye-x",
            "unknown-hand-eye",
            "pal",
        ] {
            let scn = RenderScenario::by_name(name).unwrap();
            let s = &scn.scene;
            let start = s.rig_from_robot_point(&s.start_robot_mm);
            let goal = s.target_rig_mm() - Vector3::from(scn.r_star_rig_mm);
            let (w, h) = (s.image_size_px.0 as f64, s.image_size_px.1 as f64);
            for (what, p, radius_mm) in [
                ("target", s.target_rig_mm(), scn.render.target.radius_mm),
                ("start", start, scn.render.end_effector.radius_mm),
                ("goal", goal, scn.render.end_effector.radius_mm),
            ] {
                let px = s
                    .rig
                    .project(&p)
                    .unwrap_or_else(|| panic!("{name}: {what} behind a camera"));
                let margin = s.rig.left.ku * radius_mm / p.z + 2.0;
                for q in [px.left, px.right] {
                    let inside = |q: PixelUv| q.u > margin && q.v > margin && q.u < w - margin && q.v < h - margin;
                    assert!(inside(q), "{name}: {what} at {q:?} in {w}×{h}");
                }
            }
        }
    }

    /// A rendered run records what the scenario states (eq. 39's rotation, or
    /// "unknown") in recording.json, and the true rotation in truth.json; reading the
    /// recording back gives both.
    #[test]
    fn recordings_state_the_stated_rotation_and_their_truth_the_true_one() {
        let tmp = tempfile::tempdir().unwrap();
        for name in ["unknown-hand-eye", "rough-hand-eye"] {
            let scn = RenderScenario::by_name(name).unwrap();
            let dir = tmp.path().join(name);
            let opts = RenderedRunOptions {
                max_steps: 1,
                record: Some(RecordTo::Directory(dir.clone())),
                ..RenderedRunOptions::default()
            };
            let run = run_rendered(
                &scn,
                crate::config::AppConfig::default().stages(),
                ControllerKind::Mixed,
                &opts,
                Vec::new(),
            )
            .unwrap();
            let json = std::fs::read_to_string(dir.join("recording.json")).unwrap();
            let rec = crate::recording::open_recording(&dir).unwrap();
            use crate::recording::RecordingSource;
            assert_eq!(rec.meta().rig_from_robot, scn.scene.stated_rig_from_robot, "{name}");
            assert_eq!(json.contains("\"unknown\""), name == "unknown-hand-eye", "{json}");
            let truth = rec.truth().unwrap();
            assert_eq!(truth.rig_from_robot_matrix(), Some(scn.scene.rig_from_robot), "{name}");
            assert_eq!(run.truth.rig_from_robot, truth.rig_from_robot);
        }
    }

    /// The whole front end at PAL's 720×576, with non-square pixels and the chroma
    /// low-passed along rows: a short rendered run through the real pipeline (decode,
    /// segmentation, control stage, an MCAP log) uses every frame, and both marks'
    /// centroids are within the bar the other rendered scenarios are held to (median
    /// ≤ 0.2 px against the true projected centres). The row low-pass of the chroma is
    /// symmetric, so it widens the colour edge without moving a round mark's centroid;
    /// the luma edge, which the soft-edge centroid weighs, keeps its detail.
    #[test]
    fn pal_frames_go_through_the_front_end_with_good_centroids() {
        let tmp = tempfile::tempdir().unwrap();
        let scn = RenderScenario::by_name("pal").unwrap();
        let log = tmp.path().join("pal.mcap");
        let sink = crate::logging::McapLogSink::create_with_options(
            &log,
            crate::logging::McapLogOptions {
                rig_from_robot: scn.scene.stated_rig_from_robot,
                ..crate::logging::McapLogOptions::default()
            },
        )
        .unwrap();
        let opts = RenderedRunOptions {
            max_steps: 3,
            record: Some(RecordTo::Directory(tmp.path().join("rec"))),
            ..RenderedRunOptions::default()
        };
        let run = run_rendered(
            &scn,
            crate::config::AppConfig::default().stages(),
            ControllerKind::Mixed,
            &opts,
            vec![Box::new(sink)],
        )
        .unwrap();
        let s = &run.report.summary;
        assert!(s.frames_total >= 10, "{} frames", s.frames_total);
        assert_eq!(
            s.frames_used,
            s.frames_total,
            "skipped: {:?}",
            s.frames.iter().find(|f| f.skipped.is_some())
        );
        let ev = crate::evaluate::evaluate_with(
            s,
            &run.truth,
            scn.r_star_rig_mm,
            &crate::evaluate::EvaluateOptions {
                image_size_px: Some([720, 576]),
            },
        );
        let (p, q) = (&ev.centroids.target, &ev.centroids.end_effector);
        eprintln!(
            "pal: {} frames, centroid P median {:?} max {:?}, Q median {:?} max {:?}",
            s.frames_total, p.median, p.max, q.median, q.max
        );
        for (m, st) in [("P", p), ("Q", q)] {
            assert!(st.median.is_some_and(|x| x <= 0.2), "{m}: {st:?}");
        }
        assert!(std::fs::metadata(&log).unwrap().len() > 0);
        use crate::recording::RecordingSource;
        let rec = crate::recording::open_recording(&tmp.path().join("rec")).unwrap();
        assert_eq!((rec.meta().image_width, rec.meta().image_height), (720, 576));
    }

    /// The chroma low-pass keeps each pixel's luma, spreads a chroma step over ±3σ along
    /// the row, and leaves a uniform row as it is; 0 (the default) renders what it did.
    #[test]
    fn the_chroma_row_low_pass_keeps_luma_and_spreads_chroma() {
        let rig = RenderScenario::by_name("paper").unwrap().scene.rig;
        let plain = RenderConfig {
            noise_sigma: 0.0,
            ..RenderConfig::default()
        };
        let blurred = RenderConfig {
            chroma_row_sigma_px: 1.6,
            ..plain.clone()
        };
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let q = Vector3::new(-150.0, 120.0, 1000.0);
        let a = StereoRenderer::new(&rig, plain, 3).unwrap().render_pair(target, q, 0);
        let b = StereoRenderer::new(&rig, blurred, 3).unwrap().render_pair(target, q, 0);
        let luma = |p: &image::Rgb<u8>| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
        let chroma = |p: &image::Rgb<u8>| 0.5 * p[0] as f64 - 0.418688 * p[1] as f64 - 0.081312 * p[2] as f64;
        let (mut luma_worst, mut changed) = (0.0f64, 0usize);
        for (pa, pb) in a.left.pixels().zip(b.left.pixels()) {
            changed += usize::from(pa != pb);
            // The 8-bit rounding of three channels moves each image's luma by at most ½
            // level (the weights sum to 1): 1 between the two. A channel clamped at 0 or
            // 255 (the specular highlight) may move it more.
            if pa.0.iter().chain(pb.0.iter()).any(|&c| c == 0 || c == 255) {
                continue;
            }
            luma_worst = luma_worst.max((luma(pa) - luma(pb)).abs());
        }
        assert!(luma_worst <= 1.0 + 1e-9, "luma moved by {luma_worst}");
        assert!(changed > 100, "only {changed} pixels changed");
        // Across the target's left edge along its centre row, Cr goes from the
        // background's to the ball's over more columns once blurred.
        let row = a.truth.target.left.projected_centre.unwrap().v.round() as u32;
        let spread = |img: &image::RgbImage| {
            let v: Vec<f64> = (0..img.width()).map(|x| chroma(img.get_pixel(x, row))).collect();
            let (lo, hi) = (
                v.iter().cloned().fold(f64::MAX, f64::min),
                v.iter().cloned().fold(f64::MIN, f64::max),
            );
            v.iter()
                .filter(|&&c| c > lo + 0.1 * (hi - lo) && c < lo + 0.9 * (hi - lo))
                .count()
        };
        assert!(
            spread(&b.left) > spread(&a.left),
            "{} vs {}",
            spread(&b.left),
            spread(&a.left)
        );
    }
}
