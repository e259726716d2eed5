//! The visual control laws of section V: position-based (eq. 31), image-based (eqs.
//! 32–35, both variants of paper-notes item 6), the mixed law with its switch T_p (eq.
//! 36), and the step clamp that keeps the robot safe.
//!
//! Every law returns a displacement of the end-effector Q in the rig frame, mm; the
//! controller turns it into the robot base frame with the hand-eye rotation and clamps
//! its length. Moving Q by +u reduces r_pq = P − Q by u.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::calibration::{
    CalibrationConfig, CalibrationEstimate, FrameUse, Invalidity, LensDistortion, OnlineCalibrator,
    RelativePositionEstimator, RigChange, StationTest, TestGate, UsableCalibration, WindowData,
    estimate_relative_position,
};
use crate::model::{MarkerPixels, ParamVector, a_pq};

/// Which image-based law runs while the rig is not calibrated (paper-notes item 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum IbvsVariant {
    /// u2 = K'p2 f_pq with K'p2 of eq. (40) taken literally (1.0 on each axis, the depth
    /// axis with the sign of the corrected eq. 34). No rig parameter at all; its depth
    /// gain is only D'ku/Zp² ≈ 0.05–0.1 per step: the paper's slow IBVS.
    Literal,
    /// u2 = Kp2 (L*_pq)⁻¹ f_pq (eq. 35) with L*_pq of eq. (34) built from a rough nominal
    /// rig (ku0, D0, Zp0 from configuration) and Kp2 = I (default).
    #[default]
    Nominal,
}

/// A rough nominal rig, from configuration, for the nominal L*_pq of eq. (34).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NominalRig {
    /// Nominal focal length ku0, px (default 1000).
    pub ku_px: f64,
    /// Nominal baseline D0, mm (default 150).
    pub baseline_mm: f64,
    /// Nominal target depth Zp0, mm (default 1500).
    pub target_depth_mm: f64,
}

impl Default for NominalRig {
    fn default() -> Self {
        Self {
            ku_px: 1000.0,
            baseline_mm: 150.0,
            target_depth_mm: 1500.0,
        }
    }
}

/// Settings of the controllers. Every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Diagonal of Kp1, the position-based gain of eq. (31) (default 0.5, eq. 40).
    pub kp1: [f64; 3],
    /// Which image-based law (default `nominal`).
    pub ibvs: IbvsVariant,
    /// Diagonal of K'p2 for the literal law (default 1.0, eq. 40).
    pub k_prime_p2: [f64; 3],
    /// Diagonal of Kp2 for the nominal law (default 1.0).
    pub kp2: [f64; 3],
    /// The nominal rig of the nominal law.
    pub nominal: NominalRig,
    /// Longest command, mm (default 100, the paper's safety limit).
    pub max_step_mm: f64,
    /// Arrival when the estimated ‖r_pq − r*‖ is below this, mm, on position-based
    /// control (default 2).
    pub arrival_tolerance_mm: f64,
    /// Arrival when ‖f_pq − f*‖ is below this, px, on image-based control (default 1.5).
    pub arrival_tolerance_px: f64,
    /// An axis runs position-based only when the predicted standard deviation of its
    /// r_pq component is below this, mm … (default 10)
    pub pbvs_axis_max_sigma_mm: f64,
    /// … or below this fraction of the component's size (default 0.25).
    pub pbvs_axis_max_rel_sigma: f64,
    /// How r_pq is estimated from the calibration (default `window`).
    pub estimator: RelativePositionEstimator,
    /// Frames the robot must hold still before the controller issues the next command:
    /// the frames of one station are averaged (default 10, 0.4 s at 25 Hz).
    pub frames_per_step: usize,
    /// The desired relative position r*_pq, rig frame, mm (default 0: the paper's case).
    pub r_star_rig_mm: [f64; 3],
    /// Lateral excitation added to image-based commands while the rig is not yet
    /// calibrated, mm, alternating in sign from step to step (default 0: off; the rendered pre-grasp scenarios use 40, since an offset goal r* lies off the approach line, where the confounding shows). A straight
    /// approach leaves the focal length and the principal points confounded (see
    /// `calibration.principal_point_prior_sigma_px`); a zig-zag of a few centimetres makes
    /// them observable.
    pub ibvs_excitation_mm: f64,
    /// Length of each exploratory move made while the hand-eye rotation is not known at
    /// all (`rig_from_robot` "unknown"), mm (default 30): one along each robot axis before
    /// any larger step, from which the rotation is found (`calibration::rotation_from_motions`).
    pub exploratory_move_mm: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            kp1: [0.5; 3],
            ibvs: IbvsVariant::Nominal,
            k_prime_p2: [1.0; 3],
            kp2: [1.0; 3],
            nominal: NominalRig::default(),
            max_step_mm: 100.0,
            arrival_tolerance_mm: 2.0,
            arrival_tolerance_px: 1.5,
            pbvs_axis_max_sigma_mm: 10.0,
            pbvs_axis_max_rel_sigma: 0.25,
            estimator: RelativePositionEstimator::Window,
            frames_per_step: 10,
            r_star_rig_mm: [0.0; 3],
            ibvs_excitation_mm: 0.0,
            exploratory_move_mm: 30.0,
        }
    }
}

