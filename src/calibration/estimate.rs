//! The estimate over one window: the four stages in order (closed form, disparity fit,
//! linear p1..p5, refinement of eq. 38) on the undistorted centroids, with the lens
//! distortion k1 profiled over them (`distortion`), each failure reported as an
//! [`Invalidity`].

use nalgebra::SVector;

use super::closed_form::{closed_form_p6_p7, fit_disparity_model, linear_p1_p5};
use super::config::{CalibrationConfig, HandEyeMode, ParameterPrior};
use super::distortion::DistortionEstimate;
use super::hand_eye::{
    HandEyeEstimate, HandEyeFit, HandEyeStart, ModelFrame, fit_hand_eye, free_components, theta_prior_term,
};
use super::nuisance::{K1, Profile, ProfileFit, TOE};
use super::refine::{RefineRun, Refined, refine_eq38_from};
use super::stations::{Station, WindowData, depth_span_mm, key_stations};
use super::validity::{CalibrationEstimate, Invalidity};
use crate::model::ParamVector;

/// Self-calibrates from a window of stations (the whole of section IV plus eq. 38).
///
/// ```
/// use nalgebra::{Matrix3, Vector3};
/// use stereoservo::calibration::{CalibrationConfig, ParameterPrior, Station, calibrate};
/// use stereoservo::model::MarkerPixels;
/// use stereoservo::rig::StereoRig;
///
/// // Exact projections of a still target and of the end-effector at five positions.
/// let rig = StereoRig::paper_nominal();
/// let target = Vector3::new(40.0, 30.0, 1500.0);
/// let positions = [
///     Vector3::new(-150.0, 120.0, 900.0),
///     Vector3::new(-120.0, 100.0, 1000.0),
///     Vector3::new(-100.0, 90.0, 1090.0),
///     Vector3::new(-75.0, 75.0, 1170.0),
///     Vector3::new(-65.0, 70.0, 1230.0),
/// ];
/// let stations: Vec<Station> = positions
///     .iter()
///     .map(|q| {
///         let obs = MarkerPixels {
///             target: rig.project(&target).unwrap(),
///             end_effector: rig.project(q).unwrap(),
///         };
///         Station::new(*q, &Matrix3::identity(), &obs)
///     })
///     .collect();
/// let cfg = CalibrationConfig::default();
/// let prior = ParameterPrior::from_config(&cfg, 640, 480);
/// let est = calibrate(&stations, &cfg, prior.as_ref());
/// assert!(est.is_valid(), "{:?}", est.invalidity);
/// let (p, truth) = (est.p.unwrap(), rig.p_vector(1500.0));
/// for k in 0..7 {
///     assert!((p.0[k] - truth.0[k]).abs() <= 1e-6 * truth.0[k].abs());
/// }
/// ```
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
    let span = depth_span_mm(&data.q_rig_mm);
    match fit_in_frame(data, cfg, prior, span) {
        Ok((fit, hand_eye)) => {
            let mut est = CalibrationEstimate::from_refined(&fit.data, &fit.refined, cfg, span);
            est.hand_eye = hand_eye;
            est.judge_distortion(fit.distortion, &cfg.distortion);
            est.judge_hand_eye(cfg, &nalgebra::Vector3::zeros());
            est
        }
        Err(invalidity) => {
            let mut est = CalibrationEstimate::invalid(invalidity, n, span);
            est.hand_eye = HandEyeEstimate::held(ModelFrame::of_window(data));
            est
        }
    }
}

