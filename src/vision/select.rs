//! Candidate selection: of the components of one class, those that pass the area,
//! border and roundness tests; the best by size × roundness²; the frame rejected when it
//! is ambiguous or the blob clipped; the chosen blob refined and given its confidence.

use image::RgbImage;

use super::classes::{ColorClass, IntClass, VisionConfig};
use super::labelling::{CompSource, Moments};
use super::refine::refine;
use super::{Blob, MarkerError};

/// The marker of class label `class_label` (colour `class`) among the components
/// `moments` (indexed by label, 0 unused) of `image`, or why there is none.
pub(super) fn select(
    image: &RgbImage,
    moments: &[Moments],
    source: CompSource<'_>,
    class_label: u8,
    class: &ColorClass,
    cfg: &VisionConfig,
) -> Result<Blob, MarkerError> {
    let (w, h) = image.dimensions();
    let survey = Survey::of(moments, class_label, w, h, cfg);
    let Some(best) = survey.cands.first() else {
        return Err(survey.no_candidate_error());
    };
    let (best_label, best_area) = (best.label, best.area);
    let (cands, largest_clipped) = (&survey.cands, survey.largest_clipped);
    if largest_clipped > best_area {
        return Err(MarkerError::Clipped);
    }
    let thresh = cfg.ambiguity_ratio * best_area as f64;
    let similar = cands.iter().filter(|c| c.area as f64 >= thresh).count();
    if similar > 1 {
        return Err(MarkerError::Ambiguous { candidates: similar });
    }
    let second = cands
        .iter()
        .skip(1)
        .map(|c| c.area)
        .max()
        .unwrap_or(0)
        .max(largest_clipped);
    let m = &moments[best_label as usize];
    let mut blob = refine(image, source, best_label, m, &IntClass::new(class), cfg);
    let sep = 1.0 - (second as f64 / blob.area_px.max(1) as f64).min(1.0);
    let size = (blob.area_px as f64 / (4.0 * cfg.min_area_px.max(1) as f64)).min(1.0);
    blob.confidence = (blob.roundness * sep * size).clamp(0.0, 1.0);
    Ok(blob)
}

/// A component that passed the area, border and roundness tests.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    /// Component label.
    label: u32,
    /// Area, pixels.
    area: u64,
    /// Size × roundness².
    score: f64,
}

/// The components of one class: the candidates, best first, and what the rejected ones
/// say about the failure when there is no candidate.
struct Survey {
    cands: Vec<Candidate>,
    /// Area of the largest component below the minimum area.
    largest_small: u32,
    /// Area and roundness of the largest component not round enough.
    best_not_round: Option<(u64, f64)>,
    /// Area of the largest component touching the border.
    largest_clipped: u64,
}

impl Survey {
    fn of(moments: &[Moments], class_label: u8, w: u32, h: u32, cfg: &VisionConfig) -> Self {
        let mut largest_small: u32 = 0;
        let mut best_not_round: Option<(u64, f64)> = None;
        let mut largest_clipped: u64 = 0;
        let mut cands: Vec<Candidate> = Vec::new();
        for (label, m) in moments.iter().enumerate() {
            if m.n == 0 || m.class != class_label {
                continue;
            }
            if m.n < cfg.min_area_px as u64 {
                largest_small = largest_small.max(m.n as u32);
                continue;
            }
            if m.touches_border(w, h, cfg.border_margin_px) {
                largest_clipped = largest_clipped.max(m.n);
                continue;
            }
            if m.n > cfg.max_area_px as u64 {
                continue;
            }
            let r = m.roundness();
            if r < cfg.min_roundness {
                if best_not_round.is_none_or(|(n, _)| m.n > n) {
                    best_not_round = Some((m.n, r));
                }
                continue;
            }
            cands.push(Candidate {
                label: label as u32,
                area: m.n,
                score: m.n as f64 * r * r,
            });
        }
        cands.sort_by(|a, b| b.score.total_cmp(&a.score));
        Self {
            cands,
            largest_small,
            best_not_round,
            largest_clipped,
        }
    }

    /// Why there is no candidate: clipped, else not round, else too small, else none.
    fn no_candidate_error(&self) -> MarkerError {
        if self.largest_clipped > 0 {
            MarkerError::Clipped
        } else if let Some((_, roundness)) = self.best_not_round {
            MarkerError::NotRound { roundness }
        } else if self.largest_small > 0 {
            MarkerError::TooSmall {
                area_px: self.largest_small,
            }
        } else {
            MarkerError::NotFound
        }
    }
}
