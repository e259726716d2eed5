//! Ground truth of a rendered pair: where each marker projects, the analytic centroid
//! and area of its whole silhouette (from the exact outline through the camera model),
//! what the image border clips, and what of it is rendered visible (coverage-weighted
//! centroid and area, occlusion by the nearer sphere).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::model::{MarkerPixels, PixelUv, StereoPixels};
use crate::rig::{Side, StereoRig};
use crate::sim::silhouette::{polygon_area_centroid, silhouette_outline};

/// Number of vertices of the exact silhouette outline used for bounding boxes, the
/// analytic silhouette centroid and area, and the border-clipping test.
const OUTLINE_VERTICES: usize = 256;

/// How much of a marker one camera sees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Visibility {
    /// The whole silhouette is in the image and nothing hides any of it.
    Full,
    /// Part of the silhouette is hidden by the other (nearer) sphere.
    Occluded {
        /// Hidden fraction of the silhouette's area.
        hidden_fraction: f64,
    },
    /// Part of the silhouette lies outside the image.
    Clipped {
        /// Fraction of the silhouette's area outside the image (1 when unbounded).
        outside_fraction: f64,
    },
    /// Both clipped by the border and partly hidden by the other sphere.
    ClippedAndOccluded {
        /// Fraction of the silhouette's area outside the image (1 when unbounded).
        outside_fraction: f64,
        /// Hidden fraction of the silhouette's area.
        hidden_fraction: f64,
    },
    /// No pixel of the marker is seen.
    NotVisible,
}

impl Visibility {
    /// Whether some of the marker is seen.
    pub fn is_visible(&self) -> bool {
        !matches!(self, Visibility::NotVisible)
    }
}

/// Ground truth of one marker in one camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerTruth {
    /// `project_side` of the sphere's centre: the point the paper's model uses.
    pub projected_centre: Option<PixelUv>,
    /// Area centroid of the whole silhouette (unclipped, unoccluded), from the exact
    /// outline through the camera model. Slightly outward of `projected_centre`.
    pub silhouette_centroid: Option<PixelUv>,
    /// Area of the whole silhouette, px².
    pub silhouette_area_px: Option<f64>,
    /// Coverage-weighted centroid of the rendered, visible part of the silhouette (what
    /// an ideal noiseless colour segmentation would find). `None` when not visible.
    pub visible_centroid: Option<PixelUv>,
    /// Rendered visible area, px² (anti-aliased coverage).
    pub visible_area_px: f64,
    /// Visibility, occlusion and clipping.
    pub visibility: Visibility,
}

/// Ground truth of one marker in both cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoMarkerTruth {
    /// Camera 1.
    pub left: MarkerTruth,
    /// Camera 2.
    pub right: MarkerTruth,
}

impl StereoMarkerTruth {
    /// The truth in camera `side`.
    pub fn side(&self, side: Side) -> &MarkerTruth {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }

    fn pixels(&self, f: impl Fn(&MarkerTruth) -> Option<PixelUv>) -> Option<StereoPixels> {
        Some(StereoPixels {
            left: f(&self.left)?,
            right: f(&self.right)?,
        })
    }
}

/// One distractor blob as drawn in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClutterBlob {
    /// Centre, pixels.
    pub centre: PixelUv,
    /// Semi-major axis, pixels.
    pub semi_major_px: f64,
    /// Semi-minor axis, pixels.
    pub semi_minor_px: f64,
    /// Angle of the major axis from +u towards +v, radians.
    pub angle_rad: f64,
    /// Colour at the blob's centre before the lighting ramp and noise.
    pub rgb: [u8; 3],
}

/// Ground truth of a rendered pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// The frame index the pair was rendered for.
    pub frame_index: u64,
    /// The target P.
    pub target: StereoMarkerTruth,
    /// The end-effector mark Q.
    pub end_effector: StereoMarkerTruth,
    /// Clutter blobs drawn in camera 1.
    pub clutter_left: Vec<ClutterBlob>,
    /// Clutter blobs drawn in camera 2.
    pub clutter_right: Vec<ClutterBlob>,
}

impl FrameTruth {
    /// The projected sphere centres as the paper's observation, when both markers are in
    /// front of both cameras.
    pub fn projected_centres(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.projected_centre)?,
            end_effector: self.end_effector.pixels(|m| m.projected_centre)?,
        })
    }

    /// The whole-silhouette centroids as an observation.
    pub fn silhouette_centroids(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.silhouette_centroid)?,
            end_effector: self.end_effector.pixels(|m| m.silhouette_centroid)?,
        })
    }

    /// The rendered visible-area centroids as an observation.
    pub fn visible_centroids(&self) -> Option<MarkerPixels> {
        Some(MarkerPixels {
            target: self.target.pixels(|m| m.visible_centroid)?,
            end_effector: self.end_effector.pixels(|m| m.visible_centroid)?,
        })
    }
}

/// Extent of a silhouette outline, pixels: the smallest and largest u and v of its
/// vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OutlineExtent {
    pub u0: f64,
    pub u1: f64,
    pub v0: f64,
    pub v1: f64,
}

