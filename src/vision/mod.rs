//! The vision front end: colour segmentation of the two markers (the red end-effector
//! mark Q and the yellow target ball P) and their sub-pixel centroids.
//!
//! Pipeline, per image:
//!
//! 1. One fused pass over the RGB pixels, row by row: a branch-free, division-free
//!    prefilter (the loosest saturation and value thresholds of the classes) marks the
//!    few pixels that may belong to a class; only those get the exact integer hue test
//!    (the same test as [`classify`], which gives a per-pixel class label for logging:
//!    `u8`, 0 none, `1 + i` for the i-th [`ColorClass`]). Consecutive pixels of one
//!    class on a row form a run.
//! 2. Connected components (8-connectivity; pixels of different classes are never
//!    joined) by union-find over the runs of consecutive rows, not over pixels.
//! 3. Raw moments (count, Σx, Σy, Σx², Σy², Σxy, bounding box) per component,
//!    accumulated per run in closed form. The components and moments are exactly those
//!    of imageproc's labelling of the label image (the reference pipeline,
//!    [`detect_both_reference`]).
//! 4. Per class: candidates filtered by area and roundness, the best one picked by
//!    size × roundness², the frame rejected when it is ambiguous or the blob clipped.
//! 5. Refinement of the chosen blob only: holes (the white specular highlight) are
//!    filled, and the centroid is computed with fractional (soft-edge) weights on the
//!    one-pixel band either side of the mask's boundary, so that anti-aliased edges,
//!    shading and the colour threshold do not bias it. The weight of a band pixel is
//!    its membership α from a two-colour unmixing p ≈ β·c_in + (1 − α)·c_out against
//!    the nearby marker colour (free scale β, so shading does not matter) and the
//!    nearby background (or the other marker where the two touch).
//!
//! Pixel-centre convention: pixel (x, y) covers [x − 0.5, x + 0.5] × [y − 0.5, y + 0.5];
//! the centroid of a single pixel at column 3 is u = 3.0.

use image::{GrayImage, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::{MarkerPixels, PixelUv, StereoPixels};
use crate::rig::Side;

#[cfg(test)]
mod tests;

/// A colour test for one marker, in HSV terms (H in degrees, S = (max − min)/max in
/// [0, 1], V = max(R, G, B) in 0..=255), evaluated with integer arithmetic.
///
/// A pixel belongs to the class when its hue lies in `[hue_min_deg, hue_max_deg]`
/// (when `hue_min_deg > hue_max_deg` the range wraps through 0°, as red does), its
/// saturation is at least `min_saturation` and its value at least `min_value`.
///
/// Hue and saturation do not change when a colour is scaled (shading, lighting) or
/// mixed with grey (anti-aliased edges on a grey background), which is why the test is
/// made in these terms; the value threshold only removes dark pixels whose hue is
/// noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ColorClass {
    /// Lower end of the hue range, degrees in [0, 360).
    pub hue_min_deg: f64,
    /// Upper end of the hue range, degrees in [0, 360); below `hue_min_deg` to wrap.
    pub hue_max_deg: f64,
    /// Minimum saturation (max − min)/max, in [0, 1].
    pub min_saturation: f64,
    /// Minimum value max(R, G, B), 0..=255.
    pub min_value: u8,
}

impl Default for ColorClass {
    fn default() -> Self {
        Self::red()
    }
}

impl ColorClass {
    /// The red end-effector mark: hue 340°..18° (wrapping through 0°), S ≥ 0.35,
    /// V ≥ 40.
    ///
    /// Pure red and its shades and tints have hue 0°; orange (≈30°) and brown (≈20–30°,
    /// dark) stay out. S ≥ 0.35 rejects the grey background and the white highlight's
    /// core (which is then filled as a hole). V ≥ 40 keeps the shaded side of a sphere
    /// down to ≈ 25 % of a 200-level red at 0.8× lighting (40/(0.8·200)), with margin
    /// over the required 35 %.
    pub fn red() -> Self {
        Self {
            hue_min_deg: 340.0,
            hue_max_deg: 18.0,
            min_saturation: 0.35,
            min_value: 40,
        }
    }

    /// The yellow target ball: hue 42°..72°, S ≥ 0.35, V ≥ 40.
    ///
    /// A golden yellow (230, 200, 30) has hue 51°, 56° when clipped at 1.2× lighting;
    /// orange stays below ≈ 35°, so the boundary sits half way at 42°. Same S and V
    /// reasoning as for [`ColorClass::red`].
    pub fn yellow() -> Self {
        Self {
            hue_min_deg: 42.0,
            hue_max_deg: 72.0,
            min_saturation: 0.35,
            min_value: 40,
        }
    }

    /// Whether an RGB pixel passes this colour test (the slow, readable form; the same
    /// test as the integer one used by [`classify`]).
    pub fn contains(&self, rgb: [u8; 3]) -> bool {
        IntClass::new(self).test(rgb)
    }

    /// The centre of the hue range, degrees in [0, 360).
    pub fn hue_center_deg(&self) -> f64 {
        let (lo, mut hi) = (self.hue_min_deg, self.hue_max_deg);
        if hi < lo {
            hi += 360.0;
        }
        ((lo + hi) / 2.0).rem_euclid(360.0)
    }
}

/// Parameters of the marker detector, loadable from a `[vision]` TOML table; every
/// missing field takes its default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VisionConfig {
    /// Colour of the target P. Default: [`ColorClass::yellow`].
    pub target: ColorClass,
    /// Colour of the end-effector mark Q. Default: [`ColorClass::red`].
    pub end_effector: ColorClass,
    /// Smallest accepted blob, pixels. Default 50 (a disc of radius 4 px; the red
    /// mark is ≥ 8 px in radius, i.e. ≥ 200 px, in the working range).
    pub min_area_px: u32,
    /// Largest accepted blob, pixels. Default 40 000 (radius 113 px; the yellow ball is
    /// ≤ 60 px in radius, ≈ 11 300 px).
    pub max_area_px: u32,
    /// Smallest accepted roundness (see [`Blob::roundness`]). Default 0.7: a disc
    /// scores ≈ 1, a digitised or JPEG-compressed one ≥ 0.9, a half disc 0.5.
    pub min_roundness: f64,
    /// The frame is ambiguous when the second-largest candidate of a class has at least
    /// this fraction of the largest one's area. Default 0.5.
    pub ambiguity_ratio: f64,
    /// A blob whose bounding box comes within this many pixels of the image border is
    /// clipped (pixels with x < margin or x ≥ width − margin, same for y). Default 2.
    pub border_margin_px: u32,
    /// Weight boundary pixels by their estimated fractional membership (soft-edge
    /// centroid). Default true; false gives the plain binary-mask centroid.
    pub soft_edges: bool,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            target: ColorClass::yellow(),
            end_effector: ColorClass::red(),
            min_area_px: 50,
            max_area_px: 40_000,
            min_roundness: 0.7,
            ambiguity_ratio: 0.5,
            border_margin_px: 2,
            soft_edges: true,
        }
    }
}

