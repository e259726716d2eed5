//! Settings of the self-calibration and the weak prior on p1..p5 derived from them.

use serde::{Deserialize, Serialize};

use super::change::RigChangeConfig;
use super::distortion::DistortionConfig;

/// Settings of the self-calibration. Every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// How many of the most recent stations the estimate uses (default 30; up to twice
    /// that while the newer ones alone would span too little depth, see `online`).
    pub window_stations: usize,
    /// Two robot readings closer than this are the same station, mm (default 0.05).
    pub station_tolerance_mm: f64,
    /// Least spread in depth of the end-effector over the window, mm; below it p6 and p7
    /// are not observable and the calibration stays invalid (default 60).
    pub min_depth_span_mm: f64,
    /// Largest RMS residual of eq. (23) over the window for a valid estimate, px (default 2).
    pub max_residual_px: f64,
    /// Largest predicted relative standard deviation of Zp = p7/p6 (default 0.03).
    pub max_rel_sigma_zp: f64,
    /// Largest predicted relative standard deviation of p7 (default 0.03).
    pub max_rel_sigma_p7: f64,
    /// Largest condition number of the (column-scaled) normal matrix of eq. (38)
    /// (default 1e10).
    pub max_condition: f64,
    /// Plausible range of the focal length p5, px (default 100..20000).
    pub p5_range_px: [f64; 2],
    /// Plausible range of the target depth Zp, mm (default 100..20000).
    pub zp_range_mm: [f64; 2],
    /// Iterations of the refinement of eq. (38); 0 turns the refinement off (default 20).
    pub refine_iterations: usize,
    /// Floor of the pixel noise used to predict uncertainties, px (default 0.02): an
    /// estimate from noise-free data is not claimed to be infinitely precise.
    pub min_noise_px: f64,
    /// Standard deviation of the weak prior that puts the principal points p1..p4 near
    /// the image centre, px (default 40; 0 turns the prior off). A straight-line approach
    /// leaves one combination of focal length and principal point unobservable (a point
    /// moving along a known line projects as u = A + B/Z, two numbers for three unknowns);
    /// the prior resolves it, and any curvature of the path lets the data dominate.
    pub principal_point_prior_sigma_px: f64,
    /// Mean of the weak prior on the focal length p5, px (default 1000). Pure depth motion
    /// leaves p5 unobservable (eq. 29); depth is still measured, and the predicted
    /// uncertainty keeps the lateral axes on image-based control.
    pub focal_length_prior_px: f64,
    /// Standard deviation of that prior, px (default 500; 0 turns it off).
    pub focal_length_prior_sigma_px: f64,
    /// Whether the hand-eye rotation `rig_from_robot` is refined with p (`"estimate"`) or
    /// held as stated (`"fixed"`, the default for now: on an ordinary approach the
    /// rotations about the rig's X and Y axes are only weakly observable, a few degrees at
    /// 0.1 px, see `hand_eye`). Estimated, the stated rotation is the initial value and the
    /// mean of a prior of `hand_eye_prior_deg`. A rotation found from the first motions
    /// (none stated) is always estimated.
    pub hand_eye: HandEyeMode,
    /// Standard deviation of the prior on the hand-eye rotation about the stated one, per
    /// axis, degrees (default 10: a rig placed by hand, with a protractor).
    pub hand_eye_prior_deg: f64,
    /// The ratio of the vertical to the horizontal focal length in pixels, kv/ku (default 1:
    /// square pixels; 59/54 for PAL frames digitised to CCIR 601): held, or the initial
    /// value when `estimate_kv_over_ku` is set.
    pub kv_over_ku: f64,
    /// Whether kv/ku is estimated with p, from `kv_over_ku` under a prior of
    /// `kv_over_ku_prior_sigma` about 1: `true`, `false`, or `"auto"` (the default:
    /// estimated on frames of a BT.601 digitisation size, whose pixels are not square, held
    /// on every other size; see [`KvOverKuEstimation`]).
    pub estimate_kv_over_ku: KvOverKuEstimation,
    /// Standard deviation of the prior on kv/ku about 1 when it is estimated (default 0.1).
    pub kv_over_ku_prior_sigma: f64,
    /// Largest predicted standard deviation of the goal r* turned into the robot frame by
    /// the estimated rotation, mm (default 0.5): where the rotation's uncertainty matters
    /// (see `validity`).
    pub max_goal_sigma_mm: f64,
    /// Largest predicted standard deviation of the direction of a command, degrees
    /// (default 5): the rotation's uncertainty on the directions the robot is sent.
    pub max_direction_sigma_deg: f64,
    /// The lens distortion estimated with p (`[calibration.distortion]`).
    pub distortion: DistortionConfig,
    /// The test of every new station against the calibration in force, which detects a
    /// moved rig (`[calibration.rig_change]`).
    pub rig_change: RigChangeConfig,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            window_stations: 30,
            station_tolerance_mm: 0.05,
            min_depth_span_mm: 60.0,
            max_residual_px: 2.0,
            max_rel_sigma_zp: 0.03,
            max_rel_sigma_p7: 0.03,
            max_condition: 1e10,
            p5_range_px: [100.0, 20000.0],
            zp_range_mm: [100.0, 20000.0],
            refine_iterations: 20,
            min_noise_px: 0.02,
            principal_point_prior_sigma_px: 40.0,
            focal_length_prior_px: 1000.0,
            focal_length_prior_sigma_px: 500.0,
            hand_eye: HandEyeMode::Fixed,
            hand_eye_prior_deg: 10.0,
            kv_over_ku: 1.0,
            estimate_kv_over_ku: KvOverKuEstimation::Auto,
            kv_over_ku_prior_sigma: 0.1,
            max_goal_sigma_mm: 0.5,
            max_direction_sigma_deg: 5.0,
            distortion: DistortionConfig::default(),
            rig_change: RigChangeConfig::default(),
        }
    }
}

