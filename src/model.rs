//! The relative-position measurement model of section III: the image feature s_pq,
//! the matrix A_pq of eq. (12), and the relative-position estimate of eq. (30).
//!
//! P is the target (yellow ball), Q the end-effector mark (red); r_pq = P − Q in the rig
//! frame, mm. Camera 1 is the left camera, camera 2 the right one.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

/// A pixel position (u to the right, v down), pixels, sub-pixel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PixelUv {
    /// Column coordinate, pixels.
    pub u: f64,
    /// Row coordinate, pixels.
    pub v: f64,
}

impl PixelUv {
    /// A pixel from its coordinates.
    pub fn new(u: f64, v: f64) -> Self {
        Self { u, v }
    }

    /// Distance to another pixel, pixels.
    pub fn distance(&self, other: &PixelUv) -> f64 {
        (self.u - other.u).hypot(self.v - other.v)
    }
}

/// The pixels of one point in both cameras.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StereoPixels {
    /// Camera 1.
    pub left: PixelUv,
    /// Camera 2.
    pub right: PixelUv,
}

impl StereoPixels {
    /// The two pixels as [u1, v1, u2, v2].
    pub fn as_array(&self) -> [f64; 4] {
        [self.left.u, self.left.v, self.right.u, self.right.v]
    }

    /// From [u1, v1, u2, v2].
    pub fn from_array(a: [f64; 4]) -> Self {
        Self {
            left: PixelUv::new(a[0], a[1]),
            right: PixelUv::new(a[2], a[3]),
        }
    }
}

/// The pixels of the target P and of the end-effector mark Q in both cameras: one
/// complete observation of the scene.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerPixels {
    /// Target P (the yellow ball).
    pub target: StereoPixels,
    /// End-effector mark Q (red).
    pub end_effector: StereoPixels,
}

impl MarkerPixels {
    /// Relative disparity dx' = (u1p − u1q) − (u2p − u2q), pixels (section III-C).
    pub fn relative_disparity(&self) -> f64 {
        (self.target.left.u - self.end_effector.left.u) - (self.target.right.u - self.end_effector.right.u)
    }

    /// The image feature s_pq of eq. (12): [u1p−u1q, v1p−v1q, u2p−u2q, v2p−v2q, dx'].
    pub fn s_pq(&self) -> SVector<f64, 5> {
        let (p, q) = (&self.target, &self.end_effector);
        SVector::<f64, 5>::new(
            p.left.u - q.left.u,
            p.left.v - q.left.v,
            p.right.u - q.right.u,
            p.right.v - q.right.v,
            self.relative_disparity(),
        )
    }

    /// The image feature f_pq of eq. (32): [du1 + du2, dv1 + dv2, du1 − du2], pixels.
    pub fn f_pq(&self) -> Vector3<f64> {
        let s = self.s_pq();
        Vector3::new(s[0] + s[2], s[1] + s[3], s[0] - s[2])
    }
}

/// The paper's parameter vector p = [p1, …, p7] = [u'10, v10, u'20, v20, ku, D'ku/Zp,
/// D'ku] (definition before eq. 22), with u'i0 = ui0 − ku tan αi (eq. 12) and D' the
/// equivalent baseline of eq. (6). p1..p4 and p5 are pixels; p6 is the target's
/// disparity in pixels; p7 is pixels × mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParamVector(pub [f64; 7]);

impl ParamVector {
    /// p1 = u'10, camera 1's effective principal point, pixels.
    pub fn p1(&self) -> f64 {
        self.0[0]
    }
    /// p2 = v10, pixels.
    pub fn p2(&self) -> f64 {
        self.0[1]
    }
    /// p3 = u'20, camera 2's effective principal point, pixels.
    pub fn p3(&self) -> f64 {
        self.0[2]
    }
    /// p4 = v20, pixels.
    pub fn p4(&self) -> f64 {
        self.0[3]
    }
    /// p5 = ku, focal length, pixels.
    pub fn p5(&self) -> f64 {
        self.0[4]
    }
    /// p6 = D'ku/Zp, the target's disparity, pixels.
    pub fn p6(&self) -> f64 {
        self.0[5]
    }
    /// p7 = D'ku, equivalent baseline times focal length, pixel·mm.
    pub fn p7(&self) -> f64 {
        self.0[6]
    }
    /// Equivalent baseline D' = p7 / p5, mm (the distance between the cameras' optical
    /// centres of the model of eq. 12).
    pub fn baseline_mm(&self) -> f64 {
        self.p7() / self.p5()
    }
    /// Target depth Zp = p7 / p6, mm (from eq. 22).
    pub fn target_depth_mm(&self) -> f64 {
        self.p7() / self.p6()
    }
    /// End-effector depth Zq = p7 / (p6 − dx'), mm (eq. 22), for a relative disparity dx'.
    pub fn end_effector_depth_mm(&self, dx: f64) -> f64 {
        self.p7() / (self.p6() - dx)
    }
    /// Whether the signs that the model needs hold: p5, p6, p7 > 0 and all finite.
    pub fn is_physical(&self) -> bool {
        self.0.iter().all(|x| x.is_finite()) && self.p5() > 0.0 && self.p6() > 0.0 && self.p7() > 0.0
    }
}

