//! The metadata of a recording (`recording.json`) and the rows of `frames.csv`.

use std::fmt;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::RecordingError;
use crate::codec::Limits;

/// The `format` value of version 1 of the recording format.
pub const FORMAT_V1: &str = "stereo-recording/1";

/// The frame rate of a recording that does not say (PAL video, 25 Hz), and of the
/// simulators' frames.
pub const FRAME_RATE_HZ: f64 = 25.0;

/// The t0 of a recording whose `recording.json` gives no `t0_unix_ns`: 1,700,000,000 s
/// after the Unix epoch (2023-11-14T22:13:20Z), in ns.
pub const DEFAULT_T0_UNIX_NS: i64 = 1_700_000_000_000_000_000;

/// The lowest frame rate a recording may declare, Hz.
pub const MIN_FPS: f64 = 0.1;
/// The highest frame rate a recording may declare, Hz.
pub const MAX_FPS: f64 = 1000.0;

/// Which colour marks which point.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Markers {
    /// Colour of the end-effector mark Q (e.g. "red").
    pub end_effector: String,
    /// Colour of the target P (e.g. "yellow").
    pub target: String,
}

impl Default for Markers {
    /// The paper's set-up: a red end-effector mark and a yellow target ball.
    fn default() -> Self {
        Markers {
            end_effector: "red".into(),
            target: "yellow".into(),
        }
    }
}

/// The metadata of a recording (`recording.json`, or the MCAP `stereo-recording`
/// metadata record).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMeta {
    /// Frame rate, Hz (default 25, PAL).
    pub fps: f64,
    /// Image width, pixels; every frame must have it.
    pub image_width: u32,
    /// Image height, pixels; every frame must have it.
    pub image_height: u32,
    /// The stated hand-eye rotation: v_rig = R · v_robot (identity when `recording.json`
    /// has none); `None` when the recording says `"unknown"`: no rotation is known.
    pub rig_from_robot: Option<Matrix3<f64>>,
    /// Marker colours.
    pub markers: Markers,
    /// Wall-clock time of `t_s = 0`, ns since the Unix epoch (`t0_unix_ns`, optional):
    /// logs and MCAP recordings stamp frame i with `t0 + t_s·1e9` (see [`Self::t0_ns`]).
    pub t0_unix_ns: Option<i64>,
}

impl RecordingMeta {
    /// Metadata with the defaults (25 Hz, identity hand-eye rotation, red/yellow markers).
    pub fn new(image_width: u32, image_height: u32) -> Self {
        RecordingMeta {
            fps: FRAME_RATE_HZ,
            image_width,
            image_height,
            rig_from_robot: Some(Matrix3::identity()),
            markers: Markers::default(),
            t0_unix_ns: None,
        }
    }

    /// The wall-clock time of `t_s = 0`, ns since the Unix epoch: `t0_unix_ns`, or else
    /// the fixed epoch [`DEFAULT_T0_UNIX_NS`] (so that no viewer shows 1970).
    pub fn t0_ns(&self) -> i64 {
        self.t0_unix_ns.unwrap_or(DEFAULT_T0_UNIX_NS)
    }

    /// The default decoding limits, expecting this recording's image size.
    pub fn limits(&self) -> Limits {
        Limits::for_size(self.image_width, self.image_height)
    }

    /// Checks the values: fps in [0.1, 1000] (the timing arithmetic of pairing and real-time
    /// replay stays in range), non-zero size, `rig_from_robot` (when stated) a
    /// rotation (orthonormal with determinant +1, to 1e-3). `path` names the source.
    pub fn validate(&self, path: &Path) -> Result<(), RecordingError> {
        if !(MIN_FPS..=MAX_FPS).contains(&self.fps) {
            return Err(RecordingError::invalid(
                path,
                format!("fps must be a number in [{MIN_FPS}, {MAX_FPS}], not {}", self.fps),
            ));
        }
        if self.image_width == 0 || self.image_height == 0 {
            return Err(RecordingError::invalid(
                path,
                "image_width and image_height must be positive",
            ));
        }
        if self.rig_from_robot.is_some_and(|r| !is_rotation(&r)) {
            return Err(RecordingError::invalid(
                path,
                "rig_from_robot is not a rotation matrix (orthonormal, determinant +1)",
            ));
        }
        Ok(())
    }

