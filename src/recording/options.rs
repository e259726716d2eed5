//! How to read a recording that does not describe itself: an ordinary ROS 2 bag (an
//! `.mcap` file or a rosbag2 folder) without the project's `stereo-recording` metadata
//! record. The `[recording]` table of the configuration, and `process`'s `--left-topic`,
//! `--right-topic`, `--robot-topic`, `--tf-parent`, `--tf-child`, `--rig-from-robot`,
//! `--target-colour` and `--end-effector-colour` (the command line overrides the table,
//! field by field).
//!
//! A recording with its own metadata (`recording.json`, or the `stereo-recording` record)
//! keeps it: these options are not used for it, and saying any of them is reported in a
//! note.

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use super::meta::{UNKNOWN_ROTATION, is_rotation};

/// The hand-eye rotation as `--rig-from-robot` and `[recording] rig_from_robot` state it:
/// nine numbers, row-major, or `"unknown"` (no rotation is known: it is found from the
/// robot's motion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StatedRigFromRobot {
    /// v_rig = R · v_robot, row-major (r11, r12, …, r33).
    Rotation([f64; 9]),
    /// `"unknown"`.
    Unknown,
}

impl StatedRigFromRobot {
    /// The matrix, `None` when unknown.
    pub fn matrix(&self) -> Option<Matrix3<f64>> {
        match self {
            StatedRigFromRobot::Rotation(v) => Some(Matrix3::from_row_slice(v)),
            StatedRigFromRobot::Unknown => None,
        }
    }

    /// `--rig-from-robot`'s value: `unknown`, or nine finite numbers separated by commas
    /// that make a rotation (orthonormal, determinant +1, to 1e-3).
    pub fn parse(text: &str) -> Result<Self, String> {
        if text.trim() == UNKNOWN_ROTATION {
            return Ok(StatedRigFromRobot::Unknown);
        }
        let values: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                format!(
                    "{text:?}: expected nine finite numbers separated by commas (r11,r12,...,r33) or {UNKNOWN_ROTATION}"
                )
            })?;
        let v: [f64; 9] = values
            .try_into()
            .map_err(|v: Vec<f64>| format!("{text:?}: {} numbers, expected nine (r11,r12,...,r33)", v.len()))?;
        let stated = StatedRigFromRobot::Rotation(v);
        match stated.is_rotation() {
            true => Ok(stated),
            false => Err(format!(
                "{text:?}: not a rotation matrix, row-major (orthonormal, determinant +1, to 1e-3)"
            )),
        }
    }

    /// Whether it is unknown or a rotation to the load tolerance (orthonormal, determinant
    /// +1, to 1e-3).
    pub fn is_rotation(&self) -> bool {
        self.matrix().is_none_or(|r| is_rotation(&r))
    }
}

impl std::fmt::Display for StatedRigFromRobot {
    /// As the command line takes it: nine numbers separated by commas, or `unknown`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StatedRigFromRobot::Rotation(v) => {
                let s: Vec<String> = v.iter().map(|x| x.to_string()).collect();
                f.write_str(&s.join(","))
            }
            StatedRigFromRobot::Unknown => f.write_str(UNKNOWN_ROTATION),
        }
    }
}

impl Serialize for StatedRigFromRobot {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            StatedRigFromRobot::Rotation(v) => v.serialize(s),
            StatedRigFromRobot::Unknown => s.serialize_str(UNKNOWN_ROTATION),
        }
    }
}

impl<'de> Deserialize<'de> for StatedRigFromRobot {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = StatedRigFromRobot;

            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "nine numbers, row-major, or \"{UNKNOWN_ROTATION}\"")
            }

            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v == UNKNOWN_ROTATION {
                    true => Ok(StatedRigFromRobot::Unknown),
                    false => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }

            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut v = Vec::with_capacity(9);
                while let Some(x) = seq.next_element::<f64>()? {
                    if v.len() == 9 {
                        return Err(serde::de::Error::invalid_length(10, &self));
                    }
                    v.push(x);
                }
                let n = v.len();
                v.try_into()
                    .map(StatedRigFromRobot::Rotation)
                    .map_err(|_| serde::de::Error::invalid_length(n, &self))
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// The `[recording]` table: topics, hand-eye rotation and marker colours of a bag without
/// the project's metadata. Every field is optional.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingOptions {
    /// Topic of the left images (`sensor_msgs/msg/Image` or `CompressedImage`); default:
    /// the only image topic whose name contains `left`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub left_topic: Option<String>,
    /// Topic of the right images; default: the only image topic whose name contains
    /// `right`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub right_topic: Option<String>,
    /// Topic of the end-effector position (`geometry_msgs/msg/PointStamped`,
    /// `PoseStamped`, `TransformStamped`, or `tf2_msgs/msg/TFMessage` with `tf_parent` and
    /// `tf_child`), metres; default: the only such topic.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot_topic: Option<String>,
    /// The parent frame of the robot pose on a `/tf` topic (e.g. `base_link`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tf_parent: Option<String>,
    /// The child frame of the robot pose on a `/tf` topic (e.g. `tool0`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tf_child: Option<String>,
    /// Hand-eye rotation v_rig = R · v_robot, row-major (r11, r12, …, r33), or
    /// `"unknown"`; default identity. Must be a rotation to 1e-3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rig_from_robot: Option<StatedRigFromRobot>,
    /// Colour of the target P (default yellow).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_colour: Option<String>,
    /// Colour of the end-effector mark Q (default red).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_effector_colour: Option<String>,
    /// How late the robot's readings are behind the images they come with, s (any
    /// recording, not only a bag; rounded to whole frames): each reading is paired with
    /// the image that many frames earlier. Default: estimated from the moves
    /// (`control::ReadingLag`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot_lag_s: Option<f64>,
}