/// What the exact outline of a sphere's silhouette in one camera gives.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct OutlineTruth {
    /// Area (px²) and area centroid of the whole silhouette.
    pub area_centroid: Option<(f64, PixelUv)>,
    /// Bounding circle of the outline (centre, radius), pixels.
    pub bound: Option<(PixelUv, f64)>,
    /// Extent of the outline; `None` when the silhouette is unbounded.
    pub extent: Option<OutlineExtent>,
    /// Whether part of the silhouette lies outside the image.
    pub clipped: bool,
}

/// The outline truth of a sphere (rig-frame centre, radius, mm) seen by camera `side`
/// in a `w` × `h` image. An outline that reaches behind the camera is unbounded:
/// clipped, with no extent.
pub(super) fn outline_truth(
    rig: &StereoRig,
    side: Side,
    centre: &Vector3<f64>,
    radius_mm: f64,
    (w, h): (f64, f64),
) -> OutlineTruth {
    let Some(outline) = silhouette_outline(rig, side, centre, radius_mm, OUTLINE_VERTICES) else {
        return OutlineTruth {
            clipped: true,
            ..OutlineTruth::default()
        };
    };
    let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &outline {
        u0 = u0.min(p.u);
        u1 = u1.max(p.u);
        v0 = v0.min(p.v);
        v1 = v1.max(p.v);
    }
    let area_centroid = polygon_area_centroid(&outline);
    let bound = area_centroid.map(|(_, c)| (c, outline.iter().map(|p| p.distance(&c)).fold(0.0, f64::max)));
    OutlineTruth {
        area_centroid,
        bound,
        extent: Some(OutlineExtent { u0, u1, v0, v1 }),
        clipped: u0 < -0.5 || v0 < -0.5 || u1 > w - 0.5 || v1 > h - 0.5,
    }
}

/// What the rendering of one sphere in one camera covered, in pixels (anti-aliased
/// coverage): seen, seen weighted by u and by v, and hit whether or not the other
/// sphere is nearer.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Coverage {
    pub visible: f64,
    pub visible_u: f64,
    pub visible_v: f64,
    pub unoccluded: f64,
}

impl Coverage {
    /// Adds a seen sample at (u, v) of weight `weight` (1 for a whole pixel).
    pub fn add_visible(&mut self, u: f64, v: f64, weight: f64) {
        self.visible += weight;
        self.visible_u += u * weight;
        self.visible_v += v * weight;
    }
}

/// The truth of a marker from its projected centre, its outline truth and what the
/// rendering covered.
pub(super) fn marker_truth(projected: Option<PixelUv>, outline: &OutlineTruth, cov: &Coverage) -> MarkerTruth {
    let area = outline.area_centroid.map(|(a, _)| a);
    let visible_centroid =
        (cov.visible > 0.0).then(|| PixelUv::new(cov.visible_u / cov.visible, cov.visible_v / cov.visible));
    let hidden = (cov.unoccluded - cov.visible).max(0.0);
    let occluded = hidden > 1e-9;
    let visibility = if cov.visible <= 0.0 {
        Visibility::NotVisible
    } else {
        let (outside, hidden_fraction) = match area {
            Some(a) if a > 0.0 => ((1.0 - cov.unoccluded / a).clamp(0.0, 1.0), (hidden / a).clamp(0.0, 1.0)),
            _ => (1.0, 0.0),
        };
        match (outline.clipped, occluded) {
            (false, false) => Visibility::Full,
            (false, true) => Visibility::Occluded { hidden_fraction },
            (true, false) => Visibility::Clipped {
                outside_fraction: outside,
            },
            (true, true) => Visibility::ClippedAndOccluded {
                outside_fraction: outside,
                hidden_fraction,
            },
        }
    };
    MarkerTruth {
        projected_centre: projected,
        silhouette_centroid: outline.area_centroid.map(|(_, c)| c),
        silhouette_area_px: area,
        visible_centroid,
        visible_area_px: cov.visible,
        visibility,
    }
}

/// One marker's truth over several exposures (the two fields of an interlaced frame, the
/// samples of a moving mark's exposure): `projected` (the mid time's), the mean of their
/// centroids and areas, and the first's visibility unless it is full and a later one's
/// is not.
pub(super) fn mean_truth(samples: &[MarkerTruth], projected: Option<PixelUv>) -> MarkerTruth {
    let mean_px = |f: fn(&MarkerTruth) -> Option<PixelUv>| {
        let pts: Option<Vec<PixelUv>> = samples.iter().map(f).collect();
        let pts = pts.filter(|p| !p.is_empty())?;
        let n = pts.len() as f64;
        Some(PixelUv {
            u: pts.iter().map(|p| p.u).sum::<f64>() / n,
            v: pts.iter().map(|p| p.v).sum::<f64>() / n,
        })
    };
    let n = samples.len().max(1) as f64;
    let areas: Option<Vec<f64>> = samples.iter().map(|m| m.silhouette_area_px).collect();
    let visibility = samples
        .iter()
        .map(|m| m.visibility)
        .find(|v| !matches!(v, Visibility::Full))
        .unwrap_or(Visibility::Full);
    MarkerTruth {
        projected_centre: projected,
        silhouette_centroid: mean_px(|m| m.silhouette_centroid),
        silhouette_area_px: areas.filter(|a| !a.is_empty()).map(|a| a.iter().sum::<f64>() / n),
        visible_centroid: mean_px(|m| m.visible_centroid),
        visible_area_px: samples.iter().map(|m| m.visible_area_px).sum::<f64>() / n,
        visibility,
    }
}
