//! The mixed controller of Fig. 4 (eq. 36's switch between the laws of eqs. 31 and 32–35)
//! around the online self-calibration: exploratory moves while the hand-eye rotation is
//! unknown, and the move back when a command carries a mark out of view.

#[allow(clippy::wildcard_imports)]
use super::*;

/// The mixed controller of Fig. 4 with its self-calibration module E and switch W: feed
/// it one frame at a time.
///
/// ```
/// use stereoservo::control::Mode;
/// use stereoservo::model::MarkerPixels;
/// use stereoservo::sim::point::Scenario;
/// use stereoservo::{CalibrationConfig, ControlConfig, ControllerKind, MixedController};
///
/// let scn = Scenario::paper();
/// let mut ctl = MixedController::new(
///     ControllerKind::Mixed,
///     ControlConfig::default(),
///     CalibrationConfig::default(),
///     Some(scn.rig_from_robot),
///     scn.image_size_px,
/// );
/// let robot_mm = scn.start_robot_mm;
/// let obs = MarkerPixels {
///     target: scn.rig.project(&scn.target_rig_mm()).expect("target in view"),
///     end_effector: scn.rig.project(&scn.rig_from_robot_point(&robot_mm)).expect("mark in view"),
/// };
/// // The robot holds still: one command once the station has its frames, image-based
/// // because nothing is calibrated yet, and within the clamp.
/// let commands: Vec<_> = (0..10)
///     .map(|frame| ctl.on_frame(frame, &obs, robot_mm))
///     .filter(|d| d.command_robot_mm.is_some())
///     .collect();
/// assert_eq!(commands.len(), 1);
/// assert_eq!(commands[0].mode, Mode::Ibvs);
/// let step = commands[0].command_robot_mm.expect("a command").norm();
/// assert!(step > 0.0 && step <= ControlConfig::default().max_step_mm);
/// ```
#[derive(Debug, Clone)]
pub struct MixedController {
    cfg: ControlConfig,
    kind: ControllerKind,
    calibrator: OnlineCalibrator,
    commanded_at_station: bool,
    /// Exploratory moves made so far (while the rotation was unknown).
    explored: usize,
    /// The last command (robot frame, mm) while no frame of the station it leads to has
    /// shown both marks: what a move back undoes.
    unseen_move: Option<Vector3<f64>>,
    /// Frames in a row without both marks since that command.
    lost_frames: usize,
    /// Moves back in a row: each halves the next command.
    moves_back: i32,
    commands: usize,
    calibration: Option<CalibrationEstimate>,
    nominal_distortion: LensDistortion,
    /// The frame at which `calibration` was estimated.
    calibration_frame: Option<u64>,
    /// The number of the last station tested for a change of the rig.
    tested_station: u64,
    /// The latest valid estimate, the frame it was made at and the number of the last
    /// station complete (settled, or followed by another) then: new stations are tested
    /// against it (only later ones), even after a later estimate turned invalid.
    reference: Option<(CalibrationEstimate, u64, u64)>,
    rig_changes: Vec<RigChange>,
    /// The number of a station whose step failed the rig-change test, while it waits for
    /// the next station to confirm the change (no PBVS meanwhile).
    suspect_station: Option<u64>,
    /// The frame of the last re-estimate when that frame had just started a station (one
    /// frame long, which the next frame may find in transit).
    updated_at: Option<u64>,
    /// How late the robot's readings are, and the recent images they are paired with.
    lag: ReadingLag,
    /// The last image paired with a reading (given to the calibrator).
    last_paired: Option<u64>,
    /// Whether a frame was found in transit.
    saw_transit: bool,
}

impl MixedController {
    /// A controller of `kind` for a rig whose hand-eye rotation is stated as
    /// `rig_from_robot` (`None`: unknown; the controller then first makes exploratory moves,
    /// [`ControlConfig::exploratory_move_mm`] along each robot axis, and finds it from
    /// them) and whose images are `image_size_px` = (width, height).
    pub fn new(
        kind: ControllerKind,
        cfg: ControlConfig,
        calibration: CalibrationConfig,
        rig_from_robot: Option<Matrix3<f64>>,
        image_size_px: (u32, u32),
    ) -> Self {
        let nominal_distortion = LensDistortion::nominal(
            &calibration.distortion,
            image_size_px,
            calibration.focal_length_prior_px,
        );
        let lag = ReadingLag::new(None, calibration.station_tolerance_mm);
        let mut calibrator = OnlineCalibrator::new(calibration, rig_from_robot, image_size_px);
        calibrator.set_goal(Vector3::from(cfg.r_star_rig_mm));
        Self {
            cfg,
            kind,
            nominal_distortion,
            calibrator,
            commanded_at_station: false,
            explored: 0,
            unseen_move: None,
            lost_frames: 0,
            moves_back: 0,
            commands: 0,
            calibration: None,
            calibration_frame: None,
            tested_station: 0,
            reference: None,
            rig_changes: Vec::new(),
            suspect_station: None,
            updated_at: None,
            lag,
            last_paired: None,
            saw_transit: false,
        }
    }