/// Eq. (31): u1 = Kp1 (r_pq − r*), rig frame, mm.
pub fn pbvs_u1(kp1: &[f64; 3], r_pq_rig_mm: &Vector3<f64>, r_star_rig_mm: &Vector3<f64>) -> Vector3<f64> {
    Matrix3::from_diagonal(&Vector3::from(*kp1)) * (r_pq_rig_mm - r_star_rig_mm)
}

/// Eq. (34), corrected (paper-notes item 5): L*_pq = diag(k1, k1, −k2) with k1 = 2ku/Zp
/// and k2 = D'ku/Zp². It maps r_pq (mm) to f_pq (px) near r_pq = 0.
pub fn l_star_pq(ku_px: f64, equivalent_baseline_mm: f64, target_depth_mm: f64) -> Matrix3<f64> {
    let k1 = 2.0 * ku_px / target_depth_mm;
    let k2 = equivalent_baseline_mm * ku_px / (target_depth_mm * target_depth_mm);
    Matrix3::from_diagonal(&Vector3::new(k1, k1, -k2))
}

/// Eq. (35): the image-based command u2, rig frame, mm, from f_pq − f* (px).
pub fn ibvs_u2(cfg: &ControlConfig, f_error_px: &Vector3<f64>) -> Vector3<f64> {
    match cfg.ibvs {
        IbvsVariant::Literal => {
            // K'p2 = Kp2 (L*)⁻¹ with the sign of the corrected (34) on the depth axis.
            let k = cfg.k_prime_p2;
            Vector3::new(k[0] * f_error_px.x, k[1] * f_error_px.y, -k[2] * f_error_px.z)
        }
        IbvsVariant::Nominal => {
            let n = &cfg.nominal;
            let l = l_star_pq(n.ku_px, n.baseline_mm, n.target_depth_mm);
            let l_inv = Matrix3::from_diagonal(&l.diagonal().map(|x| 1.0 / x));
            Matrix3::from_diagonal(&Vector3::from(cfg.kp2)) * l_inv * f_error_px
        }
    }
}

/// The feature f* that corresponds to r* (eq. 32): through A_pq when calibrated, else
/// through the nominal L*_pq. Zero when r* is zero.
pub fn f_star_px(cfg: &ControlConfig, p: Option<&ParamVector>, obs: &MarkerPixels) -> Vector3<f64> {
    let r_star = Vector3::from(cfg.r_star_rig_mm);
    if r_star == Vector3::zeros() {
        return Vector3::zeros();
    }
    match p {
        Some(p) => {
            let s = a_pq(p, obs) * r_star;
            Vector3::new(s[0] + s[2], s[1] + s[3], s[0] - s[2])
        }
        None => {
            let n = &cfg.nominal;
            l_star_pq(n.ku_px, n.baseline_mm, n.target_depth_mm) * r_star
        }
    }
}

