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

/// Where a scripted retreat is (the bumped scenarios' arm between the two approaches; the
/// simulation and `plant` play the same script).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retreat {
    /// Backing away.
    Backing {
        /// Moves still to make.
        moves_left: usize,
        /// Frames held at the current station.
        held: usize,
    },
    /// At the retreat's last station, still, the rig not yet moved.
    Still {
        /// Frames left before the rig moves.
        frames_left: usize,
    },
}

impl RigBump {
    /// The retreat as it starts, on the first arrival.
    pub fn retreat_start(&self) -> Retreat {
        Retreat::Backing {
            moves_left: self.retreat_steps.max(1),
            held: 0,
        }
    }

    /// One retreat move, in the rig frame before the rig moves, mm: along its −Z.
    pub fn retreat_move_rig_mm(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -self.retreat_mm / self.retreat_steps.max(1) as f64)
    }

    /// One frame of the retreat `at`, each station held `hold_frames` frames: whether the
    /// arm makes a retreat move on it, and where the retreat is after it (`None`: the rig
    /// moves now, the second approach begins).
    pub fn retreat_frame(&self, at: Retreat, hold_frames: usize) -> (bool, Option<Retreat>) {
        match at {
            Retreat::Still { frames_left } => (
                false,
                (frames_left > 1).then_some(Retreat::Still {
                    frames_left: frames_left - 1,
                }),
            ),
            Retreat::Backing { moves_left, held } if held + 1 < hold_frames => (
                false,
                Some(Retreat::Backing {
                    moves_left,
                    held: held + 1,
                }),
            ),
            Retreat::Backing { moves_left, .. } if moves_left > 1 => (
                true,
                Some(Retreat::Backing {
                    moves_left: moves_left - 1,
                    held: 0,
                }),
            ),
            Retreat::Backing { .. } => (
                true,
                (self.still_frames > 0).then_some(Retreat::Still {
                    frames_left: self.still_frames,
                }),
            ),
        }
    }
}
