//! Drawing a frame into the working buffer and quantising it: the seeded background
//! texture, the clutter blobs, the spheres (ambient + Lambert + Blinn–Phong shading of
//! the nearest hit, N×N supersampling of edge pixels), then the lighting ramp, the
//! sensor noise and the rounding to 8 bits.

use image::RgbImage;
use nalgebra::Vector3;

use super::config::{BackgroundStyle, ClutterConfig, LightStyle};
use super::scene::{CameraRaster, PixelBox, SphereFrame, hit};
use super::truth::{ClutterBlob, Coverage};
use super::{NOISE_SALT, StereoRenderer};
use crate::model::PixelUv;
use crate::rig::{Side, StereoRig};
use crate::sim::rng::SimRng;

/// A clutter blob's fixed shape and its seeded alternative positions.
#[derive(Debug, Clone)]
pub(super) struct ClutterSlot {
    candidates: Vec<(f64, f64)>,
    a: f64,
    b: f64,
    angle: f64,
    rgb: [f32; 3],
}

/// The background of a `w` × `h` image: the style's grey plus a sum of four seeded
/// plane waves, row-major.
pub(super) fn background_texture(style: &BackgroundStyle, w: usize, h: usize, rng: &mut SimRng) -> Vec<[f32; 3]> {
    const WAVES: usize = 4;
    let waves: Vec<(f64, f64, f64)> = (0..WAVES)
        .map(|_| {
            let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
            let lambda = style.texture_wavelength_px.max(1.0) * rng.uniform_in(0.6, 1.4);
            let k = std::f64::consts::TAU / lambda;
            let phase = rng.uniform_in(0.0, std::f64::consts::TAU);
            (k * angle.cos(), k * angle.sin(), phase)
        })
        .collect();
    // each wave has variance 1/2, so the sum of WAVES has WAVES/2
    let amp = style.texture_sigma / (WAVES as f64 / 2.0).sqrt();
    let base = style.rgb.map(|c| c as f64);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let t = if amp != 0.0 {
                amp * waves
                    .iter()
                    .map(|(kx, ky, p)| (kx * x as f64 + ky * y as f64 + p).sin())
                    .sum::<f64>()
            } else {
                0.0
            };
            out.push(base.map(|b| (b + t) as f32));
        }
    }
    out
}

/// The shapes, colours and candidate positions of the configured clutter blobs.
pub(super) fn clutter_slots(cfg: &ClutterConfig, w: usize, h: usize, rng: &mut SimRng) -> Vec<ClutterSlot> {
    if cfg.palette.is_empty() {
        return Vec::new();
    }
    (0..cfg.count)
        .map(|i| {
            let a = rng.uniform_in(cfg.min_radius_px, cfg.max_radius_px.max(cfg.min_radius_px));
            let b = a * rng.uniform_in(0.6, 1.0);
            let angle = rng.uniform_in(0.0, std::f64::consts::PI);
            let bright = rng.uniform_in(0.95, 1.03);
            let rgb = cfg.palette[i % cfg.palette.len()].map(|c| (c as f64 * bright).min(255.0) as f32);
            let m = a + 1.0;
            let candidates = (0..cfg.candidate_positions.max(1))
                .map(|_| {
                    (
                        rng.uniform_in(m.min(w as f64 / 2.0), (w as f64 - m).max(w as f64 / 2.0)),
                        rng.uniform_in(m.min(h as f64 / 2.0), (h as f64 - m).max(h as f64 / 2.0)),
                    )
                })
                .collect();
            ClutterSlot {
                candidates,
                a,
                b,
                angle,
                rgb,
            }
        })
        .collect()
}

