//! The motion cue: which of several same-hue candidates is the end-effector mark Q. The
//! mark is what moves with the robot; a red bin, ball or lamp stays where it is when the
//! robot moves, and a red cloth swinging through the view moves when the robot is still.
//! The target P is the reverse: in a fixed scene it stays still while the robot moves, so
//! a yellow candidate that follows the robot is not it.
//!
//! The cue works on candidate lists, not pixels. Of one marker's colour, every
//! stereo-consistent (left, right) pair of candidates of a frame is a point; points are
//! followed over the frames as **hypotheses**, each its own track. At each frame with a
//! robot reading, a hypothesis at `x` (both views) last updated when the robot was at
//! `r0` is associated with the point nearest to either prediction: where it was (a still
//! object) or where it would be if it were the mark, `x + s` with `s` the shift of the
//! robot's displacement `r − r0` through the motion model of the frame (the nominal
//! rig's image Jacobian before the calibration, the calibrated one after it: see
//! [`super::MotionModel`]), within the region of interest of the tracker (`ROI_BASE_PX` + its
//! radius, + `ROI_SHIFT_SHARE` |s| around `x + s`). The observed shift `o` then adds
//! to the hypothesis' evidence
//!
//! - the predicted motion S += |s_left| + |s_right|,
//! - the sums Σ o·s, Σ |s|², Σ |o|² over the views and frames.
//!
//! The mark's observed motion is the predicted one times a scale k (the nominal rig puts
//! every point at the target's depth; the mark is nearer or farther: [`SCALE_RANGE`]),
//! k = Σ o·s / Σ |s|², up to what the model leaves out; a still object has o = 0, hence
//! k = 0; a cloth that swings while the robot holds still has a large Σ |o|² that no k
//! explains. A hypothesis **follows the robot** once S ≥ [`MIN_PREDICTED_MOTION_PX`], k
//! lies in [`SCALE_RANGE`] and the RMS of o − k s is at most [`ROI_SHIFT_SHARE`] of that
//! of k s: the share the region of interest allows the model to be off by, halfway
//! between the mark (≈ 0) and an object that does not move with the robot (1 or more).
//!
//! The end-effector is **decided** when exactly one hypothesis alive follows the robot.
//! Before that (before the first move, motion cannot decide) the choice among several
//! same-hue points is **provisional**: the whole-image and tracking rules choose, or, when
//! they find the frame ambiguous and nothing has been tracked yet, the best-scoring
//! point not refuted by motion; the frame says so (`end_effector_provisional`). When the
//! decision is made, the decided hypothesis' own points on the earlier frames are handed
//! back ([`MotionCue::update`]'s correction), so that the pipeline can recompute the
//! calibration window from the corrected track. Once decided, the mark is searched at its
//! predicted position (from the reported motion) before anything else: a mark hidden for
//! a few frames is found there again when it reappears, and the frames in between are
//! skipped rather than given a still same-hue object.

use nalgebra::Vector3;

use super::Blob;
use super::select::Candidate;
use super::stereo::{MAX_RADIUS_RATIO, PairRules, blob_radius_px, consistent};
use super::track::{MAX_TRACK_AGE_FRAMES, ROI_BASE_PX, ROI_SHIFT_SHARE, TrackInput};
use crate::model::PixelUv;

/// The least predicted motion, summed over both views, before a hypothesis can be judged
/// by it, pixels: twice the tracker's base search radius ([`ROI_BASE_PX`], a few pixels
/// of unmodelled motion), well above the centroid's jitter over a robot step (≤ 0.2 px
/// per frame and view, ≤ 4 px over a 10-frame hold), and below one step of the
/// image-based law (tens of pixels).
pub const MIN_PREDICTED_MOTION_PX: f64 = 2.0 * ROI_BASE_PX;
/// The scale between the observed and the predicted motion of the mark: the nominal rig
/// puts every point at one depth (the target's), and the mark is nearer or farther by up
/// to a factor of 2 in the working range (0.9–2 m for a nominal 1.5 m): the shift scales
/// as 1 / Z. A still object has k = 0.
pub const SCALE_RANGE: std::ops::RangeInclusive<f64> = 0.4..=2.5;
/// The most hypotheses kept per marker: more than the candidates of two views can make
/// ([`super::select::MAX_CANDIDATES`] per view, each taking at most one point of a
/// frame) and the recently hidden ones, so a new point is rarely refused.
pub const MAX_HYPOTHESES: usize = 16;
/// The most frames a hypothesis remembers its points for (10 s at 25 Hz): the longest
/// provisional span that can be corrected.
pub const MAX_HISTORY_FRAMES: usize = 250;

