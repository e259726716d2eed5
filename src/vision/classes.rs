//! The colour classes of the two markers: [`ColorClass`] (an HSV test) and its presets per
//! colour name, the detector's [`VisionConfig`] and its mapping onto a recording's marker
//! colours, the classes' integer form used per pixel, and [`classify`] / [`class_mask`],
//! the per-pixel class labels for logging and inspection.

use image::{GrayImage, RgbImage};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::Marker;
use super::interlace::Interlace;
use super::prefilter::Prefilter;

/// The marker colours a recording may name in its `markers` (case and surrounding spaces
/// ignored), each with its preset class ([`ColorClass::preset`]).
pub const MARKER_COLOURS: [&str; 4] = ["red", "yellow", "green", "blue"];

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
#[serde(default, deny_unknown_fields)]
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

    /// A green marker: hue 90°..150°, S ≥ 0.35, V ≥ 40.
    ///
    /// Pure green is 120°; the range is ±30° about it, clear of yellow (≤ 72°) with the
    /// yellow-greens of 72°..90° in neither, and of cyan (180°). Same S and V reasoning
    /// as for [`ColorClass::red`].
    pub fn green() -> Self {
        Self {
            hue_min_deg: 90.0,
            hue_max_deg: 150.0,
            min_saturation: 0.35,
            min_value: 40,
        }
    }

    /// A blue marker: hue 200°..260°, S ≥ 0.35, V ≥ 40.
    ///
    /// Pure blue is 240° and a typical blue paint (40, 70, 200) 229°; the range stops
    /// short of cyan (180°) and of violet and purple (≥ 270°). Same S and V reasoning as
    /// for [`ColorClass::red`].
    pub fn blue() -> Self {
        Self {
            hue_min_deg: 200.0,
            hue_max_deg: 260.0,
            min_saturation: 0.35,
            min_value: 40,
        }
    }

    /// The preset class of a marker colour name of [`MARKER_COLOURS`] (case and
    /// surrounding spaces ignored); `None` for any other name.
    pub fn preset(colour: &str) -> Option<Self> {
        match colour.trim().to_ascii_lowercase().as_str() {
            "red" => Some(Self::red()),
            "yellow" => Some(Self::yellow()),
            "green" => Some(Self::green()),
            "blue" => Some(Self::blue()),
            _ => None,
        }
    }

    /// Whether an RGB pixel passes this colour test (the slow, readable form; the same
    /// test as the integer one used by [`classify`]).
    pub fn contains(&self, rgb: [u8; 3]) -> bool {
        IntClass::new(self).test(rgb)
    }

    /// The name of the colour at the centre of the hue range, for skip reasons
    /// ("ambiguous: 2 round red candidates"): red (hue ≥ 330° or < 15°), orange (< 42°),
    /// yellow (< 80°), green (< 165°), cyan (< 195°), blue (< 265°), else magenta. The
    /// four presets are named by their own names.
    pub fn colour_name(&self) -> &'static str {
        match self.hue_center_deg() {
            h if !(15.0..330.0).contains(&h) => "red",
            h if h < 42.0 => "orange",
            h if h < 80.0 => "yellow",
            h if h < 165.0 => "green",
            h if h < 195.0 => "cyan",
            h if h < 265.0 => "blue",
            _ => "magenta",
        }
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

/// A `[vision.target]` or `[vision.end_effector]` table as a configuration file gives
/// it: every field optional, each missing one taken from a base class
/// ([`ColorClassTable::over`]).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorClassTable {
    /// `hue_min_deg`, when given.
    pub hue_min_deg: Option<f64>,
    /// `hue_max_deg`, when given.
    pub hue_max_deg: Option<f64>,
    /// `min_saturation`, when given.
    pub min_saturation: Option<f64>,
    /// `min_value`, when given.
    pub min_value: Option<u8>,
}

impl ColorClassTable {
    /// `base` with the fields this table gives in place of its own.
    pub fn over(&self, base: ColorClass) -> ColorClass {
        ColorClass {
            hue_min_deg: self.hue_min_deg.unwrap_or(base.hue_min_deg),
            hue_max_deg: self.hue_max_deg.unwrap_or(base.hue_max_deg),
            min_saturation: self.min_saturation.unwrap_or(base.min_saturation),
            min_value: self.min_value.unwrap_or(base.min_value),
        }
    }
}

/// The two marker tables of a configuration file as given (both empty when the
/// configuration was not read from one).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MarkerTables {
    /// `[vision.target]`.
    pub target: ColorClassTable,
    /// `[vision.end_effector]`.
    pub end_effector: ColorClassTable,
}

