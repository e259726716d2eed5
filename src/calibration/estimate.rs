//! The estimate over one window: the four stages in order (closed form, disparity fit,
//! linear p1..p5, refinement of eq. 38), each failure reported as an [`Invalidity`].

use super::closed_form::{closed_form_p6_p7, fit_disparity_model, linear_p1_p5};
use super::config::{CalibrationConfig, ParameterPrior};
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
    match refine_window(data, cfg, prior, span) {
        Ok(refined) => CalibrationEstimate::from_refined(data, &refined, cfg, span),
        Err(invalidity) => CalibrationEstimate::invalid(invalidity, n, span),
    }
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
