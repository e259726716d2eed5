//! A rig moved mid-run (the bumped scenarios): what moves, and when.

use nalgebra::Vector3;

/// A rig moved mid-run: after the first approach arrives, the robot backs away in
/// `retreat_steps` scripted moves (the controller's commands are not obeyed then), and
/// with the last of them the rig moves; the loop then runs a second approach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigBump {
    /// How far the robot backs away along the rig's −Z axis, mm.
    pub retreat_mm: f64,
    /// In how many moves.
    pub retreat_steps: usize,
    /// Where the rig's origin moves, in the rig frame before the move, mm.
    pub translation_rig_mm: Vector3<f64>,
    /// The rig's rotation, as axis × angle in the rig frame before the move, rad (zero:
    /// the hand-eye rotation `rig_from_robot` stays true).
    pub rotation_rig_rad: Vector3<f64>,
    /// `Some(k)`: the rig moves instead while the controller's k-th move (1-based) of the
    /// first approach is under way, and there is no retreat (one approach).
    pub with_step: Option<usize>,
    /// Frames the arm holds still at the retreat's last station before the rig moves (0:
    /// the rig moves with the retreat's last move; more: while the robot is away and
    /// still, the rig knocked in the middle of a station).
    pub still_frames: usize,
}

impl RigBump {
    /// A point given in the rig frame before the move, in the rig frame after it, mm.
    pub fn moved_rig_point(&self, x_rig_mm: &Vector3<f64>) -> Vector3<f64> {
        let r = nalgebra::Rotation3::new(self.rotation_rig_rad);
        r.inverse() * (x_rig_mm - self.translation_rig_mm)
    }
}