/// A_pq of eq. (12) evaluated from p and the current pixels alone (paper-notes, "A_pq
/// from p alone"): 1/Zp = p6/p7 and D'ku/(Zp − dZ) = p6 − dx' (eq. 22), so
///
/// A_pq = (p6/p7) [[p5, 0, −(u1q−p1)], [0, p5, −(v1q−p2)], [p5, 0, −(u2q−p3)],
///                 [0, p5, −(v2q−p4)], [0, 0, −(p6 − dx')]].
pub fn a_pq(p: &ParamVector, obs: &MarkerPixels) -> SMatrix<f64, 5, 3> {
    let q = &obs.end_effector;
    let dx = obs.relative_disparity();
    let k = p.p6() / p.p7();
    let p5 = p.p5();
    SMatrix::<f64, 5, 3>::from_row_slice(&[
        p5,
        0.0,
        -(q.left.u - p.p1()),
        0.0,
        p5,
        -(q.left.v - p.p2()),
        p5,
        0.0,
        -(q.right.u - p.p3()),
        0.0,
        p5,
        -(q.right.v - p.p4()),
        0.0,
        0.0,
        -(p.p6() - dx),
    ]) * k
}

/// Eq. (30): the least-squares relative position r_pq = (AᵀA)⁻¹ Aᵀ s_pq, rig frame, mm,
/// from one observation. `None` when AᵀA is singular (a non-physical p).
pub fn estimate_r_pq_rig_mm(p: &ParamVector, obs: &MarkerPixels) -> Option<Vector3<f64>> {
    let a = a_pq(p, obs);
    let ata: Matrix3<f64> = a.transpose() * a;
    let chol = ata.cholesky()?;
    let r = chol.solve(&(a.transpose() * obs.s_pq()));
    r.iter().all(|x| x.is_finite()).then_some(r)
}

/// The covariance factor (AᵀA)⁻¹ of eq. (30): the estimate's covariance is σ² times
/// this for independent pixel noise σ on each element of s_pq. `None` when singular.
pub fn r_pq_covariance_factor(p: &ParamVector, obs: &MarkerPixels) -> Option<Matrix3<f64>> {
    let a = a_pq(p, obs);
    (a.transpose() * a).try_inverse()
}

/// A point in both cameras, as `{ "left": [u, v], "right": [u, v] }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoPxJson {
    /// Left camera [u, v], px.
    pub left: [f64; 2],
    /// Right camera [u, v], px.
    pub right: [f64; 2],
}

impl From<StereoPixels> for StereoPxJson {
    fn from(s: StereoPixels) -> Self {
        Self {
            left: [s.left.u, s.left.v],
            right: [s.right.u, s.right.v],
        }
    }
}

impl From<StereoPxJson> for StereoPixels {
    fn from(s: StereoPxJson) -> Self {
        StereoPixels::from_array([s.left[0], s.left[1], s.right[0], s.right[1]])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::StereoRig;

    #[test]
    fn exact_data_recovers_r_pq_on_a_parallel_rig() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let p = rig.p_vector(target.z);
        for q in [
            Vector3::new(-150.0, 120.0, 900.0),
            Vector3::new(35.0, 20.0, 1490.0),
            Vector3::new(100.0, -80.0, 1800.0),
        ] {
            let obs = MarkerPixels {
                target: rig.project(&target).unwrap(),
                end_effector: rig.project(&q).unwrap(),
            };
            let r = estimate_r_pq_rig_mm(&p, &obs).unwrap();
            assert!((r - (target - q)).norm() < 1e-6, "{r} vs {}", target - q);
        }
    }

    #[test]
    fn s_pq_vanishes_only_at_the_target() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(40.0, 30.0, 1500.0);
        let obs = MarkerPixels {
            target: rig.project(&target).unwrap(),
            end_effector: rig.project(&target).unwrap(),
        };
        assert!(obs.s_pq().norm() < 1e-12);
        let obs2 = MarkerPixels {
            target: obs.target,
            end_effector: rig.project(&(target + Vector3::new(0.0, 0.0, 1.0))).unwrap(),
        };
        assert!(obs2.s_pq().norm() > 1e-3);
    }

    #[test]
    fn depth_from_disparity_matches_eq_22() {
        let rig = StereoRig::paper_nominal();
        let target = Vector3::new(0.0, 0.0, 1500.0);
        let q = Vector3::new(20.0, 10.0, 1100.0);
        let obs = MarkerPixels {
            target: rig.project(&target).unwrap(),
            end_effector: rig.project(&q).unwrap(),
        };
        let p = rig.p_vector(1500.0);
        assert!((p.end_effector_depth_mm(obs.relative_disparity()) - 1100.0).abs() < 1e-9);
    }
}