/// Eq. (36): u = T_p u1 + (I − T_p) u2, with T_p = diag(t_px, t_py, t_pz).
pub fn mixed_u(t_p: [bool; 3], u1: &Vector3<f64>, u2: &Vector3<f64>) -> Vector3<f64> {
    Vector3::from_fn(|k, _| if t_p[k] { u1[k] } else { u2[k] })
}

/// Scales `u` down to at most `max_mm` long, keeping its direction. A non-finite command
/// becomes zero.
pub fn clamp_step(u: &Vector3<f64>, max_mm: f64) -> Vector3<f64> {
    if !u.iter().all(|x| x.is_finite()) {
        return Vector3::zeros();
    }
    let n = u.norm();
    if n > max_mm && n > 0.0 { u * (max_mm / n) } else { *u }
}

/// The command the robot gets: `u_rig` turned into the robot base frame, then scaled down
/// (direction kept) to at most `max_mm` long there — the clamp comes last, after every
/// transform, so no rotation (even one orthonormal only to a tolerance) can lengthen what
/// the robot is sent. Returns (rig-frame command, robot-frame command), the first scaled by
/// the same factor so that the two describe the same move; `None` (no command) when
/// anything is not finite.
pub fn clamp_in_robot_frame(
    u_rig: &Vector3<f64>,
    robot_from_rig: &Matrix3<f64>,
    max_mm: f64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let u_robot = robot_from_rig * u_rig;
    let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
    if !(finite(u_rig) && finite(&u_robot) && max_mm.is_finite() && max_mm >= 0.0) {
        return None;
    }
    let n = u_robot.norm();
    // A few ulps under the bound, so that rounding in the scaling cannot land just over it.
    let scale = if n > max_mm {
        max_mm / n * (1.0 - 4.0 * f64::EPSILON)
    } else {
        1.0
    };
    Some((u_rig * scale, u_robot * scale))
}

/// Which controller drives the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ControllerKind {
    /// The paper's mixed law (36) with online self-calibration.
    Mixed,
    /// Image-based only (35), never calibrating.
    Ibvs,
    /// Position-based only (31) with a calibration known in advance (the paper's PBVS
    /// with an offline-calibrated rig; in simulation, the true p).
    PbvsFixed(ParamVector),
}

/// The controllers a run can be asked for (`--controller`, the rows of Table III).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controller {
    /// The paper's mixed law (36) with online self-calibration.
    Mixed,
    /// IBVS with the nominal L* of eq. (34).
    Ibvs,
    /// IBVS with the literal K'p2 of eq. (40).
    IbvsLiteral,
    /// PBVS with the true calibration.
    PbvsTrue,
}

impl Controller {
    /// Every controller, in the order of Table III.
    pub const TABLE_III: [Controller; 4] = [
        Controller::PbvsTrue,
        Controller::IbvsLiteral,
        Controller::Ibvs,
        Controller::Mixed,
    ];

    /// The name on the command line: `mixed`, `ibvs`, `ibvs-literal`, `pbvs-true`.
    pub fn name(self) -> &'static str {
        match self {
            Controller::Mixed => "mixed",
            Controller::Ibvs => "ibvs",
            Controller::IbvsLiteral => "ibvs-literal",
            Controller::PbvsTrue => "pbvs-true",
        }
    }

    /// The controller of a command-line name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::TABLE_III.into_iter().find(|c| c.name() == name)
    }

    /// The label in the tables of results.
    pub fn label(self) -> &'static str {
        match self {
            Controller::PbvsTrue => "PBVS, true calibration",
            Controller::IbvsLiteral => "IBVS, literal K'p2 (40)",
            Controller::Ibvs => "IBVS, nominal L* (34)",
            Controller::Mixed => "mixed (36), self-calibrated",
        }
    }

    /// The [`ControllerKind`] to run, with `control.ibvs` set to this choice's variant;
    /// `true_p` is the calibration a PBVS with a known rig uses.
    pub fn configure(self, true_p: ParamVector, control: &mut ControlConfig) -> ControllerKind {
        match self {
            Controller::Mixed => ControllerKind::Mixed,
            Controller::Ibvs => {
                control.ibvs = IbvsVariant::Nominal;
                ControllerKind::Ibvs
            }
            Controller::IbvsLiteral => {
                control.ibvs = IbvsVariant::Literal;
                ControllerKind::Ibvs
            }
            Controller::PbvsTrue => ControllerKind::PbvsFixed(true_p),
        }
    }
}