/// Draws the clutter blobs that can be placed clear of the markers; returns them.
pub(super) fn draw_clutter(
    buffer: &mut [[f32; 3]],
    w: usize,
    h: usize,
    cam: &CameraRaster,
    spheres: &[SphereFrame],
    cfg: &ClutterConfig,
) -> Vec<ClutterBlob> {
    let mut drawn = Vec::new();
    for slot in &cam.clutter {
        let clear = |&(cx, cy): &(f64, f64)| {
            spheres.iter().all(|s| match (s.drawable, s.outline.bound) {
                (true, Some((c, r))) => (cx - c.u).hypot(cy - c.v) > r + slot.a + cfg.clearance_px,
                _ => true,
            })
        };
        let Some(&(cx, cy)) = slot.candidates.iter().find(|p| clear(p)) else {
            continue;
        };
        let (sa, ca) = slot.angle.sin_cos();
        let ext = slot.a + 1.5;
        let x0 = (cx - ext).floor().max(0.0) as usize;
        let x1 = ((cx + ext).ceil() as usize).min(w - 1);
        let y0 = (cy - ext).floor().max(0.0) as usize;
        let y1 = ((cy + ext).ceil() as usize).min(h - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let (p, q) = (dx * ca + dy * sa, -dx * sa + dy * ca);
                let (pa, qb) = (p / slot.a, q / slot.b);
                let rho = (pa * pa + qb * qb).sqrt();
                let coverage = if rho < 0.5 {
                    1.0
                } else {
                    // signed distance to the boundary ≈ (ρ − 1)/|∇ρ|
                    let grad = ((p / (slot.a * slot.a)).powi(2) + (q / (slot.b * slot.b)).powi(2)).sqrt() / rho;
                    (0.5 - (rho - 1.0) / grad).clamp(0.0, 1.0)
                };
                if coverage <= 0.0 {
                    continue;
                }
                // mild darkening towards the rim, like a matte bump
                let shade = (1.0 - 0.06 * rho.min(1.0).powi(2)) as f32;
                let cov = coverage as f32;
                let px = &mut buffer[y * w + x];
                for (p, &c) in px.iter_mut().zip(&slot.rgb) {
                    *p = *p * (1.0 - cov) + c * shade * cov;
                }
            }
        }
        drawn.push(ClutterBlob {
            centre: PixelUv::new(cx, cy),
            semi_major_px: slot.a,
            semi_minor_px: slot.b,
            angle_rad: slot.angle,
            rgb: slot.rgb.map(|c| c.round() as u8),
        });
    }
    drawn
}

/// Which side of a sphere's silhouette a pixel lies, from its ray's angle to the
/// sphere's centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PixelClass {
    /// Surely outside (or the sphere is not drawn).
    Outside,
    /// Within about a pixel of the silhouette's edge: supersampled.
    Edge,
    /// Surely inside: one sample at the pixel centre.
    Inside,
}

/// The sphere pass of one camera: what it reads to draw the spheres of one frame.
struct SpherePass<'a> {
    cam: &'a CameraRaster,
    rig: &'a StereoRig,
    light: &'a LightStyle,
    /// Unit direction towards the light, rig frame.
    to_light: &'a Vector3<f64>,
    spheres: &'a [SphereFrame],
    /// Supersampling N.
    n_ss: usize,
    /// 1/N², the weight of one supersample.
    inv_n2: f64,
}

impl StereoRenderer {
    /// Draws the spheres over the background of camera `k` in the working buffer: only
    /// the rows and merged column spans of their pixel boxes. Returns their coverage.
    pub(super) fn draw_spheres(&mut self, k: usize, spheres: &[SphereFrame]) -> [Coverage; 2] {
        let mut cov = [Coverage::default(); 2];
        let w = self.config.width as usize;
        let boxes: Vec<PixelBox> = spheres.iter().filter(|s| s.drawable).filter_map(|s| s.bbox).collect();
        if boxes.is_empty() {
            return cov;
        }
        let y_lo = boxes.iter().map(|b| b.y0).min().unwrap_or(0);
        let y_hi = boxes.iter().map(|b| b.y1).max().unwrap_or(0);
        let n_ss = self.config.supersample.max(1) as usize;
        let pass = SpherePass {
            cam: &self.cams[k],
            rig: &self.rig,
            light: &self.config.light,
            to_light: &self.light,
            spheres,
            n_ss,
            inv_n2: 1.0 / (n_ss * n_ss) as f64,
        };
        for y in y_lo..=y_hi {
            for (x0, x1) in row_spans(&boxes, y) {
                for x in x0..=x1 {
                    pass.draw_pixel(&mut self.buffer, &mut cov, x, y, y * w + x);
                }
            }
        }
        cov
    }

