//! The joint choice of one marker's blobs in the two views: every pair of a left and a
//! right candidate is judged by stereo consistency on a near-parallel rig, and the best
//! consistent pair is taken unless another consistent pair is nearly as good.
//!
//! Consistency: the same sphere lies on nearly the same image row in both views (the
//! rows differ by the rig's vertical principal-point offset and a small tilt, a few tens
//! of pixels at most: [`MAX_ROW_OFFSET_PX`]); it has nearly the same radius in both
//! (the two optical centres are a baseline apart, far less than the depth:
//! [`MAX_RADIUS_RATIO`]); and its disparity u_left − u_right = ku D / Z is positive up to
//! the offsets of the principal points and the yaws ([`MAX_NEGATIVE_DISPARITY_PX`]).

use super::select::{Candidate, similar_count};
use super::{Blob, MarkerError, VisionConfig};
use crate::rig::Side;

/// Largest |v_left − v_right| of one sphere, pixels: the principal points of a
/// near-parallel rig differ by up to ≈ 25 px in rows, and a centroid by its radius'
/// share of a tilt.
pub const MAX_ROW_OFFSET_PX: f64 = 40.0;
/// Largest ratio of the radii of one sphere in the two views (√ of the area ratio):
/// the depths from the two optical centres differ by less than 10 % in the working
/// range, and a partly clipped or shaded edge by a few percent more.
pub const MAX_RADIUS_RATIO: f64 = 1.35;
/// Most negative disparity u_left − u_right accepted, pixels: the principal points and
/// yaws of a near-parallel rig shift it by up to ≈ ±60 px.
pub const MAX_NEGATIVE_DISPARITY_PX: f64 = 64.0;

/// Why no pair is consistent, when both views have candidates.
fn no_pair(left: &[Candidate], right: &[Candidate]) -> MarkerError {
    let (l, r) = (&left[0].blob, &right[0].blob);
    MarkerError::NoStereoMatch {
        row_offset_px: (l.centroid.v - r.centroid.v).abs(),
        radius_ratio: radius_ratio(l, r),
    }
}

fn radius_ratio(a: &Blob, b: &Blob) -> f64 {
    let (a, b) = (a.area_px.max(1) as f64, b.area_px.max(1) as f64);
    (a.max(b) / a.min(b)).sqrt()
}

/// Whether a left and a right blob can be the same sphere.
pub(super) fn consistent(l: &Blob, r: &Blob) -> bool {
    (l.centroid.v - r.centroid.v).abs() <= MAX_ROW_OFFSET_PX
        && radius_ratio(l, r) <= MAX_RADIUS_RATIO
        && l.centroid.u - r.centroid.u >= -MAX_NEGATIVE_DISPARITY_PX
}

/// The (left, right) blobs of one marker from each view's candidates (best first), or
/// why there is none, with the view it concerns.
///
/// A pair scores the smaller of its two candidates' scores (size × roundness²). The best
/// consistent pair is taken; it is ambiguous when a consistent pair with another left
/// or another right blob scores at least `ambiguity_ratio` of it (two round discs that
/// stereo cannot tell apart). When one view's candidates are alone consistent with the
/// other's best, a same-hue blob elsewhere does not make the frame ambiguous.
pub(super) fn choose_pair(
    left: &[Candidate],
    right: &[Candidate],
    cfg: &VisionConfig,
) -> Result<(Blob, Blob), (Side, MarkerError)> {
    let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
    for (i, l) in left.iter().enumerate() {
        for (j, r) in right.iter().enumerate() {
            if consistent(&l.blob, &r.blob) {
                pairs.push((i, j, l.score.min(r.score)));
            }
        }
    }
    pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
    let Some(&(bi, bj, best)) = pairs.first() else {
        // both views hold a candidate that is ambiguous on its own: say so
        for (side, cands) in [(Side::Left, left), (Side::Right, right)] {
            let n = similar_count(cands, cfg);
            if n > 1 {
                return Err((side, MarkerError::Ambiguous { candidates: n }));
            }
        }
        return Err((Side::Right, no_pair(left, right)));
    };
    let thresh = cfg.ambiguity_ratio * best;
    let rivals = |side_left: bool| {
        let mut idx: Vec<usize> = pairs
            .iter()
            .filter(|p| p.2 >= thresh && if side_left { p.0 != bi } else { p.1 != bj })
            .map(|p| if side_left { p.0 } else { p.1 })
            .collect();
        idx.sort_unstable();
        idx.dedup();
        idx.len()
    };
    for (side, n) in [(Side::Left, rivals(true)), (Side::Right, rivals(false))] {
        if n > 0 {
            return Err((side, MarkerError::Ambiguous { candidates: n + 1 }));
        }
    }
    Ok((left[bi].blob, right[bj].blob))
}
