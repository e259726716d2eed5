//! Detecting that the rig moved (a bumped or re-mounted rig): every new station is tested
//! against the calibration in force.
//!
//! The target P is still in the robot frame (eq. 14) and the hand-eye rotation is known,
//! so over a step (a → b) eq. (23) predicts Δs_pq from the robot's motion alone. When the
//! rig moves, P jumps in both images without any robot motion to explain it, and the
//! steps across and after the move no longer fit eq. (23) with the old p (p6 = D'ku/Zp
//! changes with the rig's depth, p1..p4 with a rotation). The test takes the newest step
//! with each station's *own* target pixels (the window averages the target, which would
//! hide the jump), its residual e of eq. (23) at the calibration in force, and the
//! covariance C of e predicted from the fit: the pixel noise of one frame σ̂ (which the
//! fit of eq. 38 estimates from its own residuals, so it also absorbs model error such as
//! an unmodelled lens distortion), divided by the frames each station averaged, carried
//! through the derivatives of e with respect to the 16 measured pixel coordinates, plus
//! the uncertainty of p itself (J_p Σ_p J_pᵀ), that of the hand-eye rotation where it is
//! estimated (J_ω Σ_ω J_ωᵀ: the step's Δr_pq is the robot's motion turned by it), and the
//! fit's RMS residual on each row (what the model leaves unexplained). The pixel noise is the larger of the fit's estimate and
//! the scatter of the frames about their station's mean over the window: a fit over a
//! short window overfits and underestimates it. Only the four image rows (u1, v1, u2, v2)
//! of e are tested: the fifth, dx', is the difference of the two u rows. The statistic
//! χ² = eᵀ C⁻¹ e has 4 degrees of freedom when nothing changed; a change is declared when
//! it exceeds the χ²₄ quantile of the configured false-alarm probability per station.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::residual::eq23_residual;
use super::stations::{Station, WindowData};
use super::validity::CalibrationEstimate;
use crate::model::{MarkerPixels, StereoPixels};

/// Settings of the rig-change test. Every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigChangeConfig {
    /// Whether new stations are tested at all (default true).
    pub enabled: bool,
    /// Probability that one tested station is declared a change when nothing changed,
    /// under the Gaussian noise model of the fit (default 1e-9: a threshold of χ²₄ ≈ 47.9;
    /// the real residuals have heavier tails than the model, from segmentation bias and
    /// model error, and the margin keeps false alarms out of every scenario while a rig
    /// moved by a few millimetres still gives χ² in the thousands).
    pub false_alarm_per_station: f64,
    /// Fewest stations the calibration in force must have been estimated from for a
    /// station to be tested against it (default 6): the fit's estimate of the pixel noise
    /// needs residual degrees of freedom, and a fit over three stations is nearly exact.
    pub min_stations: usize,
    /// Relative floor of the eigenvalues of the predicted covariance C, as a fraction of
    /// its largest (default 0.01): the floor keeps model error along a direction the noise
    /// hardly reaches from being amplified.
    pub covariance_floor: f64,
}

impl Default for RigChangeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            false_alarm_per_station: 1e-9,
            min_stations: 6,
            covariance_floor: 0.01,
        }
    }
}

impl RigChangeConfig {
    /// The χ²₄ threshold of `false_alarm_per_station`.
    pub fn threshold(&self) -> f64 {
        chi2_4_quantile_upper(self.false_alarm_per_station)
    }
}

/// The outcome of testing one new station against the calibration in force.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StationTest {
    /// The statistic χ² = eᵀ C⁻¹ e of the newest step (4 degrees of freedom).
    pub chi2: f64,
    /// The threshold it was compared with.
    pub threshold: f64,
    /// RMS of the step's residual of eq. (23) over its four image rows, px.
    pub residual_rms_px: f64,
}

impl StationTest {
    /// Whether the test declares a change of the rig.
    pub fn is_change(&self) -> bool {
        self.chi2 > self.threshold
    }
}