    /// Lighting ramp, noise and quantisation of the working buffer into an image.
    pub(super) fn finish(&self, side: Side, frame_index: u64) -> RgbImage {
        let (w, h) = (self.config.width, self.config.height);
        let gain = RampGain::new(&self.config.ramp, w, h, frame_index);
        let sigma = self.config.noise_sigma as f32;
        let mut rng = SimRng::stream(
            self.seed ^ NOISE_SALT,
            frame_index.wrapping_mul(2) + side.index() as u64,
        );
        let mut img = RgbImage::new(w, h);
        let raw: &mut [u8] = &mut img;
        let w = w as usize;
        if self.config.chroma_row_sigma_px > 0.0 {
            let low_pass = ChromaRowLowPass::new(self.config.chroma_row_sigma_px);
            let mut row = vec![[0.0f32; 3]; w];
            for (y, (out_row, in_row)) in raw.chunks_exact_mut(3 * w).zip(self.buffer.chunks_exact(w)).enumerate() {
                let row_gain = gain.row(y);
                for (x, (o, px)) in row.iter_mut().zip(in_row).enumerate() {
                    let g = gain.at(row_gain, x);
                    for (o, &p) in o.iter_mut().zip(px) {
                        *o = p * g;
                        if sigma > 0.0 {
                            *o += sigma * irwin_hall_normal(&mut rng);
                        }
                    }
                }
                low_pass.apply(&mut row);
                for (o, px) in out_row.chunks_exact_mut(3).zip(&row) {
                    for (o, &val) in o.iter_mut().zip(px) {
                        *o = (val + 0.5) as u8;
                    }
                }
            }
            return img;
        }
        for (y, (out_row, in_row)) in raw.chunks_exact_mut(3 * w).zip(self.buffer.chunks_exact(w)).enumerate() {
            let row_gain = gain.row(y);
            for (x, (o, px)) in out_row.chunks_exact_mut(3).zip(in_row).enumerate() {
                let g = gain.at(row_gain, x);
                for (o, &p) in o.iter_mut().zip(px) {
                    let mut val = p * g;
                    if sigma > 0.0 {
                        val += sigma * irwin_hall_normal(&mut rng);
                    }
                    // float-to-int casts saturate: this is round-half-up clamped to 0..=255
                    *o = (val + 0.5) as u8;
                }
            }
        }
        img
    }
}

/// A Gaussian low-pass of the chroma along a row: each pixel's RGB split into BT.601
/// luma and chroma (Y, Cb, Cr, full range as JPEG's), Cb and Cr convolved with a
/// normalised Gaussian of σ px over ±⌈3σ⌉ (taps beyond the row's ends left out and
/// the rest renormalised), Y kept, and the three turned back into RGB.
struct ChromaRowLowPass {
    taps: Vec<f32>,
}

impl ChromaRowLowPass {
    fn new(sigma_px: f64) -> Self {
        let radius = (3.0 * sigma_px).ceil() as i64;
        let taps = (-radius..=radius)
            .map(|k| (-0.5 * (k as f64 / sigma_px).powi(2)).exp() as f32)
            .collect();
        Self { taps }
    }

    fn apply(&self, row: &mut [[f32; 3]]) {
        let ycc: Vec<[f32; 3]> = row
            .iter()
            .map(|&[r, g, b]| {
                [
                    0.299 * r + 0.587 * g + 0.114 * b,
                    -0.168_736 * r - 0.331_264 * g + 0.5 * b,
                    0.5 * r - 0.418_688 * g - 0.081_312 * b,
                ]
            })
            .collect();
        let radius = (self.taps.len() / 2) as i64;
        let n = row.len() as i64;
        for (x, out) in row.iter_mut().enumerate() {
            let (mut cb, mut cr, mut wsum) = (0.0f32, 0.0f32, 0.0f32);
            for (k, &w) in self.taps.iter().enumerate() {
                let xs = x as i64 + k as i64 - radius;
                if (0..n).contains(&xs) {
                    let c = &ycc[xs as usize];
                    cb += w * c[1];
                    cr += w * c[2];
                    wsum += w;
                }
            }
            let (y, cb, cr) = (ycc[x][0], cb / wsum, cr / wsum);
            *out = [y + 1.402 * cr, y - 0.344_136 * cb - 0.714_136 * cr, y + 1.772 * cb];
        }
    }
}