/// The control mode of a frame, as the summary reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Image-based on at least one axis.
    Ibvs,
    /// Position-based on all three axes.
    Pbvs,
    /// No command this frame.
    None,
}

impl Mode {
    /// "ibvs", "pbvs" or "none".
    pub fn name(self) -> &'static str {
        match self {
            Mode::Ibvs => "ibvs",
            Mode::Pbvs => "pbvs",
            Mode::None => "none",
        }
    }
}

/// The step at which position-based control first drove all three axes, counting the
/// commands of a run from 1, given each frame's mode and whether it carried a command.
pub fn pbvs_from_step(frames: impl IntoIterator<Item = (Mode, bool)>) -> Option<usize> {
    let mut commands = 0usize;
    for (mode, commanded) in frames {
        commands += usize::from(commanded);
        if mode == Mode::Pbvs {
            return Some(commands + usize::from(!commanded));
        }
    }
    None
}

/// What the controller decided at one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The summary's mode.
    pub mode: Mode,
    /// T_p of eq. (36): which axes ran position-based (meaningful when a command was issued).
    pub t_p: [bool; 3],
    /// Estimated r_pq, rig frame, mm (None before a valid calibration).
    pub r_pq_rig_mm: Option<Vector3<f64>>,
    /// The same r_pq in the robot base frame, turned by the rotation in use (r_robot =
    /// Rᵀ r_rig): what the commands are made of.
    pub r_pq_robot_mm: Option<Vector3<f64>>,
    /// Predicted standard deviation of r_pq, mm.
    pub r_pq_sigma_mm: Option<Vector3<f64>>,
    /// The command, rig frame, mm, after clamping.
    pub command_rig_mm: Option<Vector3<f64>>,
    /// The command, robot base frame, mm, after clamping.
    pub command_robot_mm: Option<Vector3<f64>>,
    /// Whether the controller considers the target reached (no command then).
    pub arrived: bool,
    /// The frame at which the calibration the position-based law used was estimated
    /// (None when it used none).
    pub calibration_frame: Option<u64>,
    /// A change of the rig detected at this frame: the window was restarted and the
    /// calibration dropped before this frame's decision.
    pub rig_change: Option<RigChange>,
    /// Whether this frame is known, at this frame, to have been taken in transit (see
    /// [`crate::calibration::FrameUse`]): not used for the calibration.
    pub moving: bool,
    /// An earlier frame found at this one to have been taken in transit (its reading was
    /// not held by the next frame): the summary marks it `moving`.
    pub earlier_moving: Option<u64>,
    /// With late readings: the earlier frame this frame's reading belongs to
    /// ([`ReadingLag`]), found in transit when paired with it; the summary marks it
    /// `moving` (`moving` itself is then false: this frame's own reading is yet to come).
    pub paired_moving: Option<u64>,
}

impl Decision {
    /// The decision of a frame without both marks on which the controller moves back by
    /// its last move ([`MixedController::on_lost`]): image-based, `command_robot_mm`.
    pub fn moving_back(command_robot_mm: Vector3<f64>) -> Self {
        Self {
            mode: Mode::Ibvs,
            t_p: [false; 3],
            r_pq_rig_mm: None,
            r_pq_robot_mm: None,
            r_pq_sigma_mm: None,
            command_rig_mm: None,
            command_robot_mm: Some(command_robot_mm),
            arrived: false,
            calibration_frame: None,
            rig_change: None,
            moving: false,
            earlier_moving: None,
            paired_moving: None,
        }
    }
}

mod lag;
mod mixed;
pub use lag::{MAX_FOUND_LAG_FRAMES, ReadingLag};
pub use mixed::MixedController;

#[cfg(test)]
mod tests {
    use super::*;

