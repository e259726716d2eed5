//! The messages of the MCAP log built from a frame: the state (JSON in a
//! `std_msgs/String`), the camera models, the transform tree and the image annotations.
//! Pure functions; [`super::McapLogSink`] writes them.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::Serialize;

use crate::calibration::CalibrationEstimate;
use crate::model::ParamVector;
use crate::pipeline::FrameOutcome;
use crate::recording::RecordingMeta;
use crate::recording::ros2::{
    CameraInfo, CircleAnnotation, Color, Header, ImageAnnotations, POINTS_ANNOTATION_POINTS, Point2, PointsAnnotation,
    Quaternion, RegionOfInterest, TextAnnotation, TfMessage, Time, Transform, TransformStamped, Vector3,
};
use crate::rig::Side;
use crate::vision::Blob;

/// Frame id of the robot base (root of the log's transform tree).
pub const ROBOT_FRAME: &str = crate::recording::mcap::LOG_ROBOT_FRAME;
/// Frame id of the stereo rig (the paper's XYZ: origin midway between the optical
/// centres, X right, Y down, Z forward).
pub const RIG_FRAME: &str = crate::recording::mcap::LOG_RIG_FRAME;

/// Frame id of camera `side`: `stereo_left` / `stereo_right` (optical frame: X right,
/// Y down, Z forward, the rig's axes).
pub fn camera_frame(side: Side) -> String {
    format!("stereo_{}", side.name())
}

/// What the MCAP log needs to know of the recording it logs.
#[derive(Debug, Clone, PartialEq)]
pub struct McapLogOptions {
    /// The true target position P in the rig frame, mm (`Truth::target_rig_mm`), when
    /// known: with it and the per-frame truth, `/rig/truth/r_pq` is written.
    pub target_truth: Option<[f64; 3]>,
    /// Stamp of `t_s = 0`, ns since the Unix epoch ([`RecordingMeta::t0_ns`]): frame i
    /// is stamped `t0 + round(t_s·1e9)`.
    pub t0_unix_ns: i64,
    /// The stated hand-eye rotation, v_rig = R · v_robot: the rotation of `robot_base →
    /// stereo_rig`; `None` when it is unknown (no such transform is written).
    pub rig_from_robot: Option<Matrix3<f64>>,
}

impl Default for McapLogOptions {
    /// No truth, the fixed epoch as t0, identity hand-eye rotation.
    fn default() -> Self {
        McapLogOptions {
            target_truth: None,
            t0_unix_ns: crate::recording::DEFAULT_T0_UNIX_NS,
            rig_from_robot: Some(Matrix3::identity()),
        }
    }
}

impl McapLogOptions {
    /// The options of a recording: its t0 and hand-eye rotation (the defaults without
    /// one), and the true target when known.
    pub fn for_recording(meta: Option<&RecordingMeta>, target_truth: Option<[f64; 3]>) -> Self {
        match meta {
            Some(m) => McapLogOptions {
                target_truth,
                t0_unix_ns: m.t0_ns(),
                rig_from_robot: m.rig_from_robot,
            },
            None => McapLogOptions {
                target_truth,
                ..Default::default()
            },
        }
    }
}

/// One message of the state topic (JSON text in a `std_msgs/String`).
#[derive(Debug, Serialize)]
pub(super) struct State<'a> {
    frame: u64,
    t_s: f64,
    mode: &'static str,
    t_p: Option<[bool; 3]>,
    valid: bool,
    invalidity: Option<String>,
    p: Option<[f64; 7]>,
    residual_px: Option<f64>,
    rel_sigma_zp: Option<f64>,
    skipped: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rig_change: Option<crate::calibration::RigChange>,
    #[serde(skip_serializing_if = "Option::is_none")]
    warning: Option<String>,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The state of a frame.
pub(super) fn state_of(o: &FrameOutcome) -> State<'_> {
    let cal: Option<&CalibrationEstimate> = o.calibration.as_deref();
    State {
        frame: o.frame,
        t_s: o.t_s,
        mode: o.summary.mode.name(),
        t_p: o.decision.as_ref().map(|d| d.t_p),
        valid: cal.is_some_and(|c| c.is_valid()),
        invalidity: match cal {
            None => Some("no calibration attempted yet".into()),
            Some(c) => c.invalidity.as_ref().map(|i| i.to_string()),
        },
        p: cal.and_then(|c| c.p).map(|p| p.0),
        residual_px: cal.and_then(|c| finite(c.rms_residual_px)),
        rel_sigma_zp: cal.and_then(|c| finite(c.rel_sigma_zp)),
        skipped: o.summary.skipped.as_deref(),
        rig_change: o.decision.as_ref().and_then(|d| d.rig_change),
        warning: o
            .decision
            .as_ref()
            .and_then(|d| d.rig_change)
            .map(|c| format!("WARN {}", super::rig_change_message(&c))),
    }
}

