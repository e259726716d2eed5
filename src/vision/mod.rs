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
//!    of imageproc's labelling of the label image (the reference pipeline of the tests
//!    and benchmarks).
//! 4. Per class: candidates filtered by area, border, roundness and the fill of their
//!    enclosing circle (a region touching the border or not a filled disc never
//!    competes), scored by size × roundness², the best few refined; in a stereo pair the
//!    (left, right) blobs of each marker are then chosen jointly (same row, same size,
//!    plausible disparity), the frame skipped when that choice is ambiguous, occluded,
//!    clipped or has no consistent pair. An image whose marks are combed (an
//!    interlaced frame filmed while the mark moves: its two fields 20 ms apart) is
//!    measured per field, each mark at the frame's mid time (`interlace`; `[vision]
//!    interlaced`).
//! 5. Refinement of each kept candidate: holes (the white specular highlight) are
//!    filled, and the centroid is computed with fractional (soft-edge) weights on the
//!    one-pixel band either side of the mask's boundary, so that anti-aliased edges,
//!    shading and the colour threshold do not bias it. The weight of a band pixel is
//!    its membership α from a two-colour unmixing p ≈ β·c_in + (1 − α)·c_out against
//!    the nearby marker colour (free scale β, so shading does not matter) and the
//!    nearby background (or the other marker where the two touch).
//!
//! 6. In a sequence (the pipeline's control stage, in frame order), the pair is chosen
//!    with two more rules learnt from the accepted frames: each marker is searched first
//!    in a region of interest around its prediction (P still, Q moved by the robot's
//!    reported motion), and, once the rig is calibrated, a pair whose radius disagrees
//!    with its disparity is refused ([`MarkerTracker`]). Segmentation stays stateless
//!    (it returns every scored candidate, [`FrameCandidates`]), so the result does not
//!    depend on the number of workers.
//! 7. Among several same-hue points, the end-effector is the one whose image motion
//!    follows the robot's reported motion, and the target never one that does (the
//!    motion cue on the candidate lists of the frames, `motion`); the choice made
//!    before motion can decide is provisional.
//!
//! Files: `classes` (colour classes, configuration, per-pixel labels), `prefilter` (the
//! row kernels of step 1), `labelling` (steps 1–3), `select` (step 4, one image),
//! `stereo` (step 4, the pair), `interlace` (step 4, interlaced frames), `refine` (step 5), `track` (step 6), `motion` (step 7)
//! and, for the tests and benchmarks, `reference` (the reference pipeline).
//!
//! Pixel-centre convention: pixel (x, y) covers [x − 0.5, x + 0.5] × [y − 0.5, y + 0.5];
//! the centroid of a single pixel at column 3 is u = 3.0.

use image::RgbImage;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::{MarkerPixels, PixelUv, StereoPixels};
use crate::rig::Side;

mod classes;
mod interlace;
mod labelling;
mod motion;
mod prefilter;
#[cfg(any(test, feature = "bench-internals"))]
mod reference;
mod refine;
mod select;
mod stereo;
#[cfg(test)]
mod tests;
mod track;

pub use classes::{
    ColorClass, ColorClassTable, EdgeUnmixing, MARKER_COLOURS, MarkerColourError, MarkerTables, VisionConfig,
    class_mask, classify,
};
#[cfg(any(test, feature = "bench-internals"))]
pub use reference::{detect_both_reference, segment_only};