    /// Gives the lag of the robot's readings, frames (`[recording] robot_lag_s`): it is
    /// then not estimated.
    pub fn set_robot_lag_frames(&mut self, frames: usize) {
        self.lag.set_given(frames);
    }

    /// How late the robot's readings are and how that was found.
    pub fn reading_lag(&self) -> &ReadingLag {
        &self.lag
    }

    /// The lag of the robot's readings to report, frames: when it was given, found other
    /// than 0, or the run had frames in transit (a stop-and-go run whose readings are on
    /// time reports none).
    pub fn robot_lag_frames(&self) -> Option<usize> {
        let l = self.lag.frames();
        (self.lag.given() || l != 0 || self.saw_transit).then_some(l)
    }

    /// The changes of the rig detected so far, in order.
    pub fn rig_changes(&self) -> &[RigChange] {
        &self.rig_changes
    }

    /// Whether the newest station has the frames a command waits for.
    fn station_settled(&self) -> bool {
        self.calibrator
            .stations()
            .last()
            .is_some_and(|s| s.n_frames >= self.cfg.frames_per_step.max(1))
    }

    /// Tests the new stations against the latest valid calibration (the newest station on
    /// its first frame, before any estimate includes it; once settled; and once complete
    /// when a next one starts), and on a change restarts the window at the station the rig
    /// moved before and drops the calibration, so that nothing computed from it drives the
    /// robot again.
    ///
    /// A change is declared only when confirmed: a station whose step fails the test is a
    /// suspect (no PBVS move is made meanwhile), and the change is declared when the steps
    /// from the station before the suspect and from the one before that (where the window
    /// has it) to a later one fail too. A moved rig moves every later station, so it shows
    /// on both sides of the suspect; one station off by itself (a centroid bias, a reading
    /// out of place), the suspect or the one before it, does not, and the run goes on with
    /// its calibration.
    fn detect_rig_change(&mut self, frame: u64, new_station: bool) -> Option<RigChange> {
        if self.kind != ControllerKind::Mixed || !self.calibrator.config().rig_change.enabled {
            return None;
        }
        let (est, est_frame, through) = self.reference.as_ref()?;
        // A calibration from fewer stations than an ordinary test needs is tested only
        // once the window's newest fit, over its stations and the later ones, misfits.
        let misfit = self
            .calibration
            .as_ref()
            .is_some_and(|c| matches!(c.invalidity, Some(Invalidity::ResidualTooLarge { .. })));
        let gate = if misfit { TestGate::Misfit } else { TestGate::Ordinary };
        if est.stations < gate.fewest_stations(&self.calibrator.config().rig_change) {
            return None;
        }
        let newest = self.calibrator.stations_started();
        let settled = self.station_settled();
        // (station number, whether a pass marks it tested).
        let candidates = [
            new_station.then(|| (newest.saturating_sub(1), true)),
            new_station.then_some((newest, false)),
            settled.then_some((newest, true)),
        ];
        // (the suspect, the test over it that confirmed the change)
        let mut found = None;
        for (number, marks) in candidates.into_iter().flatten() {
            if number <= *through || (marks && number <= self.tested_station) {
                continue;
            }
            let Some(suspect) = self.suspect_station else {
                if marks {
                    self.tested_station = number;
                }
                if self
                    .calibrator
                    .test_station(number, est, gate)
                    .is_some_and(|t| t.is_change())
                {
                    self.suspect_station = Some(number);
                    break;
                }
                continue;
            };
            if number <= suspect {
                continue;
            }
            // The step over the suspect, from the station before it, and from the one
            // before that: a station off by itself just before the suspect (the target
            // partly hidden by the mark passing in front of it) fails the first too.
            let before = suspect.saturating_sub(1);
            let span = |from: u64| self.calibrator.test_span(from, number, est, gate);
            let confirmed = |test: &StationTest| {
                test.is_change() && before.checked_sub(1).and_then(span).is_none_or(|t| t.is_change())
            };
            match span(before) {
                Some(test) if confirmed(&test) => {
                    found = Some((suspect, test));
                    break;
                }
                _ if marks => {
                    self.tested_station = number;
                    self.suspect_station = None;
                }
                _ => {}
            }
        }
        let (suspect, test) = found?;
        self.suspect_station = None;
        let change = RigChange {
            frame,
            statistic: test.chi2,
            threshold: test.threshold,
            residual_rms_px: test.residual_rms_px,
            // The rig moved before the suspect: its station and the later ones are the
            // moved rig's.
            stations_dropped: self.calibrator.restart_from(suspect, Some(est)),
            stale_calibration_frame: Some(*est_frame),
        };
        self.tested_station = self.calibrator.stations_started();
        self.reference = None;
        self.calibration = None;
        self.calibration_frame = None;
        self.commanded_at_station = false;
        // The excitation's pattern starts afresh with the new window: its stations then
        // see the same lateral moves whatever came before the change.
        self.commands = 0;
        self.rig_changes.push(change);
        Some(change)
    }

