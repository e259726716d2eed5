//! The online part of the self-calibration: the stations of a run, kept as the robot
//! reports its positions, and the latest estimate over the window.

use nalgebra::{Matrix3, Vector3};

use super::change::{StationTest, test_step};
use super::config::{CalibrationConfig, ParameterPrior};
use super::estimate::calibrate;
use super::hand_eye::{HandEyeEstimate, ModelFrame, rotation_from_motions};
use super::stations::{Station, WindowData};
use super::validity::{CalibrationEstimate, Invalidity};
use crate::model::MarkerPixels;

/// The prior of a rotation found from the first motions (when none was stated), per
/// axis, degrees: the closed form reads the moves' directions through a nominal model (the
/// prior's focal length and principal points), a few degrees off a real rig's.
const FOUND_ROTATION_PRIOR_DEG: f64 = 20.0;

/// Keeps the stations of a run and the latest calibration: the online part of the
/// self-calibration.
#[derive(Debug, Clone)]
pub struct OnlineCalibrator {
    cfg: CalibrationConfig,
    /// The rotation the stations are turned with: the stated one, the one found from the
    /// first motions, or (neither yet) the identity.
    rig_from_robot: Matrix3<f64>,
    /// Whether `rig_from_robot` is known (stated, or found from the motions).
    rotation_known: bool,
    /// The goal r*, rig frame, mm: where the rotation's uncertainty is judged.
    goal_rig_mm: Vector3<f64>,
    /// The image size, px (the nominal model of the closed form of the rotation).
    image_size_px: (u32, u32),
    prior: Option<ParameterPrior>,
    stations: Vec<Station>,
    latest: Option<CalibrationEstimate>,
    latest_valid: Option<(CalibrationEstimate, u64)>,
    stations_started: u64,
}

