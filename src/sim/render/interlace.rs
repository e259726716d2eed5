//! Frames filmed while the end-effector moves. Interlaced frames (PAL): the even rows of
//! a frame are exposed 20 ms before its odd rows, so an end-effector that moves between
//! the two fields is rendered twice and the rows woven; the frame's truth is its mid
//! time. Each field (or a progressive frame) may integrate its exposure's positions
//! (motion blur, [`StereoRenderer::render_exposed_pair`]).

use image::RgbImage;
use nalgebra::Vector3;

use super::truth::{StereoMarkerTruth, mean_truth};
use super::{RenderedPair, StereoRenderer};
use crate::rig::Side;

impl StereoRenderer {
    /// A frame as a camera films it with the end-effector at `mid_rig_mm` at the frame's
    /// mid time and, while it moves, over `exposures` (rig frame, mm): none, a still
    /// frame ([`Self::render_pair`]); one, a progressive frame's exposure
    /// ([`Self::render_exposed_pair`]); two, an interlaced frame's fields
    /// ([`Self::render_interlaced_exposed`]).
    pub fn render_filmed(
        &mut self,
        target_rig_mm: Vector3<f64>,
        mid_rig_mm: Vector3<f64>,
        exposures: &[Vec<Vector3<f64>>],
        frame_index: u64,
    ) -> RenderedPair {
        match exposures {
            [one] => self.render_exposed_pair(target_rig_mm, one, mid_rig_mm, frame_index),
            [even, odd] => self.render_interlaced_exposed(target_rig_mm, [even, odd], mid_rig_mm, frame_index),
            _ => self.render_pair(target_rig_mm, mid_rig_mm, frame_index),
        }
    }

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
        self.render_interlaced_exposed(target_rig_mm, [&[early], &[late]], mid, frame_index)
    }

    /// [`Self::render_interlaced_pair`] with each field's exposure: the even field's
    /// rows from the end-effector's positions `fields[0]`, the odd field's from
    /// `fields[1]` (each sampled evenly over its shutter's time, see
    /// [`Self::render_exposed_pair`]); `mid_rig_mm` the frame's mid time.
    pub fn render_interlaced_exposed(
        &mut self,
        target_rig_mm: Vector3<f64>,
        fields: [&[Vector3<f64>]; 2],
        mid_rig_mm: Vector3<f64>,
        frame_index: u64,
    ) -> RenderedPair {
        let mid = mid_rig_mm;
        let even = self.render_exposed_pair(target_rig_mm, fields[0], mid, frame_index);
        let odd = self.render_exposed_pair(target_rig_mm, fields[1], mid, frame_index);
        let rig = self.rig;
        let mean = |side: Side, a: &StereoMarkerTruth, b: &StereoMarkerTruth, centre: &Vector3<f64>| {
            mean_truth(&[*a.side(side), *b.side(side)], rig.project_side(side, centre))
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
