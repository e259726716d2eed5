//! The paper's core in closed loop: Table III and the depth experiment of
//! section VI-A in simulation, the switch's safety, and the clamp.

use nalgebra::{Matrix3, Vector3};
use stereoservo::calibration::CalibrationConfig;
use stereoservo::control::Controller;
use stereoservo::control::{ControlConfig, ControllerKind, MixedController, Mode};
use stereoservo::experiments::{DepthExperiment, depth_experiment, run_controller, table_row};
use stereoservo::model::MarkerPixels;
use stereoservo::sim::point::{Scenario, SimConfig};

const SEEDS: u64 = 20;

#[test]
fn mixed_controller_at_one_pixel_converges_within_12_steps_and_5_mm() {
    let row = table_row(
        Controller::Mixed,
        &Scenario::paper(),
        &SimConfig::default(),
        1.0,
        0..SEEDS,
    );
    assert_eq!(row.converged, row.runs, "every run must arrive");
    assert!(row.median_steps <= 12.0, "median steps {}", row.median_steps);
    assert!(
        row.median_error_mm <= 5.0,
        "median final error {} mm",
        row.median_error_mm
    );
    // PBVS takes over only once the calibration is valid: never at the first step.
    assert!(
        row.median_pbvs_from.is_some_and(|s| s >= 2.0),
        "{:?}",
        row.median_pbvs_from
    );
}

#[test]
fn mixed_controller_at_half_a_pixel_converges_within_10_steps_and_3_mm() {
    let row = table_row(
        Controller::Mixed,
        &Scenario::paper(),
        &SimConfig::default(),
        0.5,
        0..SEEDS,
    );
    assert_eq!(row.converged, row.runs);
    assert!(row.median_steps <= 10.0, "median steps {}", row.median_steps);
    assert!(
        row.median_error_mm <= 3.0,
        "median final error {} mm",
        row.median_error_mm
    );
}

#[test]
fn literal_ibvs_is_the_papers_slow_one_and_mixed_is_faster() {
    // The literal K'p2 of eq. (40) has a depth gain of D'ku/Zp^2 = 0.067 per step: it needs
    // far more steps than the mixed law and stops short in depth (arrival is judged in
    // pixels, and 1.5 px of disparity is about 22 mm of depth at Zp = 1500 mm).
    let scn = Scenario::paper();
    let base = SimConfig::default();
    let lit = table_row(Controller::IbvsLiteral, &scn, &base, 0.0, 0..1);
    let mixed = table_row(Controller::Mixed, &scn, &base, 0.0, 0..1);
    assert!(
        lit.median_steps > 2.0 * mixed.median_steps,
        "literal {} mixed {}",
        lit.median_steps,
        mixed.median_steps
    );
    let depth_per_px = 1500.0f64.powi(2) / 150_000.0;
    assert!(
        lit.median_error_mm > 0.5 * depth_per_px && lit.median_error_mm < 2.0 * 1.5 * depth_per_px,
        "{}",
        lit.median_error_mm
    );
}

#[test]
fn depth_experiment_at_half_a_pixel_is_within_10_mm_rms_at_every_depth() {
    let rows = depth_experiment(&DepthExperiment::default(), &CalibrationConfig::default(), SEEDS);
    assert_eq!(rows.len(), 13);
    for r in &rows {
        assert!(
            r.rms_error_single_mm <= 10.0,
            "Zq {} mm: dZ RMS error {} mm",
            r.zq_mm,
            r.rms_error_single_mm
        );
        assert!(r.rms_error_single_mm > 0.0, "noise must show: Zq {}", r.zq_mm);
    }
}

/// Gaussian pixel noise for the tests here (xorshift64* and Box–Muller): any noise will
/// do, the claims below hold for every draw.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self, sigma: f64) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Feeds the controller a robot that moves only sideways (no change in depth).
#[test]
fn pure_lateral_motion_never_calibrates_and_never_moves_by_pbvs() {
    let scn = Scenario::paper_parallel();
    let mut ctl = MixedController::new(
        ControllerKind::Mixed,
        ControlConfig::default(),
        CalibrationConfig::default(),
        Some(Matrix3::identity()),
        (640, 480),
    );
    let target = Vector3::new(40.0, 30.0, 1500.0);
    let mut rng = Noise(0x9e37_79b9_7f4a_7c15);
    let mut frame = 0;
    let mut commands = 0;
    for k in 0..30 {
        // A square path in X and Y at a fixed depth.
        let q = Vector3::new(-100.0 + 20.0 * (k % 5) as f64, 80.0 - 20.0 * (k / 5 % 5) as f64, 1100.0);
        for _ in 0..10 {
            let noisy = |p: Vector3<f64>, rng: &mut Noise| {
                let s = scn.rig.project(&p).unwrap();
                stereoservo::model::StereoPixels::from_array(s.as_array().map(|x| x + rng.gaussian(0.3)))
            };
            let obs = MarkerPixels {
                target: noisy(target, &mut rng),
                end_effector: noisy(q, &mut rng),
            };
            let d = ctl.on_frame(frame, &obs, q);
            frame += 1;
            assert_ne!(
                d.mode,
                Mode::Pbvs,
                "PBVS move from an uncalibrated rig at frame {frame}"
            );
            assert!(d.t_p.iter().all(|&t| !t));
            commands += d.command_robot_mm.is_some() as usize;
        }
    }
    assert!(commands > 0, "IBVS must still command");
    assert!(ctl.calibrator().latest_valid().is_none());
    assert!(ctl.calibration().is_some_and(|c| !c.is_valid()));
}

#[test]
fn no_command_is_ever_longer_than_the_clamp() {
    let scn = Scenario::paper();
    for clamp in [100.0, 30.0] {
        let mut base = SimConfig::default();
        base.control.max_step_mm = clamp;
        for c in Controller::TABLE_III {
            for seed in 0..3 {
                let r = run_controller(
                    c,
                    &scn,
                    &SimConfig {
                        noise_px: 1.0,
                        seed,
                        ..base.clone()
                    },
                );
                for f in &r.frames {
                    if let Some(u) = f.decision.command_robot_mm {
                        assert!(u.norm() <= clamp * (1.0 + 1e-12), "{:?}: {} mm > {clamp}", c, u.norm());
                    }
                }
            }
        }
    }
}
