//! The data of the estimate: stations (robot positions held, with their frames
//! averaged), the window of stations reduced to what the estimators need, its steps
//! (eqs. 13 and 15) and its key stations.

use nalgebra::{Matrix3, Vector3};

use crate::model::{MarkerPixels, StereoPixels};

/// One robot position held for one or more frames, with the marker pixels averaged over
/// those frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    /// The end-effector position the robot reported, robot base frame, mm.
    pub robot_mm: Vector3<f64>,
    /// The same position turned into the rig frame, `rig_from_robot * robot_mm`, mm. It
    /// equals the rig-frame position of Q up to a constant offset, which cancels in every
    /// step.
    pub q_rig_mm: Vector3<f64>,
    /// The hand-eye rotation `q_rig_mm` was turned with (the stated one, or the one found
    /// from the first motions when none was stated).
    pub rig_from_robot: Matrix3<f64>,
    /// Sum of the end-effector pixels [u1q, v1q, u2q, v2q] over the frames.
    end_effector_sum: [f64; 4],
    /// Sum of the target pixels [u1p, v1p, u2p, v2p] over the frames.
    target_sum: [f64; 4],
    /// Sum of the squares of the eight pixel coordinates (end-effector, then target) over
    /// the frames: the scatter of the frames about their mean measures the pixel noise.
    square_sum: [f64; 8],
    /// How many frames were averaged.
    pub n_frames: usize,
}

impl Station {
    /// A station from its first frame.
    pub fn new(robot_mm: Vector3<f64>, rig_from_robot: &Matrix3<f64>, obs: &MarkerPixels) -> Self {
        Self {
            robot_mm,
            q_rig_mm: rig_from_robot * robot_mm,
            rig_from_robot: *rig_from_robot,
            end_effector_sum: obs.end_effector.as_array(),
            target_sum: obs.target.as_array(),
            square_sum: squares(obs),
            n_frames: 1,
        }
    }

    /// The sum of squared deviations of the frames' pixel coordinates from their means,
    /// px², over the eight coordinates, and its degrees of freedom (8 (n − 1)).
    pub fn scatter(&self) -> (f64, usize) {
        let n = self.n_frames as f64;
        let sums = self.end_effector_sum.iter().chain(self.target_sum.iter());
        let ss: f64 = sums
            .zip(self.square_sum.iter())
            .map(|(s, sq)| (sq - s * s / n).max(0.0))
            .sum();
        (ss, 8 * self.n_frames.saturating_sub(1))
    }

    /// The station with its position turned into the rig frame by `rig_from_robot`
    /// instead.
    pub fn turned(&self, rig_from_robot: &Matrix3<f64>) -> Self {
        Self {
            q_rig_mm: rig_from_robot * self.robot_mm,
            rig_from_robot: *rig_from_robot,
            ..self.clone()
        }
    }

    /// Adds one more frame seen at this station.
    pub fn add(&mut self, obs: &MarkerPixels) {
        let (q, p) = (obs.end_effector.as_array(), obs.target.as_array());
        for k in 0..4 {
            self.end_effector_sum[k] += q[k];
            self.target_sum[k] += p[k];
        }
        for (acc, x) in self.square_sum.iter_mut().zip(squares(obs)) {
            *acc += x;
        }
        self.n_frames += 1;
    }

    /// The mean end-effector pixels at this station.
    pub fn end_effector(&self) -> StereoPixels {
        StereoPixels::from_array(self.end_effector_sum.map(|x| x / self.n_frames as f64))
    }

    /// The mean target pixels at this station.
    pub fn target(&self) -> StereoPixels {
        StereoPixels::from_array(self.target_sum.map(|x| x / self.n_frames as f64))
    }

    /// The mean observation at this station.
    pub fn observation(&self) -> MarkerPixels {
        MarkerPixels {
            target: self.target(),
            end_effector: self.end_effector(),
        }
    }
}

