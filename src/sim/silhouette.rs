//! Geometry of a sphere's image through the rig model: inverse lens distortion, the
//! exact silhouette outline (the tangent cone of the sphere pushed through eq. 2 with
//! radial distortion), and the closed-form silhouette ellipse of an ideal pinhole.
//!
//! The silhouette of a sphere seen off-axis is not a disc centred on the projected
//! centre: through a pinhole it is an ellipse elongated along the line to the principal
//! point, and its centroid lies slightly further out than the image of the sphere's
//! centre (by about ku·β²·tan φ·sec² φ pixels, β the cone's half angle, φ the centre's
//! angle off the axis). These helpers give that centroid exactly.

use std::f64::consts::TAU;

use nalgebra::Vector3;

use crate::model::PixelUv;
use crate::rig::{Camera, Side, StereoRig};

/// Inverts the radial model of [`Camera::pixel_of_camera_point`] in normalised
/// coordinates ([`crate::rig::undistort_radial`] with the camera's k1, k2).
pub fn undistort_normalised(cam: &Camera, xd: f64, yd: f64) -> Option<(f64, f64)> {
    crate::rig::undistort_radial(cam.k1, cam.k2, xd, yd)
}

/// The outline of the silhouette of a sphere (rig-frame centre, radius, mm) in camera
/// `side`: `n` pixels on the boundary, in order, each the image of one ray of the
/// tangent cone. `None` when the camera centre is inside the sphere or part of the cone
/// does not lie in front of the camera (an unbounded silhouette).
pub fn silhouette_outline(
    rig: &StereoRig,
    side: Side,
    centre_rig_mm: &Vector3<f64>,
    radius_mm: f64,
    n: usize,
) -> Option<Vec<PixelUv>> {
    let c = rig.camera_from_rig(side, centre_rig_mm);
    let d = c.norm();
    if d <= radius_mm * (1.0 + 1e-12) || n < 3 {
        return None;
    }
    let axis = c / d;
    let sin_b = radius_mm / d;
    let cos_b = (1.0 - sin_b * sin_b).sqrt();
    let helper = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = axis.cross(&helper).normalize();
    let e2 = axis.cross(&e1);
    let cam = rig.camera(side);
    (0..n)
        .map(|k| {
            let (s, co) = (TAU * k as f64 / n as f64).sin_cos();
            let dir = axis * cos_b + (e1 * co + e2 * s) * sin_b;
            if dir.z <= 1e-6 {
                return None;
            }
            cam.pixel_of_camera_point(&dir)
        })
        .collect()
}

/// Area (px²) and area centroid of a simple polygon (shoelace formula), either winding.
/// `None` for a degenerate polygon.
pub fn polygon_area_centroid(points: &[PixelUv]) -> Option<(f64, PixelUv)> {
    if points.len() < 3 {
        return None;
    }
    let o = points[0];
    let (mut a2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..points.len() {
        let p = points[i];
        let q = points[(i + 1) % points.len()];
        let (x0, y0, x1, y1) = (p.u - o.u, p.v - o.v, q.u - o.u, q.v - o.v);
        let cross = x0 * y1 - x1 * y0;
        a2 += cross;
        cx += (x0 + x1) * cross;
        cy += (y0 + y1) * cross;
    }
    if a2.abs() < 1e-300 {
        return None;
    }
    Some((
        a2.abs() / 2.0,
        PixelUv::new(o.u + cx / (3.0 * a2), o.v + cy / (3.0 * a2)),
    ))
}

/// The silhouette ellipse of a sphere through an ideal pinhole (distortion ignored).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SilhouetteEllipse {
    /// Centre (= area centroid) of the ellipse, pixels.
    pub centroid: PixelUv,
    /// Area, px².
    pub area_px: f64,
    /// Semi-axis along the line from the principal point, normalised image units.
    pub radial_semi_axis: f64,
    /// Semi-axis across that line, normalised image units.
    pub tangential_semi_axis: f64,
}

/// Closed form of the silhouette of a sphere with camera-frame centre `c_cam_mm` and
/// radius `radius_mm` through the pinhole of `cam` (its k1, k2 are ignored). With φ the
/// angle of the centre off the optical axis and β = asin(R/|c|) the tangent cone's half
/// angle, the tangent rays in the plane of the axis and the centre meet the image plane
/// at tan(φ ± β), so the ellipse's centre is at
/// (tan(φ+β) + tan(φ−β))/2 = sin 2φ / (cos 2φ + cos 2β) along the radial direction.
/// `None` when the cone is not entirely in front of the camera.
pub fn ideal_silhouette_ellipse(cam: &Camera, c_cam_mm: &Vector3<f64>, radius_mm: f64) -> Option<SilhouetteEllipse> {
    let d = c_cam_mm.norm();
    if d <= radius_mm {
        return None;
    }
    let rho = c_cam_mm.x.hypot(c_cam_mm.y);
    let phi = rho.atan2(c_cam_mm.z);
    let beta = (radius_mm / d).asin();
    if phi + beta >= std::f64::consts::FRAC_PI_2 - 1e-9 {
        return None;
    }
    let xc = (2.0 * phi).sin() / ((2.0 * phi).cos() + (2.0 * beta).cos());
    let a = ((phi + beta).tan() - (phi - beta).tan()) / 2.0;
    let (sp, cp) = phi.sin_cos();
    let b2 = (xc * sp + cp).powi(2) / beta.cos().powi(2) - xc * xc - 1.0;
    let b = b2.max(0.0).sqrt();
    let (cos_psi, sin_psi) = if rho > 0.0 {
        (c_cam_mm.x / rho, c_cam_mm.y / rho)
    } else {
        (1.0, 0.0)
    };
    Some(SilhouetteEllipse {
        centroid: PixelUv::new(cam.u0 + cam.ku * xc * cos_psi, cam.v0 + cam.kv * xc * sin_psi),
        area_px: std::f64::consts::PI * a * b * cam.ku * cam.kv,
        radial_semi_axis: a,
        tangential_semi_axis: b,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistort_inverts_the_radial_model() {
        let mut cam = Camera::ideal(1000.0, 320.0, 240.0);
        cam.k1 = -0.15;
        cam.k2 = 0.02;
        for (x, y) in [(0.3, -0.25), (0.0, 0.0), (-0.01, 0.2), (0.5, 0.4)] {
            let f = cam.distortion_factor(x, y);
            let (ux, uy) = undistort_normalised(&cam, x * f, y * f).unwrap();
            assert!((ux - x).abs() < 1e-13 && (uy - y).abs() < 1e-13);
        }
    }

    #[test]
    fn outline_polygon_matches_the_closed_form_ellipse() {
        let rig = StereoRig::paper_nominal();
        let p = Vector3::new(240.0, -130.0, 1100.0);
        let outline = silhouette_outline(&rig, Side::Left, &p, 35.0, 720).unwrap();
        let (area, c) = polygon_area_centroid(&outline).unwrap();
        let e = ideal_silhouette_ellipse(&rig.left, &rig.camera_from_rig(Side::Left, &p), 35.0).unwrap();
        // an inscribed 720-gon loses (2π/720)²/6 ≈ 1.3e-5 of the area; its vertices are
        // evenly spaced about the centre's ray, not the ellipse's centre, so its centroid
        // is off by O((2π/720)²) of the ~1 px centre offset: ~1e-5 px
        assert!((area / e.area_px - 1.0).abs() < 3e-5, "{area} vs {}", e.area_px);
        assert!(c.distance(&e.centroid) < 1e-4, "{c:?} vs {:?}", e.centroid);
    }
}
