//! The scene as each camera sees it: the viewing ray of every pixel, precomputed once
//! (undistorted by Newton's method, rotated into the rig frame), and each frame the
//! spheres prepared for that camera (the cone they subtend, the pixel box they can
//! touch) with the ray–sphere intersection that decides what a ray hits.

use image::RgbImage;
use nalgebra::{Matrix3, Vector3};

use super::config::{RenderConfig, SphereStyle};
use super::photo::photo_background;
use super::raster::{ClutterSlot, background_texture, clutter_slots};
use super::truth::{OutlineTruth, outline_truth};
use super::{BACKGROUND_SALT, CLUTTER_SALT};
use crate::rig::{Side, StereoRig};
use crate::sim::rng::SimRng;
use crate::sim::silhouette::undistort_normalised;

/// Per-camera precomputed state.
#[derive(Debug, Clone)]
pub(super) struct CameraRaster {
    pub side: Side,
    /// Optical centre in the rig frame, mm.
    pub centre_rig: Vector3<f64>,
    /// Rotation from camera to rig frame.
    pub rig_from_cam: Matrix3<f64>,
    /// Unit viewing ray of each pixel centre in the rig frame, row-major; NaN where the
    /// distortion model cannot be inverted.
    pub rays: Vec<Vector3<f64>>,
    /// Largest angle between neighbouring pixels' rays, radians.
    pub pixel_angle: f64,
    /// Background colour of each pixel, row-major.
    pub background: Vec<[f32; 3]>,
    /// The clutter blobs' shapes and candidate positions.
    pub clutter: Vec<ClutterSlot>,
}

impl CameraRaster {
    /// The rays, background and clutter of camera `side`; the background is the
    /// photograph `photo` on the plane at its depth (mm) when one is given.
    pub fn build(
        rig: &StereoRig,
        config: &RenderConfig,
        seed: u64,
        side: Side,
        photo: Option<(&RgbImage, f64)>,
    ) -> Self {
        let (w, h) = (config.width as usize, config.height as usize);
        let centre_rig = rig.rig_from_camera(side, &Vector3::zeros());
        let col = |e: Vector3<f64>| rig.rig_from_camera(side, &e) - centre_rig;
        let rig_from_cam = Matrix3::from_columns(&[col(Vector3::x()), col(Vector3::y()), col(Vector3::z())]);
        let mut cam = Self {
            side,
            centre_rig,
            rig_from_cam,
            rays: Vec::with_capacity(w * h),
            pixel_angle: 0.0,
            background: Vec::new(),
            clutter: Vec::new(),
        };
        for y in 0..h {
            for x in 0..w {
                let r = cam
                    .ray_at(rig, x as f64, y as f64)
                    .unwrap_or(Vector3::new(f64::NAN, f64::NAN, f64::NAN));
                cam.rays.push(r);
            }
        }
        cam.pixel_angle = largest_neighbour_angle(&cam.rays, w, h);
        let k = side.index() as u64;
        cam.background = match photo {
            Some((img, depth_mm)) => photo_background(
                img,
                depth_mm,
                rig,
                &centre_rig,
                &cam.rays,
                (config.width, config.height),
            ),
            None => background_texture(&config.background, w, h, &mut SimRng::stream(seed ^ BACKGROUND_SALT, k)),
        };
        cam.clutter = clutter_slots(&config.clutter, w, h, &mut SimRng::stream(seed ^ CLUTTER_SALT, k));
        cam
    }

    /// Unit viewing ray through pixel position (u, v), rig frame.
    pub fn ray_at(&self, rig: &StereoRig, u: f64, v: f64) -> Option<Vector3<f64>> {
        let c = rig.camera(self.side);
        let (x, y) = undistort_normalised(c, (u - c.u0) / c.ku, (v - c.v0) / c.kv)?;
        Some(self.rig_from_cam * Vector3::new(x, y, 1.0).normalize())
    }
}

/// Largest angle between the rays of horizontally or vertically neighbouring pixels
/// (row-major `w` × `h`), radians; 1 mrad when there is none. The chord between unit
/// vectors is ≥ angle·(1 − angle²/24): for sub-milliradian angles the chord is the angle.
fn largest_neighbour_angle(rays: &[Vector3<f64>], w: usize, h: usize) -> f64 {
    let mut max_angle: f64 = 0.0;
    for y in 0..h {
        for x in 0..w {
            let r = rays[y * w + x];
            if x + 1 < w {
                let c = (rays[y * w + x + 1] - r).norm();
                if c.is_finite() {
                    max_angle = max_angle.max(c);
                }
            }
            if y + 1 < h {
                let c = (rays[(y + 1) * w + x] - r).norm();
                if c.is_finite() {
                    max_angle = max_angle.max(c);
                }
            }
        }
    }
    if max_angle > 0.0 { max_angle } else { 1e-3 }
}

