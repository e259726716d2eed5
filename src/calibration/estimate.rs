//! The estimate over one window: the four stages in order (closed form, disparity fit,
//! linear p1..p5, refinement of eq. 38) on the undistorted centroids, with the lens
//! distortion k1 profiled over them (`distortion`), each failure reported as an
//! [`Invalidity`].

use super::closed_form::{closed_form_p6_p7, fit_disparity_model, linear_p1_p5};
use super::config::{CalibrationConfig, ParameterPrior};
use super::distortion::{DistortionEstimate, LensDistortion, parabola_minimum};
use super::refine::{Refined, refine_eq38};
use super::stations::{Station, WindowData, key_stations};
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
    let (zmin, zmax) = data
        .q_rig_mm
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
            (lo.min(q.z), hi.max(q.z))
        });
    let span = if n > 0 { zmax - zmin } else { 0.0 };
    match fit_with_distortion(data, cfg, prior, span) {
        Ok(fit) => {
            let mut est = CalibrationEstimate::from_refined(&fit.data, &fit.refined, cfg, span);
            est.judge_distortion(fit.distortion, &cfg.distortion);
            est
        }
        Err(invalidity) => CalibrationEstimate::invalid(invalidity, n, span),
    }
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

/// Step of k1 between the three fits of a parabola of the profile.
const PROFILE_STEP_K1: f64 = 0.02;

/// Eq. (38) with the lens distortion: p fitted on the centroids undistorted by `k1`,
/// and k1 at the minimum of the profile F(k1) = RSS(p̂(k1)) + σ² ((k1 − k1_nominal)/σ_k1)²
/// (see `distortion`): two Newton steps, each on a parabola through three fits, the
/// second about the principal points the first one found. The k1 found is kept when its
/// likelihood-ratio statistic against the nominal k1 passes the configured χ² threshold;
/// then the covariance of p also carries the uncertainty of k1 (∂p/∂k1 σ²(k1) ∂p/∂k1ᵀ).
fn fit_with_distortion(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
) -> Result<DistortedFit, Invalidity> {
    let dc = &cfg.distortion;
    let fit_at = |d: &LensDistortion| -> Result<(Refined, WindowData), Invalidity> {
        let undistorted = d.undistort_window(data);
        Ok((refine_window(&undistorted, cfg, prior, span)?, undistorted))
    };
    let raw = refine_window(data, cfg, prior, span)?;
    let nominal = LensDistortion::about(&raw.p, dc.nominal_k1, dc.nominal_k2);
    let (base, base_data) = if nominal.is_none() {
        (raw, data.clone())
    } else {
        fit_at(&nominal)?
    };
    let kept_nominal = |refined: Refined, data: WindowData, sigma_k1: f64, chi2: f64| DistortedFit {
        refined,
        data,
        distortion: DistortionEstimate {
            distortion: nominal,
            sigma_k1,
            chi2,
            estimated: false,
        },
    };
    if !dc.estimate_k1 || data.len() < dc.min_stations {
        return Ok(kept_nominal(base, base_data, 0.0, 0.0));
    }
    let weight = (base.rss_px2 / base.rows.max(1) as f64).max(cfg.min_noise_px.powi(2));
    let prior_k1 = |k: f64| {
        if dc.k1_prior_sigma > 0.0 {
            weight * ((k - dc.nominal_k1) / dc.k1_prior_sigma).powi(2)
        } else {
            0.0
        }
    };
    let objective = |r: &Refined, k: f64| r.rss_px2 + prior_k1(k);
    let h = PROFILE_STEP_K1;
    // One Newton step of the profile about k, with the centre and focal length of `about`.
    let newton = |about: &ParamVector, k: f64, at_k: Option<&Refined>| -> Option<(f64, f64, [ParamVector; 2])> {
        let fit = |kk: f64| fit_at(&LensDistortion::about(about, kk, dc.nominal_k2)).ok();
        let f0 = match at_k {
            Some(r) => objective(r, k),
            None => objective(&fit(k)?.0, k),
        };
        let (minus, plus) = (fit(k - h)?.0, fit(k + h)?.0);
        let (k_new, curvature) = parabola_minimum(k, h, objective(&minus, k - h), f0, objective(&plus, k + h))?;
        Some((
            k_new.clamp(dc.k1_range[0], dc.k1_range[1]),
            curvature,
            [minus.p, plus.p],
        ))
    };
    let Some((k_first, _, _)) = newton(&base.p, dc.nominal_k1, Some(&base)) else {
        return Ok(kept_nominal(base, base_data, f64::INFINITY, 0.0));
    };
    let Ok((first, _)) = fit_at(&LensDistortion::about(&base.p, k_first, dc.nominal_k2)) else {
        return Ok(kept_nominal(base, base_data, f64::INFINITY, 0.0));
    };
    let Some((k_hat, curvature, [p_minus, p_plus])) = newton(&first.p, k_first, None) else {
        return Ok(kept_nominal(base, base_data, f64::INFINITY, 0.0));
    };
    let distortion = LensDistortion::about(&first.p, k_hat, dc.nominal_k2);
    let Ok((mut refined, undistorted)) = fit_at(&distortion) else {
        return Ok(kept_nominal(base, base_data, f64::INFINITY, 0.0));
    };
    let noise2 = (refined.rss_px2 / refined.rows.max(1) as f64).max(cfg.min_noise_px.powi(2));
    // The rows of eq. (23) over overlapping steps share stations: the window holds 4
    // measured coordinates per station (and the target's 4), fewer than its rows, so the
    // plain statistics overstate the evidence by rows / measurements.
    let independence = (4.0 * (data.len() + 1) as f64 / refined.rows.max(1) as f64).min(1.0);
    let sigma_k1 = (2.0 * noise2 / (curvature * independence)).sqrt();
    let chi2 = independence * (objective(&base, dc.nominal_k1) - objective(&refined, k_hat)) / noise2;
    if chi2.is_nan() || chi2 < dc.min_chi2 {
        return Ok(kept_nominal(base, base_data, sigma_k1, chi2));
    }
    // ∂p/∂k1 from the two fits either side of the last Newton step.
    let dp_dk: [f64; 7] = std::array::from_fn(|i| (p_plus.0[i] - p_minus.0[i]) / (2.0 * h));
    for r in 0..7 {
        for c in 0..7 {
            refined.covariance[(r, c)] += dp_dk[r] * dp_dk[c] * sigma_k1 * sigma_k1;
        }
    }
    Ok(DistortedFit {
        distortion: DistortionEstimate {
            distortion: distortion.renormalised(refined.p.p5()),
            sigma_k1,
            chi2,
            estimated: true,
        },
        refined,
        data: undistorted,
    })
}

/// The stage that failed, as an [`Invalidity::NoSolution`].
fn no_solution(stage: &str) -> Invalidity {
    Invalidity::NoSolution { stage: stage.into() }
}

/// The four stages over a window whose end-effector spans `span` mm in depth.
fn refine_window(
    data: &WindowData,
    cfg: &CalibrationConfig,
    prior: Option<&ParameterPrior>,
    span: f64,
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
    refine_eq38(data, &steps, start, cfg.refine_iterations, cfg.min_noise_px, prior)
        .ok_or_else(|| no_solution("the refinement of eq. (38)"))
}
