//! The online part of the self-calibration: the stations of a run, kept as the robot
//! reports its positions, and the latest estimate over the window.

use nalgebra::{Matrix3, Vector3};

use super::change::{StationTest, test_step};
use super::config::{CalibrationConfig, ParameterPrior};
use super::estimate::calibrate;
use super::stations::{Station, WindowData};
use super::validity::CalibrationEstimate;
use crate::model::MarkerPixels;

/// Keeps the stations of a run and the latest calibration: the online part of the
/// self-calibration.
#[derive(Debug, Clone)]
pub struct OnlineCalibrator {
    cfg: CalibrationConfig,
    rig_from_robot: Matrix3<f64>,
    prior: Option<ParameterPrior>,
    stations: Vec<Station>,
    latest: Option<CalibrationEstimate>,
    latest_valid: Option<(CalibrationEstimate, u64)>,
    stations_started: u64,
}

impl OnlineCalibrator {
    /// A calibrator for a rig whose hand-eye rotation is `rig_from_robot`, with images of
    /// `image_size_px` = (width, height) pixels (for the principal-point prior).
    pub fn new(cfg: CalibrationConfig, rig_from_robot: Matrix3<f64>, image_size_px: (u32, u32)) -> Self {
        let prior = ParameterPrior::from_config(&cfg, image_size_px.0, image_size_px.1);
        Self {
            cfg,
            rig_from_robot,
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
        let est = calibrate(&self.stations, &self.cfg, self.prior.as_ref());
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
