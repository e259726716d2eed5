//! Online self-calibration of the stereo rig from the robot's own motion (section IV,
//! eqs. 13–29, and the refinement of eq. 38).
//!
//! The robot reports where its end-effector is; the rig sees how the mark Q moves in both
//! images while the target P stays still (eq. 14). Each robot position the robot holds is
//! a [`Station`]: the frames seen there are averaged (temporal averaging while the robot is
//! still). A *step* is a pair of stations; eq. (23) relates the change of the image
//! feature over a step, Δs_pq, to the change of the relative position, Δr_pq = −ΔQ, read
//! from the robot and turned into the rig frame with the hand-eye rotation.
//!
//! The estimate is made in four stages, each one a named function:
//! 1. [`closed_form_p6_p7`]: eqs. (24)–(27) on three key stations (nearest, middle and
//!    farthest in depth), with the spurious root of (25) removed and the sign of (27)
//!    corrected (paper-notes items 2–3);
//! 2. [`fit_disparity_model`]: eq. (24) in least squares over every station of the window;
//! 3. [`linear_p1_p5`]: eqs. (28)–(29) over every step, with the corrected sign of (28);
//! 4. [`refine_eq38`]: the nonlinear least squares of eq. (38) over every step, by
//!    Levenberg–Marquardt, which also gives the covariance of p.
//!
//! [`CalibrationEstimate`] then says whether the result is valid (the switch T_p of
//! eq. 36), and why not when it is not.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::model::{MarkerPixels, ParamVector, StereoPixels, estimate_r_pq_rig_mm, r_pq_covariance_factor};

/// Settings of the self-calibration. Every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    /// How many of the most recent stations the estimate uses (default 30).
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
        }
    }
}

/// The weak prior on p1..p5 (see [`CalibrationConfig::principal_point_prior_sigma_px`]
/// and [`CalibrationConfig::focal_length_prior_px`]): principal points near the image
/// centre, focal length near a nominal value. It enters the least squares as one
/// pseudo-observation per parameter, weighted σ_n/σ_k against the data (σ_n the noise
/// level of the data's residuals): a maximum a-posteriori estimate, whose pull vanishes
/// where the data determine p and whose bias on exact data is nil.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterPrior {
    /// Prior means of p1..p5, px.
    pub mean: [f64; 5],
    /// Prior standard deviations of p1..p5, px (0 or less: no prior on that one).
    pub sigma: [f64; 5],
}

impl ParameterPrior {
    /// The prior of `cfg` for an image of `width` × `height` pixels; `None` when both of
    /// its standard deviations are 0.
    pub fn from_config(cfg: &CalibrationConfig, width: u32, height: u32) -> Option<Self> {
        let (u, v) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        let s = cfg.principal_point_prior_sigma_px;
        let f = cfg.focal_length_prior_sigma_px;
        (s > 0.0 || f > 0.0).then_some(Self {
            mean: [u, v, u, v, cfg.focal_length_prior_px],
            sigma: [s, s, s, s, f],
        })
    }

    /// Squared weights of the pseudo-observations against data of noise `noise_px`.
    pub fn weights2(&self, noise_px: f64) -> [f64; 5] {
        self.sigma.map(|s| if s > 0.0 { (noise_px / s).powi(2) } else { 0.0 })
    }
}

/// One robot position held for one or more frames, with the marker pixels averaged over
/// those frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    /// The end-effector position the robot reported, robot base frame, mm.
    pub robot_mm: Vector3<f64>,
    /// The same position turned into the rig frame, `rig_from_robot * robot_mm`, mm. It
    /// equals the rig-frame position of Q up to a constant offset, which cancels in every
    /// step.
    pub q_rig_mm: Vector3<f64>,
    /// Sum of the end-effector pixels [u1q, v1q, u2q, v2q] over the frames.
    end_effector_sum: [f64; 4],
    /// Sum of the target pixels [u1p, v1p, u2p, v2p] over the frames.
    target_sum: [f64; 4],
    /// How many frames were averaged.
    pub n_frames: usize,
}

impl Station {
    /// A station from its first frame.
    pub fn new(robot_mm: Vector3<f64>, rig_from_robot: &Matrix3<f64>, obs: &MarkerPixels) -> Self {
        Self {
            robot_mm,
            q_rig_mm: rig_from_robot * robot_mm,
            end_effector_sum: obs.end_effector.as_array(),
            target_sum: obs.target.as_array(),
            n_frames: 1,
        }
    }

    /// Adds one more frame seen at this station.
    pub fn add(&mut self, obs: &MarkerPixels) {
        let (q, p) = (obs.end_effector.as_array(), obs.target.as_array());
        for k in 0..4 {
            self.end_effector_sum[k] += q[k];
            self.target_sum[k] += p[k];
        }
        self.n_frames += 1;
    }

    /// The mean end-effector pixels at this station.
    pub fn end_effector(&self) -> StereoPixels {
        StereoPixels::from_array(self.end_effector_sum.map(|x| x / self.n_frames as f64))
    }

    /// The mean target pixels at this station.
    pub fn target(&self) -> StereoPixels {
        StereoPixels::from_array(self.target_sum.map(|x| x / self.n_frames as f64))
    }

    /// The mean observation at this station.
    pub fn observation(&self) -> MarkerPixels {
        MarkerPixels {
            target: self.target(),
            end_effector: self.end_effector(),
        }
    }
}

