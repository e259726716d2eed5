//! `truth.json`: the ground truth a synthetic recording carries (spec, "truth.json").

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::RecordingError;
use crate::model::{ParamVector, StereoPxJson};
use crate::rig::{Camera, StereoRig};

/// The rig of `truth.json`: one focal length pair for both cameras (assumption 1 of the
/// paper), the two principal points and yaws, and the baseline. The optional fields
/// extend the spec for simulated rigs: radial distortion (`k1`, `k2`, both cameras) and
/// per-camera values for the right camera when they differ from the left one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthRig {
    /// Horizontal focal length, pixels.
    pub ku: f64,
    /// Vertical focal length, pixels.
    pub kv: f64,
    /// Camera 1 principal point u, pixels.
    pub u10: f64,
    /// Camera 1 principal point v, pixels.
    pub v10: f64,
    /// Camera 2 principal point u, pixels.
    pub u20: f64,
    /// Camera 2 principal point v, pixels.
    pub v20: f64,
    /// Baseline D, mm.
    pub baseline_mm: f64,
    /// Yaw of camera 1, radians (positive towards +X).
    pub yaw1_rad: f64,
    /// Yaw of camera 2, radians (positive towards +X).
    pub yaw2_rad: f64,
    /// Radial distortion coefficient of r² (camera 1, and camera 2 unless `right_k1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial distortion coefficient of r⁴ (camera 1, and camera 2 unless `right_k2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// Camera 2's horizontal focal length when it differs from `ku`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_ku: Option<f64>,
    /// Camera 2's vertical focal length when it differs from `kv`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_kv: Option<f64>,
    /// Camera 2's r² distortion coefficient when it differs from `k1`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_k1: Option<f64>,
    /// Camera 2's r⁴ distortion coefficient when it differs from `k2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_k2: Option<f64>,
}

fn nonzero(x: f64) -> Option<f64> {
    (x != 0.0).then_some(x)
}

fn differs(right: f64, left: f64) -> Option<f64> {
    (right != left).then_some(right)
}

impl TruthRig {
    /// The rig as the crate's [`StereoRig`].
    pub fn to_stereo_rig(&self) -> StereoRig {
        let k1 = self.k1.unwrap_or(0.0);
        let k2 = self.k2.unwrap_or(0.0);
        StereoRig {
            left: Camera {
                ku: self.ku,
                kv: self.kv,
                u0: self.u10,
                v0: self.v10,
                yaw_rad: self.yaw1_rad,
                k1,
                k2,
            },
            right: Camera {
                ku: self.right_ku.unwrap_or(self.ku),
                kv: self.right_kv.unwrap_or(self.kv),
                u0: self.u20,
                v0: self.v20,
                yaw_rad: self.yaw2_rad,
                k1: self.right_k1.unwrap_or(k1),
                k2: self.right_k2.unwrap_or(k2),
            },
            baseline_mm: self.baseline_mm,
        }
    }

    /// The `truth.json` form of a [`StereoRig`]; camera 1's focal lengths and distortion
    /// are the shared ones, camera 2's are written only where they differ.
    pub fn from_stereo_rig(rig: &StereoRig) -> Self {
        let (l, r) = (&rig.left, &rig.right);
        let k1 = nonzero(l.k1);
        let k2 = nonzero(l.k2);
        TruthRig {
            ku: l.ku,
            kv: l.kv,
            u10: l.u0,
            v10: l.v0,
            u20: r.u0,
            v20: r.v0,
            baseline_mm: rig.baseline_mm,
            yaw1_rad: l.yaw_rad,
            yaw2_rad: r.yaw_rad,
            k1,
            k2,
            right_ku: differs(r.ku, l.ku),
            right_kv: differs(r.kv, l.kv),
            right_k1: differs(r.k1, l.k1),
            right_k2: differs(r.k2, l.k2),
        }
    }
}

impl From<&StereoRig> for TruthRig {
    fn from(rig: &StereoRig) -> Self {
        TruthRig::from_stereo_rig(rig)
    }
}

impl From<&TruthRig> for StereoRig {
    fn from(rig: &TruthRig) -> Self {
        rig.to_stereo_rig()
    }
}