/// Why a recording's marker colours cannot be mapped onto the colour classes.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MarkerColourError {
    /// A colour without a preset class.
    #[error(
        "markers.{} {colour:?} is not a supported marker colour (supported: {})",
        marker.key(),
        MARKER_COLOURS.join(", ")
    )]
    Unsupported {
        /// Which marker names it.
        marker: Marker,
        /// The name, as the recording gives it.
        colour: String,
    },
    /// Both markers name the same colour: one class cannot tell them apart.
    #[error("markers.target and markers.end_effector are both {colour:?}: the two markers need different colours")]
    Same {
        /// The colour.
        colour: String,
    },
}

/// Parameters of the marker detector, loadable from a `[vision]` TOML table; every
/// missing field takes its default, and an unknown one is refused.
///
/// The two marker classes are those of the paper's set-up (yellow target, red
/// end-effector mark); [`VisionConfig::for_marker_colours`] maps them onto the colours a
/// recording names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "VisionFile")]
pub struct VisionConfig {
    /// Colour of the target P. Default: [`ColorClass::yellow`]; a partial table fills
    /// its missing fields from it.
    pub target: ColorClass,
    /// Colour of the end-effector mark Q. Default: [`ColorClass::red`]; a partial table
    /// fills its missing fields from it.
    pub end_effector: ColorClass,
    /// Smallest accepted blob, pixels. Default 50 (a disc of radius 4 px; the red
    /// mark is ≥ 8 px in radius, i.e. ≥ 200 px, in the working range).
    pub min_area_px: u32,
    /// Largest accepted blob, pixels. Default 40 000 (radius 113 px; the yellow ball is
    /// ≤ 60 px in radius, ≈ 11 300 px).
    pub max_area_px: u32,
    /// Smallest accepted roundness (see [`crate::vision::Blob::roundness`]). Default 0.7: a disc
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
    /// How a boundary pixel's membership is unmixed (with `soft_edges`). Default
    /// [`EdgeUnmixing::Auto`].
    pub edge_unmixing: EdgeUnmixing,
    /// Whether the frames are interlaced (`"auto"`, `true`, `false`). Default `"auto"`:
    /// an image whose mark's two fields are apart (filmed while it moves) is measured per
    /// field, at the frame's mid time; `true` measures every image per field, `false`
    /// never looks (see [`crate::vision::Interlace`]).
    pub interlaced: Interlace,
    /// The `[vision.target]` and `[vision.end_effector]` tables as the file gave them
    /// (empty by default): laid over another colour's preset when a recording names one.
    #[serde(skip)]
    pub tables: MarkerTables,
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
            edge_unmixing: EdgeUnmixing::Auto,
            interlaced: Interlace::Auto,
            tables: MarkerTables::default(),
        }
    }
}

impl VisionConfig {
    /// This configuration for a recording whose `markers` name `target` and
    /// `end_effector` (names of [`MARKER_COLOURS`]).
    ///
    /// A marker of its default colour (yellow target, red end-effector) keeps its class
    /// as it is. A marker of another colour takes that colour's preset, with the fields
    /// its `[vision.target]` / `[vision.end_effector]` table gave laid over it: the
    /// recording chooses the colour, the configuration's tweaks still apply. So a
    /// recording with the colours swapped segments the target with the red class and the
    /// end-effector with the yellow one. (A class set in code rather than read from a
    /// file has no table: it stands for its marker's default colour only.)
    pub fn for_marker_colours(&self, target: &str, end_effector: &str) -> Result<Self, MarkerColourError> {
        let class = |marker: Marker, colour: &str, current: &ColorClass, table: &ColorClassTable| {
            let preset = ColorClass::preset(colour).ok_or_else(|| MarkerColourError::Unsupported {
                marker,
                colour: colour.to_string(),
            })?;
            Ok(if preset == marker.default_class() {
                current.clone()
            } else {
                table.over(preset)
            })
        };
        let mut out = self.clone();
        out.target = class(Marker::Target, target, &self.target, &self.tables.target)?;
        out.end_effector = class(
            Marker::EndEffector,
            end_effector,
            &self.end_effector,
            &self.tables.end_effector,
        )?;
        if ColorClass::preset(target) == ColorClass::preset(end_effector) {
            return Err(MarkerColourError::Same {
                colour: target.to_string(),
            });
        }
        Ok(out)
    }
}