/// The longest robot lag `[recording] robot_lag_s` may give, s.
pub const MAX_ROBOT_LAG_S: f64 = 1.0;

impl RecordingOptions {
    /// No option set.
    pub fn is_empty(&self) -> bool {
        *self == RecordingOptions::default()
    }

    /// These options with every field `over` sets replaced by `over`'s (the command line
    /// over the configuration table).
    pub fn overridden_by(&self, over: &RecordingOptions) -> RecordingOptions {
        let pick = |a: &Option<String>, b: &Option<String>| b.clone().or_else(|| a.clone());
        RecordingOptions {
            left_topic: pick(&self.left_topic, &over.left_topic),
            right_topic: pick(&self.right_topic, &over.right_topic),
            robot_topic: pick(&self.robot_topic, &over.robot_topic),
            tf_parent: pick(&self.tf_parent, &over.tf_parent),
            tf_child: pick(&self.tf_child, &over.tf_child),
            rig_from_robot: over.rig_from_robot.or(self.rig_from_robot),
            target_colour: pick(&self.target_colour, &over.target_colour),
            end_effector_colour: pick(&self.end_effector_colour, &over.end_effector_colour),
            robot_lag_s: over.robot_lag_s.or(self.robot_lag_s),
        }
    }

    /// The hand-eye rotation, when a matrix is given (not when none is, nor when it is
    /// `"unknown"`).
    pub fn rig_from_robot_matrix(&self) -> Option<Matrix3<f64>> {
        self.rig_from_robot.and_then(|r| r.matrix())
    }

    /// The stated rotation as the pipeline takes it, `default` when none is given:
    /// `Some(R)` for a matrix, `None` for `"unknown"`.
    pub fn rig_from_robot_or(&self, default: Option<Matrix3<f64>>) -> Option<Matrix3<f64>> {
        match self.rig_from_robot {
            Some(r) => r.matrix(),
            None => default,
        }
    }