/// One detected marker blob.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Sub-pixel centroid (pixel-centre convention), pixels.
    pub centroid: PixelUv,
    /// Area in pixels: the pixels passing the colour test plus the enclosed holes.
    pub area_px: u32,
    /// Smallest column of the blob.
    pub min_x: u32,
    /// Smallest row of the blob.
    pub min_y: u32,
    /// Largest column of the blob.
    pub max_x: u32,
    /// Largest row of the blob.
    pub max_y: u32,
    /// Moment-based roundness in [0, 1]: sqrt(λmin/λmax) × min(1, A / (4π sqrt(λmin
    /// λmax))), with λ the eigenvalues of the blob's second-moment matrix (each pixel
    /// counted as a unit square, i.e. +1/12 on the diagonal) and A its area. The first
    /// factor is the axis ratio of the equivalent ellipse, the second how well the
    /// pixels fill that ellipse (1 for any filled ellipse, smaller for rings and
    /// scattered pixels). 1 for a disc.
    pub roundness: f64,
    /// Confidence in [0, 1]: roundness × (1 − second/first) × min(1, A / (4 ×
    /// min_area_px)), where second/first is the area ratio of the runner-up candidate
    /// of the same class to this blob (0 when there is none). It falls for non-round,
    /// nearly ambiguous and small blobs.
    pub confidence: f64,
}

/// Why a marker could not be measured in one image.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MarkerError {
    /// No pixel group of the marker's colour passes the size and shape tests.
    #[error("not found")]
    NotFound,
    /// Blobs of the colour exist but all are below the minimum area.
    #[error("too small ({area_px} px)")]
    TooSmall {
        /// Area of the largest blob, pixels.
        area_px: u32,
    },
    /// Blobs of the right size exist but none is round enough.
    #[error("not round (roundness {roundness:.2})")]
    NotRound {
        /// Roundness of the largest such blob.
        roundness: f64,
    },
    /// The marker's blob reaches the image border (within the margin).
    #[error("clipped by the image border")]
    Clipped,
    /// Two or more candidates of similar size.
    #[error("ambiguous ({candidates} candidates)")]
    Ambiguous {
        /// Number of candidates whose area is within the ambiguity ratio of the best.
        candidates: usize,
    },
}

/// Which of the two markers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Marker {
    /// The target P (yellow ball).
    Target,
    /// The end-effector mark Q (red).
    EndEffector,
}

impl Marker {
    /// Both markers, target first.
    pub const BOTH: [Marker; 2] = [Marker::Target, Marker::EndEffector];

    /// "target" or "end-effector".
    pub fn name(self) -> &'static str {
        match self {
            Marker::Target => "target",
            Marker::EndEffector => "end-effector",
        }
    }
}

/// A frame pair that cannot be used, with which marker, which camera and why.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{} {reason} in {} image", marker.name(), side.name())]
pub struct FrameSkip {
    /// The marker that failed.
    pub marker: Marker,
    /// The camera in which it failed.
    pub side: Side,
    /// Why.
    pub reason: MarkerError,
}

/// The four blobs of a usable frame pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerDetections {
    /// Target P in the left image.
    pub target_left: Blob,
    /// Target P in the right image.
    pub target_right: Blob,
    /// End-effector Q in the left image.
    pub end_effector_left: Blob,
    /// End-effector Q in the right image.
    pub end_effector_right: Blob,
}

impl MarkerDetections {
    /// The four centroids as the measurement model's observation.
    pub fn pixels(&self) -> MarkerPixels {
        MarkerPixels {
            target: StereoPixels {
                left: self.target_left.centroid,
                right: self.target_right.centroid,
            },
            end_effector: StereoPixels {
                left: self.end_effector_left.centroid,
                right: self.end_effector_right.centroid,
            },
        }
    }

    /// The blob of one marker in one camera.
    pub fn blob(&self, marker: Marker, side: Side) -> &Blob {
        match (marker, side) {
            (Marker::Target, Side::Left) => &self.target_left,
            (Marker::Target, Side::Right) => &self.target_right,
            (Marker::EndEffector, Side::Left) => &self.end_effector_left,
            (Marker::EndEffector, Side::Right) => &self.end_effector_right,
        }
    }

    /// The smallest confidence of the four blobs.
    pub fn min_confidence(&self) -> f64 {
        [
            self.target_left.confidence,
            self.target_right.confidence,
            self.end_effector_left.confidence,
            self.end_effector_right.confidence,
        ]
        .into_iter()
        .fold(1.0, f64::min)
    }
}

// ---------------------------------------------------------------------------------
// Colour test, integer form.

/// Hue in units of 1/HUE_SCALE degree.
const HUE_SCALE: i32 = 16;
const HUE_FULL: i32 = 360 * HUE_SCALE;

/// ⌈2³² / d⌉ for d in 1..=255 (0 for d = 0): ⌊n / d⌋ = (n · RECIP[d]) >> 32 exactly for
/// 0 ≤ n < 2³² / 255 (with RECIP[d]·d = 2³² + e, e < d, the error n·e / (d·2³²) stays
/// below 1/d).
const RECIP: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut d = 1;
    while d < 256 {
        t[d] = (1u64 << 32).div_ceil(d as u64);
        d += 1;
    }
    t
};