/// The squares of an observation's eight pixel coordinates (end-effector, then target).
fn squares(obs: &MarkerPixels) -> [f64; 8] {
    let (q, p) = (obs.end_effector.as_array(), obs.target.as_array());
    [q[0], q[1], q[2], q[3], p[0], p[1], p[2], p[3]].map(|x| x * x)
}

/// How far a station's mean target pixel may lie from the stations' median, in standard
/// deviations of that mean, before its frames are left out of the target's average (see
/// [`mean_target`]).
const TARGET_OUTLIER_SIGMAS: f64 = 5.0;

/// Floor of that standard deviation, px: a station's frames agree to a few thousandths
/// of a pixel on a still, clear rendered target, while its mean may differ from the
/// others' by the centroid's few hundredths (the rendered and JPEG centroids' 0.02–0.07
/// px), so a station is left out only beyond a quarter of a pixel.
const TARGET_SIGMA_FLOOR_PX: f64 = 0.05;

/// The target pixels averaged over the frames of `stations`: the target is still (eq.
/// 14), so every frame measures it. A station whose mean target lies further than
/// [`TARGET_OUTLIER_SIGMAS`] standard deviations of its own mean (the frames' scatter about
/// their stations' means, pooled over the window, over √frames; floored at
/// [`TARGET_SIGMA_FLOOR_PX`]) from the stations' median in any coordinate is left out
/// (with three stations or more, and frames enough to measure the scatter): a target
/// seen partly hidden — the mark passing in front of the ball moved its centroid by a
/// pixel at one station of a rendered approach, and those ten frames moved the window's
/// average by 0.07 px of disparity, over 1 mm of depth at 1.5 m.
pub fn mean_target(stations: &[Station]) -> StereoPixels {
    let (mut ss, mut dof) = (0.0, 0usize);
    for s in stations {
        let n = s.n_frames as f64;
        for k in 0..4 {
            ss += (s.square_sum[4 + k] - s.target_sum[k] * s.target_sum[k] / n).max(0.0);
        }
        dof += 4 * s.n_frames.saturating_sub(1);
    }
    let mut kept = vec![true; stations.len()];
    if stations.len() >= 3 && dof > 0 {
        let frame_var = ss / dof as f64;
        let means: Vec<[f64; 4]> = stations.iter().map(|s| s.target().as_array()).collect();
        let centre: [f64; 4] = std::array::from_fn(|k| {
            let coordinate: Vec<f64> = means.iter().map(|m| m[k]).collect();
            crate::stats::median(&coordinate)
        });
        for ((keep, m), s) in kept.iter_mut().zip(&means).zip(stations) {
            let sigma = (frame_var / s.n_frames as f64).sqrt().max(TARGET_SIGMA_FLOOR_PX);
            *keep = (0..4).all(|k| (m[k] - centre[k]).abs() <= TARGET_OUTLIER_SIGMAS * sigma);
        }
    }
    let mut sum = [0.0; 4];
    let mut n = 0usize;
    for (s, _) in stations.iter().zip(&kept).filter(|(_, k)| **k) {
        for (acc, x) in sum.iter_mut().zip(s.target_sum) {
            *acc += x;
        }
        n += s.n_frames;
    }
    StereoPixels::from_array(sum.map(|x| x / n.max(1) as f64))
}

/// The stations of a window, reduced to what the estimate needs: mean pixels (with the
/// target averaged over the window), the rig-frame position of Q up to a constant, and a
/// weight (the number of frames averaged).
///
/// The window is expressed in a [`ModelFrame`](super::ModelFrame): its `q_rig_mm` are the
/// robot readings turned by `rig_from_robot`, and its v pixel coordinates are divided by
/// `kv_over_ku` (square pixels: eq. 12's one focal length then holds for u and v). A window
/// made from stations has the stations' rotation and the pixels as measured (kv/ku = 1).
#[derive(Debug, Clone)]
pub struct WindowData {
    /// Mean observation per station, the target averaged over the whole window.
    pub obs: Vec<MarkerPixels>,
    /// `rig_from_robot * robot_mm` per station, mm.
    pub q_rig_mm: Vec<Vector3<f64>>,
    /// The robot's reported end-effector position per station, robot base frame, mm.
    pub robot_mm: Vec<Vector3<f64>>,
    /// Frames averaged per station.
    pub n_frames: Vec<usize>,
    /// The hand-eye rotation `q_rig_mm` is turned with.
    pub rig_from_robot: Matrix3<f64>,
    /// What the v coordinates of `obs` are divided by (1: as measured).
    pub kv_over_ku: f64,
}

