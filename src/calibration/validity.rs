//! Whether an estimate may be used: [`Invalidity`], the reasons it may not, and
//! [`CalibrationEstimate`], the estimate with its checks (the switch T_p of eq. 36).

use nalgebra::{Matrix3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use super::config::CalibrationConfig;
use super::distortion::{DistortionConfig, DistortionEstimate, LensDistortion};
use super::hand_eye::{HandEyeEstimate, ModelFrame};
use super::refine::Refined;
use super::stations::WindowData;
use crate::model::ParamVector;

/// Why an estimate is not valid. The first reason found is reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Invalidity {
    /// Fewer than three stations (two steps) in the window.
    TooFewStations {
        /// Stations available.
        stations: usize,
    },
    /// The end-effector has not moved enough in depth for p6 and p7 to be observable.
    NoDepthMotion {
        /// Spread in depth over the window, mm.
        span_mm: f64,
    },
    /// The closed form or a least-squares solve had no physical solution.
    NoSolution {
        /// Which stage failed.
        stage: String,
    },
    /// The normal matrix of eq. (38) is too badly conditioned.
    IllConditioned {
        /// Its condition number.
        condition: f64,
    },
    /// A parameter lies outside its plausible range.
    Implausible {
        /// What is out of range.
        what: String,
    },
    /// The residual of eq. (23) is too large: the model does not fit the motion.
    ResidualTooLarge {
        /// RMS residual, px.
        rms_px: f64,
    },
    /// The predicted uncertainty of Zp or p7 is too large.
    Uncertain {
        /// Predicted relative standard deviation of Zp.
        rel_sigma_zp: f64,
        /// Predicted relative standard deviation of p7.
        rel_sigma_p7: f64,
    },
    /// The hand-eye rotation is too uncertain where it matters: on the goal r* read in the
    /// robot frame, or on the directions of the commands.
    RotationUncertain {
        /// Predicted standard deviation of r* turned into the robot frame, mm.
        goal_sigma_mm: f64,
        /// Predicted standard deviation of a command's direction, degrees.
        direction_sigma_deg: f64,
    },
    /// The hand-eye rotation is not known yet and the robot has not yet made the moves
    /// it is found from.
    RotationUnknown {
        /// Independent moves seen so far.
        moves: usize,
    },
    /// The lens distortion k1 is out of its plausible range or too uncertain.
    Distortion {
        /// The estimated k1.
        k1: f64,
        /// Its predicted standard deviation.
        sigma_k1: f64,
    },
}

impl std::fmt::Display for Invalidity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Invalidity::TooFewStations { stations } => {
                write!(f, "{stations} robot positions so far, 3 needed (two steps)")
            }
            Invalidity::NoDepthMotion { span_mm } => write!(
                f,
                "end-effector moved {span_mm:.1} mm in depth, too little to observe p6 and p7"
            ),
            Invalidity::NoSolution { stage } => write!(f, "no physical solution in {stage}"),
            Invalidity::IllConditioned { condition } => {
                write!(f, "ill-conditioned (condition number {condition:.3e})")
            }
            Invalidity::Implausible { what } => write!(f, "implausible {what}"),
            Invalidity::ResidualTooLarge { rms_px } => {
                write!(f, "residual of eq. (23) {rms_px:.2} px too large")
            }
            Invalidity::Uncertain {
                rel_sigma_zp,
                rel_sigma_p7,
            } => {
                write!(
                    f,
                    "too uncertain: sigma(Zp)/Zp = {:.1} %, sigma(p7)/p7 = {:.1} %",
                    rel_sigma_zp * 100.0,
                    rel_sigma_p7 * 100.0
                )
            }
            Invalidity::RotationUncertain {
                goal_sigma_mm,
                direction_sigma_deg,
            } => write!(
                f,
                "hand-eye rotation too uncertain: sigma of the goal in the robot frame {goal_sigma_mm:.2} mm, \
                 of a command's direction {direction_sigma_deg:.1} deg"
            ),
            Invalidity::RotationUnknown { moves } => write!(
                f,
                "hand-eye rotation not known yet: {moves} independent robot moves seen, 3 needed to find it"
            ),
            Invalidity::Distortion { k1, sigma_k1 } => {
                write!(
                    f,
                    "lens distortion k1 = {k1:.4} (sigma {sigma_k1:.4}) implausible or too uncertain"
                )
            }
        }
    }
}

impl Invalidity {
    /// Whether the estimate failed only on its predicted uncertainty (of Zp and p7, or of
    /// the hand-eye rotation and kv/ku where they matter): its model fitted the data, it
    /// is the bound that it did not meet.
    pub fn is_uncertainty(&self) -> bool {
        matches!(
            self,
            Invalidity::Uncertain { .. } | Invalidity::RotationUncertain { .. }
        )
    }
}