impl OnlineCalibrator {
    /// A calibrator for a rig whose hand-eye rotation is stated as `rig_from_robot`
    /// (`None`: not known at all; it is then found from the first motions), with images of
    /// `image_size_px` = (width, height) pixels (for the principal-point prior).
    pub fn new(cfg: CalibrationConfig, rig_from_robot: Option<Matrix3<f64>>, image_size_px: (u32, u32)) -> Self {
        let prior = ParameterPrior::from_config(&cfg, image_size_px.0, image_size_px.1);
        Self {
            cfg,
            rig_from_robot: rig_from_robot.unwrap_or_else(Matrix3::identity),
            rotation_known: rig_from_robot.is_some(),
            goal_rig_mm: Vector3::zeros(),
            image_size_px,
            prior,
            stations: Vec::new(),
            latest: None,
            latest_valid: None,
            stations_started: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &CalibrationConfig {
        &self.cfg
    }

    /// Sets the goal r* (rig frame, mm) the rotation's uncertainty is judged on.
    pub fn set_goal(&mut self, goal_rig_mm: Vector3<f64>) {
        self.goal_rig_mm = goal_rig_mm;
    }

    /// The hand-eye rotation stations are turned with now, when it is known (stated, or
    /// found from the motions): the prior of the estimate.
    pub fn prior_rotation(&self) -> Option<Matrix3<f64>> {
        self.rotation_known.then_some(self.rig_from_robot)
    }

    /// Finds the rotation from the window's motions when none is known (see
    /// [`rotation_from_motions`]): turns the stations with it and widens the rotation's
    /// prior. Returns how many independent moves were seen when it cannot yet.
    fn find_rotation(&mut self) -> Result<(), usize> {
        if self.rotation_known {
            return Ok(());
        }
        let prior = ParameterPrior::from_config(&self.cfg, self.image_size_px.0, self.image_size_px.1);
        let (cx, cy, f) = match prior {
            Some(pr) => (pr.mean[0], pr.mean[1], pr.mean[4]),
            None => (
                (self.image_size_px.0 as f64 - 1.0) / 2.0,
                (self.image_size_px.1 as f64 - 1.0) / 2.0,
                self.cfg.focal_length_prior_px,
            ),
        };
        let r = rotation_from_motions(&self.stations, (cx, cy), f)?;
        self.rig_from_robot = r;
        self.rotation_known = true;
        self.cfg.hand_eye_prior_deg = self.cfg.hand_eye_prior_deg.max(FOUND_ROTATION_PRIOR_DEG);
        // A rotation read through a nominal model is a start, never an answer.
        self.cfg.hand_eye = super::config::HandEyeMode::Estimate;
        for s in &mut self.stations {
            *s = s.turned(&r);
        }
        Ok(())
    }

    /// Adds one frame: its marker pixels and the robot's reading. Returns whether the
    /// frame started a new station (the robot had moved).
    pub fn add_frame(&mut self, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> bool {
        if let Some(last) = self.stations.last_mut()
            && (last.robot_mm - robot_mm).norm() <= self.cfg.station_tolerance_mm
        {
            last.add(obs);
            return false;
        }
        self.stations.push(Station::new(robot_mm, &self.rig_from_robot, obs));
        self.stations_started += 1;
        let excess = self.stations.len().saturating_sub(self.cfg.window_stations.max(3));
        if excess > 0 {
            self.stations.drain(..excess);
        }
        true
    }

    /// The stations in the window, oldest first.
    pub fn stations(&self) -> &[Station] {
        &self.stations
    }

    /// Re-estimates p over the window; `frame` is the frame number it is made at.
    pub fn update(&mut self, frame: u64) -> &CalibrationEstimate {
        if let Err(moves) = self.find_rotation() {
            let mut est = CalibrationEstimate::invalid(Invalidity::RotationUnknown { moves }, self.stations.len(), 0.0);
            est.hand_eye = HandEyeEstimate::held(ModelFrame {
                rig_from_robot: self.rig_from_robot,
                kv_over_ku: 1.0,
            });
            return self.latest.insert(est);
        }
        let mut est = calibrate(&self.stations, &self.cfg, self.prior.as_ref());
        est.judge_hand_eye(&self.cfg, &self.goal_rig_mm);
        if est.is_valid() {
            self.latest_valid = Some((est.clone(), frame));
        }
        self.latest.insert(est)
    }

    /// The most recent estimate, valid or not.
    pub fn latest(&self) -> Option<&CalibrationEstimate> {
        self.latest.as_ref()
    }

    /// The most recent valid estimate and the frame it was made at.
    pub fn latest_valid(&self) -> Option<(&CalibrationEstimate, u64)> {
        self.latest_valid.as_ref().map(|(e, f)| (e, *f))
    }

    /// How many stations the run has started so far (the newest station's number,
    /// counting from 1; dropped stations count).
    pub fn stations_started(&self) -> u64 {
        self.stations_started
    }

    /// Tests station number `number` (see [`Self::stations_started`]) against the
    /// estimate `est` over the step from the station before it: `None` when either is
    /// no longer in the window or `est` is not valid.
    pub fn test_station(&self, number: u64, est: &CalibrationEstimate) -> Option<StationTest> {
        let back = usize::try_from(self.stations_started.checked_sub(number)?).ok()?;
        let newer = self.stations.len().checked_sub(1 + back)?;
        let older = newer.checked_sub(1)?;
        test_step(
            &self.stations[older],
            &self.stations[newer],
            est,
            self.scatter_noise_px(),
            &self.cfg.rig_change,
        )
    }

    /// The pixel noise of one frame, px, from the scatter of the frames about their
    /// station's mean, pooled over the window (0 when no station has two frames).
    pub fn scatter_noise_px(&self) -> f64 {
        let (ss, dof) = self
            .stations
            .iter()
            .map(Station::scatter)
            .fold((0.0, 0usize), |(s, d), (ss, dof)| (s + ss, d + dof));
        if dof == 0 { 0.0 } else { (ss / dof as f64).sqrt() }
    }

    /// Forgets every station and estimate (the rig moved: what was seen before no longer
    /// fits): the window starts again with this frame as its only station. Returns how
    /// many stations were dropped.
    pub fn restart(&mut self, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> usize {
        let dropped = self.stations.len();
        self.stations.clear();
        self.stations.push(Station::new(robot_mm, &self.rig_from_robot, obs));
        self.stations_started += 1;
        self.latest = None;
        self.latest_valid = None;
        dropped
    }

    /// The window's data as the estimators use it.
    pub fn window(&self) -> WindowData {
        WindowData::from_stations(&self.stations)
    }
}
