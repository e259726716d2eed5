//! The closed loop with images: every frame is rendered ([`crate::sim::render`]), passes
//! through the real pipeline (decode → segmentation → self-calibration and mixed control),
//! and the command moves the simulated robot. The loop closes through channels: the
//! pipeline's control stage sends a [`Feedback`] after each frame, and the render source
//! waits for it before it renders the next. The robot holds still for
//! `control.frames_per_step` frames per step, as a real controller at 25 Hz would.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;

use crate::config::AppConfig;
use crate::control::ControllerKind;
use crate::pipeline::{
    FrameSink, PipelineError, RunOptions, RunReport, SourceEvent, SourceImage, SourcePair, run_pipeline,
};
use crate::recording::{
    CompressedFormat, EncodedImage, Limits, RecordingError, RecordingMeta, Truth, TruthFrame, TruthPixels,
    create_writer,
};
use crate::rig::{Camera, StereoRig};
use crate::sim::point::Scenario;
use crate::sim::render::{ClutterConfig, ImageEncoding, LightingRamp, RenderConfig, StereoRenderer};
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
}

/// The excitation the pre-grasp scenarios use, mm.
pub const PRE_GRASP_EXCITATION_MM: f64 = 40.0;

/// The pre-grasp goal of the rendered scenarios: the mark 110 mm above the ball's centre
/// (Y down), so that the two spheres never overlap in either image.
pub const PRE_GRASP_R_STAR_MM: [f64; 3] = [0.0, 110.0, 0.0];

/// The names of the rendered scenarios.
pub const SCENARIO_NAMES: [&str; 4] = ["paper", "second-rig", "distortion", "cluttered-jpeg"];

impl RenderScenario {
    /// A scenario by name: `paper`, `second-rig`, `distortion` or `cluttered-jpeg`.
    pub fn by_name(name: &str) -> Option<Self> {
        let paper = Scenario::paper();
        let base = |scene: Scenario| Self {
            scene,
            render: RenderConfig::default(),
            r_star_rig_mm: PRE_GRASP_R_STAR_MM,
            ibvs_excitation_mm: PRE_GRASP_EXCITATION_MM,
        };
        match name {
            "paper" => Some(base(paper)),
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
                    encoding: ImageEncoding::Jpeg { quality: 85 },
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
                })
            }
            _ => None,
        }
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

#[derive(Default)]
struct LoopState {
    steps: usize,
    converged: bool,
    robot: Vector3<f64>,
    truth_frames: Vec<TruthFrame>,
    render_s: f64,
    rendered: usize,
    writer_error: Option<RecordingError>,
}

