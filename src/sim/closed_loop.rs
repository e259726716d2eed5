//! The closed loop with images: every frame is rendered ([`crate::sim::render`]), passes
//! through the real pipeline (decode → segmentation → self-calibration and mixed control),
//! and the command moves the simulated robot. The loop closes through channels: the
//! pipeline's control stage sends a [`Feedback`] after each frame, and the render source
//! waits for it before it renders the next. The robot holds still for
//! `control.frames_per_step` frames per step, as a real controller at 25 Hz would.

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
}

/// A rig moved mid-run: after the first approach arrives, the robot backs away in
/// `retreat_steps` scripted moves (the controller's commands are not obeyed then), and
/// with the last of them the rig moves; the loop then runs a second approach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigBump {
    /// How far the robot backs away along the rig's −Z axis, mm.
    pub retreat_mm: f64,
    /// In how many moves.
    pub retreat_steps: usize,
    /// Where the rig's origin moves, in the rig frame before the move, mm.
    pub translation_rig_mm: Vector3<f64>,
    /// The rig's rotation, as axis × angle in the rig frame before the move, rad (zero:
    /// the hand-eye rotation `rig_from_robot` stays true).
    pub rotation_rig_rad: Vector3<f64>,
}

impl RigBump {
    /// A point given in the rig frame before the move, in the rig frame after it, mm.
    pub fn moved_rig_point(&self, x_rig_mm: &Vector3<f64>) -> Vector3<f64> {
        let r = nalgebra::Rotation3::new(self.rotation_rig_rad);
        r.inverse() * (x_rig_mm - self.translation_rig_mm)
    }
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
pub const SCENARIO_NAMES: [&str; 8] = [
    "paper",
    "second-rig",
    "distortion",
    "cluttered-jpeg",
    "photo",
    "bumped-rig",
    // Same-hue objects besides the mark: the end-effector is what moves with the robot.
    "same-hue-room",
    "same-hue-jpeg",
];

impl RenderScenario {
    /// The scenario with its frames' look replaced by `render` when given (a
    /// configuration's `[render]` table).
    pub fn with_render(mut self, render: Option<RenderConfig>) -> Self {
        if let Some(r) = render {
            self.render = r;
        }
        self
    }

    /// Sets the scenario's goal in `control`: r*, the arrival tolerance and the IBVS
    /// excitation (what `fixtures/pre-grasp.toml` sets for a replay or a live run).
    pub fn set_goal(&self, control: &mut crate::control::ControlConfig) {
        control.r_star_rig_mm = self.r_star_rig_mm;
        control.ibvs_excitation_mm = self.ibvs_excitation_mm;
        control.arrival_tolerance_mm = self.arrival_tolerance_mm;
    }