/// A detected change of the rig, as the summary's `rig_changes` lists it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigChange {
    /// The frame at which the change was detected.
    pub frame: u64,
    /// The test statistic χ² of the station that showed it (4 degrees of freedom).
    pub statistic: f64,
    /// The threshold it exceeded.
    pub threshold: f64,
    /// RMS of that step's residual of eq. (23) at the calibration in force, px.
    pub residual_rms_px: f64,
    /// Stations dropped from the window.
    pub stations_dropped: usize,
    /// The frame at which the calibration that was dropped had been estimated.
    pub stale_calibration_frame: Option<u64>,
}

/// The data of one step with each station's own target pixels.
fn step_data(a: &Station, b: &Station) -> WindowData {
    WindowData {
        obs: vec![a.observation(), b.observation()],
        q_rig_mm: vec![a.q_rig_mm, b.q_rig_mm],
        robot_mm: vec![a.robot_mm, b.robot_mm],
        n_frames: vec![a.n_frames, b.n_frames],
        rig_from_robot: a.rig_from_robot,
        kv_over_ku: 1.0,
    }
}

/// The pixel coordinates of one station's observation, [Q (4), P (4)].
fn coordinates(obs: &MarkerPixels) -> [f64; 8] {
    let (q, p) = (obs.end_effector.as_array(), obs.target.as_array());
    [q[0], q[1], q[2], q[3], p[0], p[1], p[2], p[3]]
}

fn with_coordinates(c: &[f64; 8]) -> MarkerPixels {
    MarkerPixels {
        end_effector: StereoPixels::from_array([c[0], c[1], c[2], c[3]]),
        target: StereoPixels::from_array([c[4], c[5], c[6], c[7]]),
    }
}

/// The fewest stations a valid estimate is tested against when the window's newest fit
/// failed on its residual ([`TestGate::Misfit`]): those of any valid estimate.
pub const MIN_STATIONS_ON_MISFIT: usize = 3;

/// Which estimates a step may be tested against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TestGate {
    /// Estimates from at least [`RigChangeConfig::min_stations`] stations.
    Ordinary,
    /// Estimates from at least [`MIN_STATIONS_ON_MISFIT`] stations: the window's newest
    /// fit, over the estimate's stations and the later ones, failed on its residual (they
    /// no longer fit one rig), a sign of a change independent of the step's own. A rig
    /// moved before the calibration had the stations of an ordinary test is then tested
    /// too, and a fit over few stations, whose noise estimate is poor, can raise an alarm
    /// only with the window's misfit behind it.
    Misfit,
}

impl TestGate {
    /// The fewest stations an estimate needs to be tested behind this gate.
    pub fn fewest_stations(self, cfg: &RigChangeConfig) -> usize {
        match self {
            TestGate::Ordinary => cfg.min_stations,
            TestGate::Misfit => cfg.min_stations.min(MIN_STATIONS_ON_MISFIT),
        }
    }
}