/// [`fit_with_distortion`] in the frame of the hand-eye rotation and kv/ku (`hand_eye`):
/// those profiled out first, on the window as measured, then the lens distortion on the
/// window in the frame found; p's covariance also carries their uncertainty
/// (∂p/∂θ Σ_θ ∂p/∂θᵀ). With both held, the window's own frame.
fn fit_in_frame(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
) -> Result<(DistortedFit, HandEyeEstimate), Invalidity> {
    let free = free_components(cfg);
    if free.is_empty() {
        let frame = stated_frame(data, cfg);
        let fit = fit_lens_in(&frame, data, cfg, prior, span)?;
        return Ok((fit, HandEyeEstimate::held(frame)));
    }
    let lean = |d: &WindowData, pr: Option<&ParameterPrior>, warm: Option<&ParamVector>| {
        let run = RefineRun {
            warm: warm.copied(),
            lean: true,
        };
        refine_window(d, cfg, pr, span, run)
    };
    let first = lean(data, prior, None)?;
    let weight_px2 = (first.rss_px2 / first.rows.max(1) as f64).max(cfg.min_noise_px.powi(2));
    let independence = (4.0 * (data.len() + 1) as f64 / first.rows.max(1) as f64).min(1.0);
    // One round: θ on the window corrected by `from`'s lens, then the lens in the frame
    // found; its objective is the fit's RSS with θ's prior term.
    let round = |from: HandEyeStart| -> Result<Candidate, Invalidity> {
        let he = fit_hand_eye(data, cfg, prior, &lean, weight_px2, independence, from)?;
        let fit = fit_lens_in(&he.estimate.frame, data, cfg, prior, span)?;
        // On the χ² scale of the lens's model choice, with its penalty for each kept
        // component: a start whose lens keeps a toe-in or k1 fits better by that alone.
        let objective = independence * (fit.refined.rss_px2 + theta_prior_term(cfg, &he.theta(), weight_px2))
            / weight_px2
            + fit.distortion.kept_penalty(&cfg.distortion);
        Ok(Candidate { he, fit, objective })
    };
    let Candidate { he, mut fit, .. } = if cfg.hand_eye == HandEyeMode::Estimate {
        fit_rotation_and_lens(data, cfg, prior, span, &round)?
    } else {
        round(HandEyeStart::stated(cfg))?
    };
    if let Some(cov) = &he.covariance {
        for &i in &he.free {
            for &j in &he.free {
                let (di, dj) = (he.dp_dtheta.column(i), he.dp_dtheta.column(j));
                fit.refined.covariance += di * dj.transpose() * cov[(i, j)];
            }
        }
    }
    Ok((fit, he.estimate))
}

/// A fit of θ (the hand-eye rotation, kv/ku) and of the lens in the frame found, with
/// its objective.
struct Candidate {
    he: HandEyeFit,
    fit: DistortedFit,
    objective: f64,
}

/// Most rounds of θ and the lens in turn ([`fit_rotation_and_lens`]).
const LENS_ROUNDS: usize = 3;

/// A round that moves θ less than this (rad, or kv/ku) ends them.
const SETTLED_THETA: f64 = 1e-4;

/// The hand-eye rotation and the lens (with the rig's toe-in) fitted in turn by `round`,
/// each round from the θ and lens of the one before, until θ settles (or θ converged
/// and the lens found is the one the round corrected by); from two starts (one, where
/// the stated frame sees no lens), the candidate of least objective kept. Eq. (12) is
/// first order in the cameras' yaws: the second-order term of a toed-in rig, left in the
/// window the rotation is fitted on, is taken up by a turned rig and shifted principal
/// points (the rendered `second-rig`, toed in ±20 mrad, its rotation stated right, came
/// out 6.8° turned, at 4 times the centroids' residual), and the toe-in found in a wrong
/// frame is wrong. So one start is
/// the window as measured (right where the stated rotation is far off: the lens the
/// stated frame sees then takes up part of the turn), the other the lens the stated
/// frame sees (right where the stated rotation is near).
fn fit_rotation_and_lens(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
    round: &dyn Fn(HandEyeStart) -> Result<Candidate, Invalidity>,
) -> Result<Candidate, Invalidity> {
    let settle = |mut from: HandEyeStart| -> Result<Candidate, Invalidity> {
        let mut rounds = 1;
        loop {
            let c = round(from)?;
            // A round that converged to a lens that is the one it corrected by would be
            // followed by the same fit from its own θ: settled too.
            let same_lens = c.he.converged && from.corrects_as(&c.fit.distortion.distortion);
            if rounds == LENS_ROUNDS || same_lens || (c.he.theta() - from.theta).amax() < SETTLED_THETA {
                return Ok(c);
            }
            rounds += 1;
            from = HandEyeStart {
                theta: c.he.theta(),
                lens: Some(c.fit.distortion.distortion),
            };
        }
    };
    let measured = HandEyeStart::stated(cfg);
    let from_measured = settle(measured);
    // Where the stated frame sees no lens, the second start is the first.
    let from_held = match fit_lens_in(&stated_frame(data, cfg), data, cfg, prior, span) {
        Ok(fit) if measured.corrects_as(&fit.distortion.distortion) => None,
        Ok(fit) => Some(settle(HandEyeStart {
            lens: Some(fit.distortion.distortion),
            ..measured
        })),
        Err(e) => Some(Err(e)),
    };
    match (from_measured, from_held) {
        (Ok(a), Some(Ok(b))) => Ok(if a.objective <= b.objective { a } else { b }),
        (Ok(c), _) | (Err(_), Some(Ok(c))) => Ok(c),
        (Err(e), _) => Err(e),
    }
}