/// A pixel's integer HSV: V = max, chroma C = max − min, hue in 1/HUE_SCALE degree
/// (HSV hue with the divisions truncated toward zero, as `i32` division does; 0 when C
/// = 0).
#[derive(Debug, Clone, Copy)]
struct IntHsv {
    max: i32,
    c: i32,
    h: i32,
}

impl IntHsv {
    #[inline]
    fn of([r, g, b]: [u8; 3]) -> Self {
        let (r, g, b) = (r as i32, g as i32, b as i32);
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        if c == 0 {
            return Self { max, c, h: 0 };
        }
        // n / c truncated toward zero, by the reciprocal table (|n| ≤ 960 · 255).
        let div = |n: i32| {
            let q = ((n.unsigned_abs() as u64 * RECIP[c as usize]) >> 32) as i32;
            if n < 0 { -q } else { q }
        };
        let h = if max == r {
            div(60 * HUE_SCALE * (g - b))
        } else if max == g {
            120 * HUE_SCALE + div(60 * HUE_SCALE * (b - r))
        } else {
            240 * HUE_SCALE + div(60 * HUE_SCALE * (r - g))
        };
        let h = if h < 0 { h + HUE_FULL } else { h };
        Self { max, c, h }
    }
}

/// A [`ColorClass`] turned into integer thresholds.
#[derive(Debug, Clone, Copy)]
struct IntClass {
    hue_lo: i32,
    hue_hi: i32,
    wraps: bool,
    /// min_saturation in 1/256 units: C·256 ≥ sat·V.
    sat256: i32,
    min_value: i32,
    /// Linear class-strength projection (see `strength`), ×1024.
    wr: i32,
    wg: i32,
    wb: i32,
}

impl IntClass {
    fn new(c: &ColorClass) -> Self {
        let h = |d: f64| ((d.rem_euclid(360.0)) * HUE_SCALE as f64).round() as i32;
        let (hue_lo, hue_hi) = (h(c.hue_min_deg), h(c.hue_max_deg));
        // Strength: the projection of the chroma vector (a, b) = (R − (G+B)/2,
        // √3/2 (G − B)) on the class's central hue direction. Linear in RGB, zero for
        // any grey, unchanged by adding white.
        let hc = c.hue_center_deg().to_radians();
        let (s, co) = hc.sin_cos();
        let k = 3f64.sqrt() / 2.0;
        let wr = co;
        let wg = -0.5 * co + k * s;
        let wb = -0.5 * co - k * s;
        Self {
            hue_lo,
            hue_hi,
            wraps: hue_lo > hue_hi,
            sat256: (c.min_saturation.clamp(0.0, 1.0) * 256.0).round() as i32,
            min_value: c.min_value as i32,
            wr: (wr * 1024.0).round() as i32,
            wg: (wg * 1024.0).round() as i32,
            wb: (wb * 1024.0).round() as i32,
        }
    }

    #[inline]
    fn test(&self, rgb: [u8; 3]) -> bool {
        self.test_hsv(&IntHsv::of(rgb))
    }

    /// The test as it was written before the fused pass (per class, with `i32`
    /// divisions); the same results as [`IntClass::test`]. Used by the reference
    /// pipeline only, so that it keeps the previous pipeline's cost.
    fn test_by_division(&self, [r, g, b]: [u8; 3]) -> bool {
        let (r, g, b) = (r as i32, g as i32, b as i32);
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        if max < self.min_value || c == 0 || c * 256 < self.sat256 * max {
            return false;
        }
        let h = if max == r {
            (60 * HUE_SCALE * (g - b)) / c
        } else if max == g {
            120 * HUE_SCALE + (60 * HUE_SCALE * (b - r)) / c
        } else {
            240 * HUE_SCALE + (60 * HUE_SCALE * (r - g)) / c
        };
        let h = if h < 0 { h + HUE_FULL } else { h };
        if self.wraps {
            h >= self.hue_lo || h <= self.hue_hi
        } else {
            h >= self.hue_lo && h <= self.hue_hi
        }
    }

    /// The test on a pixel's integer HSV.
    #[inline]
    fn test_hsv(&self, p: &IntHsv) -> bool {
        if p.max < self.min_value || p.c == 0 || p.c * 256 < self.sat256 * p.max {
            return false;
        }
        if self.wraps {
            p.h >= self.hue_lo || p.h <= self.hue_hi
        } else {
            p.h >= self.hue_lo && p.h <= self.hue_hi
        }
    }

    /// Class strength ×1024 (see `new`).
    #[inline]
    fn strength(&self, [r, g, b]: [u8; 3]) -> i32 {
        self.wr * r as i32 + self.wg * g as i32 + self.wb * b as i32
    }
}

/// One pass over the image: label 0 for no class, `1 + i` for the first class `i` of
/// `classes` that the pixel passes. At most 254 classes.
pub fn classify(image: &RgbImage, classes: &[&ColorClass]) -> GrayImage {
    let ints: Vec<IntClass> = classes.iter().take(254).map(|c| IntClass::new(c)).collect();
    let pre = Prefilter::new(&ints);
    let (w, h) = image.dimensions();
    let mut out = GrayImage::new(w, h);
    for (dst, px) in out.as_mut().iter_mut().zip(image.as_raw().chunks_exact(3)) {
        if pre.test(px[0], px[1], px[2]) {
            *dst = class_of(&ints, [px[0], px[1], px[2]]);
        }
    }
    out
}

/// [`classify`] as it was written before the fused pass: every class tested on every
/// pixel with `i32` divisions. The same output; the reference pipeline's first step.
fn classify_reference(image: &RgbImage, classes: &[&ColorClass]) -> GrayImage {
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

/// The boolean mask of one class, 255 where the colour test passes and 0 elsewhere
/// (for logging and inspection).
pub fn class_mask(image: &RgbImage, class: &ColorClass) -> GrayImage {
    let mut m = classify(image, &[class]);
    for p in m.as_mut() {
        *p = if *p != 0 { 255 } else { 0 };
    }
    m
}

// ---------------------------------------------------------------------------------
// Components and moments.

/// Raw moments of one connected component.
#[derive(Debug, Clone, Copy)]
struct Moments {
    class: u8,
    n: u64,
    sx: u64,
    sy: u64,
    sxx: u64,
    syy: u64,
    sxy: u64,
    min_x: u32,
    min_y: u32,
    max_x: u32,
    max_y: u32,
}

impl Moments {
    const EMPTY: Moments = Moments {
        class: 0,
        n: 0,
        sx: 0,
        sy: 0,
        sxx: 0,
        syy: 0,
        sxy: 0,
        min_x: u32::MAX,
        min_y: u32::MAX,
        max_x: 0,
        max_y: 0,
    };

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

    fn roundness(&self) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let n = self.n as f64;
        let mx = self.sx as f64 / n;
        let my = self.sy as f64 / n;
        let cxx = self.sxx as f64 / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy as f64 / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy as f64 / n - mx * my;
        roundness_from_cov(n, cxx, cyy, cxy)
    }

    fn touches_border(&self, w: u32, h: u32, margin: u32) -> bool {
        self.min_x < margin || self.min_y < margin || self.max_x + margin >= w || self.max_y + margin >= h
    }
}

