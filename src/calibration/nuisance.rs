//! The nuisance parameters of eq. (38) profiled out of it: θ = (k1, τ), the shared radial
//! lens distortion and the rig's toe-in, the cameras' yaws tan α1 = τ, tan α2 = −τ
//! (`distortion`).
//!
//! For a trial θ the whole estimate of p (stages 1–4) is made on the window corrected by
//! θ ([`LensDistortion::undistort_window`]); the profile is the objective
//! F(θ) = RSS(p̂(θ)) + σ² Σ ((θ_k − μ_k)/σ_k)² over the free components (RSS over the
//! residual rows of eq. 23, σ² the noise level the priors are relative to). Its minimum is
//! found by Gauss–Newton on the profiled residual vector e(p̂(θ)), whose Jacobian is
//! taken by forward differences of whole fits: the derivative of a profiled residual is
//! that of variable projection, so the iteration and its normal matrix A = JᵀJ + prior
//! are those of the joint least squares in (p, θ), and σ² A⁻¹ is θ's covariance with p
//! profiled out. The effect of θ on the pixels is nearly linear (a correction of a few
//! px at most), so a few iterations suffice.

use nalgebra::{DMatrix, DVector};

use super::distortion::LensDistortion;
use super::refine::Refined;
use super::stations::WindowData;
use super::validity::Invalidity;
use crate::model::ParamVector;

/// Index of k1 in θ.
pub(super) const K1: usize = 0;
/// Index of the toe-in τ in θ.
pub(super) const TOE: usize = 1;
/// Number of components of θ.
pub(super) const N: usize = 2;

/// Forward-difference steps of θ: k1 moves a mark at r = 0.3 by ≈ 0.3 px per 0.01, a
/// toe-in τ by ≈ 0.1 px per 0.001 — well above the refinement's convergence, well inside
/// the range where the correction is linear.
const STEP: [f64; N] = [0.01, 0.001];

/// Most Gauss–Newton iterations of one profile.
const MAX_ITERATIONS: usize = 8;

/// A fit of p on the window corrected by one θ.
#[derive(Debug, Clone)]
pub(super) struct ProfileFit {
    /// θ = (k1, τ).
    pub(super) theta: [f64; N],
    /// The correction the fit was made with.
    pub(super) distortion: LensDistortion,
    /// The refined p.
    pub(super) refined: Refined,
    /// The window's data corrected.
    pub(super) data: WindowData,
    /// F(θ): RSS plus the priors of the free components.
    pub(super) objective: f64,
    /// Covariance of the free components of θ (σ² A⁻¹, before the independence
    /// correction) and ∂p/∂θ_k of each, in the order of `free`.
    pub(super) free: Vec<usize>,
    pub(super) normal_inverse: Option<DMatrix<f64>>,
    pub(super) dp_dtheta: Vec<[f64; 7]>,
}

/// Stages 1–4 of the estimate on a corrected window, the refinement started from the
/// given p (the neighbouring fit's).
pub(super) type RefineFn<'a> = dyn Fn(&WindowData, Option<&ParamVector>) -> Result<Refined, Invalidity> + 'a;

/// The profile over one window: the data, how p is fitted, θ's priors and bounds.
pub(super) struct Profile<'a> {
    /// The measured window.
    pub(super) data: &'a WindowData,
    /// Stages 1–4 on corrected data, the refinement started from the given p.
    pub(super) refine: &'a RefineFn<'a>,
    /// Prior means and standard deviations of θ (a σ ≤ 0 means no prior).
    pub(super) prior_mean: [f64; N],
    pub(super) prior_sigma: [f64; N],
    /// The noise level σ² the priors are weighted with, px².
    pub(super) weight_px2: f64,
    /// Bounds of θ.
    pub(super) range: [[f64; 2]; N],
    /// The k2 held throughout.
    pub(super) k2: f64,
}

