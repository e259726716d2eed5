//! The relative position r_pq = P − Q once the rig is calibrated (eq. 30), from the
//! current station alone or from the whole window, with its predicted uncertainty.

use nalgebra::{SMatrix, Vector3};
use serde::{Deserialize, Serialize};

use super::stations::WindowData;
use super::validity::CalibrationEstimate;
use crate::model::{ParamVector, estimate_r_pq_rig_mm, r_pq_covariance_factor};

/// How the relative position r_pq is estimated once the rig is calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RelativePositionEstimator {
    /// Eq. (30) on the current station's pixels alone, as in the paper.
    SingleFrame,
    /// Eq. (30) on every station of the window, each moved to the current station by the
    /// robot's reported motion (r_pq,now = r_pq,j − (Q_now − Q_j)) and averaged with
    /// weights from the predicted variance of each. The target is still, so every station
    /// measures the same P; this averages the pixel noise over the window (default).
    #[default]
    Window,
}

/// A relative-position estimate with its predicted uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePosition {
    /// Estimated r_pq = P − Q at the current station, rig frame, mm.
    pub r_pq_rig_mm: Vector3<f64>,
    /// Predicted standard deviation of each component, mm.
    pub sigma_rig_mm: Vector3<f64>,
}

/// The calibration that the relative-position estimate uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UsableCalibration {
    /// The parameter vector.
    pub p: ParamVector,
    /// Pixel noise of one frame, px (the calibration's estimate is a good value).
    pub noise_px: f64,
    /// Relative uncertainty of the calibration, which makes stations far from the target
    /// count less in the window (the predicted relative σ of Zp is a good value).
    pub rel_sigma: f64,
    /// Covariance of p, propagated into the reported standard deviations when given.
    pub covariance: Option<SMatrix<f64, 7, 7>>,
}

impl UsableCalibration {
    /// The calibration of a valid estimate (its p, pixel noise, relative σ of Zp and
    /// covariance); `None` when the estimate is not valid.
    pub fn from_estimate(est: &CalibrationEstimate) -> Option<Self> {
        let p = *est.valid_p()?;
        Some(Self {
            p,
            noise_px: est.pixel_noise_px,
            rel_sigma: est.rel_sigma_zp,
            covariance: est.covariance,
        })
    }
}

/// Estimates r_pq at station `current` of `data` (rig frame, mm) with the calibration
/// `cal`, by eq. (30) and the chosen estimator; the covariance of p, when given, is
/// propagated into the reported standard deviations (by central differences).
pub fn estimate_relative_position(
    data: &WindowData,
    current: usize,
    estimator: RelativePositionEstimator,
    cal: &UsableCalibration,
) -> Option<RelativePosition> {
    let p = &cal.p;
    let (r, pixel_var) = relative_position_at(data, current, p, estimator, cal)?;
    let mut var = pixel_var;
    if let Some(cov) = &cal.covariance {
        let mut jac = SMatrix::<f64, 3, 7>::zeros();
        for k in 0..7 {
            let h = 1e-6 * p.0[k].abs().max(1.0);
            let (mut plus, mut minus) = (*p, *p);
            plus.0[k] += h;
            minus.0[k] -= h;
            let rp = relative_position_at(data, current, &plus, estimator, cal)?.0;
            let rm = relative_position_at(data, current, &minus, estimator, cal)?.0;
            jac.set_column(k, &((rp - rm) / (2.0 * h)));
        }
        let prop = jac * cov * jac.transpose();
        var += prop.diagonal();
    }
    Some(RelativePosition {
        r_pq_rig_mm: r,
        sigma_rig_mm: var.map(|v| v.max(0.0).sqrt()),
    })
}

/// The estimate of [`estimate_relative_position`] with the parameters `p` (those of `cal`
/// or perturbed), and the variance its pixel noise gives.
fn relative_position_at(
    data: &WindowData,
    current: usize,
    p: &ParamVector,
    estimator: RelativePositionEstimator,
    cal: &UsableCalibration,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let (noise_px, rel_calibration_sigma) = (cal.noise_px, cal.rel_sigma);
    let one = |j: usize| -> Option<(Vector3<f64>, Vector3<f64>)> {
        let r = estimate_r_pq_rig_mm(p, &data.obs[j])?;
        let cov = r_pq_covariance_factor(p, &data.obs[j])?;
        // Pixel noise of the mean of n frames.
        let var_pix = noise_px * noise_px / data.n_frames.get(j).copied().unwrap_or(1).max(1) as f64;
        Some((r, cov.diagonal() * var_pix))
    };
    match estimator {
        RelativePositionEstimator::SingleFrame => one(current),
        RelativePositionEstimator::Window => {
            let q_now = *data.q_rig_mm.get(current)?;
            let mut wsum = Vector3::<f64>::zeros();
            let mut acc = Vector3::<f64>::zeros();
            for j in 0..data.len() {
                let Some((r, var)) = one(j) else { continue };
                // Move station j's estimate to the current station: r_now = r_j − (Q_now − Q_j).
                let moved = r - (q_now - data.q_rig_mm[j]);
                let total = var + r.map(|x| (x * rel_calibration_sigma).powi(2));
                for k in 0..3 {
                    let w = 1.0 / total[k].max(1e-12);
                    acc[k] += w * moved[k];
                    wsum[k] += w;
                }
            }
            if wsum.iter().any(|&w| w <= 0.0) {
                return None;
            }
            Some((acc.component_div(&wsum), wsum.map(|w| 1.0 / w)))
        }
    }
}
