//! The covariance of eq. (38)'s estimate by the sandwich H⁻¹ M H⁻¹: the steps share
//! stations, so their residuals are correlated and σ̂²(JᵀJ)⁻¹ would overstate the
//! information. M sums, over every pixel that was measured (each station's mean
//! end-effector pixels, and the target's mean over the window), the gradient noise that
//! pixel's noise puts into Jᵀe.

use nalgebra::{SMatrix, SVector};

use super::refine::{NormalEquations, Problem, scale_symmetric};
#[cfg(test)]
use super::residual::eq23_pixel_derivatives;
use super::residual::{eq23_m, eq23_residual};
use super::stations::WindowData;
use crate::model::ParamVector;

/// The covariance of p at the solution `p` of `problem` (normal equations `ne`, inverse
/// `inv_scaled` of the column-scaled JᵀJ), and the estimated pixel variance of one
/// frame, px² (floored at `min_noise_px`²).
pub(super) fn sandwich_covariance(
    problem: &Problem<'_>,
    p: &ParamVector,
    ne: &NormalEquations,
    scales: &SVector<f64, 7>,
    inv_scaled: &SMatrix<f64, 7, 7>,
    min_noise_px: f64,
) -> (SMatrix<f64, 7, 7>, f64) {
    let m = ne.rows;
    let sources = pixel_noise_sources(problem.data, problem.steps, p);
    let trace: f64 = sources.iter().map(|s| s.variance_factor * s.residual_sensitivity).sum();
    let dof_factor = m as f64 / m.saturating_sub(7).max(1) as f64;
    let sigma2 = (ne.rss * dof_factor / trace.max(1e-300)).max(min_noise_px * min_noise_px);
    let mut info = SMatrix::<f64, 7, 7>::zeros();
    for src in &sources {
        let g = src.gradient.component_mul(scales);
        info += (sigma2 * src.variance_factor) * g * g.transpose();
    }
    if let Some((pr, noise)) = problem.prior {
        // The prior mean is uncertain by σ_p: its term w²(p − μ) adds w⁴σ_p² = w²σ_n².
        for (k, w2) in pr.weights2(noise).into_iter().enumerate() {
            info[(k, k)] += w2 * noise * noise * scales[k] * scales[k];
        }
    }
    let cov_scaled = inv_scaled * info * inv_scaled;
    (scale_symmetric(&cov_scaled, scales), sigma2)
}

/// One measured pixel coordinate as a source of noise in eq. (38).
pub(super) struct NoiseSource {
    /// ∂(Jᵀe)/∂n: how the gradient of the cost moves with this pixel.
    pub(super) gradient: SVector<f64, 7>,
    /// Σ_i (∂e_i/∂n)²: how much this pixel's noise shows in the residuals.
    pub(super) residual_sensitivity: f64,
    /// The pixel's variance relative to one frame's: 1/(frames averaged).
    pub(super) variance_factor: f64,
}

/// The noise sources of eq. (38) at p: for each measured pixel coordinate, Jᵀ ∂e/∂n summed
/// over the steps (the Gauss–Newton approximation, which drops (∂J/∂n)ᵀ e, second order
/// at the solution) and Σ ‖∂e/∂n‖². The columns of the derivatives of
/// `eq23_pixel_derivatives` are sparse combinations of unit vectors and of the vector m
/// of eq. (23); they are used in that form here (the test checks it against the dense one).
pub(super) fn pixel_noise_sources(data: &WindowData, steps: &[(usize, usize)], p: &ParamVector) -> Vec<NoiseSource> {
    let n = data.len();
    let mut grads = vec![SMatrix::<f64, 7, 4>::zeros(); n + 1];
    let mut sens = vec![[0.0f64; 4]; n + 1];
    const DDX_Q: [f64; 4] = [-1.0, 0.0, 1.0, 0.0];
    let p7 = p.p7();
    for &(a, b) in steps {
        let (_, jac) = eq23_residual(data, a, b, p);
        let dz = data.delta_r(a, b).z;
        let c = (p.p6() - data.dx(b)) / p7;
        let m = eq23_m(data, a, b, p);
        let jt_m: SVector<f64, 7> = jac.transpose() * m;
        let row4: SVector<f64, 7> = jac.row(4).transpose();
        let f_a = 1.0 + c * dz;
        let m_over = m / p7;
        let mut t_vec = -m_over;
        t_vec[4] += c * dz;
        for k in 0..4 {
            let rowk: SVector<f64, 7> = jac.row(k).transpose();
            let ddx = DDX_Q[k];
            // Station a: column k = (1 + c dz)(e_k − ddx e_4).
            let mut ga = rowk;
            let mut gb = -rowk;
            if ddx != 0.0 {
                ga -= row4 * ddx;
                // Station b: column k = −e_k + ddx (e_4 + m/p7).
                gb += (row4 + jt_m / p7) * ddx;
                // Target: column k = ddx (−m/p7 + c dz e_4).
                let gt = (-jt_m / p7 + row4 * (c * dz)) * ddx;
                let mut col = grads[n].column_mut(k);
                col += gt;
                sens[n][k] += t_vec.norm_squared();
            }
            {
                let mut col = grads[a].column_mut(k);
                col += ga * f_a;
            }
            {
                let mut col = grads[b].column_mut(k);
                col += gb;
            }
            sens[a][k] += f_a * f_a * (1.0 + ddx * ddx);
            let mut db = m_over * ddx;
            db[k] -= 1.0;
            db[4] += ddx;
            sens[b][k] += db.norm_squared();
        }
    }
    let total_frames: usize = data.n_frames.iter().sum();
    let mut sources = Vec::with_capacity(4 * (n + 1));
    for j in 0..=n {
        let variance_factor = if j < n {
            1.0 / data.n_frames[j].max(1) as f64
        } else {
            1.0 / total_frames.max(1) as f64
        };
        for (k, &residual_sensitivity) in sens[j].iter().enumerate() {
            sources.push(NoiseSource {
                gradient: grads[j].column(k).into_owned(),
                residual_sensitivity,
                variance_factor,
            });
        }
    }
    sources
}

/// [`pixel_noise_sources`] computed from the dense derivatives: the reference for the test.
#[cfg(test)]
pub(super) fn pixel_noise_sources_dense(
    data: &WindowData,
    steps: &[(usize, usize)],
    p: &ParamVector,
) -> Vec<NoiseSource> {
    let n = data.len();
    let mut grads = vec![SMatrix::<f64, 7, 4>::zeros(); n + 1];
    let mut sens = vec![[0.0f64; 4]; n + 1];
    for &(a, b) in steps {
        let (_, jac) = eq23_residual(data, a, b, p);
        let (d_a, d_b, d_t) = eq23_pixel_derivatives(data, a, b, p);
        let jt = jac.transpose();
        grads[a] += jt * d_a;
        grads[b] += jt * d_b;
        grads[n] += jt * d_t;
        for (j, d) in [(a, &d_a), (b, &d_b), (n, &d_t)] {
            for (k, s) in sens[j].iter_mut().enumerate() {
                *s += d.column(k).norm_squared();
            }
        }
    }
    let mut sources = Vec::new();
    for j in 0..=n {
        for (k, &residual_sensitivity) in sens[j].iter().enumerate() {
            sources.push(NoiseSource {
                gradient: grads[j].column(k).into_owned(),
                residual_sensitivity,
                variance_factor: 1.0,
            });
        }
    }
    sources
}
