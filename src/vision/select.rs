//! Candidate scoring in one image: of the components of one class, those that pass the
//! area, border and shape tests, each refined, best first by size × roundness²; why
//! there is none when none passes. A component that touches the image border or is not
//! a filled disc is never a candidate, however large, so it cannot win over (or veto) a
//! round disc inside the image.

use image::RgbImage;

use super::classes::{ColorClass, IntClass, VisionConfig};
use super::labelling::{CompSource, Moments};
use super::refine::refine;
use super::{Blob, MarkerError};

/// The most candidates refined and kept per class and image: the mark and, of its
/// colour, a few larger and rounder objects of a room (a bin, a ball, a lamp, a cone)
/// and a moving one (a cloth), so that the motion cue can choose among them.
pub(super) const MAX_CANDIDATES: usize = 8;

/// Fill of the enclosing circle, area / (π (s/2)²) with s the larger side of the
/// bounding box, accepted for a disc: a digitised disc of radius ≥ 4 px fills 0.77–1.0;
/// a square fills 4/π ≈ 1.27, a half disc seen edge-on 0.5, a ring or a crescent less.
const DISC_FILL: std::ops::RangeInclusive<f64> = 0.72..=1.12;
/// The fill test applies from this side of the bounding box on, pixels: below it a
/// digitised disc is too coarse for its fill to tell it from a square.
const DISC_FILL_MIN_SIDE_PX: u32 = 8;

/// A component that passed every test, refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Candidate {
    /// The refined blob, its confidence set against the runner-up.
    pub blob: Blob,
    /// Size × roundness², pixels.
    pub score: f64,
}

/// The candidates of one class in one image, best first (at most [`MAX_CANDIDATES`]).
pub(super) type Candidates = Vec<Candidate>;

/// The candidates of class label `class_label` (colour `class`) among the components
/// `moments` (indexed by label, 0 unused) of `image`, or why there is none.
pub(super) fn candidates(
    image: &RgbImage,
    moments: &[Moments],
    source: CompSource<'_>,
    class_label: u8,
    class: &ColorClass,
    cfg: &VisionConfig,
) -> Result<Candidates, MarkerError> {
    let (w, h) = image.dimensions();
    let survey = Survey::of(moments, class_label, w, h, cfg);
    if survey.cands.is_empty() {
        return Err(survey.no_candidate_error());
    }
    let int_class = IntClass::new(class);
    let areas: Vec<u64> = survey.cands.iter().map(|c| c.area).collect();
    let out = survey
        .cands
        .iter()
        .take(MAX_CANDIDATES)
        .enumerate()
        .map(|(i, c)| {
            // the runner-up of this candidate: the largest other candidate, or the
            // largest clipped region of the class
            let second = areas
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, &a)| a)
                .max()
                .unwrap_or(0)
                .max(survey.largest_clipped);
            let m = &moments[c.label as usize];
            let mut blob = refine(image, source, c.label, m, &int_class, cfg);
            let sep = 1.0 - (second as f64 / blob.area_px.max(1) as f64).min(1.0);
            let size = (blob.area_px as f64 / (4.0 * cfg.min_area_px.max(1) as f64)).min(1.0);
            blob.confidence = (blob.roundness * sep * size).clamp(0.0, 1.0);
            Candidate { blob, score: c.score }
        })
        .collect();
    Ok(out)
}

/// The marker in one image alone from its candidates (of colour `class`): the best one,
/// or [`MarkerError::Ambiguous`] when another has at least `ambiguity_ratio` of its area.
pub(super) fn single(
    cands: Result<Candidates, MarkerError>,
    class: &ColorClass,
    cfg: &VisionConfig,
) -> Result<Blob, MarkerError> {
    let cands = cands?;
    let similar = similar_count(&cands, cfg);
    match cands.first() {
        Some(best) if similar <= 1 => Ok(best.blob),
        Some(_) => Err(MarkerError::Ambiguous {
            candidates: similar,
            colour: class.colour_name(),
        }),
        None => Err(MarkerError::NotFound),
    }
}

