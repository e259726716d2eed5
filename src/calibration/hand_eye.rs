//! The hand-eye rotation and the pixel aspect as unknowns of eq. (38).
//!
//! The paper takes the hand-eye rotation `rig_from_robot` as known (eq. 39) and its
//! measurement model (12) has one focal length for u and v. A rig placed by hand is a few
//! degrees off the rotation its user states, and a PAL frame grabber digitises pixels 59:54
//! wide (kv/ku = 59/54). Both are estimated here with p, from the robot's own motion:
//!
//! - **The frame of the model** ([`ModelFrame`]): the window's robot readings are turned
//!   into the rig frame by R = exp([ω]×) R₀ (R₀ the stated rotation, ω a rotation vector in
//!   the rig frame), and its v coordinates are divided by a = kv/ku, so that eq. (12)'s one
//!   focal length p5 = ku holds for both (the principal points' v entries of p are then
//!   v0/a; [`ModelFrame::reported_p`] gives them back as measured).
//! - **The fit** ([`fit_hand_eye`]): θ = (ω, a) is profiled out of the whole estimate of p,
//!   as the lens distortion is (`nuisance`), but with the analytic derivatives of eq. (23):
//!   for a trial θ, p̂(θ) is fitted on the window in θ's frame; Gauss–Newton on θ uses the
//!   variable-projection normal matrix A = J_θᵀJ_θ − J_θᵀJ_p (J_pᵀJ_p)⁻¹ J_pᵀJ_θ plus the
//!   priors (ω about the stated rotation with `hand_eye_prior_deg` per axis, a about 1
//!   with `kv_over_ku_prior_sigma`). σ² A⁻¹ is θ's covariance with p profiled out, and
//!   ∂p̂/∂θ = −(J_pᵀJ_p)⁻¹ J_pᵀJ_θ carries it into p's.
//! - **Observability.** On an approach mostly in depth, a rotation about the rig's
//!   vertical axis trades against the principal points' u entries (a lateral offset of
//!   the path looks like a shifted principal point); the estimate's frame is then turned
//!   about that axis, consistently for the pixels and the robot's motions, so the loop's
//!   commands stay consistent; what it moves is the goal r* read in the robot frame. The
//!   validity test judges the rotation there (`validity`: σ of r* turned, and σ of a
//!   command's direction), not angle by angle.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use super::config::{CalibrationConfig, HandEyeMode, ParameterPrior};
use super::distortion::LensDistortion;
use super::refine::Refined;
use super::residual::eq23_residual;
use super::stations::WindowData;
use super::validity::Invalidity;
use crate::model::{MarkerPixels, ParamVector, StereoPixels};

/// The frame an estimate of p is made in: the hand-eye rotation that turns the robot's
/// readings into the rig frame, and the pixel aspect kv/ku the v coordinates are divided by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFrame {
    /// The hand-eye rotation, v_rig = R v_robot.
    pub rig_from_robot: Matrix3<f64>,
    /// kv/ku: the vertical over the horizontal focal length in pixels (1: square pixels).
    pub kv_over_ku: f64,
}

impl ModelFrame {
    /// The frame of a window as made from stations: their rotation, square pixels.
    pub fn of_window(data: &WindowData) -> Self {
        Self {
            rig_from_robot: data.rig_from_robot,
            kv_over_ku: data.kv_over_ku,
        }
    }

    /// Marker pixels as measured, in this frame's pixels (v divided by kv/ku).
    pub fn markers(&self, obs: &MarkerPixels) -> MarkerPixels {
        scaled_markers(obs, 1.0 / self.kv_over_ku)
    }

    /// `data` (in any frame) expressed in this one: its readings turned by this rotation,
    /// its v coordinates divided by this kv/ku instead of the window's.
    pub fn window(&self, data: &WindowData) -> WindowData {
        let same_rotation = self.rig_from_robot == data.rig_from_robot;
        let scale = data.kv_over_ku / self.kv_over_ku;
        if same_rotation && scale == 1.0 {
            return data.clone();
        }
        WindowData {
            obs: if scale == 1.0 {
                data.obs.clone()
            } else {
                data.obs.iter().map(|o| scaled_markers(o, scale)).collect()
            },
            q_rig_mm: if same_rotation {
                data.q_rig_mm.clone()
            } else {
                data.robot_mm.iter().map(|r| self.rig_from_robot * r).collect()
            },
            robot_mm: data.robot_mm.clone(),
            n_frames: data.n_frames.clone(),
            rig_from_robot: self.rig_from_robot,
            kv_over_ku: self.kv_over_ku,
        }
    }

    /// p of this frame's model (principal points' v entries divided by kv/ku) with its
    /// entries as the paper means them: p2 = v10, p4 = v20 in measured pixels.
    pub fn reported_p(&self, p: &ParamVector) -> ParamVector {
        let mut out = *p;
        out.0[1] *= self.kv_over_ku;
        out.0[3] *= self.kv_over_ku;
        out
    }

    /// The prior on p1..p5 of measured pixels, in this frame's pixels.
    pub fn prior(&self, prior: &ParameterPrior) -> ParameterPrior {
        let mut out = *prior;
        for k in [1, 3] {
            out.mean[k] /= self.kv_over_ku;
            out.sigma[k] /= self.kv_over_ku;
        }
        out
    }
}

/// `obs` with its v coordinates multiplied by `scale`.
fn scaled_markers(obs: &MarkerPixels, scale: f64) -> MarkerPixels {
    let s = |px: &StereoPixels| {
        let [u1, v1, u2, v2] = px.as_array();
        StereoPixels::from_array([u1, v1 * scale, u2, v2 * scale])
    };
    MarkerPixels {
        target: s(&obs.target),
        end_effector: s(&obs.end_effector),
    }
}