impl WindowData {
    /// Reduces `stations` to the window's data.
    pub fn from_stations(stations: &[Station]) -> Self {
        let target = mean_target(stations);
        Self {
            obs: stations
                .iter()
                .map(|s| MarkerPixels {
                    target,
                    end_effector: s.end_effector(),
                })
                .collect(),
            q_rig_mm: stations.iter().map(|s| s.q_rig_mm).collect(),
            robot_mm: stations.iter().map(|s| s.robot_mm).collect(),
            n_frames: stations.iter().map(|s| s.n_frames).collect(),
            rig_from_robot: stations.first().map_or_else(Matrix3::identity, |s| s.rig_from_robot),
            kv_over_ku: 1.0,
        }
    }

    /// Number of stations.
    pub fn len(&self) -> usize {
        self.obs.len()
    }

    /// Whether there are no stations.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Relative disparity dx' at station `j`.
    pub fn dx(&self, j: usize) -> f64 {
        self.obs[j].relative_disparity()
    }

    /// The steps used by the estimate: every consecutive pair, and every station paired
    /// with each of the key stations (wide baselines in depth). Pairs are (earlier, later)
    /// in the sense of eq. (13): (j−1, j).
    pub fn steps(&self, keys: &[usize]) -> Vec<(usize, usize)> {
        let n = self.len();
        let mut steps: Vec<(usize, usize)> = (1..n).map(|j| (j - 1, j)).collect();
        for &k in keys {
            for j in 0..n {
                if j != k && j + 1 != k && k + 1 != j {
                    steps.push((k, j));
                }
            }
        }
        steps
    }

    /// Δr_pq of the step (a → b) = −(Q_b − Q_a), rig frame, mm (eq. 15).
    pub fn delta_r(&self, a: usize, b: usize) -> Vector3<f64> {
        -(self.q_rig_mm[b] - self.q_rig_mm[a])
    }
}

/// How many times [`CalibrationConfig::min_depth_span_mm`](super::CalibrationConfig::min_depth_span_mm)
/// of depth the window keeps while it dwells: p7's predicted σ goes as the inverse of the span, and at the minimum
/// (60 mm) it is at its bound (3 %); at three times it is near 1 %.
pub const KEPT_DEPTH_SPANS: f64 = 3.0;

/// The depth span of the rig-frame positions `q_rig_mm`: the spread of their Z, mm (0
/// for none). What the validity test calls the window's depth (`min_depth_span_mm`).
pub(super) fn depth_span_mm<'a>(q_rig_mm: impl IntoIterator<Item = &'a Vector3<f64>>) -> f64 {
    let (lo, hi) = q_rig_mm
        .into_iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
            (lo.min(q.z), hi.max(q.z))
        });
    if hi >= lo { hi - lo } else { 0.0 }
}

/// [`depth_span_mm`] of the stations' Q.
fn stations_depth_span_mm(stations: &[Station]) -> f64 {
    depth_span_mm(stations.iter().map(|s| &s.q_rig_mm))
}

