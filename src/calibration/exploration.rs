//! The hand-eye rotation in closed form from the first motions, when none is known
//! (`"rig_from_robot": "unknown"`): what the exploratory moves are for; the refinement of
//! eq. (38) then takes it as its stated rotation (`hand_eye`).

use nalgebra::{Matrix3, Vector3};

/// Least robot move that counts for the closed form of the rotation, mm.
const MIN_MOVE_MM: f64 = 5.0;

/// The closed form of the hand-eye rotation from the first motions, when none is known:
/// each move between consecutive stations gives the robot's reported direction and, from
/// the end-effector's pixels, its direction in the rig frame through a nominal model (the
/// image centre `centre_px` as principal point, `focal_px` as focal length, the disparity
/// u1 − u2 for the depth up to the baseline's scale, which a direction does not need).
/// The rotation that best turns the one set of directions into the other is Kabsch's
/// (Procrustes): R = V diag(1, 1, det(V Uᵀ)) Uᵀ for Σ a_i b_iᵀ = U S Vᵀ. Err with the
/// number of moves seen while fewer than three moves in at least two directions exist.
pub fn rotation_from_motions(
    stations: &[super::Station],
    centre_px: (f64, f64),
    focal_px: f64,
) -> Result<Matrix3<f64>, usize> {
    let rough = |s: &super::Station| -> Option<Vector3<f64>> {
        let [u1, v1, u2, v2] = s.end_effector().as_array();
        let d = u1 - u2;
        if !(d > 1e-6 && focal_px > 0.0) {
            return None;
        }
        let z = focal_px / d;
        let (u, v) = (0.5 * (u1 + u2), 0.5 * (v1 + v2));
        Some(Vector3::new((u - centre_px.0) / d, (v - centre_px.1) / d, z))
    };
    let mut h = Matrix3::<f64>::zeros();
    let mut spread = Matrix3::<f64>::zeros();
    let mut moves = 0usize;
    for pair in stations.windows(2) {
        let robot = pair[1].robot_mm - pair[0].robot_mm;
        let (Some(qa), Some(qb)) = (rough(&pair[0]), rough(&pair[1])) else {
            continue;
        };
        if robot.norm() < MIN_MOVE_MM {
            continue;
        }
        let (a, Some(b)) = (robot.normalize(), (qb - qa).try_normalize(1e-12)) else {
            continue;
        };
        h += a * b.transpose();
        spread += a * a.transpose();
        moves += 1;
    }
    let eig = spread.symmetric_eigenvalues();
    let mut sorted = [eig[0], eig[1], eig[2]];
    sorted.sort_by(f64::total_cmp);
    // Two directions at least 25° apart give a second eigenvalue of ≥ sin²(25°)/2 ≈ 0.09
    // of the moves' count.
    if moves < 3 || sorted[1] < 0.05 * moves as f64 {
        return Err(moves);
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(moves);
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    if r.iter().all(|x| x.is_finite()) {
        Ok(r)
    } else {
        Err(moves)
    }
}
