//! The reference pipeline, for the tests and the benchmarks only: a straightforward
//! per-pixel colour test into a label image, imageproc's labelling and a moments pass
//! over the labels, followed by the same selection and refinement as
//! [`detect_both`](super::detect_both). It gives exactly the results of the fused pass and serves as its
//! oracle and in-process baseline.

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};

use super::classes::{ColorClass, HUE_FULL, HUE_SCALE, IntClass, VisionConfig};
use super::labelling::{CompSource, Moments, segment};
use super::select::{candidates, single};
use super::{Blob, MarkerError};

impl IntClass {
    /// The colour test with plain `i32` divisions and no prefilter: the same results as
    /// the reciprocal-table test of [`classify`](super::classify), at the cost of a
    /// straightforward per-pixel implementation.
    fn test_by_division(&self, [r, g, b]: [u8; 3]) -> bool {
        let (r, g, b) = (r as i32, g as i32, b as i32);
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        if max < self.min_value || c == 0 || c * 256 < self.sat256 * max {
            return false;
        }
        let h = hue_by_division([r, g, b], max, c);
        if self.wraps {
            h >= self.hue_lo || h <= self.hue_hi
        } else {
            h >= self.hue_lo && h <= self.hue_hi
        }
    }
}

/// The HSV hue of (r, g, b), in 1/HUE_SCALE degree, by plain `i32` divisions truncated
/// toward zero, given max = max(r, g, b) and the chroma c = max − min > 0.
#[inline]
pub(super) fn hue_by_division([r, g, b]: [i32; 3], max: i32, c: i32) -> i32 {
    let h = if max == r {
        (60 * HUE_SCALE * (g - b)) / c
    } else if max == g {
        120 * HUE_SCALE + (60 * HUE_SCALE * (b - r)) / c
    } else {
        240 * HUE_SCALE + (60 * HUE_SCALE * (r - g)) / c
    };
    if h < 0 { h + HUE_FULL } else { h }
}

impl Moments {
    /// Adds one pixel.
    #[inline]
    fn add(&mut self, x: u32, y: u32) {
        let (xu, yu) = (x as u64, y as u64);
        self.n += 1;
        self.sx += xu;
        self.sy += yu;
        self.sxx += xu * xu;
        self.syy += yu * yu;
        self.sxy += xu * yu;
        self.min_x = self.min_x.min(x);
        self.min_y = self.min_y.min(y);
        self.max_x = self.max_x.max(x);
        self.max_y = self.max_y.max(y);
    }
}

/// [`classify`](super::classify) the straightforward way: every class tested on every pixel with `i32`
/// divisions. The same output; the reference pipeline's first step.
pub(super) fn classify_reference(image: &RgbImage, classes: &[&ColorClass]) -> GrayImage {
    let ints: Vec<IntClass> = classes.iter().take(254).map(|c| IntClass::new(c)).collect();
    let (w, h) = image.dimensions();
    let mut out = GrayImage::new(w, h);
    for (dst, px) in out.as_mut().iter_mut().zip(image.as_raw().chunks_exact(3)) {
        let rgb = [px[0], px[1], px[2]];
        for (i, c) in ints.iter().enumerate() {
            if c.test_by_division(rgb) {
                *dst = (i + 1) as u8;
                break;
            }
        }
    }
    out
}

/// Labelled components of one image with their moments.
pub(super) struct Components {
    /// Component label of each pixel (0 for none).
    pub(super) labels: ImageBuffer<Luma<u32>, Vec<u32>>,
    /// Indexed by component label (0 unused).
    pub(super) moments: Vec<Moments>,
}

/// imageproc's 8-connected labelling of a class-label image and a moments pass over
/// the labels.
pub(super) fn components(classes: &GrayImage) -> Components {
    let labels = connected_components(classes, Connectivity::Eight, Luma([0u8]));
    let max_label = labels.as_raw().iter().copied().max().unwrap_or(0) as usize;
    let mut moments = vec![Moments::EMPTY; max_label + 1];
    let w = classes.width() as usize;
    for (i, (&l, &c)) in labels.as_raw().iter().zip(classes.as_raw()).enumerate() {
        if l != 0 {
            let m = &mut moments[l as usize];
            m.class = c;
            m.add((i % w) as u32, (i / w) as u32);
        }
    }
    Components { labels, moments }
}

/// The fused pass of [`detect_both`](super::detect_both) alone (colour test, runs, labelling, moments),
/// without selection and refinement: (number of runs, number of components). For the
/// benchmarks' stage breakdown.
pub fn segment_only(image: &RgbImage, cfg: &VisionConfig) -> (usize, usize) {
    let seg = segment(image, &[&cfg.target, &cfg.end_effector]);
    (seg.runs.len(), seg.moments.len() - 1)
}

/// [`detect_both`](super::detect_both) by the reference pipeline: the per-pixel colour test into a label
/// image (every class on every pixel, with `i32` divisions), imageproc's
/// `connected_components`, a moments pass over the label image, then the same selection
/// and refinement. Same results as [`detect_both`](super::detect_both), several times slower: the
/// in-process baseline of the benchmarks and the oracle of the tests.
pub fn detect_both_reference(
    image: &RgbImage,
    cfg: &VisionConfig,
) -> (Result<Blob, MarkerError>, Result<Blob, MarkerError>) {
    if image.width() == 0 || image.height() == 0 {
        return (Err(MarkerError::NotFound), Err(MarkerError::NotFound));
    }
    let labels = classify_reference(image, &[&cfg.target, &cfg.end_effector]);
    let comps = components(&labels);
    let source = CompSource::Labels(&comps.labels);
    (
        single(
            candidates(image, &comps.moments, source, 1, &cfg.target, cfg),
            &cfg.target,
            cfg,
        ),
        single(
            candidates(image, &comps.moments, source, 2, &cfg.end_effector, cfg),
            &cfg.end_effector,
            cfg,
        ),
    )
}
