//! Sub-pixel refinement of the chosen blob, in a window around its bounding box: the
//! component's mask with its holes (the white specular highlight) filled, the kind of
//! each pixel (pure inside, pure outside, or on the one-pixel band either side of the
//! boundary), the fractional membership of the band pixels by two-colour unmixing, and
//! the weighted (soft-edge) centroid, area, bounding box and roundness.
//!
//! Subsampled chroma (4:2:0 JPEG, what cameras write): Cb and Cr carry half the
//! resolution of the luma Y, and any decoder's upsampling (zune-jpeg's centred
//! "fancy" triangle filter, or replication) spreads the marker's chroma over a
//! transition 3–4 px wide whose shape depends on the phase of the 2×2 chroma grid
//! against the edge. Unmixing in RGB then moves the centroid by up to a quarter pixel,
//! differently in the two views (a disparity bias, so a depth bias). The window tells
//! it by itself: on band pixels where both the luma and the chroma of marker and
//! background differ, the chroma transition is much fuzzier than the luma one
//! ([`chroma_is_subsampled`]). Then the membership of a band pixel is unmixed on luma
//! alone, which subsampling does not touch, wherever the luma contrast is enough;
//! elsewhere the RGB unmixing stands with full-resolution chroma, and with subsampled
//! chroma the arcs of weak luma contrast are unmixed linearly in RGB over the whole
//! chroma transition, against references from beyond it ([`outline`]).

use std::ops::RangeInclusive;

use image::RgbImage;

use super::Blob;
use super::classes::{EdgeUnmixing, IntClass, VisionConfig};
use super::labelling::{CompSource, Moments};