/// One self-calibration estimate over a window of stations.
#[derive(Debug, Clone)]
pub struct CalibrationEstimate {
    /// The estimate of p, when one could be made (it may still be invalid).
    pub p: Option<ParamVector>,
    /// Covariance of p, when estimated.
    pub covariance: Option<SMatrix<f64, 7, 7>>,
    /// `None` when valid, else why not.
    pub invalidity: Option<Invalidity>,
    /// Condition number of the column-scaled normal matrix of eq. (38).
    pub condition: f64,
    /// RMS residual of eq. (23) over the window, px.
    pub rms_residual_px: f64,
    /// Estimated pixel noise of one frame, px.
    pub pixel_noise_px: f64,
    /// Predicted relative standard deviation of Zp = p7/p6.
    pub rel_sigma_zp: f64,
    /// Predicted relative standard deviation of p7.
    pub rel_sigma_p7: f64,
    /// Number of stations used.
    pub stations: usize,
    /// Spread in depth of the end-effector over the window, mm.
    pub depth_span_mm: f64,
    /// Depth of the end-effector at each station of the window, mm, from the disparity fit.
    pub zq_mm: Vec<f64>,
    /// The lens distortion p was fitted with (the centroids are undistorted by it before
    /// eq. 12), when an estimate was made.
    pub distortion: Option<DistortionEstimate>,
    /// The hand-eye rotation and kv/ku the estimate is made with (its frame: p's v
    /// entries are in that frame's pixels, see [`ModelFrame`]), and what was estimated of
    /// them.
    pub hand_eye: HandEyeEstimate,
}

impl CalibrationEstimate {
    /// Whether the estimate may drive the position-based law (t_p = 1 in eq. 36).
    pub fn is_valid(&self) -> bool {
        self.invalidity.is_none() && self.p.is_some()
    }

    /// The valid p, or `None`.
    pub fn valid_p(&self) -> Option<&ParamVector> {
        if self.invalidity.is_none() {
            self.p.as_ref()
        } else {
            None
        }
    }

    pub(crate) fn invalid(invalidity: Invalidity, stations: usize, depth_span_mm: f64) -> Self {
        Self {
            p: None,
            covariance: None,
            invalidity: Some(invalidity),
            condition: f64::INFINITY,
            rms_residual_px: f64::NAN,
            pixel_noise_px: f64::NAN,
            rel_sigma_zp: f64::INFINITY,
            rel_sigma_p7: f64::INFINITY,
            stations,
            depth_span_mm,
            zq_mm: Vec::new(),
            distortion: None,
            hand_eye: HandEyeEstimate::held(ModelFrame {
                rig_from_robot: Matrix3::identity(),
                kv_over_ku: 1.0,
            }),
        }
    }

    /// The frame the estimate is made in: its rotation and kv/ku.
    pub fn frame(&self) -> ModelFrame {
        self.hand_eye.frame
    }

    /// p with its entries as the paper means them, in measured pixels (the estimate's p
    /// has the v entries of its frame's pixels, see [`ModelFrame::reported_p`]).
    pub fn reported_p(&self) -> Option<ParamVector> {
        self.p.map(|p| self.frame().reported_p(&p))
    }

    /// Judges the estimated rotation and kv/ku where they matter: σ of the goal
    /// `goal_rig_mm` (r*) as read in the robot frame (its turn, and its Y entry through
    /// kv/ku: [`HandEyeEstimate::sigma_goal_mm`]) against
    /// [`CalibrationConfig::max_goal_sigma_mm`], and σ of a command's direction against
    /// [`CalibrationConfig::max_direction_sigma_deg`]; a valid estimate that fails either
    /// becomes invalid.
    pub fn judge_hand_eye(&mut self, cfg: &CalibrationConfig, goal_rig_mm: &Vector3<f64>) {
        let estimated = self.hand_eye.rotation_estimated || self.hand_eye.aspect_estimated;
        if self.invalidity.is_some() || !estimated {
            return;
        }
        let goal_sigma_mm = self.hand_eye.sigma_goal_mm(goal_rig_mm);
        let direction_sigma_deg = self.hand_eye.sigma_direction_deg();
        let ok = goal_sigma_mm <= cfg.max_goal_sigma_mm && direction_sigma_deg <= cfg.max_direction_sigma_deg;
        if !ok || !goal_sigma_mm.is_finite() || !direction_sigma_deg.is_finite() {
            self.invalidity = Some(Invalidity::RotationUncertain {
                goal_sigma_mm,
                direction_sigma_deg,
            });
        }
    }

    /// The distortion to undistort centroids with while this estimate is in force: the
    /// estimate's own when valid, else `None`.
    pub fn valid_distortion(&self) -> Option<LensDistortion> {
        self.valid_p()?;
        self.distortion.map(|d| d.distortion)
    }

