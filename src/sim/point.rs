//! The closed-loop point simulator: a simulated robot that executes the controller's
//! commands, and a simulated rig that projects P and Q exactly (eqs. 1–2) with Gaussian
//! pixel noise. No images: this is the simulator of the paper's core, fast enough for
//! many seeds in a test.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationConfig;
use crate::control::{ControlConfig, ControllerKind, Decision, MixedController};
use crate::model::{MarkerPixels, PixelUv, StereoPixels};
use crate::rig::{Camera, StereoRig};
use crate::sim::rng::SimRng;

/// The hand-eye rotation of eq. (39): rig_from_robot, v_rig = R v_robot.
pub fn paper_rig_from_robot() -> Matrix3<f64> {
    Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0)
}

/// A simulated scene: the rig, where the robot base stands in the rig frame, the target
/// and the end-effector's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Name, for reports.
    pub name: String,
    /// The true rig.
    pub rig: StereoRig,
    /// Image size (width, height), px.
    pub image_size_px: (u32, u32),
    /// The true hand-eye rotation, v_rig = R v_robot.
    pub rig_from_robot: Matrix3<f64>,
    /// The hand-eye rotation the recording and the controller are told (what a user
    /// measured: a few degrees off the truth on a rig placed by hand), `None` when none
    /// is known (`"rig_from_robot": "unknown"`). The truth itself on the paper's scenes.
    pub stated_rig_from_robot: Option<Matrix3<f64>>,
    /// The robot base origin in the rig frame, mm: p_rig = R p_robot + t.
    pub robot_origin_rig_mm: Vector3<f64>,
    /// The target P, robot base frame, mm.
    pub target_robot_mm: Vector3<f64>,
    /// The end-effector Q at the start, robot base frame, mm.
    pub start_robot_mm: Vector3<f64>,
}

impl Scenario {
    /// The paper's setup (section VI-B): D = 150 mm, ku = kv = 1000 px, 640×480, principal
    /// points near the centre, small yaws, the hand-eye rotation of eq. (39), the target
    /// at robot (590, −420, 730) mm — 1500 mm in front of the rig — and a start 540 mm
    /// away, nearer the rig, with both marks in view of both cameras.
    pub fn paper() -> Self {
        let rig = StereoRig {
            left: Camera {
                ku: 1000.0,
                kv: 1000.0,
                u0: 322.0,
                v0: 238.0,
                yaw_rad: 0.004,
                k1: 0.0,
                k2: 0.0,
            },
            right: Camera {
                ku: 1000.0,
                kv: 1000.0,
                u0: 317.0,
                v0: 243.0,
                yaw_rad: -0.003,
                k1: 0.0,
                k2: 0.0,
            },
            baseline_mm: 150.0,
        };
        let r = paper_rig_from_robot();
        let target_robot = Vector3::new(590.0, -420.0, 730.0);
        // Put the target at (40, 30, 1500) mm in the rig frame.
        let t = Vector3::new(40.0, 30.0, 1500.0) - r * target_robot;
        let start_rig = Vector3::new(-150.0, 120.0, 1000.0);
        Self {
            name: "paper".into(),
            rig,
            image_size_px: (640, 480),
            rig_from_robot: r,
            stated_rig_from_robot: Some(r),
            robot_origin_rig_mm: t,
            target_robot_mm: target_robot,
            start_robot_mm: r.transpose() * (start_rig - t),
        }
    }

    /// The paper's setup with a parallel, ideal rig (exact model: eq. 12 holds exactly).
    pub fn paper_parallel() -> Self {
        Self {
            name: "paper-parallel".into(),
            rig: StereoRig::paper_nominal(),
            ..Self::paper()
        }
    }

    /// A robot-frame position in the rig frame.
    pub fn rig_from_robot_point(&self, p_robot_mm: &Vector3<f64>) -> Vector3<f64> {
        self.rig_from_robot * p_robot_mm + self.robot_origin_rig_mm
    }

    /// The target in the rig frame, mm.
    pub fn target_rig_mm(&self) -> Vector3<f64> {
        self.rig_from_robot_point(&self.target_robot_mm)
    }
}

/// Settings of one simulated approach.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    /// Gaussian pixel noise on every measured coordinate, px (default 0).
    pub noise_px: f64,
    /// Gaussian actuation noise per axis per step, mm: the robot does not go exactly where
    /// it is told, but reports where it went (default 0).
    pub actuation_noise_mm: f64,
    /// The longest run, in commands (default 60).
    pub max_steps: usize,
    /// Seed of the noise.
    pub seed: u64,
    /// Control settings.
    pub control: ControlConfig,
    /// Calibration settings.
    pub calibration: CalibrationConfig,
    /// One station whose end-effector centroid is off by a constant: (the station, by the
    /// commands made before it; px added to the right view's u on all its frames), as a
    /// mark's rim against a background edge biases it there.
    pub biased_station: Option<(usize, f64)>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            noise_px: 0.0,
            actuation_noise_mm: 0.0,
            max_steps: 60,
            seed: 0,
            control: ControlConfig::default(),
            calibration: CalibrationConfig::default(),
            biased_station: None,
        }
    }
}

