//! The stereo rig as the Rerun log draws it: the pinhole model and the position of each
//! camera, from the self-calibrated p or, before a valid calibration, from the nominal
//! rig of `[control]`; the triangulation of a mark through those cameras; and the stable
//! recording id of a recording's name.

use std::path::Path;

use crate::control::NominalRig;
use crate::model::ParamVector;
use crate::rig::Side;

/// The two cameras as drawn, in the crate's pixel convention (pixel centres at integer
/// coordinates) and the rig frame (X right, Y down, Z forward, mm; origin midway between
/// the optical centres, camera 1 (left) at X = −D/2, camera 2 (right) at X = +D/2).
///
/// Both cameras look along +Z with the same focal length ku = kv: the linear model of
/// eq. (12), whose effective principal points u'i0 = ui0 − ku·tan(αi) take the cameras'
/// yaw in (so a mark projects through the drawn camera where the model says it is seen).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DrawnRig {
    /// Focal length ku = kv, px (p5, or the nominal ku0).
    pub focal_px: f64,
    /// Principal points (u, v) of the left and right camera, px: (p1, p2) and (p3, p4), or
    /// the image centre for the nominal rig.
    pub principal_px: [[f64; 2]; 2],
    /// Baseline D, mm: D' = p7/p5, or the nominal D0.
    pub baseline_mm: f64,
    /// Image size (width, height), px.
    pub image_size_px: [u32; 2],
    /// Whether the cameras are those of a calibration (else the nominal rig).
    pub calibrated: bool,
}

impl DrawnRig {
    /// The nominal rig of `[control]` (ku0, D0) with both principal points at the image
    /// centre ((w − 1)/2, (h − 1)/2).
    pub(crate) fn nominal(nominal: &NominalRig, image_size_px: [u32; 2]) -> Self {
        let centre = [
            (f64::from(image_size_px[0]) - 1.0) / 2.0,
            (f64::from(image_size_px[1]) - 1.0) / 2.0,
        ];
        DrawnRig {
            focal_px: nominal.ku_px,
            principal_px: [centre, centre],
            baseline_mm: nominal.baseline_mm,
            image_size_px,
            calibrated: false,
        }
    }

    /// The rig of a calibration p: ku = kv = p5, principal points
    /// (p1, p2) and (p3, p4), D = p7/p5. `None` when p5 or p7 is not finite and positive
    /// or a principal point is not finite (such a p is never valid).
    pub(crate) fn calibrated(p: &ParamVector, image_size_px: [u32; 2]) -> Option<Self> {
        let ku = p.p5();
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(ku) || !positive(p.p7()) || ![p.p1(), p.p2(), p.p3(), p.p4()].iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(DrawnRig {
            focal_px: ku,
            principal_px: [[p.p1(), p.p2()], [p.p3(), p.p4()]],
            baseline_mm: p.baseline_mm(),
            image_size_px,
            calibrated: true,
        })
    }

    /// X of the camera's optical centre in the rig frame, mm: −D/2 (left), +D/2 (right).
    pub(crate) fn camera_x_mm(&self, side: Side) -> f64 {
        side.x_in_rig(self.baseline_mm)
    }

    fn principal(&self, side: Side) -> [f64; 2] {
        match side {
            Side::Left => self.principal_px[0],
            Side::Right => self.principal_px[1],
        }
    }

    /// The pixel (crate convention) at which the camera sees the rig-frame point `x_mm`,
    /// `None` behind the camera.
    #[cfg(test)]
    pub(crate) fn project(&self, side: Side, x_mm: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = x_mm;
        if z <= 0.0 {
            return None;
        }
        let [cu, cv] = self.principal(side);
        Some([
            self.focal_px * (x - self.camera_x_mm(side)) / z + cu,
            self.focal_px * y / z + cv,
        ])
    }

    /// The rig-frame point (mm) seen at `left_px` and `right_px` (crate convention) by the
    /// drawn cameras: depth Z = ku·D / ((uL − cuL) − (uR − cuR)), X and Y the mean of the
    /// two back-projections at that depth. `None` when the disparity is not positive (the
    /// point would be at infinity or behind the rig) or the result is not finite.
    pub(crate) fn triangulate(&self, left_px: [f64; 2], right_px: [f64; 2]) -> Option<[f64; 3]> {
        let [cul, cvl] = self.principal(Side::Left);
        let [cur, cvr] = self.principal(Side::Right);
        let disparity_px = (left_px[0] - cul) - (right_px[0] - cur);
        // Also refuses a NaN disparity.
        if disparity_px.is_nan() || disparity_px <= 0.0 {
            return None;
        }
        let z = self.focal_px * self.baseline_mm / disparity_px;
        let x_left = z * (left_px[0] - cul) / self.focal_px + self.camera_x_mm(Side::Left);
        let x_right = z * (right_px[0] - cur) / self.focal_px + self.camera_x_mm(Side::Right);
        let y = z * ((left_px[1] - cvl) + (right_px[1] - cvr)) / (2.0 * self.focal_px);
        let point = [(x_left + x_right) / 2.0, y, z];
        point.iter().all(|v| v.is_finite()).then_some(point)
    }
}

/// The name of a recording at `path`: its file name (`fixtures/paper` → `paper`,
/// `runs/a.mcap` → `a.mcap`), or the whole path when it has none (`.`, `/`).
pub fn recording_name_of(path: &Path) -> String {
    match path.file_name() {
        Some(name) => name.to_string_lossy().into_owned(),
        None => path.display().to_string(),
    }
}