/// The target pixels averaged over all frames of `stations`: the target is still (eq.
/// 14), so every frame measures it.
pub fn mean_target(stations: &[Station]) -> StereoPixels {
    let mut sum = [0.0; 4];
    let mut n = 0usize;
    for s in stations {
        for (acc, x) in sum.iter_mut().zip(s.target_sum) {
            *acc += x;
        }
        n += s.n_frames;
    }
    StereoPixels::from_array(sum.map(|x| x / n.max(1) as f64))
}

/// The stations of a window, reduced to what the estimate needs: mean pixels (with the
/// target averaged over the window), the rig-frame position of Q up to a constant, and a
/// weight (the number of frames averaged).
#[derive(Debug, Clone)]
pub struct WindowData {
    /// Mean observation per station, the target averaged over the whole window.
    pub obs: Vec<MarkerPixels>,
    /// `rig_from_robot * robot` per station, mm.
    pub q_rig_mm: Vec<Vector3<f64>>,
    /// Frames averaged per station.
    pub n_frames: Vec<usize>,
}

impl WindowData {
    /// Reduces `stations` to the window's data.
    pub fn from_stations(stations: &[Station]) -> Self {
        let target = mean_target(stations);
        Self {
            obs: stations
                .iter()
                .map(|s| MarkerPixels {
                    target,
                    end_effector: s.end_effector(),
                })
                .collect(),
            q_rig_mm: stations.iter().map(|s| s.q_rig_mm).collect(),
            n_frames: stations.iter().map(|s| s.n_frames).collect(),
        }
    }

    /// Number of stations.
    pub fn len(&self) -> usize {
        self.obs.len()
    }

    /// Whether there are no stations.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Relative disparity dx' at station `j`.
    pub fn dx(&self, j: usize) -> f64 {
        self.obs[j].relative_disparity()
    }

    /// The steps used by the estimate: every consecutive pair, and every station paired
    /// with each of the key stations (wide baselines in depth). Pairs are (earlier, later)
    /// in the sense of eq. (13): (j−1, j).
    pub fn steps(&self, keys: &[usize]) -> Vec<(usize, usize)> {
        let n = self.len();
        let mut steps: Vec<(usize, usize)> = (1..n).map(|j| (j - 1, j)).collect();
        for &k in keys {
            for j in 0..n {
                if j != k && j + 1 != k && k + 1 != j {
                    steps.push((k, j));
                }
            }
        }
        steps
    }

    /// Δr_pq of the step (a → b) = −(Q_b − Q_a), rig frame, mm (eq. 15).
    pub fn delta_r(&self, a: usize, b: usize) -> Vector3<f64> {
        -(self.q_rig_mm[b] - self.q_rig_mm[a])
    }
}

