//! The stereo rig of the paper's Fig. 1: two pinhole cameras on a common baseline
//! (eqs. 1–2), with optional radial lens distortion for simulation.
//!
//! Rig frame (the paper's XYZ): origin midway between the optical centres, X to the
//! right (from camera 1, the left one, towards camera 2), Y down, Z forward. Camera 1
//! sits at X = −D/2 and camera 2 at X = +D/2. A positive yaw turns that camera's optical
//! axis towards +X. All lengths are millimetres, all pixel coordinates are pixels.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::model::{ParamVector, PixelUv, StereoPixels};

/// One camera of the rig: intrinsics (eq. 2), yaw (eq. 1) and radial distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Horizontal focal length in pixels, the paper's k_iu.
    pub ku: f64,
    /// Vertical focal length in pixels, the paper's k_iv.
    pub kv: f64,
    /// Principal point, horizontal (u_i0), pixels.
    pub u0: f64,
    /// Principal point, vertical (v_i0), pixels.
    pub v0: f64,
    /// Yaw α_i of the optical axis about the rig's Y axis, radians (positive towards +X).
    pub yaw_rad: f64,
    /// Radial distortion coefficient of r² in normalised coordinates (0: none).
    #[serde(default)]
    pub k1: f64,
    /// Radial distortion coefficient of r⁴ in normalised coordinates (0: none).
    #[serde(default)]
    pub k2: f64,
}

impl Camera {
    /// An ideal camera: square pixels, no yaw, no distortion.
    pub fn ideal(k: f64, u0: f64, v0: f64) -> Self {
        Self {
            ku: k,
            kv: k,
            u0,
            v0,
            yaw_rad: 0.0,
            k1: 0.0,
            k2: 0.0,
        }
    }

    /// Pixel of a point given in this camera's frame (eq. 2 with radial distortion).
    /// `None` when the point is not in front of the camera.
    pub fn pixel_of_camera_point(&self, p_cam_mm: &Vector3<f64>) -> Option<PixelUv> {
        if p_cam_mm.z <= 1e-9 {
            return None;
        }
        let x = p_cam_mm.x / p_cam_mm.z;
        let y = p_cam_mm.y / p_cam_mm.z;
        let f = self.distortion_factor(x, y);
        Some(PixelUv {
            u: self.u0 + self.ku * x * f,
            v: self.v0 + self.kv * y * f,
        })
    }

    /// Radial distortion factor 1 + k1 r² + k2 r⁴ at normalised coordinates (x, y).
    pub fn distortion_factor(&self, x: f64, y: f64) -> f64 {
        let r2 = x * x + y * y;
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }
}

/// Inverts the radial model in normalised coordinates: given distorted
/// (xd, yd) = (x, y)·(1 + k1 r² + k2 r⁴), returns (x, y). `None` beyond the fold of the
/// model ([`undistorted_radius`]).
pub fn undistort_radial(k1: f64, k2: f64, xd: f64, yd: f64) -> Option<(f64, f64)> {
    if k1 == 0.0 && k2 == 0.0 {
        return Some((xd, yd));
    }
    let rd = xd.hypot(yd);
    if rd < 1e-300 {
        return Some((xd, yd));
    }
    let scale = undistorted_radius(k1, k2, rd)? / rd;
    (scale.is_finite() && scale > 0.0).then_some((xd * scale, yd * scale))
}

/// Inverts the radial model r_d = r (1 + k1 r² + k2 r⁴) of [`Camera::distortion_factor`]
/// in normalised coordinates: the undistorted radius r of a distorted radius `rd` > 0, by
/// Newton's method (a handful of steps for realistic coefficients). `None` beyond the
/// fold of the model (where it stops being monotonic) or for a radius that is not finite.
pub fn undistorted_radius(k1: f64, k2: f64, rd: f64) -> Option<f64> {
    if !rd.is_finite() {
        return None;
    }
    let mut r = rd;
    for _ in 0..30 {
        let r2 = r * r;
        let g = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rd;
        let dg = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2;
        if dg <= 1e-9 || !g.is_finite() {
            return None;
        }
        let step = g / dg;
        r -= step;
        if r <= 0.0 || r.is_nan() {
            return None;
        }
        if step.abs() <= 1e-15 * r {
            break;
        }
    }
    let r2 = r * r;
    let residual = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rd;
    let slope = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2;
    (residual.abs() <= 1e-12 * (1.0 + rd) && slope > 0.0).then_some(r)
}

/// Which camera of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Camera 1, at X = −D/2.
    Left,
    /// Camera 2, at X = +D/2.
    Right,
}

impl Side {
    /// Both sides, left first.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// "left" or "right".
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// The index of this camera in a left-first pair (`[left, right]`) and in per-camera
    /// random streams: 0 for camera 1, 1 for camera 2.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// X of this camera's optical centre in the rig frame (origin midway between the
    /// cameras, X from left to right), for a baseline D in any unit: −D/2 or +D/2.
    pub fn x_in_rig(self, baseline: f64) -> f64 {
        match self {
            Side::Left => -baseline / 2.0,
            Side::Right => baseline / 2.0,
        }
    }
}

/// The stereo rig: two cameras and the baseline D between their optical centres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoRig {
    /// Camera 1 (left).
    pub left: Camera,
    /// Camera 2 (right).
    pub right: Camera,
    /// Baseline D, mm.
    pub baseline_mm: f64,
}

