//! Safety, as robot drivers expect: a command only from a frame whose markers were both
//! found and whose robot reading is fresh, the step clamp and the workspace box in the
//! robot frame, and a hold (zero increment, the target where the robot is) otherwise.

use nalgebra::Vector3;

use crate::config::LiveConfig;
use crate::live::messages::RobotReading;

/// The limits every published target obeys, robot base frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    /// The longest step, mm.
    pub max_step_mm: f64,
    /// The workspace box's lower corner, mm (unbounded when absent).
    pub workspace_min_robot_mm: Option<Vector3<f64>>,
    /// The workspace box's upper corner, mm.
    pub workspace_max_robot_mm: Option<Vector3<f64>>,
}

impl SafetyLimits {
    /// The limits of a `[live]` table.
    pub fn from_config(c: &LiveConfig) -> Self {
        Self {
            max_step_mm: c.max_step_mm,
            workspace_min_robot_mm: c.workspace_min_robot_mm.map(Vector3::from),
            workspace_max_robot_mm: c.workspace_max_robot_mm.map(Vector3::from),
        }
    }

    /// The step from `pose_robot_mm` by `increment_robot_mm` as it may be published: the
    /// increment shortened to the step clamp, then the target held inside the box. Returns
    /// the increment, the target, and whether either limit changed the step.
    pub fn limit(&self, pose_robot_mm: &Vector3<f64>, increment_robot_mm: &Vector3<f64>) -> LimitedStep {
        let mut inc = *increment_robot_mm;
        let norm = inc.norm();
        let mut clamped = false;
        if norm.is_nan() || norm > self.max_step_mm {
            inc = if norm.is_finite() && norm > 0.0 {
                inc * (self.max_step_mm / norm)
            } else {
                Vector3::zeros()
            };
            clamped = true;
        }
        let mut target = pose_robot_mm + inc;
        for k in 0..3 {
            let lo = self.workspace_min_robot_mm.map_or(f64::NEG_INFINITY, |v| v[k]);
            let hi = self.workspace_max_robot_mm.map_or(f64::INFINITY, |v| v[k]);
            let t = target[k].clamp(lo.min(hi), hi.max(lo));
            if t != target[k] {
                target[k] = t;
                clamped = true;
            }
        }
        LimitedStep {
            increment_robot_mm: target - pose_robot_mm,
            target_robot_mm: target,
            clamped,
        }
    }
}

/// A step after the limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitedStep {
    /// The increment, mm.
    pub increment_robot_mm: Vector3<f64>,
    /// The target, mm.
    pub target_robot_mm: Vector3<f64>,
    /// Whether the clamp or the box changed it.
    pub clamped: bool,
}

/// The reading to attach to a frame stamped `frame_stamp_ns`: the one nearest in stamp
/// among those stamped within `tolerance_ns` of it (half a frame); `None` when there is
/// none (the frame is then not used: the robot reading is stale or missing).
pub fn fresh_reading<'a>(
    readings: impl IntoIterator<Item = &'a RobotReading>,
    frame_stamp_ns: i64,
    tolerance_ns: i64,
) -> Option<RobotReading> {
    readings
        .into_iter()
        .filter(|r| (r.stamp_ns - frame_stamp_ns).abs() <= tolerance_ns)
        .min_by_key(|r| (r.stamp_ns - frame_stamp_ns).abs())
        .copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> SafetyLimits {
        SafetyLimits {
            max_step_mm: 10.0,
            workspace_min_robot_mm: Some(Vector3::new(-100.0, -100.0, 0.0)),
            workspace_max_robot_mm: Some(Vector3::new(100.0, 100.0, 200.0)),
        }
    }

    #[test]
    fn the_step_clamp_keeps_the_direction_and_the_box_holds_the_target() {
        let pose = Vector3::new(0.0, 0.0, 195.0);
        let s = limits().limit(&pose, &Vector3::new(30.0, 0.0, 40.0));
        // 50 mm long → 10 mm: (6, 0, 8), then z = 203 is held at the box's 200.
        assert!(s.clamped);
        assert!((s.target_robot_mm - Vector3::new(6.0, 0.0, 200.0)).norm() < 1e-12);
        assert!((s.increment_robot_mm - Vector3::new(6.0, 0.0, 5.0)).norm() < 1e-12);
        let small = limits().limit(&Vector3::zeros(), &Vector3::new(1.0, 2.0, 3.0));
        assert!(!small.clamped && small.target_robot_mm == Vector3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn a_live_table_out_of_its_domain_is_named_and_its_box_is_used() {
        let path = std::path::Path::new("cfg.toml");
        let bad = crate::AppConfig::from_toml("[live]\nwatchdog_ms = -1.0\n", path);
        let err = bad.map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("cfg.toml") && err.contains("[live] watchdog_ms"), "{err}");
        let upside_down =
            "[live]\nworkspace_min_robot_mm = [0.0, 0.0, 10.0]\nworkspace_max_robot_mm = [1.0, 1.0, 5.0]\n";
        let err = crate::AppConfig::from_toml(upside_down, path)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains("workspace_max_robot_mm"), "{err}");
        let ok = "[live]\nmax_step_mm = 10.0\nworkspace_min_robot_mm = [-100.0, -100.0, 0.0]\nworkspace_max_robot_mm = [100.0, 100.0, 200.0]\n";
        let cfg = crate::AppConfig::from_toml(ok, path).unwrap();
        assert_eq!(SafetyLimits::from_config(&cfg.live), limits());
    }

    #[test]
    fn a_non_finite_increment_becomes_a_hold() {
        let s = limits().limit(&Vector3::new(1.0, 1.0, 1.0), &Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(s.clamped && s.increment_robot_mm == Vector3::zeros());
    }

    #[test]
    fn only_a_reading_within_half_a_frame_is_fresh() {
        let r = |stamp_ns| RobotReading {
            stamp_ns,
            position_robot_mm: Vector3::new(stamp_ns as f64, 0.0, 0.0),
        };
        let readings = [r(0), r(30_000_000), r(41_000_000)];
        let tol = 20_000_000;
        assert_eq!(
            fresh_reading(&readings, 40_000_000, tol).map(|r| r.stamp_ns),
            Some(41_000_000)
        );
        assert_eq!(fresh_reading(&readings, 100_000_000, tol), None);
        assert_eq!(fresh_reading(&readings, 0, tol).map(|r| r.stamp_ns), Some(0));
    }
}