/// How many of the oldest `stations` to drain for a window of `window` stations: those
/// beyond it, but fewer when draining them would leave less depth than the window has
/// or than [`KEPT_DEPTH_SPANS`] × `min_depth_span_mm` (the smaller): a robot that dwells
/// near its goal (excitation about one depth, a long approach's last steps) would
/// otherwise drain the approach that made p6 and p7 observable, and the calibration
/// would fall invalid at the goal (a 45 mm span, σ(p7) 3.7 %) and stay so. The window
/// then grows, to twice its size at most, and drains again once its newer stations
/// span that depth themselves. Only the oldest are drained: the stations stay
/// consecutive.
pub(super) fn span_keeping_drain(stations: &[Station], window: usize, min_depth_span_mm: f64) -> usize {
    let excess = stations.len().saturating_sub(window);
    if excess == 0 {
        return 0;
    }
    let at_most = stations.len().saturating_sub(2 * window);
    let keep_mm = stations_depth_span_mm(stations).min(KEPT_DEPTH_SPANS * min_depth_span_mm);
    let mut drain = excess;
    while drain > at_most && stations_depth_span_mm(&stations[drain..]) < keep_mm {
        drain -= 1;
    }
    drain
}

/// The three key stations: nearest, farthest, and the one nearest the middle depth.
/// `None` when fewer than three distinct stations exist.
pub fn key_stations(data: &WindowData) -> Option<[usize; 3]> {
    let n = data.len();
    if n < 3 {
        return None;
    }
    let z = |j: usize| data.q_rig_mm[j].z;
    let near = (0..n).min_by(|&a, &b| z(a).total_cmp(&z(b)))?;
    let far = (0..n).max_by(|&a, &b| z(a).total_cmp(&z(b)))?;
    let mid_z = 0.5 * (z(near) + z(far));
    let mid = (0..n)
        .filter(|&j| j != near && j != far)
        .min_by(|&a, &b| (z(a) - mid_z).abs().total_cmp(&(z(b) - mid_z).abs()))?;
    Some([near, mid, far])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window of `window` stations as the online calibrator keeps it, after each of
    /// the stations at `robot_mm` (rig frame = robot frame) arrived.
    fn windows(robot_mm: &[Vector3<f64>], window: usize) -> Vec<Vec<Station>> {
        let obs = MarkerPixels {
            target: StereoPixels::from_array([400.0, 250.0, 340.0, 250.0]),
            end_effector: StereoPixels::from_array([300.0, 200.0, 250.0, 200.0]),
        };
        let mut kept: Vec<Station> = Vec::new();
        robot_mm
            .iter()
            .map(|q| {
                kept.push(Station::new(*q, &Matrix3::identity(), &obs));
                let drain = span_keeping_drain(&kept, window, 60.0);
                kept.drain(..drain);
                kept.clone()
            })
            .collect()
    }

    /// Stations of `frames` frames each at a still target `truth`, every coordinate with
    /// Gaussian noise `noise`, and station `hidden`'s target moved by `shift` in
    /// coordinate `coordinate` (a ball partly hidden by the mark for that station).
    fn target_stations(
        n: usize,
        frames: usize,
        noise: f64,
        hidden: usize,
        coordinate: usize,
        shift: f64,
        seed: u64,
    ) -> Vec<Station> {
        let truth = [400.0, 250.0, 340.0, 252.0];
        let mut rng = crate::sim::rng::SimRng::new(seed);
        (0..n)
            .map(|j| {
                let mut station: Option<Station> = None;
                for _ in 0..frames {
                    let mut t = truth.map(|x| x + rng.gaussian(noise));
                    if j == hidden {
                        t[coordinate] += shift;
                    }
                    let obs = MarkerPixels {
                        target: StereoPixels::from_array(t),
                        end_effector: StereoPixels::from_array([300.0, 200.0, 250.0, 200.0]),
                    };
                    let q = Vector3::new(0.0, 0.0, 1000.0 + 30.0 * j as f64);
                    match &mut station {
                        Some(s) => s.add(&obs),
                        None => station = Some(Station::new(q, &Matrix3::identity(), &obs)),
                    }
                }
                station.expect("frames")
            })
            .collect()
    }

    #[test]
    fn a_station_whose_target_is_partly_hidden_is_left_out_of_its_average() {
        // The rendered `rough-hand-eye`: the mark passed in front of the ball for one
        // station, its centroid 0.9 px off in u1 and 1.0 px in v1 over ten frames; the
        // window's average took 1/14 of it (≈ 0.07 px of disparity, 1 mm of depth).
        // Any station, any coordinate, shifts from 0.3 to 3 px, 6 to 20 stations, at the
        // rendered centroids' noise: the average is the others' to their noise.
        for n in [6, 14, 20] {
            for (hidden, coordinate) in [(0, 0), (n / 2, 1), (n - 1, 2), (1, 3)] {
                for shift in [0.3, -1.0, 3.0] {
                    let st = target_stations(n, 10, 0.02, hidden, coordinate, shift, n as u64);
                    let got = mean_target(&st).as_array()[coordinate];
                    let truth = [400.0, 250.0, 340.0, 252.0][coordinate];
                    // Noise of the others' mean: 0.02 / √(10 (n − 1)) ≤ 0.003 px; 4σ.
                    assert!(
                        (got - truth).abs() <= 0.012,
                        "{n} stations, station {hidden} moved {shift} px in {coordinate}: {got} vs {truth}"
                    );
                }
            }
        }
    }

    #[test]
    fn noisy_targets_keep_every_station() {
        // At 1 px of noise a frame (the point simulator's heaviest), ten frames a station:
        // a station's mean scatters by 0.32 px, and none lies 5σ out, so the average is
        // the plain one (bit for bit) over 200 windows.
        for seed in 0..200 {
            let st = target_stations(8, 10, 1.0, 0, 0, 0.0, seed);
            let mut sum = [0.0; 4];
            let mut frames = 0usize;
            for s in &st {
                for (acc, x) in sum.iter_mut().zip(s.target_sum) {
                    *acc += x;
                }
                frames += s.n_frames;
            }
            let plain = sum.map(|x| x / frames as f64);
            assert_eq!(mean_target(&st).as_array(), plain, "seed {seed}");
        }
    }

    /// Before: the window drained its oldest stations whatever they held. An approach
    /// of 10 stations over 450 mm of depth, then 55 at the goal (±40 mm sideways, one
    /// depth): from the 21st at the goal on, the window forgot the approach, and once the
    /// goal's stations alone were left it spanned no depth at all.
    #[test]
    fn a_window_that_dwells_near_the_goal_keeps_its_depth() {
        let keep_mm = KEPT_DEPTH_SPANS * 60.0;
        let approach = (0..10).map(|k| Vector3::new(0.0, 0.0, 1000.0 + 50.0 * k as f64));
        let goal = (0..56).map(|k| Vector3::new(if k % 2 == 0 { 40.0 } else { -40.0 }, 0.0, 1450.0));
        let path: Vec<Vector3<f64>> = approach.chain(goal).collect();
        let all = windows(&path, 30);
        for (k, w) in all.iter().enumerate().take(65) {
            assert!(w.len() <= 60, "station {k}: {} kept", w.len());
            assert!(
                k < 10 || stations_depth_span_mm(w) >= keep_mm,
                "station {k}: {:.0} mm",
                stations_depth_span_mm(w)
            );
        }
        // Kept after the 50th at the goal: the approach from 1250 mm on (the shallowest
        // station 180 mm or more from the goal's depth), and every goal station.
        assert_eq!(all[59].len(), 55);
        assert!((all[59][0].q_rig_mm.z - 1250.0).abs() < 1e-9);
        // At twice the window the oldest go whatever they hold.
        assert_eq!(all[65].len(), 60);
        assert!((all[65][0].q_rig_mm.z - 1300.0).abs() < 1e-9);
    }

    /// A window whose newer stations span the depth drains as before: to its size.
    #[test]
    fn a_window_that_keeps_moving_in_depth_drains_to_its_size() {
        let path: Vec<Vector3<f64>> = (0..50)
            .map(|k| Vector3::new(0.0, 0.0, 1000.0 + 20.0 * k as f64))
            .collect();
        let last = windows(&path, 30).pop().expect("windows");
        assert_eq!(last.len(), 30);
        assert!((last[0].q_rig_mm.z - 1400.0).abs() < 1e-9);
    }
}