    /// Records the distortion the estimate was made with and judges it: an estimated k1
    /// at the edge of its plausible range, with a predicted σ above the configured bound
    /// (see [`DistortionConfig::max_sigma_k1`]), or less than √`min_chi2` of its σ from
    /// nominal, makes a valid estimate invalid.
    pub(super) fn judge_distortion(&mut self, d: DistortionEstimate, cfg: &DistortionConfig) {
        self.distortion = Some(d);
        let k1 = d.distortion.k1;
        let at_edge = k1 <= cfg.k1_range[0] + 1e-9 || k1 >= cfg.k1_range[1] - 1e-9;
        // Precise enough: σ ≤ the bound at the window's own scatter, and a k1 that stands
        // √min_chi2 of its floored σ from nominal (NaN fails both). σ is that of k1 with
        // the toe-in free where the toe-in was tested (`DistortionEstimate::sigma_k1`):
        // over a few stations the two explain the same second-order term, and the choice's
        // own test, made at the chosen model's σ, passes a k1 that the window cannot tell
        // from a toe-in or from the centroids' position-dependent bias over a textured
        // background. Such a k1 (−0.070 at 3.7 σ, σ 0.019, four stations over the `chelsea`
        // photograph, no lens) moved Zp by 26 mm; the estimate waits for more stations.
        let bound = cfg.max_sigma_k1;
        let significant = (k1 - cfg.nominal_k1).abs() >= cfg.min_chi2.sqrt() * d.sigma_k1;
        let precise = d.sigma_k1_at_scatter <= bound && significant;
        if self.invalidity.is_none() && d.estimated && (at_edge || !precise) {
            self.invalidity = Some(Invalidity::Distortion {
                k1,
                sigma_k1: d.sigma_k1,
            });
        }
    }

    /// The estimate made of eq. (38)'s result over `data`, with its validity checked
    /// against `cfg` (the switch T_p of eq. 36).
    pub(super) fn from_refined(
        data: &WindowData,
        refined: &Refined,
        cfg: &CalibrationConfig,
        depth_span_mm: f64,
    ) -> Self {
        let n = data.len();
        let p = refined.p;
        let cov = refined.covariance;
        let (rel_sigma_zp, rel_sigma_p7) = relative_sigmas(&p, &cov);
        let zq_mm: Vec<f64> = (0..n).map(|j| p.end_effector_depth_mm(data.dx(j))).collect();
        let invalidity = first_invalidity(data, refined, cfg, (rel_sigma_zp, rel_sigma_p7));
        CalibrationEstimate {
            p: Some(p),
            covariance: Some(cov),
            invalidity,
            condition: refined.condition,
            rms_residual_px: refined.rms_residual_px,
            pixel_noise_px: refined.pixel_noise_px,
            rel_sigma_zp,
            rel_sigma_p7,
            stations: n,
            depth_span_mm,
            zq_mm,
            distortion: None,
            hand_eye: HandEyeEstimate::held(ModelFrame::of_window(data)),
        }
    }
}

/// Predicted relative standard deviations of Zp = p7/p6 and of p7, from the covariance
/// of p (first order).
fn relative_sigmas(p: &ParamVector, cov: &SMatrix<f64, 7, 7>) -> (f64, f64) {
    let var_p6 = cov[(5, 5)];
    let var_p7 = cov[(6, 6)];
    let cov67 = cov[(5, 6)];
    let zp = p.target_depth_mm();
    // Zp = p7/p6: gradient (−p7/p6², 1/p6).
    let (g6, g7) = (-p.p7() / (p.p6() * p.p6()), 1.0 / p.p6());
    let var_zp = g6 * g6 * var_p6 + g7 * g7 * var_p7 + 2.0 * g6 * g7 * cov67;
    let rel_sigma_zp = var_zp.max(0.0).sqrt() / zp.abs();
    let rel_sigma_p7 = var_p7.max(0.0).sqrt() / p.p7().abs();
    (rel_sigma_zp, rel_sigma_p7)
}

/// The first check of the refined estimate that fails, in order: signs, conditioning,
/// focal length, target depth, residual, predicted uncertainty (`rel_sigmas` = (Zp,
/// p7)); `None` when all pass.
fn first_invalidity(
    data: &WindowData,
    refined: &Refined,
    cfg: &CalibrationConfig,
    (rel_sigma_zp, rel_sigma_p7): (f64, f64),
) -> Option<Invalidity> {
    let p = &refined.p;
    let zp = p.target_depth_mm();
    if !p.is_physical() || (0..data.len()).any(|j| p.p6() <= data.dx(j)) {
        Some(Invalidity::Implausible {
            what: "signs (p5, p6, p7 > 0 and p6 > dx' needed)".into(),
        })
    } else if refined.condition > cfg.max_condition || !refined.condition.is_finite() {
        Some(Invalidity::IllConditioned {
            condition: refined.condition,
        })
    } else if p.p5() < cfg.p5_range_px[0] || p.p5() > cfg.p5_range_px[1] {
        Some(Invalidity::Implausible {
            what: format!("focal length p5 = {:.1} px", p.p5()),
        })
    } else if zp < cfg.zp_range_mm[0] || zp > cfg.zp_range_mm[1] {
        Some(Invalidity::Implausible {
            what: format!("target depth Zp = {zp:.1} mm"),
        })
    } else if refined.rms_residual_px > cfg.max_residual_px {
        Some(Invalidity::ResidualTooLarge {
            rms_px: refined.rms_residual_px,
        })
    } else if rel_sigma_zp > cfg.max_rel_sigma_zp || rel_sigma_p7 > cfg.max_rel_sigma_p7 || !rel_sigma_zp.is_finite() {
        Some(Invalidity::Uncertain {
            rel_sigma_zp,
            rel_sigma_p7,
        })
    } else {
        None
    }
}