/// Tests the step (`a` → `b`) against the valid estimate `est`: `None` when `est` is not
/// valid, has fewer stations than `gate` admits, or the numbers are not finite.
pub fn test_step(
    a: &Station,
    b: &Station,
    est: &CalibrationEstimate,
    scatter_noise_px: f64,
    cfg: &RigChangeConfig,
    gate: TestGate,
) -> Option<StationTest> {
    let p = est.valid_p()?;
    if est.stations < gate.fewest_stations(cfg) {
        return None;
    }
    // The centroids as the estimate's model of eq. (12) sees them: undistorted by the
    // lens distortion estimated with p.
    let data = est.frame().window(&step_data(a, b));
    let data = match est.valid_distortion() {
        Some(d) => d.undistort_window(&data),
        None => data,
    };
    let (e5, jac_p5) = eq23_residual(&data, 0, 1, p);
    let e: SVector<f64, 4> = e5.fixed_rows::<4>(0).into_owned();
    let jac_p: SMatrix<f64, 4, 7> = jac_p5.fixed_rows::<4>(0).into_owned();
    let sigma2 = est.pixel_noise_px.max(scatter_noise_px).powi(2);
    let model2 = est.rms_residual_px.powi(2);
    if !(e.iter().all(|x| x.is_finite()) && sigma2.is_finite() && sigma2 > 0.0 && model2.is_finite()) {
        return None;
    }
    // Pixel noise through central differences of e (eq. 23 is smooth in the pixels).
    let mut cov = SMatrix::<f64, 4, 4>::zeros();
    let h = 1e-3;
    for station in 0..2 {
        let base = coordinates(&data.obs[station]);
        let var = sigma2 / data.n_frames[station].max(1) as f64;
        for k in 0..8 {
            let shifted = |delta: f64| {
                let mut c = base;
                c[k] += delta;
                let mut d = data.clone();
                d.obs[station] = with_coordinates(&c);
                eq23_residual(&d, 0, 1, p).0.fixed_rows::<4>(0).into_owned()
            };
            let g: SVector<f64, 4> = (shifted(h) - shifted(-h)) / (2.0 * h);
            cov += var * g * g.transpose();
        }
    }
    if let Some(cov_p) = est.covariance {
        cov += jac_p * cov_p * jac_p.transpose();
    }
    if est.hand_eye.rotation_estimated {
        cov += rotation_term(&data, p, &est.hand_eye.rotation_covariance);
    }
    // What the model leaves unexplained over the window's steps (lens distortion,
    // segmentation bias), on each row.
    cov += SMatrix::<f64, 4, 4>::identity() * model2;
    let chi2 = floored_chi2(&cov, &e, cfg.covariance_floor)?;
    Some(StationTest {
        chi2,
        threshold: cfg.threshold(),
        residual_rms_px: (e.norm_squared() / 4.0).sqrt(),
    })
}

/// The covariance the rotation's own uncertainty gives the residual e of the step in
/// `data` (J_ω Σ_ω J_ωᵀ): the step's Δr_pq is the robot's motion turned by the rotation
/// in use, and Σ_ω (a rotation vector in the rig frame, as
/// [`HandEyeEstimate::rotation_covariance`](super::hand_eye::HandEyeEstimate)) is how well
/// that turn is known. J_ω by central differences, both stations turned about each rig
/// axis. Without it, a calibration whose rotation was estimated over a few stations (σ
/// ≈ 1°) saw a 100 mm step 1° off as a moved rig (`rough-hand-eye`, `hand_eye =
/// "estimate"`, `max_goal_sigma_mm = 1.5`: χ² 87 at 0.70 px, a false change that dropped
/// the window and left the rotation 3° off).
fn rotation_term(
    data: &WindowData,
    p: &crate::model::ParamVector,
    cov_omega: &nalgebra::Matrix3<f64>,
) -> SMatrix<f64, 4, 4> {
    let h = 1e-5;
    let mut jac = SMatrix::<f64, 4, 3>::zeros();
    for axis in 0..3 {
        let turned = |angle: f64| {
            let mut omega = nalgebra::Vector3::zeros();
            omega[axis] = angle;
            let turn = nalgebra::Rotation3::new(omega);
            let mut d = data.clone();
            for q in &mut d.q_rig_mm {
                *q = turn * *q;
            }
            eq23_residual(&d, 0, 1, p).0.fixed_rows::<4>(0).into_owned()
        };
        jac.set_column(axis, &((turned(h) - turned(-h)) / (2.0 * h)));
    }
    jac * cov_omega * jac.transpose()
}

/// eᵀ C⁻¹ e with the eigenvalues of C floored at `floor` times the largest.
fn floored_chi2(cov: &SMatrix<f64, 4, 4>, e: &SVector<f64, 4>, floor: f64) -> Option<f64> {
    let eig = cov.symmetric_eigen();
    let largest = eig.eigenvalues.amax();
    if !(largest.is_finite() && largest > 0.0) {
        return None;
    }
    let min = largest * floor.clamp(1e-12, 1.0);
    let proj = eig.eigenvectors.transpose() * e;
    let chi2: f64 = (0..4).map(|k| proj[k] * proj[k] / eig.eigenvalues[k].max(min)).sum();
    chi2.is_finite().then_some(chi2)
}

/// P(χ²₄ > x) = e^(−x/2) (1 + x/2).
fn chi2_4_survival(x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    (-x / 2.0).exp() * (1.0 + x / 2.0)
}