/// One point of a frame: a consistent (left, right) pair of candidates.
#[derive(Debug, Clone, Copy)]
struct Point {
    left: usize,
    right: usize,
    blobs: [Blob; 2],
    score: f64,
}

impl Point {
    fn px(&self) -> [PixelUv; 2] {
        [self.blobs[0].centroid, self.blobs[1].centroid]
    }
}

/// One tracked point and what its motion says about it.
#[derive(Debug, Clone)]
struct Hypothesis {
    /// Frame it was last seen at.
    seq: u64,
    /// Where it was then, (left, right).
    px: [PixelUv; 2],
    /// Its radius then, (left, right), pixels.
    radius_px: [f64; 2],
    /// The robot's reading then.
    robot_mm: Vector3<f64>,
    /// Predicted motion S = Σ |s|, pixels.
    predicted_px: f64,
    /// Σ o·s, px².
    sum_os: f64,
    /// Σ |s|², px².
    sum_ss: f64,
    /// Σ |o|², px².
    sum_oo: f64,
    /// Its points, oldest first: (frame position, left blob, right blob).
    history: Vec<(u64, [Blob; 2])>,
}

impl Hypothesis {
    fn new(seq: u64, p: &Point, robot_mm: Vector3<f64>) -> Self {
        Self {
            seq,
            px: p.px(),
            radius_px: p.blobs.map(|b| blob_radius_px(&b)),
            robot_mm,
            predicted_px: 0.0,
            sum_os: 0.0,
            sum_ss: 0.0,
            sum_oo: 0.0,
            history: vec![(seq, p.blobs)],
        }
    }

    /// Whether it follows the robot (see the module documentation): enough predicted
    /// motion, the observed motion the predicted one times a scale k within
    /// [`SCALE_RANGE`], and what is left of it at most [`ROI_SHIFT_SHARE`] of k × the
    /// predicted (RMS).
    fn follows(&self) -> bool {
        if self.predicted_px < MIN_PREDICTED_MOTION_PX || self.sum_ss <= 0.0 {
            return false;
        }
        let k = self.sum_os / self.sum_ss;
        let residual = (self.sum_oo - k * self.sum_os).max(0.0);
        SCALE_RANGE.contains(&k) && residual <= (ROI_SHIFT_SHARE * k).powi(2) * self.sum_ss
    }

    /// The scale its motion has shown so far (1 before any, or outside [`SCALE_RANGE`]).
    fn scale(&self) -> f64 {
        let k = self.sum_os / self.sum_ss;
        if self.sum_ss > 0.0 && SCALE_RANGE.contains(&k) {
            k
        } else {
            1.0
        }
    }

    /// Whether it has been seen recently enough to be searched for.
    fn alive(&self, seq: u64) -> bool {
        seq.saturating_sub(self.seq) <= MAX_TRACK_AGE_FRAMES
    }
}

/// What motion says of one point of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Motion {
    /// Not judged yet (too little predicted motion, or new).
    Unjudged,
    /// It follows the robot.
    Follows,
    /// It does not: still while the robot moved, or moving by itself.
    Refuted,
}

/// What the motion cue says about one frame of one marker.
#[derive(Debug, Clone, Default)]
pub(super) struct CueVerdict {
    /// The frame's points of the marker's colour, best first, with what motion says of
    /// each (none without a robot reading).
    pub points: Vec<([Blob; 2], Motion)>,
    /// Whether the frame has more than one point of the marker's colour.
    pub contested: bool,
    /// Whether exactly one hypothesis alive follows the robot (seen this frame or not).
    pub is_decided: bool,
    /// That hypothesis' point this frame, when it was seen.
    pub decided: Option<[Blob; 2]>,
    /// At the frame the mark is first decided: its points on the frames it remembers
    /// (this one included), oldest first.
    pub correction: Option<Vec<(u64, [Blob; 2])>>,
}