mod chroma;
use chroma::{chroma_is_subsampled, chroma_noise_is_white, chroma_shows_the_2x2_grid, luma, luma_alpha, luma_alpha_of};
mod measure;
mod outline;
mod unmix;
use measure::{Zone, measure};
use unmix::{References, background_is_textured, kth_smallest_rgb, rgb_project, rgb_unmix};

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
    let n = m.n.max(1) as f64;
    let centre = (m.sx as f64 / n, m.sy as f64 / n);
    let mut edge = SoftEdge::new(&win, &inside, &kind, &px, &strength, centre);
    if cfg.soft_edges {
        edge.cache_references(&kind);
    }
    edge.luma_unmixing = cfg.soft_edges
        && match cfg.edge_unmixing {
            EdgeUnmixing::Rgb => false,
            EdgeUnmixing::Luma => true,
            // Noise that looks white (a lossless frame, or a textured photograph under
            // JPEG) keeps the RGB unmixing unless the chroma shows the 2×2 grid itself.
            EdgeUnmixing::Auto => {
                chroma_is_subsampled(&win, &kind, &edge)
                    && (!chroma_noise_is_white(&win, &kind, &edge) || chroma_shows_the_2x2_grid(&win, &edge))
            }
        };
    edge.ray_background = edge.luma_unmixing && background_is_textured(&kind, &px);
    let outline = if edge.luma_unmixing {
        outline::weak_luma_zone(&win, &kind, &edge)
    } else {
        None
    };
    let zone = outline.as_ref().map(|(z, share)| Zone {
        pixels: z,
        linear: *share >= outline::LINEAR_ZONE_SHARE,
    });
    measure(&win, &kind, &edge, cfg.soft_edges, zone)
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
        self.rows_within(y, 2)
    }

    /// Columns of the 5×5 neighbourhood of column x, clamped to the window.
    fn cols_around(&self, x: u32) -> RangeInclusive<u32> {
        self.cols_within(x, 2)
    }

    /// Rows within `r` of row y, clamped to the window.
    fn rows_within(&self, y: u32, r: u32) -> RangeInclusive<u32> {
        y.saturating_sub(r).max(self.y0)..=(y + r).min(self.y1)
    }

    /// Columns within `r` of column x, clamped to the window.
    fn cols_within(&self, x: u32, r: u32) -> RangeInclusive<u32> {
        x.saturating_sub(r).max(self.x0)..=(x + r).min(self.x1)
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
/// the free β), and c_out the per-channel median of the pure-outside pixels of the same
/// neighbourhood (the local background, or the other marker where they touch; the
/// median, not an extreme pixel, so that a textured background such as fur or wood is
/// not biased towards its least marker-like pixel). Where the 5×5 lacks either kind (a
/// jagged rim) the 9×9 is searched. α is read from the part of the pixel orthogonal to
/// c_in, so the rim's darker shading is not taken for background, whenever c_out has
/// enough of it ([`MIN_ORTHOGONAL_CONTRAST`]); otherwise α is the projection on the
/// segment from c_out to the nearest inside pixel ([`rgb_project`]). α is clamped to
/// [0, 1]. Only where neither model applies does the class strength's ratio stand in.
///
/// With `luma_unmixing` (subsampled chroma), α = (Y − Y_out)/(Y_in − Y_out) on luma
/// alone where |Y_in − Y_out| ≥ [`chroma::MIN_LUMA_CONTRAST`], the RGB model elsewhere. Luma
/// alone cannot tell the rim's shading from coverage (β = α), so Y_in is the luma of
/// the *nearest* pure-inside pixel, whose shading is the rim's nearest, as in
/// [`rgb_project`]; the strongest pixel (the lit side's) took the shaded side of the
/// rim for background and pulled the centroid towards the light: on `cluttered-jpeg`
/// the static ball's disparity bias was 0.106 px (1.5 mm of depth at 1.5 m), now
/// 0.083 px, and the vertical bias 0.05–0.08 px, now under 0.03 px. Y_out is the luma
/// of the weakest pure-outside pixel, not of the median: the marker's chroma, spread
/// 3–4 px by the upsampling, reaches the pure-outside pixels next to the band, and the
/// least marker-like of them is the least touched. Over a textured background
/// ([`background_is_textured`]) that pixel's luma is not the background's under the
/// band pixel; there Y_out is the mean luma of the first two pure-outside pixels outward
/// on the ray from the blob's centre through the band pixel
/// ([`SoftEdge::radial_out_luma`]; subsampling leaves luma at full resolution, so the
/// chroma spread over them does not matter): on `same-hue-jpeg` (seed 0, the start) the
/// red mark's left-view error went from 0.16 to 0.11 px with the ray.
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
    /// Whether band pixels are unmixed on luma where its contrast allows.
    luma_unmixing: bool,
    /// The kind of each window pixel.
    kind: &'a [u8],
    /// The component's binary centroid (x, y), pixels: the origin of the rays of
    /// [`Self::radial_out_luma`].
    centre: (f64, f64),
    /// Whether Y_out is read on the band pixel's ray ([`background_is_textured`]).
    ray_background: bool,
    /// The references over the 5×5 of every band pixel (holes apart), by window index,
    /// once [`Self::cache_references`] has run: the test of subsampled chroma and the
    /// unmixing both read them, and each costs three medians.
    near: Option<Vec<Option<References>>>,
}

