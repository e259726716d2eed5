//! Sub-pixel refinement of the chosen blob, in a window around its bounding box: the
//! component's mask with its holes (the white specular highlight) filled, the kind of
//! each pixel (pure inside, pure outside, or on the one-pixel band either side of the
//! boundary), the fractional membership of the band pixels by two-colour unmixing, and
//! the weighted (soft-edge) centroid, area, bounding box and roundness.

use std::ops::RangeInclusive;

use image::RgbImage;

use super::Blob;
use super::classes::{IntClass, VisionConfig};
use super::labelling::{CompSource, Moments, roundness_from_cov};
use crate::model::PixelUv;

/// Margin of the working window around the component's bounding box, pixels.
const PAD: u32 = 3;

/// Mask value of a pixel reached from the window border without crossing the component.
const OUTSIDE: u8 = 0;
/// Mask value of a pixel of the component.
const COMPONENT: u8 = 1;
/// Mask value of a pixel enclosed by the component (a hole).
const HOLE: u8 = 2;

/// Kind of a window pixel: outside, with no inside pixel among its 8 neighbours.
const PURE_OUT: u8 = 0;
/// Kind of a window pixel: outside, with an inside 8-neighbour.
const BAND_OUT: u8 = 1;
/// Kind of a window pixel: inside, with an outside 8-neighbour.
const BAND_IN: u8 = 2;
/// Kind of a window pixel: inside, with no outside 8-neighbour.
const PURE_IN: u8 = 3;

/// Hole filling and soft-edge centroid of one component.
pub(super) fn refine(
    image: &RgbImage,
    source: CompSource<'_>,
    label: u32,
    m: &Moments,
    class: &IntClass,
    cfg: &VisionConfig,
) -> Blob {
    let (w, h) = image.dimensions();
    let win = Window::around(m, w, h);
    let inside = component_mask(&win, source, label, m);
    let px = window_pixels(image, &win);
    let strength: Vec<i32> = px.iter().map(|&p| class.strength(p)).collect();
    let kind = pixel_kinds(&win, &inside);
    let edge = SoftEdge::new(&win, &inside, &kind, &px, &strength);
    measure(&win, &kind, &edge, cfg.soft_edges)
}

/// The working window: the component's bounding box grown by [`PAD`], clamped to the
/// image; its pixels are stored row-major.
#[derive(Debug, Clone, Copy)]
struct Window {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    /// Width, pixels.
    ww: usize,
    /// Height, pixels.
    wh: usize,
}

impl Window {
    fn around(m: &Moments, w: u32, h: u32) -> Self {
        let x0 = m.min_x.saturating_sub(PAD);
        let y0 = m.min_y.saturating_sub(PAD);
        let x1 = (m.max_x + PAD).min(w - 1);
        let y1 = (m.max_y + PAD).min(h - 1);
        Self {
            x0,
            y0,
            x1,
            y1,
            ww: (x1 - x0 + 1) as usize,
            wh: (y1 - y0 + 1) as usize,
        }
    }

    fn len(&self) -> usize {
        self.ww * self.wh
    }

    /// Index of the image pixel (x, y) in the window's row-major storage.
    #[inline]
    fn idx(&self, x: u32, y: u32) -> usize {
        (y - self.y0) as usize * self.ww + (x - self.x0) as usize
    }

    /// Rows of the 5×5 neighbourhood of row y, clamped to the window.
    fn rows_around(&self, y: u32) -> RangeInclusive<u32> {
        y.saturating_sub(2).max(self.y0)..=(y + 2).min(self.y1)
    }

    /// Columns of the 5×5 neighbourhood of column x, clamped to the window.
    fn cols_around(&self, x: u32) -> RangeInclusive<u32> {
        x.saturating_sub(2).max(self.x0)..=(x + 2).min(self.x1)
    }
}

/// The component's mask over the window: [`COMPONENT`], [`HOLE`] or [`OUTSIDE`].
fn component_mask(win: &Window, source: CompSource<'_>, label: u32, m: &Moments) -> Vec<u8> {
    // Provisionally a hole (not component), then the component's pixels.
    let mut inside = vec![HOLE; win.len()];
    match source {
        #[cfg(any(test, feature = "bench-internals"))]
        CompSource::Labels(labels) => {
            for y in win.y0..=win.y1 {
                for x in win.x0..=win.x1 {
                    if labels.get_pixel(x, y)[0] == label {
                        inside[win.idx(x, y)] = COMPONENT;
                    }
                }
            }
        }
        CompSource::Runs(seg) => {
            // The component's runs lie inside its bounding box, hence in the window.
            let rows = seg.row_start[m.min_y as usize] as usize..seg.row_start[m.max_y as usize + 1] as usize;
            for (run, &l) in seg.runs[rows.clone()].iter().zip(&seg.run_label[rows]) {
                if l == label {
                    let i = win.idx(run.x0, run.y);
                    inside[i..i + (run.x1 - run.x0) as usize].fill(COMPONENT);
                }
            }
        }
    }
    flood_outside(win, &mut inside);
    inside
}