impl CueVerdict {
    /// What motion says of the point (left, right), `Unjudged` when it is not one of the
    /// frame's.
    pub fn motion_of(&self, pair: &(Blob, Blob)) -> Motion {
        self.points
            .iter()
            .find(|(b, _)| same_point(b, pair))
            .map_or(Motion::Unjudged, |p| p.1)
    }
}

/// Whether `b` and `pair` are the same blobs (by centroid).
pub(super) fn same_point(b: &[Blob; 2], pair: &(Blob, Blob)) -> bool {
    b[0].centroid == pair.0.centroid && b[1].centroid == pair.1.centroid
}

/// The hypotheses of one marker's colour (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct MotionCue {
    hyps: Vec<Hypothesis>,
    /// The index of the decided hypothesis in `hyps`.
    decided: Option<usize>,
}

impl MotionCue {
    /// Follows the points of this frame (candidates `left`, `right` of the marker's
    /// colour, with the pair rules of the frame) and says what motion tells of them.
    /// Without a robot reading nothing is learnt and nothing decided.
    pub(super) fn update(
        &mut self,
        left: Option<&[Candidate]>,
        right: Option<&[Candidate]>,
        rules: &PairRules,
        input: &TrackInput,
    ) -> CueVerdict {
        let points = match (left, right) {
            (Some(l), Some(r)) => points(l, r, rules),
            _ => Vec::new(),
        };
        let mut verdict = CueVerdict {
            contested: points.len() > 1,
            ..CueVerdict::default()
        };
        let Some(robot) = input.robot_mm else {
            verdict.points = points.iter().map(|p| (p.blobs, Motion::Unjudged)).collect();
            return verdict;
        };
        let seq = input.seq;
        self.hyps.retain(|h| h.alive(seq));
        let decided_before = self.decided.is_some();
        // Those that follow the robot first, then by evidence: each takes its nearest
        // free point.
        let mut order: Vec<usize> = (0..self.hyps.len()).collect();
        let key = |h: &Hypothesis| (h.follows(), h.predicted_px);
        order.sort_by(|&a, &b| {
            let (ka, kb) = (key(&self.hyps[a]), key(&self.hyps[b]));
            kb.0.cmp(&ka.0).then(kb.1.total_cmp(&ka.1))
        });
        let mut claimed = (Vec::new(), Vec::new());
        let mut matched = vec![None; self.hyps.len()];
        let d_rig_of = |h: &Hypothesis| input.rig_from_robot * (robot - h.robot_mm);
        for &k in &order {
            let h = &self.hyps[k];
            let shift = input.motion.shift_px(h.px, &d_rig_of(h));
            let best = points
                .iter()
                .enumerate()
                .filter(|(_, p)| !claimed.0.contains(&p.left) && !claimed.1.contains(&p.right))
                .filter_map(|(i, p)| association(h, p, shift.as_ref()).map(|d| (i, d)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, _)) = best {
                claimed.0.push(points[i].left);
                claimed.1.push(points[i].right);
                matched[k] = Some((i, shift));
            }
        }
        for (k, m) in matched.iter().enumerate() {
            let Some((i, shift)) = m else { continue };
            let p = &points[*i];
            let h = &mut self.hyps[k];
            if let Some(s) = shift {
                for ((now, was), s) in p.px().iter().zip(h.px).zip(s) {
                    let o = PixelUv::new(now.u - was.u, now.v - was.v);
                    h.predicted_px += s.u.hypot(s.v);
                    h.sum_os += o.u * s.u + o.v * s.v;
                    h.sum_ss += s.u * s.u + s.v * s.v;
                    h.sum_oo += o.u * o.u + o.v * o.v;
                }
            }
            h.seq = seq;
            h.px = p.px();
            h.radius_px = p.blobs.map(|b| blob_radius_px(&b));
            h.robot_mm = robot;
            h.history.push((seq, p.blobs));
            if h.history.len() > MAX_HISTORY_FRAMES {
                h.history.remove(0);
            }
        }
        // Points no hypothesis took start new ones, best first.
        for p in &points {
            if self.hyps.len() >= MAX_HYPOTHESES {
                break;
            }
            if !claimed.0.contains(&p.left) && !claimed.1.contains(&p.right) {
                claimed.0.push(p.left);
                claimed.1.push(p.right);
                self.hyps.push(Hypothesis::new(seq, p, robot));
            }
        }
        // The decision: the one hypothesis alive that follows the robot.
        let followers: Vec<usize> = (0..self.hyps.len()).filter(|&k| self.hyps[k].follows()).collect();
        self.decided = match followers[..] {
            [k] => Some(k),
            _ => None,
        };
        if let Some(k) = self.decided {
            let h = &self.hyps[k];
            verdict.is_decided = true;
            verdict.decided = (h.seq == seq).then(|| h.history.last().map(|x| x.1)).flatten();
            if !decided_before {
                verdict.correction = Some(h.history.clone());
            }
        }
        verdict.points = points
            .iter()
            .map(|p| {
                let judged = self.hyps.iter().find(|h| h.seq == seq && h.px == p.px()).map(|h| {
                    if h.follows() {
                        Motion::Follows
                    } else if h.predicted_px >= MIN_PREDICTED_MOTION_PX {
                        Motion::Refuted
                    } else {
                        Motion::Unjudged
                    }
                });
                (p.blobs, judged.unwrap_or(Motion::Unjudged))
            })
            .collect();
        verdict
    }
}

