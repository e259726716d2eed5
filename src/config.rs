//! The configuration file (`--config cfg.toml`): one TOML table per stage, every field
//! optional with a documented default.
//!
//! ```toml
//! [vision]          # colour classes, blob limits (vision::VisionConfig)
//! [calibration]     # window, validity thresholds, priors (calibration::CalibrationConfig)
//! [control]         # gains, IBVS variant, clamp, arrival (control::ControlConfig)
//! [pipeline]        # worker threads, channel capacity (config::PipelineSettings)
//! [render]          # look of rendered frames, simulate --render only (sim::render::RenderConfig)
//! [recording]       # topics, rig_from_robot, colours of a ROS 2 bag without the project's
//!                   # metadata (recording::RecordingOptions; `process` flags override it)
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calibration::CalibrationConfig;
use crate::control::ControlConfig;
use crate::recording::RecordingOptions;
use crate::sim::render::{BUNDLED_PHOTOS, PhotoBackground, RenderConfig};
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
    /// How to read a ROS 2 bag without the project's metadata (topics, hand-eye rotation,
    /// marker colours); unused for a recording with its own.
    #[serde(skip_serializing_if = "RecordingOptions::is_empty")]
    pub recording: RecordingOptions,
    /// Safety of the live pipeline (`stereoservo run`): watchdog, lost source, workspace
    /// box and step clamp in the robot frame.
    #[serde(skip_serializing_if = "LiveConfig::is_default")]
    pub live: LiveConfig,
}

/// Safety limits of the live pipeline (`stereoservo run`, `[live]`); the command line's
/// `--watchdog-ms` and `--lost-after` override the first two.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// A hold is published when no frame has come for this long, ms (default 200).
    pub watchdog_ms: f64,
    /// Once frames have come, the run ends when none has come for this long, s (default 2).
    pub lost_after_s: f64,
    /// The longest step a published target may ask for, robot base frame, mm (default
    /// 100, the controller's clamp).
    pub max_step_mm: f64,
    /// The workspace box's lower corner, robot base frame, mm (default: unbounded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workspace_min_robot_mm: Option<[f64; 3]>,
    /// The workspace box's upper corner, robot base frame, mm (default: unbounded).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workspace_max_robot_mm: Option<[f64; 3]>,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            watchdog_ms: 200.0,
            lost_after_s: 2.0,
            max_step_mm: 100.0,
            workspace_min_robot_mm: None,
            workspace_max_robot_mm: None,
        }
    }
}

impl LiveConfig {
    /// Whether every field has its default (the table is then not written out).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the values: positive times and clamp, a box with min ≤ max on every axis.
    pub fn validate(&self) -> Result<(), String> {
        let mut d = Domain::table("live");
        d.positive("watchdog_ms", self.watchdog_ms)
            .positive("lost_after_s", self.lost_after_s)
            .positive("max_step_mm", self.max_step_mm);
        let corners = [
            ("workspace_min_robot_mm", self.workspace_min_robot_mm),
            ("workspace_max_robot_mm", self.workspace_max_robot_mm),
        ];
        for (key, corner) in corners {
            if let Some(c) = corner {
                d.require(key, c, c.iter().all(|v| v.is_finite()), "three finite numbers");
            }
        }
        if let (Some(lo), Some(hi)) = (self.workspace_min_robot_mm, self.workspace_max_robot_mm) {
            d.require(
                "workspace_max_robot_mm",
                hi,
                lo.iter().zip(&hi).all(|(l, h)| l <= h),
                "at least workspace_min_robot_mm on every axis",
            );
        }
        d.done()
    }
}

/// Threads and channels of the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineSettings {
    /// Decode worker threads (default 2).
    pub decode_workers: usize,
    /// Segmentation worker threads (default 2).
    pub segment_workers: usize,
    /// Capacity of each channel, in pairs (default 8).
    pub channel_capacity: usize,
    /// The decoded images in flight through the pipeline at once, MB (default 64): a pair
    /// is read only when its decoded size fits, or when none is in flight (the pipeline's
    /// in-flight tickets). With the channels' bound, it bounds the memory whatever the
    /// image size.
    pub in_flight_mb: usize,
}

