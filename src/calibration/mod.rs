//! Online self-calibration of the stereo rig from the robot's own motion (section IV,
//! eqs. 13–29, and the refinement of eq. 38).
//!
//! The robot reports where its end-effector is; the rig sees how the mark Q moves in both
//! images while the target P stays still (eq. 14). Each robot position the robot holds is
//! a [`Station`]: the frames seen there are averaged (temporal averaging while the robot is
//! still). A *step* is a pair of stations; eq. (23) relates the change of the image
//! feature over a step, Δs_pq, to the change of the relative position, Δr_pq = −ΔQ, read
//! from the robot and turned into the rig frame with the hand-eye rotation.
//!
//! The estimate is made in four stages, each one a named function:
//! 1. [`closed_form_p6_p7`]: eqs. (24)–(27) on three key stations (nearest, middle and
//!    farthest in depth), with the spurious root of (25) removed and the sign of (27)
//!    corrected (paper-notes items 2–3);
//! 2. [`fit_disparity_model`]: eq. (24) in least squares over every station of the window;
//! 3. [`linear_p1_p5`]: eqs. (28)–(29) over every step, with the corrected sign of (28);
//! 4. [`refine_eq38`]: the nonlinear least squares of eq. (38) over every step, by
//!    Levenberg–Marquardt, which also gives the covariance of p.
//!
//! [`CalibrationEstimate`] then says whether the result is valid (the switch T_p of
//! eq. 36), and why not when it is not.
//!
//! Files: `change` (the test of each new station against the calibration in force, which
//! detects a moved rig), `config` (settings and prior), `distortion` (the lens distortion k1,
//! the rig's toe-in and the correction of the centroids), `nuisance` (k1 and the toe-in
//! profiled out of eq. 38), `stations` (stations, window, steps), `closed_form`
//! (stages 1–3), `residual` (eq. 23 over one step), `refine` (stage 4), `covariance` (the
//! sandwich covariance of stage 4), `validity` (the checks), `estimate` (the stages in
//! order), `relative_position` (eq. 30 once calibrated) and `online` (the calibrator of a
//! run).

mod change;
mod closed_form;
mod config;
mod covariance;
mod distortion;
mod estimate;
mod exploration;
mod hand_eye;
mod nuisance;
pub(crate) mod online;
mod refine;
mod relative_position;
mod residual;
mod stations;
#[cfg(test)]
mod tests;
mod validity;

pub use change::{
    MIN_STATIONS_ON_MISFIT, RigChange, RigChangeConfig, StationTest, TestGate, chi2_4_quantile_upper, test_step,
};
pub use closed_form::{DisparityFit, closed_form_p6_p7, fit_disparity_model, linear_p1_p5};
pub use config::{CalibrationConfig, HandEyeMode, KvOverKuEstimation, ParameterPrior, is_bt601_size};
pub use distortion::{DistortionConfig, DistortionEstimate, LensDistortion};
pub use estimate::{calibrate, calibrate_window};
pub use hand_eye::{HandEyeEstimate, ModelFrame};
pub use online::{CARRIED_PRIOR_INFLATION, FrameUse, OnlineCalibrator, carried_prior};
pub use refine::{Refined, refine_eq38};
pub use relative_position::{
    RelativePosition, RelativePositionEstimator, UsableCalibration, estimate_relative_position,
};
pub use residual::eq23_residual;
pub use stations::{Station, WindowData, key_stations, mean_target};
pub use validity::{CalibrationEstimate, Invalidity};