/// See [`Blob::roundness`].
fn roundness_from_cov(area: f64, cxx: f64, cyy: f64, cxy: f64) -> f64 {
    let tr = cxx + cyy;
    let det = cxx * cyy - cxy * cxy;
    let disc = ((cxx - cyy).powi(2) / 4.0 + cxy * cxy).sqrt();
    let l1 = tr / 2.0 + disc;
    let l2 = tr / 2.0 - disc;
    if !(l1 > 0.0 && l2 > 0.0 && det > 0.0) {
        return 0.0;
    }
    let axis = (l2 / l1).sqrt();
    let fill = (area / (4.0 * std::f64::consts::PI * det.sqrt())).min(1.0);
    (axis * fill).clamp(0.0, 1.0)
}

/// Labelled components of one image with their moments.
struct Components {
    labels: image::ImageBuffer<Luma<u32>, Vec<u32>>,
    /// Indexed by component label (0 unused).
    moments: Vec<Moments>,
}

fn components(classes: &GrayImage) -> Components {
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

/// Where [`refine`] finds the pixels of a component.
#[derive(Clone, Copy)]
enum CompSource<'a> {
    /// A label image (the reference pipeline).
    Labels(&'a image::ImageBuffer<Luma<u32>, Vec<u32>>),
    /// Run-length segments (the fast pipeline).
    Runs(&'a Segmentation),
}

// ---------------------------------------------------------------------------------
// Fused pass: colour test, run-length encoding, run labelling, moments.

/// A horizontal run of pixels of one class on one row: columns `x0..x1`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    x1: u32,
    class: u8,
}

/// The run-length segmentation of one image.
struct Segmentation {
    /// All runs, in raster order.
    runs: Vec<Run>,
    /// Component label of each run (1-based, in order of first appearance).
    run_label: Vec<u32>,
    /// `runs[row_start[y]..row_start[y + 1]]` are the runs of row y (height + 1 entries).
    row_start: Vec<u32>,
    /// Indexed by component label (0 unused).
    moments: Vec<Moments>,
}

/// A cheap, division-free superset of the classes' colour tests: value at least the
/// smallest `min_value` and chroma c = max − min at least max >> `shift`, with 2^−shift
/// no larger than the smallest saturation threshold. Every pixel of any class passes it
/// (and almost no background pixel does); the exact test follows on those that pass.
#[derive(Debug, Clone, Copy)]
struct Prefilter {
    shift: u32,
    min_value: u8,
    /// The build of [`Prefilter::test_row`] to run.
    simd: Simd,
}

/// Byte masks of the pixel starts (byte offsets ≡ 0 mod 3) in an 8-byte word whose
/// first byte has offset ≡ `o` mod 3, indexed by o.
const PIXEL_START_MASKS: [u64; 3] = {
    let mut m = [0u64; 3];
    let mut o = 0;
    while o < 3 {
        let mut k = 0;
        while k < 8 {
            if (o + k) % 3 == 0 {
                m[o] |= 0xFF << (8 * k);
            }
            k += 1;
        }
        o += 1;
    }
    m
};

impl Prefilter {
    fn new(classes: &[IntClass]) -> Self {
        let sat256 = classes.iter().map(|c| c.sat256).min().unwrap_or(0).clamp(0, 256);
        // Smallest shift with sat256 · 2^shift ≥ 256: then c·256 ≥ sat256·max implies
        // c ≥ max / 2^shift ≥ max >> shift.
        let shift = (0..8).find(|&k| sat256 << k >= 256).unwrap_or(8);
        Self {
            shift,
            min_value: classes.iter().map(|c| c.min_value).min().unwrap_or(0).clamp(0, 255) as u8,
            simd: Simd::detect(),
        }
    }

    /// Whether a pixel may belong to a class.
    #[inline(always)]
    fn test(&self, r: u8, g: u8, b: u8) -> bool {
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        max >= self.min_value && c >= ((max as u32) >> self.shift) as u8
    }

    /// [`Prefilter::test`] at every byte offset i of an RGB row, on the bytes i, i + 1,
    /// i + 2, into `flags` (length ≥ row length − 2): contiguous u8 arithmetic, which the
    /// compiler vectorises. The offsets 3x are the pixels; the others are ignored.
    /// Returns whether any flag was set (a row without one needs no scan).
    #[inline]
    fn test_row(&self, row: &[u8], flags: &mut [u8]) -> bool {
        #[cfg(target_arch = "x86_64")]
        match self.simd {
            // SAFETY: the CPU supports AVX-512BW (checked at run time in `Simd::detect`).
            Simd::Avx512 => return unsafe { test_row_avx512(self, row, flags) },
            // SAFETY: the CPU supports AVX2 (checked at run time in `Simd::detect`).
            Simd::Avx2 => return unsafe { test_row_avx2(self, row, flags) },
            Simd::Portable => {}
        }
        self.test_row_portable(row, flags)
    }

    /// The row test with the shift as a constant (a u8 shift by a constant vectorises
    /// without widening to u16).
    #[inline(always)]
    fn test_row_portable(&self, row: &[u8], flags: &mut [u8]) -> bool {
        match self.shift {
            0 => self.test_row_k::<0>(row, flags),
            1 => self.test_row_k::<1>(row, flags),
            2 => self.test_row_k::<2>(row, flags),
            3 => self.test_row_k::<3>(row, flags),
            4 => self.test_row_k::<4>(row, flags),
            5 => self.test_row_k::<5>(row, flags),
            6 => self.test_row_k::<6>(row, flags),
            7 => self.test_row_k::<7>(row, flags),
            _ => self.test_row_k::<8>(row, flags),
        }
    }

    #[inline(always)]
    fn test_row_k<const K: u32>(&self, row: &[u8], flags: &mut [u8]) -> bool {
        let minv = self.min_value;
        let one = |a: u8, b: u8, c: u8| {
            let max = a.max(b).max(c);
            let min = a.min(b).min(c);
            // `max >> K` (K ≤ 8; a u8 shift by 8 would overflow).
            let need = if K >= 8 { 0 } else { max >> (K & 7) };
            ((max >= minv) & (max - min >= need)) as u8
        };
        let n = row.len().saturating_sub(2).min(flags.len());
        // Blocks of B offsets with fixed-size arrays, so that the loop has no bounds
        // checks and vectorises.
        const B: usize = 64;
        let mut i = 0;
        let mut any = 0u8;
        while i + B + 2 <= row.len() && i + B <= n {
            let Ok(win) = <&[u8; B + 2]>::try_from(&row[i..i + B + 2]) else {
                break;
            };
            let Ok(out) = <&mut [u8; B]>::try_from(&mut flags[i..i + B]) else {
                break;
            };
            let mut acc = 0u8;
            for k in 0..B {
                out[k] = one(win[k], win[k + 1], win[k + 2]);
                acc |= out[k];
            }
            any |= acc;
            i += B;
        }
        while i < n {
            flags[i] = one(row[i], row[i + 1], row[i + 2]);
            any |= flags[i];
            i += 1;
        }
        any != 0
    }
}

/// Which build of [`Prefilter::test_row`] the CPU can run (ordered: each needs more of
/// the CPU than the one before).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Simd {
    Portable,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx2,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    Avx512,
}