impl Default for PipelineSettings {
    fn default() -> Self {
        Self {
            decode_workers: 2,
            segment_workers: 2,
            channel_capacity: 8,
            in_flight_mb: 64,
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
    /// How the recording is opened when it is a ROS 2 bag without the project's metadata.
    pub recording: RecordingOptions,
}

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read (the I/O error is part of the message, not a source).
    #[error("config {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        error: std::io::Error,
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
            recording: self.recording.clone(),
        }
    }

    /// Reads a configuration file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses a configuration and checks every value against its domain
    /// ([`AppConfig::validate`]); `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: Self = Self::parse(text, path)?;
        config.validate().map_err(|message| ConfigError::Invalid {
            path: path.display().to_string(),
            message,
        })?;
        Ok(config)
    }

    fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Invalid {
            path: path.display().to_string(),
            // One line: the message quotes the offending line, which may hold a lone '\r'.
            message: e
                .to_string()
                .split(['\n', '\r'])
                .filter(|l| !l.trim().is_empty())
                .collect::<Vec<_>>()
                .join(" "),
        })
    }
}

/// Collects the first value found outside its domain, as "[table] key = value: must be …".
struct Domain {
    table: &'static str,
    error: Option<String>,
}

impl Domain {
    fn table(table: &'static str) -> Self {
        Self { table, error: None }
    }

    fn require(&mut self, key: &str, value: impl std::fmt::Debug, ok: bool, allowed: &str) -> &mut Self {
        if !ok && self.error.is_none() {
            self.error = Some(format!("[{}] {key} = {value:?}: must be {allowed}", self.table));
        }
        self
    }

    /// A finite number in `[lo, hi]`.
    fn range(&mut self, key: &str, v: f64, lo: f64, hi: f64) -> &mut Self {
        let allowed = format!("a finite number in [{lo}, {hi}]");
        self.require(key, v, v.is_finite() && (lo..=hi).contains(&v), &allowed)
    }

    /// A finite number > 0.
    fn positive(&mut self, key: &str, v: f64) -> &mut Self {
        self.require(key, v, v.is_finite() && v > 0.0, "a finite number > 0")
    }

    /// A finite number ≥ 0.
    fn non_negative(&mut self, key: &str, v: f64) -> &mut Self {
        self.require(key, v, v.is_finite() && v >= 0.0, "a finite number >= 0")
    }

    /// A count in `[lo, hi]`.
    fn count(&mut self, key: &str, v: usize, lo: usize, hi: usize) -> &mut Self {
        self.require(
            key,
            v,
            (lo..=hi).contains(&v),
            &format!("a whole number in [{lo}, {hi}]"),
        )
    }

    fn done(&mut self) -> Result<(), String> {
        self.error.take().map_or(Ok(()), Err)
    }
}

impl AppConfig {
    /// Checks every value of the stages' tables against its domain: a NaN, infinite or
    /// negative step clamp, a gain that makes the proportional laws diverge, a window
    /// that cannot calibrate, zero workers, … The error names the table, the key, the
    /// value and what is allowed. (`[render]` is checked when a renderer is made, but for
    /// `[render.photo]`, whose image must name a bundled photograph or a file.)
    pub fn validate(&self) -> Result<(), String> {
        if let Some(photo) = self.render.as_ref().and_then(|r| r.photo.as_ref()) {
            validate_photo(photo)?;
        }
        validate_control(&self.control)?;
        validate_calibration(&self.calibration)?;
        validate_vision(&self.vision)?;
        self.recording.validate()?;
        self.live.validate()?;
        let p = &self.pipeline;
        Domain::table("pipeline")
            .count("decode_workers", p.decode_workers, 1, 64)
            .count("segment_workers", p.segment_workers, 1, 64)
            .count("channel_capacity", p.channel_capacity, 1, 1024)
            .count("in_flight_mb", p.in_flight_mb, 1, 1 << 20)
            .done()
    }
}