/// The column spans of the boxes that cover row `y`, sorted and merged where they
/// overlap or touch.
fn row_spans(boxes: &[PixelBox], y: usize) -> Vec<(usize, usize)> {
    let mut spans: Vec<(usize, usize)> = boxes
        .iter()
        .filter(|b| b.y0 <= y && y <= b.y1)
        .map(|b| (b.x0, b.x1))
        .collect();
    spans.sort_unstable();
    let mut merged: Vec<(usize, usize)> = Vec::with_capacity(2);
    for sp in spans {
        match merged.last_mut() {
            Some(last) if sp.0 <= last.1 + 1 => last.1 = last.1.max(sp.1),
            _ => merged.push(sp),
        }
    }
    merged
}

impl SpherePass<'_> {
    /// Draws pixel (x, y) (buffer index `idx`): nothing when its ray misses both
    /// silhouettes' bands, one exact sample when it is inside without an edge nearby,
    /// else N×N supersamples.
    fn draw_pixel(&self, buffer: &mut [[f32; 3]], cov: &mut [Coverage; 2], x: usize, y: usize, idx: usize) {
        let d = self.cam.rays[idx];
        if d.x.is_nan() {
            return;
        }
        let class = self.classify(&d);
        if class.contains(&PixelClass::Edge) {
            buffer[idx] = self.supersample(buffer[idx], &class, cov, x, y);
        } else if class.contains(&PixelClass::Inside) {
            // one exact sample at the pixel centre, nearest hit wins
            if let Some((i, t)) = self.nearest_hit(&class, &d, cov, 1.0) {
                buffer[idx] = self.shade(&self.spheres[i], &d, t).map(|v| v as f32);
                cov[i].add_visible(x as f64, y as f64, 1.0);
            }
        }
    }

    /// The class of a ray against each sphere.
    fn classify(&self, d: &Vector3<f64>) -> [PixelClass; 2] {
        let mut class = [PixelClass::Outside; 2];
        for (c, s) in class.iter_mut().zip(self.spheres) {
            if !s.drawable {
                continue;
            }
            let cos = d.dot(&s.axis);
            if cos > s.cos_inner {
                *c = PixelClass::Inside;
            } else if cos >= s.cos_outer {
                *c = PixelClass::Edge;
            }
        }
        class
    }

    /// The nearest sphere hit by ray `r` among those not classed outside, and the
    /// distance; every hit counts `weight` towards its sphere's unoccluded coverage.
    fn nearest_hit(
        &self,
        class: &[PixelClass; 2],
        r: &Vector3<f64>,
        cov: &mut [Coverage; 2],
        weight: f64,
    ) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        for (i, s) in self.spheres.iter().enumerate() {
            if class[i] != PixelClass::Outside
                && let Some(t) = hit(s, r)
            {
                cov[i].unoccluded += weight;
                if best.is_none_or(|(_, bt)| t < bt) {
                    best = Some((i, t));
                }
            }
        }
        best
    }

    /// Colour of pixel (x, y) over background `bg` from N×N exact rays.
    fn supersample(
        &self,
        bg: [f32; 3],
        class: &[PixelClass; 2],
        cov: &mut [Coverage; 2],
        x: usize,
        y: usize,
    ) -> [f32; 3] {
        let n_ss = self.n_ss;
        let mut acc = [0.0f64; 3];
        for sy in 0..n_ss {
            let v = y as f64 - 0.5 + (sy as f64 + 0.5) / n_ss as f64;
            for sx in 0..n_ss {
                let u = x as f64 - 0.5 + (sx as f64 + 0.5) / n_ss as f64;
                let mut col = [bg[0] as f64, bg[1] as f64, bg[2] as f64];
                if let Some(r) = self.cam.ray_at(self.rig, u, v)
                    && let Some((i, t)) = self.nearest_hit(class, &r, cov, self.inv_n2)
                {
                    col = self.shade(&self.spheres[i], &r, t);
                    cov[i].add_visible(u, v, self.inv_n2);
                }
                for c in 0..3 {
                    acc[c] += col[c];
                }
            }
        }
        acc.map(|a| (a * self.inv_n2) as f32)
    }

    /// Shade of a sphere hit by unit ray `d` at distance `t`: ambient + Lambert on the
    /// albedo, plus a white Blinn–Phong highlight.
    fn shade(&self, s: &SphereFrame, d: &Vector3<f64>, t: f64) -> [f64; 3] {
        let l = self.light;
        let n = (d * t - s.rel) / s.radius;
        let lambert = n.dot(self.to_light).max(0.0);
        let half = self.to_light - d;
        let hn = half.norm();
        let spec = if hn > 0.0 && l.specular > 0.0 {
            l.specular * 255.0 * (n.dot(&half) / hn).max(0.0).powf(l.shininess)
        } else {
            0.0
        };
        let k = l.ambient + l.diffuse * lambert;
        s.albedo.map(|a| a * k + spec)
    }
}

