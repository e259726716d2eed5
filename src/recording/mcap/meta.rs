//! The `stereo-recording` metadata record of the MCAP form, to and from
//! [`RecordingMeta`].

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Matrix3;

use super::METADATA_NAME;
use crate::recording::{FORMAT_V1, FRAME_RATE_HZ, Markers, RecordingError, RecordingMeta, UNKNOWN_ROTATION};

/// The metadata of a recording from its metadata record; `path` names the file.
pub(super) fn meta_from_map(map: &BTreeMap<String, String>, path: &Path) -> Result<RecordingMeta, RecordingError> {
    let bad = |m: String| RecordingError::invalid(path, format!("metadata \"{METADATA_NAME}\": {m}"));
    let get = |k: &str| map.get(k).map(|s| s.trim());
    let format = get("format").ok_or_else(|| bad("no format".into()))?;
    if format != FORMAT_V1 {
        return Err(bad(format!("format is {format:?}, expected \"{FORMAT_V1}\"")));
    }
    let fps = match get("fps") {
        Some(s) => s.parse().map_err(|_| bad(format!("fps {s:?} is not a number")))?,
        None => FRAME_RATE_HZ,
    };
    let dim = |k: &str| -> Result<u32, RecordingError> {
        let s = get(k).ok_or_else(|| bad(format!("no {k}")))?;
        s.parse().map_err(|_| bad(format!("{k} {s:?} is not a whole number")))
    };
    let rig_from_robot = match get("rig_from_robot") {
        None | Some("") => Some(Matrix3::identity()),
        Some(UNKNOWN_ROTATION) => None,
        Some(s) if s.starts_with('[') => {
            let m: [[f64; 3]; 3] = serde_json::from_str(s).map_err(|e| bad(format!("rig_from_robot: {e}")))?;
            Some(Matrix3::from_fn(|i, j| m[i][j]))
        }
        Some(s) => {
            let v: Vec<f64> = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| bad(format!("rig_from_robot {s:?} is not nine numbers")))?;
            if v.len() != 9 {
                return Err(bad(format!("rig_from_robot has {} numbers, not nine", v.len())));
            }
            Some(Matrix3::from_row_slice(&v))
        }
    };
    let mut markers = match get("markers") {
        Some(s) => serde_json::from_str::<Markers>(s).map_err(|e| bad(format!("markers: {e}")))?,
        None => Markers::default(),
    };
    if let Some(s) = get("markers.end_effector") {
        markers.end_effector = s.to_string();
    }
    if let Some(s) = get("markers.target") {
        markers.target = s.to_string();
    }
    let meta = RecordingMeta {
        fps,
        image_width: dim("image_width")?,
        image_height: dim("image_height")?,
        rig_from_robot,
        markers,
        // The MCAP form carries its own stamps: the reader sets t0 from the first frame's.
        t0_unix_ns: None,
    };
    meta.validate(path)?;
    Ok(meta)
}

/// The metadata record of a recording.
pub(super) fn meta_to_map(meta: &RecordingMeta) -> BTreeMap<String, String> {
    let rig = match &meta.rig_from_robot {
        Some(r) => (0..9)
            .map(|k| r[(k / 3, k % 3)].to_string())
            .collect::<Vec<_>>()
            .join(","),
        None => UNKNOWN_ROTATION.to_string(),
    };
    BTreeMap::from([
        ("format".to_string(), FORMAT_V1.to_string()),
        ("fps".to_string(), meta.fps.to_string()),
        ("image_width".to_string(), meta.image_width.to_string()),
        ("image_height".to_string(), meta.image_height.to_string()),
        ("rig_from_robot".to_string(), rig),
        ("markers.end_effector".to_string(), meta.markers.end_effector.clone()),
        ("markers.target".to_string(), meta.markers.target.clone()),
    ])
}
