//! The configuration file (`--config cfg.toml`): one TOML table per stage, every field
//! optional with a documented default.
//!
//! ```toml
//! [vision]          # colour classes, blob limits (vision::VisionConfig)
//! [calibration]     # window, validity thresholds, priors (calibration::CalibrationConfig)
//! [control]         # gains, IBVS variant, clamp, arrival (control::ControlConfig)
//! [pipeline]        # worker threads, channel capacity (config::PipelineSettings)
//! [render]          # look of rendered frames, simulate --render only (sim::render::RenderConfig)
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationConfig;
use crate::control::ControlConfig;
use crate::sim::render::RenderConfig;
use crate::vision::VisionConfig;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AppConfig {
    /// Marker segmentation.
    pub vision: VisionConfig,
    /// Self-calibration.
    pub calibration: CalibrationConfig,
    /// Control laws.
    pub control: ControlConfig,
    /// Threads and channels.
    pub pipeline: PipelineSettings,
    /// How rendered frames look (`simulate --render`); when absent, the scenario's own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub render: Option<RenderConfig>,
}

/// Threads and channels of the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineSettings {
    /// Decode worker threads (default 2).
    pub decode_workers: usize,
    /// Segmentation worker threads (default 2).
    pub segment_workers: usize,
    /// Capacity of each channel, in pairs (default 8): bounds the memory in flight.
    pub channel_capacity: usize,
}

impl Default for PipelineSettings {
    fn default() -> Self {
        Self {
            decode_workers: 2,
            segment_workers: 2,
            channel_capacity: 8,
        }
    }
}

/// What the pipeline's stages are built from: the part of the configuration that a run
/// uses (the render table only shapes rendered sources).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StageConfigs {
    /// Marker segmentation (the segment stage).
    pub vision: VisionConfig,
    /// Self-calibration (the control stage).
    pub calibration: CalibrationConfig,
    /// Control laws (the control stage).
    pub control: ControlConfig,
    /// Threads and channels.
    pub pipeline: PipelineSettings,
}

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML for this program.
    #[error("config {path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong, on one line.
        message: String,
    },
}

impl AppConfig {
    /// The configurations of the pipeline's stages.
    pub fn stages(&self) -> StageConfigs {
        StageConfigs {
            vision: self.vision.clone(),
            calibration: self.calibration.clone(),
            control: self.control.clone(),
            pipeline: self.pipeline.clone(),
        }
    }

    /// Reads a configuration file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses a configuration; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Invalid {
            path: path.display().to_string(),
            message: e
                .to_string()
                .lines()
                .filter(|l| !l.trim().is_empty())
                .collect::<Vec<_>>()
                .join(" "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_config_keeps_defaults_and_unknown_keys_are_refused() {
        let c = AppConfig::from_toml("[control]\nmax_step_mm = 50.0\n", Path::new("c.toml")).unwrap();
        assert_eq!(c.control.max_step_mm, 50.0);
        assert_eq!(c.control.kp1, [0.5; 3]);
        let e = AppConfig::from_toml("[control]\nmax_stp_mm = 50.0\n", Path::new("c.toml")).unwrap_err();
        assert!(
            e.to_string().contains("c.toml") && e.to_string().contains("max_stp_mm"),
            "{e}"
        );
    }
}