    /// The mixed controller of `scn`'s rig, its rotation stated right, the default
    /// calibration.
    fn paper_controller(scn: &crate::sim::point::Scenario, cfg: ControlConfig) -> MixedController {
        MixedController::new(
            ControllerKind::Mixed,
            cfg,
            CalibrationConfig::default(),
            Some(scn.rig_from_robot),
            scn.image_size_px,
        )
    }

    #[test]
    fn a_move_that_loses_the_marks_is_undone_once_and_the_next_is_halved() {
        use crate::sim::point::Scenario;
        let scn = Scenario::paper();
        // No clamp in the way of comparing the two lengths.
        let cfg = ControlConfig {
            frames_per_step: 3,
            max_step_mm: 1000.0,
            ..ControlConfig::default()
        };
        let mut ctl = paper_controller(&scn, cfg);
        let robot = scn.start_robot_mm;
        let seen = |ctl: &mut MixedController, frame: u64| {
            let obs = MarkerPixels {
                target: scn.rig.project(&scn.target_rig_mm()).expect("target in view"),
                end_effector: scn
                    .rig
                    .project(&scn.rig_from_robot_point(&robot))
                    .expect("mark in view"),
            };
            ctl.on_frame(frame, &obs, robot).command_robot_mm
        };
        assert_eq!(ctl.on_lost(), None, "nothing to undo before a command");
        let first = (0..3).find_map(|f| seen(&mut ctl, f)).expect("a command once settled");
        // The robot went; the marks are lost there: hold for frames_per_step − 1 frames,
        // then move back by exactly that move, once.
        assert_eq!((ctl.on_lost(), ctl.on_lost()), (None, None));
        assert_eq!(ctl.on_lost(), Some(-first));
        assert!((0..10).all(|_| ctl.on_lost().is_none()), "moved back twice");
        // Back at the station: the next command is the same law at half the length.
        let second = (10..13).find_map(|f| seen(&mut ctl, f)).expect("a command again");
        assert!(
            (second.norm() - 0.5 * first.norm()).abs() <= 0.1 * first.norm(),
            "{second:?} after {first:?}"
        );
    }

    /// A closed loop on the paper's point scene (exact projections) whose target's pixels
    /// are moved by `shift` at station `from` and, when `persistent`, at every later one
    /// too (the rig turned there), else at that station alone (the ball partly hidden by
    /// the mark). Returns the rig changes the controller declared.
    fn rig_changes_with_target_shift(from: usize, shift: [f64; 4], persistent: bool) -> Vec<RigChange> {
        use crate::sim::point::Scenario;
        let scn = Scenario::paper();
        let cfg = ControlConfig {
            max_step_mm: 60.0,
            ..ControlConfig::default()
        };
        let per_station = cfg.frames_per_step as u64;
        let mut ctl = paper_controller(&scn, cfg);
        let mut robot = scn.start_robot_mm;
        for frame in 0..20 * per_station {
            let station = (frame / per_station) as usize;
            let mut target = scn
                .rig
                .project(&scn.target_rig_mm())
                .expect("target in view")
                .as_array();
            if station == from || (persistent && station > from) {
                target = std::array::from_fn(|k| target[k] + shift[k]);
            }
            let obs = MarkerPixels {
                target: crate::model::StereoPixels::from_array(target),
                end_effector: scn
                    .rig
                    .project(&scn.rig_from_robot_point(&robot))
                    .expect("mark in view"),
            };
            let decision = ctl.on_frame(frame, &obs, robot);
            if decision.arrived {
                break;
            }
            if let Some(u) = decision.command_robot_mm {
                robot += u;
            }
        }
        ctl.rig_changes().to_vec()
    }