/// What the estimate found of the hand-eye rotation and the pixel aspect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEyeEstimate {
    /// The frame the estimate of p is made in (the rotation and kv/ku in use).
    pub frame: ModelFrame,
    /// Whether the rotation was estimated (else held as stated).
    pub rotation_estimated: bool,
    /// Whether kv/ku was estimated (else held at the configured value).
    pub aspect_estimated: bool,
    /// The rotation vector from the stated rotation to the one in use, rig frame, rad.
    pub rotation_from_stated_rad: Vector3<f64>,
    /// Covariance of the rotation in use about its estimate (a rotation vector in the rig
    /// frame), rad²; zero when it is held.
    pub rotation_covariance: Matrix3<f64>,
    /// Predicted standard deviation of kv/ku (0 when held).
    pub sigma_kv_over_ku: f64,
}

impl HandEyeEstimate {
    /// The estimate of a frame held as it is.
    pub fn held(frame: ModelFrame) -> Self {
        Self {
            frame,
            rotation_estimated: false,
            aspect_estimated: false,
            rotation_from_stated_rad: Vector3::zeros(),
            rotation_covariance: Matrix3::zeros(),
            sigma_kv_over_ku: 0.0,
        }
    }

    /// Predicted standard deviation of `x_rig_mm` read in the robot frame through the
    /// rotation in use (σ of ω × x, the root of the trace of its covariance), mm.
    pub fn sigma_turned_mm(&self, x_rig_mm: &Vector3<f64>) -> f64 {
        let k = x_rig_mm.cross_matrix();
        (k * self.rotation_covariance * k.transpose()).trace().max(0.0).sqrt()
    }

    /// Predicted standard deviation of the goal offset `goal_rig_mm` (r*) as the
    /// estimate reads it, mm: its turn into the robot frame ([`Self::sigma_turned_mm`])
    /// and, when kv/ku is estimated, its Y entry, read from v / (kv/ku) (δY = −Y δa / a);
    /// the two taken as independent.
    pub fn sigma_goal_mm(&self, goal_rig_mm: &Vector3<f64>) -> f64 {
        let aspect = goal_rig_mm.y * self.sigma_kv_over_ku / self.frame.kv_over_ku;
        self.sigma_turned_mm(goal_rig_mm).hypot(aspect)
    }

    /// Predicted standard deviation of the direction of a move through the rotation in
    /// use, degrees: its largest angular σ about any axis.
    pub fn sigma_direction_deg(&self) -> f64 {
        let largest = self.rotation_covariance.symmetric_eigenvalues().max();
        largest.max(0.0).sqrt().to_degrees()
    }
}

/// Index of the first rotation component in θ, and of kv/ku.
const OMEGA: usize = 0;
const ASPECT: usize = 3;

/// Most Gauss–Newton iterations of the hand-eye fit.
const MAX_ITERATIONS: usize = 8;

/// p fitted on a window in a given frame, warm-started from the given p, with the prior
/// on p1..p5 in that frame's pixels.
pub(super) type FrameRefine<'a> =
    dyn Fn(&WindowData, Option<&ParameterPrior>, Option<&ParamVector>) -> Result<Refined, Invalidity> + 'a;

/// Where [`fit_hand_eye`] starts: θ = (ω, kv/ku) about the stated rotation, and the lens
/// and toe-in the window is corrected by in each trial frame (found in the previous
/// round's frame; none at first).
#[derive(Debug, Clone, Copy)]
pub(super) struct HandEyeStart {
    /// θ to start from.
    pub(super) theta: SVector<f64, 4>,
    /// What undistorts each trial frame's window.
    pub(super) lens: Option<LensDistortion>,
}

impl HandEyeStart {
    /// The stated rotation at the configured kv/ku, no correction.
    pub(super) fn stated(cfg: &CalibrationConfig) -> Self {
        Self {
            theta: SVector::<f64, 4>::new(0.0, 0.0, 0.0, cfg.kv_over_ku),
            lens: None,
        }
    }

    /// Whether this start corrects each trial frame's window exactly as `lens` would (no
    /// lens, and a lens that is none, leave it as measured).
    pub(super) fn corrects_as(&self, lens: &LensDistortion) -> bool {
        match &self.lens {
            Some(own) => own == lens || (own.is_none() && lens.is_none()),
            None => lens.is_none(),
        }
    }
}

/// The result of [`fit_hand_eye`].
pub(super) struct HandEyeFit {
    /// The estimate of θ.
    pub(super) estimate: HandEyeEstimate,
    /// Covariance of the free components of θ (rad², and kv/ku²), in `free`'s order, and
    /// ∂p/∂θ of each.
    pub(super) free: Vec<usize>,
    pub(super) covariance: Option<SMatrix<f64, 4, 4>>,
    pub(super) dp_dtheta: SMatrix<f64, 7, 4>,
    /// Whether Gauss–Newton stopped at its minimum (a negligible step, or none that
    /// lowers the objective) rather than at its most iterations.
    pub(super) converged: bool,
}

impl HandEyeFit {
    /// θ = (ω, kv/ku) of the estimate: its rotation from the stated one and its kv/ku.
    pub(super) fn theta(&self) -> SVector<f64, 4> {
        let w = self.estimate.rotation_from_stated_rad;
        SVector::<f64, 4>::new(w.x, w.y, w.z, self.estimate.frame.kv_over_ku)
    }
}

/// The derivatives of eq. (23)'s residual for the step (a → b) at p with respect to
/// θ = (δω, a): δω a rotation of the window's robot motions about the rig's axes (Δr →
/// Δr + δω × Δr), a the kv/ku the v coordinates are divided by (at the window's own).
pub(super) fn eq23_theta_jacobian(data: &WindowData, a: usize, b: usize, p: &ParamVector) -> SMatrix<f64, 5, 4> {
    let dr = data.delta_r(a, b);
    let ds = data.obs[b].s_pq() - data.obs[a].s_pq();
    let c = (p.p6() - data.dx(b)) / p.p7();
    let qa = data.obs[a].end_effector.as_array();
    let aspect = data.kv_over_ku;
    // ∂Δr/∂δω = −[Δr]×.
    let d_dr_d_omega = -dr.cross_matrix();
    let mut jac = SMatrix::<f64, 5, 4>::zeros();
    for row in 0..5 {
        // ∂e_row/∂Δr.
        let de_ddr = if row < 4 {
            let lateral = if row % 2 == 0 { Vector3::x() } else { Vector3::y() };
            -c * (lateral * p.p5() - Vector3::z() * (qa[row] - p.0[row]))
        } else {
            Vector3::z() * (c * (p.p6() - data.dx(a)))
        };
        let d_omega = de_ddr.transpose() * d_dr_d_omega;
        for k in 0..3 {
            jac[(row, OMEGA + k)] = d_omega[k];
        }
        if row == 1 || row == 3 {
            // v' = v/a: Δs'_v and q'_{a,v} scale with 1/a; p's v entries are held.
            jac[(row, ASPECT)] = -ds[row] / aspect - c * qa[row] * dr.z / aspect;
        }
    }
    jac
}