impl Simd {
    /// The best build for this CPU (feature detection is cached by the standard library).
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512bw") {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Portable
    }
}

/// [`Prefilter::test_row`]'s portable code compiled for AVX2 (32 bytes per operation).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn test_row_avx2(pre: &Prefilter, row: &[u8], flags: &mut [u8]) -> bool {
    pre.test_row_portable(row, flags)
}

/// [`Prefilter::test_row`]'s portable code compiled for AVX-512BW (64 bytes per
/// operation).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn test_row_avx512(pre: &Prefilter, row: &[u8], flags: &mut [u8]) -> bool {
    pre.test_row_portable(row, flags)
}

/// Calls `f(x)` for each pixel x whose flag (at byte offset 3x, see
/// [`Prefilter::test_row`]) is set, in increasing order.
#[inline]
fn for_each_flagged_pixel(flags: &[u8], width: usize, mut f: impl FnMut(usize)) {
    let flags = &flags[..flags.len().min(3 * width)];
    let mut chunks = flags.chunks_exact(8);
    let mut base = 0usize;
    for chunk in &mut chunks {
        let word = u64::from_le_bytes([
            chunk[0], chunk[1], chunk[2], chunk[3], chunk[4], chunk[5], chunk[6], chunk[7],
        ]);
        let mut word = word & PIXEL_START_MASKS[base % 3];
        while word != 0 {
            let k = (word.trailing_zeros() / 8) as usize;
            f((base + k) / 3);
            word &= !(0xFFu64 << (8 * k));
        }
        base += 8;
    }
    for (k, &v) in chunks.remainder().iter().enumerate() {
        if v != 0 && (base + k).is_multiple_of(3) {
            f((base + k) / 3);
        }
    }
}

/// The class label of a pixel: 0 for none, `1 + i` for the first class `i` it passes.
#[inline]
fn class_of(ints: &[IntClass], rgb: [u8; 3]) -> u8 {
    let hsv = IntHsv::of(rgb);
    for (i, c) in ints.iter().enumerate() {
        if c.test_hsv(&hsv) {
            return (i + 1) as u8;
        }
    }
    0
}

