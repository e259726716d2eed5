//! The starting point of the estimate: p6 and p7 in closed form (eqs. 24–27), the
//! disparity model of eq. (24) over the window, and p1..p5 by the linear least squares
//! of eqs. (28)–(29).

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::config::ParameterPrior;
use super::stations::WindowData;

/// Eqs. (24)–(27): p6 and p7 from three stations i−2, i−1, i (any three with distinct
/// depths) in closed form.
///
/// Eq. (25) always has the spurious root p6 = dx'_{i−1} (both equations of (24) share
/// the factor p6 − dx'_{i−1}); the other root is taken (paper-notes item 2). p7 comes
/// from eq. (27) with its missing minus sign restored (item 3):
/// p7 = −(p6 − dx'_i)(p6 − dx'_{i−1}) ΔdZ_i / Δdx'_i.
/// Returns `None` when the configuration is degenerate or the root is not physical
/// (p6 > 0, p7 > 0 and p6 > dx' at the three stations).
pub fn closed_form_p6_p7(dx: [f64; 3], dz_increments: [f64; 2]) -> Option<(f64, f64)> {
    let [dx2, dx1, dx0] = dx; // dx'_{i−2}, dx'_{i−1}, dx'_i
    let [ddz1, ddz0] = dz_increments; // ΔdZ_{i−1}, ΔdZ_i
    let ddx0 = dx0 - dx1; // Δdx'_i
    let ddx1 = dx1 - dx2; // Δdx'_{i−1}
    // Eq. (25) coefficients as printed.
    let a0 = -ddz0 * ddx1 + ddz1 * ddx0;
    let a1 = ddz0 * ddx1 * (dx0 + dx1) - ddz1 * ddx0 * (dx1 + dx2);
    let a2 = -ddz0 * ddx1 * dx0 * dx1 + ddz1 * ddx0 * dx1 * dx2;
    let scale = a0.abs().max(a1.abs() / (dx0.abs() + dx1.abs() + 1.0));
    let well_posed = a0.abs() > 1e-12 * scale.max(1e-300); // false when NaN
    if !well_posed {
        return None;
    }
    let disc = a1 * a1 - 4.0 * a0 * a2;
    // The discriminant is a perfect square on exact data; with noise it can dip below 0,
    // where both roots collapse onto −a1/(2 a0).
    let sq = disc.max(0.0).sqrt();
    let roots = [(-a1 + sq) / (2.0 * a0), (-a1 - sq) / (2.0 * a0)];
    // Eq. (26): keep the root that is not the spurious p6 = dx'_{i−1}.
    let p6 = if (roots[0] - dx1).abs() >= (roots[1] - dx1).abs() {
        roots[0]
    } else {
        roots[1]
    };
    if ddx0.abs() < 1e-300 {
        return None;
    }
    let p7 = -(p6 - dx0) * (p6 - dx1) * ddz0 / ddx0; // eq. (27), corrected
    let physical = p6 > 0.0 && p7 > 0.0 && dx.iter().all(|&d| p6 > d) && p6.is_finite() && p7.is_finite();
    physical.then_some((p6, p7))
}

/// Result of [`fit_disparity_model`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityFit {
    /// p6, px.
    pub p6: f64,
    /// p7, px·mm.
    pub p7: f64,
    /// Depth of the end-effector at the reference station (index 0), mm.
    pub zq0_mm: f64,
    /// RMS residual of the fit over the stations, px.
    pub rms_px: f64,
}

