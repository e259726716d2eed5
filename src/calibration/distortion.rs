//! Radial lens distortion estimated online with p: the model, the undistortion of the
//! measured centroids, and its estimate by the profile of eq. (38)'s residual over k1.
//!
//! Model: in normalised coordinates x = (u − c_u)/f, the lens maps the pinhole point x to
//! x_d = x (1 + k1 r² + k2 r⁴), r = |x| (the renderer's model, `rig::Camera`). The
//! centroids are measured distorted; they are undistorted before the model of eq. (12).
//!
//! Choices:
//! - One k1 shared by both cameras: a rig is normally two cameras of one make with one
//!   lens type, and one shared coefficient is better conditioned than two (each camera's
//!   k1 correlates with its own principal point and with p5). Unequal lenses leave a
//!   residual that the validity checks see.
//! - Centre: each camera's effective principal point (p1, p2) and (p3, p4) of the
//!   estimate without distortion refined once with it, and f = p5. The optical centre
//!   differs from the effective one by ku tan α (a few px for a near-parallel rig); the
//!   error it leaves in the correction is about 3 k1 r² times that offset (well under
//!   0.1 px at k1 = −0.15, r = 0.3 for 5 px).
//! - k2 is held at 0 (not estimated): over the field a self-calibrating approach covers,
//!   r⁴ and r² are nearly collinear, so k2 is poorly determined and would trade against
//!   k1. The model and the summary carry it, so a configured nominal k2 is applied.
//! - The estimate of k1 is the minimum of the profile F(k1) = RSS(p̂(k1)) + prior, found by
//!   two Newton steps on a parabola through three fits; its variance is 2σ²/F''(k1) (the
//!   curvature of −2 log L). It is kept only when it lowers the residual significantly
//!   (the likelihood-ratio statistic ΔRSS/σ² above a χ²₁ threshold), otherwise k1 = the
//!   nominal value and the estimate is exactly the one without distortion.

use serde::{Deserialize, Serialize};

use super::stations::WindowData;
use crate::model::{MarkerPixels, ParamVector, PixelUv, StereoPixels};
use crate::rig::undistort_radial;

/// Settings of the distortion estimate (`[calibration.distortion]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistortionConfig {
    /// Whether k1 is estimated with p (default true).
    pub estimate_k1: bool,
    /// The k1 in force before any valid calibration, and the one kept when the data do
    /// not determine it, normalised coordinates (default 0).
    pub nominal_k1: f64,
    /// The k2 applied throughout (not estimated), normalised coordinates (default 0).
    pub nominal_k2: f64,
    /// Standard deviation of the prior of k1 at its nominal value (default 0.2: a weak
    /// prior, lenses of industrial cameras stay within |k1| ≤ 0.4).
    pub k1_prior_sigma: f64,
    /// Penalty of k1 in the choice of the nuisance model (`nuisance`), in units of
    /// ΔRSS/σ² counted over the window's independent measurements (default 16, the χ²₁
    /// quantile at 6e-5, 4 σ): for nested models the least likelihood-ratio statistic for
    /// k1 to be kept. 4 more than `toe_min_chi2`: where k1 and the toe-in explain the data
    /// alike, the toe-in is kept, since k1 is exported (the summary, CameraInfo D) as the
    /// lens's model and a false one misleads every other user of the camera, while τ only
    /// corrects the centroids here.
    pub min_chi2: f64,
    /// Largest predicted standard deviation of a kept k1 for a valid estimate (default
    /// 0.02): a k1 the data find significant but cannot pin down leaves p uncertain in a
    /// way the covariance at fixed k1 does not show, so the estimate waits for more
    /// stations. σ is taken at the window's own scatter
    /// ([`DistortionEstimate::sigma_k1_at_scatter`]), and a kept k1 must also stand
    /// √`min_chi2` (4) of its σ at the floored noise (`min_noise_px`) from `nominal_k1`:
    /// on noise-free frames the floor is 2–3 times the scatter, and judged at the floor
    /// alone the bundled `fixtures/distortion` (k1 −0.154, 7 of its σ from 0; σ
    /// 0.021–0.024 at the floor, about 0.01 at its 0.008–0.009 px) was refused at every
    /// window and the toe-in took the lens up. The significance keeps a weak k1 waiting:
    /// −0.05 at 2.3 σ on `cluttered-jpeg`, and −0.070 at 3.7 σ (σ 0.019, under the bound)
    /// over four stations of the `chelsea` photograph, no lens in either.
    pub max_sigma_k1: f64,
    /// Fewest stations in the window before k1 is estimated (default 4, the first window
    /// that calibrates); below it k1 is the nominal value.
    pub min_stations: usize,
    /// Plausible range of k1 (default −0.6..0.6).
    pub k1_range: [f64; 2],
    /// Whether the rig's toe-in τ (tan α1 = τ, tan α2 = −τ) is estimated with p and k1
    /// (default true): the exact projection of a yawed camera instead of eq. (12)'s
    /// first-order one, whose second-order term a radial k1 would otherwise take up.
    pub estimate_toe: bool,
    /// Standard deviation of the prior of τ at 0 (default 0.02, a vergence of ±2.3° at 1 σ:
    /// a rig is built near-parallel).
    pub toe_prior_sigma: f64,
    /// Penalty of τ in the choice of the nuisance model, like `min_chi2` (default 12, the
    /// χ²₁ quantile at 5e-4).
    pub toe_min_chi2: f64,
    /// Plausible range of τ (default −0.005..0.2): a rig's cameras converge or are
    /// parallel, a toe-out beyond a build tolerance of 5 mrad is not plausible. The bound
    /// matters: over one quadrant the second-order term of a toe-out looks like that of a
    /// pincushion lens (k1 > 0), as a toe-in's looks like a barrel lens's.
    pub toe_range: [f64; 2],
}

