//! Late robot readings: how many frames the robot's readings lag the images they come
//! with, found from the moves seen so far, and the image each reading belongs to.

use std::collections::VecDeque;

use nalgebra::Vector3;

use crate::calibration::OnlineCalibrator;
use crate::model::MarkerPixels;

/// The largest lag the estimate considers, frames (120 ms at 25 Hz: a robot controller's
/// reading arrives a frame or two after the image it is paired with).
pub const MAX_FOUND_LAG_FRAMES: usize = 3;

/// How late the robot's readings are, in frames, and the recent frames to pair them with.
///
/// Given (`[recording] robot_lag_s`), the lag is used as it is. Otherwise each move votes
/// for one lag, and the lag in use is the one with the most votes (the smaller on a tie;
/// 0 before any vote). A move's vote is taken at the frame `k` whose reading is the first
/// to change after two frames that held it (its *onset*): it is `k − j`, `j` the first
/// of the frames `k − 3 ..= k` on which the end-effector's image moved from the frame
/// before (the image's onset). Why this finds the lag to the frame:
///
/// - The reading's onset is exact: a held reading repeats to within the station
///   tolerance (0.05 mm), and the first frame of a move changes it by the move's first
///   part (the whole move when stop-and-go, a quarter with three frames in transit).
/// - The image's onset is the same move seen in the images: with the reading `L` frames
///   late, the image of frame `k − L` is the first filmed off the station. "Moved" is the
///   stillness test of the stations ([`OnlineCalibrator::moved_between`]): a χ²₄ false
///   alarm of 1e-12 on the four coordinates against the measured noise (floored at
///   0.05 px), so the still frames before the onset do not move by noise, and a move the
///   images see (≈ 0.55 px at the noise floor; a 10 mm step at the paper's 1 m and 800 px
///   focal length is 8 px) moves on its first frame.
/// - A move too small for the images to see (the last millimetre of an approach) gives
///   no vote rather than a wrong one; one that only shows after its first frame (a
///   quarter of a barely visible step) votes one frame short: the majority over the
///   moves, most of them large, is the lag.
///
/// Votes need the noise measured (one station of ten frames, the stillness test's own
/// condition) and five consecutive frames with both marks.
#[derive(Debug, Clone)]
pub struct ReadingLag {
    given: Option<usize>,
    votes: [usize; MAX_FOUND_LAG_FRAMES + 1],
    /// The latest frames with both marks: number, marks, reading; oldest first.
    recent: VecDeque<(u64, MarkerPixels, Vector3<f64>)>,
    /// The station tolerance, mm: what a held reading repeats within.
    tolerance_mm: f64,
}

impl ReadingLag {
    /// The lag `given` in frames (`None`: found from the moves), readings held within
    /// `tolerance_mm`.
    pub fn new(given: Option<usize>, tolerance_mm: f64) -> Self {
        Self {
            given,
            votes: [0; MAX_FOUND_LAG_FRAMES + 1],
            recent: VecDeque::new(),
            tolerance_mm,
        }
    }

    /// Gives the lag, frames: it is then used as it is, not found.
    pub fn set_given(&mut self, frames: usize) {
        self.given = Some(frames);
    }

    /// The lag in use, frames.
    pub fn frames(&self) -> usize {
        if let Some(l) = self.given {
            return l;
        }
        // The most votes; the first (smallest) of equals.
        (0..self.votes.len()).fold(0, |best, l| if self.votes[l] > self.votes[best] { l } else { best })
    }

    /// Whether the lag was given rather than found.
    pub fn given(&self) -> bool {
        self.given.is_some()
    }

    /// The votes so far, per lag 0 ..= [`MAX_FOUND_LAG_FRAMES`].
    pub fn votes(&self) -> [usize; MAX_FOUND_LAG_FRAMES + 1] {
        self.votes
    }

    /// Frame `frame` with both marks `obs` and the reading `robot_mm`: kept, and when its
    /// reading is a move's onset, the move's vote (see [`ReadingLag`]) with the stillness
    /// test of `calibrator`.
    pub fn observe(&mut self, frame: u64, obs: &MarkerPixels, robot_mm: Vector3<f64>, calibrator: &OnlineCalibrator) {
        if self.recent.back().is_some_and(|(f, _, _)| *f >= frame) {
            self.recent.clear();
        }
        self.recent.push_back((frame, *obs, robot_mm));
        // The frames a vote looks at, and those a given lag reaches back to.
        let keep = self.given.unwrap_or(0).max(MAX_FOUND_LAG_FRAMES) + 2;
        while self.recent.len() > keep {
            self.recent.pop_front();
        }
        if self.given.is_none()
            && let Some(lag) = self.vote(calibrator)
        {
            self.votes[lag] += 1;
        }
    }