/// θ's free components under `cfg`: the rotation unless held, kv/ku when estimated.
pub(super) fn free_components(cfg: &CalibrationConfig) -> Vec<usize> {
    let mut free = Vec::new();
    if cfg.hand_eye == HandEyeMode::Estimate {
        free.extend([OMEGA, OMEGA + 1, OMEGA + 2]);
    }
    if cfg.estimate_kv_over_ku.is_estimated() {
        free.push(ASPECT);
    }
    free
}

/// The frame of θ = (ω, a) about the stated rotation `stated`.
fn frame_of(stated: &Matrix3<f64>, theta: &SVector<f64, 4>) -> ModelFrame {
    let omega = Vector3::new(theta[0], theta[1], theta[2]);
    ModelFrame {
        rig_from_robot: Rotation3::new(omega).into_inner() * stated,
        kv_over_ku: theta[ASPECT],
    }
}

/// The prior on θ = (ω, kv/ku): its mean (the stated rotation, kv/ku 1) and σ
/// (`hand_eye_prior_deg` on each rotation component, `kv_over_ku_prior_sigma`).
fn theta_prior(cfg: &CalibrationConfig) -> (SVector<f64, 4>, SVector<f64, 4>) {
    let r = cfg.hand_eye_prior_deg.to_radians();
    (
        SVector::<f64, 4>::new(0.0, 0.0, 0.0, 1.0),
        SVector::<f64, 4>::new(r, r, r, cfg.kv_over_ku_prior_sigma),
    )
}

/// The prior's term of the fit's objective at θ, against data of noise² `weight_px2`:
/// weight_px2 Σ ((θ_k − μ_k)/σ_k)² over θ's free components.
pub(super) fn theta_prior_term(cfg: &CalibrationConfig, theta: &SVector<f64, 4>, weight_px2: f64) -> f64 {
    let (mu, sigma) = theta_prior(cfg);
    prior_sum(&free_components(cfg), theta, &mu, &sigma, weight_px2)
}

/// weight_px2 Σ ((θ_k − μ_k)/σ_k)² over the components `free` of θ (4 or, with the toe-in,
/// 5 of them).
fn prior_sum<const N: usize>(
    free: &[usize],
    theta: &SVector<f64, N>,
    mu: &SVector<f64, N>,
    sigma: &SVector<f64, N>,
    weight_px2: f64,
) -> f64 {
    free.iter()
        .map(|&k| weight_px2 * ((theta[k] - mu[k]) / sigma[k]).powi(2))
        .sum()
}

/// θ of the joint fit: (ω, kv/ku) and the rig's toe-in τ (cameras' yaws tan α = ±τ).
type Joint = SVector<f64, 5>;

/// Index of the toe-in τ in the joint θ.
const TOE_IN: usize = 4;

/// Forward-difference step of τ for its column of the Jacobian (the correction is nearly
/// linear in τ: ≈ 0.1 px per 0.001 at the image's edge).
const TOE_STEP: f64 = 1e-4;

/// Forward-difference step of the correction's centre and focal length, px (the
/// correction is nearly linear in them over a pixel).
const CENTRE_STEP_PX: f64 = 1.0;

/// One trial of the fit: θ, the correction its window was made with, its window, and
/// refined p, and the objective F(θ) = RSS + σ² Σ ((θ_k − μ_k)/σ_k)².
struct Trial {
    theta: Joint,
    lens: Option<LensDistortion>,
    data: WindowData,
    refined: Refined,
    objective: f64,
}