    /// A scenario by name: `paper`, `second-rig`, `distortion`, `cluttered-jpeg`,
    /// `photo` (the paper's geometry over the bundled photograph `astronaut`; `photo-NAME`
    /// for another of [`crate::sim::render::BUNDLED_PHOTOS`]) or `bumped-rig` (the paper's
    /// scene; after the first approach the robot backs away 300 mm and the rig moves by
    /// (30, −20, 90) mm, no rotation, before a second approach), `same-hue-room` and
    /// `same-hue-jpeg` (same-hue objects besides the mark, see [`Self::same_hue`]).
    pub fn by_name(name: &str) -> Option<Self> {
        let paper = Scenario::paper();
        let base = |scene: Scenario| Self {
            scene,
            render: RenderConfig::default(),
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
            arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
            bump: None,
        };
        match name {
            "paper" => Some(base(paper)),
            "bumped-rig" => Some(Self {
                bump: Some(RigBump {
                    retreat_mm: 300.0,
                    retreat_steps: 3,
                    translation_rig_mm: Vector3::new(30.0, -20.0, 90.0),
                    rotation_rig_rad: Vector3::zeros(),
                }),
                ..base(Scenario {
                    name: "bumped-rig".into(),
                    ..paper
                })
            }),
            "second-rig" => {
                let rig = StereoRig {
                    left: Camera {
                        ku: 820.0,
                        kv: 818.0,
                        u0: 331.0,
                        v0: 228.0,
                        yaw_rad: 0.02,
                        k1: 0.0,
                        k2: 0.0,
                    },
                    right: Camera {
                        ku: 820.0,
                        kv: 818.0,
                        u0: 309.0,
                        v0: 251.0,
                        yaw_rad: -0.02,
                        k1: 0.0,
                        k2: 0.0,
                    },
                    baseline_mm: 120.0,
                };
                Some(base(Scenario {
                    name: "second-rig".into(),
                    rig,
                    ..paper
                }))
            }
            "distortion" => {
                let mut rig = paper.rig;
                rig.left.k1 = -0.15;
                rig.right.k1 = -0.15;
                let r = paper.rig_from_robot;
                let t = paper.robot_origin_rig_mm;
                // Target in the lower-right quadrant of the images, start near the right
                // edge: the marks are far from the principal points, where k1 = −0.15
                // bends the image most.
                let target_rig = Vector3::new(200.0, 190.0, 1450.0);
                let start_rig = Vector3::new(150.0, 40.0, 900.0);
                let scene = Scenario {
                    name: "distortion".into(),
                    rig,
                    target_robot_mm: r.transpose() * (target_rig - t),
                    start_robot_mm: r.transpose() * (start_rig - t),
                    ..paper
                };
                Some(base(scene))
            }
            "cluttered-jpeg" => {
                let render = RenderConfig {
                    clutter: ClutterConfig {
                        count: 6,
                        ..ClutterConfig::default()
                    },
                    ramp: LightingRamp {
                        spatial_amplitude: 0.2,
                        ..LightingRamp::default()
                    },
                    encoding: ImageEncoding::Jpeg {
                        quality: 85,
                        chroma: ChromaSampling::Half,
                    },
                    ..RenderConfig::default()
                };
                Some(Self {
                    scene: Scenario {
                        name: "cluttered-jpeg".into(),
                        ..paper
                    },
                    render,
                    r_star_rig_mm: PRE_GRASP_R_STAR_MM,
                    ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
                    arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
                    bump: None,
                })
            }
            "same-hue-room" | "same-hue-jpeg" => Some(Self::same_hue(name)),
            _ => Self::photo(name.strip_prefix("photo")?),
        }
    }

    /// The paper's geometry over a photograph with, of the mark's colour, four still
    /// objects larger and rounder than the mark near its path (a red ball, a red bin, a
    /// red lamp and a red-orange cone, as spheres 24–33 px in radius behind the markers)
    /// and a red cloth (a sphere 32 px in radius) swinging through the upper part of the
    /// view for 40 frames, from frame 12 on, 114 px either way. `same-hue-room`: over
    /// `chelsea`, PNG; `same-hue-jpeg`: over `rocket`, 4:2:0 JPEG q85. Every object stays
    /// clear of the markers' paths by more than 20 px in both views.
    fn same_hue(name: &str) -> Self {
        // Placed by their left-view pixel (u, v) at depth Z through the paper's rig
        // (ku 1000 px, u0 322, v0 238, camera 1 at X = −75 mm): X = (u − 322) Z / 1000 − 75,
        // Y = (v − 238) Z / 1000; right-view u ≈ u − 5 − 150 000 / Z.
        let at = |u: f64, v: f64, z: f64| [(u - 322.0) * z / 1000.0 - 75.0, (v - 238.0) * z / 1000.0, z];
        let still = |centre_rig_mm, radius_mm, rgb| DistractorSphere {
            centre_rig_mm,
            radius_mm,
            rgb,
            swing: None,
        };
        let mut distractors = vec![
            still(at(150.0, 200.0, 2000.0), 60.0, [200, 30, 30]), // ball
            still(at(480.0, 330.0, 2400.0), 80.0, [170, 25, 35]), // bin
            still(at(200.0, 130.0, 2200.0), 50.0, [230, 40, 60]), // lamp
            still(at(130.0, 440.0, 2300.0), 55.0, [220, 70, 30]), // cone, hue 13°
        ];
        distractors.push(DistractorSphere {
            swing: Some(Swing {
                amplitude_mm: [250.0, 0.0, 0.0],
                period_frames: 40.0,
                first_frame: 12,
                frames: 40,
            }),
            ..still(at(470.0, 100.0, 2200.0), 70.0, [190, 20, 40]) // cloth
        });
        let (photo, encoding) = match name {
            "same-hue-jpeg" => (
                "rocket",
                ImageEncoding::Jpeg {
                    quality: 85,
                    chroma: ChromaSampling::Half,
                },
            ),
            _ => ("chelsea", ImageEncoding::Png),
        };
        let render = RenderConfig {
            photo: Some(PhotoBackground {
                image: photo.into(),
                ..PhotoBackground::default()
            }),
            encoding,
            distractors,
            ..RenderConfig::default()
        };
        Self {
            scene: Scenario {
                name: name.into(),
                ..Scenario::paper()
            },
            render,
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
            arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
            bump: None,
        }
    }