/// Runs one rendered closed-loop approach.
pub fn run_rendered(
    scn: &RenderScenario,
    mut config: AppConfig,
    controller: ControllerKind,
    opts: &RenderedRunOptions,
    sinks: Vec<Box<dyn FrameSink>>,
) -> Result<RenderedRun, ClosedLoopError> {
    let mut scn = scn.clone();
    if let Some(render) = config.render.take() {
        scn.render = render;
    }
    let scn = &scn;
    config.control.r_star_rig_mm = scn.r_star_rig_mm;
    config.control.ibvs_excitation_mm = scn.ibvs_excitation_mm;
    let scene = scn.scene.clone();
    let target_rig = scene.target_rig_mm();
    let mut renderer = StereoRenderer::new(&scene.rig, scn.render.clone(), opts.seed)
        .map_err(|e| ClosedLoopError::Render(e.to_string()))?;
    let mut meta = RecordingMeta::new(scn.render.width, scn.render.height);
    meta.rig_from_robot = scene.rig_from_robot;
    let mut writer = match &opts.record {
        None => None,
        Some(RecordTo::Directory(p) | RecordTo::Mcap(p)) => Some(create_writer(p, &meta)?),
    };
    let state = Arc::new(Mutex::new(LoopState {
        robot: scene.start_robot_mm,
        ..LoopState::default()
    }));
    let frames_per_step = config.control.frames_per_step.max(1);
    let max_frames = (opts.max_steps + 1) * frames_per_step * 3;
    let encoding = scn.render.encoding;
    let jpeg = matches!(encoding, ImageEncoding::Jpeg { .. });
    let record_any = writer.is_some();
    let max_steps = opts.max_steps;
    let actuation = opts.actuation_noise_mm;
    let seed = opts.seed;
    let st = Arc::clone(&state);
    let source = move |tx: crossbeam_channel::Sender<SourceEvent>,
                       feedback: Option<crossbeam_channel::Receiver<crate::pipeline::Feedback>>|
          -> Result<(), String> {
        let Some(feedback) = feedback else {
            return Err("closed loop without feedback".into());
        };
        let mut rng = SimRng::stream(seed, 2);
        let mut robot = scene.start_robot_mm;
        let mut steps = 0usize;
        let mut lost = 0usize;
        for frame in 0..max_frames as u64 {
            let q_rig = scene.rig_from_robot_point(&robot);
            let t0 = std::time::Instant::now();
            let pair = renderer.render_pair(target_rig, q_rig, frame);
            let t_s = frame as f64 / 25.0;
            let (left, right, bytes) = if jpeg || record_any {
                let (l, r) = (renderer.encode(&pair.left), renderer.encode(&pair.right));
                let enc = |b: &Vec<u8>, side: &str| {
                    SourceImage::Encoded(EncodedImage::Compressed {
                        format: if jpeg {
                            CompressedFormat::Jpeg
                        } else {
                            CompressedFormat::Png
                        },
                        bytes: b.clone(),
                        source: format!("rendered {side} frame {frame}"),
                    })
                };
                if jpeg {
                    (enc(&l, "left"), enc(&r, "right"), Some((l, r)))
                } else {
                    (
                        SourceImage::Decoded(Arc::new(pair.left)),
                        SourceImage::Decoded(Arc::new(pair.right)),
                        Some((l, r)),
                    )
                }
            } else {
                (
                    SourceImage::Decoded(Arc::new(pair.left)),
                    SourceImage::Decoded(Arc::new(pair.right)),
                    None,
                )
            };
            let px = |m: &crate::sim::render::MarkerTruth| m.projected_centre.map_or([f64::NAN; 2], |p| [p.u, p.v]);
            let truth = TruthFrame {
                frame,
                end_effector_rig_mm: [q_rig.x, q_rig.y, q_rig.z],
                end_effector_px: TruthPixels {
                    left: px(&pair.truth.end_effector.left),
                    right: px(&pair.truth.end_effector.right),
                },
                target_px: TruthPixels {
                    left: px(&pair.truth.target.left),
                    right: px(&pair.truth.target.right),
                },
            };
            {
                let mut s = st.lock().map_err(|_| "state lock poisoned".to_string())?;
                s.render_s += t0.elapsed().as_secs_f64();
                s.rendered += 1;
                s.truth_frames.push(truth);
                if let (Some(w), Some((l, r))) = (writer.as_mut(), bytes.as_ref()) {
                    let ext = encoding.extension();
                    if let Err(e) = w.write_encoded_frame(frame, t_s, Some(robot), l, ext, r, ext) {
                        s.writer_error = Some(e);
                        return Err("recording could not be written".into());
                    }
                }
            }
            let sent = SourcePair {
                frame,
                t_s,
                robot_mm: Some(robot),
                left,
                right,
                truth: Some(truth),
            };
            if tx.send(SourceEvent::Pair(sent)).is_err() {
                break;
            }
            let Ok(fb) = feedback.recv() else { break };
            lost = if fb.used { 0 } else { lost + 1 };
            if lost >= 3 * frames_per_step {
                break; // the markers have been lost for three steps' worth of frames
            }
            if fb.arrived {
                let mut s = st.lock().map_err(|_| "state lock poisoned".to_string())?;
                s.converged = true;
                break;
            }
            if let Some(u) = fb.command_robot_mm {
                robot += u + Vector3::from_fn(|_, _| rng.gaussian(actuation));
                steps += 1;
                if steps >= max_steps {
                    break;
                }
            }
        }
        let mut s = st.lock().map_err(|_| "state lock poisoned".to_string())?;
        s.steps = steps;
        s.robot = robot;
        if let Some(w) = writer.take() {
            let mut truth = Truth::from_rig(&scene.rig, [target_rig.x, target_rig.y, target_rig.z]);
            truth.frames = s.truth_frames.clone();
            if let Err(e) = w.finish_boxed(Some(&truth)) {
                s.writer_error = Some(e);
                return Err("recording could not be finished".into());
            }
        }
        Ok(())
    };
    let run_opts = RunOptions {
        config,
        controller,
        rig_from_robot: scn.scene.rig_from_robot,
        image_size_px: (scn.render.width, scn.render.height),
        limits: Limits::default(),
        realtime_fps: None,
        progress: None,
    };
    let result = run_pipeline(source, true, run_opts, sinks);
    let mut s = state
        .lock()
        .map_err(|_| ClosedLoopError::Render("state lock poisoned".into()))?;
    if let Some(e) = s.writer_error.take() {
        return Err(ClosedLoopError::Record(e));
    }
    let mut report = result?;
    let final_q = scn.scene.rig_from_robot_point(&s.robot);
    let r_star = Vector3::from(scn.r_star_rig_mm);
    let pbvs_from_step = {
        let mut commands = 0usize;
        let mut first = None;
        for f in &report.summary.frames {
            if f.command_robot_mm.is_some() {
                commands += 1;
                if f.mode == crate::control::Mode::Pbvs && first.is_none() {
                    first = Some(commands);
                }
            }
        }
        first
    };
    let simulation = SimulationSummary {
        steps: s.steps,
        converged: s.converged,
        final_true_error_mm: ((target_rig - final_q) - r_star).norm(),
        pbvs_from_step,
    };
    report.summary.simulation = Some(simulation.clone());
    let mut truth = Truth::from_rig(&scn.scene.rig, [target_rig.x, target_rig.y, target_rig.z]);
    truth.frames = std::mem::take(&mut s.truth_frames);
    let recorded = opts.record.as_ref().map(|r| match r {
        RecordTo::Directory(p) | RecordTo::Mcap(p) => p.clone(),
    });
    Ok(RenderedRun {
        report,
        simulation,
        truth,
        recorded,
        render_pairs_per_s: s.rendered as f64 / s.render_s.max(1e-9),
    })
}