/// An inclusive box of pixels: columns `x0..=x1`, rows `y0..=y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PixelBox {
    pub x0: usize,
    pub x1: usize,
    pub y0: usize,
    pub y1: usize,
}

/// A marker as prepared for one frame in one camera.
#[derive(Debug, Clone)]
pub(super) struct SphereFrame {
    /// Centre relative to the camera centre, rig frame, mm.
    pub rel: Vector3<f64>,
    /// Unit direction of the centre from the camera.
    pub axis: Vector3<f64>,
    /// Radius, mm.
    pub radius: f64,
    /// |rel|² − radius², the constant term of the ray–sphere equation.
    pub c_minus_r2: f64,
    /// Rays with a cosine to `axis` above this are surely inside the silhouette (2: none).
    pub cos_inner: f64,
    /// Rays with a cosine to `axis` below this are surely outside it.
    pub cos_outer: f64,
    /// Albedo, 8-bit scale.
    pub albedo: [f64; 3],
    /// Pixels the sphere can touch, `None` when off-image or behind.
    pub bbox: Option<PixelBox>,
    /// The truth of the exact outline.
    pub outline: OutlineTruth,
    /// Whether the sphere is drawn at all.
    pub drawable: bool,
}

/// Prepares a sphere (rig-frame `centre`, mm) for camera `cam` of `rig` in a `w` × `h`
/// image: its cone, outline truth and pixel box. A camera inside the sphere sees
/// nothing of it.
pub(super) fn prepare_sphere(
    rig: &StereoRig,
    cam: &CameraRaster,
    centre: &Vector3<f64>,
    style: &SphereStyle,
    (w, h): (f64, f64),
) -> SphereFrame {
    let rel = centre - cam.centre_rig;
    let d = rel.norm();
    let radius = style.radius_mm;
    let mut s = SphereFrame {
        rel,
        axis: if d > 0.0 { rel / d } else { Vector3::z() },
        radius,
        c_minus_r2: d * d - radius * radius,
        cos_inner: 2.0,
        cos_outer: 2.0,
        albedo: style.rgb.map(|c| c as f64),
        bbox: None,
        outline: OutlineTruth::default(),
        drawable: false,
    };
    if d <= radius {
        return s;
    }
    let beta = (radius / d).asin();
    let margin = 1.25 * cam.pixel_angle;
    s.cos_inner = if beta > margin { (beta - margin).cos() } else { 2.0 };
    s.cos_outer = (beta + margin).min(std::f64::consts::PI).cos();
    s.outline = outline_truth(rig, cam.side, centre, radius, (w, h));
    s.bbox = match s.outline.extent {
        Some(e) => {
            // 2 px beyond the outline covers the polygon's chord sag and the
            // anti-aliasing band
            let (x0, x1) = ((e.u0 - 2.0).floor(), (e.u1 + 2.0).ceil());
            let (y0, y1) = ((e.v0 - 2.0).floor(), (e.v1 + 2.0).ceil());
            (x1 >= 0.0 && y1 >= 0.0 && x0 <= w - 1.0 && y0 <= h - 1.0).then(|| PixelBox {
                x0: x0.max(0.0) as usize,
                x1: x1.min(w - 1.0) as usize,
                y0: y0.max(0.0) as usize,
                y1: y1.min(h - 1.0) as usize,
            })
        }
        // the tangent cone reaches behind the camera: unbounded silhouette
        None => Some(PixelBox {
            x0: 0,
            x1: w as usize - 1,
            y0: 0,
            y1: h as usize - 1,
        }),
    };
    s.drawable = s.bbox.is_some();
    s
}

/// Ray–sphere intersection: distance along unit ray `d` from the camera centre to the
/// nearer hit, if any.
pub(super) fn hit(s: &SphereFrame, d: &Vector3<f64>) -> Option<f64> {
    let b = d.dot(&s.rel);
    let disc = b * b - s.c_minus_r2;
    if disc < 0.0 {
        return None;
    }
    let t = b - disc.sqrt();
    (t > 0.0).then_some(t)
}