/// Eq. (24) in least squares over all stations: with Zq_j = p7/(p6 − dx'_j) (eq. 22) and
/// Zq_j = Zq_0 + (z_j − z_0) known from the robot, minimise
/// Σ_j n_j (dx'_j − p6 + p7/(Zq_0 + z_j − z_0))² over (p6, p7, Zq_0) by Gauss–Newton from
/// a starting (p6, p7).
pub fn fit_disparity_model(data: &WindowData, p6: f64, p7: f64, iterations: usize) -> Option<DisparityFit> {
    let n = data.len();
    let z0 = data.q_rig_mm[0].z;
    let offsets: Vec<f64> = (0..n).map(|j| data.q_rig_mm[j].z - z0).collect();
    // Start Zq_0 from the mean of the per-station depths implied by (p6, p7).
    let mut zq0 = (0..n).map(|j| p7 / (p6 - data.dx(j)) - offsets[j]).sum::<f64>() / n as f64;
    let (mut p6, mut p7) = (p6, p7);
    let cost = |p6: f64, p7: f64, zq0: f64| -> f64 {
        (0..n)
            .map(|j| {
                let zq = zq0 + offsets[j];
                let e = data.dx(j) - p6 + p7 / zq;
                data.n_frames[j] as f64 * e * e
            })
            .sum()
    };
    let mut current = cost(p6, p7, zq0);
    let mut lambda = 1e-6;
    for _ in 0..iterations {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jte = Vector3::<f64>::zeros();
        for (j, &offset) in offsets.iter().enumerate() {
            let zq = zq0 + offset;
            if zq <= 0.0 {
                return None;
            }
            let e = data.dx(j) - p6 + p7 / zq;
            // Scaled unknowns: p6 [px], p7/1e5, zq0/1e3 to keep the normal matrix balanced.
            let jac = Vector3::new(-1.0, 1e5 / zq, -p7 / (zq * zq) * 1e3);
            let w = data.n_frames[j] as f64;
            jtj += w * jac * jac.transpose();
            jte += w * jac * e;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut damped = jtj;
            for k in 0..3 {
                damped[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-jte))) else {
                lambda *= 10.0;
                continue;
            };
            let (n6, n7, nz) = (p6 + step[0], p7 + step[1] * 1e5, zq0 + step[2] * 1e3);
            let c = cost(n6, n7, nz);
            if c.is_finite() && c <= current {
                (p6, p7, zq0) = (n6, n7, nz);
                improved = current - c > 1e-15 * current.max(1e-300);
                current = c;
                lambda = (lambda * 0.1).max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let rms_px = ((0..n)
        .map(|j| (data.dx(j) - p6 + p7 / (zq0 + offsets[j])).powi(2))
        .sum::<f64>()
        / n as f64)
        .sqrt();
    (p6.is_finite() && p7 > 0.0 && zq0 > 0.0).then_some(DisparityFit {
        p6,
        p7,
        zq0_mm: zq0,
        rms_px,
    })
}

/// Eqs. (28)–(29): p1..p5 by linear least squares over `steps`, given p6 and p7. Row 1
/// of (28) for the step (a → b), multiplied out with the increments of eq. (15):
/// (p6 − dx'_b)(ΔdZ p1 + ΔdX p5) = p7 Δdu1 + (p6 − dx'_b) u1q_a ΔdZ, with
/// Δdu1 = −(u1q_b − u1q_a) (paper-notes item 4); rows 2–4 alike for v1, u2, v2.
/// `prior` is the principal-point prior with the noise level of the data, in px.
pub fn linear_p1_p5(
    data: &WindowData,
    steps: &[(usize, usize)],
    p6: f64,
    p7: f64,
    prior: Option<(&ParameterPrior, f64)>,
) -> Option<[f64; 5]> {
    let mut ata = SMatrix::<f64, 5, 5>::zeros();
    let mut atb = SVector::<f64, 5>::zeros();
    if let Some((prior, noise)) = prior {
        // The rows below are the equations of (28) multiplied by p7: scale the prior alike.
        for k in 0..5 {
            let w2 = prior.weight2(k, noise) * p7 * p7;
            ata[(k, k)] += w2;
            atb[k] += w2 * prior.mean[k];
        }
    }
    for &(a, b) in steps {
        let dr = data.delta_r(a, b);
        let c = p6 - data.dx(b);
        let qa = data.obs[a].end_effector.as_array();
        let qb = data.obs[b].end_effector.as_array();
        for row in 0..4 {
            let lateral = if row % 2 == 0 { dr.x } else { dr.y };
            let mut coeffs = SVector::<f64, 5>::zeros();
            coeffs[row] = c * dr.z;
            coeffs[4] = c * lateral;
            let rhs = p7 * (-(qb[row] - qa[row])) + c * qa[row] * dr.z;
            ata += coeffs * coeffs.transpose();
            atb += coeffs * rhs;
        }
    }
    let sol = ata.cholesky()?.solve(&atb);
    sol.iter()
        .all(|x| x.is_finite())
        .then(|| [sol[0], sol[1], sol[2], sol[3], sol[4]])
}