impl Default for DistortionConfig {
    fn default() -> Self {
        Self {
            estimate_k1: true,
            nominal_k1: 0.0,
            nominal_k2: 0.0,
            k1_prior_sigma: 0.2,
            min_chi2: 16.0,
            max_sigma_k1: 0.02,
            min_stations: 4,
            k1_range: [-0.6, 0.6],
            estimate_toe: true,
            toe_prior_sigma: 0.02,
            toe_min_chi2: 12.0,
            toe_range: [-0.005, 0.2],
        }
    }
}

/// Radial distortion of both cameras (shared coefficients) with each camera's centre:
/// what undistorts the measured centroids before eq. (12).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LensDistortion {
    /// Distortion centres [u1, v1, u2, v2], px.
    pub centre_px: [f64; 4],
    /// Focal length that normalises the coordinates, px.
    pub focal_px: f64,
    /// Coefficient of r², normalised coordinates.
    pub k1: f64,
    /// Coefficient of r⁴, normalised coordinates.
    pub k2: f64,
    /// Toe-in of each camera [camera 1, camera 2]: tan α of its yaw about the rig's Y
    /// axis (positive towards +X, as `rig::Camera::yaw_rad`); 0 for a parallel rig.
    #[serde(default)]
    pub toe_tan: [f64; 2],
}

impl LensDistortion {
    /// Distortion `k1`, `k2` about the effective principal points of `p`, normalised by p5.
    pub fn about(p: &ParamVector, k1: f64, k2: f64) -> Self {
        Self {
            centre_px: [p.p1(), p.p2(), p.p3(), p.p4()],
            focal_px: p.p5(),
            k1,
            k2,
            toe_tan: [0.0; 2],
        }
    }

    /// The same distortion with the cameras' toe-in tangents `toe_tan`.
    pub fn with_toe(self, toe_tan: [f64; 2]) -> Self {
        Self { toe_tan, ..self }
    }

    /// The nominal distortion before any calibration: about the image centre, with the
    /// nominal focal length `focal_px`.
    pub fn nominal(cfg: &DistortionConfig, image_size_px: (u32, u32), focal_px: f64) -> Self {
        let (u, v) = (
            (f64::from(image_size_px.0) - 1.0) / 2.0,
            (f64::from(image_size_px.1) - 1.0) / 2.0,
        );
        Self {
            centre_px: [u, v, u, v],
            focal_px,
            k1: cfg.nominal_k1,
            k2: cfg.nominal_k2,
            toe_tan: [0.0; 2],
        }
    }