/// Appends the runs of one image row to `runs`. `flags` is a scratch buffer of the
/// row's length in bytes.
fn row_runs(row: &[u8], y: u32, ints: &[IntClass], pre: &Prefilter, flags: &mut [u8], runs: &mut Vec<Run>) {
    if !pre.test_row(row, flags) {
        return;
    }
    // The open run: (class, x0, x1).
    let mut open: Option<(u8, u32, u32)> = None;
    for_each_flagged_pixel(flags, row.len() / 3, |x| {
        let k = class_of(ints, [row[3 * x], row[3 * x + 1], row[3 * x + 2]]);
        let x = x as u32;
        match open {
            Some((c, _, ref mut x1)) if c == k && *x1 == x => *x1 = x + 1,
            _ => {
                if let Some((class, x0, x1)) = open.take() {
                    runs.push(Run { y, x0, x1, class });
                }
                if k != 0 {
                    open = Some((k, x, x + 1));
                }
            }
        }
    });
    if let Some((class, x0, x1)) = open {
        runs.push(Run { y, x0, x1, class });
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

/// Joins the sets of runs `a` and `b`; the root is the smaller index (the set's first
/// run in raster order).
fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

/// Σ k² for k in 0..m.
#[inline]
fn sum_sq_below(m: u64) -> u64 {
    if m == 0 { 0 } else { m * (m - 1) * (2 * m - 1) / 6 }
}

impl Moments {
    /// Adds the pixels of a run (closed-form sums).
    #[inline]
    fn add_run(&mut self, run: &Run) {
        let (x0, x1, y) = (run.x0 as u64, run.x1 as u64, run.y as u64);
        let n = x1 - x0;
        let sx = (x0 + x1 - 1) * n / 2;
        self.n += n;
        self.sx += sx;
        self.sy += y * n;
        self.sxx += sum_sq_below(x1) - sum_sq_below(x0);
        self.syy += y * y * n;
        self.sxy += y * sx;
        self.min_x = self.min_x.min(run.x0);
        self.max_x = self.max_x.max(run.x1 - 1);
        self.min_y = self.min_y.min(run.y);
        self.max_y = self.max_y.max(run.y);
    }
}

/// The fused pass: colour test of every pixel (division-free prefilter, the exact
/// integer hue test only on saturated pixels), run-length segments per class and row,
/// 8-connected labelling of the runs by union-find, moments per component from the runs.
/// Components and moments are identical to those of [`components`] on [`classify`]'s
/// output.
fn segment(image: &RgbImage, classes: &[&ColorClass]) -> Segmentation {
    let ints: Vec<IntClass> = classes.iter().take(254).map(|c| IntClass::new(c)).collect();
    let pre = Prefilter::new(&ints);
    let (w, h) = image.dimensions();
    let stride = 3 * w as usize;
    let mut flags = vec![0u8; stride];
    let mut runs: Vec<Run> = Vec::new();
    let mut row_start: Vec<u32> = Vec::with_capacity(h as usize + 1);
    let mut parent: Vec<u32> = Vec::new();
    let mut prev = 0..0usize;
    for (y, row) in image.as_raw().chunks_exact(stride.max(1)).take(h as usize).enumerate() {
        let start = runs.len();
        row_start.push(start as u32);
        row_runs(row, y as u32, &ints, &pre, &mut flags, &mut runs);
        let cur = start..runs.len();
        parent.extend(cur.clone().map(|i| i as u32));
        // 8-connectivity between rows: [a, b) on row y − 1 touches [c, d) on row y iff
        // a ≤ d and c ≤ b.
        let mut p = prev.start;
        for i in cur.clone() {
            let r = runs[i];
            while p < prev.end && runs[p].x1 < r.x0 {
                p += 1;
            }
            let mut j = p;
            while j < prev.end && runs[j].x0 <= r.x1 {
                if runs[j].class == r.class {
                    union(&mut parent, j as u32, i as u32);
                }
                j += 1;
            }
        }
        prev = cur;
    }
    row_start.push(runs.len() as u32);
    // Labels in order of first appearance; the root of a set is its first run.
    let mut moments = vec![Moments::EMPTY];
    let mut run_label = vec![0u32; runs.len()];
    for i in 0..runs.len() {
        let root = find(&mut parent, i as u32) as usize;
        let label = if root == i {
            moments.push(Moments {
                class: runs[i].class,
                ..Moments::EMPTY
            });
            (moments.len() - 1) as u32
        } else {
            run_label[root]
        };
        run_label[i] = label;
        moments[label as usize].add_run(&runs[i]);
    }
    Segmentation {
        runs,
        run_label,
        row_start,
        moments,
    }
}

// ---------------------------------------------------------------------------------
// Selection and refinement.

fn select(
    image: &RgbImage,
    moments: &[Moments],
    source: CompSource<'_>,
    class_label: u8,
    class: &ColorClass,
    cfg: &VisionConfig,
) -> Result<Blob, MarkerError> {
    let (w, h) = image.dimensions();
    let mut largest_small: u32 = 0;
    let mut best_not_round: Option<(u64, f64)> = None;
    let mut largest_clipped: u64 = 0;
    // (label, area, roundness, score)
    let mut cands: Vec<(u32, u64, f64, f64)> = Vec::new();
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
        cands.push((label as u32, m.n, r, m.n as f64 * r * r));
    }
    cands.sort_by(|a, b| b.3.total_cmp(&a.3));
    let Some(&(best_label, best_area, _, _)) = cands.first() else {
        return Err(if largest_clipped > 0 {
            MarkerError::Clipped
        } else if let Some((_, roundness)) = best_not_round {
            MarkerError::NotRound { roundness }
        } else if largest_small > 0 {
            MarkerError::TooSmall { area_px: largest_small }
        } else {
            MarkerError::NotFound
        });
    };
    if largest_clipped > best_area {
        return Err(MarkerError::Clipped);
    }
    let thresh = cfg.ambiguity_ratio * best_area as f64;
    let similar = cands.iter().filter(|c| c.1 as f64 >= thresh).count();
    if similar > 1 {
        return Err(MarkerError::Ambiguous { candidates: similar });
    }
    let second = cands
        .iter()
        .skip(1)
        .map(|c| c.1)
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

/// Hole filling and soft-edge centroid of one component.
fn refine(
    image: &RgbImage,
    source: CompSource<'_>,
    label: u32,
    m: &Moments,
    class: &IntClass,
    cfg: &VisionConfig,
) -> Blob {
    let (w, h) = image.dimensions();
    // Working window: the bounding box grown by PAD (clamped to the image).
    const PAD: u32 = 3;
    let x0 = m.min_x.saturating_sub(PAD);
    let y0 = m.min_y.saturating_sub(PAD);
    let x1 = (m.max_x + PAD).min(w - 1);
    let y1 = (m.max_y + PAD).min(h - 1);
    let ww = (x1 - x0 + 1) as usize;
    let wh = (y1 - y0 + 1) as usize;
    let idx = |x: u32, y: u32| (y - y0) as usize * ww + (x - x0) as usize;

    // inside: 1 = component pixel, 2 = hole, 0 = outside (reached from the window
    // border without crossing the component).
    // Provisionally 2 (not component), then 1 on the component's pixels.
    let mut inside = vec![2u8; ww * wh];
    match source {
        CompSource::Labels(labels) => {
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if labels.get_pixel(x, y)[0] == label {
                        inside[idx(x, y)] = 1;
                    }
                }
            }
        }
        CompSource::Runs(seg) => {
            // The component's runs lie inside its bounding box, hence in the window.
            let rows = seg.row_start[m.min_y as usize] as usize..seg.row_start[m.max_y as usize + 1] as usize;
            for (run, &l) in seg.runs[rows.clone()].iter().zip(&seg.run_label[rows]) {
                if l == label {
                    let i = idx(run.x0, run.y);
                    inside[i..i + (run.x1 - run.x0) as usize].fill(1);
                }
            }
        }
    }
    let mut stack: Vec<(u32, u32)> = Vec::new();
    // Seeds: the window's border pixels outside the component (each once).
    let border = (x0..=x1)
        .flat_map(|x| [(x, y0), (x, y1)])
        .chain((y0 + 1..y1).flat_map(|y| [(x0, y), (x1, y)]));
    for (x, y) in border {
        if inside[idx(x, y)] == 2 {
            inside[idx(x, y)] = 0;
            stack.push((x, y));
        }
    }
    // 4-connected flood of the outside (the component is 8-connected).
    while let Some((x, y)) = stack.pop() {
        let mut visit = |nx: u32, ny: u32| {
            let i = idx(nx, ny);
            if inside[i] == 2 {
                inside[i] = 0;
                stack.push((nx, ny));
            }
        };
        if x > x0 {
            visit(x - 1, y);
        }
        if x < x1 {
            visit(x + 1, y);
        }
        if y > y0 {
            visit(x, y - 1);
        }
        if y < y1 {
            visit(x, y + 1);
        }
    }

    // The window's pixels and class strengths, row-major.
    let mut win_px: Vec<[u8; 3]> = Vec::with_capacity(ww * wh);
    for y in y0..=y1 {
        let start = 3 * (y as usize * w as usize + x0 as usize);
        let row = &image.as_raw()[start..start + 3 * ww];
        win_px.extend(row.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
    }
    let win_st: Vec<i32> = win_px.iter().map(|&p| class.strength(p)).collect();
    let strength = |x: u32, y: u32| win_st[idx(x, y)];
    let is_in = |x: u32, y: u32| inside[idx(x, y)] != 0;

    // Kind of each window pixel: PURE_OUT, BAND_OUT (outside with an inside
    // 8-neighbour), BAND_IN (inside with an outside 8-neighbour), PURE_IN. The 3×3
    // neighbourhood (clamped to the window) is tested separably: first whether any /
    // all of the three pixels of each row segment are inside, then over three rows.
    const PURE_OUT: u8 = 0;
    const BAND_OUT: u8 = 1;
    const BAND_IN: u8 = 2;
    const PURE_IN: u8 = 3;
    // Row pass: of each pixel's horizontal 3-segment (clamped), whether any / all of
    // its pixels are inside (bytes 0/1, branch-free).
    let is_in_b: Vec<u8> = inside.iter().map(|&v| (v != 0) as u8).collect();
    let mut h_any = vec![0u8; ww * wh];
    let mut h_all = vec![0u8; ww * wh];
    for ((row, any), all) in is_in_b
        .chunks_exact(ww)
        .zip(h_any.chunks_exact_mut(ww))
        .zip(h_all.chunks_exact_mut(ww))
    {
        for c in 0..ww {
            let (l, r) = (row[c.saturating_sub(1)], row[(c + 1).min(ww - 1)]);
            any[c] = l | row[c] | r;
            all[c] = l & row[c] & r;
        }
    }
    // Column pass over three rows (clamped) and the kind.
    let mut kind = vec![PURE_OUT; ww * wh];
    for r in 0..wh {
        let (ra, rb) = (r.saturating_sub(1) * ww, (r + 1).min(wh - 1) * ww);
        let rc = r * ww;
        for c in 0..ww {
            let any_in = h_any[ra + c] | h_any[rc + c] | h_any[rb + c];
            let all_in = h_all[ra + c] & h_all[rc + c] & h_all[rb + c];
            let here = is_in_b[rc + c];
            kind[rc + c] = match (here != 0, all_in != 0, any_in != 0) {
                (true, true, _) => PURE_IN,
                (true, false, _) => BAND_IN,
                (false, _, true) => BAND_OUT,
                (false, _, false) => PURE_OUT,
            };
        }
    }

    // Fractional membership of a band pixel by two-colour unmixing: the pixel is
    // modelled as β·c_in + (1 − α)·c_out (least squares in RGB), with c_in the strongest
    // (by class strength) pure-inside component pixel of its 5×5 neighbourhood, taken
    // as the marker's colour up to an unknown shading factor (hence the free β), and
    // c_out the weakest pure-outside pixel of the same neighbourhood (the local
    // background, or the other marker where they touch). α is clamped to [0, 1].
    // Candidate strengths: of the pure-inside component pixels for c_in (i32::MIN
    // elsewhere), of the pure-outside pixels for c_out (i32::MAX elsewhere).
    let in_s: Vec<i32> = (0..ww * wh)
        .map(|i| {
            if kind[i] == PURE_IN && inside[i] == 1 {
                win_st[i]
            } else {
                i32::MIN
            }
        })
        .collect();
    let out_s: Vec<i32> = (0..ww * wh)
        .map(|i| if kind[i] == PURE_OUT { win_st[i] } else { i32::MAX })
        .collect();
    let alpha = |x: u32, y: u32| -> Option<f64> {
        // The first strongest / weakest in raster order over the clamped 5×5.
        let (mut best_in, mut c_in) = (i32::MIN, None);
        let (mut best_out, mut c_out) = (i32::MAX, None);
        let (xa, xb) = (
            (x.saturating_sub(2).max(x0) - x0) as usize,
            ((x + 2).min(x1) - x0) as usize,
        );
        for yy in y.saturating_sub(2).max(y0)..=(y + 2).min(y1) {
            let r0 = (yy - y0) as usize * ww;
            for (k, (&si, &so)) in in_s[r0 + xa..=r0 + xb]
                .iter()
                .zip(&out_s[r0 + xa..=r0 + xb])
                .enumerate()
            {
                if si > best_in {
                    best_in = si;
                    c_in = Some(r0 + xa + k);
                }
                if so < best_out {
                    best_out = so;
                    c_out = Some(r0 + xa + k);
                }
            }
        }
        let (c_in, c_out) = (c_in.map(|i| ((), win_px[i])), c_out.map(|i| ((), win_px[i])));
        let (_, ci) = c_in?;
        let (_, co) = c_out?;
        let p = win_px[idx(x, y)];
        let f = |c: [u8; 3]| [c[0] as f64, c[1] as f64, c[2] as f64];
        let (c, o, p) = (f(ci), f(co), f(p));
        let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (cc, co_, oo) = (dot(&c, &c), dot(&c, &o), dot(&o, &o));
        let det = cc * oo - co_ * co_;
        // The two colours must not be (nearly) parallel: sin² of their angle ≥ 0.05.
        if det.is_nan() || det <= 0.05 * cc * oo {
            return None;
        }
        let gamma = (cc * dot(&o, &p) - co_ * dot(&c, &p)) / det;
        Some((1.0 - gamma).clamp(0.0, 1.0))
    };
    // Fallback when a band pixel has no pure pixel of one kind nearby: the class
    // strength relative to the strongest inside pixel of the 5×5 neighbourhood.
    let strength_ratio = |x: u32, y: u32| -> Option<f64> {
        let mut sref = 0i32;
        for yy in y.saturating_sub(2).max(y0)..=(y + 2).min(y1) {
            for xx in x.saturating_sub(2).max(x0)..=(x + 2).min(x1) {
                if inside[idx(xx, yy)] == 1 {
                    sref = sref.max(strength(xx, yy));
                }
            }
        }
        (sref > 0).then(|| (strength(x, y) as f64 / sref as f64).clamp(0.0, 1.0))
    };

    let (mut sw, mut swx, mut swy) = (0.0f64, 0.0f64, 0.0f64);
    let (mut bsx, mut bsy) = (0.0f64, 0.0f64);
    let (mut sxx, mut syy, mut sxy) = (0.0f64, 0.0f64, 0.0f64);
    let mut area = 0u32;
    let (mut bx0, mut by0, mut bx1, mut by1) = (u32::MAX, u32::MAX, 0u32, 0u32);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let here = is_in(x, y);
            if here {
                // Moments for area, bounding box and roundness: binary, holes filled.
                area += 1;
                bx0 = bx0.min(x);
                by0 = by0.min(y);
                bx1 = bx1.max(x);
                by1 = by1.max(y);
                let (fx, fy) = (x as f64, y as f64);
                bsx += fx;
                bsy += fy;
                sxx += fx * fx;
                syy += fy * fy;
                sxy += fx * fy;
            }
            let k = kind[idx(x, y)];
            let binary = if here { 1.0 } else { 0.0 };
            let wgt = if !cfg.soft_edges || k == PURE_IN || k == PURE_OUT {
                binary
            } else if inside[idx(x, y)] == 2 {
                1.0 // a hole pixel (highlight) at the rim
            } else {
                alpha(x, y).or_else(|| strength_ratio(x, y)).unwrap_or(binary)
            };
            if wgt > 0.0 {
                sw += wgt;
                swx += wgt * x as f64;
                swy += wgt * y as f64;
            }
        }
    }
    // Binary centroid of the filled mask, for the covariance (area ≥ 1: the
    // component is not empty).
    let n = area.max(1) as f64;
    let (bmx, bmy) = (bsx / n, bsy / n);
    let cxx = sxx / n - bmx * bmx + 1.0 / 12.0;
    let cyy = syy / n - bmy * bmy + 1.0 / 12.0;
    let cxy = sxy / n - bmx * bmy;
    let centroid = if sw > 0.0 {
        PixelUv::new(swx / sw, swy / sw)
    } else {
        PixelUv::new(bmx, bmy)
    };
    Blob {
        centroid,
        area_px: area,
        min_x: bx0,
        min_y: by0,
        max_x: bx1,
        max_y: by1,
        roundness: roundness_from_cov(n, cxx, cyy, cxy),
        confidence: 0.0,
    }
}

