//! A bumped scenario played live by `plant`: the first approach, a scripted retreat (the
//! controller's targets are ignored meanwhile) with the rig moved by the last of its
//! moves, and a second approach, as `simulate --render` scripts it
//! ([`crate::sim::closed_loop::RigBump`]). `run --approaches 2` servoes both.

use nalgebra::Vector3;

use crate::sim::closed_loop::{Retreat, RigBump};

/// Where a bumped scenario is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// The first approach.
    First,
    /// The scripted retreat, the rig not yet moved.
    Away(Retreat),
    /// The rig has moved; `from_ns`: the stamp of the first frame filmed through it (an
    /// arrival judged on an earlier frame is the first approach's).
    Second { from_ns: Option<i64> },
}

/// What the script asks of the plant at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tick {
    /// Obey the controller's targets.
    Obey,
    /// Ignore them (the retreat is scripted); `Some` move to make now, robot frame, mm.
    Scripted(Option<Vector3<f64>>),
    /// The last approach has arrived: the plant ends.
    Done,
}

/// The script of a bumped scenario, and the steps of each approach.
#[derive(Debug, Clone)]
pub struct BumpScript {
    bump: RigBump,
    /// Robot frame from rig frame (the retreat is along the rig's −Z), before the move.
    robot_from_rig: nalgebra::Matrix3<f64>,
    phase: Phase,
    /// Frames the arm holds still at each station of the retreat before its next move.
    hold_frames: usize,
    /// The controller's steps of each approach ended so far.
    pub approach_steps: Vec<usize>,
}

impl BumpScript {
    /// The script of `bump`, the hand-eye rotation `rig_from_robot` true before the move;
    /// each station of the retreat held for `hold_frames` frames (the controller's
    /// `frames_per_step`, as `simulate --render` holds them: the controller sees each
    /// station settled, as its own).
    pub fn new(bump: RigBump, rig_from_robot: nalgebra::Matrix3<f64>, hold_frames: usize) -> Self {
        Self {
            bump,
            robot_from_rig: rig_from_robot.transpose(),
            phase: Phase::First,
            hold_frames: hold_frames.max(1),
            approach_steps: Vec::new(),
        }
    }

    /// Whether the rig has moved (frames are filmed through the moved rig).
    pub fn moved(&self) -> Option<&RigBump> {
        matches!(self.phase, Phase::Second { .. }).then_some(&self.bump)
    }

    /// The controller's `steps` so far, once the tick's targets are executed: a rig that
    /// moves while a step of the approach is under way moves with that step (its next
    /// frame is filmed through the moved rig).
    pub fn stepped(&mut self, steps: usize) {
        if self.phase == Phase::First && self.bump.with_step.is_some_and(|k| steps >= k) {
            self.phase = Phase::Second { from_ns: None };
        }
    }

    /// A frame stamped `stamp_ns` is being published.
    pub fn filmed(&mut self, stamp_ns: i64) {
        if let Phase::Second { from_ns: from @ None } = &mut self.phase {
            *from = Some(stamp_ns);
        }
    }

    /// The tick's decision, given the stamp of the newest frame the controller declared
    /// arrival on (`None`: no arrival yet), the controller's `steps` so far, and whether
    /// the arm is still on its way (a scripted move waits for it).
    pub fn tick(&mut self, arrived_ns: Option<i64>, steps: usize, in_transit: bool) -> Tick {
        match self.phase {
            Phase::First if arrived_ns.is_some() && self.bump.with_step.is_none() => {
                self.approach_steps.push(steps);
                self.phase = Phase::Away(self.bump.retreat_start());
                Tick::Scripted(None)
            }
            Phase::First => Tick::Obey,
            Phase::Away(_) if in_transit => Tick::Scripted(None),
            Phase::Away(at) => {
                let (moves, next) = self.bump.retreat_frame(at, self.hold_frames);
                self.phase = next.map_or(Phase::Second { from_ns: None }, Phase::Away);
                Tick::Scripted(moves.then(|| self.robot_from_rig * self.bump.retreat_move_rig_mm()))
            }
            Phase::Second { from_ns: Some(from) } if arrived_ns.is_some_and(|t| t >= from) => {
                let before: usize = self.approach_steps.iter().sum();
                self.approach_steps.push(steps - before.min(steps));
                Tick::Done
            }
            Phase::Second { .. } => Tick::Obey,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn script() -> BumpScript {
        let bump = RigBump {
            retreat_mm: 300.0,
            retreat_steps: 3,
            translation_rig_mm: Vector3::new(30.0, -20.0, 90.0),
            rotation_rig_rad: Vector3::zeros(),
            with_step: None,
            still_frames: 0,
        };
        BumpScript::new(bump, nalgebra::Matrix3::identity(), 10)
    }

    #[test]
    fn the_retreat_is_scripted_and_the_first_approach_arrival_does_not_end_the_second() {
        let mut s = script();
        assert_eq!(s.tick(None, 3, false), Tick::Obey);
        assert_eq!(s.tick(Some(100), 12, false), Tick::Scripted(None));
        assert_eq!(s.approach_steps, vec![12]);
        let mut moves = Vec::new();
        for _ in 0..40 {
            // The stale arrival keeps coming; a move in transit holds the script.
            match s.tick(Some(100), 12, false) {
                Tick::Scripted(Some(m)) => moves.push(m),
                Tick::Scripted(None) => {}
                t => panic!("{t:?} during the retreat"),
            }
            if s.moved().is_some() {
                break;
            }
        }
        assert_eq!(moves, vec![Vector3::new(0.0, 0.0, -100.0); 3]);
        // Before a frame through the moved rig, and on an older frame: no arrival.
        assert_eq!(s.tick(Some(100), 14, false), Tick::Obey);
        s.filmed(200);
        s.filmed(240);
        assert_eq!(s.tick(Some(150), 15, false), Tick::Obey);
        assert_eq!(s.tick(Some(240), 23, false), Tick::Done);
        assert_eq!(s.approach_steps, vec![12, 11]);
    }

    #[test]
    fn a_scripted_move_waits_for_the_arm_in_transit() {
        let mut s = script();
        s.tick(Some(1), 12, false);
        for _ in 0..10 {
            assert_eq!(s.tick(None, 12, true), Tick::Scripted(None));
        }
        assert!(s.moved().is_none());
    }
}