/// The `plumb_bob` D vector [k1, k2, t1, t2, k3] of the estimated radial distortion
/// [k1, k2] (no tangential terms, no k3). Its normalisation (fx = p5, centre (cx, cy))
/// is the one the calibration undistorts with.
pub(crate) fn plumb_bob_d([k1, k2]: [f64; 2]) -> Vec<f64> {
    vec![k1, k2, 0.0, 0.0, 0.0]
}

/// `sensor_msgs/CameraInfo` of one camera from p, for the **unrectified** images the
/// log carries: K = [p5 0 cx; 0 p5 cy; 0 0 1] with (cx, cy) = (p1, p2) on the left and
/// (p3, p4) on the right; `plumb_bob` D = `d` (see [`plumb_bob_d`]); R = I; P = [K | 0]
/// on both cameras (no rectified pair is claimed: the baseline is in the transform
/// tree, [`tf_cameras`]).
pub(crate) fn camera_info(
    side: Side,
    p: &ParamVector,
    d: Vec<f64>,
    width: u32,
    height: u32,
    header: Header,
) -> CameraInfo {
    let f = p.p5();
    let (cx, cy) = match side {
        Side::Left => (p.p1(), p.p2()),
        Side::Right => (p.p3(), p.p4()),
    };
    CameraInfo {
        header,
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d,
        k: [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

/// The equivalent baseline D' = p7 / p5 of p, metres.
pub(crate) fn baseline_m(p: &ParamVector) -> f64 {
    p.baseline_mm() / 1000.0
}

fn transform(
    stamp: Time,
    parent: &str,
    child: String,
    translation: [f64; 3],
    rotation: Quaternion,
) -> TransformStamped {
    TransformStamped {
        header: Header {
            stamp,
            frame_id: parent.into(),
        },
        child_frame_id: child,
        transform: Transform {
            translation: Vector3 {
                x: translation[0],
                y: translation[1],
                z: translation[2],
            },
            rotation,
        },
    }
}

const IDENTITY: Quaternion = Quaternion {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    w: 1.0,
};

/// `robot_base → stereo_rig`: the rotation robot_from_rig = rig_from_robotᵀ (the rig's
/// axes in the base frame), zero translation (the recording gives none: only relative
/// positions are used).
pub(super) fn tf_rig(stamp: Time, rig_from_robot: &Matrix3<f64>) -> TransformStamped {
    let robot_from_rig = Rotation3::from_matrix(&rig_from_robot.transpose());
    let q = UnitQuaternion::from_rotation_matrix(&robot_from_rig);
    let rotation = Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    };
    transform(stamp, ROBOT_FRAME, RIG_FRAME.into(), [0.0; 3], rotation)
}

/// `stereo_rig → stereo_left / stereo_right`: identity rotation (the cameras' optical
/// frames have the rig's axes; the yaw of each camera is in its principal point, p1 /
/// p3), translation ∓`baseline_m`/2 along X.
pub(super) fn tf_cameras(stamp: Time, baseline_m: f64) -> [TransformStamped; 2] {
    Side::BOTH.map(|side| {
        let x = side.x_in_rig(baseline_m);
        transform(stamp, RIG_FRAME, camera_frame(side), [x, 0.0, 0.0], IDENTITY)
    })
}

/// A `/tf_static` message of `transforms`.
pub(super) fn tf_message(transforms: Vec<TransformStamped>) -> TfMessage {
    TfMessage { transforms }
}

const TARGET_COLOUR: Color = Color {
    r: 1.0,
    g: 0.85,
    b: 0.0,
    a: 1.0,
};
const END_EFFECTOR_COLOUR: Color = Color {
    r: 1.0,
    g: 0.1,
    b: 0.1,
    a: 1.0,
};
const CLEAR: Color = Color {
    r: 0.0,
    g: 0.0,
    b: 0.0,
    a: 0.0,
};

/// A crate pixel position (pixel centres at integers) in Foxglove's image coordinates
/// (origin at the top-left corner of the top-left pixel): +0.5 px.
fn image_point(blob: &Blob) -> Point2 {
    Point2 {
        x: blob.centroid.u + 0.5,
        y: blob.centroid.v + 0.5,
    }
}

/// The radius of the disc of the blob's area, pixels.
pub(super) fn blob_radius_px(blob: &Blob) -> f64 {
    (f64::from(blob.area_px) / std::f64::consts::PI).sqrt()
}

/// The `foxglove_msgs/ImageAnnotations` of one image: a circle of the blob's radius at
/// each centroid (target yellow, end-effector red), both centroids as a POINTS
/// annotation, and each marker's name beside it; all stamped with the image's stamp.
pub(super) fn annotations(stamp: Time, target: &Blob, end_effector: &Blob) -> ImageAnnotations {
    let markers = [
        ("target", target, TARGET_COLOUR),
        ("end_effector", end_effector, END_EFFECTOR_COLOUR),
    ];
    let circles = markers
        .iter()
        .map(|(_, blob, colour)| CircleAnnotation {
            timestamp: stamp,
            position: image_point(blob),
            diameter: 2.0 * blob_radius_px(blob),
            thickness: 2.0,
            fill_color: CLEAR,
            outline_color: *colour,
        })
        .collect();
    let points = vec![PointsAnnotation {
        timestamp: stamp,
        kind: POINTS_ANNOTATION_POINTS,
        points: markers.iter().map(|(_, blob, _)| image_point(blob)).collect(),
        outline_color: CLEAR,
        outline_colors: markers.iter().map(|(_, _, colour)| *colour).collect(),
        fill_color: CLEAR,
        thickness: 4.0,
    }];
    let texts = markers
        .iter()
        .map(|(name, blob, colour)| {
            let at = image_point(blob);
            TextAnnotation {
                timestamp: stamp,
                position: Point2 {
                    x: at.x + blob_radius_px(blob) + 4.0,
                    y: at.y,
                },
                text: (*name).into(),
                font_size: 12.0,
                text_color: *colour,
                background_color: CLEAR,
            }
        })
        .collect();
    ImageAnnotations { circles, points, texts }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::model::PixelUv;

    #[test]
    fn the_rig_transform_turns_rig_vectors_into_robot_ones() {
        let r = crate::sim::point::paper_rig_from_robot();
        let t = tf_rig(Time::default(), &r);
        let q = t.transform.rotation;
        let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        let v_robot = nalgebra::Vector3::new(0.3, -0.2, 0.5);
        assert!((rot * (r * v_robot) - v_robot).norm() < 1e-12);
        assert_eq!(t.transform.translation, Vector3::default());
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            (ROBOT_FRAME, RIG_FRAME)
        );
    }

    pub(in crate::logging) fn blob(u: f64, v: f64, area_px: u32) -> Blob {
        Blob {
            centroid: PixelUv { u, v },
            area_px,
            min_x: 0,
            min_y: 0,
            max_x: 0,
            max_y: 0,
            roundness: 1.0,
            confidence: 1.0,
        }
    }

    #[test]
    fn annotations_circle_each_blob_at_its_centre_with_its_radius() {
        let stamp = Time {
            sec: 1_700_000_000,
            nanosec: 5,
        };
        // A disc of radius 10 px has an area of 100π ≈ 314 px.
        let a = annotations(stamp, &blob(100.0, 50.0, 314), &blob(200.0, 80.0, 50));
        assert_eq!(a.circles.len(), 2);
        let c = &a.circles[0];
        assert!((c.diameter - 20.0).abs() < 0.02, "{}", c.diameter);
        // Foxglove's origin is the top-left corner of pixel (0, 0), the crate's its centre.
        assert_eq!((c.position.x, c.position.y), (100.5, 50.5));
        assert_eq!(c.timestamp, stamp);
        assert_eq!(
            a.points[0].points,
            vec![Point2 { x: 100.5, y: 50.5 }, Point2 { x: 200.5, y: 80.5 }]
        );
        assert_eq!(a.points[0].kind, POINTS_ANNOTATION_POINTS);
        assert_eq!(a.texts[1].text, "end_effector");
        let bytes = crate::recording::ros2::encode(&a).unwrap();
        assert_eq!(crate::recording::ros2::decode::<ImageAnnotations>(&bytes).unwrap(), a);
    }
}