    /// The names of the options set, as the command line spells them (for the note that a
    /// recording with its own metadata does not use them).
    pub fn set_names(&self) -> Vec<&'static str> {
        let mut out = Vec::new();
        let mut add = |set: bool, name| {
            if set {
                out.push(name);
            }
        };
        add(self.left_topic.is_some(), "left-topic");
        add(self.right_topic.is_some(), "right-topic");
        add(self.robot_topic.is_some(), "robot-topic");
        add(self.tf_parent.is_some(), "tf-parent");
        add(self.tf_child.is_some(), "tf-child");
        add(self.rig_from_robot.is_some(), "rig-from-robot");
        add(self.target_colour.is_some(), "target-colour");
        add(self.end_effector_colour.is_some(), "end-effector-colour");
        out
    }

    /// Checks the values: a hand-eye rotation of nine finite numbers that is a rotation
    /// (orthonormal, determinant +1, to 1e-3); `tf_parent` and `tf_child` given together;
    /// no empty topic or frame name. The message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(r) = self.rig_from_robot
            && !r.is_rotation()
        {
            return Err(format!(
                "[recording] rig_from_robot = [{r}]: must be a rotation matrix, row-major (orthonormal, determinant +1, to 1e-3), or \"{UNKNOWN_ROTATION}\""
            ));
        }
        if let Some(lag) = self.robot_lag_s
            && !(lag.is_finite() && (0.0..=MAX_ROBOT_LAG_S).contains(&lag))
        {
            return Err(format!(
                "[recording] robot_lag_s = {lag}: must be a number of seconds from 0 to {MAX_ROBOT_LAG_S}"
            ));
        }
        if self.tf_parent.is_some() != self.tf_child.is_some() {
            return Err("[recording] tf_parent and tf_child (--tf-parent, --tf-child): give both or neither".into());
        }
        let names = [
            ("left_topic", &self.left_topic),
            ("right_topic", &self.right_topic),
            ("robot_topic", &self.robot_topic),
            ("tf_parent", &self.tf_parent),
            ("tf_child", &self.tf_child),
            ("target_colour", &self.target_colour),
            ("end_effector_colour", &self.end_effector_colour),
        ];
        for (key, value) in names {
            if value.as_deref().is_some_and(|v| v.trim().is_empty()) {
                return Err(format!(
                    "[recording] {key} (--{}) = \"\": must not be empty",
                    key.replace('_', "-")
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_overrides_the_table_field_by_field() {
        let table = RecordingOptions {
            left_topic: Some("/a/left".into()),
            right_topic: Some("/a/right".into()),
            rig_from_robot: Some(StatedRigFromRobot::Rotation([
                1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
            ])),
            ..Default::default()
        };
        let cli = RecordingOptions {
            left_topic: Some("/b/left".into()),
            target_colour: Some("green".into()),
            ..Default::default()
        };
        let o = table.overridden_by(&cli);
        assert_eq!(o.left_topic.as_deref(), Some("/b/left"));
        assert_eq!(o.right_topic.as_deref(), Some("/a/right"));
        assert_eq!(o.target_colour.as_deref(), Some("green"));
        assert_eq!(o.rig_from_robot, table.rig_from_robot);
        assert_eq!(
            o.set_names(),
            ["left-topic", "right-topic", "rig-from-robot", "target-colour"]
        );
    }

    #[test]
    fn a_matrix_that_is_not_a_rotation_and_half_a_tf_pair_are_refused() {
        let bad = RecordingOptions {
            rig_from_robot: Some(StatedRigFromRobot::Rotation([
                1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0,
            ])),
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("rig_from_robot"));
        let half = RecordingOptions {
            tf_parent: Some("base_link".into()),
            ..Default::default()
        };
        assert!(half.validate().unwrap_err().contains("tf_child"));
        let rot = RecordingOptions {
            rig_from_robot: Some(StatedRigFromRobot::Rotation([
                0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0,
            ])),
            ..Default::default()
        };
        assert_eq!(rot.validate(), Ok(()));
        assert!(RecordingOptions::default().is_empty());
    }

    /// `unknown` beside the nine numbers, on the command line and in the table; a stated
    /// matrix must be a rotation to 1e-3 in both (the flag's check at parse time, the
    /// table's in `validate`). Before: "unknown" did not parse in either.
    #[test]
    fn unknown_or_a_rotation_on_the_command_line_and_in_the_table() {
        use StatedRigFromRobot::{Rotation, Unknown};
        assert_eq!(StatedRigFromRobot::parse("unknown"), Ok(Unknown));
        let eq39 = [0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0];
        assert_eq!(StatedRigFromRobot::parse("0,-1,0, 0,0,-1, 1,0,0"), Ok(Rotation(eq39)));
        // Orthonormal to 1e-3 (RᵀR − I: 1.0004² − 1 = 8e-4) loads, to be orthonormalised at
        // load; 1.01 (2e-2) does not.
        assert!(StatedRigFromRobot::parse("1.0004,0,0,0,1,0,0,0,1").is_ok());
        for bad in [
            "1.01,0,0,0,1,0,0,0,1",
            "1,0,0,0,1,0,0,0,-1",
            "1,0,0",
            "unknwon",
            "nan,0,0,0,1,0,0,0,1",
        ] {
            let e = StatedRigFromRobot::parse(bad).unwrap_err();
            assert!(e.contains(bad) && !e.contains('\n'), "{bad}: {e}");
        }
        assert_eq!(Rotation(eq39).to_string(), "0,-1,0,0,0,-1,1,0,0");
        assert_eq!(
            StatedRigFromRobot::parse(&Rotation(eq39).to_string()),
            Ok(Rotation(eq39))
        );
        let table = |text: &str| toml::from_str::<RecordingOptions>(text);
        let unknown = table("rig_from_robot = \"unknown\"").unwrap();
        assert_eq!(unknown.rig_from_robot, Some(Unknown));
        assert_eq!(unknown.validate(), Ok(()));
        assert_eq!(unknown.rig_from_robot_matrix(), None);
        assert_eq!(unknown.rig_from_robot_or(Some(Matrix3::identity())), None);
        assert_eq!(
            RecordingOptions::default().rig_from_robot_or(Some(Matrix3::identity())),
            Some(Matrix3::identity())
        );
        let given = table("rig_from_robot = [0,-1,0, 0,0,-1, 1,0,0]").unwrap();
        assert_eq!(given.rig_from_robot, Some(Rotation(eq39)));
        let reflection = table("rig_from_robot = [1,0,0, 0,1,0, 0,0,-1]").unwrap();
        let e = reflection.validate().unwrap_err();
        assert!(
            e.starts_with("[recording] rig_from_robot = [1,0,0,0,1,0,0,0,-1]: must be a rotation"),
            "{e}"
        );
        for bad in [
            "rig_from_robot = \"unkown\"",
            "rig_from_robot = [1,0,0]",
            "rig_from_robot = [1,0,0,0,1,0,0,0,1,0]",
        ] {
            assert!(table(bad).is_err(), "{bad}");
        }
        // And back: the table serialises as it was given.
        assert_eq!(
            toml::to_string(&unknown).unwrap().trim(),
            "rig_from_robot = \"unknown\""
        );
    }
}