/// Marks [`OUTSIDE`] every non-component pixel 4-connected to the window's border (the
/// component is 8-connected, so its holes stay [`HOLE`]).
fn flood_outside(win: &Window, inside: &mut [u8]) {
    let (x0, y0, x1, y1) = (win.x0, win.y0, win.x1, win.y1);
    let mut stack: Vec<(u32, u32)> = Vec::new();
    // Seeds: the window's border pixels outside the component (each once).
    let border = (x0..=x1)
        .flat_map(|x| [(x, y0), (x, y1)])
        .chain((y0 + 1..y1).flat_map(|y| [(x0, y), (x1, y)]));
    for (x, y) in border {
        if inside[win.idx(x, y)] == HOLE {
            inside[win.idx(x, y)] = OUTSIDE;
            stack.push((x, y));
        }
    }
    while let Some((x, y)) = stack.pop() {
        let mut visit = |nx: u32, ny: u32| {
            let i = win.idx(nx, ny);
            if inside[i] == HOLE {
                inside[i] = OUTSIDE;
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
}

/// The window's RGB pixels, row-major.
fn window_pixels(image: &RgbImage, win: &Window) -> Vec<[u8; 3]> {
    let w = image.width() as usize;
    let mut px: Vec<[u8; 3]> = Vec::with_capacity(win.len());
    for y in win.y0..=win.y1 {
        let start = 3 * (y as usize * w + win.x0 as usize);
        let row = &image.as_raw()[start..start + 3 * win.ww];
        px.extend(row.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
    }
    px
}

/// The kind of each window pixel ([`PURE_OUT`], [`BAND_OUT`], [`BAND_IN`], [`PURE_IN`];
/// holes count as inside). The 3×3 neighbourhood (clamped to the window) is tested
/// separably: first whether any / all of the three pixels of each row segment are
/// inside, then over three rows.
fn pixel_kinds(win: &Window, inside: &[u8]) -> Vec<u8> {
    let (ww, wh) = (win.ww, win.wh);
    // Row pass: of each pixel's horizontal 3-segment (clamped), whether any / all of
    // its pixels are inside (bytes 0/1, branch-free).
    let is_in_b: Vec<u8> = inside.iter().map(|&v| (v != OUTSIDE) as u8).collect();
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
    kind
}

/// The fractional membership of band pixels.
///
/// A band pixel is modelled as β·c_in + (1 − α)·c_out (least squares in RGB), with c_in
/// the strongest (by class strength) pure-inside component pixel of its 5×5
/// neighbourhood, taken as the marker's colour up to an unknown shading factor (hence
/// the free β), and c_out the weakest pure-outside pixel of the same neighbourhood (the
/// local background, or the other marker where they touch). α is clamped to [0, 1].
struct SoftEdge<'a> {
    win: &'a Window,
    inside: &'a [u8],
    px: &'a [[u8; 3]],
    /// Class strength of each window pixel.
    strength: &'a [i32],
    /// Candidate strengths for c_in: of the pure-inside component pixels (i32::MIN
    /// elsewhere).
    in_s: Vec<i32>,
    /// Candidate strengths for c_out: of the pure-outside pixels (i32::MAX elsewhere).
    out_s: Vec<i32>,
}

impl<'a> SoftEdge<'a> {
    fn new(win: &'a Window, inside: &'a [u8], kind: &[u8], px: &'a [[u8; 3]], strength: &'a [i32]) -> Self {
        let in_s: Vec<i32> = (0..win.len())
            .map(|i| {
                if kind[i] == PURE_IN && inside[i] == COMPONENT {
                    strength[i]
                } else {
                    i32::MIN
                }
            })
            .collect();
        let out_s: Vec<i32> = (0..win.len())
            .map(|i| if kind[i] == PURE_OUT { strength[i] } else { i32::MAX })
            .collect();
        Self {
            win,
            inside,
            px,
            strength,
            in_s,
            out_s,
        }
    }

    /// α of the band pixel (x, y) by unmixing; `None` when its neighbourhood lacks a pure
    /// pixel of either kind or the two colours are nearly parallel.
    fn alpha(&self, x: u32, y: u32) -> Option<f64> {
        let win = self.win;
        // The first strongest / weakest in raster order over the clamped 5×5.
        let (mut best_in, mut c_in) = (i32::MIN, None);
        let (mut best_out, mut c_out) = (i32::MAX, None);
        let cols = win.cols_around(x);
        let (xa, xb) = ((*cols.start() - win.x0) as usize, (*cols.end() - win.x0) as usize);
        for yy in win.rows_around(y) {
            let r0 = (yy - win.y0) as usize * win.ww;
            for (k, (&si, &so)) in self.in_s[r0 + xa..=r0 + xb]
                .iter()
                .zip(&self.out_s[r0 + xa..=r0 + xb])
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
        let ci = self.px[c_in?];
        let co = self.px[c_out?];
        let p = self.px[win.idx(x, y)];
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
    }

    /// The fallback when a band pixel has no pure pixel of one kind nearby: the class
    /// strength relative to the strongest component pixel of the 5×5 neighbourhood.
    fn strength_ratio(&self, x: u32, y: u32) -> Option<f64> {
        let win = self.win;
        let mut sref = 0i32;
        for yy in win.rows_around(y) {
            for xx in win.cols_around(x) {
                if self.inside[win.idx(xx, yy)] == COMPONENT {
                    sref = sref.max(self.strength[win.idx(xx, yy)]);
                }
            }
        }
        (sref > 0).then(|| (self.strength[win.idx(x, y)] as f64 / sref as f64).clamp(0.0, 1.0))
    }
}

/// The blob over the window: area, bounding box and roundness of the filled mask
/// (binary), and the centroid with the soft-edge weights on the band (binary weights
/// when `soft_edges` is off).
fn measure(win: &Window, kind: &[u8], edge: &SoftEdge<'_>, soft_edges: bool) -> Blob {
    let inside = edge.inside;
    let (mut sw, mut swx, mut swy) = (0.0f64, 0.0f64, 0.0f64);
    let (mut bsx, mut bsy) = (0.0f64, 0.0f64);
    let (mut sxx, mut syy, mut sxy) = (0.0f64, 0.0f64, 0.0f64);
    let mut area = 0u32;
    let (mut bx0, mut by0, mut bx1, mut by1) = (u32::MAX, u32::MAX, 0u32, 0u32);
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