/// Detects the marker of colour `class` in `image`: colour test, connected components,
/// candidates filtered by area and roundness, the best by size × roundness², and its
/// sub-pixel centroid (see the module documentation).
pub fn detect_marker(image: &RgbImage, class: &ColorClass, cfg: &VisionConfig) -> Result<Blob, MarkerError> {
    if image.width() == 0 || image.height() == 0 {
        return Err(MarkerError::NotFound);
    }
    let seg = segment(image, &[class]);
    select(image, &seg.moments, CompSource::Runs(&seg), 1, class, cfg)
}

/// Both markers in one image (one colour pass, one labelling): (target, end-effector).
pub fn detect_both(image: &RgbImage, cfg: &VisionConfig) -> (Result<Blob, MarkerError>, Result<Blob, MarkerError>) {
    if image.width() == 0 || image.height() == 0 {
        return (Err(MarkerError::NotFound), Err(MarkerError::NotFound));
    }
    let seg = segment(image, &[&cfg.target, &cfg.end_effector]);
    let source = CompSource::Runs(&seg);
    (
        select(image, &seg.moments, source, 1, &cfg.target, cfg),
        select(image, &seg.moments, source, 2, &cfg.end_effector, cfg),
    )
}

/// The fused pass of [`detect_both`] alone (colour test, runs, labelling, moments),
/// without selection and refinement: (number of runs, number of components). For the
/// benchmarks' stage breakdown.
#[doc(hidden)]
pub fn segment_only(image: &RgbImage, cfg: &VisionConfig) -> (usize, usize) {
    let seg = segment(image, &[&cfg.target, &cfg.end_effector]);
    (seg.runs.len(), seg.moments.len() - 1)
}