/// One simulated frame, with the truth beside what the controller saw and did.
#[derive(Debug, Clone, PartialEq)]
pub struct SimFrame {
    /// Frame number, from 0.
    pub frame: u64,
    /// Seconds since the start (25 Hz).
    pub t_s: f64,
    /// The robot's reading, robot base frame, mm.
    pub robot_mm: Vector3<f64>,
    /// The measured (noisy) pixels.
    pub measured: MarkerPixels,
    /// The true pixels.
    pub truth_px: MarkerPixels,
    /// The true end-effector position, rig frame, mm.
    pub end_effector_rig_mm: Vector3<f64>,
    /// The controller's decision.
    pub decision: Decision,
}

/// The result of one simulated approach.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// Commands issued.
    pub steps: usize,
    /// Whether the controller declared arrival before `max_steps`.
    pub converged: bool,
    /// ‖true r_pq − r*‖ at the end, mm.
    pub final_true_error_mm: f64,
    /// The first step (1-based) whose command was position-based on all axes.
    pub pbvs_from_step: Option<usize>,
    /// Every frame.
    pub frames: Vec<SimFrame>,
    /// The true p for the target depth.
    pub true_p: crate::model::ParamVector,
    /// The controller at the end (its calibration state).
    pub controller: MixedController,
}

/// The measurement of one frame: exact projection plus noise. `None` when a mark leaves
/// the image or goes behind a camera.
fn observe(scn: &Scenario, q_rig: &Vector3<f64>, noise: f64, rng: &mut SimRng) -> Option<(MarkerPixels, MarkerPixels)> {
    let truth = MarkerPixels {
        target: scn.rig.project(&scn.target_rig_mm())?,
        end_effector: scn.rig.project(q_rig)?,
    };
    let (w, h) = (scn.image_size_px.0 as f64, scn.image_size_px.1 as f64);
    let inside = |p: &PixelUv| p.u >= 0.0 && p.v >= 0.0 && p.u < w && p.v < h;
    if ![
        truth.target.left,
        truth.target.right,
        truth.end_effector.left,
        truth.end_effector.right,
    ]
    .iter()
    .all(inside)
    {
        return None;
    }
    let mut noisy = |s: &StereoPixels| StereoPixels::from_array(s.as_array().map(|x| x + rng.gaussian(noise)));
    let measured = MarkerPixels {
        target: noisy(&truth.target),
        end_effector: noisy(&truth.end_effector),
    };
    Some((measured, truth))
}

/// Runs one closed-loop approach of `scn` with the controller `kind`.
pub fn simulate(scn: &Scenario, kind: ControllerKind, cfg: &SimConfig) -> SimResult {
    simulate_stated(scn, kind, cfg, scn.stated_rig_from_robot)
}

/// [`simulate`] with the controller told `stated` as the hand-eye rotation (`None`:
/// unknown) instead of the scene's `stated_rig_from_robot`, while the scene moves with its
/// true one.
pub fn simulate_stated(
    scn: &Scenario,
    kind: ControllerKind,
    cfg: &SimConfig,
    stated: Option<Matrix3<f64>>,
) -> SimResult {
    let mut pixel_rng = SimRng::stream(cfg.seed, 1);
    let mut robot_rng = SimRng::stream(cfg.seed, 2);
    let mut controller = MixedController::new(
        kind,
        cfg.control.clone(),
        cfg.calibration.clone(),
        stated,
        scn.image_size_px,
    );
    let r_star = Vector3::from(cfg.control.r_star_rig_mm);
    let target = scn.target_rig_mm();
    let mut robot = scn.start_robot_mm;
    let mut frames = Vec::new();
    let mut steps = 0usize;
    let mut converged = false;
    let frames_per_step = cfg.control.frames_per_step.max(1);
    let mut frame: u64 = 0;
    'run: while steps < cfg.max_steps {
        // The robot holds still; the controller sees `frames_per_step` frames.
        let mut moved = false;
        for _ in 0..frames_per_step {
            let q_rig = scn.rig_from_robot_point(&robot);
            let Some((mut measured, truth_px)) = observe(scn, &q_rig, cfg.noise_px, &mut pixel_rng) else {
                break 'run; // a mark left the view: the approach failed
            };
            if let Some((_, du)) = cfg.biased_station.filter(|b| b.0 == steps) {
                measured.end_effector.right.u += du;
            }
            let decision = controller.on_frame(frame, &measured, robot);
            let command = decision.command_robot_mm;
            let arrived = decision.arrived;
            frames.push(SimFrame {
                frame,
                t_s: frame as f64 / crate::recording::FRAME_RATE_HZ,
                robot_mm: robot,
                measured,
                truth_px,
                end_effector_rig_mm: q_rig,
                decision,
            });
            frame += 1;
            if arrived {
                converged = true;
                break 'run;
            }
            if let Some(u) = command {
                let noise = Vector3::from_fn(|_, _| robot_rng.gaussian(cfg.actuation_noise_mm));
                robot += u + noise;
                steps += 1;
                moved = true;
                break;
            }
        }
        if !moved {
            // A whole hold without a command: the robot stays at a station the controller
            // has already commanded from (a step too short to leave the station
            // tolerance), so it would wait for ever. The approach is stuck.
            break;
        }
    }
    let final_q = scn.rig_from_robot_point(&robot);
    SimResult {
        steps,
        converged,
        final_true_error_mm: ((target - final_q) - r_star).norm(),
        pbvs_from_step: crate::control::pbvs_from_step(
            frames
                .iter()
                .map(|f| (f.decision.mode, f.decision.command_robot_mm.is_some())),
        ),
        frames,
        true_p: scn.rig.p_vector(target.z),
        controller,
    }
}

