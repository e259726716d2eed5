use stereoservo::calibration::CalibrationConfig;
use stereoservo::experiments::*;
use stereoservo::sim::point::*;
fn main() {
    let scn = Scenario::paper();
    let base = SimConfig::default();
    let rows = table_iii(&scn, &base, &[0.0, 0.5, 1.0], 20);
    println!("{}", format_table_iii(&rows));
    let d = depth_experiment(&DepthExperiment::default(), &CalibrationConfig::default(), 20);
    println!("{}", format_depth_experiment(&d));
}
