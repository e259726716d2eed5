//! The online part of the self-calibration: the stations of a run, kept as the robot
//! reports its positions, and the latest estimate over the window.

use nalgebra::{Matrix3, Vector3};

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

    /// The window's data as the estimators use it.
    pub fn window(&self) -> WindowData {
        WindowData::from_stations(&self.stations)
    }
}