    /// The vote of the newest frame, if its reading is an onset.
    fn vote(&self, calibrator: &OnlineCalibrator) -> Option<usize> {
        let n = MAX_FOUND_LAG_FRAMES + 2;
        // The last n frames, oldest first (index 0 ..= k).
        let first = self.recent.len().checked_sub(n)?;
        let at = |i: usize| &self.recent[first + i];
        let k = n - 1;
        let changed = |i: usize| (at(i).2 - at(i - 1).2).norm() > self.tolerance_mm;
        if !changed(k) || changed(k - 1) {
            return None;
        }
        if (1..n).any(|i| at(i - 1).0.checked_add(1) != Some(at(i).0)) {
            return None;
        }
        // The image's onset: the first frame of the window that moved from the one before.
        for lag in (0..=MAX_FOUND_LAG_FRAMES).rev() {
            let i = k - lag;
            if calibrator.moved_between(&at(i - 1).1, &at(i).1)? {
                return Some(lag);
            }
        }
        None
    }

    /// The image the reading of frame `frame` belongs to: frame `frame − lag`'s marks,
    /// when that frame is among the recent ones.
    pub fn image_for(&self, frame: u64) -> Option<(u64, MarkerPixels)> {
        let at = frame.checked_sub(self.frames() as u64)?;
        self.recent.iter().find(|(f, _, _)| *f == at).map(|(f, o, _)| (*f, *o))
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Matrix3;

    use super::*;
    use crate::calibration::CalibrationConfig;
    // The marks with the end-effector at left-view u = `u` (1 px per mm of the robot's x
    // here), the target still.
    use crate::calibration::online::tests::obs;

    /// A calibrator whose noise is measured: one station of ten frames, 0.02 px apart.
    fn calibrator() -> OnlineCalibrator {
        let mut cal = OnlineCalibrator::new(CalibrationConfig::default(), Some(Matrix3::identity()), (640, 480));
        for f in 0..10u64 {
            cal.add_frame_at(f, &obs(300.0 + 0.02 * (f % 2) as f64), Vector3::zeros());
        }
        cal
    }

    /// The robot's x on every frame: moves of `step_mm` each held ten frames, with
    /// `transit` frames on the way between two stations.
    fn poses(steps: &[f64], transit: usize) -> Vec<f64> {
        let mut out = vec![0.0; 10];
        let mut x = 0.0;
        for step in steps {
            out.extend((1..=transit).map(|k| x + step * k as f64 / (transit + 1) as f64));
            x += step;
            out.extend([x; 10]);
        }
        out
    }

    /// Before: nothing estimated the lag. Each move votes for the lag of the readings,
    /// 0–3 frames, filmed in transit or stop-and-go; a move too small for the images
    /// (0.1 mm: 0.1 px) does not vote; each reading is paired with the image `lag` frames
    /// earlier.
    #[test]
    fn each_move_votes_for_the_lag_of_its_readings() {
        let cal = calibrator();
        for transit in [0usize, 3] {
            for lag in 0..=MAX_FOUND_LAG_FRAMES {
                let mut found = ReadingLag::new(None, 0.05);
                let x = poses(&[40.0, -25.0, 0.1, 12.0], transit);
                for (f, &p) in x.iter().enumerate() {
                    let reading = Vector3::new(x[f.saturating_sub(lag)], 0.0, 0.0);
                    found.observe(f as u64, &obs(300.0 + p + 0.02 * (f % 2) as f64), reading, &cal);
                }
                let mut votes = [0; MAX_FOUND_LAG_FRAMES + 1];
                votes[lag] = 3;
                assert_eq!(found.votes(), votes, "transit {transit}, lag {lag}");
                assert_eq!(found.frames(), lag);
                let last = x.len() as u64 - 1;
                assert_eq!(found.image_for(last).map(|(f, _)| f), Some(last - lag as u64));
            }
        }
    }

    /// A given lag is used as it is, without votes; before the noise is measured no move
    /// votes.
    #[test]
    fn a_given_lag_is_not_voted_on_and_no_vote_before_the_noise_is_known() {
        let x = poses(&[40.0, 30.0], 3);
        let (measured, unmeasured) = (
            calibrator(),
            OnlineCalibrator::new(CalibrationConfig::default(), Some(Matrix3::identity()), (640, 480)),
        );
        let (mut given, mut found) = (ReadingLag::new(Some(2), 0.05), ReadingLag::new(None, 0.05));
        for (f, &p) in x.iter().enumerate() {
            let reading = Vector3::new(x[f.saturating_sub(1)], 0.0, 0.0);
            given.observe(f as u64, &obs(300.0 + p), reading, &measured);
            found.observe(f as u64, &obs(300.0 + p), reading, &unmeasured);
        }
        assert_eq!((given.frames(), given.votes()), (2, [0; 4]));
        assert!(given.given() && !found.given());
        assert_eq!((found.frames(), found.votes()), (0, [0; 4]));
    }
}
