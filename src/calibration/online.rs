//! The online part of the self-calibration: the stations of a run, kept as the robot
//! reports its positions, and the latest estimate over the window.

use nalgebra::{Matrix3, Vector3};

use super::change::{StationTest, TestGate, test_step};
use super::config::{CalibrationConfig, ParameterPrior};
use super::estimate::calibrate;
use super::exploration::rotation_from_motions;
use super::hand_eye::{HandEyeEstimate, ModelFrame};
use super::stations::{Station, WindowData};
use super::validity::{CalibrationEstimate, Invalidity};
use crate::model::MarkerPixels;

/// The prior of a rotation found from the first motions (when none was stated), per
/// axis, degrees: the closed form reads the moves' directions through a nominal model (the
/// prior's focal length and principal points), a few degrees off a real rig's.
const FOUND_ROTATION_PRIOR_DEG: f64 = 20.0;

/// Keeps the stations of a run and the latest calibration: the online part of the
/// self-calibration.
#[derive(Debug, Clone)]
pub struct OnlineCalibrator {
    cfg: CalibrationConfig,
    /// The rotation the stations are turned with: the stated one, the one found from the
    /// first motions, or (neither yet) the identity.
    rig_from_robot: Matrix3<f64>,
    /// Whether `rig_from_robot` is known (stated, or found from the motions).
    rotation_known: bool,
    /// The goal r*, rig frame, mm: where the rotation's uncertainty is judged.
    goal_rig_mm: Vector3<f64>,
    /// The image size, px (the nominal model of the closed form of the rotation).
    image_size_px: (u32, u32),
    prior: Option<ParameterPrior>,
    stations: Vec<Station>,
    latest: Option<CalibrationEstimate>,
    latest_valid: Option<(CalibrationEstimate, u64)>,
    stations_started: u64,
    /// The frame number of the last frame given ([`Self::add_frame_at`]).
    last_frame: Option<u64>,
    /// The frame that started the newest station, while it is its only frame and may yet
    /// turn out to have been taken in transit.
    newest_first_frame: Option<u64>,
    /// The stations the newest one's arrival drained from the window (put back when it
    /// turns out to have been taken in transit).
    drained: Vec<Station>,
    /// A frame taken in transit whose reading may be the first of a station: it becomes
    /// one when the next frame holds its reading and its marks.
    pending: Option<(u64, MarkerPixels, Vector3<f64>)>,
    /// Frames off the newest station's marks under its held reading, still among
    /// themselves: (the last one's number, the first one's pixels, how many).
    resettling: Option<(u64, MarkerPixels, usize)>,
}

/// Consecutive frames, still among themselves but off their station's end-effector under
/// its held reading, that start a new station there: the marks moved while the robot
/// did not (the rig knocked while the robot held still). More than the 3 frames of lag
/// the lag estimate looks for, so that the frames after a move whose readings are late
/// never make one.
pub const RESETTLE_FRAMES: usize = 4;

/// How a frame given to [`OnlineCalibrator::add_frame_at`] was used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameUse {
    /// The frame started a new station (the robot had moved and is settled there, as far
    /// as this frame can tell).
    pub new_station: bool,
    /// The frame was taken in transit (the end-effector's image moved while the reading
    /// held): not in any station.
    pub moving: bool,
    /// The frame's reading differs from the frame before's, which was itself not held: it
    /// waits, in no station, for the next frame to tell whether it was in transit (that
    /// frame's [`Self::earlier_moving`]) or the first of a station (which then starts with
    /// it).
    pub pending: bool,
    /// The frame before, found by this one to have been taken in transit (its reading was
    /// not held by this frame): its station, if it had started one, is gone.
    pub earlier_moving: Option<u64>,
}

impl FrameUse {
    /// Whether the frame is in no station (in transit, or not yet known).
    pub fn outside_stations(&self) -> bool {
        self.moving || self.pending
    }
}

/// The false-alarm probability of the stillness test of one frame ([`OnlineCalibrator::
/// is_still`]): a χ²₄ beyond ≈ 61 (1e-12), a margin over the rig-change test's 1e-9 for
/// the error of a noise measured from ≥ [`STILL_MIN_DOF`] degrees of freedom (±1/√(2 ·
/// 72) ≈ 8 % in σ; 20 % low would still leave a false alarm below 1e-8 per frame).
const STILL_FALSE_ALARM: f64 = 1e-12;

