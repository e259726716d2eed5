//! A photograph as the background of both views: the picture lies on a fronto-parallel
//! plane at a stated depth in the rig frame, and each pixel's own viewing ray (the
//! renderer's camera model, yaw and distortion included) is intersected with that plane
//! and samples the picture there, bilinearly. The right view therefore sees the picture
//! shifted by the disparity of that depth, ku·D/Z, as a real far background would be.
//!
//! The picture is laid on the plane so that it fills the view of camera 1: the plane
//! point (X, Y, Z) falls on picture column (u0 + ku (X + D/2)/Z) × picture_width / width
//! and row (v0 + kv Y/Z) × picture_height / height, with camera 1's intrinsics; outside
//! the picture the nearest edge pixel is repeated.

use image::RgbImage;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::RenderError;
use crate::rig::StereoRig;

/// The photographs bundled with the crate (`fixtures/backgrounds/`, made by
/// `tools/make_backgrounds.py`; licences in `fixtures/backgrounds/LICENSES.md`), by name.
pub const BUNDLED_PHOTOS: [(&str, &[u8]); 3] = [
    (
        "astronaut",
        include_bytes!("../../../fixtures/backgrounds/astronaut.jpg"),
    ),
    ("chelsea", include_bytes!("../../../fixtures/backgrounds/chelsea.jpg")),
    ("rocket", include_bytes!("../../../fixtures/backgrounds/rocket.jpg")),
];

/// The most pixels of a photograph read from a file (its decoded RGB size stays below
/// 200 MB).
const MAX_PHOTO_PIXELS: u64 = 64 * 1024 * 1024;

/// A photograph behind the markers (`[render.photo]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhotoBackground {
    /// A bundled photograph's name (`astronaut`, `chelsea`, `rocket`) or the path of a
    /// PNG or JPEG file (relative paths from the working directory). Default `chelsea`.
    pub image: String,
    /// Depth Z of the picture's plane in the rig frame, mm. Default 3000 (a disparity of
    /// 50 px on the paper's rig).
    pub depth_mm: f64,
}

impl Default for PhotoBackground {
    fn default() -> Self {
        Self {
            image: "chelsea".into(),
            depth_mm: 3000.0,
        }
    }
}

impl PhotoBackground {
    /// The photograph's pixels: a bundled one by name, else the file.
    pub fn load(&self) -> Result<RgbImage, RenderError> {
        let bad = |m: String| RenderError::Photo(format!("{}: {m}", self.image));
        if !(self.depth_mm.is_finite() && self.depth_mm > 0.0) {
            return Err(bad("depth_mm must be finite and positive".into()));
        }
        let bytes = match BUNDLED_PHOTOS.iter().find(|(n, _)| *n == self.image) {
            Some((_, b)) => b.to_vec(),
            None => std::fs::read(&self.image).map_err(|e| bad(e.to_string()))?,
        };
        let reader = || {
            image::ImageReader::new(std::io::Cursor::new(&bytes[..]))
                .with_guessed_format()
                .map_err(|e| bad(e.to_string()))
        };
        let (w, h) = reader()?.into_dimensions().map_err(|e| bad(e.to_string()))?;
        if w == 0 || h == 0 || w as u64 * h as u64 > MAX_PHOTO_PIXELS {
            return Err(bad(format!("{w}×{h} pixels is empty or too large")));
        }
        let img = reader()?.decode().map_err(|e| bad(e.to_string()))?;
        Ok(img.to_rgb8())
    }
}

/// The background of one camera from its rays (unit, rig frame, row-major; NaN where
/// undefined) and optical centre: the photograph on the plane Z = `depth_mm`.
pub(super) fn photo_background(
    photo: &RgbImage,
    depth_mm: f64,
    rig: &StereoRig,
    centre_rig: &Vector3<f64>,
    rays: &[Vector3<f64>],
    size: (u32, u32),
) -> Vec<[f32; 3]> {
    let c = &rig.left;
    let sx = photo.width() as f64 / size.0 as f64;
    let sy = photo.height() as f64 / size.1 as f64;
    rays.iter()
        .map(|d| {
            let t = (depth_mm - centre_rig.z) / d.z;
            if !(t.is_finite() && t > 0.0) {
                return [0.0; 3];
            }
            let p = centre_rig + d * t;
            let u = (c.u0 + c.ku * (p.x + rig.baseline_mm / 2.0) / depth_mm) * sx;
            let v = (c.v0 + c.kv * p.y / depth_mm) * sy;
            bilinear(photo, u, v)
        })
        .collect()
}

/// The picture at (u, v) (pixel-centre convention), bilinear, edges repeated.
fn bilinear(img: &RgbImage, u: f64, v: f64) -> [f32; 3] {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let u = u.clamp(0.0, w - 1.0);
    let v = v.clamp(0.0, h - 1.0);
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = ((u - x0) as f32, (v - y0) as f32);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let x1 = (x0 + 1).min(img.width() - 1);
    let y1 = (y0 + 1).min(img.height() - 1);
    let px = |x: u32, y: u32| img.get_pixel(x, y).0.map(f32::from);
    let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
    std::array::from_fn(|i| {
        let top = a[i] + (b[i] - a[i]) * fx;
        let bottom = c[i] + (d[i] - c[i]) * fx;
        top + (bottom - top) * fy
    })
}