    /// Replaces `rig_from_robot` by the nearest rotation (the orthonormal polar factor, U Vᵀ
    /// of its SVD) when it is orthonormal only to the load tolerance, not to rounding.
    /// Returns the largest change of an element (0 when it was left as it is, or when no
    /// rotation is stated).
    pub fn orthonormalise(&mut self) -> f64 {
        let Some(r) = self.rig_from_robot else {
            return 0.0;
        };
        if (r.transpose() * r - Matrix3::identity()).abs().max() <= 1e-12 {
            return 0.0;
        }
        let svd = r.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return 0.0;
        };
        let nearest = u * v_t;
        if !nearest.iter().all(|x| x.is_finite()) || nearest.determinant() <= 0.0 {
            return 0.0;
        }
        self.rig_from_robot = Some(nearest);
        (nearest - r).abs().max()
    }

    /// Parses `recording.json` text; `path` names the file in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, RecordingError> {
        let raw: RawMetaJson = serde_json::from_str(text).map_err(|e| RecordingError::invalid(path, e.to_string()))?;
        if raw.format != FORMAT_V1 {
            return Err(RecordingError::invalid(
                path,
                format!("format is {:?}, expected \"{FORMAT_V1}\"", raw.format),
            ));
        }
        let meta = RecordingMeta {
            fps: raw.fps.unwrap_or(FRAME_RATE_HZ),
            image_width: raw.image_width,
            image_height: raw.image_height,
            rig_from_robot: match raw.rig_from_robot {
                None => Some(Matrix3::identity()),
                Some(RawRigFromRobot::Rotation(m)) => Some(Matrix3::from_fn(|i, j| m[i][j])),
                Some(RawRigFromRobot::Unknown) => None,
            },
            markers: raw.markers.unwrap_or_default(),
            t0_unix_ns: raw.t0_unix_ns,
        };
        meta.validate(path)?;
        Ok(meta)
    }

    /// The `recording.json` text.
    pub fn to_json(&self) -> String {
        let raw = RawMetaJson {
            format: FORMAT_V1.into(),
            fps: Some(self.fps),
            image_width: self.image_width,
            image_height: self.image_height,
            rig_from_robot: Some(match &self.rig_from_robot {
                Some(r) => RawRigFromRobot::Rotation(std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)]))),
                None => RawRigFromRobot::Unknown,
            }),
            markers: Some(self.markers.clone()),
            t0_unix_ns: self.t0_unix_ns,
        };
        // Plain numbers and strings always serialise.
        serde_json::to_string_pretty(&raw).unwrap_or_default()
    }
}

#[derive(Serialize, Deserialize)]
struct RawMetaJson {
    format: String,
    #[serde(default)]
    fps: Option<f64>,
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    rig_from_robot: Option<RawRigFromRobot>,
    #[serde(default)]
    markers: Option<Markers>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    t0_unix_ns: Option<i64>,
}

/// The word of `recording.json` (and of `--rig-from-robot`, `[recording] rig_from_robot`
/// and the MCAP metadata) that says no hand-eye rotation is known.
pub const UNKNOWN_ROTATION: &str = "unknown";

/// `rig_from_robot` of `recording.json`: a row-major 3×3 array, or `"unknown"`.
enum RawRigFromRobot {
    Rotation([[f64; 3]; 3]),
    Unknown,
}

impl Serialize for RawRigFromRobot {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            RawRigFromRobot::Rotation(m) => m.serialize(s),
            RawRigFromRobot::Unknown => s.serialize_str(UNKNOWN_ROTATION),
        }
    }
}

impl<'de> Deserialize<'de> for RawRigFromRobot {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Rotation([[f64; 3]; 3]),
            Word(String),
        }
        let bad = || {
            serde::de::Error::custom(format!(
                "rig_from_robot: expected a 3x3 array of numbers (row-major) or \"{UNKNOWN_ROTATION}\""
            ))
        };
        match Either::deserialize(d).map_err(|_| bad())? {
            Either::Rotation(m) => Ok(RawRigFromRobot::Rotation(m)),
            Either::Word(w) if w == UNKNOWN_ROTATION => Ok(RawRigFromRobot::Unknown),
            Either::Word(w) => Err(serde::de::Error::custom(format!(
                "rig_from_robot: {w:?} is neither a 3x3 array of numbers (row-major) nor \"{UNKNOWN_ROTATION}\""
            ))),
        }
    }
}

/// Whether `r` is a rotation to the load tolerance: finite, orthonormal and of
/// determinant +1, each to 1e-3 (then [`RecordingMeta::orthonormalise`] makes it exact).
pub(crate) fn is_rotation(r: &Matrix3<f64>) -> bool {
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    r.iter().all(|x| x.is_finite()) && ortho <= 1e-3 && (r.determinant() - 1.0).abs() <= 1e-3
}

/// An image path as written in `frames.csv`, relative to the recording directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageRef(pub String);

impl fmt::Display for ImageRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// One row of `frames.csv` as read: a frame, a frame to skip, or a row with no frame
/// number to report it under.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameRow {
    /// A row that reads.
    Frame(FrameEntry),
    /// A row with a frame number whose other cells (or the number's place in the order)
    /// make it unusable: the frame is reported skipped with `reason`, and reading goes on.
    Skipped {
        /// The row's frame number.
        frame: u64,
        /// The row's `t_s` when it reads and does not go back, else the previous
        /// usable row's (0 for the first): a skipped row never moves time backwards.
        t_s: f64,
        /// Why, naming the cell and the line, e.g. `non-finite robot reading x_mm "nan"
        /// (line 7)`.
        reason: String,
    },
    /// A row whose frame number does not read: there is no frame to skip, so the row
    /// becomes a note naming the file and the line.
    Unnumbered(String),
}

/// One row of `frames.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// Frame number (strictly increasing).
    pub frame: u64,
    /// Seconds since the start of the recording.
    pub t_s: f64,
    /// End-effector position, robot base frame, mm; `None` when any cell is empty.
    pub robot_mm: Option<Vector3<f64>>,
    /// Left image path.
    pub left: ImageRef,
    /// Right image path.
    pub right: ImageRef,
}