impl<'a> SoftEdge<'a> {
    fn new(
        win: &'a Window,
        inside: &'a [u8],
        kind: &'a [u8],
        px: &'a [[u8; 3]],
        strength: &'a [i32],
        centre: (f64, f64),
    ) -> Self {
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
            luma_unmixing: false,
            kind,
            centre,
            ray_background: false,
            near: None,
        }
    }

    /// Computes the 5×5 references of every band pixel that is not a hole, once.
    fn cache_references(&mut self, kind: &[u8]) {
        let win = self.win;
        let mut near = vec![None; win.len()];
        for y in win.y0..=win.y1 {
            for x in win.x0..=win.x1 {
                let i = win.idx(x, y);
                if (kind[i] == BAND_IN || kind[i] == BAND_OUT) && self.inside[i] != HOLE {
                    near[i] = self.references_within(x, y, 2);
                }
            }
        }
        self.near = Some(near);
    }

    /// The references of (x, y) over its clamped 5×5, from the cache when it is filled.
    fn references_5x5(&self, x: u32, y: u32) -> Option<References> {
        match &self.near {
            Some(near) => near[self.win.idx(x, y)],
            None => self.references_within(x, y, 2),
        }
    }

    /// The reference colours of the band pixel (x, y) over the clamped 5×5, or the 9×9
    /// where the 5×5 lacks a pure pixel of either kind (a jagged rim): c_in, the first
    /// strongest pure-inside component pixel in raster order; the nearest such pixel; and
    /// c_out, the per-channel median of the pure-outside pixels (the local background,
    /// robust to a textured one). `None` when either kind is missing from the 9×9.
    fn references(&self, x: u32, y: u32) -> Option<References> {
        self.references_5x5(x, y)
            .or_else(|| self.references_within(x, y, REFERENCE_REACH_PX))
    }

    /// [`Self::references`] over the pixels within `r` of (x, y).
    fn references_within(&self, x: u32, y: u32, r: u32) -> Option<References> {
        let win = self.win;
        let (mut best_in, mut c_in) = (i32::MIN, None);
        let (mut near_d2, mut near) = (u32::MAX, None);
        let (mut worst_out, mut weak) = (i32::MAX, None);
        // On the stack: this runs per band pixel (r ≤ REFERENCE_REACH_PX, 81 pixels at most).
        let mut outs = [[0u8; 3]; OUTS_CAPACITY];
        let mut n = 0usize;
        let cols = win.cols_within(x, r);
        let (xa, xb) = ((*cols.start() - win.x0) as usize, (*cols.end() - win.x0) as usize);
        for yy in win.rows_within(y, r) {
            let r0 = (yy - win.y0) as usize * win.ww;
            for (k, (&si, &so)) in self.in_s[r0 + xa..=r0 + xb]
                .iter()
                .zip(&self.out_s[r0 + xa..=r0 + xb])
                .enumerate()
            {
                let i = r0 + xa + k;
                if si != i32::MIN {
                    if si > best_in {
                        best_in = si;
                        c_in = Some(i);
                    }
                    let (dx, dy) = ((xa + k) as u32 + win.x0, yy);
                    let d2 = dx.abs_diff(x).pow(2) + dy.abs_diff(y).pow(2);
                    if d2 < near_d2 {
                        near_d2 = d2;
                        near = Some(i);
                    }
                }
                if so != i32::MAX && n < OUTS_CAPACITY {
                    outs[n] = self.px[i];
                    n += 1;
                    if so < worst_out {
                        worst_out = so;
                        weak = Some(i);
                    }
                }
            }
        }
        if n == 0 {
            return None;
        }
        // the lower median for an even count (an integer colour)
        let c_out = kth_smallest_rgb(&outs[..n], (n - 1) / 2);
        Some(References {
            c_in: self.px[c_in?],
            c_near: self.px[near?],
            c_out,
            c_weak: self.px[weak?],
        })
    }

    /// α of the band pixel (x, y) by unmixing; `None` when its neighbourhood lacks a pure
    /// pixel of either kind or the colours do not separate (see [`rgb_unmix`],
    /// [`rgb_project`]).
    fn alpha(&self, x: u32, y: u32) -> Option<f64> {
        let refs = self.references(x, y)?;
        let p = self.px[self.win.idx(x, y)];
        if self.luma_unmixing
            && let Some(a) = self.luma_membership(x, y, &refs, p)
        {
            return Some(a);
        }
        rgb_unmix(refs.c_in, refs.c_out, p)
            .map(|(_, a)| a)
            .or_else(|| rgb_project(refs.c_near, refs.c_out, p))
            .map(|a| a.clamp(0.0, 1.0))
    }

    /// α of the band pixel (x, y), colour `p`, on luma alone: Y_in of the nearest
    /// pure-inside pixel, Y_out of the background beyond it on its ray
    /// ([`Self::radial_out_luma`], or the weakest pure-outside pixel); `None` under
    /// [`chroma::MIN_LUMA_CONTRAST`].
    fn luma_membership(&self, x: u32, y: u32, refs: &References, p: [u8; 3]) -> Option<f64> {
        let ray = if self.ray_background {
            self.radial_out_luma(x, y)
        } else {
            None
        };
        match ray {
            Some(y_out) => luma_alpha_of(luma(refs.c_near), y_out, p),
            None => luma_alpha(refs.c_near, refs.c_weak, p),
        }
    }

    /// The mean luma of the first [`RAY_OUT_PIXELS`] distinct pure-outside pixels met
    /// outward from (x, y) along the ray from the component's centre (steps of half a
    /// pixel, rounded to pixels, within the window); `None` when there is none.
    fn radial_out_luma(&self, x: u32, y: u32) -> Option<f64> {
        let win = self.win;
        let (dx, dy) = (x as f64 - self.centre.0, y as f64 - self.centre.1);
        let d = dx.hypot(dy);
        if d < 1e-9 {
            return None;
        }
        let (ux, uy) = (dx / d, dy / d);
        let (mut sum, mut n, mut last) = (0.0, 0usize, usize::MAX);
        // the window reaches PAD pixels beyond the component's bounding box
        for k in 1..=4 * PAD as usize {
            let t = 0.5 * k as f64;
            let (qx, qy) = ((x as f64 + t * ux).round(), (y as f64 + t * uy).round());
            if qx < win.x0 as f64 || qy < win.y0 as f64 || qx > win.x1 as f64 || qy > win.y1 as f64 {
                break;
            }
            let i = win.idx(qx as u32, qy as u32);
            if i != last && self.kind[i] == PURE_OUT {
                sum += luma(self.px[i]);
                n += 1;
                last = i;
                if n == RAY_OUT_PIXELS {
                    break;
                }
            }
        }
        (n > 0).then(|| sum / n as f64)
    }

    /// α of the pixel (x, y) of the weak-luma zone ([`outline`]): the RGB unmixing with
    /// a free shading ([`rgb_unmix`]), unclamped, against references from outside the
    /// zone, beyond the chroma transition: c_in the nearest pure-inside component pixel,
    /// c_out the per-channel median of the pure-outside pixels, both outside the zone,
    /// within [`ZONE_REFERENCE_REACH_PX`] (the nearer reach first). `None` when either is
    /// missing, the colours do not separate, or the pixel lies off the plane of the
    /// two colours by more than [`ZONE_MAX_RESIDUAL`] (a background pixel of another
    /// colour than the median, such as a bright streak of a photograph).
    fn zone_alpha(&self, x: u32, y: u32, zone: &[bool]) -> Option<f64> {
        let win = self.win;
        let mut outs = [[0u8; 3]; ZONE_OUTS_CAPACITY];
        let mut found = None;
        for r in ZONE_REFERENCE_REACH_PX {
            let mut n = 0usize;
            let (mut near_d2, mut near) = (u32::MAX, None);
            for yy in win.rows_within(y, r) {
                for xx in win.cols_within(x, r) {
                    let i = win.idx(xx, yy);
                    if zone[i] {
                        continue;
                    }
                    if self.kind[i] == PURE_OUT && n < ZONE_OUTS_CAPACITY {
                        outs[n] = self.px[i];
                        n += 1;
                    } else if self.kind[i] == PURE_IN && self.inside[i] == COMPONENT {
                        let d2 = xx.abs_diff(x).pow(2) + yy.abs_diff(y).pow(2);
                        if d2 < near_d2 {
                            near_d2 = d2;
                            near = Some(i);
                        }
                    }
                }
            }
            if n > 0
                && let Some(i) = near
            {
                found = Some((n, i));
                break;
            }
        }
        let (n, near) = found?;
        let c_in = self.px[near];
        // the lower median for an even count (an integer colour)
        let c_out = kth_smallest_rgb(&outs[..n], (n - 1) / 2);
        let p = self.px[win.idx(x, y)];
        let (beta, alpha) = rgb_unmix(c_in, c_out, p)?;
        let residual = (0..3)
            .map(|k| (p[k] as f64 - beta * c_in[k] as f64 - (1.0 - alpha) * c_out[k] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        // A dark background detail (a shadow line, a tower's dark edge under the rim)
        // unmixes as much marker of little brightness: not a mix of these two colours.
        let too_dark = alpha >= ZONE_SHADING_MIN_ALPHA && beta < ZONE_MIN_SHADING * alpha;
        (residual <= ZONE_MAX_RESIDUAL && !too_dark).then_some(alpha)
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

/// Pure-outside pixels averaged for a band pixel's Y_out along its ray
/// ([`SoftEdge::radial_out_luma`]): two halve the background's noise power against one
/// and stay within about 2 px of the band.
const RAY_OUT_PIXELS: usize = 2;

/// Reaches searched, in order, for the references of a weak-luma zone pixel
/// ([`SoftEdge::zone_alpha`]), pixels: the zone reaches [`outline::OUTLINE_REACH_PX`]
/// beyond the band pixels, so a 9×9 holds pixels beyond it on either side for most zone
/// pixels, a 13×13 for those in its middle.
const ZONE_REFERENCE_REACH_PX: [u32; 2] = [4, 6];

/// Pixels of the widest zone reference neighbourhood, 13² (under 256, as
/// [`kth_smallest_rgb`] needs).
const ZONE_OUTS_CAPACITY: usize = 169;

/// Least brightness of the marker a zone pixel's unmixing may imply, against its nearest
/// pure-inside pixel (β/α of [`SoftEdge::zone_alpha`]): that pixel lies within 3 px, over
/// which a sphere's shading towards its rim falls by less than half (the lit and the
/// shaded rims of the rendered marks: β/α of 0.6–1.1 on their zone pixels). A dark
/// background pixel next to the rim (the `rocket` tower's dark edge beside the red mark
/// in the right view) unmixed with the median background as the other colour reads as
/// much marker of a third of its brightness (α 0.5–0.85, β/α 0.28–0.40): 0.6 px of
/// centroid error over a whole station. Such a pixel keeps its usual weight.
const ZONE_MIN_SHADING: f64 = 0.5;

/// Least α for [`ZONE_MIN_SHADING`] to be tested: under it β/α is mostly coding noise
/// (σ ≈ 3 levels against a marker of 150–200, 0.02 in β, so 0.08 in β/α at α = 0.25).
const ZONE_SHADING_MIN_ALPHA: f64 = 0.25;

/// Largest distance (levels) of a zone pixel from the plane of its two reference
/// colours for its unmixing to count: with σ ≈ 3 levels of noise per channel after q85
/// coding (the renderer's σ 2 and about as much from quantisation, see
/// [`chroma::MIN_LUMA_CONTRAST`]) the one residual degree of freedom exceeds 4σ = 12 in
/// under 1 in 10⁴ pixels; a pixel further off is not a mixture of these two colours.
const ZONE_MAX_RESIDUAL: f64 = 12.0;

/// Reach of the wider search for reference pixels, pixels (a 9×9 neighbourhood).
const REFERENCE_REACH_PX: u32 = 4;

/// Pixels of the widest neighbourhood searched for references, (2·reach + 1)².
const OUTS_CAPACITY: usize = ((2 * REFERENCE_REACH_PX + 1) * (2 * REFERENCE_REACH_PX + 1)) as usize;

#[cfg(test)]
mod tests {
    use image::RgbImage;

    use super::chroma::chroma_shows_the_2x2_grid;
    use super::{SoftEdge, Window, component_mask, pixel_kinds, window_pixels};
    use crate::codec::{ChromaSampling, CompressedFormat, EncodedImage, Limits, decode_image, encode_jpeg_with};
    use crate::rig::Side;
    use crate::sim::closed_loop::RenderScenario;
    use crate::sim::render::StereoRenderer;
    use crate::vision::classes::{IntClass, VisionConfig};
    use crate::vision::labelling::{CompSource, segment};

    /// Whether each window of `img` (every component of either marker colour of at least
    /// 100 px, as refined) shows the 2×2 grid.
    fn grid_flags(img: &RgbImage) -> Vec<bool> {
        let cfg = VisionConfig::default();
        let classes = [IntClass::new(&cfg.target), IntClass::new(&cfg.end_effector)];
        let seg = segment(img, &[&cfg.target, &cfg.end_effector]);
        let (w, h) = img.dimensions();
        let mut flags = Vec::new();
        for (label, m) in seg.moments.iter().enumerate().skip(1) {
            if m.n < 100 || m.class == 0 {
                continue;
            }
            let win = Window::around(m, w, h);
            let inside = component_mask(&win, CompSource::Runs(&seg), label as u32, m);
            let px = window_pixels(img, &win);
            let class = &classes[usize::from(m.class - 1)];
            let strength: Vec<i32> = px.iter().map(|&p| class.strength(p)).collect();
            let kind = pixel_kinds(&win, &inside);
            let n = m.n as f64;
            let edge = SoftEdge::new(&win, &inside, &kind, &px, &strength, (m.sx as f64 / n, m.sy as f64 / n));
            flags.push(chroma_shows_the_2x2_grid(&win, &edge));
        }
        flags
    }

    fn jpeg(img: &RgbImage, chroma: ChromaSampling) -> RgbImage {
        let bytes = encode_jpeg_with(img, 85, chroma).expect("encodes");
        let encoded = EncodedImage::Compressed {
            format: CompressedFormat::Jpeg,
            bytes,
            source: "rendered".into(),
        };
        decode_image(&encoded, &Limits::default()).expect("decodes")
    }

    /// The grid test (what lets a window the white-noise test vetoes be unmixed on luma)
    /// holds on every window of the rendered `same-hue-jpeg` scene at 4:2:0 q85 (the
    /// marks and the distractor spheres over the `rocket` photograph, both views, two
    /// seeds) and on none of the same frames lossless or at 4:4:4 q85, so that those
    /// keep the unmixing they had (see [`super::chroma::GRID_RATIO_SUBSAMPLED`]).
    #[test]
    fn the_2x2_grid_shows_at_420_only() {
        let scn = RenderScenario::by_name("same-hue-jpeg").expect("scenario");
        for seed in 0..2u64 {
            let mut r = StereoRenderer::new(&scn.scene.rig, scn.render.clone(), seed).expect("renderer");
            let q = scn.scene.rig_from_robot_point(&scn.scene.start_robot_mm);
            let pair = r.render_pair(scn.scene.target_rig_mm(), q, 0);
            for side in [Side::Left, Side::Right] {
                let raw = pair.image(side);
                for (name, img, want) in [
                    ("lossless", raw.clone(), false),
                    ("4:4:4 q85", jpeg(raw, ChromaSampling::Full), false),
                    ("4:2:0 q85", jpeg(raw, ChromaSampling::Half), true),
                ] {
                    let flags = grid_flags(&img);
                    assert!(flags.len() >= 4, "seed {seed} {}: {} windows", side.name(), flags.len());
                    let hits = flags.iter().filter(|&&f| f == want).count();
                    assert_eq!(hits, flags.len(), "seed {seed} {} {name}: {flags:?}", side.name());
                }
            }
        }
    }
}