impl Profile<'_> {
    /// The prior's share of F for the free components of θ.
    fn prior_term(&self, theta: &[f64; N], free: &[usize]) -> f64 {
        free.iter()
            .filter(|&&k| self.prior_sigma[k] > 0.0)
            .map(|&k| self.weight_px2 * ((theta[k] - self.prior_mean[k]) / self.prior_sigma[k]).powi(2))
            .sum()
    }

    /// p fitted on the window corrected by θ about the principal points and focal
    /// length of `about`.
    pub(super) fn fit(&self, theta: [f64; N], about: &ParamVector, free: &[usize]) -> Result<ProfileFit, Invalidity> {
        let distortion = LensDistortion::about(about, theta[K1], self.k2).with_toe([theta[TOE], -theta[TOE]]);
        let data = distortion.undistort_window(self.data);
        let refined = (self.refine)(&data, Some(about))?;
        let objective = refined.rss_px2 + self.prior_term(&theta, free);
        Ok(ProfileFit {
            theta,
            distortion,
            refined,
            data,
            objective,
            free: free.to_vec(),
            normal_inverse: None,
            dp_dtheta: Vec::new(),
        })
    }

    /// Gauss–Newton over the components `free` of θ from `start` (the other components
    /// held), each iteration re-centring the correction on the latest fit's p. `None`
    /// when a fit fails or the normal matrix is singular.
    pub(super) fn minimise(&self, start: &ProfileFit, free: &[usize]) -> Option<ProfileFit> {
        let mut current = self.fit(start.theta, &start.refined.p, free).ok()?;
        for _ in 0..MAX_ITERATIONS {
            let about = current.refined.p;
            let rows = current.refined.residuals_px.len();
            let mut jac = DMatrix::<f64>::zeros(rows, free.len());
            let mut dp_dtheta = Vec::with_capacity(free.len());
            for (col, &k) in free.iter().enumerate() {
                let mut theta = current.theta;
                theta[k] += STEP[k];
                let moved = self.fit(theta, &about, free).ok()?;
                if moved.refined.residuals_px.len() != rows {
                    return None;
                }
                for r in 0..rows {
                    jac[(r, col)] = (moved.refined.residuals_px[r] - current.refined.residuals_px[r]) / STEP[k];
                }
                dp_dtheta.push(std::array::from_fn(|i| (moved.refined.p.0[i] - about.0[i]) / STEP[k]));
            }
            let e = DVector::from_column_slice(&current.refined.residuals_px);
            let mut a = jac.transpose() * &jac;
            let mut g = jac.transpose() * e;
            for (col, &k) in free.iter().enumerate() {
                if self.prior_sigma[k] > 0.0 {
                    let w = self.weight_px2 / self.prior_sigma[k].powi(2);
                    a[(col, col)] += w;
                    g[col] += w * (current.theta[k] - self.prior_mean[k]);
                }
            }
            let inverse = a.clone().try_inverse()?;
            let step = -(&inverse * g);
            current.normal_inverse = Some(inverse);
            current.dp_dtheta = dp_dtheta.clone();
            // The step, halved until F goes down (the profile is not quite quadratic: each
            // fit re-centres the correction and starts its stages afresh).
            let mut accepted = None;
            let mut fraction = 1.0;
            for _ in 0..4 {
                let mut theta = current.theta;
                for (col, &k) in free.iter().enumerate() {
                    theta[k] = (theta[k] + fraction * step[col]).clamp(self.range[k][0], self.range[k][1]);
                }
                if let Ok(next) = self.fit(theta, &about, free)
                    && next.objective <= current.objective
                {
                    accepted = Some(next);
                    break;
                }
                fraction *= 0.5;
            }
            let Some(mut next) = accepted else {
                break;
            };
            let small = free
                .iter()
                .all(|&k| (next.theta[k] - current.theta[k]).abs() <= 0.01 * STEP[k]);
            next.normal_inverse = current.normal_inverse.take();
            next.dp_dtheta = dp_dtheta;
            current = next;
            if small {
                break;
            }
        }
        current.normal_inverse.is_some().then_some(current)
    }
}