    /// The paper's geometry over a bundled photograph: `""` (astronaut) or `-NAME`. The
    /// photographs hold large red, orange and yellow regions, some touching the border,
    /// some not round, some small and round-ish; the markers' paths stay clear of them.
    fn photo(suffix: &str) -> Option<Self> {
        let name = match suffix {
            "" => "astronaut",
            s => s.strip_prefix('-')?,
        };
        BUNDLED_PHOTOS.iter().find(|(n, _)| *n == name)?;
        let render = RenderConfig {
            photo: Some(PhotoBackground {
                image: name.into(),
                ..PhotoBackground::default()
            }),
            ..RenderConfig::default()
        };
        Some(Self {
            scene: Scenario {
                name: format!("photo-{name}"),
                ..Scenario::paper()
            },
            render,
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
            arrival_tolerance_mm: PRE_GRASP_ARRIVAL_TOLERANCE_MM,
            bump: None,
        })
    }
}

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
    /// The true error of the approach with the end-effector at `robot_mm` (the rig not
    /// moved): |(P − Q) − r*|, mm, as `simulate --render` reports it.
    pub fn true_error_mm(&self, robot_mm: &Vector3<f64>) -> f64 {
        let q_rig = self.scene.rig_from_robot_point(robot_mm);
        ((self.scene.target_rig_mm() - q_rig) - Vector3::from(self.r_star_rig_mm)).norm()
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
}

/// Where a run with a moved rig is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BumpPhase {
    /// The first approach, before the rig moves.
    First,
    /// Backing away: moves still to make, frames held at the current one.
    Retreat { moves_left: usize, held: usize },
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
        let q_rig = self.scene.rig_from_robot_point(&self.arm.robot_mm);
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
            BumpPhase::First if fb.arrived => {
                state.phase = BumpPhase::Retreat {
                    moves_left: state.bump.retreat_steps.max(1),
                    held: 0,
                };
                Some(Flow::Continue)
            }
            BumpPhase::First | BumpPhase::Second => None,
            BumpPhase::Retreat { moves_left, held } => {
                let held = held + 1;
                if held < self.frames_per_step {
                    state.phase = BumpPhase::Retreat { moves_left, held };
                    return Some(Flow::Continue);
                }
                let n = state.bump.retreat_steps.max(1) as f64;
                let back_rig = Vector3::new(0.0, 0.0, -state.bump.retreat_mm / n);
                self.arm.robot_mm += self.scene.rig_from_robot.transpose() * back_rig;
                state.phase = if moves_left <= 1 {
                    BumpPhase::Second
                } else {
                    BumpPhase::Retreat {
                        moves_left: moves_left - 1,
                        held: 0,
                    }
                };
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
        let (target_rig, q_rig) = self.scene_now();
        let t0 = std::time::Instant::now();
        let pair = self.renderer.render_pair(target_rig, q_rig, frame);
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
                robot_mm: Some(self.arm.robot_mm),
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
            robot_mm: Some(self.arm.robot_mm),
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
            self.arm.execute(&u);
            self.steps += 1;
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
    meta.rig_from_robot = scene.rig_from_robot;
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
        max_frames: ((opts.max_steps + 1 + scn.bump.map_or(0, |b| b.retreat_steps + 1)) * frames_per_step * 3) as u64,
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
        scene,
    };
    let run_opts = RunOptions {
        stages,
        controller,
        rig_from_robot: scn.scene.rig_from_robot,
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