/// The fewest degrees of freedom of the pooled scatter for the stillness test to be made:
/// those of one station of ten frames (the default `frames_per_step`), 8 · 9. With fewer
/// the pixel noise is not known, and every frame whose reading holds is taken as still
/// (a point simulation with 1 px of noise has no noise floor to go by).
const STILL_MIN_DOF: usize = 72;

/// The floor of the per-coordinate centroid noise the stillness test assumes, px, when
/// the window's scatter is smaller: with the χ²₄ threshold of [`STILL_FALSE_ALARM`] a
/// frame is moving once its end-effector is ≈ 0.55 px (√(61 · 2) · 0.05) from a frame
/// before. A mark that moved by less blurs by less than the centroid's 0.2 px bar of the
/// rendered scenarios (`pal_frames_go_through_the_front_end_with_good_centroids`) would
/// see across a frame's exposure.
const STILL_NOISE_FLOOR_PX: f64 = 0.05;

impl OnlineCalibrator {
    /// A calibrator for a rig whose hand-eye rotation is stated as `rig_from_robot`
    /// (`None`: not known at all; it is then found from the first motions), with images of
    /// `image_size_px` = (width, height) pixels (for the principal-point prior).
    pub fn new(cfg: CalibrationConfig, rig_from_robot: Option<Matrix3<f64>>, image_size_px: (u32, u32)) -> Self {
        let cfg = cfg.resolved_for(image_size_px);
        let prior = ParameterPrior::from_config(&cfg, image_size_px.0, image_size_px.1);
        Self {
            cfg,
            rig_from_robot: rig_from_robot.unwrap_or_else(Matrix3::identity),
            rotation_known: rig_from_robot.is_some(),
            goal_rig_mm: Vector3::zeros(),
            image_size_px,
            prior,
            stations: Vec::new(),
            latest: None,
            latest_valid: None,
            stations_started: 0,
            last_frame: None,
            newest_first_frame: None,
            drained: Vec::new(),
            pending: None,
            resettling: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &CalibrationConfig {
        &self.cfg
    }

    /// Sets the goal r* (rig frame, mm) the rotation's uncertainty is judged on.
    pub fn set_goal(&mut self, goal_rig_mm: Vector3<f64>) {
        self.goal_rig_mm = goal_rig_mm;
    }

    /// The hand-eye rotation stations are turned with now, when it is known (stated, or
    /// found from the motions): the prior of the estimate.
    pub fn prior_rotation(&self) -> Option<Matrix3<f64>> {
        self.rotation_known.then_some(self.rig_from_robot)
    }

    /// Finds the rotation from the window's motions when none is known (see
    /// [`rotation_from_motions`]): turns the stations with it and widens the rotation's
    /// prior. Returns how many independent moves were seen when it cannot yet.
    fn find_rotation(&mut self) -> Result<(), usize> {
        if self.rotation_known {
            return Ok(());
        }
        let prior = ParameterPrior::from_config(&self.cfg, self.image_size_px.0, self.image_size_px.1);
        let (cx, cy, f) = match prior {
            Some(pr) => (pr.mean[0], pr.mean[1], pr.mean[4]),
            None => (
                (self.image_size_px.0 as f64 - 1.0) / 2.0,
                (self.image_size_px.1 as f64 - 1.0) / 2.0,
                self.cfg.focal_length_prior_px,
            ),
        };
        let r = rotation_from_motions(&self.stations, (cx, cy), f)?;
        self.rig_from_robot = r;
        self.rotation_known = true;
        self.cfg.hand_eye_prior_deg = self.cfg.hand_eye_prior_deg.max(FOUND_ROTATION_PRIOR_DEG);
        // A rotation read through a nominal model is a start, never an answer.
        self.cfg.hand_eye = super::config::HandEyeMode::Estimate;
        for s in &mut self.stations {
            *s = s.turned(&r);
        }
        Ok(())
    }

    /// Adds one frame: its marker pixels and the robot's reading. Returns whether the
    /// frame started a new station (the robot had moved). Every frame is taken as settled
    /// (no frame numbers: see [`Self::add_frame_at`] for frames in transit).
    pub fn add_frame(&mut self, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> bool {
        let tolerance = self.cfg.station_tolerance_mm;
        if let Some(last) = self.stations.last_mut()
            && (last.robot_mm - robot_mm).norm() <= tolerance
        {
            last.add(obs);
            return false;
        }
        self.push_station(obs, robot_mm);
        true
    }

    /// Whether two robot readings are the same station's.
    fn same_reading(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() <= self.cfg.station_tolerance_mm
    }

    /// Starts a new station with `obs`, draining the oldest beyond the window (as many
    /// as [`span_keeping_drain`](super::stations::span_keeping_drain) lets go).
    fn push_station(&mut self, obs: &MarkerPixels, robot_mm: Vector3<f64>) {
        self.stations.push(Station::new(robot_mm, &self.rig_from_robot, obs));
        self.stations_started += 1;
        let drain = super::stations::span_keeping_drain(
            &self.stations,
            self.cfg.window_stations.max(3),
            self.cfg.min_depth_span_mm,
        );
        self.drained = self.stations.drain(..drain).collect();
    }

    /// Whether the end-effector of `obs` is where it was on the `n` frames whose mean
    /// pixels are `mean`: |q − mean|² over its four coordinates within the χ²₄ quantile of
    /// [`STILL_FALSE_ALARM`] of the difference's variance σ² (1 + 1/n), σ the window's
    /// pooled scatter of one frame about its station's mean (floored at
    /// [`STILL_NOISE_FLOOR_PX`]). Only the end-effector: it is what moves in transit (the
    /// target moving under a held reading is the rig moving, which the rig-change test
    /// sees).
    fn is_still(&self, mean: &crate::model::StereoPixels, n: usize, obs: &MarkerPixels) -> bool {
        let (sigma, dof) = self.pooled_scatter();
        if dof < STILL_MIN_DOF {
            return true;
        }
        let (q, m) = (obs.end_effector.as_array(), mean.as_array());
        let d2: f64 = q.iter().zip(m.iter()).map(|(a, b)| (a - b).powi(2)).sum();
        let sigma = sigma.max(STILL_NOISE_FLOOR_PX);
        let var = sigma * sigma * (1.0 + 1.0 / n.max(1) as f64);
        d2 <= super::change::chi2_4_quantile_upper(STILL_FALSE_ALARM) * var
    }

    /// Whether the end-effector moved between two frames `a` and `b` beyond the stillness
    /// test's noise bound ([`Self::is_still`] of `b` against the one frame `a`); `None`
    /// while the noise is not measured (fewer than [`STILL_MIN_DOF`] degrees of freedom).
    pub fn moved_between(&self, a: &MarkerPixels, b: &MarkerPixels) -> Option<bool> {
        (self.pooled_scatter().1 >= STILL_MIN_DOF).then(|| !self.is_still(&a.end_effector, 1, b))
    }

    /// Whether the end-effector of `obs` is where the newest station's is (the stillness
    /// test of [`Self::add_frame_at`]); false without a station.
    pub fn still_at_newest(&self, obs: &MarkerPixels) -> bool {
        self.stations
            .last()
            .is_some_and(|s| self.is_still(&s.end_effector(), s.n_frames, obs))
    }

    /// Adds frame number `frame`: its marker pixels and the robot's reading, with the
    /// stations taken from what a recording holds. A station is a run of consecutive
    /// frames whose reading is the same (within `station_tolerance_mm`) and whose
    /// end-effector is still in the images ([`Self::is_still`]). A frame whose reading
    /// differs from the station's starts a new one; when the next frame's reading differs
    /// again, that frame was taken in transit: its station is taken back (and the stations
    /// its arrival drained put back), and the frames after it wait (pending) until one is
    /// held by the next frame, which then starts the station with it. Frames in transit
    /// are in no station. A recording made stop-and-go (each reading held for two frames
    /// or more) gives the stations [`Self::add_frame`] gives.
    pub fn add_frame_at(&mut self, frame: u64, obs: &MarkerPixels, robot_mm: Vector3<f64>) -> FrameUse {
        let follows = self.last_frame.is_some_and(|f| f.checked_add(1) == Some(frame));
        self.last_frame = Some(frame);
        let newest_first = self.newest_first_frame.take();
        let pending = self.pending.take();
        let resettling = self.resettling.take();
        if let Some((p_frame, p_obs, p_robot)) = pending
            && follows
        {
            if self.same_reading(&p_robot, &robot_mm) && self.is_still(&p_obs.end_effector, 1, obs) {
                // The pending frame's reading is held: a station starts with it.
                self.start_held_station(&p_obs, p_robot, obs);
                return FrameUse {
                    new_station: true,
                    ..FrameUse::default()
                };
            }
            // The pending frame was in transit; this one waits in turn.
            self.pending = Some((frame, *obs, robot_mm));
            return FrameUse {
                pending: true,
                earlier_moving: Some(p_frame),
                ..FrameUse::default()
            };
        }
        // A pending frame whose next frame is missing (skipped) was never held: it counts
        // as in transit, as the frame before it was.
        let unheld = pending.map(|(f, _, _)| f);
        if let Some(last) = self.stations.last()
            && self.same_reading(&last.robot_mm, &robot_mm)
        {
            if !self.is_still(&last.end_effector(), last.n_frames, obs) {
                // The reading holds but the end-effector moved: in transit, unless it has
                // settled at its new place (the rig moved while the robot held still).
                let run = match resettling {
                    Some((f, first, n)) if follows && f + 1 == frame && self.is_still(&first.end_effector, 1, obs) => {
                        (frame, first, n + 1)
                    }
                    _ => (frame, *obs, 1),
                };
                if run.2 >= RESETTLE_FRAMES {
                    self.start_held_station(&run.1, robot_mm, obs);
                    return FrameUse {
                        new_station: true,
                        earlier_moving: unheld,
                        ..FrameUse::default()
                    };
                }
                self.resettling = Some(run);
                return FrameUse {
                    moving: true,
                    earlier_moving: unheld,
                    ..FrameUse::default()
                };
            }
            if let Some(last) = self.stations.last_mut() {
                last.add(obs);
            }
            return FrameUse {
                earlier_moving: unheld,
                ..FrameUse::default()
            };
        }
        let newest_was_transit = follows
            && newest_first.is_some_and(|f| f.checked_add(1) == Some(frame))
            && self.stations.last().is_some_and(|s| s.n_frames == 1);
        if newest_was_transit {
            // The frame before started a station this one does not hold: it was in transit.
            self.stations.pop();
            let mut back = std::mem::take(&mut self.drained);
            back.append(&mut self.stations);
            self.stations = back;
            self.stations_started = self.stations_started.saturating_sub(1);
            self.pending = Some((frame, *obs, robot_mm));
            return FrameUse {
                pending: true,
                earlier_moving: newest_first,
                ..FrameUse::default()
            };
        }
        self.push_station(obs, robot_mm);
        self.newest_first_frame = Some(frame);
        FrameUse {
            new_station: true,
            earlier_moving: unheld,
            ..FrameUse::default()
        }
    }

    /// The stations in the window, oldest first.
    pub fn stations(&self) -> &[Station] {
        &self.stations
    }

    /// Re-estimates p over the window; `frame` is the frame number it is made at.
    pub fn update(&mut self, frame: u64) -> &CalibrationEstimate {
        if let Err(moves) = self.find_rotation() {
            let mut est = CalibrationEstimate::invalid(Invalidity::RotationUnknown { moves }, self.stations.len(), 0.0);
            est.hand_eye = HandEyeEstimate::held(ModelFrame {
                rig_from_robot: self.rig_from_robot,
                kv_over_ku: 1.0,
            });
            return self.latest.insert(est);
        }
        let mut est = calibrate(&self.stations, &self.cfg, self.prior.as_ref());
        est.judge_hand_eye(&self.cfg, &self.goal_rig_mm);
        if est.is_valid() {
            self.latest_valid = Some((est.clone(), frame));
        }
        self.latest.insert(est)
    }

    /// The most recent estimate, valid or not.
    pub fn latest(&self) -> Option<&CalibrationEstimate> {
        self.latest.as_ref()
    }

    /// The most recent valid estimate and the frame it was made at.
    pub fn latest_valid(&self) -> Option<(&CalibrationEstimate, u64)> {
        self.latest_valid.as_ref().map(|(e, f)| (e, *f))
    }

    /// How many stations the run has started so far (the newest station's number,
    /// counting from 1; dropped stations count).
    pub fn stations_started(&self) -> u64 {
        self.stations_started
    }

    /// Starts a station at `first` under `robot_mm`, held by the frame `obs` after it:
    /// the stations drained in waiting for it are gone for good.
    fn start_held_station(&mut self, first: &MarkerPixels, robot_mm: Vector3<f64>, obs: &MarkerPixels) {
        self.push_station(first, robot_mm);
        self.drained.clear();
        if let Some(s) = self.stations.last_mut() {
            s.add(obs);
        }
    }

    /// Tests station number `number` (see [`Self::stations_started`]) against the
    /// estimate `est` over the step from the station before it: `None` when either is
    /// no longer in the window or `est` is not valid.
    pub fn test_station(&self, number: u64, est: &CalibrationEstimate, gate: TestGate) -> Option<StationTest> {
        self.test_span(number.checked_sub(1)?, number, est, gate)
    }

    /// Tests the step from station number `from` to station number `to` (see
    /// [`Self::test_station`]) against `est`: `None` when either is no longer in the
    /// window, they are not in order, or `est` is not valid.
    pub fn test_span(&self, from: u64, to: u64, est: &CalibrationEstimate, gate: TestGate) -> Option<StationTest> {
        let index = |number: u64| {
            let back = usize::try_from(self.stations_started.checked_sub(number)?).ok()?;
            self.stations.len().checked_sub(1 + back)
        };
        let (older, newer) = (index(from)?, index(to)?);
        (older < newer).then_some(())?;
        test_step(
            &self.stations[older],
            &self.stations[newer],
            est,
            self.scatter_noise_px(),
            &self.cfg.rig_change,
            gate,
        )
    }

    /// The pixel noise of one frame, px, from the scatter of the frames about their
    /// station's mean, pooled over the window (0 when no station has two frames).
    pub fn scatter_noise_px(&self) -> f64 {
        self.pooled_scatter().0
    }

    /// [`Self::scatter_noise_px`] and its degrees of freedom.
    fn pooled_scatter(&self) -> (f64, usize) {
        let (ss, dof) = self
            .stations
            .iter()
            .map(Station::scatter)
            .fold((0.0, 0usize), |(s, d), (ss, dof)| (s + ss, d + dof));
        (if dof == 0 { 0.0 } else { (ss / dof as f64).sqrt() }, dof)
    }

    /// Forgets the stations before station number `number` and every estimate (the rig
    /// moved before that station): the window goes on with that station and the later
    /// ones, and the rotation is estimated from now on. The `stale` calibration, the rig's
    /// before it moved, gives the prior of p1..p5 and p7 (see [`ParameterPrior`] and
    /// [`carried_prior`]): a window that restarts near the goal spans little depth, and
    /// would leave the scale p6/p7 = 1/Zp to trade off against p5 and p7. Returns how
    /// many stations were dropped.
    pub fn restart_from(&mut self, number: u64, stale: Option<&CalibrationEstimate>) -> usize {
        if let Some(prior) = stale.and_then(carried_prior) {
            self.prior = Some(prior);
        }
        // A rig that moved may have turned: from now on its rotation is estimated with p
        // (as `hand_eye = "estimate"`), the rotation in force the prior's mean.
        self.cfg.hand_eye = super::config::HandEyeMode::Estimate;
        let keep = usize::try_from((self.stations_started + 1).saturating_sub(number)).unwrap_or(usize::MAX);
        let dropped = self.stations.len().saturating_sub(keep);
        self.stations.drain(..dropped);
        self.drained.clear();
        self.latest = None;
        self.latest_valid = None;
        dropped
    }

    /// The prior of p the estimates are made with.
    pub fn prior(&self) -> Option<&ParameterPrior> {
        self.prior.as_ref()
    }

    /// The window's data as the estimators use it.
    pub fn window(&self) -> WindowData {
        WindowData::from_stations(&self.stations)
    }
}

/// How much wider than the stale calibration's predicted standard deviations the prior
/// carried across a change of the rig is: the prediction holds for the noise model of
/// the fit, and model error (segmentation bias, an unmodelled distortion) comes on top.
pub const CARRIED_PRIOR_INFLATION: f64 = 2.0;

/// The prior of p1..p5 and p7 (measured pixels) a valid calibration gives the rig's
/// next one after a change (the cameras and the baseline are as they were): its means,
/// and [`CARRIED_PRIOR_INFLATION`] times its standard deviations; p6 free. `None` when
/// `stale` has no valid p or no finite covariance.
pub fn carried_prior(stale: &CalibrationEstimate) -> Option<ParameterPrior> {
    let p = stale.valid_p().and(stale.reported_p())?;
    let cov = stale.covariance?;
    let kv_over_ku = stale.frame().kv_over_ku;
    let mut prior = ParameterPrior {
        mean: p.0,
        sigma: [0.0; 7],
    };
    for k in [0, 1, 2, 3, 4, 6] {
        // The covariance is in the estimate's frame: its v entries in pixels divided by kv/ku.
        let to_measured = if k == 1 || k == 3 { kv_over_ku } else { 1.0 };
        let sigma = CARRIED_PRIOR_INFLATION * cov[(k, k)].max(0.0).sqrt() * to_measured;
        if !(sigma.is_finite() && sigma > 0.0) {
            return None;
        }
        prior.sigma[k] = sigma;
    }
    prior.mean[5] = 0.0;
    Some(prior)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::model::StereoPixels;

    /// An observation with the end-effector at left-view u = `u` (the right view 50 px to
    /// the left), the target still.
    pub(crate) fn obs(u: f64) -> MarkerPixels {
        MarkerPixels {
            target: StereoPixels::from_array([400.0, 250.0, 340.0, 250.0]),
            end_effector: StereoPixels::from_array([u, 200.0, u - 50.0, 200.0]),
        }
    }

    fn calibrator() -> OnlineCalibrator {
        OnlineCalibrator::new(CalibrationConfig::default(), Some(Matrix3::identity()), (640, 480))
    }

    /// Before: there was no `add_frame_at`; `add_frame` made each frame in transit a
    /// station of one frame (five stations here instead of two).
    #[test]
    fn frames_in_transit_are_in_no_station_and_the_next_frame_says_so() {
        let mut cal = calibrator();
        let x = |mm: f64| Vector3::new(mm, 0.0, 0.0);
        // Station a (frames 0-9), three frames in transit (10-12), station b (13-15); the
        // centroid jitters by 0.01 px on the stations.
        let mut uses = Vec::new();
        for f in 0..10u64 {
            uses.push(cal.add_frame_at(f, &obs(300.0 + 0.01 * (f % 2) as f64), x(0.0)));
        }
        for (f, k) in [(10u64, 1.0), (11, 2.0), (12, 3.0)] {
            uses.push(cal.add_frame_at(f, &obs(300.0 + 10.0 * k), x(10.0 * k)));
        }
        for f in 13..16u64 {
            uses.push(cal.add_frame_at(f, &obs(340.0 + 0.01 * (f % 2) as f64), x(40.0)));
        }
        let new = FrameUse {
            new_station: true,
            ..FrameUse::default()
        };
        let pending = |earlier| FrameUse {
            pending: true,
            earlier_moving: Some(earlier),
            ..FrameUse::default()
        };
        let held = FrameUse::default();
        let mut expected = vec![new];
        expected.extend([held; 9]);
        expected.extend([
            new, // frame 10: as far as it can tell, the first of a station
            pending(10),
            pending(11),
            pending(12), // frame 13: b's first, known at frame 14
            new,
            held,
        ]);
        assert_eq!(uses, expected);
        let n: Vec<usize> = cal.stations().iter().map(|s| s.n_frames).collect();
        assert_eq!(n, [10, 3]);
        assert_eq!(cal.stations_started(), 2);
        assert!((cal.stations()[1].robot_mm - x(40.0)).norm() < 1e-12);
        // The reading holds but the end-effector moved by 2 px (the χ²₄ bound is ≈ 0.55 px
        // at the noise floor, the scatter of station a's ten frames measured): in transit,
        // not added.
        let late = cal.add_frame_at(16, &obs(342.0), x(40.0));
        assert_eq!(
            late,
            FrameUse {
                moving: true,
                ..FrameUse::default()
            }
        );
        assert_eq!(cal.stations()[1].n_frames, 3);
        // Another move, filmed twice; the frame after the second in transit is missing
        // (skipped): that frame, pending, counts as in transit when the next one comes.
        assert!(cal.add_frame_at(17, &obs(350.0), x(50.0)).new_station);
        assert_eq!(cal.add_frame_at(18, &obs(360.0), x(60.0)), pending(17));
        let after_gap = cal.add_frame_at(20, &obs(370.0), x(70.0));
        assert!(
            after_gap.new_station && after_gap.earlier_moving == Some(18),
            "{after_gap:?}"
        );
        assert_eq!(cal.stations().len(), 3);
    }

    /// The marks move under a held reading and stay there (the rig knocked while the robot
    /// holds still): after [`RESETTLE_FRAMES`] frames still among themselves a new station
    /// starts at the new place, with the same reading. Frames that keep moving, or that
    /// settle for fewer frames (a move whose readings are up to 3 frames late), make none.
    /// Before: every later frame was "moving" and the controller, waiting for a settled
    /// station, held for good.
    #[test]
    fn marks_that_move_and_settle_under_a_held_reading_start_a_station() {
        let x = Vector3::new(0.0, 0.0, 0.0);
        let station_a = |cal: &mut OnlineCalibrator| {
            for f in 0..10u64 {
                cal.add_frame_at(f, &obs(300.0 + 0.01 * (f % 2) as f64), x);
            }
        };
        let mut cal = calibrator();
        station_a(&mut cal);
        let uses: Vec<FrameUse> = (10..16u64)
            .map(|f| cal.add_frame_at(f, &obs(308.0 + 0.01 * (f % 2) as f64), x))
            .collect();
        let moving = FrameUse {
            moving: true,
            ..FrameUse::default()
        };
        assert_eq!(uses[..RESETTLE_FRAMES - 1], vec![moving; RESETTLE_FRAMES - 1][..]);
        assert!(uses[RESETTLE_FRAMES - 1].new_station, "{uses:?}");
        assert_eq!(uses[RESETTLE_FRAMES], FrameUse::default());
        assert_eq!(cal.stations().len(), 2);
        assert!((cal.stations()[1].end_effector().as_array()[0] - 308.0).abs() < 0.01);
        assert_eq!(cal.stations()[1].robot_mm, x);
        // Still moving under the held reading (a move in transit, its readings late): no
        // station, however long.
        let mut cal = calibrator();
        station_a(&mut cal);
        for f in 10..20u64 {
            let u = cal.add_frame_at(f, &obs(300.0 + 3.0 * (f - 9) as f64), x);
            assert_eq!(u, moving, "frame {f}");
        }
        // Settled for 3 frames, then the reading follows (3 frames late): the station is
        // the reading's, as before.
        let mut cal = calibrator();
        station_a(&mut cal);
        for f in 10..13u64 {
            assert_eq!(cal.add_frame_at(f, &obs(308.0), x), moving, "frame {f}");
        }
        assert!(
            cal.add_frame_at(13, &obs(308.0), Vector3::new(8.0, 0.0, 0.0))
                .new_station
        );
        assert_eq!(cal.stations().len(), 2);
    }

    /// Before the noise is measured (fewer than ten frames' scatter) a held reading is
    /// still whatever the pixels: a point simulation with 1 px of noise settles.
    #[test]
    fn a_held_reading_is_still_until_the_noise_is_measured() {
        let mut cal = calibrator();
        let r = Vector3::new(1.0, 2.0, 3.0);
        assert!(cal.add_frame_at(0, &obs(300.0), r).new_station);
        assert_eq!(cal.add_frame_at(1, &obs(302.0), r), FrameUse::default());
        assert_eq!(cal.stations()[0].n_frames, 2);
    }

    /// Stations of one frame each are kept when frames between them are missing (skipped):
    /// only a frame followed at once by another reading is in transit.
    #[test]
    fn one_frame_stations_apart_are_stations() {
        let mut cal = calibrator();
        for (k, f) in [0u64, 2, 4, 6].into_iter().enumerate() {
            let u = cal.add_frame_at(
                f,
                &obs(300.0 + 10.0 * k as f64),
                Vector3::new(10.0 * k as f64, 0.0, 0.0),
            );
            assert!(
                u.new_station && !u.outside_stations() && u.earlier_moving.is_none(),
                "{f}: {u:?}"
            );
        }
        assert_eq!(cal.stations().len(), 4);
    }

    /// A stop-and-go run gives `add_frame_at` the stations `add_frame` gives.
    #[test]
    fn stop_and_go_stations_are_those_of_add_frame() {
        let (mut a, mut b) = (calibrator(), calibrator());
        for f in 0..40u64 {
            let station = (f / 4) as f64;
            let o = obs(300.0 + 7.0 * station + 0.02 * (f % 3) as f64);
            let r = Vector3::new(5.0 * station, 0.0, -3.0 * station);
            let u = a.add_frame_at(f, &o, r);
            assert_eq!(u.new_station, b.add_frame(&o, r), "{f}");
            assert!(!u.outside_stations() && u.earlier_moving.is_none(), "{f}");
        }
        assert_eq!(a.stations(), b.stations());
    }
}