    #[test]
    fn one_station_with_its_target_off_is_no_rig_change_before_or_at_the_suspect() {
        // The station moved may come before the calibration has the stations of a test
        // (it is then the one before the suspect), be tested itself, or come later; the
        // target moved in either image, along u or v, by 1 or 3 px.
        let shifts = [
            [1.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 3.0, 0.0, 0.0],
            [-3.0, 0.0, -3.0, 0.0],
        ];
        for from in 3..10 {
            for shift in shifts {
                let alone = rig_changes_with_target_shift(from, shift, false);
                assert!(alone.is_empty(), "station {from} alone, shift {shift:?}: {alone:?}");
                // The same shift kept from there on is a moved rig, declared once (from
                // station 5: a station sooner is inside the first fit that is tested).
                if from >= 5 {
                    let moved = rig_changes_with_target_shift(from, shift, true);
                    assert_eq!(moved.len(), 1, "station {from} on, shift {shift:?}: {moved:?}");
                }
            }
        }
    }

    #[test]
    fn clamp_keeps_direction_and_bounds_length() {
        let u = clamp_step(&Vector3::new(300.0, -400.0, 0.0), 100.0);
        assert!((u.norm() - 100.0).abs() < 1e-9);
        assert!((u.x / u.y + 0.75).abs() < 1e-12);
        assert_eq!(
            clamp_step(&Vector3::new(1.0, 2.0, 2.0), 100.0),
            Vector3::new(1.0, 2.0, 2.0)
        );
        assert_eq!(clamp_step(&Vector3::new(f64::NAN, 0.0, 0.0), 100.0), Vector3::zeros());
    }

    #[test]
    fn corrected_l_star_drives_depth_towards_the_target() {
        // A target 200 mm deeper than Q: dZ > 0, so dx' < 0 and Q must move to +Z.
        let cfg = ControlConfig::default();
        let dz = 200.0;
        let (zp, d_ku) = (1500.0, 150_000.0);
        let dx = -d_ku * dz / (zp * (zp - dz));
        let u = ibvs_u2(&cfg, &Vector3::new(0.0, 0.0, dx));
        assert!(u.z > 0.0);
        let lit = ibvs_u2(
            &ControlConfig {
                ibvs: IbvsVariant::Literal,
                ..cfg.clone()
            },
            &Vector3::new(0.0, 0.0, dx),
        );
        assert!(
            lit.z > 0.0 && lit.z < 0.1 * dz,
            "literal depth gain is small: {}",
            lit.z
        );
        // With +k2 as printed, the nominal law would move the wrong way.
        let printed = 1.0 / (d_ku / (zp * zp)) * dx;
        assert!(printed < 0.0);
    }

    #[test]
    fn mixed_law_selects_per_axis() {
        let u = mixed_u(
            [true, false, true],
            &Vector3::new(1.0, 2.0, 3.0),
            &Vector3::new(10.0, 20.0, 30.0),
        );
        assert_eq!(u, Vector3::new(1.0, 20.0, 3.0));
    }