    /// The configuration.
    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }

    /// The self-calibration module.
    pub fn calibrator(&self) -> &OnlineCalibrator {
        &self.calibrator
    }

    /// The current calibration estimate (valid or not), when one was made.
    pub fn calibration(&self) -> Option<&CalibrationEstimate> {
        self.calibration.as_ref()
    }

    /// The lens distortion the centroids are undistorted with before eq. (12) now: that of
    /// the calibration in force when it is valid, else the configured nominal one.
    pub fn distortion_in_force(&self) -> LensDistortion {
        match self.kind {
            ControllerKind::Mixed => self
                .calibration
                .as_ref()
                .and_then(CalibrationEstimate::valid_distortion)
                .unwrap_or(self.nominal_distortion),
            ControllerKind::Ibvs | ControllerKind::PbvsFixed(_) => self.nominal_distortion,
        }
    }

    /// The hand-eye rotation in force: the valid calibration's (estimated or stated),
    /// else the stated one (or the one found from the first motions); `None` while it is
    /// not known at all.
    pub fn rotation_in_force(&self) -> Option<Matrix3<f64>> {
        match (self.kind, self.calibration.as_ref()) {
            (ControllerKind::Mixed, Some(est)) if est.is_valid() => Some(est.frame().rig_from_robot),
            _ => self.calibrator.prior_rotation(),
        }
    }

    /// The calibrator's window in the frame of the calibration in force (its rotation and
    /// kv/ku, when valid), with its centroids undistorted by the distortion in force:
    /// what eq. (30) and the image feature f_pq of eq. (32) are computed from.
    /// A frame in transit, when given, is appended as the window's newest entry (one
    /// frame, the window's mean target): where that frame's r_pq is estimated.
    fn undistorted_window_with(&self, in_transit: Option<(&MarkerPixels, Vector3<f64>)>) -> WindowData {
        let mut raw = self.calibrator.window();
        if let Some((obs, robot_mm)) = in_transit {
            let target = raw.obs.first().map_or(obs.target, |o| o.target);
            raw.obs.push(MarkerPixels {
                target,
                end_effector: obs.end_effector,
            });
            raw.q_rig_mm.push(raw.rig_from_robot * robot_mm);
            raw.robot_mm.push(robot_mm);
            raw.n_frames.push(1);
            if raw.len() == 1 {
                raw.rig_from_robot = self.calibrator.prior_rotation().unwrap_or(raw.rig_from_robot);
                raw.q_rig_mm[0] = raw.rig_from_robot * robot_mm;
            }
        }
        let framed = match (self.kind, self.calibration.as_ref()) {
            (ControllerKind::Mixed, Some(est)) if est.is_valid() => est.frame().window(&raw),
            _ => raw,
        };
        self.distortion_in_force().undistort_window(&framed)
    }

    /// The parameters the position-based law may use now: the fixed ones of
    /// [`ControllerKind::PbvsFixed`], or the current estimate's when valid.
    fn usable_p(&self) -> Option<UsableCalibration> {
        match self.kind {
            ControllerKind::PbvsFixed(p) => Some(UsableCalibration {
                p,
                noise_px: 0.5,
                rel_sigma: 0.0,
                covariance: None,
            }),
            ControllerKind::Ibvs => None,
            ControllerKind::Mixed if self.suspect_station.is_some() => None,
            ControllerKind::Mixed => UsableCalibration::from_estimate(self.calibration.as_ref()?),
        }
    }

    /// One frame with both markers found and a robot reading. Returns the decision.
    ///
    /// The reading is paired with the image it belongs to, [`ReadingLag::frames`] frames
    /// earlier (this frame's with readings on time), before the stations are formed; the
    /// decision's r_pq is this frame's own image's: the newest station's estimate while
    /// the end-effector is still there, else the single-frame estimate from its pixels
    /// (the frame's own reading is yet to come).
    pub fn on_frame(&mut self, frame: u64, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> Decision {
        self.lag.observe(frame, obs, robot_mm, &self.calibrator);
        let d = self.pair_and_decide(frame, obs, robot_mm);
        self.saw_transit |= d.moving || d.earlier_moving.is_some() || d.paired_moving.is_some();
        d
    }

    /// [`Self::on_frame`] once the lag has seen the frame.
    fn pair_and_decide(&mut self, frame: u64, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> Decision {
        if self.lag.frames() == 0 && self.last_paired.is_none_or(|p| p < frame) {
            self.last_paired = Some(frame);
            return self.on_paired(frame, obs, robot_mm);
        }
        // Late readings: this one is the position of an earlier image. An image already
        // paired (the lag found longer than assumed) is not paired again.
        let paired = self
            .lag
            .image_for(frame)
            .filter(|(j, _)| self.last_paired.is_none_or(|p| p < *j));
        let mut decision = match paired {
            Some((j, paired_obs)) => {
                self.last_paired = Some(j);
                let mut d = self.on_paired(j, &paired_obs, robot_mm);
                if j == frame {
                    return d;
                }
                d.paired_moving = d.moving.then_some(j);
                d.moving = false;
                d
            }
            None => self.held_decision(),
        };
        let estimate = self.image_estimate(obs, robot_mm);
        let robot_from_rig = self.rotation_in_force().map(|r| r.transpose());
        decision.r_pq_rig_mm = estimate.map(|e| e.r_pq_rig_mm);
        decision.r_pq_robot_mm = estimate.zip(robot_from_rig).map(|(e, r)| r * e.r_pq_rig_mm);
        decision.r_pq_sigma_mm = estimate.map(|e| e.sigma_rig_mm);
        decision
    }

    /// The decision of a frame whose reading belongs to no image not yet paired: no
    /// command, nothing new in the stations.
    fn held_decision(&self) -> Decision {
        Decision {
            mode: Mode::None,
            t_p: [false; 3],
            r_pq_rig_mm: None,
            r_pq_robot_mm: None,
            r_pq_sigma_mm: None,
            command_rig_mm: None,
            command_robot_mm: None,
            arrived: false,
            calibration_frame: self.usable_p().and(self.calibration_frame),
            rig_change: None,
            moving: false,
            earlier_moving: None,
            paired_moving: None,
        }
    }

    /// r_pq of an image `obs` whose reading is not known yet (`robot_mm` is an earlier
    /// frame's): the newest station's estimate while its end-effector is still there, else
    /// the single-frame estimate from its pixels.
    fn image_estimate(
        &self,
        obs: &MarkerPixels,
        robot_mm: Vector3<f64>,
    ) -> Option<crate::calibration::RelativePosition> {
        let usable = self.usable_p()?;
        let (data, estimator) = if self.calibrator.still_at_newest(obs) {
            (self.undistorted_window_with(None), self.cfg.estimator)
        } else {
            (
                self.undistorted_window_with(Some((obs, robot_mm))),
                RelativePositionEstimator::SingleFrame,
            )
        };
        estimate_relative_position(&data, data.len().checked_sub(1)?, estimator, &usable)
    }

    /// [`Self::on_frame`] with the reading paired with the image it belongs to, frame
    /// `frame`'s.
    fn on_paired(&mut self, frame: u64, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> Decision {
        // A frame in transit is told from a station's first frame by the next frame not
        // holding its reading; with one frame per step every station is one frame long,
        // and every reading is taken as held.
        let used = if self.cfg.frames_per_step > 1 {
            self.calibrator.add_frame_at(frame, obs, robot_mm)
        } else {
            FrameUse {
                new_station: self.calibrator.add_frame(obs, robot_mm),
                ..FrameUse::default()
            }
        };
        let new_station = used.new_station;
        if new_station {
            self.commanded_at_station = false;
        }
        self.lost_frames = 0;
        if self.unseen_move.take().is_some() && new_station {
            // The move led where both marks are seen: commands go full length again.
            self.moves_back = 0;
        }
        let outside = used.outside_stations();
        let rig_change = if outside {
            None
        } else {
            self.detect_rig_change(frame, new_station)
        };
        // Commands only at settled stations, never in transit.
        let command_now = !outside && self.station_settled() && !self.commanded_at_station;
        // Re-estimate before a command, and when a station is complete (the robot moved)
        // so that r_pq is known even when the robot never holds still long enough for a
        // command; and when the estimate in force counted a frame now found in transit
        // as a station. Once per frame at most.
        let counted_transit = used.earlier_moving.is_some() && used.earlier_moving == self.updated_at;
        let refresh = command_now || (new_station && self.calibrator.stations().len() > 3) || counted_transit;
        if refresh && self.kind == ControllerKind::Mixed {
            let newest = self.calibrator.stations_started();
            let through = if self.station_settled() {
                newest
            } else {
                newest.saturating_sub(1)
            };
            let est = self.calibrator.update(frame).clone();
            self.updated_at = new_station.then_some(frame);
            // An estimate too uncertain by its predicted uncertainty alone, after a valid
            // one whose stations the new ones fitted (the rig-change test, no suspect),
            // leaves that one in force: it is as valid as it was, and the bound crossed by
            // a hair near the goal (σ of r* through kv/ku at 0.51–0.62 mm against 0.5 on
            // PAL frames) would send the robot back to image-based control and its
            // excitation, 40 mm away.
            let holds = !est.is_valid()
                && est
                    .invalidity
                    .as_ref()
                    .is_some_and(crate::calibration::Invalidity::is_uncertainty)
                && self.suspect_station.is_none()
                && self.calibration.as_ref().is_some_and(CalibrationEstimate::is_valid);
            if !holds {
                self.calibration_frame = est.is_valid().then_some(frame);
                if est.is_valid() {
                    self.reference = Some((est.clone(), frame, through));
                }
                self.calibration = Some(est);
            }
        }
        let data = self.undistorted_window_with(outside.then_some((obs, robot_mm)));
        let current = data.len().saturating_sub(1);
        let usable = self.usable_p();
        let estimate = usable
            .as_ref()
            .and_then(|u| estimate_relative_position(&data, current, self.cfg.estimator, u));
        let robot_from_rig = self.rotation_in_force().map(|r| r.transpose());
        let mut decision = Decision {
            mode: Mode::None,
            t_p: [false; 3],
            r_pq_rig_mm: estimate.map(|e| e.r_pq_rig_mm),
            r_pq_robot_mm: estimate.zip(robot_from_rig).map(|(e, r)| r * e.r_pq_rig_mm),
            r_pq_sigma_mm: estimate.map(|e| e.sigma_rig_mm),
            command_rig_mm: None,
            command_robot_mm: None,
            arrived: false,
            calibration_frame: usable.and(self.calibration_frame),
            rig_change,
            moving: used.moving,
            earlier_moving: used.earlier_moving,
            paired_moving: None,
        };
        if !command_now {
            return decision;
        }
        self.commanded_at_station = true;
        match robot_from_rig {
            Some(r) => self.decide(&data, current, usable.map(|u| u.p), estimate, &r, &mut decision),
            None => self.explore(&mut decision),
        }
        decision
    }

    /// A frame on which the marks were not both found, with a robot reading: after the
    /// robot has held still for [`ControlConfig::frames_per_step`] such frames since a
    /// command whose station never showed both marks, the command that moves back by that
    /// move (already clamped, as every command), once; the next command is then halved.
    /// `None` otherwise (hold).
    pub fn on_lost(&mut self) -> Option<Vector3<f64>> {
        let last = self.unseen_move?;
        self.lost_frames += 1;
        if self.lost_frames < self.cfg.frames_per_step.max(1) {
            return None;
        }
        self.unseen_move = None;
        self.lost_frames = 0;
        self.moves_back += 1;
        self.commanded_at_station = false;
        self.commands += 1;
        Some(-last)
    }

    /// An exploratory move while the hand-eye rotation is not known at all: the next of
    /// ±[`ControlConfig::exploratory_move_mm`] along the robot's x, y and z axes in turn,
    /// clamped as every command; image-based (it uses no calibration).
    fn explore(&mut self, decision: &mut Decision) {
        let axis = self.explored % 3;
        // Out along each axis, then back along each in the next round.
        let sign = if (self.explored / 3).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        };
        let mut u_robot = Vector3::zeros();
        u_robot[axis] = sign * self.cfg.exploratory_move_mm;
        let Some((_, u_robot)) = clamp_in_robot_frame(&u_robot, &Matrix3::identity(), self.cfg.max_step_mm) else {
            return;
        };
        decision.mode = Mode::Ibvs;
        decision.command_robot_mm = Some(u_robot);
        self.unseen_move = Some(u_robot);
        self.explored += 1;
        self.commands += 1;
    }

    fn decide(
        &mut self,
        data: &WindowData,
        current: usize,
        p: Option<ParamVector>,
        estimate: Option<crate::calibration::RelativePosition>,
        robot_from_rig: &Matrix3<f64>,
        decision: &mut Decision,
    ) {
        let r_star = Vector3::from(self.cfg.r_star_rig_mm);
        let obs = &data.obs[current];
        // The switch T_p: an axis is position-based when the calibration is usable and the
        // predicted uncertainty of that component is small enough.
        let t_p = match (&estimate, self.kind) {
            (Some(e), _) => {
                let err = e.r_pq_rig_mm - r_star;
                std::array::from_fn(|k| {
                    let s = e.sigma_rig_mm[k];
                    s <= self.cfg.pbvs_axis_max_sigma_mm || s <= self.cfg.pbvs_axis_max_rel_sigma * err[k].abs()
                })
            }
            (None, _) => [false; 3],
        };
        let t_p = if matches!(self.kind, ControllerKind::PbvsFixed(_)) {
            [estimate.is_some(); 3]
        } else {
            t_p
        };
        let u1 = estimate
            .map(|e| pbvs_u1(&self.cfg.kp1, &e.r_pq_rig_mm, &r_star))
            .unwrap_or_default();
        let f_err = obs.f_pq() - f_star_px(&self.cfg, p.as_ref(), obs);
        let u2 = ibvs_u2(&self.cfg, &f_err);
        let all_pbvs = t_p.iter().all(|&t| t);
        let arrived = if all_pbvs {
            estimate.is_some_and(|e| (e.r_pq_rig_mm - r_star).norm() <= self.cfg.arrival_tolerance_mm)
        } else {
            f_err.norm() <= self.cfg.arrival_tolerance_px
        };
        decision.t_p = t_p;
        if arrived {
            decision.arrived = true;
            return;
        }
        let mut u = mixed_u(t_p, &u1, &u2);
        if self.kind == ControllerKind::Mixed && estimate.is_none() && self.cfg.ibvs_excitation_mm > 0.0 {
            // Perpendicular to the command, in the plane that contains the rig's Y axis. While
            // the hand-eye rotation or kv/ku is estimated, every other pair of steps goes the
            // other way perpendicular to the command (vertical on an approach in depth): the
            // rotation about the rig's X axis trades with the principal points' v entries
            // as the one about Y with the u entries, kv/ku with the rotation about X, and
            // only lateral motion on both axes tells them apart (`calibration::hand_eye`).
            let dir = u.try_normalize(1e-9).unwrap_or_else(Vector3::z);
            let horizontal = dir.cross(&Vector3::y()).try_normalize(1e-6).unwrap_or_else(Vector3::x);
            let cal = self.calibrator.config();
            let estimating =
                cal.hand_eye == crate::calibration::HandEyeMode::Estimate || cal.estimate_kv_over_ku.is_estimated();
            let side = if estimating && (self.commands / 2) % 2 == 1 {
                dir.cross(&horizontal).try_normalize(1e-6).unwrap_or_else(Vector3::y)
            } else {
                horizontal
            };
            let sign = if self.commands.is_multiple_of(2) { 1.0 } else { -1.0 };
            u += side * (sign * self.cfg.ibvs_excitation_mm);
        }
        // Halved after each move back in a row (the last one carried a mark out of view).
        u *= 0.5f64.powi(self.moves_back.min(16));
        // Clamped last, in the frame the robot moves in, after every transform.
        let Some((u_rig, u_robot)) = clamp_in_robot_frame(&u, robot_from_rig, self.cfg.max_step_mm) else {
            return;
        };
        decision.mode = if all_pbvs { Mode::Pbvs } else { Mode::Ibvs };
        decision.command_rig_mm = Some(u_rig);
        decision.command_robot_mm = Some(u_robot);
        self.unseen_move = Some(u_robot);
        self.commands += 1;
    }
}
