//! The refinement of eq. (38): Levenberg–Marquardt on the normal equations of the
//! residuals of eq. (23) over every step, with the parameters' columns scaled, and the
//! condition number of the scaled normal matrix.

use nalgebra::{SMatrix, SVector};

use super::config::ParameterPrior;
use super::covariance::sandwich_covariance;
use super::residual::StepTerms;
use super::stations::WindowData;
use crate::model::ParamVector;

/// What eq. (38)'s refinement returns: p, its covariance and the fit's statistics.
#[derive(Debug, Clone)]
pub struct Refined {
    /// The refined parameter vector.
    pub p: ParamVector,
    /// Covariance of p, from σ̂² (JᵀJ)⁻¹.
    pub covariance: SMatrix<f64, 7, 7>,
    /// RMS of the residual of eq. (23) over all residual rows, px.
    pub rms_residual_px: f64,
    /// Sum of squares of the residual of eq. (23) over all rows, px².
    pub rss_px2: f64,
    /// Number of residual rows (5 per step).
    pub rows: usize,
    /// Condition number of the column-scaled normal matrix JᵀJ.
    pub condition: f64,
    /// Estimated pixel noise of one frame, px (floored at the configured minimum).
    pub pixel_noise_px: f64,
    /// The residual rows of eq. (23) at p, px, step after step (5 per step): what the
    /// profile of the nuisance parameters (`nuisance`) differentiates.
    pub residuals_px: Vec<f64>,
}

/// The column scales of eq. (38)'s unknowns at p: |p_k|, at least 1.
pub(super) fn column_scales(p: &ParamVector) -> SVector<f64, 7> {
    SVector::<f64, 7>::from_iterator(p.0.iter().map(|x| x.abs().max(1.0)))
}

/// `a` with row r and column c multiplied by `scales[r] · scales[c]`: D a D with D the
/// diagonal matrix of `scales`, the change of variables between p and the scaled
/// unknowns p_k / scales_k (or back, for a covariance).
pub(super) fn scale_symmetric(a: &SMatrix<f64, 7, 7>, scales: &SVector<f64, 7>) -> SMatrix<f64, 7, 7> {
    let mut out = SMatrix::<f64, 7, 7>::zeros();
    for r in 0..7 {
        for c in 0..7 {
            out[(r, c)] = a[(r, c)] * scales[r] * scales[c];
        }
    }
    out
}

/// The least-squares problem of eq. (38): the window's data, its steps and the prior
/// with the noise level its weights are relative to.
#[derive(Clone, Copy)]
pub(super) struct Problem<'a> {
    pub(super) data: &'a WindowData,
    pub(super) steps: &'a [(usize, usize)],
    /// What eq. (23) reads of the window for each of `steps`, in their order.
    pub(super) terms: &'a [StepTerms],
    pub(super) prior: Option<(&'a ParameterPrior, f64)>,
}

/// The normal equations of eq. (38) at one p.
#[derive(Debug, Clone, Copy)]
pub(super) struct NormalEquations {
    /// JᵀJ, data and prior.
    pub(super) jtj: SMatrix<f64, 7, 7>,
    /// Jᵀe, data and prior.
    pub(super) jte: SVector<f64, 7>,
    /// Residual sum of squares of the data, px².
    pub(super) rss: f64,
    /// Number of data residual rows.
    pub(super) rows: usize,
    /// Weighted sum of squares of the prior's pseudo-observations.
    pub(super) prior_rss: f64,
}

impl Problem<'_> {
    /// The normal equations at p.
    pub(super) fn normal_equations(&self, p: &ParamVector) -> NormalEquations {
        // The upper triangle of JᵀJ, accumulated in the order of the steps and rows (the
        // lower one is its mirror: the same products).
        let mut jtj = [[0.0f64; 7]; 7];
        let mut jte = [0.0f64; 7];
        let mut rss = 0.0;
        let mut prior_rss = 0.0;
        if let Some((prior, noise)) = self.prior {
            for (k, w2) in prior.weights2(noise).into_iter().enumerate() {
                let mu = prior.mean[k];
                jtj[k][k] += w2;
                jte[k] += w2 * (p.0[k] - mu);
                prior_rss += w2 * (p.0[k] - mu).powi(2);
            }
        }
        // J is sparse: row r < 4 of a step has entries in columns r, 4, 5, 6 only, row 4 in 5, 6.
        for t in self.terms {
            let (e, lateral_rows, disparity_row) = t.residual_and_jacobian(p);
            for (r, values) in lateral_rows.iter().enumerate() {
                let cols = [r, 4, 5, 6];
                for i in 0..4 {
                    jte[cols[i]] += values[i] * e[r];
                    for k in i..4 {
                        jtj[cols[i]][cols[k]] += values[i] * values[k];
                    }
                }
            }
            let [d5, d6] = disparity_row;
            jte[5] += d5 * e[4];
            jte[6] += d6 * e[4];
            jtj[5][5] += d5 * d5;
            jtj[5][6] += d5 * d6;
            jtj[6][6] += d6 * d6;
            rss += e.norm_squared();
        }
        NormalEquations {
            jtj: SMatrix::<f64, 7, 7>::from_fn(|r, c| jtj[r.min(c)][r.max(c)]),
            jte: SVector::<f64, 7>::from(jte),
            rss,
            rows: self.terms.len() * 5,
            prior_rss,
        }
    }

    /// The residual sum of squares of the data alone at p, px².
    fn data_rss(&self, p: &ParamVector) -> f64 {
        self.terms
            .iter()
            .map(|t| t.residual(p).norm_squared())
            .fold(0.0, |acc, x| acc + x)
    }

    /// Levenberg–Marquardt from `start` on the scaled unknowns, for at most `iterations`
    /// accepted steps: the final p and its normal equations.
    fn levenberg_marquardt(
        &self,
        start: ParamVector,
        scales: &SVector<f64, 7>,
        iterations: usize,
    ) -> (ParamVector, NormalEquations) {
        let mut p = start;
        let mut ne = self.normal_equations(&p);
        let mut lambda = 1e-4;
        for _ in 0..iterations {
            let mut accepted = false;
            for _ in 0..8 {
                let mut a = scale_symmetric(&ne.jtj, scales);
                for r in 0..7 {
                    a[(r, r)] *= 1.0 + lambda;
                }
                let g = ne.jte.component_mul(scales);
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step_scaled = chol.solve(&(-g));
                if step_scaled.amax() < 1e-10 {
                    break; // converged: no parameter would change by more than 1e-10 of itself
                }
                let step = step_scaled.component_mul(scales);
                let mut trial = p;
                for k in 0..7 {
                    trial.0[k] += step[k];
                }
                if !trial.is_physical() {
                    lambda *= 10.0;
                    continue;
                }
                let t = self.normal_equations(&trial);
                if t.rss.is_finite() && t.rss + t.prior_rss <= ne.rss + ne.prior_rss {
                    let gain = ne.rss + ne.prior_rss - t.rss - t.prior_rss;
                    p = trial;
                    let done = gain <= 1e-12 * (ne.rss + ne.prior_rss).max(1e-300);
                    ne = t;
                    lambda = (lambda * 0.2).max(1e-12);
                    accepted = !done;
                    break;
                }
                lambda *= 10.0;
            }
            if !accepted {
                break;
            }
        }
        (p, ne)
    }
}

