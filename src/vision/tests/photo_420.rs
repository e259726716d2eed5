//! Centroids of the two marks over a textured photograph (`rocket`, the `same-hue-jpeg`
//! scene with its red and orange distractor spheres) after the renderer's 4:2:0 q85
//! coding and the pipeline's decoder, against the renderer's truth (the projected
//! centres, what `evaluate` scores).

use nalgebra::Vector3;

use crate::codec::{CompressedFormat, EncodedImage, Limits, decode_image};
use crate::rig::Side;
use crate::sim::closed_loop::RenderScenario;
use crate::sim::render::StereoRenderer;
use crate::vision::{VisionConfig, both_candidates};

/// End-effector centres (rig frame, mm) along the closed loop's path on `same-hue-jpeg`
/// (its truth at frames 0, 24, 33, 54 and 64 of seeds 0–1): the start, and the mark
/// passing the photograph's bright streaks and dark red patches.
const PATH_RIG_MM: [[f64; 3]; 5] = [
    [-150.0, 120.0, 1000.0],
    [-134.06, 64.08, 999.76],
    [-108.98, 42.28, 1094.10],
    [-39.51, -8.72, 1274.36],
    [-7.29, -37.77, 1364.45],
];

/// The median centroid error allowed per mark, pixels: the bar (0.2 px, the
/// median over a whole run's frames and both views) less the spread of this sample's
/// median. Over n = 30 errors (3 seeds × 5 stations × 2 views) the sample median's
/// standard error is about 1.25·s/√n = 0.23·s for a spread s of the errors; with s up to
/// the bar itself, 0.05 px, a quarter of it, is kept as margin.
const MAX_MEDIAN_ERROR_PX: f64 = 0.15;

/// The centroid errors (target, end-effector), pixels, of every (seed, station, view).
fn errors_over_rocket_420() -> (Vec<f64>, Vec<f64>) {
    let scn = RenderScenario::by_name("same-hue-jpeg").expect("scenario");
    let cfg = VisionConfig::default();
    let (mut target, mut end_effector) = (Vec::new(), Vec::new());
    for seed in 0..3u64 {
        let mut r = StereoRenderer::new(&scn.scene.rig, scn.render.clone(), seed).expect("renderer");
        for (k, q) in PATH_RIG_MM.iter().enumerate() {
            let pair = r.render_pair(scn.scene.target_rig_mm(), Vector3::from(*q), k as u64);
            for side in [Side::Left, Side::Right] {
                let bytes = r.encode(pair.image(side));
                let encoded = EncodedImage::Compressed {
                    format: CompressedFormat::Jpeg,
                    bytes,
                    source: "rendered".into(),
                };
                let img = decode_image(&encoded, &Limits::default()).expect("decodes");
                let (t, e) = both_candidates(&img, &cfg);
                for (cands, truth, errs) in [
                    (t, pair.truth.target.side(side), &mut target),
                    (e, pair.truth.end_effector.side(side), &mut end_effector),
                ] {
                    let truth = truth.projected_centre.expect("in view");
                    // the candidate at the mark (which one is the mark is the motion
                    // cue's business, not this test's)
                    let err = cands
                        .expect("candidates")
                        .iter()
                        .map(|c| c.blob.centroid.distance(&truth))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        err < 2.0,
                        "seed {seed}, station {k}, {}: no candidate at the mark",
                        side.name()
                    );
                    errs.push(err);
                }
            }
        }
    }
    (target, end_effector)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Failed before the soft edges took the 2×2 grid, the ray's background and the zone's
/// linear unmixing into account: median 0.309 px for the target (left on the RGB
/// unmixing: the white-noise test took the photograph's texture for sensor noise) and
/// 0.163 px for the end-effector (whose weak-luma half followed the disc fill's
/// ill-pinned fixed point); now 0.065 and 0.142 px.
#[test]
fn centroids_over_a_textured_photograph_under_420_jpeg() {
    let (target, end_effector) = errors_over_rocket_420();
    let (mt, me) = (median(target), median(end_effector));
    eprintln!("rocket 4:2:0 q85: median centroid error target {mt:.3} px, end-effector {me:.3} px");
    assert!(mt <= MAX_MEDIAN_ERROR_PX, "target: median {mt:.3} px");
    assert!(me <= MAX_MEDIAN_ERROR_PX, "end-effector: median {me:.3} px");
}
