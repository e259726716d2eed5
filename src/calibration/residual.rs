//! Eq. (23) over one step (a → b): the vector m, the residual Δs_pq − g(s_b, s_a, p) Δr_pq
//! and its derivatives with respect to p and to the measured pixels.

use nalgebra::{SMatrix, SVector, Vector3};

use super::stations::WindowData;
use crate::model::ParamVector;

/// The vector m of eq. (23) for the step (a → b) at p, so that g(s_b, s_a, p) Δr_pq =
/// c·m with c = (p6 − dx'_b)/p7: rows 1–4 m_r = p5 Δr_lat − (q_{a,r} − p_r) Δr_z (Δr_lat
/// the x increment for the u rows, y for the v rows), row 5 m_5 = −(p6 − dx'_a) Δr_z.
pub(super) fn eq23_m(data: &WindowData, a: usize, b: usize, p: &ParamVector) -> SVector<f64, 5> {
    SVector::<f64, 5>::from(StepTerms::of(data, a, b).c_and_m(p).1)
}

/// The residual of eq. (23) for the step (a → b): Δs_pq − g(s_b, s_a, p) Δr_pq, px, and
/// its Jacobian with respect to p (5×7).
pub fn eq23_residual(data: &WindowData, a: usize, b: usize, p: &ParamVector) -> (SVector<f64, 5>, SMatrix<f64, 5, 7>) {
    let (e, lateral_rows, disparity_row) = StepTerms::of(data, a, b).residual_and_jacobian(p);
    let mut jac = SMatrix::<f64, 5, 7>::zeros();
    for (row, [d_own, d_p5, d_p6, d_p7]) in lateral_rows.into_iter().enumerate() {
        jac[(row, row)] = d_own;
        jac[(row, 4)] = d_p5;
        jac[(row, 5)] = d_p6;
        jac[(row, 6)] = d_p7;
    }
    jac[(4, 5)] = disparity_row[0];
    jac[(4, 6)] = disparity_row[1];
    (e, jac)
}

/// What eq. (23) reads of the window for one step (a → b), gathered once so that the
/// refinement's many evaluations at new p read it from one place: Δr_pq (eq. 15), Δs_pq,
/// the end-effector's pixels at a and the relative disparities dx' at a and b.
#[derive(Debug, Clone, Copy)]
pub(super) struct StepTerms {
    dr: Vector3<f64>,
    ds: SVector<f64, 5>,
    qa: [f64; 4],
    dx_a: f64,
    dx_b: f64,
}

/// The non-zero entries of eq. (23)'s Jacobian with respect to p, rows 1–4: columns
/// (the row's own principal coordinate, p5, p6, p7).
pub(super) type LateralRows = [[f64; 4]; 4];

impl StepTerms {
    /// The step (a → b) of `data`.
    pub(super) fn of(data: &WindowData, a: usize, b: usize) -> Self {
        Self {
            dr: data.delta_r(a, b),
            ds: data.obs[b].s_pq() - data.obs[a].s_pq(),
            qa: data.obs[a].end_effector.as_array(),
            dx_a: data.dx(a),
            dx_b: data.dx(b),
        }
    }

    /// Δr_lat of rows 1–4: the x increment for the u rows, y for the v rows.
    #[inline]
    fn lateral(&self) -> [f64; 4] {
        [self.dr.x, self.dr.y, self.dr.x, self.dr.y]
    }

    /// c = (p6 − dx'_b)/p7 and the vector m of eq. (23) (see [`eq23_m`]).
    #[inline]
    fn c_and_m(&self, p: &ParamVector) -> (f64, [f64; 5]) {
        let dz = self.dr.z;
        let mut m = [-(p.p6() - self.dx_a) * dz; 5];
        for (row, lateral) in self.lateral().into_iter().enumerate() {
            m[row] = p.p5() * lateral - (self.qa[row] - p.0[row]) * dz;
        }
        ((p.p6() - self.dx_b) / p.p7(), m)
    }

    /// The residual Δs_pq − c·m of eq. (23), px.
    #[inline]
    fn residual_of(&self, c: f64, m: &[f64; 5]) -> SVector<f64, 5> {
        SVector::<f64, 5>::from_fn(|row, _| self.ds[row] - c * m[row])
    }