/// The stated rotation at the configured kv/ku: the frame of a held estimate, and where
/// an estimated one starts.
fn stated_frame(data: &WindowData, cfg: &CalibrationConfig) -> ModelFrame {
    ModelFrame {
        kv_over_ku: cfg.kv_over_ku,
        ..ModelFrame::of_window(data)
    }
}

/// [`fit_with_distortion`] on the measured window `data` read in `frame` (its rotation and
/// kv/ku), with the prior in that frame's pixels.
fn fit_lens_in(
    frame: &ModelFrame,
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
) -> Result<DistortedFit, Invalidity> {
    fit_with_distortion(&frame.window(data), cfg, prior.map(|pr| frame.prior(pr)).as_ref(), span)
}

/// A fit of p on the window undistorted by one distortion.
struct DistortedFit {
    /// The refined p.
    refined: Refined,
    /// The window's data undistorted.
    data: WindowData,
    /// The distortion and how it was found.
    distortion: DistortionEstimate,
}

/// Eq. (38) with the nuisance parameters θ = (k1, t1, t2) profiled out (`nuisance`): p
/// fitted on the centroids corrected by θ. First the toe-in tangents alone (k1 at its
/// nominal value), kept when their likelihood-ratio statistic against a parallel rig
/// passes `toe_min_chi2`; then k1 jointly with the kept toe-in, kept when its statistic
/// against the fit that already has the toe-in passes `min_chi2`, so that k1 is only
/// what distortion explains and toe-in does not. The covariance of p then also carries
/// the uncertainty of the kept components (∂p/∂θ Σ_θ ∂p/∂θᵀ).
fn fit_with_distortion(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
) -> Result<DistortedFit, Invalidity> {
    let dc = &cfg.distortion;
    // The profile's fits are lean (no covariance); the chosen one is refitted in full.
    let refine = |d: &WindowData, warm: Option<&ParamVector>| {
        let run = RefineRun {
            warm: warm.copied(),
            lean: true,
        };
        refine_window(d, cfg, prior, span, run)
    };
    let raw = refine(data, None)?;
    let weight_px2 = (raw.rss_px2 / raw.rows.max(1) as f64).max(cfg.min_noise_px.powi(2));
    let profile = Profile {
        data,
        refine: &refine,
        prior_mean: [dc.nominal_k1, 0.0],
        prior_sigma: [dc.k1_prior_sigma, dc.toe_prior_sigma],
        weight_px2,
        range: [dc.k1_range, dc.toe_range],
        k2: dc.nominal_k2,
    };
    let base = profile.fit([dc.nominal_k1, 0.0], &raw.p, &[])?;
    let enough = data.len() >= dc.min_stations;
    // The rows of eq. (23) over overlapping steps share stations: the window holds 4
    // measured coordinates per station (and the target's 4), fewer than its rows, so the
    // plain statistics overstate the evidence by rows / measurements.
    let independence = (4.0 * (data.len() + 1) as f64 / base.refined.rows.max(1) as f64).min(1.0);
    // The window's own scatter of eq. (23), and the noise: that scatter, floored.
    let scatter2 = |f: &ProfileFit| f.refined.rss_px2 / f.refined.rows.max(1) as f64;
    let noise2 = |f: &ProfileFit| scatter2(f).max(cfg.min_noise_px.powi(2));
    // The candidate models: none, toe-in, k1, both (each when enabled and its fit works).
    let toe = (enough && dc.estimate_toe)
        .then(|| profile.minimise(&base, &[TOE]))
        .flatten();
    let k1 = (enough && dc.estimate_k1)
        .then(|| profile.minimise(&base, &[K1]))
        .flatten();
    let both = match (&toe, &k1) {
        (Some(t), Some(k)) => {
            let start = if t.objective <= k.objective { t } else { k };
            profile.minimise(start, &[K1, TOE])
        }
        _ => None,
    };
    // Penalised likelihood on the common scale of the fullest model's noise: each kept
    // component must lower F by its threshold (for nested pairs, the likelihood-ratio
    // test of that component), and of two models that explain the data alike the one
    // that explains more wins — so k1 is kept only where distortion explains what
    // toe-in does not, and toe-in where it explains what k1 does not.
    let fullest = both.as_ref().or(k1.as_ref()).or(toe.as_ref()).unwrap_or(&base);
    let scale = independence / noise2(fullest);
    let score = |f: &ProfileFit| {
        let penalty = |k: usize| if k == K1 { dc.min_chi2 } else { dc.toe_min_chi2 };
        scale * f.objective + f.free.iter().map(|&k| penalty(k)).sum::<f64>()
    };
    let toe_chi2 = toe.as_ref().map_or(0.0, |t| scale * (base.objective - t.objective));
    let against = if toe.as_ref().is_some_and(|t| score(t) < score(&base)) {
        &toe
    } else {
        &None
    };
    let reference = against.as_ref().unwrap_or(&base);
    let with_k1 = if toe.is_some() && against.is_some() { &both } else { &k1 };
    let k1_chi2 = with_k1
        .as_ref()
        .map_or(0.0, |f| scale * (reference.objective - f.objective));
    // σ(k1) at the floored noise (reported) and at the window's own scatter (judged by
    // `max_sigma_k1`; see `DistortionEstimate::sigma_k1_at_scatter`).
    let sigma_at = |f: &ProfileFit, n2: f64| marginal_sigma(f, K1, n2 / independence).unwrap_or(f64::INFINITY);
    let (sigma_k1, sigma_k1_at_scatter) = match with_k1.as_ref().or(k1.as_ref()) {
        Some(f) => (sigma_at(f, noise2(f)), sigma_at(f, scatter2(f))),
        None if enough && dc.estimate_k1 => (f64::INFINITY, f64::INFINITY),
        None => (0.0, 0.0),
    };
    // A model is a candidate only when each of its components is also significant by
    // its own σ (Wald, |θ_k − μ_k|/σ_k at least √penalty): where the window's noise makes
    // the profile far from quadratic (1 px, one approach) the likelihood ratio alone
    // passes a component the data cannot pin down several times in a hundred.
    let significant = |f: &ProfileFit| {
        f.free.iter().all(|&k| {
            let penalty = if k == K1 { dc.min_chi2 } else { dc.toe_min_chi2 };
            let mean = if k == K1 { dc.nominal_k1 } else { 0.0 };
            marginal_sigma(f, k, noise2(f) / independence)
                .is_some_and(|s| (f.theta[k] - mean).abs() >= penalty.sqrt() * s)
        })
    };
    let chosen = [Some(base.clone()), toe.clone(), k1.clone(), both.clone()]
        .into_iter()
        .flatten()
        .filter(|f| f.free.is_empty() || significant(f))
        .min_by(|a, b| score(a).total_cmp(&score(b)))
        .unwrap_or_else(|| base.clone());
    let toe_kept = chosen.free.contains(&TOE);
    let k1_kept = chosen.free.contains(&K1);
    let refined = refit_in_full(&chosen, noise2(&chosen) / independence, cfg, prior, span)?;
    let distortion = if chosen.free.is_empty() {
        chosen.distortion
    } else {
        chosen.distortion.renormalised(refined.p.p5())
    };
    Ok(DistortedFit {
        distortion: DistortionEstimate {
            distortion,
            sigma_k1,
            sigma_k1_at_scatter,
            chi2: k1_chi2,
            estimated: k1_kept,
            toe_chi2,
            toe_estimated: toe_kept,
        },
        refined,
        data: chosen.data,
    })
}