/// The Rerun recording id of a recording's name: a stable 128-bit hash (FNV-1a of
/// `stereoservo/recording/<name>`) written as a UUID of version 8 (RFC 9562's custom
/// layout), so that the logs of every run of one recording share their id and the viewer
/// groups them.
pub fn recording_id_of(name: &str) -> String {
    const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
    const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
    let mut h = OFFSET;
    for b in "stereoservo/recording/".bytes().chain(name.bytes()) {
        h ^= u128::from(b);
        h = h.wrapping_mul(PRIME);
    }
    // Version 8 in bits 76..80, the RFC variant (0b10) in bits 62..64.
    let h = (h & !(0xf << 76)) | (0x8 << 76);
    let h = (h & !(0b11 << 62)) | (0b10 << 62);
    let hex = format!("{h:032x}");
    format!(
        "{}-{}-{}-{}-{}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example of `paper-notes.md`: ku = 1000, D = 150 mm, target at 1500 mm.
    fn example_p() -> ParamVector {
        ParamVector([320.0, 240.0, 330.0, 241.0, 1000.0, 100.0, 150_000.0])
    }

    #[test]
    fn calibrated_rig_reads_p_as_the_paper_defines_it() {
        let rig = DrawnRig::calibrated(&example_p(), [640, 480]).unwrap();
        assert_eq!(rig.focal_px, 1000.0);
        assert_eq!(rig.principal_px, [[320.0, 240.0], [330.0, 241.0]]);
        assert_eq!(rig.baseline_mm, 150.0); // D' = p7 / p5
        assert_eq!(rig.camera_x_mm(Side::Left), -75.0);
        assert_eq!(rig.camera_x_mm(Side::Right), 75.0);
        assert!(rig.calibrated);
        let mut bad = example_p();
        bad.0[4] = f64::NAN;
        assert!(DrawnRig::calibrated(&bad, [640, 480]).is_none());
        bad = example_p();
        bad.0[6] = -1.0;
        assert!(DrawnRig::calibrated(&bad, [640, 480]).is_none());
    }

    #[test]
    fn the_drawn_cameras_reproduce_the_disparity_of_eq_22() {
        // P at the calibrated depth Zp = p7/p6 = 1500 mm: its relative disparity
        // (u1 − p1) − (u2 − p3) is p6 = D'ku/Zp.
        let p = example_p();
        let rig = DrawnRig::calibrated(&p, [640, 480]).unwrap();
        let point = [40.0, -25.0, p.target_depth_mm()];
        let l = rig.project(Side::Left, point).unwrap();
        let r = rig.project(Side::Right, point).unwrap();
        let disparity = (l[0] - p.p1()) - (r[0] - p.p3());
        assert!((disparity - p.p6()).abs() < 1e-9, "{disparity}");
    }

    #[test]
    fn triangulation_inverts_the_projection() {
        for rig in [
            DrawnRig::calibrated(&example_p(), [640, 480]).unwrap(),
            DrawnRig::nominal(&NominalRig::default(), [640, 480]),
        ] {
            for point in [[0.0, 0.0, 1500.0], [-120.0, 60.0, 1300.0], [200.0, -80.0, 900.0]] {
                let l = rig.project(Side::Left, point).unwrap();
                let r = rig.project(Side::Right, point).unwrap();
                let back = rig.triangulate(l, r).unwrap();
                for k in 0..3 {
                    // Round-off of a few divisions of numbers ~1e3: far below a micrometre.
                    assert!((back[k] - point[k]).abs() < 1e-6, "{back:?} vs {point:?}");
                }
            }
            // Zero or negative disparity: no point.
            let c = rig.principal_px;
            assert!(rig.triangulate(c[0], c[1]).is_none());
            assert!(rig.triangulate([c[0][0] - 5.0, c[0][1]], c[1]).is_none());
        }
    }

    #[test]
    fn nominal_rig_is_centred() {
        let rig = DrawnRig::nominal(&NominalRig::default(), [640, 480]);
        assert_eq!(rig.principal_px, [[319.5, 239.5], [319.5, 239.5]]);
        assert_eq!((rig.focal_px, rig.baseline_mm), (1000.0, 150.0));
        assert!(!rig.calibrated);
    }

    #[test]
    fn recording_id_is_stable_per_name_and_shaped_as_a_uuid() {
        let a = recording_id_of("paper");
        assert_eq!(a, recording_id_of("paper"));
        assert_ne!(a, recording_id_of("paper2"));
        assert_ne!(a, recording_id_of("Paper"));
        let groups: Vec<usize> = a.split('-').map(str::len).collect();
        assert_eq!(groups, [8, 4, 4, 4, 12], "{a}");
        assert!(a.chars().all(|c| c == '-' || c.is_ascii_hexdigit()), "{a}");
        assert_eq!(&a[14..15], "8", "version 8: {a}");
        assert!("89ab".contains(&a[19..20]), "RFC variant: {a}");
    }

    #[test]
    fn recording_name_is_the_file_name() {
        assert_eq!(recording_name_of(Path::new("fixtures/paper")), "paper");
        assert_eq!(recording_name_of(Path::new("fixtures/paper/")), "paper");
        assert_eq!(recording_name_of(Path::new("/data/runs/a.mcap")), "a.mcap");
        assert_eq!(recording_name_of(Path::new(".")), ".");
    }
}