/// The x with P(χ²₄ > x) = `alpha`, by bisection (alpha clamped to [1e-15, 0.5]).
pub fn chi2_4_quantile_upper(alpha: f64) -> f64 {
    let alpha = if alpha.is_finite() {
        alpha.clamp(1e-15, 0.5)
    } else {
        1e-9
    };
    let (mut lo, mut hi) = (0.0f64, 200.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if chi2_4_survival(mid) > alpha {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::calibration::{ParameterPrior, calibrate};
    use crate::rig::StereoRig;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    /// A move of the rig: a point's rig coordinates before it to after it.
    type RigMove = dyn Fn(Vector3<f64>) -> Vector3<f64>;

    /// Stations of Q at `positions` (rig frame before any move) seeing the still target,
    /// through the rig moved by `move_rig` (a point's rig coordinates after the move).
    fn stations(positions: &[Vector3<f64>], move_rig: impl Fn(Vector3<f64>) -> Vector3<f64>) -> Vec<Station> {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        positions
            .iter()
            .map(|q| {
                let obs = MarkerPixels {
                    target: rig.project(&move_rig(target)).expect("target in view"),
                    end_effector: rig.project(&move_rig(*q)).expect("mark in view"),
                };
                station(*q, &obs)
            })
            .collect()
    }

    /// A station of 10 frames of `obs` under the robot reading `robot_mm` (the rig frame
    /// the robot's).
    fn station(robot_mm: Vector3<f64>, obs: &MarkerPixels) -> Station {
        let mut s = Station::new(robot_mm, &Matrix3::identity(), obs);
        for _ in 1..10 {
            s.add(obs);
        }
        s
    }

    /// A zig-zag approach of `n` stations, as the excitation of the image-based phase
    /// makes.
    fn zig_zag(n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|k| {
                let side = if k % 2 == 0 { 30.0 } else { -30.0 };
                Vector3::new(
                    -150.0 + 12.0 * k as f64 + side,
                    120.0 - 8.0 * k as f64 - side,
                    900.0 + 50.0 * k as f64,
                )
            })
            .collect()
    }

    #[test]
    fn a_moved_rig_fails_the_test_and_a_still_one_passes() {
        let path = zig_zag(8);
        let window = stations(&path[..7], |x| x);
        let cfg = crate::calibration::CalibrationConfig::default();
        let prior = ParameterPrior::from_config(&cfg, 640, 480);
        let est = calibrate(&window, &cfg, prior.as_ref());
        assert!(est.is_valid(), "{:?}", est.invalidity);
        let test_cfg = RigChangeConfig::default();
        let still = stations(&path[6..8], |x| x);
        let t = test_step(&still[0], &still[1], &est, 0.0, &test_cfg, TestGate::Ordinary).expect("a test");
        assert!(!t.is_change(), "{t:?}");
        // Moves far smaller than a bump: 5 mm sideways, 10 mm in depth, 2° of yaw about
        // the rig origin (a rotation shifts P and Q alike, so s_pq sees only a little of it).
        let moves: [Box<RigMove>; 3] = [
            Box::new(|x| x - Vector3::new(5.0, 0.0, 0.0)),
            Box::new(|x| x - Vector3::new(0.0, 0.0, 10.0)),
            Box::new(|x| Rotation3::from_axis_angle(&Vector3::y_axis(), 2f64.to_radians()) * x),
        ];
        for (k, moved) in moves.iter().enumerate() {
            let after = stations(&path[7..8], moved);
            let t = test_step(&still[0], &after[0], &est, 0.0, &test_cfg, TestGate::Ordinary).expect("a test");
            assert!(t.is_change(), "move {k}: {t:?}");
        }
    }

    /// Before: the rotation in use was taken as exact, and a step 2σ of the rotation's
    /// own uncertainty off was a change.
    #[test]
    fn a_step_as_far_off_as_the_rotations_uncertainty_is_no_change() {
        let path = zig_zag(7);
        let cfg = crate::calibration::CalibrationConfig::default();
        let prior = ParameterPrior::from_config(&cfg, 640, 480);
        let mut est = calibrate(&stations(&path, |x| x), &cfg, prior.as_ref());
        assert!(est.is_valid(), "{:?}", est.invalidity);
        // A 100 mm step along the robot's x whose motion in the rig is turned 2° about
        // the optical axis (Z) from what the rotation in use says.
        let a = stations(&path[6..7], |x| x);
        let reported = path[6] + Vector3::new(100.0, 0.0, 0.0);
        let turned =
            path[6] + Rotation3::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()) * Vector3::new(100.0, 0.0, 0.0);
        let seen = stations(&[turned], |x| x);
        let b = station(reported, &seen[0].observation());
        let test_cfg = RigChangeConfig::default();
        let held = test_step(&a[0], &b, &est, 0.0, &test_cfg, TestGate::Ordinary).expect("a test");
        assert!(held.is_change(), "the rotation held exact: {held:?}");
        // The same rotation, estimated to 1° (σ about each rig axis): the step is 2σ off.
        est.hand_eye.rotation_estimated = true;
        est.hand_eye.rotation_covariance = Matrix3::identity() * 1f64.to_radians().powi(2);
        let t = test_step(&a[0], &b, &est, 0.0, &test_cfg, TestGate::Ordinary).expect("a test");
        assert!(!t.is_change(), "{t:?}");
        assert!(t.chi2 < 9.4877, "within the χ²₄ 5 % quantile: {t:?}");
        // A rig moved as `bumped-rig`'s, (30, −20, 90) mm, still shows after the same step.
        let moved = stations(&[turned], |x| x - Vector3::new(30.0, -20.0, 90.0));
        let c = station(reported, &moved[0].observation());
        let t = test_step(&a[0], &c, &est, 0.0, &test_cfg, TestGate::Ordinary).expect("a test");
        assert!(t.is_change(), "{t:?}");
    }

    #[test]
    fn a_calibration_from_few_stations_is_tested_only_behind_a_misfit() {
        let path: Vec<Vector3<f64>> = (0..6)
            .map(|k| {
                let side = if k % 2 == 0 { 30.0 } else { -30.0 };
                Vector3::new(-150.0 + 12.0 * k as f64 + side, 120.0 - side, 900.0 + 60.0 * k as f64)
            })
            .collect();
        let cfg = crate::calibration::CalibrationConfig::default();
        let prior = ParameterPrior::from_config(&cfg, 640, 480);
        let est = calibrate(&stations(&path[..4], |x| x), &cfg, prior.as_ref());
        assert!(est.is_valid(), "{:?}", est.invalidity);
        assert_eq!(est.stations, 4);
        let test_cfg = RigChangeConfig::default();
        let still = stations(&path[3..5], |x| x);
        let moved = stations(&path[4..5], |x| x - Vector3::new(30.0, -20.0, 90.0));
        // Fewer stations than an ordinary test needs: not tested.
        assert!(test_step(&still[0], &moved[0], &est, 0.0, &test_cfg, TestGate::Ordinary).is_none());
        // Behind a misfit of the window: tested, the moved rig a change, the still one not.
        let t = test_step(&still[0], &moved[0], &est, 0.0, &test_cfg, TestGate::Misfit).expect("a test");
        assert!(t.is_change(), "{t:?}");
        let t = test_step(&still[0], &still[1], &est, 0.0, &test_cfg, TestGate::Misfit).expect("a test");
        assert!(!t.is_change(), "{t:?}");
    }

    #[test]
    fn chi2_quantiles_match_tables() {
        // Tabulated upper quantiles of χ²₄.
        for (alpha, x) in [(0.05, 9.4877), (0.01, 13.2767), (0.001, 18.4668)] {
            let q = chi2_4_quantile_upper(alpha);
            assert!((q - x).abs() < 2e-3, "alpha {alpha}: {q} vs {x}");
        }
        // e^(−x/2)(1 + x/2) = 1e-9 at x ≈ 48.3.
        assert!((chi2_4_survival(chi2_4_quantile_upper(1e-9)) / 1e-9 - 1.0).abs() < 1e-6);
    }
}