/// How the soft-edge centroid unmixes a boundary pixel into marker and background
/// (`edge_unmixing` in `[vision]`: "auto", "rgb" or "luma").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EdgeUnmixing {
    /// Luma where the marker's chroma looks subsampled (4:2:0 JPEG) and its luma
    /// contrast allows, RGB elsewhere; the test is made per marker and view.
    #[default]
    Auto,
    /// RGB everywhere (two colours and a free shading factor): right for full-resolution
    /// chroma.
    Rgb,
    /// Luma wherever its contrast allows: for images known to have subsampled chroma.
    Luma,
}

/// The `[vision]` table as a file gives it; [`VisionConfig`] is made from it, keeping the
/// marker tables.
#[derive(Deserialize)]
#[serde(default, deny_unknown_fields)]
struct VisionFile {
    target: ColorClassTable,
    end_effector: ColorClassTable,
    min_area_px: u32,
    max_area_px: u32,
    min_roundness: f64,
    ambiguity_ratio: f64,
    border_margin_px: u32,
    soft_edges: bool,
    edge_unmixing: EdgeUnmixing,
    interlaced: Interlace,
}

impl Default for VisionFile {
    fn default() -> Self {
        let d = VisionConfig::default();
        Self {
            target: ColorClassTable::default(),
            end_effector: ColorClassTable::default(),
            min_area_px: d.min_area_px,
            max_area_px: d.max_area_px,
            min_roundness: d.min_roundness,
            ambiguity_ratio: d.ambiguity_ratio,
            border_margin_px: d.border_margin_px,
            soft_edges: d.soft_edges,
            edge_unmixing: d.edge_unmixing,
            interlaced: d.interlaced,
        }
    }
}

impl From<VisionFile> for VisionConfig {
    /// Each marker table over that marker's own default class (not another marker's).
    fn from(f: VisionFile) -> Self {
        Self {
            target: f.target.over(ColorClass::yellow()),
            end_effector: f.end_effector.over(ColorClass::red()),
            min_area_px: f.min_area_px,
            max_area_px: f.max_area_px,
            min_roundness: f.min_roundness,
            ambiguity_ratio: f.ambiguity_ratio,
            border_margin_px: f.border_margin_px,
            soft_edges: f.soft_edges,
            edge_unmixing: f.edge_unmixing,
            interlaced: f.interlaced,
            tables: MarkerTables {
                target: f.target,
                end_effector: f.end_effector,
            },
        }
    }
}

/// Hue in units of 1/HUE_SCALE degree.
pub(super) const HUE_SCALE: i32 = 16;
pub(super) const HUE_FULL: i32 = 360 * HUE_SCALE;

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
pub(super) struct IntHsv {
    pub(super) max: i32,
    pub(super) c: i32,
    pub(super) h: i32,
}

impl IntHsv {
    #[inline]
    pub(super) fn of([r, g, b]: [u8; 3]) -> Self {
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
pub(super) struct IntClass {
    pub(super) hue_lo: i32,
    pub(super) hue_hi: i32,
    pub(super) wraps: bool,
    /// min_saturation in 1/256 units: C·256 ≥ sat·V.
    pub(super) sat256: i32,
    pub(super) min_value: i32,
    /// Linear class-strength projection (see `strength`), ×1024.
    pub(super) wr: i32,
    pub(super) wg: i32,
    pub(super) wb: i32,
}

impl IntClass {
    pub(super) fn new(c: &ColorClass) -> Self {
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
    /// The test on a pixel's integer HSV.
    #[inline]
    pub(super) fn test_hsv(&self, p: &IntHsv) -> bool {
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
    pub(super) fn strength(&self, [r, g, b]: [u8; 3]) -> i32 {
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

/// The boolean mask of one class, 255 where the colour test passes and 0 elsewhere
/// (for logging and inspection).
pub fn class_mask(image: &RgbImage, class: &ColorClass) -> GrayImage {
    let mut m = classify(image, &[class]);
    for p in m.as_mut() {
        *p = if *p != 0 { 255 } else { 0 };
    }
    m
}

/// The class label of a pixel: 0 for none, `1 + i` for the first class `i` it passes.
#[inline]
pub(super) fn class_of(ints: &[IntClass], rgb: [u8; 3]) -> u8 {
    let hsv = IntHsv::of(rgb);
    for (i, c) in ints.iter().enumerate() {
        if c.test_hsv(&hsv) {
            return (i + 1) as u8;
        }
    }
    0
}