/// How far point `p` is from either prediction of hypothesis `h` (where it was, or moved
/// by `shift` when there is one), pixels, when it lies in the region of interest of one
/// of them and its radius agrees with the hypothesis' in both views.
fn association(h: &Hypothesis, p: &Point, shift: Option<&[PixelUv; 2]>) -> Option<f64> {
    let px = p.px();
    let mut d_still: f64 = 0.0;
    let mut d_moved: f64 = 0.0;
    let mut ok_still = true;
    let mut ok_moved = shift.is_some();
    for v in 0..2 {
        let r = blob_radius_px(&p.blobs[v]);
        let ratio = r.max(h.radius_px[v]) / r.min(h.radius_px[v]).max(1e-9);
        if ratio > MAX_RADIUS_RATIO {
            return None;
        }
        let still = px[v].distance(&h.px[v]);
        d_still = d_still.max(still);
        ok_still &= still <= ROI_BASE_PX + h.radius_px[v];
        if let Some(s) = shift {
            // moved by the scale its motion has shown so far
            let k = h.scale();
            let s = [0, 1].map(|v| PixelUv::new(k * s[v].u, k * s[v].v));
            let c = PixelUv::new(h.px[v].u + s[v].u, h.px[v].v + s[v].v);
            let moved = px[v].distance(&c);
            d_moved = d_moved.max(moved);
            ok_moved &= moved <= ROI_BASE_PX + h.radius_px[v] + ROI_SHIFT_SHARE * s[v].u.hypot(s[v].v);
        }
    }
    match (ok_still, ok_moved) {
        (true, true) => Some(d_still.min(d_moved)),
        (true, false) => Some(d_still),
        (false, true) => Some(d_moved),
        (false, false) => None,
    }
}

/// The consistent pairs of `left` and `right` that the size rule (when there is one)
/// accepts, best first (the smaller of the two candidates' scores).
fn points(left: &[Candidate], right: &[Candidate], rules: &PairRules) -> Vec<Point> {
    let mut out = Vec::new();
    for (i, l) in left.iter().enumerate() {
        for (j, r) in right.iter().enumerate() {
            if consistent(&l.blob, &r.blob) && rules.size.is_none_or(|s| s.accepts(&l.blob, &r.blob)) {
                out.push(Point {
                    left: i,
                    right: j,
                    blobs: [l.blob, r.blob],
                    score: l.score.min(r.score),
                });
            }
        }
    }
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}
