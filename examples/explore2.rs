use nalgebra::{Matrix3, Vector3};
use stereoservo::calibration::*;
use stereoservo::experiments::*;
use stereoservo::model::*;
use stereoservo::sim::rng::SimRng;
fn main() {
    let exp = DepthExperiment::default();
    let cfg = CalibrationConfig::default();
    let prior = ParameterPrior::from_config(&cfg, 640, 480);
    let target_px = exp.rig.project(&exp.target_rig_mm).unwrap();
    let mut rng = SimRng::new(1);
    let mut stations = vec![];
    for &z in &exp.depths_mm {
        let q = Vector3::new(0.0, 0.0, z);
        let q_px = exp.rig.project(&q).unwrap();
        let mut noisy = || MarkerPixels {
            target: StereoPixels::from_array(target_px.as_array().map(|x| x + rng.gaussian(0.5))),
            end_effector: StereoPixels::from_array(q_px.as_array().map(|x| x + rng.gaussian(0.5))),
        };
        let mut st = Station::new(q, &Matrix3::identity(), &noisy());
        for _ in 1..10 {
            st.add(&noisy());
        }
        stations.push(st);
    }
    let est = calibrate(&stations, &cfg, prior.as_ref());
    println!(
        "{:?}\n{:?} cond {} rms {} rel {}",
        est.p, est.invalidity, est.condition, est.rms_residual_px, est.rel_sigma_zp
    );
    let data = WindowData::from_stations(&stations);
    let keys = key_stations(&data).unwrap();
    println!("keys {keys:?}");
    let [k2, k1, k0] = keys;
    println!(
        "cf {:?}",
        closed_form_p6_p7(
            [data.dx(k2), data.dx(k1), data.dx(k0)],
            [data.delta_r(k2, k1).z, data.delta_r(k1, k0).z]
        )
    );
}