impl StereoRig {
    /// The paper's rig in its nominal form: D = 150 mm, ku = kv = 1000 px, principal
    /// points at the centre of a 640×480 image, parallel optical axes.
    pub fn paper_nominal() -> Self {
        Self {
            left: Camera::ideal(1000.0, 320.0, 240.0),
            right: Camera::ideal(1000.0, 320.0, 240.0),
            baseline_mm: 150.0,
        }
    }

    /// The camera on `side`.
    pub fn camera(&self, side: Side) -> &Camera {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }

    /// Eq. (1): a point in the rig frame expressed in the frame of camera `side`.
    pub fn camera_from_rig(&self, side: Side, p_rig_mm: &Vector3<f64>) -> Vector3<f64> {
        let half = self.baseline_mm / 2.0;
        let (a, offset) = match side {
            Side::Left => (self.left.yaw_rad, half),
            Side::Right => (self.right.yaw_rad, -half),
        };
        let (s, c) = a.sin_cos();
        Vector3::new(
            p_rig_mm.x * c - p_rig_mm.z * s + offset * c,
            p_rig_mm.y,
            p_rig_mm.x * s + p_rig_mm.z * c + offset * s,
        )
    }

    /// The inverse of eq. (1): a point in camera `side`'s frame expressed in the rig frame.
    pub fn rig_from_camera(&self, side: Side, p_cam_mm: &Vector3<f64>) -> Vector3<f64> {
        let half = self.baseline_mm / 2.0;
        let (a, offset) = match side {
            Side::Left => (self.left.yaw_rad, half),
            Side::Right => (self.right.yaw_rad, -half),
        };
        let (s, c) = a.sin_cos();
        // camera = Rot(a) * (p + offset*e_x)  with Rot(a) = [[c, 0, -s], [0, 1, 0], [s, 0, c]]
        let x = p_cam_mm.x * c + p_cam_mm.z * s;
        let z = -p_cam_mm.x * s + p_cam_mm.z * c;
        Vector3::new(x - offset, p_cam_mm.y, z)
    }

    /// Eqs. (1)–(2): the pixels of a rig-frame point in camera `side`.
    pub fn project_side(&self, side: Side, p_rig_mm: &Vector3<f64>) -> Option<PixelUv> {
        self.camera(side)
            .pixel_of_camera_point(&self.camera_from_rig(side, p_rig_mm))
    }

    /// Eqs. (1)–(2): the pixels of a rig-frame point in both cameras.
    pub fn project(&self, p_rig_mm: &Vector3<f64>) -> Option<StereoPixels> {
        Some(StereoPixels {
            left: self.project_side(Side::Left, p_rig_mm)?,
            right: self.project_side(Side::Right, p_rig_mm)?,
        })
    }

    /// D' = D cos(α1 − α2) / (cos α1 cos α2), the equivalent baseline of eq. (6), mm.
    pub fn equivalent_baseline_mm(&self) -> f64 {
        let (a1, a2) = (self.left.yaw_rad, self.right.yaw_rad);
        self.baseline_mm * (a1 - a2).cos() / (a1.cos() * a2.cos())
    }

    /// The paper's parameter vector p (eq. 22's definition) for a target at depth
    /// `zp_mm`: [u'10, v10, u'20, v20, ku, D'ku/Zp, D'ku] with u'i0 = ui0 − ku tan αi.
    /// ku is camera 1's horizontal focal length (assumption 1 of section III-A).
    pub fn p_vector(&self, zp_mm: f64) -> ParamVector {
        let ku = self.left.ku;
        let d_ku = self.equivalent_baseline_mm() * ku;
        ParamVector([
            self.left.u0 - ku * self.left.yaw_rad.tan(),
            self.left.v0,
            self.right.u0 - ku * self.right.yaw_rad.tan(),
            self.right.v0,
            ku,
            d_ku / zp_mm,
            d_ku,
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yawed() -> StereoRig {
        let mut rig = StereoRig::paper_nominal();
        rig.left.yaw_rad = 0.02;
        rig.right.yaw_rad = -0.015;
        rig
    }

    #[test]
    fn camera_frames_round_trip() {
        let rig = yawed();
        let p = Vector3::new(40.0, -30.0, 1500.0);
        for side in Side::BOTH {
            let back = rig.rig_from_camera(side, &rig.camera_from_rig(side, &p));
            assert!((back - p).norm() < 1e-9);
        }
    }

    #[test]
    fn optical_centres_sit_at_half_baseline() {
        let rig = yawed();
        let c1 = rig.rig_from_camera(Side::Left, &Vector3::zeros());
        let c2 = rig.rig_from_camera(Side::Right, &Vector3::zeros());
        assert!((c1 - Vector3::new(-75.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((c2 - Vector3::new(75.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn positive_yaw_turns_axis_towards_plus_x() {
        let rig = yawed();
        let axis = rig.rig_from_camera(Side::Left, &Vector3::new(0.0, 0.0, 1.0))
            - rig.rig_from_camera(Side::Left, &Vector3::zeros());
        assert!(axis.x > 0.0);
    }

    #[test]
    fn parallel_rig_disparity_is_ku_d_over_z() {
        let rig = StereoRig::paper_nominal();
        let px = rig.project(&Vector3::new(10.0, 5.0, 1500.0)).expect("in front");
        assert!((px.left.u - px.right.u - 100.0).abs() < 1e-9);
        let p = rig.p_vector(1500.0);
        assert!((p.p6() - 100.0).abs() < 1e-12 && (p.p7() - 150000.0).abs() < 1e-9);
    }

    #[test]
    fn behind_camera_is_none() {
        assert!(
            StereoRig::paper_nominal()
                .project(&Vector3::new(0.0, 0.0, -10.0))
                .is_none()
        );
    }
}
