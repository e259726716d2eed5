//! Shared set-up of the benchmarks: the paper scenario's frames from the renderer.

#![allow(dead_code)]

use nalgebra::Vector3;
use stereoservo::sim::point::Scenario;
use stereoservo::sim::render::{RenderConfig, RenderedPair, StereoRenderer};

/// The end-effector mark's rig position at `frame` of `frames`: from the paper
/// scenario's start, in a straight line towards a point 150 mm short of the target and
/// 80 mm to its left (so that the marks do not overlap in the images).
pub fn end_effector_rig_mm(scn: &Scenario, frame: usize, frames: usize) -> Vector3<f64> {
    let start = scn.rig_from_robot_point(&scn.start_robot_mm);
    let goal = scn.target_rig_mm() - Vector3::new(80.0, 0.0, 150.0);
    let s = if frames > 1 {
        frame as f64 / (frames - 1) as f64
    } else {
        0.0
    };
    start + (goal - start) * s
}

/// A renderer of the paper scenario with `config`.
pub fn renderer(scn: &Scenario, config: RenderConfig) -> StereoRenderer {
    StereoRenderer::new(&scn.rig, config, 7).expect("renderer for the paper rig")
}

/// One rendered pair of the paper scenario (frame `frame` of `frames`).
pub fn paper_pair(r: &mut StereoRenderer, scn: &Scenario, frame: usize, frames: usize) -> RenderedPair {
    r.render_pair(
        scn.target_rig_mm(),
        end_effector_rig_mm(scn, frame, frames),
        frame as u64,
    )
}

/// `img` as cameras write it: encoded as 4:2:0 q85 JPEG and decoded as the pipeline does.
pub fn jpeg420_q85(img: &image::RgbImage) -> image::RgbImage {
    let bytes =
        stereoservo::codec::encode_jpeg_with(img, 85, stereoservo::codec::ChromaSampling::Half).expect("encodes");
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        .expect("decodes")
        .to_rgb8()
}