/// The hand-eye rotation and kv/ku profiled out of eq. (38) over the measured window
/// `raw` (its stations' rotation is the stated one), starting at the configured kv/ku (or
/// 1): see the module's documentation. `weight_px2` is the noise level the priors are
/// weighed against, `independence` the correction of the statistics for the steps'
/// shared stations (`estimate`).
///
/// While the rotation is estimated and the lens model's toe-in is (and the window has its
/// stations), the toe-in τ is fitted jointly with it, its correction of the window
/// re-centred on each iteration's p and its column of the Jacobian by forward differences
/// at fixed p: the second-order term of a toed-in rig trades with a turn about the rig's
/// X and Y axes and with the principal points, so fitting the one with the other held
/// (rounds in turn) creeps along that valley. The lens fit in the frame found
/// (`estimate`) then decides whether a toe-in is kept.
pub(super) fn fit_hand_eye(
    raw: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    refine: &FrameRefine<'_>,
    weight_px2: f64,
    independence: f64,
    from: HandEyeStart,
) -> Result<HandEyeFit, Invalidity> {
    let stated = raw.rig_from_robot;
    let mut free = free_components(cfg);
    let dc = &cfg.distortion;
    let joint = free.contains(&OMEGA) && dc.estimate_toe && raw.len() >= dc.min_stations;
    if joint {
        free.push(TOE_IN);
    }
    let (mu4, sigma4) = theta_prior(cfg);
    let toe_sigma = if dc.toe_prior_sigma > 0.0 {
        dc.toe_prior_sigma
    } else {
        f64::INFINITY
    };
    let mu = Joint::new(mu4[0], mu4[1], mu4[2], mu4[3], 0.0);
    let sigma = Joint::new(sigma4[0], sigma4[1], sigma4[2], sigma4[3], toe_sigma);
    let prior_term = |theta: &Joint| prior_sum(&free, theta, &mu, &sigma, weight_px2);
    // The correction of a trial's window with the toe-in fitted: the start's radial
    // term (none: no radial term) about the principal points and focal length of `about`,
    // toed in by θ's τ.
    let lens_at = |theta: &Joint, about: &ParamVector| -> LensDistortion {
        let radial = from
            .lens
            .map_or_else(|| LensDistortion::about(about, 0.0, 0.0), |l| l.recentred(about));
        radial.with_toe([theta[TOE_IN], -theta[TOE_IN]])
    };
    let trial = |theta: Joint, lens: Option<LensDistortion>, warm: Option<&ParamVector>| -> Result<Trial, Invalidity> {
        let frame = frame_of(&stated, &theta.fixed_rows::<4>(0).into_owned());
        let data = match &lens {
            Some(lens) => lens.undistort_window(&frame.window(raw)),
            None => frame.window(raw),
        };
        let prior = prior.map(|pr| frame.prior(pr));
        let refined = refine(&data, prior.as_ref(), warm)?;
        let objective = refined.rss_px2 + prior_term(&theta);
        Ok(Trial {
            theta,
            lens,
            data,
            refined,
            objective,
        })
    };
    let toe0 = from.lens.map_or(0.0, |l| l.toe_tan[0]);
    let t0 = from.theta;
    let mut current = trial(Joint::new(t0[0], t0[1], t0[2], t0[3], toe0), from.lens, None)?;
    let mut normal: Option<(SMatrix<f64, 5, 5>, SMatrix<f64, 7, 5>)> = None;
    let mut converged = false;
    for iteration in 0..=MAX_ITERATIONS {
        let moved = joint.then(|| MovedWindows::of(raw, &stated, &current, &lens_at));
        let (a, g, dp, dp0) = variable_projection(&current, moved.as_ref(), &free, prior, weight_px2, &mu, &sigma)?;
        normal = Some((a, dp));
        if free.is_empty() || iteration == MAX_ITERATIONS {
            converged = free.is_empty();
            break;
        }
        let Some(inverse) = inverse_of(&a, joint) else { break };
        let step = -(inverse * g);
        let small = step.fixed_rows::<3>(OMEGA).amax() < 1e-6 && step[ASPECT].abs() < 1e-7 && step[TOE_IN].abs() < 1e-7;
        let mut accepted = None;
        let mut fraction = 1.0;
        for _ in 0..4 {
            let mut theta = current.theta + step * fraction;
            theta[TOE_IN] = theta[TOE_IN].clamp(dc.toe_range[0], dc.toe_range[1]);
            // With the toe-in fitted, its correction is centred on p predicted at θ (the
            // joint step's δp): the centre follows the principal points as the frame turns.
            let lens = if joint {
                let shift = dp0 + dp * (theta - current.theta);
                let predicted = ParamVector(std::array::from_fn(|k| current.refined.p.0[k] + shift[k]));
                Some(lens_at(&theta, &predicted))
            } else {
                from.lens
            };
            if theta[ASPECT] > 0.2
                && theta[ASPECT] < 5.0
                && let Ok(next) = trial(theta, lens, Some(&current.refined.p))
                && next.objective <= current.objective
            {
                accepted = Some(next);
                break;
            }
            fraction *= 0.5;
        }
        let Some(next) = accepted else {
            converged = true;
            break;
        };
        current = next;
        if small {
            converged = true;
            break;
        }
    }
    let normal = normal.ok_or_else(|| Invalidity::NoSolution {
        stage: "the hand-eye fit".into(),
    })?;
    let noise2 = (current.refined.rss_px2 / current.refined.rows.max(1) as f64).max(cfg.min_noise_px.powi(2));
    let scale = noise2 / independence.max(1e-12);
    Ok(fit_of(&current, normal, free, joint, scale, &stated, converged))
}

/// The fit's result at its last trial `current`: θ's covariance from the normal matrix
/// `normal.0` (`scale` A⁻¹, `scale` being σ² over the independence correction; with the toe-in
/// fitted, the marginal of (ω, kv/ku): the block of the joint inverse) and ∂p/∂θ from
/// `normal.1`.
fn fit_of(
    current: &Trial,
    normal: (SMatrix<f64, 5, 5>, SMatrix<f64, 7, 5>),
    mut free: Vec<usize>,
    joint: bool,
    scale: f64,
    stated: &Matrix3<f64>,
    converged: bool,
) -> HandEyeFit {
    let (a, dp_full) = normal;
    let covariance = inverse_of(&a, joint).map(|inv| inv.fixed_view::<4, 4>(0, 0).into_owned() * scale);
    free.retain(|&k| k != TOE_IN);
    let mut rotation_covariance = Matrix3::zeros();
    let mut sigma_aspect = 0.0;
    if let Some(cov) = &covariance {
        for &i in &free {
            for &j in &free {
                if i < 3 && j < 3 {
                    rotation_covariance[(i, j)] = cov[(i, j)];
                }
            }
        }
        if free.contains(&ASPECT) {
            sigma_aspect = cov[(ASPECT, ASPECT)].max(0.0).sqrt();
        }
    }
    let theta4 = current.theta.fixed_rows::<4>(0).into_owned();
    let frame = frame_of(stated, &theta4);
    HandEyeFit {
        estimate: HandEyeEstimate {
            frame,
            rotation_estimated: free.contains(&OMEGA),
            aspect_estimated: free.contains(&ASPECT),
            rotation_from_stated_rad: current.theta.fixed_rows::<3>(OMEGA).into_owned(),
            rotation_covariance,
            sigma_kv_over_ku: sigma_aspect,
        },
        free,
        covariance,
        dp_dtheta: dp_full.fixed_view::<7, 4>(0, 0).into_owned(),
        converged,
    }
}

/// The inverse of the joint normal matrix: of its (ω, kv/ku) block alone (the toe-in's an
/// identity block) unless the toe-in is fitted.
fn inverse_of(a: &SMatrix<f64, 5, 5>, joint: bool) -> Option<SMatrix<f64, 5, 5>> {
    if joint {
        return a.try_inverse();
    }
    let block = a.fixed_view::<4, 4>(0, 0).into_owned().try_inverse()?;
    let mut out = SMatrix::<f64, 5, 5>::identity();
    out.fixed_view_mut::<4, 4>(0, 0).copy_from(&block);
    Some(out)
}