/// One frame's ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthFrame {
    /// The frame number (as in frames.csv).
    pub frame: u64,
    /// True end-effector mark position Q, rig frame, mm.
    pub end_effector_rig_mm: [f64; 3],
    /// True pixels of Q.
    pub end_effector_px: StereoPxJson,
    /// True pixels of the target P.
    pub target_px: StereoPxJson,
    /// True target position P of this frame, rig frame, mm, when the rig moved during the
    /// run (else the run's `target_rig_mm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_rig_mm: Option<[f64; 3]>,
    /// The true parameter vector p of this frame, when the rig moved during the run (else
    /// the run's `p`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p: Option<[f64; 7]>,
}

impl TruthFrame {
    /// The true relative position r_pq = P − Q of this frame, rig frame, mm, given the
    /// run's true target P (`Truth::target_rig_mm`), which this frame's own target
    /// replaces when it has one.
    pub fn r_pq_rig_mm(&self, target_rig_mm: [f64; 3]) -> [f64; 3] {
        let target = self.target_rig_mm.unwrap_or(target_rig_mm);
        std::array::from_fn(|i| target[i] - self.end_effector_rig_mm[i])
    }
}

/// The contents of `truth.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// The true rig.
    pub rig: TruthRig,
    /// True target position P, rig frame, mm.
    pub target_rig_mm: [f64; 3],
    /// The true parameter vector p.
    pub p: [f64; 7],
    /// The true hand-eye rotation (row-major 3x3, v_rig = R · v_robot), when known: an
    /// optional field beside the spec's, written by the simulators (the stated
    /// `rig_from_robot` of recording.json may be off it, or "unknown").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig_from_robot: Option<[[f64; 3]; 3]>,
    /// Per-frame truth.
    #[serde(default)]
    pub frames: Vec<TruthFrame>,
}

impl Truth {
    /// The true parameter vector as a [`ParamVector`].
    pub fn param_vector(&self) -> ParamVector {
        ParamVector(self.p)
    }

    /// The true rig as a [`StereoRig`].
    pub fn stereo_rig(&self) -> StereoRig {
        self.rig.to_stereo_rig()
    }

    /// Truth from a rig and target; `p` is computed from them, `frames` starts empty.
    pub fn from_rig(rig: &StereoRig, target_rig_mm: [f64; 3]) -> Self {
        Truth {
            rig: TruthRig::from_stereo_rig(rig),
            target_rig_mm,
            p: rig.p_vector(target_rig_mm[2]).0,
            rig_from_robot: None,
            frames: Vec::new(),
        }
    }

    /// Parses `truth.json` text; `path` only names the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, RecordingError> {
        serde_json::from_str(text).map_err(|e| RecordingError::Invalid {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Reads `truth.json`.
    pub fn read(path: &Path) -> Result<Self, RecordingError> {
        let text = std::fs::read_to_string(path).map_err(|e| RecordingError::io("cannot read", path, e))?;
        Self::from_json(&text, path)
    }

    /// The true hand-eye rotation as a matrix, when known.
    pub fn rig_from_robot_matrix(&self) -> Option<nalgebra::Matrix3<f64>> {
        self.rig_from_robot.map(|m| nalgebra::Matrix3::from_fn(|i, j| m[i][j]))
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        // Serialising plain numbers and arrays cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rig_round_trips_and_parses_spec_example() {
        let mut rig = StereoRig::paper_nominal();
        rig.left.yaw_rad = 0.02;
        rig.right.k1 = -0.1;
        let t = TruthRig::from_stereo_rig(&rig);
        assert_eq!(t.to_stereo_rig(), rig);
        let json = r#"{ "rig": { "ku": 1000.0, "kv": 1000.0, "u10": 320.0, "v10": 240.0,
           "u20": 320.0, "v20": 240.0, "baseline_mm": 150.0,
           "yaw1_rad": 0.0, "yaw2_rad": 0.0 },
          "target_rig_mm": [40.0, 30.0, 1900.0],
          "p": [320.0, 240.0, 320.0, 240.0, 1000.0, 78.9, 150000.0],
          "frames": [ { "frame": 0, "end_effector_rig_mm": [1, 2, 3],
                "end_effector_px": { "left": [1, 2], "right": [3, 4] },
                "target_px": { "left": [5, 6], "right": [7, 8] } } ] }"#;
        let truth = Truth::from_json(json, Path::new("truth.json")).unwrap();
        assert_eq!(truth.stereo_rig(), StereoRig::paper_nominal());
        assert_eq!(truth.frames[0].target_px.right, [7.0, 8.0]);
        let back = Truth::from_json(&truth.to_json(), Path::new("x")).unwrap();
        assert_eq!(back, truth);
    }
}