pub use interlace::{COMB_PX, Interlace};
use labelling::{CompSource, segment};
pub use motion::{MAX_HISTORY_FRAMES, MIN_PREDICTED_MOTION_PX};
use select::{candidates, single};
use stereo::PairRules;
pub use stereo::{MAX_NEGATIVE_DISPARITY_PX, MAX_RADIUS_RATIO, MAX_ROW_OFFSET_PX, MAX_SIZE_RATIO};
pub use track::{FrameCandidates, ImageCandidates, MarkerTracker, MotionModel, TrackInput, TrackedChoice};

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
    /// Two or more round candidates of similar size that neither the stereo pairing nor
    /// the prediction from the previous frames can tell apart.
    #[error("ambiguous: {candidates} round {colour} candidates")]
    Ambiguous {
        /// Number of candidates whose area is within the ambiguity ratio of the best.
        candidates: usize,
        /// The name of the class's colour ([`ColorClass::colour_name`]).
        colour: &'static str,
    },
    /// Every stereo-consistent pair has a radius that disagrees with the depth its own
    /// disparity implies, given the sphere's size learnt from the accepted frames (see
    /// the `track` module).
    #[error("wrong size for its disparity (radius {radius_px:.1} px, expected {expected_radius_px:.1} px)")]
    WrongSize {
        /// Mean radius of the best such pair's two blobs, pixels.
        radius_px: f64,
        /// The radius the size model expects at that pair's disparity, pixels.
        expected_radius_px: f64,
    },
    /// The marker's blob is not round and touches a blob of the other marker: partly
    /// hidden by it.
    #[error("occluded by the other marker")]
    Occluded,
    /// The end-effector, known by its motion with the robot, is not at the position the
    /// robot's reported motion predicts, and the only same-hue points elsewhere do not
    /// move with the robot (see the `motion` module).
    #[error("not at its predicted position")]
    NotAtPrediction,
    /// Every point of the target's colour moves with the robot: none is the target of a
    /// fixed scene (see the `motion` module).
    #[error("moves with the robot")]
    MovesWithRobot,
    /// Both views hold round candidates, but no left one and right one can be the same
    /// sphere (rows, radii or disparity disagree; see [`MAX_ROW_OFFSET_PX`]).
    #[error("no stereo match (best candidates {row_offset_px:.0} px apart in rows, radius ratio {radius_ratio:.2})")]
    NoStereoMatch {
        /// |v_left − v_right| of the best candidate of each view, pixels.
        row_offset_px: f64,
        /// Larger over smaller radius of those two candidates.
        radius_ratio: f64,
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

    /// Its key in a recording's `markers` and in the configuration: "target" or
    /// "end_effector".
    pub fn key(self) -> &'static str {
        match self {
            Marker::Target => "target",
            Marker::EndEffector => "end_effector",
        }
    }

    /// The class of its colour in the paper's set-up: yellow target, red end-effector.
    pub fn default_class(self) -> ColorClass {
        match self {
            Marker::Target => ColorClass::yellow(),
            Marker::EndEffector => ColorClass::red(),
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

/// Detects the marker of colour `class` in `image`: colour test, connected components,
/// candidates filtered by area and roundness, the best by size × roundness², and its
/// sub-pixel centroid (see the module documentation).
pub fn detect_marker(image: &RgbImage, class: &ColorClass, cfg: &VisionConfig) -> Result<Blob, MarkerError> {
    if image.width() == 0 || image.height() == 0 {
        return Err(MarkerError::NotFound);
    }
    let seg = segment(image, &[class]);
    single(
        candidates(image, &seg.moments, CompSource::Runs(&seg), 1, class, cfg),
        class,
        cfg,
    )
}

/// Both markers in one image (one colour pass, one labelling): (target, end-effector).
pub fn detect_both(image: &RgbImage, cfg: &VisionConfig) -> (Result<Blob, MarkerError>, Result<Blob, MarkerError>) {
    let (t, e) = both_candidates(image, cfg);
    (single(t, &cfg.target, cfg), single(e, &cfg.end_effector, cfg))
}

/// Detects both markers in both images: per image and class the scored candidates (round
/// discs inside the image; regions touching the border or not round never compete),
/// then per marker the (left, right) pair chosen jointly by stereo consistency (same
/// row, same size, plausible disparity: see the `stereo` module). On failure, the first
/// failure in the order target, end-effector, e.g. "target not found in left image",
/// "end-effector occluded by the other marker in right image" or "target ambiguous: 2
/// round yellow candidates in right image". This is the whole-image rule alone, without
/// history: [`MarkerTracker`] adds the temporal and size rules of a sequence.
///
/// ```
/// use image::{Rgb, RgbImage};
/// use stereoservo::vision::{VisionConfig, detect_markers};
///
/// // A grey image with a yellow disc (the target) and a red one (the end-effector).
/// let pair = |shift: f64| {
///     let mut img = RgbImage::from_pixel(160, 120, Rgb([110, 110, 110]));
///     for (x, y, p) in img.enumerate_pixels_mut() {
///         let (x, y) = (x as f64, y as f64);
///         if (x - 50.0 - shift).hypot(y - 60.0) <= 12.0 {
///             *p = Rgb([230, 200, 30]);
///         } else if (x - 110.0 - shift).hypot(y - 60.0) <= 8.0 {
///             *p = Rgb([200, 25, 25]);
///         }
///     }
///     img
/// };
/// let (left, right) = (pair(4.0), pair(-4.0));
/// let found = detect_markers(&left, &right, &VisionConfig::default()).unwrap();
/// assert!((found.target_left.centroid.u - 54.0).abs() < 0.1);
/// assert!((found.end_effector_right.centroid.u - 106.0).abs() < 0.1);
/// assert!((found.end_effector_left.centroid.v - 60.0).abs() < 0.1);
/// ```
pub fn detect_markers(left: &RgbImage, right: &RgbImage, cfg: &VisionConfig) -> Result<MarkerDetections, FrameSkip> {
    FrameCandidates::of(left, right, cfg).choose(cfg, &[PairRules::default(); 2])
}

/// Type of one class's candidates in one image, or why there are none.
type ClassCandidates = Result<select::Candidates, MarkerError>;

/// The candidates of both markers in one image (one colour pass, one labelling).
fn both_candidates(image: &RgbImage, cfg: &VisionConfig) -> (ClassCandidates, ClassCandidates) {
    if image.width() == 0 || image.height() == 0 {
        return (Err(MarkerError::NotFound), Err(MarkerError::NotFound));
    }
    let seg = segment(image, &[&cfg.target, &cfg.end_effector]);
    let areas = (u64::from(cfg.min_area_px), u64::from(cfg.max_area_px));
    // Per class (target, end-effector): whether it is measured per field.
    let per_field = match cfg.interlaced {
        Interlace::Never => [false, false],
        Interlace::Always => [image.height() >= 2; 2],
        Interlace::Auto => interlace::combed_classes(&seg, areas),
    };
    if per_field == [false, false] {
        let [t, e] = candidates_of(image, &seg, cfg);
        return (t, e);
    }
    // Each field line-doubled and measured as a progressive image; each mark of a class
    // measured per field the mean of its two fields (see the `interlace` module). A class
    // with no combed mark keeps the frame's measurement: a still mark is where it is in
    // both fields, and the line-doubled fields' interpolated rows moved a still yellow
    // target's centroid 0.2 px.
    let [f0, f1] = [0, 1].map(|f| {
        let field = interlace::bob_field(image, f);
        let seg = segment(&field, &[&cfg.target, &cfg.end_effector]);
        candidates_of(&field, &seg, cfg)
    });
    let ([t0, e0], [t1, e1]) = (f0, f1);
    let (ft, fe) = (interlace::merge_fields(t0, t1), interlace::merge_fields(e0, e1));
    if per_field == [true, true] {
        return (ft, fe);
    }
    let [t, e] = candidates_of(image, &seg, cfg);
    (if per_field[0] { ft } else { t }, if per_field[1] { fe } else { e })
}

/// Both classes' candidates among the components `seg` of `image` (target, end-effector).
fn candidates_of(image: &RgbImage, seg: &labelling::Segmentation, cfg: &VisionConfig) -> [ClassCandidates; 2] {
    let source = CompSource::Runs(seg);
    [
        candidates(image, &seg.moments, source, 1, &cfg.target, cfg),
        candidates(image, &seg.moments, source, 2, &cfg.end_effector, cfg),
    ]
}