    /// The residual of eq. (23) at p, px.
    #[inline]
    pub(super) fn residual(&self, p: &ParamVector) -> SVector<f64, 5> {
        let (c, m) = self.c_and_m(p);
        self.residual_of(c, &m)
    }

    /// The residual of eq. (23) at p and its Jacobian's non-zero entries: rows 1–4
    /// ([`LateralRows`]) and row 5's (p6, p7).
    #[inline]
    pub(super) fn residual_and_jacobian(&self, p: &ParamVector) -> (SVector<f64, 5>, LateralRows, [f64; 2]) {
        let dz = self.dr.z;
        let (p6, p7) = (p.p6(), p.p7());
        let (c, m) = self.c_and_m(p);
        let mut rows = [[0.0; 4]; 4];
        for (row, lateral) in self.lateral().into_iter().enumerate() {
            rows[row] = [-c * dz, -c * lateral, -m[row] / p7, c * m[row] / p7];
        }
        let disparity = [
            ((p6 - self.dx_a) + (p6 - self.dx_b)) * dz / p7,
            -(p6 - self.dx_b) * (p6 - self.dx_a) * dz / (p7 * p7),
        ];
        (self.residual_of(c, &m), rows, disparity)
    }
}

/// Derivatives of the residual of eq. (23) for the step (a → b) with respect to the
/// measured pixels [u1, v1, u2, v2]: of the end-effector at station a, at station b, and
/// of the target (shared by every station). Analytic; see [`eq23_residual`]. The dense
/// form of the derivatives that [`pixel_noise_sources`](super::covariance) uses in sparse
/// form: the reference of its test.
#[cfg(test)]
pub(super) fn eq23_pixel_derivatives(
    data: &WindowData,
    a: usize,
    b: usize,
    p: &ParamVector,
) -> (SMatrix<f64, 5, 4>, SMatrix<f64, 5, 4>, SMatrix<f64, 5, 4>) {
    let dr = data.delta_r(a, b);
    let (p6, p7) = (p.p6(), p.p7());
    let c = (p6 - data.dx(b)) / p7;
    let m = eq23_m(data, a, b, p);
    // ∂dx'/∂[u1q, v1q, u2q, v2q] = [−1, 0, +1, 0]; ∂dx'/∂[u1p, v1p, u2p, v2p] = [+1, 0, −1, 0].
    let ddx_q = [-1.0, 0.0, 1.0, 0.0];
    let (mut d_a, mut d_b, mut d_t) = (
        SMatrix::<f64, 5, 4>::zeros(),
        SMatrix::<f64, 5, 4>::zeros(),
        SMatrix::<f64, 5, 4>::zeros(),
    );
    for k in 0..4 {
        let dc_b = -ddx_q[k] / p7; // c = (p6 − dx'_b)/p7
        let dc_t = ddx_q[k] / p7;
        for row in 0..5 {
            // Station b: Δs = s_b − s_a, s = target − end-effector; c depends on dx'_b.
            let ds_b = if row < 4 {
                -f64::from(u8::from(row == k))
            } else {
                ddx_q[k]
            };
            d_b[(row, k)] = ds_b - dc_b * m[row];
            // Station a: −s_a in Δs, and m depends on the pixels of station a.
            let ds_a = if row < 4 {
                f64::from(u8::from(row == k))
            } else {
                -ddx_q[k]
            };
            let dm_a = if row < 4 {
                if row == k { -dr.z } else { 0.0 }
            } else {
                // m5 = −(p6 − dx'_a) dz: ∂m5/∂dx'_a = dz.
                dr.z * ddx_q[k]
            };
            d_a[(row, k)] = ds_a - c * dm_a;
            // Target: cancels in Δs; enters c (through dx'_b) and m5 (through dx'_a).
            let dm_t = if row < 4 { 0.0 } else { -dr.z * ddx_q[k] };
            d_t[(row, k)] = -dc_t * m[row] - c * dm_t;
        }
    }
    (d_a, d_b, d_t)
}