/// [`detect_both`] by the reference pipeline, the one before the fused pass: the
/// per-pixel colour test into a label image (as [`classify`] was written, with `i32`
/// divisions), imageproc's `connected_components`, a moments pass over the label
/// image, then the same selection and refinement. Same results as [`detect_both`],
/// several times slower; kept as the in-process baseline of the benchmarks and as the
/// oracle of the tests.
#[doc(hidden)]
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
        select(image, &comps.moments, source, 1, &cfg.target, cfg),
        select(image, &comps.moments, source, 2, &cfg.end_effector, cfg),
    )
}

/// Detects both markers in both images. On failure, the first failure in the order
/// left target, left end-effector, right target, right end-effector, e.g. "target not
/// found in left image" or "end-effector ambiguous (2 candidates) in right image".
pub fn detect_markers(left: &RgbImage, right: &RgbImage, cfg: &VisionConfig) -> Result<MarkerDetections, FrameSkip> {
    let skip = |marker, side| move |reason| FrameSkip { marker, side, reason };
    let (tl, el) = detect_both(left, cfg);
    let tl = tl.map_err(skip(Marker::Target, Side::Left))?;
    let el = el.map_err(skip(Marker::EndEffector, Side::Left))?;
    let (tr, er) = detect_both(right, cfg);
    let tr = tr.map_err(skip(Marker::Target, Side::Right))?;
    let er = er.map_err(skip(Marker::EndEffector, Side::Right))?;
    Ok(MarkerDetections {
        target_left: tl,
        target_right: tr,
        end_effector_left: el,
        end_effector_right: er,
    })
}