fn validate_photo(photo: &PhotoBackground) -> Result<(), String> {
    let names: Vec<&str> = BUNDLED_PHOTOS.iter().map(|(n, _)| *n).collect();
    // Relative paths are taken from the working directory, as the renderer reads them.
    let found = names.contains(&photo.image.as_str()) || Path::new(&photo.image).is_file();
    Domain::table("render.photo")
        .require(
            "image",
            &photo.image,
            found,
            &format!(
                "a bundled photograph ({}) or the path of a PNG or JPEG file",
                names.join(", ")
            ),
        )
        .positive("depth_mm", photo.depth_mm)
        .done()
}

fn validate_control(c: &ControlConfig) -> Result<(), String> {
    let mut d = Domain::table("control");
    // The proportional step u = −K e converges for 0 < K < 2 per axis, and oscillates
    // without end at K = 2.
    for (k, v) in c.kp1.iter().enumerate() {
        d.require(
            &format!("kp1[{k}]"),
            v,
            v.is_finite() && *v > 0.0 && *v < 2.0,
            "a number in (0, 2)",
        );
    }
    for (k, v) in c.kp2.iter().enumerate() {
        d.require(
            &format!("kp2[{k}]"),
            v,
            v.is_finite() && *v > 0.0 && *v < 2.0,
            "a number in (0, 2)",
        );
    }
    for (k, v) in c.k_prime_p2.iter().enumerate() {
        d.non_negative(&format!("k_prime_p2[{k}]"), *v);
    }
    for (k, v) in c.r_star_rig_mm.iter().enumerate() {
        d.require(&format!("r_star_rig_mm[{k}]"), v, v.is_finite(), "a finite number");
    }
    d.positive("nominal.ku_px", c.nominal.ku_px)
        .positive("nominal.baseline_mm", c.nominal.baseline_mm)
        .positive("nominal.target_depth_mm", c.nominal.target_depth_mm)
        .positive("max_step_mm", c.max_step_mm)
        .positive("arrival_tolerance_mm", c.arrival_tolerance_mm)
        .positive("arrival_tolerance_px", c.arrival_tolerance_px)
        .non_negative("pbvs_axis_max_sigma_mm", c.pbvs_axis_max_sigma_mm)
        .non_negative("pbvs_axis_max_rel_sigma", c.pbvs_axis_max_rel_sigma)
        .count("frames_per_step", c.frames_per_step, 1, 10_000)
        .non_negative("ibvs_excitation_mm", c.ibvs_excitation_mm)
        .done()
}