/// The chosen fit of the profile refitted in full (its trial fits are lean), with the
/// uncertainty of its free components of θ added to p's covariance (∂p/∂θ Σ_θ ∂p/∂θᵀ,
/// Σ_θ its normal matrix's inverse times `theta_scale`).
fn refit_in_full(
    chosen: &ProfileFit,
    theta_scale: f64,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
) -> Result<Refined, Invalidity> {
    let full = RefineRun {
        warm: Some(chosen.refined.p),
        lean: false,
    };
    let mut refined = refine_window(&chosen.data, cfg, prior, span, full)?;
    if let Some(inverse) = &chosen.normal_inverse {
        let cov_theta = inverse * theta_scale;
        for (i, di) in chosen.dp_dtheta.iter().enumerate() {
            for (j, dj) in chosen.dp_dtheta.iter().enumerate() {
                let (di, dj) = (SVector::<f64, 7>::from(*di), SVector::<f64, 7>::from(*dj));
                refined.covariance += di * dj.transpose() * cov_theta[(i, j)];
            }
        }
    }
    Ok(refined)
}

/// The marginal standard deviation of θ_k of a minimised profile, its normal matrix's
/// inverse scaled by `scale` (σ² over the independence correction).
fn marginal_sigma(fit: &ProfileFit, k: usize, scale: f64) -> Option<f64> {
    let col = fit.free.iter().position(|&f| f == k)?;
    let var = fit.normal_inverse.as_ref()?[(col, col)] * scale;
    (var >= 0.0).then(|| var.sqrt())
}