    /// The same radial model about the effective principal points of `p`, normalised by
    /// p5 ([`Self::renormalised`]), its toe-in kept: the correction centred where the
    /// calibration puts the principal points.
    pub fn recentred(&self, p: &ParamVector) -> Self {
        Self {
            centre_px: [p.p1(), p.p2(), p.p3(), p.p4()],
            ..self.renormalised(p.p5())
        }
    }

    /// Whether the mapping is the identity.
    pub fn is_none(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.toe_tan == [0.0; 2]
    }

    /// The same mapping with its coordinates normalised by `focal_px` instead (k1 and k2
    /// scaled so that every pixel maps where it did; with toe-in the optical centre, at
    /// f tan α from the effective principal point, moves by tan α times the change of f,
    /// a negligible shift of the radial correction's centre).
    pub fn renormalised(&self, focal_px: f64) -> Self {
        let s2 = (focal_px / self.focal_px).powi(2);
        Self {
            focal_px,
            k1: self.k1 * s2,
            k2: self.k2 * s2 * s2,
            ..*self
        }
    }

    /// The pinhole pixel of a parallel rig of a measured one in camera `camera` (0 left, 1
    /// right): about the optical centre (c_u + f tan α, c_v), the radial model r_d = r (1 +
    /// k1 r² + k2 r⁴) inverted ([`undistort_radial`]), then the camera's yaw undone
    /// exactly: ξ = (x + t)/(1 − x t), η = y √(1 + t²)/(1 − x t) (t = tan α; the
    /// normalised coordinates of the rig-aligned camera at the same centre), mapped back
    /// as c + f (ξ, η). With c the effective principal point u'₀ = u₀ − ku tan α, that is
    /// the pixel eq. (12) describes to first order. A pixel where the model does not
    /// invert (beyond the fold of the lens model, 90° off the axis, or not finite) is
    /// returned as measured.
    pub fn undistort(&self, camera: usize, px: PixelUv) -> PixelUv {
        let f = self.focal_px;
        if self.is_none() || !(f.is_finite() && f > 0.0) {
            return px;
        }
        let t = self.toe_tan[camera];
        let (cu, cv) = (self.centre_px[2 * camera], self.centre_px[2 * camera + 1]);
        let (xd, yd) = ((px.u - cu) / f - t, (px.v - cv) / f);
        let Some((x, y)) = undistort_radial(self.k1, self.k2, xd, yd) else {
            return px;
        };
        let den = 1.0 - x * t;
        if den.is_nan() || den <= 1e-3 {
            return px;
        }
        let (xi, eta) = ((x + t) / den, y * (1.0 + t * t).sqrt() / den);
        let out = PixelUv::new(cu + xi * f, cv + eta * f);
        if out.u.is_finite() && out.v.is_finite() {
            out
        } else {
            px
        }
    }

    /// Both cameras' pixels of one point, undistorted.
    pub fn undistort_stereo(&self, s: &StereoPixels) -> StereoPixels {
        StereoPixels {
            left: self.undistort(0, s.left),
            right: self.undistort(1, s.right),
        }
    }

    /// One observation, undistorted.
    pub fn undistort_markers(&self, obs: &MarkerPixels) -> MarkerPixels {
        MarkerPixels {
            target: self.undistort_stereo(&obs.target),
            end_effector: self.undistort_stereo(&obs.end_effector),
        }
    }

    /// A window's data with every observation undistorted.
    pub fn undistort_window(&self, data: &WindowData) -> WindowData {
        if self.is_none() {
            return data.clone();
        }
        WindowData {
            obs: data.obs.iter().map(|o| self.undistort_markers(o)).collect(),
            ..data.clone()
        }
    }
}

/// What the distortion estimate found, beside the fit of p it leads to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistortionEstimate {
    /// The distortion in force with the estimate.
    pub distortion: LensDistortion,
    /// Predicted standard deviation of k1 (infinite when not determined; 0 when k1 was
    /// not estimated).
    pub sigma_k1: f64,
    /// The same at the window's own scatter of eq. (23)'s residual, without the floor
    /// `min_noise_px` (see [`DistortionConfig::max_sigma_k1`]).
    pub sigma_k1_at_scatter: f64,
    /// The likelihood-ratio statistic ΔRSS/σ² of k1 against the nominal value.
    pub chi2: f64,
    /// Whether k1 was estimated and kept (else it is the nominal value).
    pub estimated: bool,
    /// The likelihood-ratio statistic of the two toe-in tangents against a parallel rig.
    pub toe_chi2: f64,
    /// Whether the toe-in tangents were estimated and kept (else they are 0).
    pub toe_estimated: bool,
}