/// How many candidates have at least `ambiguity_ratio` of the best one's area.
pub(super) fn similar_count(cands: &[Candidate], cfg: &VisionConfig) -> usize {
    let Some(best) = cands.first() else { return 0 };
    let thresh = cfg.ambiguity_ratio * best.blob.area_px as f64;
    cands.iter().filter(|c| c.blob.area_px as f64 >= thresh).count()
}

/// A component that passed the area, border and shape tests.
#[derive(Debug, Clone, Copy)]
struct Passed {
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
    cands: Vec<Passed>,
    /// Area of the largest component below the minimum area.
    largest_small: u32,
    /// Area and roundness of the largest component not round enough.
    best_not_round: Option<(u64, f64)>,
    /// Whether the largest component not round enough touches a component of another
    /// class (a marker partly hidden by the other).
    not_round_touches_other: bool,
    /// Area of the largest component touching the border.
    largest_clipped: u64,
}

impl Survey {
    fn of(moments: &[Moments], class_label: u8, w: u32, h: u32, cfg: &VisionConfig) -> Self {
        let mut s = Survey {
            cands: Vec::new(),
            largest_small: 0,
            best_not_round: None,
            not_round_touches_other: false,
            largest_clipped: 0,
        };
        for (label, m) in moments.iter().enumerate() {
            if m.n == 0 || m.class != class_label {
                continue;
            }
            if m.n < cfg.min_area_px as u64 {
                s.largest_small = s.largest_small.max(m.n as u32);
                continue;
            }
            if m.touches_border(w, h, cfg.border_margin_px) {
                s.largest_clipped = s.largest_clipped.max(m.n);
                continue;
            }
            if m.n > cfg.max_area_px as u64 {
                continue;
            }
            let r = m.roundness();
            if r < cfg.min_roundness || !fills_its_circle(m) {
                if s.best_not_round.is_none_or(|(n, _)| m.n > n) {
                    s.best_not_round = Some((m.n, r.min(cfg.min_roundness)));
                    s.not_round_touches_other = touches_other_class(m, moments, cfg);
                }
                continue;
            }
            s.cands.push(Passed {
                label: label as u32,
                area: m.n,
                score: m.n as f64 * r * r,
            });
        }
        s.cands.sort_by(|a, b| b.score.total_cmp(&a.score));
        s
    }

    /// Why there is no candidate: occluded, else clipped, else not round, else too
    /// small, else none.
    fn no_candidate_error(&self) -> MarkerError {
        match self.best_not_round {
            Some(_) if self.not_round_touches_other => MarkerError::Occluded,
            _ if self.largest_clipped > 0 => MarkerError::Clipped,
            Some((_, roundness)) => MarkerError::NotRound { roundness },
            None if self.largest_small > 0 => MarkerError::TooSmall {
                area_px: self.largest_small,
            },
            None => MarkerError::NotFound,
        }
    }
}

/// Whether the component fills the circle on the larger side of its bounding box as a
/// disc does ([`DISC_FILL`]; always true below [`DISC_FILL_MIN_SIDE_PX`]).
fn fills_its_circle(m: &Moments) -> bool {
    let side = (m.max_x - m.min_x + 1).max(m.max_y - m.min_y + 1);
    let s = side as f64;
    side < DISC_FILL_MIN_SIDE_PX || DISC_FILL.contains(&(m.n as f64 / (std::f64::consts::PI * s * s / 4.0)))
}

/// Whether the bounding box of `m`, grown by 2 px, meets that of a component of another
/// class of at least the minimum area.
fn touches_other_class(m: &Moments, moments: &[Moments], cfg: &VisionConfig) -> bool {
    moments.iter().any(|o| {
        o.n >= cfg.min_area_px as u64
            && o.class != m.class
            && o.class != 0
            && o.min_x <= m.max_x + 2
            && m.min_x <= o.max_x + 2
            && o.min_y <= m.max_y + 2
            && m.min_y <= o.max_y + 2
    })
}