/// The trial's window corrected as it is but with τ moved by [`TOE_STEP`], and with each
/// of the correction's centre coordinates and its focal length (p1..p5's place in it)
/// moved by [`CENTRE_STEP_PX`]: what the toe-in's column of the Jacobian, and the
/// correction's share of p's, are differenced from.
struct MovedWindows {
    toe: WindowData,
    centre: [WindowData; 5],
}

impl MovedWindows {
    fn of(
        raw: &WindowData,
        stated: &Matrix3<f64>,
        t: &Trial,
        lens_at: &dyn Fn(&Joint, &ParamVector) -> LensDistortion,
    ) -> Self {
        let lens = t.lens.unwrap_or_else(|| lens_at(&t.theta, &t.refined.p));
        let window = frame_of(stated, &t.theta.fixed_rows::<4>(0).into_owned()).window(raw);
        let toe = lens.with_toe([lens.toe_tan[0] + TOE_STEP, lens.toe_tan[1] - TOE_STEP]);
        let centre = std::array::from_fn(|k| {
            let mut moved = lens;
            if k < 4 {
                moved.centre_px[k] += CENTRE_STEP_PX;
            } else {
                moved.focal_px += CENTRE_STEP_PX;
            }
            moved.undistort_window(&window)
        });
        Self {
            toe: toe.undistort_window(&window),
            centre,
        }
    }
}

/// What [`variable_projection`] returns: A, g, ∂p̂/∂θ and the joint step's δp at δθ = 0.
type Projected = (SMatrix<f64, 5, 5>, Joint, SMatrix<f64, 7, 5>, SVector<f64, 7>);