/// The three key stations: nearest, farthest, and the one nearest the middle depth.
/// `None` when fewer than three distinct stations exist.
pub fn key_stations(data: &WindowData) -> Option<[usize; 3]> {
    let n = data.len();
    if n < 3 {
        return None;
    }
    let z = |j: usize| data.q_rig_mm[j].z;
    let near = (0..n).min_by(|&a, &b| z(a).total_cmp(&z(b)))?;
    let far = (0..n).max_by(|&a, &b| z(a).total_cmp(&z(b)))?;
    let mid_z = 0.5 * (z(near) + z(far));
    let mid = (0..n)
        .filter(|&j| j != near && j != far)
        .min_by(|&a, &b| (z(a) - mid_z).abs().total_cmp(&(z(b) - mid_z).abs()))?;
    Some([near, mid, far])
}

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
    if !(a0.abs() > 1e-12 * scale.max(1e-300)) {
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
        for j in 0..n {
            let zq = zq0 + offsets[j];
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
        for (k, w2) in prior.weights2(noise).into_iter().enumerate() {
            let w2 = w2 * p7 * p7;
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

/// The residual of eq. (23) for the step (a → b): Δs_pq − g(s_b, s_a, p) Δr_pq, px, and
/// its Jacobian with respect to p (5×7).
pub fn eq23_residual(data: &WindowData, a: usize, b: usize, p: &ParamVector) -> (SVector<f64, 5>, SMatrix<f64, 5, 7>) {
    let dr = data.delta_r(a, b);
    let ds = data.obs[b].s_pq() - data.obs[a].s_pq();
    let qa = data.obs[a].end_effector.as_array();
    let (dx_a, dx_b) = (data.dx(a), data.dx(b));
    let (p5, p6, p7) = (p.p5(), p.p6(), p.p7());
    let c = (p6 - dx_b) / p7;
    let mut e = SVector::<f64, 5>::zeros();
    let mut jac = SMatrix::<f64, 5, 7>::zeros();
    for row in 0..4 {
        let lateral = if row % 2 == 0 { dr.x } else { dr.y };
        let m = p5 * lateral - (qa[row] - p.0[row]) * dr.z;
        e[row] = ds[row] - c * m;
        jac[(row, row)] = -c * dr.z;
        jac[(row, 4)] = -c * lateral;
        jac[(row, 5)] = -m / p7;
        jac[(row, 6)] = c * m / p7;
    }
    let m5 = -(p6 - dx_a) * dr.z;
    e[4] = ds[4] - c * m5;
    jac[(4, 5)] = ((p6 - dx_a) + (p6 - dx_b)) * dr.z / p7;
    jac[(4, 6)] = -(p6 - dx_b) * (p6 - dx_a) * dr.z / (p7 * p7);
    (e, jac)
}

/// What eq. (38)'s refinement returns: p, its covariance and the fit's statistics.
#[derive(Debug, Clone)]
pub struct Refined {
    /// The refined parameter vector.
    pub p: ParamVector,
    /// Covariance of p, from σ̂² (JᵀJ)⁻¹.
    pub covariance: SMatrix<f64, 7, 7>,
    /// RMS of the residual of eq. (23) over all residual rows, px.
    pub rms_residual_px: f64,
    /// Condition number of the column-scaled normal matrix JᵀJ.
    pub condition: f64,
    /// Estimated pixel noise of one frame, px (floored at the configured minimum).
    pub pixel_noise_px: f64,
}

fn column_scales(p: &ParamVector) -> SVector<f64, 7> {
    SVector::<f64, 7>::from_iterator(p.0.iter().map(|x| x.abs().max(1.0)))
}

/// Normal equations of eq. (38) at p: (JᵀJ, Jᵀe, data RSS, data rows, prior RSS).
fn normal_equations(
    data: &WindowData,
    steps: &[(usize, usize)],
    p: &ParamVector,
    prior: Option<(&ParameterPrior, f64)>,
) -> (SMatrix<f64, 7, 7>, SVector<f64, 7>, f64, usize, f64) {
    let mut jtj = SMatrix::<f64, 7, 7>::zeros();
    let mut jte = SVector::<f64, 7>::zeros();
    let mut rss = 0.0;
    let mut prior_rss = 0.0;
    if let Some((prior, noise)) = prior {
        for (k, w2) in prior.weights2(noise).into_iter().enumerate() {
            let mu = prior.mean[k];
            jtj[(k, k)] += w2;
            jte[k] += w2 * (p.0[k] - mu);
            prior_rss += w2 * (p.0[k] - mu).powi(2);
        }
    }
    // J is sparse: row r < 4 of a step has entries in columns r, 4, 5, 6 only, row 4 in 5, 6.
    for &(a, b) in steps {
        let (e, j) = eq23_residual(data, a, b, p);
        for r in 0..5 {
            let cols: &[usize] = if r < 4 { &[r, 4, 5, 6][..] } else { &[5, 6][..] };
            for &c1 in cols {
                let v = j[(r, c1)];
                jte[c1] += v * e[r];
                for &c2 in cols {
                    jtj[(c1, c2)] += v * j[(r, c2)];
                }
            }
        }
        rss += e.norm_squared();
    }
    (jtj, jte, rss, steps.len() * 5, prior_rss)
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
    let mut p = start;
    let scales = column_scales(&start);
    // The prior's weight is fixed from the data's residual at the start.
    let (_, _, rss0, m0, _) = normal_equations(data, steps, &p, None);
    let noise0 = (rss0 / m0.max(1) as f64).sqrt().max(1e-6);
    let prior = prior.map(|pr| (pr, noise0));
    let (mut jtj, mut jte, mut rss, m, mut prior_rss) = normal_equations(data, steps, &p, prior);
    let mut lambda = 1e-4;
    for _ in 0..iterations {
        let mut accepted = false;
        for _ in 0..8 {
            let mut a = SMatrix::<f64, 7, 7>::zeros();
            for r in 0..7 {
                for c in 0..7 {
                    a[(r, c)] = jtj[(r, c)] * scales[r] * scales[c];
                }
                a[(r, r)] *= 1.0 + lambda;
            }
            let g = jte.component_mul(&scales);
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let step_scaled = chol.solve(&(-g));
            if step_scaled.amax() < 1e-10 {
                break; // converged: no parameter would change by more than 1e-10 of itself
            }
            let step = step_scaled.component_mul(&scales);
            let mut trial = p;
            for k in 0..7 {
                trial.0[k] += step[k];
            }
            if !trial.is_physical() {
                lambda *= 10.0;
                continue;
            }
            let (tj, te, trss, _, tprior) = normal_equations(data, steps, &trial, prior);
            if trss.is_finite() && trss + tprior <= rss + prior_rss {
                let gain = rss + prior_rss - trss - tprior;
                p = trial;
                (jtj, jte) = (tj, te);
                let done = gain <= 1e-12 * (rss + prior_rss).max(1e-300);
                rss = trss;
                prior_rss = tprior;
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
    let mut scaled = SMatrix::<f64, 7, 7>::zeros();
    for r in 0..7 {
        for c in 0..7 {
            scaled[(r, c)] = jtj[(r, c)] * scales[r] * scales[c];
        }
    }
    let eig = scaled.symmetric_eigen().eigenvalues;
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for &e in eig.iter() {
        lo = lo.min(e);
        hi = hi.max(e);
    }
    let condition = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    let inv_scaled = scaled.try_inverse()?;
    // Covariance by the sandwich H⁻¹ M H⁻¹: the steps share stations, so their residuals
    // are correlated and σ̂²(JᵀJ)⁻¹ would overstate the information. M sums, over every
    // pixel that was measured (each station's mean end-effector pixels, and the target's
    // mean over the window), the gradient noise that pixel's noise puts into Jᵀe.
    let sources = pixel_noise_sources(data, steps, &p);
    let trace: f64 = sources.iter().map(|s| s.variance_factor * s.residual_sensitivity).sum();
    let dof_factor = m as f64 / m.saturating_sub(7).max(1) as f64;
    let sigma2 = (rss * dof_factor / trace.max(1e-300)).max(min_noise_px * min_noise_px);
    let mut info = SMatrix::<f64, 7, 7>::zeros();
    for src in &sources {
        let g = src.gradient.component_mul(&scales);
        info += (sigma2 * src.variance_factor) * g * g.transpose();
    }
    if let Some((pr, noise)) = prior {
        // The prior mean is uncertain by σ_p: its term w²(p − μ) adds w⁴σ_p² = w²σ_n².
        for (k, w2) in pr.weights2(noise).into_iter().enumerate() {
            info[(k, k)] += w2 * noise * noise * scales[k] * scales[k];
        }
    }
    let cov_scaled = inv_scaled * info * inv_scaled;
    let mut covariance = SMatrix::<f64, 7, 7>::zeros();
    for r in 0..7 {
        for c in 0..7 {
            covariance[(r, c)] = cov_scaled[(r, c)] * scales[r] * scales[c];
        }
    }
    Some(Refined {
        p,
        covariance,
        rms_residual_px: (rss / m.max(1) as f64).sqrt(),
        condition,
        pixel_noise_px: sigma2.sqrt(),
    })
}

/// One measured pixel coordinate as a source of noise in eq. (38).
struct NoiseSource {
    /// ∂(Jᵀe)/∂n: how the gradient of the cost moves with this pixel.
    gradient: SVector<f64, 7>,
    /// Σ_i (∂e_i/∂n)²: how much this pixel's noise shows in the residuals.
    residual_sensitivity: f64,
    /// The pixel's variance relative to one frame's: 1/(frames averaged).
    variance_factor: f64,
}

/// Derivatives of the residual of eq. (23) for the step (a → b) with respect to the
/// measured pixels [u1, v1, u2, v2]: of the end-effector at station a, at station b, and
/// of the target (shared by every station). Analytic; see [`eq23_residual`].
pub fn eq23_pixel_derivatives(
    data: &WindowData,
    a: usize,
    b: usize,
    p: &ParamVector,
) -> (SMatrix<f64, 5, 4>, SMatrix<f64, 5, 4>, SMatrix<f64, 5, 4>) {
    let dr = data.delta_r(a, b);
    let qa = data.obs[a].end_effector.as_array();
    let (dx_a, dx_b) = (data.dx(a), data.dx(b));
    let (p5, p6, p7) = (p.p5(), p.p6(), p.p7());
    let c = (p6 - dx_b) / p7;
    // m of each row, as in eq23_residual.
    let mut m = [0.0; 5];
    for (row, mr) in m.iter_mut().enumerate().take(4) {
        let lateral = if row % 2 == 0 { dr.x } else { dr.y };
        *mr = p5 * lateral - (qa[row] - p.0[row]) * dr.z;
    }
    m[4] = -(p6 - dx_a) * dr.z;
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

/// The noise sources of eq. (38) at p: for each measured pixel coordinate, Jᵀ ∂e/∂n summed
/// over the steps (the Gauss–Newton approximation, which drops (∂J/∂n)ᵀ e, second order
/// at the solution) and Σ ‖∂e/∂n‖². The columns of the derivatives of
/// [`eq23_pixel_derivatives`] are sparse combinations of unit vectors and of the vector m
/// of eq. (23); they are used in that form here (the test checks it against the dense one).
fn pixel_noise_sources(data: &WindowData, steps: &[(usize, usize)], p: &ParamVector) -> Vec<NoiseSource> {
    let n = data.len();
    let mut grads = vec![SMatrix::<f64, 7, 4>::zeros(); n + 1];
    let mut sens = vec![[0.0f64; 4]; n + 1];
    const DDX_Q: [f64; 4] = [-1.0, 0.0, 1.0, 0.0];
    let p7 = p.p7();
    for &(a, b) in steps {
        let (_, jac) = eq23_residual(data, a, b, p);
        let dz = data.delta_r(a, b).z;
        let c = (p.p6() - data.dx(b)) / p7;
        let (dr, qa, dx_a) = (data.delta_r(a, b), data.obs[a].end_effector.as_array(), data.dx(a));
        let mut m = SVector::<f64, 5>::zeros();
        for row in 0..4 {
            let lateral = if row % 2 == 0 { dr.x } else { dr.y };
            m[row] = p.p5() * lateral - (qa[row] - p.0[row]) * dz;
        }
        m[4] = -(p.p6() - dx_a) * dz;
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
        for k in 0..4 {
            sources.push(NoiseSource {
                gradient: grads[j].column(k).into_owned(),
                residual_sensitivity: sens[j][k],
                variance_factor,
            });
        }
    }
    sources
}

/// [`pixel_noise_sources`] computed from the dense derivatives: the reference for the test.
#[cfg(test)]
fn pixel_noise_sources_dense(data: &WindowData, steps: &[(usize, usize)], p: &ParamVector) -> Vec<NoiseSource> {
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
        for k in 0..4 {
            sens[a][k] += d_a.column(k).norm_squared();
            sens[b][k] += d_b.column(k).norm_squared();
            sens[n][k] += d_t.column(k).norm_squared();
        }
    }
    let mut sources = Vec::new();
    for j in 0..=n {
        for k in 0..4 {
            sources.push(NoiseSource {
                gradient: grads[j].column(k).into_owned(),
                residual_sensitivity: sens[j][k],
                variance_factor: 1.0,
            });
        }
    }
    sources
}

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
        }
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

    fn invalid(invalidity: Invalidity, stations: usize, depth_span_mm: f64) -> Self {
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
        }
    }
}

/// Self-calibrates from a window of stations (the whole of section IV plus eq. 38).
pub fn calibrate(stations: &[Station], cfg: &CalibrationConfig, prior: Option<&ParameterPrior>) -> CalibrationEstimate {
    let data = WindowData::from_stations(stations);
    calibrate_window(&data, cfg, prior)
}

/// [`calibrate`] on already reduced window data.
pub fn calibrate_window(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
) -> CalibrationEstimate {
    let n = data.len();
    let (zmin, zmax) = data
        .q_rig_mm
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
            (lo.min(q.z), hi.max(q.z))
        });
    let span = if n > 0 { zmax - zmin } else { 0.0 };
    if n < 3 {
        return CalibrationEstimate::invalid(Invalidity::TooFewStations { stations: n }, n, span);
    }
    if span < cfg.min_depth_span_mm {
        return CalibrationEstimate::invalid(Invalidity::NoDepthMotion { span_mm: span }, n, span);
    }
    let Some(keys) = key_stations(data) else {
        return CalibrationEstimate::invalid(Invalidity::TooFewStations { stations: n }, n, span);
    };
    // Stage 1: closed form on the key stations, ordered as i−2 (nearest), i−1 (middle), i (farthest).
    let [k2, k1, k0] = keys;
    let dz1 = data.delta_r(k2, k1).z;
    let dz0 = data.delta_r(k1, k0).z;
    let Some((p6c, p7c)) = closed_form_p6_p7([data.dx(k2), data.dx(k1), data.dx(k0)], [dz1, dz0]) else {
        return CalibrationEstimate::invalid(
            Invalidity::NoSolution {
                stage: "the closed form of eqs. (25)-(27)".into(),
            },
            n,
            span,
        );
    };
    // Stage 2: eq. (24) over all stations.
    let Some(fit) = fit_disparity_model(data, p6c, p7c, 30) else {
        return CalibrationEstimate::invalid(
            Invalidity::NoSolution {
                stage: "the disparity fit of eq. (24)".into(),
            },
            n,
            span,
        );
    };
    // Stage 3: eqs. (28)-(29).
    let steps = data.steps(&keys);
    let Some(p15) = linear_p1_p5(data, &steps, fit.p6, fit.p7, prior.map(|pr| (pr, fit.rms_px.max(1e-6)))) else {
        return CalibrationEstimate::invalid(
            Invalidity::NoSolution {
                stage: "the least squares of eq. (29)".into(),
            },
            n,
            span,
        );
    };
    let start = ParamVector([p15[0], p15[1], p15[2], p15[3], p15[4], fit.p6, fit.p7]);
    // Stage 4: eq. (38).
    let Some(refined) = refine_eq38(data, &steps, start, cfg.refine_iterations, cfg.min_noise_px, prior) else {
        return CalibrationEstimate::invalid(
            Invalidity::NoSolution {
                stage: "the refinement of eq. (38)".into(),
            },
            n,
            span,
        );
    };
    let p = refined.p;
    let cov = refined.covariance;
    let var_p6 = cov[(5, 5)];
    let var_p7 = cov[(6, 6)];
    let cov67 = cov[(5, 6)];
    let zp = p.target_depth_mm();
    // Zp = p7/p6: gradient (−p7/p6², 1/p6).
    let (g6, g7) = (-p.p7() / (p.p6() * p.p6()), 1.0 / p.p6());
    let var_zp = g6 * g6 * var_p6 + g7 * g7 * var_p7 + 2.0 * g6 * g7 * cov67;
    let rel_sigma_zp = var_zp.max(0.0).sqrt() / zp.abs();
    let rel_sigma_p7 = var_p7.max(0.0).sqrt() / p.p7().abs();
    let zq_mm: Vec<f64> = (0..n).map(|j| p.end_effector_depth_mm(data.dx(j))).collect();
    let invalidity = if !p.is_physical() || (0..n).any(|j| p.p6() <= data.dx(j)) {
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
    };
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
        depth_span_mm: span,
        zq_mm,
    }
}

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