fn validate_calibration(c: &CalibrationConfig) -> Result<(), String> {
    let ordered = |r: [f64; 2]| r.iter().all(|x| x.is_finite()) && r[0] < r[1];
    Domain::table("calibration")
        // Eqs. (24)–(27) need three stations.
        .count("window_stations", c.window_stations, 3, 10_000)
        .non_negative("station_tolerance_mm", c.station_tolerance_mm)
        .non_negative("min_depth_span_mm", c.min_depth_span_mm)
        .positive("max_residual_px", c.max_residual_px)
        .positive("max_rel_sigma_zp", c.max_rel_sigma_zp)
        .positive("max_rel_sigma_p7", c.max_rel_sigma_p7)
        .require("max_condition", c.max_condition, c.max_condition > 0.0, "a number > 0")
        .require(
            "p5_range_px",
            c.p5_range_px,
            ordered(c.p5_range_px),
            "[low, high] with low < high",
        )
        .require(
            "zp_range_mm",
            c.zp_range_mm,
            ordered(c.zp_range_mm) && c.zp_range_mm[0] > 0.0,
            "[low, high] with 0 < low < high",
        )
        .count("refine_iterations", c.refine_iterations, 1, 10_000)
        .non_negative("min_noise_px", c.min_noise_px)
        .positive("principal_point_prior_sigma_px", c.principal_point_prior_sigma_px)
        .positive("focal_length_prior_px", c.focal_length_prior_px)
        .positive("focal_length_prior_sigma_px", c.focal_length_prior_sigma_px)
        .require(
            "hand_eye_prior_deg",
            c.hand_eye_prior_deg,
            c.hand_eye_prior_deg.is_finite() && c.hand_eye_prior_deg > 0.0,
            "a number of degrees > 0",
        )
        .require(
            "kv_over_ku",
            c.kv_over_ku,
            c.kv_over_ku.is_finite() && c.kv_over_ku > 0.0,
            "a ratio > 0",
        )
        .require(
            "kv_over_ku_prior_sigma",
            c.kv_over_ku_prior_sigma,
            c.kv_over_ku_prior_sigma.is_finite() && c.kv_over_ku_prior_sigma > 0.0,
            "a number > 0",
        )
        .positive("max_goal_sigma_mm", c.max_goal_sigma_mm)
        .positive("max_direction_sigma_deg", c.max_direction_sigma_deg)
        .require(
            "rig_change.false_alarm_per_station",
            c.rig_change.false_alarm_per_station,
            c.rig_change.false_alarm_per_station > 0.0 && c.rig_change.false_alarm_per_station <= 0.5,
            "a probability in (0, 0.5]",
        )
        .require(
            "rig_change.covariance_floor",
            c.rig_change.covariance_floor,
            c.rig_change.covariance_floor > 0.0 && c.rig_change.covariance_floor <= 1.0,
            "a number in (0, 1]",
        )
        .done()?;
    let d = &c.distortion;
    Domain::table("calibration.distortion")
        .range("nominal_k1", d.nominal_k1, -1.0, 1.0)
        .range("nominal_k2", d.nominal_k2, -1.0, 1.0)
        .non_negative("k1_prior_sigma", d.k1_prior_sigma)
        .non_negative("min_chi2", d.min_chi2)
        .positive("max_sigma_k1", d.max_sigma_k1)
        .count("min_stations", d.min_stations, 3, 10_000)
        .require(
            "k1_range",
            d.k1_range,
            ordered(d.k1_range) && d.k1_range[0] <= d.nominal_k1 && d.nominal_k1 <= d.k1_range[1],
            "[low, high] with low < high around nominal_k1",
        )
        // The profile fit clamps the toe-in to this range (f64::clamp panics on low > high).
        .require(
            "toe_range",
            d.toe_range,
            ordered(d.toe_range),
            "[low, high] with low < high",
        )
        .done()
}