    /// splitmix64: a small seeded generator for the property test.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn chance(&mut self, p: f64) -> bool {
            self.range(0.0, 1.0) < p
        }
        /// A number, sometimes NaN or infinite.
        fn hostile(&mut self, lo: f64, hi: f64) -> f64 {
            match self.next() % 40 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                3 => 1e300,
                _ => self.range(lo, hi),
            }
        }
    }

    /// A rotation that loads (orthonormal and of determinant 1 to 1e-3), not orthonormalised.
    fn rotation_within_tolerance(rng: &mut Rng) -> Matrix3<f64> {
        loop {
            let axis = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            let Some(axis) = nalgebra::Unit::try_new(axis, 1e-3) else {
                continue;
            };
            let r = nalgebra::Rotation3::from_axis_angle(&axis, rng.range(-3.2, 3.2)).into_inner()
                + Matrix3::from_fn(|_, _| rng.range(-4e-4, 4e-4));
            let meta = crate::recording::RecordingMeta {
                rig_from_robot: Some(r),
                ..crate::recording::RecordingMeta::new(640, 480)
            };
            if meta.validate(std::path::Path::new("r")).is_ok() {
                return r;
            }
        }
    }

    fn random_config(rng: &mut Rng) -> ControlConfig {
        let mut gain = |lo: f64, hi: f64| -> [f64; 3] { std::array::from_fn(|_| rng.range(lo, hi)) };
        let (kp1, kp2, k_prime_p2) = (gain(0.01, 1.99), gain(0.01, 1.99), gain(0.0, 20.0));
        let r_star_rig_mm = gain(-200.0, 200.0);
        ControlConfig {
            kp1,
            kp2,
            k_prime_p2,
            r_star_rig_mm,
            ibvs: if rng.chance(0.5) {
                IbvsVariant::Nominal
            } else {
                IbvsVariant::Literal
            },
            max_step_mm: rng.range(0.5, 200.0),
            ibvs_excitation_mm: if rng.chance(0.5) { rng.range(0.0, 300.0) } else { 0.0 },
            frames_per_step: 1 + (rng.next() % 3) as usize,
            arrival_tolerance_mm: rng.range(0.01, 5.0),
            arrival_tolerance_px: rng.range(0.01, 3.0),
            ..ControlConfig::default()
        }
    }

    /// Item 8 of the hardening issue: for random rotations within the load tolerance,
    /// random valid gains and random measurements (physically consistent ones, so that
    /// the calibration and the position-based law are reached, with NaN, infinities and
    /// huge values thrown in), every command is finite and no longer than the clamp, in
    /// the robot frame — or there is no command.
    #[test]
    fn no_command_exceeds_the_clamp_for_any_loadable_rotation_gains_or_measurements() {
        use crate::model::{MarkerPixels, PixelUv, StereoPixels};
        use crate::sim::point::Scenario;
        let mut rng = Rng(0x5EED_CAFE);
        let (mut commands, mut pbvs) = (0usize, 0usize);
        for case in 0..60 {
            let rig_from_robot = rotation_within_tolerance(&mut rng);
            let cfg = random_config(&mut rng);
            let app = crate::config::AppConfig {
                control: cfg.clone(),
                ..Default::default()
            };
            assert!(app.validate().is_ok(), "case {case}: {:?}", app.validate());
            let kind = match rng.next() % 3 {
                0 => ControllerKind::Ibvs,
                _ => ControllerKind::Mixed,
            };
            let max = cfg.max_step_mm;
            // The scene moves the robot with the rotation the controller is given.
            let scn = Scenario {
                rig_from_robot,
                ..Scenario::paper()
            };
            let mut ctl = MixedController::new(
                kind,
                cfg,
                CalibrationConfig::default(),
                Some(rig_from_robot),
                (640, 480),
            );
            let mut robot = scn.start_robot_mm;
            let consistent = rng.chance(0.7);
            for frame in 0..120u64 {
                let projected = |p: &Vector3<f64>| scn.rig.project(p);
                let obs = match (
                    consistent,
                    projected(&scn.target_rig_mm()),
                    projected(&scn.rig_from_robot_point(&robot)),
                ) {
                    (true, Some(target), Some(end_effector)) if !rng.chance(0.05) => {
                        MarkerPixels { target, end_effector }
                    }
                    _ => {
                        let mut px = || PixelUv::new(rng.hostile(-100.0, 800.0), rng.hostile(-100.0, 600.0));
                        let target = StereoPixels {
                            left: px(),
                            right: px(),
                        };
                        let end_effector = StereoPixels {
                            left: px(),
                            right: px(),
                        };
                        MarkerPixels { target, end_effector }
                    }
                };
                let reading = if rng.chance(0.03) {
                    Vector3::new(rng.hostile(-1e3, 1e3), rng.hostile(-1e3, 1e3), f64::NAN)
                } else {
                    robot
                };
                let d = ctl.on_frame(frame, &obs, reading);
                if let Some(c) = d.command_robot_mm {
                    assert!(c.iter().all(|x| x.is_finite()), "case {case} frame {frame}: {c}");
                    assert!(
                        c.norm() <= max,
                        "case {case} frame {frame}: |{c}| = {} > {max}",
                        c.norm()
                    );
                    commands += 1;
                    pbvs += usize::from(d.mode == Mode::Pbvs);
                    robot += c;
                }
            }
        }
        // The test reaches both laws: many commands, some of them position-based.
        assert!(
            commands > 300 && pbvs > 10,
            "{commands} commands, {pbvs} position-based"
        );
    }
}