/// Whether kv/ku is estimated ([`CalibrationConfig::estimate_kv_over_ku`]); in a
/// configuration file `true`, `false` or `"auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KvOverKuEstimation {
    /// Estimated on frames of a size that ITU-R BT.601 digitises with non-square pixels
    /// ([`is_bt601_size`]: a PAL or NTSC frame grabber's 720 or 704 × 576, 486 or 480),
    /// held everywhere else. The calibrator resolves it from the frames' size
    /// ([`CalibrationConfig::resolved_for`]); unresolved, it holds kv/ku.
    #[default]
    Auto,
    /// Estimated with p (`true`).
    Estimate,
    /// Held at `kv_over_ku` (`false`).
    Hold,
}

impl KvOverKuEstimation {
    /// Whether kv/ku is a free parameter of the refinement (`Auto` unresolved: no).
    pub fn is_estimated(self) -> bool {
        self == Self::Estimate
    }
}

impl Serialize for KvOverKuEstimation {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Auto => s.serialize_str("auto"),
            Self::Estimate => s.serialize_bool(true),
            Self::Hold => s.serialize_bool(false),
        }
    }
}

impl<'de> Deserialize<'de> for KvOverKuEstimation {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Flag(bool),
            Word(String),
            Other(serde::de::IgnoredAny),
        }
        match Raw::deserialize(d)? {
            Raw::Flag(true) => Ok(Self::Estimate),
            Raw::Flag(false) => Ok(Self::Hold),
            Raw::Word(w) if w == "auto" => Ok(Self::Auto),
            Raw::Word(_) | Raw::Other(_) => Err(serde::de::Error::custom(
                "estimate_kv_over_ku: expected true, false or \"auto\"",
            )),
        }
    }
}

/// Whether `width × height` is a frame size that ITU-R BT.601 digitises with non-square
/// pixels: 720 or 704 samples a line (13.5 MHz) over 576 lines (625-line PAL/SECAM) or
/// 486 or 480 (525-line NTSC). A PAL pixel is 59:54 wide (kv/ku = 59/54 over 720×576 of
/// a 4:3 picture), an NTSC one 10:11.
pub fn is_bt601_size(width: u32, height: u32) -> bool {
    matches!(width, 720 | 704) && matches!(height, 576 | 486 | 480)
}

impl CalibrationConfig {
    /// This configuration for frames of `image_size_px` = (width, height): `"auto"` kv/ku
    /// estimation resolved (estimated on a BT.601 size, held otherwise).
    pub fn resolved_for(&self, image_size_px: (u32, u32)) -> Self {
        let mut cfg = self.clone();
        if cfg.estimate_kv_over_ku == KvOverKuEstimation::Auto {
            cfg.estimate_kv_over_ku = if is_bt601_size(image_size_px.0, image_size_px.1) {
                KvOverKuEstimation::Estimate
            } else {
                KvOverKuEstimation::Hold
            };
        }
        cfg
    }
}

/// Whether the hand-eye rotation is estimated with p or held as stated
/// ([`CalibrationConfig::hand_eye`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandEyeMode {
    /// Refined with p, the stated rotation its initial value and prior mean.
    #[default]
    Estimate,
    /// Held as stated.
    Fixed,
}

/// The weak prior on p1..p5 (see [`CalibrationConfig::principal_point_prior_sigma_px`]
/// and [`CalibrationConfig::focal_length_prior_px`]): principal points near the image
/// centre, focal length near a nominal value. It enters the least squares as one
/// pseudo-observation per parameter, weighted σ_n/σ_k against the data (σ_n the noise
/// level of the data's residuals): a maximum a-posteriori estimate, whose pull vanishes
/// where the data determine p and whose bias on exact data is nil.
///
/// After a change of the rig it is the moved rig's own: p1..p5 and p7 = D'ku are the
/// cameras' and the baseline's, which a knock that moves or turns the rig leaves as they
/// were, and the calibration before the change measured them (see
/// [`super::OnlineCalibrator::restart_from`]); p6 = D'ku/Zp changes with the rig's depth
/// and has no prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterPrior {
    /// Prior means of p1..p7, px (p7 px·mm).
    pub mean: [f64; 7],
    /// Prior standard deviations of p1..p7 (0 or less: no prior on that one).
    pub sigma: [f64; 7],
}

impl ParameterPrior {
    /// The prior of `cfg` for an image of `width` × `height` pixels; `None` when both of
    /// its standard deviations are 0.
    pub fn from_config(cfg: &CalibrationConfig, width: u32, height: u32) -> Option<Self> {
        let (u, v) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let s = cfg.principal_point_prior_sigma_px;
        let f = cfg.focal_length_prior_sigma_px;
        (s > 0.0 || f > 0.0).then_some(Self {
            mean: [u, v, u, v, cfg.focal_length_prior_px, 0.0, 0.0],
            sigma: [s, s, s, s, f, 0.0, 0.0],
        })
    }

    /// Squared weights of the pseudo-observations against data of noise `noise_px`.
    pub fn weights2(&self, noise_px: f64) -> [f64; 7] {
        std::array::from_fn(|k| self.weight2(k, noise_px))
    }

    /// The squared weight of p_(k+1)'s pseudo-observation alone (0: no prior on it).
    pub fn weight2(&self, k: usize, noise_px: f64) -> f64 {
        let s = self.sigma[k];
        if s > 0.0 { (noise_px / s).powi(2) } else { 0.0 }
    }
}