fn validate_vision(v: &VisionConfig) -> Result<(), String> {
    let mut d = Domain::table("vision");
    for (name, c) in [("target", &v.target), ("end_effector", &v.end_effector)] {
        d.require(
            &format!("{name}.hue_min_deg"),
            c.hue_min_deg,
            c.hue_min_deg.is_finite() && (0.0..360.0).contains(&c.hue_min_deg),
            "a number in [0, 360)",
        )
        .require(
            &format!("{name}.hue_max_deg"),
            c.hue_max_deg,
            c.hue_max_deg.is_finite() && (0.0..360.0).contains(&c.hue_max_deg),
            "a number in [0, 360)",
        )
        .range(&format!("{name}.min_saturation"), c.min_saturation, 0.0, 1.0);
    }
    d.require("min_area_px", v.min_area_px, v.min_area_px >= 1, "at least 1")
        .require(
            "max_area_px",
            v.max_area_px,
            v.max_area_px >= v.min_area_px,
            "at least min_area_px",
        )
        .range("min_roundness", v.min_roundness, 0.0, 1.0)
        .range("ambiguity_ratio", v.ambiguity_ratio, 0.0, 1.0)
        .done()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(toml: &str) -> String {
        AppConfig::from_toml(toml, Path::new("c.toml"))
            .expect_err(toml)
            .to_string()
    }

    #[test]
    fn defaults_and_the_bundled_configs_validate() {
        assert_eq!(AppConfig::default().validate(), Ok(()));
        for f in ["fixtures/fixture.toml", "fixtures/pre-grasp.toml"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(f);
            AppConfig::read(&path).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
    }

    #[test]
    fn a_partial_marker_table_keeps_that_markers_defaults_and_typos_are_refused() {
        let c = AppConfig::from_toml("[vision.target]\nmin_saturation = 0.5\n", Path::new("c.toml")).unwrap();
        let yellow = crate::vision::ColorClass::yellow();
        assert_eq!(
            (c.vision.target.hue_min_deg, c.vision.target.hue_max_deg),
            (yellow.hue_min_deg, yellow.hue_max_deg)
        );
        assert_eq!(c.vision.target.min_saturation, 0.5);
        assert_eq!(c.vision.end_effector, crate::vision::ColorClass::red());
        for (toml, key) in [
            ("[vision]\nmin_area = 80\n", "min_area"),
            ("[vision.target]\nhue_min = 40.0\n", "hue_min"),
        ] {
            let e = refused(toml);
            assert!(e.contains("c.toml") && e.contains(key), "{toml}: {e}");
        }
    }

    #[test]
    fn values_outside_their_domain_are_refused_naming_file_table_and_key() {
        for (toml, key) in [
            ("[control]\nmax_step_mm = nan\n", "[control] max_step_mm"),
            ("[control]\nmax_step_mm = inf\n", "[control] max_step_mm"),
            ("[control]\nmax_step_mm = -10.0\n", "[control] max_step_mm"),
            ("[control]\nkp1 = [0.5, 2.5, 0.5]\n", "[control] kp1[1]"),
            ("[control]\nframes_per_step = 0\n", "[control] frames_per_step"),
            ("[calibration]\nwindow_stations = 2\n", "[calibration] window_stations"),
            (
                "[calibration]\nzp_range_mm = [2000.0, 100.0]\n",
                "[calibration] zp_range_mm",
            ),
            ("[pipeline]\ndecode_workers = 0\n", "[pipeline] decode_workers"),
            ("[pipeline]\nin_flight_mb = 0\n", "[pipeline] in_flight_mb"),
            ("[vision]\nmin_roundness = 1.5\n", "[vision] min_roundness"),
            (
                "[vision.target]\nmin_saturation = nan\n",
                "[vision] target.min_saturation",
            ),
        ] {
            let e = refused(toml);
            assert!(
                e.contains("c.toml") && e.contains(key) && e.contains("must be"),
                "{toml}: {e}"
            );
        }
    }

    #[test]
    fn a_photo_that_is_neither_bundled_nor_a_file_is_refused_listing_the_bundled_ones() {
        // Before: accepted here, then refused by the renderer (exit 1, no valid names).
        let e = refused("[render.photo]\nimage = \"chelseaa\"\n");
        assert!(
            e.contains("c.toml") && e.contains("[render.photo] image = \"chelseaa\""),
            "{e}"
        );
        for (name, _) in BUNDLED_PHOTOS {
            assert!(e.contains(name), "{name} not listed: {e}");
        }
        assert!(refused("[render.photo]\ndepth_mm = -1.0\n").contains("[render.photo] depth_mm"));
        for ok in ["rocket", "fixtures/backgrounds/rocket.jpg"] {
            let toml = format!("[render.photo]\nimage = {ok:?}\n");
            assert!(AppConfig::from_toml(&toml, Path::new("c.toml")).is_ok(), "{ok}");
        }
    }

    #[test]
    fn a_hand_eye_prior_or_pixel_aspect_out_of_range_is_refused_by_key() {
        for (toml, key) in [
            ("[calibration]\nhand_eye_prior_deg = nan\n", "hand_eye_prior_deg"),
            ("[calibration]\nhand_eye_prior_deg = 0.0\n", "hand_eye_prior_deg"),
            ("[calibration]\nhand_eye_prior_deg = -3.0\n", "hand_eye_prior_deg"),
            ("[calibration]\nkv_over_ku = 0.0\n", "kv_over_ku"),
            ("[calibration]\nkv_over_ku = -1.09\n", "kv_over_ku"),
            ("[calibration]\nkv_over_ku = nan\n", "kv_over_ku"),
            ("[calibration]\nhand_eye = \"guess\"\n", "hand_eye"),
            (
                "[calibration]\nestimate_kv_over_ku = \"maybe\"\n",
                "estimate_kv_over_ku",
            ),
            ("[calibration]\nestimate_kv_over_ku = 1\n", "estimate_kv_over_ku"),
        ] {
            let e = refused(toml);
            assert!(e.contains("c.toml") && e.contains(key), "{toml}: {e}");
        }
        for ok in [
            "[calibration]\nkv_over_ku = 1.0925925925925926\nhand_eye = \"fixed\"\n",
            "[calibration]\nhand_eye = \"estimate\"\nhand_eye_prior_deg = 3.0\n",
        ] {
            assert!(AppConfig::from_toml(ok, Path::new("c.toml")).is_ok(), "{ok}");
        }
    }

    #[test]
    fn kv_over_ku_estimation_is_true_false_or_auto_and_auto_follows_the_frame_size() {
        use crate::calibration::KvOverKuEstimation as K;
        let parsed = |v: &str| {
            AppConfig::from_toml(
                &format!("[calibration]\nestimate_kv_over_ku = {v}\n"),
                Path::new("c.toml"),
            )
            .unwrap()
            .calibration
            .estimate_kv_over_ku
        };
        assert_eq!(parsed("true"), K::Estimate);
        assert_eq!(parsed("false"), K::Hold);
        assert_eq!(parsed("\"auto\""), K::Auto);
        assert_eq!(AppConfig::default().calibration.estimate_kv_over_ku, K::Auto);
        let resolved = |k: K, size| {
            let cfg = crate::calibration::CalibrationConfig {
                estimate_kv_over_ku: k,
                ..Default::default()
            };
            cfg.resolved_for(size).estimate_kv_over_ku
        };
        // BT.601 digitisations (PAL, NTSC; 720 or 704 samples a line) estimate it.
        for size in [(720, 576), (704, 576), (720, 480), (720, 486), (704, 480)] {
            assert_eq!(resolved(K::Auto, size), K::Estimate, "{size:?}");
        }
        // Square-pixel sizes (VGA, 768×576 square-pixel PAL, HD) hold it.
        for size in [(640, 480), (768, 576), (1280, 720), (1920, 1080), (576, 720)] {
            assert_eq!(resolved(K::Auto, size), K::Hold, "{size:?}");
        }
        // A stated choice is kept whatever the size.
        assert_eq!(resolved(K::Hold, (720, 576)), K::Hold);
        assert_eq!(resolved(K::Estimate, (640, 480)), K::Estimate);
        assert!(!K::Auto.is_estimated());
    }

    #[test]
    fn a_parse_error_is_one_line_even_for_a_lone_carriage_return() {
        let e = refused("[render.background]\r\0rgb = [110, 110, 110]\n");
        assert!(!e.contains(['\n', '\r']), "{e:?}");
        assert!(e.contains("c.toml"), "{e}");
    }

    #[test]
    fn a_toe_range_whose_low_end_is_above_its_high_end_is_refused() {
        // Found by the config fuzz target (tests/fuzz_corpus/config/99-14.bin): accepted,
        // then the calibration's profile fit panicked in f64::clamp (min > max).
        let e = refused("[calibration.distortion]\ntoe_range = [-0.005, -0.8]\n");
        assert!(e.contains("toe_range"), "{e}");
        for bad in ["[0.2, 0.2]", "[nan, 0.2]"] {
            assert!(refused(&format!("[calibration.distortion]\ntoe_range = {bad}\n")).contains("toe_range"));
        }
    }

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
