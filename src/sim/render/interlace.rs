//! Interlaced frames (PAL): the even rows of a frame are exposed 20 ms before its odd
//! rows, so an end-effector that moves between the two fields is rendered twice and the
//! rows woven; the frame's truth is its mid time.

use image::RgbImage;
use nalgebra::Vector3;

use super::truth::{MarkerTruth, StereoMarkerTruth};
use super::{RenderedPair, StereoRenderer};
use crate::rig::Side;

impl StereoRenderer {
    /// An interlaced pair with the end-effector mark at `end_effector_rig_mm` = [the even
    /// field's, the frame's mid time, the odd field's] (rig frame, mm), the target at
    /// `target_rig_mm`. The truth's projected centres are the mid time's; its silhouette
    /// and visible centroids and areas the mean of the two fields'.
    pub fn render_interlaced_pair(
        &mut self,
        target_rig_mm: Vector3<f64>,
        end_effector_rig_mm: [Vector3<f64>; 3],
        frame_index: u64,
    ) -> RenderedPair {
        let [early, mid, late] = end_effector_rig_mm;
        let even = self.render_pair(target_rig_mm, early, frame_index);
        let odd = self.render_pair(target_rig_mm, late, frame_index);
        let rig = self.rig;
        let mean = |side: Side, a: &StereoMarkerTruth, b: &StereoMarkerTruth, centre: &Vector3<f64>| {
            mean_truth(a.side(side), b.side(side), rig.project_side(side, centre))
        };
        let mut truth = even.truth.clone();
        for (side, out) in [
            (Side::Left, &mut truth.end_effector.left),
            (Side::Right, &mut truth.end_effector.right),
        ] {
            *out = mean(side, &even.truth.end_effector, &odd.truth.end_effector, &mid);
        }
        for (side, out) in [
            (Side::Left, &mut truth.target.left),
            (Side::Right, &mut truth.target.right),
        ] {
            *out = mean(side, &even.truth.target, &odd.truth.target, &target_rig_mm);
        }
        RenderedPair {
            left: weave(&even.left, &odd.left),
            right: weave(&even.right, &odd.right),
            truth,
        }
    }
}

/// The frame whose even rows are `even`'s and odd rows `odd`'s (same size).
pub fn weave(even: &RgbImage, odd: &RgbImage) -> RgbImage {
    let mut out = even.clone();
    let stride = 3 * even.width() as usize;
    for (y, (dst, src)) in out
        .chunks_exact_mut(stride.max(1))
        .zip(odd.as_raw().chunks_exact(stride.max(1)))
        .enumerate()
    {
        if y % 2 == 1 {
            dst.copy_from_slice(src);
        }
    }
    out
}

/// One marker's truth over two fields: `projected` (the mid time's), the mean of their
/// centroids and areas, and the first field's visibility unless only the second's is
/// partial.
fn mean_truth(a: &MarkerTruth, b: &MarkerTruth, projected: Option<crate::model::PixelUv>) -> MarkerTruth {
    let mean_px = |p: Option<crate::model::PixelUv>, q: Option<crate::model::PixelUv>| {
        Some(crate::model::PixelUv {
            u: (p?.u + q?.u) / 2.0,
            v: (p?.v + q?.v) / 2.0,
        })
    };
    MarkerTruth {
        projected_centre: projected,
        silhouette_centroid: mean_px(a.silhouette_centroid, b.silhouette_centroid),
        silhouette_area_px: a
            .silhouette_area_px
            .zip(b.silhouette_area_px)
            .map(|(x, y)| (x + y) / 2.0),
        visible_centroid: mean_px(a.visible_centroid, b.visible_centroid),
        visible_area_px: (a.visible_area_px + b.visible_area_px) / 2.0,
        visibility: if matches!(a.visibility, super::Visibility::Full) {
            b.visibility
        } else {
            a.visibility
        },
    }
}