impl DistortionEstimate {
    /// The model choice's penalty for what this estimate kept (χ² units):
    /// [`DistortionConfig::toe_min_chi2`] for the toe-in, [`DistortionConfig::min_chi2`]
    /// for k1.
    pub(super) fn kept_penalty(&self, cfg: &DistortionConfig) -> f64 {
        let toe = if self.toe_estimated { cfg.toe_min_chi2 } else { 0.0 };
        let k1 = if self.estimated { cfg.min_chi2 } else { 0.0 };
        toe + k1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Camera;
    use nalgebra::Vector3;

    #[test]
    fn undistortion_inverts_the_renderers_lens() {
        let mut cam = Camera::ideal(1000.0, 318.0, 242.0);
        cam.k1 = -0.15;
        cam.k2 = 0.02;
        let d = LensDistortion {
            centre_px: [318.0, 242.0, 0.0, 0.0],
            focal_px: 1000.0,
            k1: -0.15,
            k2: 0.02,
            toe_tan: [0.0; 2],
        };
        for p in [
            Vector3::new(300.0, 250.0, 1000.0),
            Vector3::new(-80.0, 20.0, 1400.0),
            Vector3::new(1.0, -0.5, 900.0),
        ] {
            let measured = cam.pixel_of_camera_point(&p).unwrap();
            let pinhole = PixelUv::new(318.0 + 1000.0 * p.x / p.z, 242.0 + 1000.0 * p.y / p.z);
            let u = d.undistort(0, measured);
            assert!(u.distance(&pinhole) < 1e-9, "{u:?} vs {pinhole:?}");
            // Renormalising keeps the mapping.
            let u2 = d.renormalised(873.0).undistort(0, measured);
            assert!(u2.distance(&pinhole) < 1e-9);
        }
    }

    #[test]
    fn bad_pixels_come_back_as_measured() {
        let d = LensDistortion {
            centre_px: [320.0; 4],
            focal_px: 1000.0,
            k1: -0.5,
            k2: 0.0,
            toe_tan: [0.0; 2],
        };
        for px in [
            PixelUv::new(f64::NAN, 3.0),
            PixelUv::new(1e300, 0.0),
            PixelUv::new(5000.0, 5000.0),
        ] {
            let u = d.undistort(1, px);
            assert!(u == px || (u.u.is_nan() && px.u.is_nan()), "{u:?}");
        }
    }

    /// A yawed camera with a lens: the correction gives the pixel of the rig-aligned
    /// pinhole camera at the same centre with principal point u′₀ = u₀ − ku tan α (what
    /// eq. 12 models), for either camera and either sign of the yaw.
    #[test]
    fn the_toe_in_correction_gives_the_rig_aligned_pinhole_pixel() {
        use crate::rig::{Side, StereoRig};
        let mut rig = StereoRig::paper_nominal();
        rig.left.yaw_rad = 0.02;
        rig.right.yaw_rad = -0.02;
        for cam in [&mut rig.left, &mut rig.right] {
            cam.k1 = -0.15;
        }
        let p = rig.p_vector(1500.0);
        let d = LensDistortion::about(&p, -0.15, 0.0).with_toe([0.02f64.tan(), -(0.02f64.tan())]);
        let mut needed = 0.0f64;
        for q in [Vector3::new(-150.0, 120.0, 1000.0), Vector3::new(200.0, -90.0, 1400.0)] {
            for (i, side) in Side::BOTH.into_iter().enumerate() {
                let measured = rig.project_side(side, &q).unwrap();
                let x = side.x_in_rig(rig.baseline_mm);
                let ideal = PixelUv::new(
                    p.0[2 * i] + 1000.0 * (q.x - x) / q.z,
                    p.0[2 * i + 1] + 1000.0 * q.y / q.z,
                );
                let corrected = d.undistort(i, measured);
                assert!(
                    corrected.distance(&ideal) < 1e-9,
                    "{side:?}: {corrected:?} vs {ideal:?}"
                );
                needed = needed.max(measured.distance(&ideal));
            }
        }
        assert!(needed > 0.3, "the cases must need the correction: {needed} px");
    }
}
