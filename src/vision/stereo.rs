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
//!
//! The sequential stage may add two rules learnt from the previous frames
//! ([`PairRules`], built by the `track` module): a size rule (the radius a pair's own
//! disparity implies) that removes pairs of the wrong size, and a region of interest per
//! view (where the marker is predicted) searched first. When no pair lies in the region
//! of interest the prediction has failed and the whole-image rules decide, as without
//! history.

use super::select::{Candidate, similar_count};
use super::{Blob, MarkerError, VisionConfig};
use crate::model::PixelUv;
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

/// Largest ratio between a pair's mean radius and the radius its disparity implies
/// under the size rule (either way): the same tolerance as between the two views
/// ([`MAX_RADIUS_RATIO`]), since the model's radius is learnt from such pairs; a disc of
/// the marker's colour 1.4× larger or smaller than the sphere at its depth is out.
pub const MAX_SIZE_RATIO: f64 = MAX_RADIUS_RATIO;

/// Where one marker is predicted in one view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Roi {
    /// Predicted centroid, pixels.
    pub centre: PixelUv,
    /// Search radius around it, pixels.
    pub radius_px: f64,
    /// The marker's radius in the last accepted frame, pixels.
    pub blob_radius_px: f64,
}

impl Roi {
    /// Whether `blob` can be the predicted marker: its centroid within the search radius
    /// and its radius within [`MAX_RADIUS_RATIO`] of the last one.
    fn holds(&self, blob: &Blob) -> bool {
        let r = blob_radius_px(blob);
        let ratio = r.max(self.blob_radius_px) / r.min(self.blob_radius_px).max(1e-9);
        blob.centroid.distance(&self.centre) <= self.radius_px && ratio <= MAX_RADIUS_RATIO
    }
}

/// The size rule of one sphere once the rig is calibrated: its image radius r = ku R / Z
/// and its disparity d' = (u1 − p1) − (u2 − p3) = D'ku / Z (eq. 12) share the depth, so
/// r / d' = R / D' is a constant of the sphere and the rig.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SizeRule {
    /// r / d', learnt from the accepted frames.
    pub radius_per_disparity: f64,
    /// p1 = u'10 of the calibration in force, pixels.
    pub p1_px: f64,
    /// p3 = u'20 of the calibration in force, pixels.
    pub p3_px: f64,
}

impl SizeRule {
    /// The disparity d' of a pair, pixels.
    pub fn disparity_px(&self, l: &Blob, r: &Blob) -> f64 {
        (l.centroid.u - self.p1_px) - (r.centroid.u - self.p3_px)
    }

    /// The radius the rule expects for the pair's disparity, pixels (≤ 0 when the
    /// disparity is not positive: no sphere in front of the rig).
    pub fn expected_radius_px(&self, l: &Blob, r: &Blob) -> f64 {
        self.radius_per_disparity * self.disparity_px(l, r)
    }

    /// Whether the pair's mean radius agrees with its disparity ([`MAX_SIZE_RATIO`]).
    pub(super) fn accepts(&self, l: &Blob, r: &Blob) -> bool {
        let expected = self.expected_radius_px(l, r);
        let mean = pair_radius_px(l, r);
        expected > 0.0 && mean <= MAX_SIZE_RATIO * expected && expected <= MAX_SIZE_RATIO * mean
    }
}

/// The rules of one marker learnt from the previous frames (none without history).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct PairRules {
    /// Where the marker is predicted in the (left, right) views.
    pub roi: Option<[Roi; 2]>,
    /// The size rule, once known.
    pub size: Option<SizeRule>,
}

/// The radius of the disc of a blob's area, pixels.
pub(super) fn blob_radius_px(b: &Blob) -> f64 {
    (b.area_px.max(1) as f64 / std::f64::consts::PI).sqrt()
}

/// The mean of the two views' radii, pixels.
pub(super) fn pair_radius_px(l: &Blob, r: &Blob) -> f64 {
    0.5 * (blob_radius_px(l) + blob_radius_px(r))
}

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

/// A consistent pair: (left index, right index, score).
type Pair = (usize, usize, f64);

/// The (left, right) blobs of one marker (of colour `colour`) from each view's
/// candidates (best first), or why there is none, with the view it concerns.
///
/// A pair scores the smaller of its two candidates' scores (size × roundness²). Of the
/// consistent pairs, those the size rule refuses are dropped; when the region of
/// interest holds some of the rest, the choice is made among those alone, else among
/// all. The best pair is taken; it is ambiguous when a pair with another left or
/// another right blob scores at least `ambiguity_ratio` of it (two round discs that
/// stereo cannot tell apart). When one view's candidates are alone consistent with the
/// other's best, a same-hue blob elsewhere does not make the frame ambiguous.
pub(super) fn choose_pair(
    left: &[Candidate],
    right: &[Candidate],
    colour: &'static str,
    rules: &PairRules,
    cfg: &VisionConfig,
) -> Result<(Blob, Blob), (Side, MarkerError)> {
    let mut pairs: Vec<Pair> = Vec::new();
    for (i, l) in left.iter().enumerate() {
        for (j, r) in right.iter().enumerate() {
            if consistent(&l.blob, &r.blob) {
                pairs.push((i, j, l.score.min(r.score)));
            }
        }
    }
    pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
    let Some(&(bi, bj, _)) = pairs.first() else {
        // both views hold a candidate that is ambiguous on its own: say so
        for (side, cands) in [(Side::Left, left), (Side::Right, right)] {
            let n = similar_count(cands, cfg);
            if n > 1 {
                return Err((side, MarkerError::Ambiguous { candidates: n, colour }));
            }
        }
        return Err((Side::Right, no_pair(left, right)));
    };
    if let Some(size) = &rules.size {
        pairs.retain(|&(i, j, _)| size.accepts(&left[i].blob, &right[j].blob));
        if pairs.is_empty() {
            let (l, r) = (&left[bi].blob, &right[bj].blob);
            return Err((
                Side::Left,
                MarkerError::WrongSize {
                    radius_px: pair_radius_px(l, r),
                    expected_radius_px: size.expected_radius_px(l, r),
                },
            ));
        }
    }
    if let Some([roi_l, roi_r]) = &rules.roi {
        let in_roi: Vec<Pair> = pairs
            .iter()
            .copied()
            .filter(|&(i, j, _)| roi_l.holds(&left[i].blob) && roi_r.holds(&right[j].blob))
            .collect();
        if !in_roi.is_empty() {
            return best_pair(&in_roi, left, right, colour, cfg);
        }
    }
    best_pair(&pairs, left, right, colour, cfg)
}

/// The best of `pairs` (best first, not empty), or ambiguous when a pair with another
/// left or right blob scores at least `ambiguity_ratio` of it.
fn best_pair(
    pairs: &[Pair],
    left: &[Candidate],
    right: &[Candidate],
    colour: &'static str,
    cfg: &VisionConfig,
) -> Result<(Blob, Blob), (Side, MarkerError)> {
    let Some(&(bi, bj, best)) = pairs.first() else {
        return Err((Side::Left, MarkerError::NotFound));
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
            return Err((
                side,
                MarkerError::Ambiguous {
                    candidates: n + 1,
                    colour,
                },
            ));
        }
    }
    Ok((left[bi].blob, right[bj].blob))
}