/// The variable-projection normal equations of θ at a trial: A (5×5, held components an
/// identity block), the gradient g of F (zero on held components), ∂p̂/∂θ (7×5), and δp₀,
/// p's share of the joint Gauss–Newton step that does not follow θ's.
///
/// With the toe-in fitted (`moved`, see [`MovedWindows`]), the window's correction is
/// centred on p's principal points and focal length, so the residual depends on p1..p5
/// through it too: p's Jacobian is eq. (23)'s plus the correction's (J_c), the toe-in's
/// column of θ's is differenced, and the p gradient J_cᵀe the refinement (which holds the
/// centre) leaves enters g and δp₀: the joint Gauss–Newton step in (p, θ), reduced to θ.
fn variable_projection(
    t: &Trial,
    moved: Option<&MovedWindows>,
    free: &[usize],
    prior: Option<&ParameterPrior>,
    weight_px2: f64,
    mu: &Joint,
    sigma: &Joint,
) -> Result<Projected, Invalidity> {
    let data = &t.data;
    let p = &t.refined.p;
    let keys = super::stations::key_stations(data).ok_or(Invalidity::TooFewStations { stations: data.len() })?;
    let steps = data.steps(&keys);
    let mut h_p = SMatrix::<f64, 7, 7>::zeros();
    let mut c = SMatrix::<f64, 7, 5>::zeros();
    let mut d = SMatrix::<f64, 5, 5>::zeros();
    let mut g = Joint::zeros();
    let mut g_p = SVector::<f64, 7>::zeros();
    for &(a, b) in &steps {
        let (e, mut jp) = eq23_residual(data, a, b, p);
        let mut jt = SMatrix::<f64, 5, 5>::zeros();
        jt.fixed_view_mut::<5, 4>(0, 0)
            .copy_from(&eq23_theta_jacobian(data, a, b, p));
        if let Some(m) = moved {
            let (e_toe, _) = eq23_residual(&m.toe, a, b, p);
            jt.set_column(TOE_IN, &((e_toe - e) / TOE_STEP));
            let mut jc = SMatrix::<f64, 5, 7>::zeros();
            for (k, w) in m.centre.iter().enumerate() {
                let (e_k, _) = eq23_residual(w, a, b, p);
                jc.set_column(k, &((e_k - e) / CENTRE_STEP_PX));
            }
            jp += jc;
            g_p += jp.transpose() * e;
        }
        h_p += jp.transpose() * jp;
        c += jp.transpose() * jt;
        d += jt.transpose() * jt;
        g += jt.transpose() * e;
    }
    if let Some(pr) = prior.map(|pr| ModelFrame::of_window(data).prior(pr)) {
        for (k, w2) in pr.weights2(weight_px2.sqrt()).into_iter().enumerate() {
            h_p[(k, k)] += w2;
            g_p[k] += w2 * (p.0[k] - pr.mean[k]);
        }
    }
    let h_inv = h_p.try_inverse().ok_or_else(|| Invalidity::NoSolution {
        stage: "the hand-eye fit".into(),
    })?;
    let dp = -(h_inv * c);
    let mut a = d - c.transpose() * h_inv * c;
    let mut dp0 = SVector::<f64, 7>::zeros();
    if moved.is_some() {
        g -= c.transpose() * h_inv * g_p;
        dp0 = -(h_inv * g_p);
    }
    for k in 0..5 {
        if free.contains(&k) {
            let w = weight_px2 / sigma[k].powi(2);
            a[(k, k)] += w;
            g[k] += w * (t.theta[k] - mu[k]);
        }
    }
    // Held components: an identity block and no gradient, so that they do not move.
    for k in 0..5 {
        if !free.contains(&k) {
            for j in 0..5 {
                a[(k, j)] = 0.0;
                a[(j, k)] = 0.0;
            }
            a[(k, k)] = 1.0;
            g[k] = 0.0;
        }
    }
    let mut dp_free = dp;
    for k in 0..5 {
        if !free.contains(&k) {
            dp_free.set_column(k, &SVector::<f64, 7>::zeros());
        }
    }
    Ok((a, g, dp_free, dp0))
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, Rotation3, Vector3};

    use super::super::exploration::rotation_from_motions;
    use super::super::{
        CalibrationConfig, CalibrationEstimate, HandEyeMode, ParameterPrior, Station, WindowData, calibrate,
    };
    use super::*;
    use crate::model::MarkerPixels;
    use crate::rig::{Camera, StereoRig};
    use crate::sim::rng::SimRng;

    /// The paper's rig (section VI-B) and a second one with other intrinsics and baseline.
    fn rigs() -> [StereoRig; 2] {
        let cam = |ku: f64, kv: f64, u0: f64, v0: f64, yaw: f64| Camera {
            ku,
            kv,
            u0,
            v0,
            yaw_rad: yaw,
            k1: 0.0,
            k2: 0.0,
        };
        [
            StereoRig {
                left: cam(1000.0, 1000.0, 322.0, 238.0, 0.0),
                right: cam(1000.0, 1000.0, 317.0, 243.0, 0.0),
                baseline_mm: 150.0,
            },
            StereoRig {
                left: cam(820.0, 818.0, 331.0, 228.0, 0.0),
                right: cam(820.0, 818.0, 309.0, 251.0, 0.0),
                baseline_mm: 120.0,
            },
        ]
    }

    /// Eq. (39)'s rotation.
    fn eq39() -> Matrix3<f64> {
        Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0)
    }

    /// An approach from the rig's (−150, 120, 1000) towards the target's pre-grasp point,
    /// zig-zagging ±40 mm sideways as the image-based start does: rig-frame positions of Q.
    fn approach(target: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let goal = target + Vector3::new(0.0, -110.0, 0.0);
        let mut q = Vector3::new(-150.0, 120.0, 1000.0);
        let mut out = vec![q];
        for k in 0..14 {
            let side = Vector3::new(1.0, 0.0, -0.3).normalize() * if k % 2 == 0 { 40.0 } else { -40.0 };
            q += (goal - q) * 0.35 + side * 0.5;
            out.push(q);
        }
        out
    }

    /// Stations of `path` (rig frame, the true rig and rotation `truth`), read by a robot
    /// whose readings the calibration turns with `stated`, with pixel noise `noise`.
    fn stations(
        rig: &StereoRig,
        truth: &Matrix3<f64>,
        stated: &Matrix3<f64>,
        path: &[Vector3<f64>],
        target: &Vector3<f64>,
        noise: f64,
        seed: u64,
    ) -> Vec<Station> {
        let mut rng = SimRng::new(seed);
        path.iter()
            .map(|q| {
                let mut o = MarkerPixels {
                    target: rig.project(target).expect("target in view"),
                    end_effector: rig.project(q).expect("mark in view"),
                };
                for sp in [&mut o.target, &mut o.end_effector] {
                    for px in [&mut sp.left, &mut sp.right] {
                        px.u += rng.gaussian(noise);
                        px.v += rng.gaussian(noise);
                    }
                }
                Station::new(truth.transpose() * q, stated, &o)
            })
            .collect()
    }

    fn prior() -> Option<ParameterPrior> {
        ParameterPrior::from_config(&CalibrationConfig::default(), 640, 480)
    }

    /// The angle of a rotation matrix, degrees.
    fn angle_deg(r: &Matrix3<f64>) -> f64 {
        Rotation3::from_matrix_unchecked(*r).angle().to_degrees()
    }

    #[test]
    fn theta_derivatives_of_eq23_match_finite_differences() {
        let rig = rigs()[0];
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let path = approach(&target);
        let st = stations(&rig, &eq39(), &eq39(), &path, &target, 0.0, 0);
        let frame = ModelFrame {
            rig_from_robot: eq39(),
            kv_over_ku: 1.07,
        };
        let data = frame.window(&WindowData::from_stations(&st));
        let p = rig.p_vector(1500.0);
        for (a, b) in [(0, 1), (2, 7), (5, 3)] {
            let jac = eq23_theta_jacobian(&data, a, b, &p);
            for k in 0..4 {
                let h = if k < 3 { 1e-6 } else { 1e-7 };
                let at = |delta: f64| {
                    let mut theta = SVector::<f64, 4>::new(0.0, 0.0, 0.0, frame.kv_over_ku);
                    theta[k] += delta;
                    let moved = frame_of(&eq39(), &theta).window(&data);
                    eq23_residual(&moved, a, b, &p).0
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                for row in 0..5 {
                    let scale = fd[row].abs().max(1.0);
                    assert!(
                        (jac[(row, k)] - fd[row]).abs() <= 1e-4 * scale,
                        "step ({a},{b}) row {row} col {k}: {} vs {}",
                        jac[(row, k)],
                        fd[row]
                    );
                }
            }
        }
    }

    /// The robot-frame r_pq error at the last station of `path`, mm, with the rotation
    /// held as stated or estimated, noise `noise` px drawn from `seed`, and the rotation's
    /// error, degrees.
    fn approach_errors(
        rig: &StereoRig,
        truth: &Matrix3<f64>,
        mode: HandEyeMode,
        path: &[Vector3<f64>],
        noise: f64,
        seed: u64,
    ) -> (bool, f64, f64) {
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let st = stations(rig, truth, &eq39(), path, &target, noise, seed);
        let cfg = CalibrationConfig {
            hand_eye: mode,
            ..CalibrationConfig::default()
        };
        let est = calibrate(&st, &cfg, prior().as_ref());
        let Some(p) = est.p else {
            return (false, f64::INFINITY, f64::INFINITY);
        };
        let frame = est.frame();
        let data = frame.window(&WindowData::from_stations(&st));
        let last = data.len() - 1;
        let r_rig = crate::model::estimate_r_pq_rig_mm(&p, &data.obs[last]).expect("r_pq");
        let r_robot = frame.rig_from_robot.transpose() * r_rig;
        let r_true = truth.transpose() * (target - path[last]);
        let rotation_error = angle_deg(&(frame.rig_from_robot * truth.transpose()));
        (est.is_valid(), (r_robot - r_true).norm(), rotation_error)
    }

    /// [`approach`] with every other pair of sideways steps vertical (along the rig's Y):
    /// the image-based start's excitation while the rotation or kv/ku is estimated.
    fn approach_with_vertical_steps(target: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let goal = target + Vector3::new(0.0, -110.0, 0.0);
        let mut q = Vector3::new(-150.0, 120.0, 1000.0);
        let mut out = vec![q];
        for k in 0..14 {
            let dir = if (k / 2) % 2 == 1 {
                Vector3::y()
            } else {
                Vector3::new(1.0, 0.0, -0.3).normalize()
            };
            q += (goal - q) * 0.35 + dir * if k % 2 == 0 { 20.0 } else { -20.0 };
            out.push(q);
        }
        out
    }

    /// Rigs of non-square pixels (`pal`'s 54:59 and kv/ku = 1.04) and square ones, the
    /// paper's principal points, with their kv/ku.
    fn aspect_rigs() -> [(StereoRig, f64); 3] {
        [(1000.0, 1000.0), (1000.0 * 54.0 / 59.0, 1000.0), (1000.0, 1040.0)].map(|(ku, kv)| {
            let cam = |u0: f64, v0: f64| Camera {
                ku,
                kv,
                u0,
                v0,
                yaw_rad: 0.0,
                k1: 0.0,
                k2: 0.0,
            };
            let rig = StereoRig {
                left: cam(322.0, 238.0),
                right: cam(317.0, 243.0),
                baseline_mm: 150.0,
            };
            (rig, kv / ku)
        })
    }

    /// The calibration of `path` with kv/ku estimated and the rotation `rotation` (the
    /// true one stated), judged on the goal r* = (0, 110, 0) mm.
    fn joint_estimate(
        rig: &StereoRig,
        path: &[Vector3<f64>],
        target: &Vector3<f64>,
        noise: f64,
        rotation: HandEyeMode,
    ) -> CalibrationEstimate {
        let st = stations(rig, &eq39(), &eq39(), path, target, noise, 1);
        let cfg = CalibrationConfig {
            hand_eye: rotation,
            estimate_kv_over_ku: crate::calibration::KvOverKuEstimation::Estimate,
            ..CalibrationConfig::default()
        };
        let mut est = calibrate(&st, &cfg, prior().as_ref());
        est.judge_hand_eye(&cfg, &Vector3::new(0.0, 110.0, 0.0));
        est
    }

    #[test]
    fn kv_over_ku_is_judged_uncertain_where_the_motion_cannot_tell_it() {
        // kv/ku scales v, so only Q's vertical motion in the rig tells it (its height Y
        // is known only up to the unknown translation, so its v through depth does not).
        // - No vertical motion at all (an approach level with the goal), kv/ku alone
        //   estimated: its σ is the prior's (0.1), ≈ 11 mm on r*'s 110 mm along Y. Before
        //   σ of kv/ku counted, such an estimate was valid (kv/ku found 1.37 on square
        //   pixels, at 0.1 px).
        // - Vertical motion proportional to depth (an approach that zig-zags only
        //   sideways), kv/ku and the rotation estimated: scaling v and turning the motions
        //   about the rig's X axis explain it equally (the rotation's σ alone made these
        //   uncertain before too, ≈ 4 mm on r*; with kv/ku's, 12–23 mm).
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let level: Vec<Vector3<f64>> = approach(&target)
            .iter()
            .map(|q| Vector3::new(q.x, -80.0, q.z))
            .collect();
        let sideways = approach(&target);
        for (rig, aspect) in aspect_rigs() {
            for (path, rotation) in [(&level, HandEyeMode::Fixed), (&sideways, HandEyeMode::Estimate)] {
                let est = joint_estimate(&rig, path, &target, 0.1, rotation);
                assert!(
                    matches!(est.invalidity, Some(Invalidity::RotationUncertain { goal_sigma_mm, .. }) if goal_sigma_mm > 5.0),
                    "kv/ku {aspect:.4}, rotation {rotation:?}: {:?}, kv/ku found {:.4}",
                    est.invalidity,
                    est.frame().kv_over_ku
                );
            }
        }
    }

    #[test]
    fn with_vertical_steps_kv_over_ku_is_found_with_the_rotation() {
        // Vertical steps independent of depth separate kv/ku from the rotation about X.
        // Without noise both are exact; at 0.1 px kv/ku is within 3 σ of its prediction.
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let path = approach_with_vertical_steps(&target);
        for (rig, aspect) in aspect_rigs() {
            let exact = joint_estimate(&rig, &path, &target, 0.0, HandEyeMode::Estimate);
            let found = exact.frame().kv_over_ku;
            assert!(
                exact.is_valid() && (found - aspect).abs() < 1e-3,
                "{aspect:.4}: {found:.4}"
            );
            let noisy = joint_estimate(&rig, &path, &target, 0.1, HandEyeMode::Estimate);
            let (found, sigma) = (noisy.frame().kv_over_ku, noisy.hand_eye.sigma_kv_over_ku);
            assert!(
                sigma > 0.0 && (found - aspect).abs() <= 3.0 * sigma,
                "{aspect:.4}: {found:.4} ± {sigma:.4}"
            );
        }
    }

    fn turned(axis: Vector3<f64>, deg: f64) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()).into_inner() * eq39()
    }

    #[test]
    fn a_rotation_about_the_optical_axis_is_found_to_a_degree_on_both_rigs() {
        // About Z the rotation mixes the u and v motions, which no principal point can
        // explain: observable on any approach. At 0.1 px over 15 stations its σ is ≈ 0.5°
        // (the fit's own prediction, `sigma_direction_deg`), so 1° (the issue's bar) is 2σ.
        let path = approach(&Vector3::new(40.0, 30.0, 1500.0));
        for rig in rigs() {
            for deg in [6.0, -10.0] {
                let truth = turned(Vector3::z(), deg);
                for noise in [0.0, 0.1] {
                    let (valid, _, rot) = approach_errors(&rig, &truth, HandEyeMode::Estimate, &path, noise, 1);
                    assert!(valid && rot <= 1.0, "{deg}° about Z at {noise} px: {rot:.2}° off");
                }
            }
        }
    }

    #[test]
    fn estimating_the_rotation_keeps_robot_frame_r_pq_within_the_issues_bound_where_holding_it_does_not() {
        // Held, a rotation 6° off about X or Z puts ≈ 110 mm × sin 6° ≈ 11 mm into r_pq read
        // in the robot frame near the goal (r* = 110 mm along Y); estimated, on the path
        // the image-based start makes while the rotation is estimated (its vertical steps
        // too) at the rendered scenes' centroid noise (0.02 px), the error is what the
        // noise leaves: at most half the held one on every seed, and within the issue's
        // p95 of 5 mm in the median over seeds (one station's r_pq: its own depth noise,
        // ≈ Z²/(D'ku) · 0.03 px ≈ 0.5 mm, and the calibration's). About Y (the rig's
        // vertical axis) r* along Y does not turn: held or estimated it stays small.
        // (Earlier this test drew one seed at 0.1 px on a sideways-only path: there, over
        // 10 seeds, 10° about (1, 0, 1) came out 1.0–7.5 mm off before the rotation and
        // the lens were fitted in turn and 0.6–9.6 mm after; the rotation about X is not
        // observable on such a path, and one draw passed or failed by luck.)
        let path = approach_with_vertical_steps(&Vector3::new(40.0, 30.0, 1500.0));
        for rig in rigs() {
            for (axis, deg) in [
                (Vector3::x(), 6.0),
                (Vector3::y(), 6.0),
                (Vector3::z(), 6.0),
                (Vector3::new(1.0, 0.0, 1.0), 10.0),
                (Vector3::new(1.0, 1.0, 0.0), 10.0),
            ] {
                let truth = turned(axis, deg);
                let mut estimated_mm = Vec::new();
                for seed in 1..=5 {
                    let (valid, estimated, _) = approach_errors(&rig, &truth, HandEyeMode::Estimate, &path, 0.02, seed);
                    assert!(valid, "{deg}° about {axis:?}, seed {seed}: not valid");
                    if axis.x.abs() > 0.5 || axis.z.abs() > 0.5 {
                        let (_, held, _) = approach_errors(&rig, &truth, HandEyeMode::Fixed, &path, 0.02, seed);
                        assert!(held >= 10.0, "held {deg}° about {axis:?}: only {held:.2} mm");
                        assert!(
                            estimated <= 0.5 * held,
                            "{deg}° about {axis:?}, seed {seed}: {estimated:.2} mm against {held:.2} held"
                        );
                    }
                    estimated_mm.push(estimated);
                }
                let median = crate::stats::median(&estimated_mm);
                assert!(
                    median <= 5.0,
                    "{deg}° about {axis:?}: median {median:.2} mm ({estimated_mm:.2?})"
                );
            }
        }
    }

    #[test]
    fn a_toed_in_rig_is_not_taken_for_a_turned_one() {
        // Eq. (12) is first order in the cameras' yaws; the second-order term a toed-in
        // rig leaves is what the lens model's toe-in takes up. Fitted on the window as
        // measured, the rotation took it up instead, with the principal points: the
        // rendered `second-rig` (toed in ±20 mrad), its rotation stated right, came out
        // 6.8° turned about the rig's X and Y at 4 times the centroids' residual. Fitted
        // in turn with the lens, the rotation crept along the valley of the toe-in and
        // the turn (0.17° here, 1.9° on the rendered `rough-hand-eye-x`); the toe-in is
        // now fitted jointly with the rotation. Without noise, on the image-based start's
        // path (its vertical steps too), both rigs, toed in 10 and 20 mrad, the rotation
        // stated right or 6° off about the rig's X or Y: within 0.25° (0.16° at most;
        // what is left is the priors' pull along that valley at the noise floor).
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let path = approach_with_vertical_steps(&target);
        for base in rigs() {
            for toe in [0.010, 0.020] {
                let mut rig = base;
                rig.left.yaw_rad = toe;
                rig.right.yaw_rad = -toe;
                for truth in [eq39(), turned(Vector3::x(), 6.0), turned(Vector3::y(), 6.0)] {
                    let st = stations(&rig, &truth, &eq39(), &path, &target, 0.0, 1);
                    let cfg = CalibrationConfig {
                        hand_eye: HandEyeMode::Estimate,
                        ..CalibrationConfig::default()
                    };
                    let est = calibrate(&st, &cfg, prior().as_ref());
                    let err = angle_deg(&(est.frame().rig_from_robot * truth.transpose()));
                    assert!(
                        est.p.is_some() && err <= 0.25,
                        "toe {toe}, truth {:.1}° from stated: {err:.2}° off ({:?})",
                        angle_deg(&(truth * eq39().transpose())),
                        est.invalidity
                    );
                }
            }
        }
    }

    #[test]
    fn three_exploratory_moves_give_the_rotation_to_a_few_degrees() {
        // The closed form reads each move's direction through the nominal model (the image
        // centre, f = 1000 px, a disparity without offset): a principal point d px off the
        // centre tilts a move of depth Δz by ≈ d/f (2.5 px here: 0.15°); the cameras' u0
        // differing by 5 px adds 5 px to a disparity of ≈ 150 px, which scales depth
        // against the lateral axes by ≈ 3 % and turns a diagonal move by up to ≈ 1.7°; 0.1 px
        // of noise on a 30 px move adds ≈ 0.3°. So 3°, which the refinement's prior (20°
        // for a found rotation) then covers many times.
        let rig = rigs()[0];
        let target = Vector3::new(40.0, 30.0, 1500.0);
        for truth in [eq39(), turned(Vector3::new(1.0, 2.0, 0.5), 8.0)] {
            let start = Vector3::new(-150.0, 120.0, 1000.0);
            let mut path = vec![start];
            for axis in 0..3 {
                let mut m = Vector3::zeros();
                m[axis] = 30.0;
                path.push(path[axis] + truth * m);
            }
            let st = stations(&rig, &truth, &Matrix3::identity(), &path, &target, 0.1, 3);
            let r = rotation_from_motions(&st, (319.5, 239.5), 1000.0).expect("three moves");
            let err = angle_deg(&(r * truth.transpose()));
            assert!(err <= 3.0, "{err:.2}°");
            assert_eq!(rotation_from_motions(&st[..3], (319.5, 239.5), 1000.0), Err(2));
        }
    }
}