/// The illumination gain of a frame: the temporal triangle wave times the spatial ramp,
/// which is linear along a row: g(x) = row_gain + slope·x.
struct RampGain {
    temporal: f64,
    spatial: bool,
    amplitude: f64,
    sin_angle: f64,
    p_min: f64,
    inv_span: f64,
    slope: f64,
}

impl RampGain {
    fn new(ramp: &super::config::LightingRamp, w: u32, h: u32, frame_index: u64) -> Self {
        let temporal = if ramp.temporal_amplitude != 0.0 && ramp.temporal_period_frames > 0.0 {
            let phase = (frame_index as f64 / ramp.temporal_period_frames).fract();
            1.0 + ramp.temporal_amplitude * (1.0 - 4.0 * (phase - 0.5).abs())
        } else {
            1.0
        };
        let (sa, ca) = ramp.spatial_angle_deg.to_radians().sin_cos();
        let corners = [
            (0.0, 0.0),
            (w as f64 - 1.0, 0.0),
            (0.0, h as f64 - 1.0),
            (w as f64 - 1.0, h as f64 - 1.0),
        ];
        let proj: Vec<f64> = corners.iter().map(|(u, v)| u * ca + v * sa).collect();
        let p_min = proj.iter().cloned().fold(f64::MAX, f64::min);
        let p_max = proj.iter().cloned().fold(f64::MIN, f64::max);
        let spatial = ramp.spatial_amplitude != 0.0 && p_max > p_min;
        let a_s = ramp.spatial_amplitude;
        let (inv_span, slope) = if spatial {
            (1.0 / (p_max - p_min), 2.0 * a_s * ca / (p_max - p_min))
        } else {
            (0.0, 0.0)
        };
        Self {
            temporal,
            spatial,
            amplitude: a_s,
            sin_angle: sa,
            p_min,
            inv_span,
            slope,
        }
    }

    /// The spatial gain at the start of row `y`.
    fn row(&self, y: usize) -> f64 {
        if self.spatial {
            1.0 + self.amplitude * (2.0 * (y as f64 * self.sin_angle - self.p_min) * self.inv_span - 1.0)
        } else {
            1.0
        }
    }

    /// The gain at column `x` of a row whose spatial gain starts at `row_gain`.
    fn at(&self, row_gain: f64, x: usize) -> f32 {
        (self.temporal * (row_gain + self.slope * x as f64)) as f32
    }
}

/// Approximately standard normal: the centred, scaled sum of four 16-bit uniforms from
/// one 64-bit draw (Irwin–Hall, variance exactly 1 up to 2⁻³², bounded at ±√12).
fn irwin_hall_normal(rng: &mut SimRng) -> f32 {
    let x = rng.next_u64();
    let s = (x & 0xFFFF) + ((x >> 16) & 0xFFFF) + ((x >> 32) & 0xFFFF) + (x >> 48);
    // each term: mean 32767.5, variance (65536² − 1)/12
    const SCALE: f64 = 1.0 / (65536.0 * 0.577_350_269_189_625_8);
    ((s as f64 - 131_070.0) * SCALE) as f32
}
