//! The blob of a refined window: area, bounding box, roundness and the soft-edge centroid.

use super::super::Blob;
use super::super::labelling::roundness_from_cov;
use super::{HOLE, OUTSIDE, PURE_IN, PURE_OUT, SoftEdge, Window, outline};
use crate::model::PixelUv;

/// The weak-luma zone of a window ([`outline`]) and how it is weighted.
#[derive(Clone, Copy)]
pub(super) struct Zone<'a> {
    /// Whether each window pixel is in the zone.
    pub(super) pixels: &'a [bool],
    /// Linear unmixing ([`SoftEdge::zone_alpha`]) rather than the ellipse fill
    /// ([`outline::fill_with_ellipse`]).
    pub(super) linear: bool,
}

/// The blob over the window: area, bounding box and roundness of the filled mask
/// (binary), and the centroid with the soft-edge weights on the band (binary weights
/// when `soft_edges` is off); the pixels of the `outline` zone (holes apart) weighted
/// by the ellipse of the blob's own centroid, second moments and soft area
/// ([`outline::fill_with_ellipse`])
/// or, where the zone is [`Zone::linear`], pure ones too by their unclamped unmixing
/// against references from beyond the zone ([`SoftEdge::zone_alpha`], their usual
/// weight where it fails).
pub(super) fn measure(
    win: &Window,
    kind: &[u8],
    edge: &SoftEdge<'_>,
    soft_edges: bool,
    outline: Option<Zone<'_>>,
) -> Blob {
    let inside = edge.inside;
    let (mut sw, mut swx, mut swy) = (0.0f64, 0.0f64, 0.0f64);
    // Weighted second moments about the window's origin (for the zone's ellipse).
    let (mut swxx, mut swxy, mut swyy) = (0.0f64, 0.0f64, 0.0f64);
    let (mut bsx, mut bsy) = (0.0f64, 0.0f64);
    let (mut sxx, mut syy, mut sxy) = (0.0f64, 0.0f64, 0.0f64);
    let mut area = 0u32;
    let (mut bx0, mut by0, mut bx1, mut by1) = (u32::MAX, u32::MAX, 0u32, 0u32);
    let mut zone: Vec<(f64, f64, f64)> = Vec::new();
    for y in win.y0..=win.y1 {
        for x in win.x0..=win.x1 {
            let here = inside[win.idx(x, y)] != OUTSIDE;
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
            let k = kind[win.idx(x, y)];
            let binary = if here { 1.0 } else { 0.0 };
            let wgt = if !soft_edges || k == PURE_IN || k == PURE_OUT {
                binary
            } else if inside[win.idx(x, y)] == HOLE {
                1.0 // a hole pixel (highlight) at the rim
            } else {
                edge.alpha(x, y).or_else(|| edge.strength_ratio(x, y)).unwrap_or(binary)
            };
            let wgt = match outline {
                Some(z) if z.pixels[win.idx(x, y)] && inside[win.idx(x, y)] != HOLE => {
                    if !z.linear {
                        zone.push(((x - win.x0) as f64, (y - win.y0) as f64, wgt));
                        continue;
                    }
                    edge.zone_alpha(x, y, z.pixels).unwrap_or(wgt)
                }
                _ => wgt,
            };
            if wgt != 0.0 {
                let (lx, ly) = ((x - win.x0) as f64, (y - win.y0) as f64);
                sw += wgt;
                swx += wgt * x as f64;
                swy += wgt * y as f64;
                swxx += wgt * lx * lx;
                swxy += wgt * lx * ly;
                swyy += wgt * ly * ly;
            }
        }
    }
    if !zone.is_empty() {
        // In window coordinates (small numbers for the second moments), then back.
        let (ox, oy) = (win.x0 as f64, win.y0 as f64);
        let fixed = [sw, swx - ox * sw, swy - oy * sw, swxx, swxy, swyy];
        let [s, sx, sy] = outline::fill_with_ellipse(fixed, &zone);
        [sw, swx, swy] = [s, sx + ox * s, sy + oy * s];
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
