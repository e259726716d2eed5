//! Tests of the self-calibration on exact and noisy projections of a known rig.

use nalgebra::{Matrix3, Vector3};

use super::covariance::{pixel_noise_sources, pixel_noise_sources_dense};
use super::residual::eq23_pixel_derivatives;
use super::*;
use crate::model::{MarkerPixels, ParamVector, StereoPixels};
use crate::rig::StereoRig;
use crate::sim::rng::SimRng;

const PRIOR: Option<ParameterPrior> = Some(ParameterPrior {
    mean: [319.5, 239.5, 319.5, 239.5, 1000.0, 0.0, 0.0],
    sigma: [40.0, 40.0, 40.0, 40.0, 500.0, 0.0, 0.0],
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
    let exact = |noise_px: f64| UsableCalibration {
        p,
        noise_px,
        rel_sigma: 0.0,
        covariance: None,
    };
    let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 800.0), &steps, 0.0, 1, 1);
    let data = WindowData::from_stations(&stations);
    let last = data.len() - 1;
    let truth = target - (Vector3::new(-150.0, 120.0, 800.0) + steps.iter().sum::<Vector3<f64>>());
    for est in [
        RelativePositionEstimator::SingleFrame,
        RelativePositionEstimator::Window,
    ] {
        let r = estimate_relative_position(&data, last, est, &exact(0.1)).unwrap();
        assert!((r.r_pq_rig_mm - truth).norm() < 1e-6, "{est:?}");
    }
    let (mut e1, mut ew) = (0.0, 0.0);
    for seed in 0..30 {
        let stations = stations_along(&rig, target, Vector3::new(-150.0, 120.0, 800.0), &steps, 1.0, 1, seed);
        let data = WindowData::from_stations(&stations);
        e1 += (estimate_relative_position(&data, last, RelativePositionEstimator::SingleFrame, &exact(1.0))
            .unwrap()
            .r_pq_rig_mm
            - truth)
            .norm_squared();
        ew += (estimate_relative_position(&data, last, RelativePositionEstimator::Window, &exact(1.0))
            .unwrap()
            .r_pq_rig_mm
            - truth)
            .norm_squared();
    }
    assert!(ew < 0.5 * e1, "window {ew} single {e1}");
}

/// The prior a calibration carries across a change of the rig: a window that restarts
/// near the goal (80 mm of depth) finds the moved rig's p6 = D'ku/Zp to within 1 % with
/// it, within 3σ of its predicted uncertainty, and that uncertainty is a third or less of
/// the same window's without it (the scale p6/p7 = 1/Zp then trades off against p5 and
/// p7). The rig moved by (30, −20, 90) mm: Zp 1500 → 1410 mm. Centroid noise 0.1 px a
/// frame (rendered marks measure 0.06 px).
#[test]
fn a_window_near_the_goal_finds_the_moved_rigs_p6_with_the_carried_prior() {
    let rig = StereoRig::paper_nominal();
    let cfg = CalibrationConfig::default();
    let zigzag = |n: usize, dz: f64| -> Vec<Vector3<f64>> {
        (0..n)
            .map(|k| {
                let side = if k % 2 == 0 { 40.0 } else { -40.0 };
                Vector3::new(side, -side, dz)
            })
            .collect()
    };
    let target = Vector3::new(40.0, 30.0, 1500.0);
    let before = stations_along(
        &rig,
        target,
        Vector3::new(-150.0, 120.0, 900.0),
        &zigzag(7, 60.0),
        0.1,
        10,
        1,
    );
    let stale = calibrate(&before, &cfg, PRIOR.as_ref());
    assert!(stale.is_valid(), "{:?}", stale.invalidity);
    let carried = carried_prior(&stale).expect("a prior from a valid calibration");
    let p_stale = stale.reported_p().expect("p");
    for k in [0, 1, 2, 3, 4, 6] {
        assert_eq!(carried.mean[k], p_stale.0[k]);
        assert!(carried.sigma[k] > 0.0, "p{}: {}", k + 1, carried.sigma[k]);
    }
    assert_eq!(carried.sigma[5], 0.0, "p6 changes with the rig's depth: no prior");

    let moved_target = target - Vector3::new(30.0, -20.0, 90.0);
    let truth = rig.p_vector(moved_target.z);
    // Five stations 20 mm apart in depth (the least span the calibration takes), 80 mm
    // from side to side, 160–80 mm before P.
    let start = moved_target - Vector3::new(20.0, 20.0, 160.0);
    let near = stations_along(&rig, moved_target, start, &zigzag(4, 20.0), 0.1, 10, 2);
    let sigma_p6 = |e: &CalibrationEstimate| e.covariance.map(|c| c[(5, 5)].sqrt()).expect("a covariance");
    let est = calibrate(&near, &cfg, Some(&carried));
    assert!(est.is_valid(), "{:?}", est.invalidity);
    let free = calibrate(&near, &cfg, PRIOR.as_ref());
    let p6 = est.reported_p().expect("p").p6();
    let error = (p6 - truth.p6()).abs();
    assert!(
        error <= 0.01 * truth.p6() && error <= 3.0 * sigma_p6(&est),
        "p6 {p6} against {} (σ {})",
        truth.p6(),
        sigma_p6(&est)
    );
    assert!(
        3.0 * sigma_p6(&est) <= sigma_p6(&free),
        "σ of p6 {} with the prior, {} without",
        sigma_p6(&est),
        sigma_p6(&free)
    );
}