impl SimResult {
    /// The run as the spec's summary JSON, with its `simulation` object.
    pub fn summary(&self) -> crate::summary::Summary {
        use crate::summary::{CalibrationSummary, FrameSummary, SimulationSummary, Summary};
        let frames = self
            .frames
            .iter()
            .map(|f| FrameSummary::used(f.frame, &f.measured, &f.decision))
            .collect();
        let calibration = CalibrationSummary::latest_valid(self.controller.calibrator());
        let mut s = Summary::new(frames, calibration);
        s.rig_changes = self.controller.rig_changes().to_vec();
        s.simulation = Some(SimulationSummary {
            steps: self.steps,
            converged: self.converged,
            final_true_error_mm: self.final_true_error_mm,
            pbvs_from_step: self.pbvs_from_step,
        });
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_no_rotation_known_the_loop_explores_first_then_converges() {
        // Three exploratory moves of 30 mm along the robot's axes, the rotation from them
        // (within ≈ 3°, `calibration::rotation_from_motions`), then the mixed law with the
        // rotation refined: the issue's ≤ 16 steps (exploration included) and ≤ 2 mm.
        let scn = Scenario::paper();
        for seed in 0..10 {
            let mut cfg = SimConfig {
                noise_px: 0.1,
                seed,
                ..SimConfig::default()
            };
            // Arrival is judged on the estimate, whose own error at arrival is up to ≈ 1 mm
            // here: a 2 mm tolerance would end anywhere up to ≈ 3 mm true, as the rendered
            // pre-grasp scenarios found (`PRE_GRASP_ARRIVAL_TOLERANCE_MM`).
            cfg.control.arrival_tolerance_mm = 1.0;
            let r = simulate_stated(&scn, ControllerKind::Mixed, &cfg, None);
            let commands: Vec<Vector3<f64>> = r.frames.iter().filter_map(|f| f.decision.command_robot_mm).collect();
            for (k, u) in commands.iter().take(3).enumerate() {
                let mut e = Vector3::zeros();
                e[k] = 30.0;
                assert!((u - e).norm() < 1e-9, "seed {seed}: exploratory move {k} was {u:?}");
            }
            let found = r.controller.rotation_in_force().expect("rotation found");
            let off = nalgebra::Rotation3::from_matrix_unchecked(found * scn.rig_from_robot.transpose()).angle();
            eprintln!(
                "seed {seed}: steps {} converged {} error {:.2} mm rotation off {:.2}°",
                r.steps,
                r.converged,
                r.final_true_error_mm,
                off.to_degrees()
            );
            assert!(
                r.converged && r.steps <= 16 && r.final_true_error_mm <= 2.0,
                "seed {seed}: {} steps, {:.2} mm",
                r.steps,
                r.final_true_error_mm
            );
        }
    }

    #[test]
    fn paper_scenario_has_the_target_where_the_paper_says() {
        let s = Scenario::paper();
        assert!((s.target_rig_mm() - Vector3::new(40.0, 30.0, 1500.0)).norm() < 1e-9);
        let start = s.rig_from_robot_point(&s.start_robot_mm);
        let d = (s.target_rig_mm() - start).norm();
        assert!(d > 300.0 && d < 900.0, "start {d} mm away");
    }

    #[test]
    fn a_run_whose_steps_never_leave_the_station_ends() {
        // Every position within the station tolerance: one command, then no new station.
        let mut cfg = SimConfig::default();
        cfg.calibration.station_tolerance_mm = 1e300;
        let r = simulate(&Scenario::paper(), ControllerKind::Mixed, &cfg);
        assert_eq!(r.steps, 1);
        assert!(!r.converged);
        assert_eq!(r.frames.len(), 2 * cfg.control.frames_per_step);
    }

    #[test]
    fn noise_free_mixed_run_converges_exactly_on_a_parallel_rig() {
        let r = simulate(
            &Scenario::paper_parallel(),
            ControllerKind::Mixed,
            &SimConfig::default(),
        );
        assert!(r.converged, "steps {} err {}", r.steps, r.final_true_error_mm);
        // Arrival is declared at 2 mm estimated with an exact estimate.
        assert!(r.final_true_error_mm <= 2.0 + 1e-6, "{}", r.final_true_error_mm);
    }
}