/// The stage that failed, as an [`Invalidity::NoSolution`].
fn no_solution(stage: &str) -> Invalidity {
    Invalidity::NoSolution { stage: stage.into() }
}

/// The four stages over a window whose end-effector spans `span` mm in depth, the
/// refinement run as `run` says (see [`RefineRun`]).
fn refine_window(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
    run: RefineRun,
) -> Result<Refined, Invalidity> {
    let n = data.len();
    if n < 3 {
        return Err(Invalidity::TooFewStations { stations: n });
    }
    if span < cfg.min_depth_span_mm {
        return Err(Invalidity::NoDepthMotion { span_mm: span });
    }
    let keys = key_stations(data).ok_or(Invalidity::TooFewStations { stations: n })?;
    // Stage 1: closed form on the key stations, ordered as i−2 (nearest), i−1 (middle), i (farthest).
    let [k2, k1, k0] = keys;
    let dz1 = data.delta_r(k2, k1).z;
    let dz0 = data.delta_r(k1, k0).z;
    let (p6c, p7c) = closed_form_p6_p7([data.dx(k2), data.dx(k1), data.dx(k0)], [dz1, dz0])
        .ok_or_else(|| no_solution("the closed form of eqs. (25)-(27)"))?;
    // Stage 2: eq. (24) over all stations.
    let fit = fit_disparity_model(data, p6c, p7c, 30).ok_or_else(|| no_solution("the disparity fit of eq. (24)"))?;
    // Stage 3: eqs. (28)-(29).
    let steps = data.steps(&keys);
    let p15 = linear_p1_p5(data, &steps, fit.p6, fit.p7, prior.map(|pr| (pr, fit.rms_px.max(1e-6))))
        .ok_or_else(|| no_solution("the least squares of eq. (29)"))?;
    let start = ParamVector([p15[0], p15[1], p15[2], p15[3], p15[4], fit.p6, fit.p7]);
    // Stage 4: eq. (38).
    refine_eq38_from(data, &steps, start, run, cfg.refine_iterations, cfg.min_noise_px, prior)
        .ok_or_else(|| no_solution("the refinement of eq. (38)"))
}