/// The condition number of a symmetric matrix (infinite when not positive definite).
fn condition_number(a: &SMatrix<f64, 7, 7>) -> f64 {
    let eig = a.symmetric_eigen().eigenvalues;
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for &e in eig.iter() {
        lo = lo.min(e);
        hi = hi.max(e);
    }
    if lo > 0.0 { hi / lo } else { f64::INFINITY }
}

/// Eq. (38): minimise Σ ‖Δs_pq − g(s_b, s_a, p) Δr_pq‖² over p by Levenberg–Marquardt
/// from `start`, over all `steps`. `iterations` = 0 evaluates the covariance at `start`.
pub fn refine_eq38(
    data: &WindowData,
    steps: &[(usize, usize)],
    start: ParamVector,
    iterations: usize,
    min_noise_px: f64,
    prior: Option<&ParameterPrior>,
) -> Option<Refined> {
    refine_eq38_from(
        data,
        steps,
        start,
        RefineRun::default(),
        iterations,
        min_noise_px,
        prior,
    )
}

/// How [`refine_eq38_from`] runs beside the problem itself.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct RefineRun {
    /// Where the iteration starts, when not at the linear estimate: the same problem
    /// (the prior's weight and the columns' scales are still fixed at the linear
    /// estimate), so the same minimum, reached in fewer iterations from a nearby
    /// solution (the profile of the nuisance parameters refits the window many times with
    /// corrections that move the centroids by a fraction of a pixel).
    pub(super) warm: Option<ParamVector>,
    /// Whether the fit's covariance, condition number and pixel noise are left out (NaN):
    /// for the profile's trial fits, which only need p and the residuals. The chosen fit
    /// is refitted in full.
    pub(super) lean: bool,
}

/// [`refine_eq38`] as `run` says.
pub(super) fn refine_eq38_from(
    data: &WindowData,
    steps: &[(usize, usize)],
    start: ParamVector,
    run: RefineRun,
    iterations: usize,
    min_noise_px: f64,
    prior: Option<&ParameterPrior>,
) -> Option<Refined> {
    let scales = column_scales(&start);
    let terms: Vec<StepTerms> = steps.iter().map(|&(a, b)| StepTerms::of(data, a, b)).collect();
    let mut problem = Problem {
        data,
        steps,
        terms: &terms,
        prior: None,
    };
    // The prior's weight is fixed from the data's residual at the start.
    let noise0 = (problem.data_rss(&start) / (5 * steps.len()).max(1) as f64)
        .sqrt()
        .max(1e-6);
    problem.prior = prior.map(|pr| (pr, noise0));
    let from = match run.warm {
        Some(w) if iterations > 0 && w.is_physical() => w,
        _ => start,
    };
    let (p, ne) = problem.levenberg_marquardt(from, &scales, iterations);
    let scaled = scale_symmetric(&ne.jtj, &scales);
    let inv_scaled = scaled.try_inverse()?;
    let (condition, covariance, sigma2) = if run.lean {
        (f64::NAN, SMatrix::<f64, 7, 7>::from_element(f64::NAN), f64::NAN)
    } else {
        let (covariance, sigma2) = sandwich_covariance(&problem, &p, &ne, &scales, &inv_scaled, min_noise_px);
        (condition_number(&scaled), covariance, sigma2)
    };
    let mut residuals_px = Vec::with_capacity(5 * steps.len());
    for t in &terms {
        residuals_px.extend(t.residual(&p).iter());
    }
    Some(Refined {
        p,
        covariance,
        rms_residual_px: (ne.rss / ne.rows.max(1) as f64).sqrt(),
        rss_px2: ne.rss,
        rows: ne.rows,
        condition,
        pixel_noise_px: sigma2.sqrt(),
        residuals_px,
    })
}