/// Estimates r_pq at station `current` of `data` (rig frame, mm) with calibration `p`.
/// `noise_px` is the pixel noise of one frame (the calibration's estimate is a good value);
/// `rel_calibration_sigma` the relative uncertainty of the calibration, which makes
/// stations far from the target count less in the window; `covariance` the covariance of
/// p, which is propagated into the reported standard deviations (by central differences).
pub fn estimate_relative_position(
    data: &WindowData,
    current: usize,
    p: &ParamVector,
    estimator: RelativePositionEstimator,
    noise_px: f64,
    rel_calibration_sigma: f64,
    covariance: Option<&SMatrix<f64, 7, 7>>,
) -> Option<RelativePosition> {
    let (r, pixel_var) = relative_position_at(data, current, p, estimator, noise_px, rel_calibration_sigma)?;
    let mut var = pixel_var;
    if let Some(cov) = covariance {
        let mut jac = SMatrix::<f64, 3, 7>::zeros();
        for k in 0..7 {
            let h = 1e-6 * p.0[k].abs().max(1.0);
            let (mut plus, mut minus) = (*p, *p);
            plus.0[k] += h;
            minus.0[k] -= h;
            let rp = relative_position_at(data, current, &plus, estimator, noise_px, rel_calibration_sigma)?.0;
            let rm = relative_position_at(data, current, &minus, estimator, noise_px, rel_calibration_sigma)?.0;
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

/// The estimate of [`estimate_relative_position`] and the variance its pixel noise gives.
fn relative_position_at(
    data: &WindowData,
    current: usize,
    p: &ParamVector,
    estimator: RelativePositionEstimator,
    noise_px: f64,
    rel_calibration_sigma: f64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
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

/// Keeps the stations of a run and the latest calibration: the online part of the
/// self-calibration.
#[derive(Debug, Clone)]
pub struct OnlineCalibrator {
    cfg: CalibrationConfig,
    rig_from_robot: Matrix3<f64>,
    prior: Option<ParameterPrior>,
    stations: Vec<Station>,
    latest: Option<CalibrationEstimate>,
    latest_valid: Option<(CalibrationEstimate, u64)>,
}

impl OnlineCalibrator {
    /// A calibrator for a rig whose hand-eye rotation is `rig_from_robot`, with images of
    /// `image_size_px` = (width, height) pixels (for the principal-point prior).
    pub fn new(cfg: CalibrationConfig, rig_from_robot: Matrix3<f64>, image_size_px: (u32, u32)) -> Self {
        let prior = ParameterPrior::from_config(&cfg, image_size_px.0, image_size_px.1);
        Self {
            cfg,
            rig_from_robot,
            prior,
            stations: Vec::new(),
            latest: None,
            latest_valid: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &CalibrationConfig {
        &self.cfg
    }

    /// Adds one frame: its marker pixels and the robot's reading. Returns whether the
    /// frame started a new station (the robot had moved).
    pub fn add_frame(&mut self, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> bool {
        if let Some(last) = self.stations.last_mut()
            && (last.robot_mm - robot_mm).norm() <= self.cfg.station_tolerance_mm
        {
            last.add(obs);
            return false;
        }
        self.stations.push(Station::new(robot_mm, &self.rig_from_robot, obs));
        let excess = self.stations.len().saturating_sub(self.cfg.window_stations.max(3));
        if excess > 0 {
            self.stations.drain(..excess);
        }
        true
    }

    /// The stations in the window, oldest first.
    pub fn stations(&self) -> &[Station] {
        &self.stations
    }

    /// Re-estimates p over the window; `frame` is the frame number it is made at.
    pub fn update(&mut self, frame: u64) -> &CalibrationEstimate {
        let est = calibrate(&self.stations, &self.cfg, self.prior.as_ref());
        if est.is_valid() {
            self.latest_valid = Some((est.clone(), frame));
        }
        self.latest.insert(est)
    }

    /// The most recent estimate, valid or not.
    pub fn latest(&self) -> Option<&CalibrationEstimate> {
        self.latest.as_ref()
    }

    /// The most recent valid estimate and the frame it was made at.
    pub fn latest_valid(&self) -> Option<(&CalibrationEstimate, u64)> {
        self.latest_valid.as_ref().map(|(e, f)| (e, *f))
    }

    /// The window's data as the estimators use it.
    pub fn window(&self) -> WindowData {
        WindowData::from_stations(&self.stations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::StereoRig;
    use crate::sim::rng::SimRng;

    const PRIOR: Option<ParameterPrior> = Some(ParameterPrior {
        mean: [319.5, 239.5, 319.5, 239.5, 1000.0],
        sigma: [40.0, 40.0, 40.0, 40.0, 500.0],
    });

    fn obs(rig: &StereoRig, target: &Vector3<f64>, q: &Vector3<f64>) -> MarkerPixels {
        MarkerPixels {
            target: rig.project(target).unwrap(),
            end_effector: rig.project(q).unwrap(),
        }
    }

    /// Stations along an approach: Q from `start` moving by `step` each time, identity hand-eye.
    fn stations_along(
        rig: &StereoRig,
        target: Vector3<f64>,
        start: Vector3<f64>,
        steps: &[Vector3<f64>],
        noise: f64,
        frames: usize,
        seed: u64,
    ) -> Vec<Station> {
        let mut rng = SimRng::new(seed);
        let mut q = start;
        let mut out = Vec::new();
        let id = Matrix3::identity();
        for k in 0..=steps.len() {
            let exact = obs(rig, &target, &q);
            let noisy = |rng: &mut SimRng| {
                let mut o = exact;
                for sp in [&mut o.target, &mut o.end_effector] {
                    sp.left.u += rng.gaussian(noise);
                    sp.left.v += rng.gaussian(noise);
                    sp.right.u += rng.gaussian(noise);
                    sp.right.v += rng.gaussian(noise);
                }
                o
            };
            let mut st = Station::new(q, &id, &noisy(&mut rng));
            for _ in 1..frames {
                st.add(&noisy(&mut rng));
            }
            out.push(st);
            if k < steps.len() {
                q += steps[k];
            }
        }
        out
    }

    #[test]
    fn spurious_root_is_dx_i_minus_1_and_the_other_is_p6() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let p = rig.p_vector(1500.0);
        let qs = [
            Vector3::new(-100.0, 80.0, 900.0),
            Vector3::new(-50.0, 60.0, 1000.0),
            Vector3::new(0.0, 40.0, 1150.0),
        ];
        let dx: Vec<f64> = qs.iter().map(|q| obs(&rig, &target, q).relative_disparity()).collect();
        // dZ = Zp − Zq, so ΔdZ = −ΔZq.
        let (dz1, dz0) = (-(qs[1].z - qs[0].z), -(qs[2].z - qs[1].z));
        let (p6, p7) = closed_form_p6_p7([dx[0], dx[1], dx[2]], [dz1, dz0]).unwrap();
        assert!((p6 - p.p6()).abs() < 1e-9 * p.p6(), "{p6}");
        assert!((p7 - p.p7()).abs() < 1e-9 * p.p7(), "{p7}");
        // The discriminant is a perfect square and the other root is dx'_{i−1}.
        let (ddx0, ddx1) = (dx[2] - dx[1], dx[1] - dx[0]);
        let a0 = -dz0 * ddx1 + dz1 * ddx0;
        let a1 = dz0 * ddx1 * (dx[2] + dx[1]) - dz1 * ddx0 * (dx[1] + dx[0]);
        let a2 = -dz0 * ddx1 * dx[2] * dx[1] + dz1 * ddx0 * dx[1] * dx[0];
        let other = a2 / a0 / p6; // product of the roots is a2/a0
        assert!((other - dx[1]).abs() < 1e-6, "{other} vs {}", dx[1]);
        assert!(a1 * a1 - 4.0 * a0 * a2 >= -1e-9 * a1 * a1);
    }

    #[test]
    fn printed_eq27_sign_gives_minus_p7() {
        // The paper's (27) without the minus sign returns −D'ku.
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(0.0, 0.0, 1500.0);
        let (qa, qb) = (Vector3::new(0.0, 0.0, 1000.0), Vector3::new(0.0, 0.0, 1100.0));
        let (da, db) = (
            obs(&rig, &target, &qa).relative_disparity(),
            obs(&rig, &target, &qb).relative_disparity(),
        );
        let p6 = rig.p_vector(1500.0).p6();
        let printed = (p6 - db) * (p6 - da) * (-(qb.z - qa.z)) / (db - da);
        assert!((printed + 150000.0).abs() < 1e-6, "{printed}");
    }

    #[test]
    fn exact_data_recovers_p_to_1e9_relative() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [
            Vector3::new(30.0, -20.0, 100.0),
            Vector3::new(20.0, -10.0, 90.0),
            Vector3::new(25.0, -15.0, 80.0),
            Vector3::new(10.0, -5.0, 60.0),
        ];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 900.0), &steps, 0.0, 1, 1);
        let est = calibrate(&stations, &CalibrationConfig::default(), PRIOR.as_ref());
        assert!(est.is_valid(), "{:?}", est.invalidity);
        let p = est.p.unwrap();
        let truth = rig.p_vector(1500.0);
        for k in 0..7 {
            assert!(
                (p.0[k] - truth.0[k]).abs() <= 1e-9 * truth.0[k].abs(),
                "p{} = {} vs {}",
                k + 1,
                p.0[k],
                truth.0[k]
            );
        }
    }

    #[test]
    fn two_steps_are_enough_on_exact_data() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [Vector3::new(30.0, -20.0, 100.0), Vector3::new(-20.0, 30.0, 90.0)];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 900.0), &steps, 0.0, 1, 1);
        let est = calibrate(&stations, &CalibrationConfig::default(), PRIOR.as_ref());
        let p = est.p.expect("estimate");
        let truth = rig.p_vector(1500.0);
        for k in 0..7 {
            assert!((p.0[k] - truth.0[k]).abs() <= 1e-8 * truth.0[k].abs(), "p{}", k + 1);
        }
    }

    #[test]
    fn pixel_derivatives_of_eq23_match_finite_differences() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [Vector3::new(30.0, -20.0, 100.0), Vector3::new(-20.0, 30.0, 90.0)];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 900.0), &steps, 0.3, 1, 2);
        let data = WindowData::from_stations(&stations);
        let p = ParamVector([321.0, 236.0, 318.0, 243.0, 990.0, 101.0, 149000.0]);
        let (a, b) = (0, 2);
        let (d_a, d_b, d_t) = eq23_pixel_derivatives(&data, a, b, &p);
        let h = 1e-4;
        for k in 0..4 {
            for (which, analytic) in [(0, &d_a), (1, &d_b), (2, &d_t)] {
                let mut plus = data.clone();
                let mut minus = data.clone();
                let bump = |w: &mut WindowData, delta: f64| match which {
                    0 | 1 => {
                        let j = if which == 0 { a } else { b };
                        let mut q = w.obs[j].end_effector.as_array();
                        q[k] += delta;
                        w.obs[j].end_effector = StereoPixels::from_array(q);
                    }
                    _ => {
                        for o in w.obs.iter_mut() {
                            let mut t = o.target.as_array();
                            t[k] += delta;
                            o.target = StereoPixels::from_array(t);
                        }
                    }
                };
                bump(&mut plus, h);
                bump(&mut minus, -h);
                let num = (eq23_residual(&plus, a, b, &p).0 - eq23_residual(&minus, a, b, &p).0) / (2.0 * h);
                for row in 0..5 {
                    assert!(
                        (num[row] - analytic[(row, k)]).abs() < 1e-6,
                        "source {which} coord {k} row {row}: {} vs {}",
                        num[row],
                        analytic[(row, k)]
                    );
                }
            }
        }
    }

    #[test]
    fn sparse_noise_sources_equal_the_dense_ones() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [
            Vector3::new(30.0, -20.0, 100.0),
            Vector3::new(-20.0, 30.0, 90.0),
            Vector3::new(10.0, 5.0, 60.0),
        ];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 900.0), &steps, 0.3, 2, 4);
        let data = WindowData::from_stations(&stations);
        let p = ParamVector([321.0, 236.0, 318.0, 243.0, 990.0, 101.0, 149000.0]);
        let pairs = data.steps(&key_stations(&data).unwrap());
        let (fast, dense) = (
            pixel_noise_sources(&data, &pairs, &p),
            pixel_noise_sources_dense(&data, &pairs, &p),
        );
        assert_eq!(fast.len(), dense.len());
        for (f, d) in fast.iter().zip(&dense) {
            assert!((f.gradient - d.gradient).norm() <= 1e-9 * (1.0 + d.gradient.norm()));
            assert!((f.residual_sensitivity - d.residual_sensitivity).abs() <= 1e-9 * (1.0 + d.residual_sensitivity));
        }
    }

    #[test]
    fn pure_lateral_motion_is_invalid() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [
            Vector3::new(60.0, 0.0, 0.0),
            Vector3::new(0.0, 60.0, 0.0),
            Vector3::new(-40.0, -30.0, 0.0),
            Vector3::new(50.0, 10.0, 0.0),
        ];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 1100.0), &steps, 0.0, 1, 1);
        let est = calibrate(&stations, &CalibrationConfig::default(), PRIOR.as_ref());
        assert!(!est.is_valid());
        assert!(matches!(est.invalidity, Some(Invalidity::NoDepthMotion { .. })));
    }

    #[test]
    fn too_little_depth_motion_under_noise_is_not_trusted() {
        // 70 mm of depth motion passes the span check, but with 1 px noise and single frames
        // the predicted uncertainty of Zp is far above 3 %: the estimate must say so.
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [Vector3::new(60.0, 0.0, 35.0), Vector3::new(0.0, 60.0, 35.0)];
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 1100.0), &steps, 1.0, 1, 3);
        let est = calibrate(&stations, &CalibrationConfig::default(), PRIOR.as_ref());
        assert!(!est.is_valid(), "{:?}", est.p);
    }

    #[test]
    fn noisy_calibration_is_accurate_and_its_uncertainty_honest() {
        // 1 px noise, 10 frames per station, 6 stations spanning 450 mm of depth.
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [Vector3::new(40.0, -30.0, 100.0); 5];
        let truth = rig.p_vector(1500.0);
        let mut z_errors = Vec::new();
        let mut sigmas = Vec::new();
        for seed in 0..40 {
            let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 800.0), &steps, 1.0, 10, seed);
            let est = calibrate(&stations, &CalibrationConfig::default(), PRIOR.as_ref());
            let p = est.p.expect("estimate");
            z_errors.push((p.target_depth_mm() - 1500.0) / 1500.0);
            sigmas.push(est.rel_sigma_zp);
            assert!((p.p5() - truth.p5()).abs() < 0.1 * truth.p5());
        }
        let rms = (z_errors.iter().map(|e| e * e).sum::<f64>() / z_errors.len() as f64).sqrt();
        let mean_sigma = sigmas.iter().sum::<f64>() / sigmas.len() as f64;
        // The predicted uncertainty must be within a factor 2 of the observed scatter.
        assert!(
            rms < 2.0 * mean_sigma && rms > 0.5 * mean_sigma,
            "rms {rms} predicted {mean_sigma}"
        );
    }

    #[test]
    fn window_estimator_matches_single_frame_on_exact_data_and_beats_it_with_noise() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let steps = [Vector3::new(40.0, -30.0, 100.0); 6];
        let p = rig.p_vector(1500.0);
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 800.0), &steps, 0.0, 1, 1);
        let data = WindowData::from_stations(&stations);
        let last = data.len() - 1;
        let truth = target - (Vector3::new(-150.0, 120.0, 800.0) + steps.iter().sum::<Vector3<f64>>());
        for est in [
            RelativePositionEstimator::SingleFrame,
            RelativePositionEstimator::Window,
        ] {
            let r = estimate_relative_position(&data, last, &p, est, 0.1, 0.0, None).unwrap();
            assert!((r.r_pq_rig_mm - truth).norm() < 1e-6, "{est:?}");
        }
        let (mut e1, mut ew) = (0.0, 0.0);
        for seed in 0..30 {
            let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 800.0), &steps, 1.0, 1, seed);
            let data = WindowData::from_stations(&stations);
            e1 += (estimate_relative_position(&data, last, &p, RelativePositionEstimator::SingleFrame, 1.0, 0.0, None)
                .unwrap()
                .r_pq_rig_mm
                - truth)
                .norm_squared();
            ew += (estimate_relative_position(&data, last, &p, RelativePositionEstimator::Window, 1.0, 0.0, None)
                .unwrap()
                .r_pq_rig_mm
                - truth)
                .norm_squared();
        }
        assert!(ew < 0.5 * e1, "window {ew} single {e1}");
    }
}
