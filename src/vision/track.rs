//! The choice of the markers in a sequence of frames: the whole-image rules of one frame
//! ([`FrameCandidates::choose`]) with two more rules learnt from the accepted frames.
//!
//! - **Time.** The target P is still and the end-effector mark Q moves by the robot's
//!   reported motion. Each is predicted in both views from its last accepted position:
//!   P where it was, Q moved by the robot's displacement since then (robot base frame,
//!   mm), turned into the rig frame by `rig_from_robot` and mapped to pixels through the
//!   image Jacobian of a point (eq. 12): that of the calibration in force when it is
//!   valid, else that of the nominal rig of the image-based law. The pair is searched in
//!   a region of interest around the prediction first (radius
//!   [`ROI_BASE_PX`] + the marker's radius + [`ROI_SHIFT_SHARE`] of the predicted
//!   shift, and the radius within the stereo ratio of the last one); when no pair lies
//!   there, the prediction has failed and the whole-image rules decide, as without
//!   history (an ambiguous frame stays ambiguous): the prediction only ever narrows the
//!   choice among candidates that pass every whole-image test.
//! - **Size.** The sphere's radius in mm is not known to the program. Once the rig is
//!   calibrated, a sphere's image radius r = ku R / Z and its disparity d' = (u1 − p1) −
//!   (u2 − p3) = D'ku / Z give r / d' = R / D', a constant of the sphere: it is learnt
//!   online as the median over the last [`SIZE_WINDOW`] accepted frames (from
//!   [`SIZE_MIN_SAMPLES`] on), and a pair whose radius disagrees with its own disparity
//!   by more than [`super::MAX_SIZE_RATIO`] is refused. Before the calibration the prior
//!   is the broad one of the whole-image rules (area limits, the two views' radius
//!   ratio).
//!
//! Both rules live in [`MarkerTracker`], which the pipeline runs in frame order (the
//! control stage), so the choice does not depend on the number of segmentation workers.
//! A rig change (the calibration dropped) forgets both.

use std::collections::VecDeque;

use image::RgbImage;
use nalgebra::{Matrix3, Vector3};

use super::motion::{CueVerdict, Motion, MotionCue, same_point};
use super::stereo::{PairRules, Roi, SizeRule, blob_radius_px, choose_pair, pair_radius_px};
use super::{Blob, ClassCandidates, FrameSkip, Marker, MarkerDetections, MarkerError, VisionConfig, both_candidates};
use crate::model::{ParamVector, PixelUv};
use crate::rig::Side;

/// Search radius of a region of interest beyond the marker's radius, pixels: the
/// centroid's jitter between frames is a fraction of a pixel, a wrong prediction of a
/// still marker none; the margin takes a few pixels of unmodelled motion.
pub const ROI_BASE_PX: f64 = 8.0;
/// Share of the predicted shift of Q added to the search radius: the nominal rig's
/// Jacobian (before the calibration) may be off by tens of percent.
pub const ROI_SHIFT_SHARE: f64 = 0.5;
/// A marker lost for more frames than this is searched in the whole image again.
pub const MAX_TRACK_AGE_FRAMES: u64 = 30;
/// The size rule uses the last this many accepted frames.
pub const SIZE_WINDOW: usize = 31;
/// The size rule applies from this many samples on.
pub const SIZE_MIN_SAMPLES: usize = 5;

/// Every scored candidate of both markers in both views of one frame pair: what the
/// (stateless, parallel) segmentation hands the sequential choice.
#[derive(Debug, Clone)]
pub struct FrameCandidates {
    /// Target candidates (left, right), or why there are none.
    target: [ClassCandidates; 2],
    /// End-effector candidates (left, right), or why there are none.
    end_effector: [ClassCandidates; 2],
    /// Colour names of the two classes (target, end-effector), for the skip reasons.
    colours: [&'static str; 2],
}

/// Every scored candidate of both markers in one image: half of a [`FrameCandidates`],
/// which a stage may find on another thread ([`FrameCandidates::from_sides`]).
#[derive(Debug, Clone)]
pub struct ImageCandidates {
    target: ClassCandidates,
    end_effector: ClassCandidates,
}

impl ImageCandidates {
    /// The candidates of both markers in `image` (one colour pass and one labelling).
    pub fn of(image: &RgbImage, cfg: &VisionConfig) -> Self {
        let (target, end_effector) = both_candidates(image, cfg);
        Self { target, end_effector }
    }
}

impl FrameCandidates {
    /// The candidates of both markers in `left` and `right` (one colour pass and one
    /// labelling per image).
    pub fn of(left: &RgbImage, right: &RgbImage, cfg: &VisionConfig) -> Self {
        Self::from_sides(ImageCandidates::of(left, cfg), ImageCandidates::of(right, cfg), cfg)
    }

    /// The frame's candidates from those of its two images, found with `cfg`.
    pub fn from_sides(left: ImageCandidates, right: ImageCandidates, cfg: &VisionConfig) -> Self {
        Self {
            target: [left.target, right.target],
            end_effector: [left.end_effector, right.end_effector],
            colours: [cfg.target.colour_name(), cfg.end_effector.colour_name()],
        }
    }

    /// The four blobs chosen by the whole-image rules alone (no history): the same as
    /// [`super::detect_markers`].
    pub fn choose_whole_image(&self, cfg: &VisionConfig) -> Result<MarkerDetections, FrameSkip> {
        self.choose(cfg, &[PairRules::default(); 2])
    }

    /// The four blobs chosen with `rules` (target, end-effector), or the first failure in
    /// the order target, end-effector.
    pub(super) fn choose(&self, cfg: &VisionConfig, rules: &[PairRules; 2]) -> Result<MarkerDetections, FrameSkip> {
        let target = self.pair(Marker::Target, cfg, &rules[0])?;
        let end_effector = self.pair(Marker::EndEffector, cfg, &rules[1])?;
        Ok(detections(target, end_effector))
    }

    /// The (left, right) blobs of `marker` chosen with `rules`, or why there are none.
    fn pair(&self, marker: Marker, cfg: &VisionConfig, rules: &PairRules) -> Result<(Blob, Blob), FrameSkip> {
        let k = index(marker);
        let [l, r] = self.of_marker(marker);
        let skip = |side, reason| FrameSkip { marker, side, reason };
        let l = l.as_ref().map_err(|e| skip(Side::Left, e.clone()))?;
        let r = r.as_ref().map_err(|e| skip(Side::Right, e.clone()))?;
        choose_pair(l, r, self.colours[k], rules, cfg).map_err(|(side, e)| skip(side, e))
    }

    /// The candidates of `marker` (left, right).
    fn of_marker(&self, marker: Marker) -> &[ClassCandidates; 2] {
        match marker {
            Marker::Target => &self.target,
            Marker::EndEffector => &self.end_effector,
        }
    }
}

/// The four blobs from the two markers' pairs.
fn detections(
    (target_left, target_right): (Blob, Blob),
    (end_effector_left, end_effector_right): (Blob, Blob),
) -> MarkerDetections {
    MarkerDetections {
        target_left,
        target_right,
        end_effector_left,
        end_effector_right,
    }
}

/// How a displacement of Q in the rig frame moves its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotionModel {
    /// The calibration in force (valid p): ku = p5, principal points (p1, p2), (p3, p4),
    /// depth D'ku / d' = p7 / d' from Q's own disparity d' = (u1 − p1) − (u2 − p3).
    Calibrated(ParamVector),
    /// A rough rig before the calibration: focal length ku0, every point at depth Zp0,
    /// both principal points at the image centre.
    Nominal {
        /// Focal length, pixels.
        ku_px: f64,
        /// Depth, mm.
        depth_mm: f64,
        /// Principal point of both cameras, pixels.
        centre_px: PixelUv,
    },
}

impl MotionModel {
    /// The disparity d' = (u1 − u01) − (u2 − u02) of a point seen at `px` (left, right),
    /// pixels, with the principal points of the model: the larger, the nearer the rig
    /// (Z = D'ku / d', eq. (23)'s depth).
    pub fn disparity_px(&self, px: [PixelUv; 2]) -> f64 {
        match *self {
            MotionModel::Calibrated(p) => (px[0].u - p.p1()) - (px[1].u - p.p3()),
            MotionModel::Nominal { .. } => px[0].u - px[1].u,
        }
    }

    /// The shift of a point seen at `px` (left, right) when it moves by `d_rig_mm` in the
    /// rig frame: u − u0 = ku X / Z gives du = (ku dX − (u − u0) dZ) / Z, and the same for
    /// v. `None` when the depth is not known (no positive disparity).
    pub fn shift_px(&self, px: [PixelUv; 2], d_rig_mm: &Vector3<f64>) -> Option<[PixelUv; 2]> {
        let (ku, centres, inv_z) = match *self {
            MotionModel::Calibrated(p) => {
                let inv_z = self.disparity_px(px) / p.p7();
                let centres = [PixelUv::new(p.p1(), p.p2()), PixelUv::new(p.p3(), p.p4())];
                (p.p5(), centres, inv_z)
            }
            MotionModel::Nominal {
                ku_px,
                depth_mm,
                centre_px,
            } => (ku_px, [centre_px; 2], 1.0 / depth_mm),
        };
        if !(inv_z.is_finite() && inv_z > 0.0 && ku.is_finite()) {
            return None;
        }
        let shift = |k: usize| {
            let (c, p) = (centres[k], px[k]);
            PixelUv::new(
                inv_z * (ku * d_rig_mm.x - (p.u - c.u) * d_rig_mm.z),
                inv_z * (ku * d_rig_mm.y - (p.v - c.v) * d_rig_mm.z),
            )
        };
        let out = [shift(0), shift(1)];
        out.iter().all(|s| s.u.is_finite() && s.v.is_finite()).then_some(out)
    }
}

/// What the tracker is told about the frame being chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackInput {
    /// Position of the frame in the run, from 0.
    pub seq: u64,
    /// The robot's reading at this frame, robot base frame, mm, when there is one.
    pub robot_mm: Option<Vector3<f64>>,
    /// Hand-eye rotation (robot base → rig).
    pub rig_from_robot: Matrix3<f64>,
    /// How Q's displacement maps to pixels now.
    pub motion: MotionModel,
}

impl TrackInput {
    /// The valid p, when the motion model is the calibration.
    fn calibrated_p(&self) -> Option<&ParamVector> {
        match &self.motion {
            MotionModel::Calibrated(p) => Some(p),
            MotionModel::Nominal { .. } => None,
        }
    }
}

/// One marker's last accepted position.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    seq: u64,
    px: [PixelUv; 2],
    radius_px: [f64; 2],
    robot_mm: Option<Vector3<f64>>,
}

/// The temporal and size rules of a sequence of frames (see the module documentation).
#[derive(Debug, Clone, Default)]
pub struct MarkerTracker {
    /// Last accepted position of (target, end-effector).
    tracks: [Option<Track>; 2],
    /// The last r / d' of (target, end-effector), oldest first.
    sizes: [VecDeque<f64>; 2],
    /// The motion cue of (target, end-effector) ([`super::motion`]).
    cues: [MotionCue; 2],
}

/// The choice of one frame's markers in a sequence ([`MarkerTracker::choose_frame`]).
#[derive(Debug, Clone)]
pub struct TrackedChoice {
    /// The four blobs, or why the frame is skipped.
    pub detections: Result<MarkerDetections, FrameSkip>,
    /// Whether the end-effector was chosen among same-hue points before motion could tell
    /// them apart (the summary's `end_effector_provisional`).
    pub end_effector_provisional: bool,
    /// At the frame motion first decides the end-effector: the decided mark's (left,
    /// right) blobs on the earlier frames it was seen on (this one included), oldest
    /// first, by frame position; the frames chosen before may be recomputed from it.
    pub end_effector_correction: Option<Vec<(u64, [Blob; 2])>>,
}

impl MarkerTracker {
    /// A tracker without history.
    pub fn new() -> Self {
        Self::default()
    }

    /// The four blobs of the frame `cands` with the rules learnt so far, or why the frame
    /// is skipped; an accepted frame teaches the rules.
    pub fn choose(
        &mut self,
        cands: &FrameCandidates,
        input: &TrackInput,
        cfg: &VisionConfig,
    ) -> Result<MarkerDetections, FrameSkip> {
        self.choose_frame(cands, input, cfg).detections
    }

    /// The four blobs of the frame `cands` with the rules learnt so far and the motion
    /// cue ([`super::motion`]), whether the end-effector's choice is provisional, and the
    /// decided mark's earlier points at the frame motion first decides it.
    ///
    /// The rules of [`MarkerTracker::choose`] choose first; the motion cue overrides
    /// them only where they disagree with it: the target is never a point that follows
    /// the robot; once one point alone follows the robot it is the end-effector (when
    /// it is not seen, the frame is skipped rather than given a point motion refuted);
    /// before that, a point motion refuted is not chosen, and a frame the rules find
    /// ambiguous before anything was tracked gets the best point not refuted,
    /// provisionally.
    pub fn choose_frame(&mut self, cands: &FrameCandidates, input: &TrackInput, cfg: &VisionConfig) -> TrackedChoice {
        let rules = [0, 1].map(|k| PairRules {
            roi: self.roi(k, input),
            size: self.size_rule(k, input),
        });
        let ee_track_known = self.tracks[1]
            .as_ref()
            .is_some_and(|t| input.seq.saturating_sub(t.seq) <= MAX_TRACK_AGE_FRAMES);
        let verdicts = [Marker::Target, Marker::EndEffector].map(|marker| {
            let k = index(marker);
            let [l, r] = cands.of_marker(marker);
            self.cues[k].update(
                l.as_ref().ok().map(Vec::as_slice),
                r.as_ref().ok().map(Vec::as_slice),
                &rules[k],
                input,
            )
        });
        let mut choice = TrackedChoice {
            detections: Err(FrameSkip {
                marker: Marker::Target,
                side: Side::Left,
                reason: MarkerError::NotFound,
            }),
            end_effector_provisional: false,
            end_effector_correction: verdicts[1].correction.clone(),
        };
        let target = target_by_motion(cands.pair(Marker::Target, cfg, &rules[0]), &verdicts[0]);
        let target = match target {
            Ok(t) => t,
            Err(e) => {
                choice.detections = Err(e);
                return choice;
            }
        };
        let chosen = cands.pair(Marker::EndEffector, cfg, &rules[1]);
        // Without the robot's reading motion says nothing: the rules alone choose.
        let (ee, provisional) = match input.robot_mm {
            Some(_) => end_effector_by_motion(chosen, &verdicts[1], ee_track_known, &input.motion),
            None => (chosen, false),
        };
        choice.end_effector_provisional = provisional;
        choice.detections = ee.map(|ee| detections(target, ee));
        if let Ok(det) = &choice.detections {
            self.accept(det, input);
        }
        choice
    }

    /// Forgets every track and size sample (the rig moved: positions and p changed).
    pub fn forget(&mut self) {
        *self = Self::default();
    }

    /// Whether the size rule of marker `marker` is known (enough samples).
    pub fn size_known(&self, marker: Marker) -> bool {
        self.sizes[index(marker)].len() >= SIZE_MIN_SAMPLES
    }

    fn size_rule(&self, k: usize, input: &TrackInput) -> Option<SizeRule> {
        let p = input.calibrated_p()?;
        let samples = &self.sizes[k];
        if samples.len() < SIZE_MIN_SAMPLES {
            return None;
        }
        let mut v: Vec<f64> = samples.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Some(SizeRule {
            radius_per_disparity: v[v.len() / 2],
            p1_px: p.p1(),
            p3_px: p.p3(),
        })
    }

    /// The region of interest of marker `k` (0 target, 1 end-effector) in this frame.
    fn roi(&self, k: usize, input: &TrackInput) -> Option<[Roi; 2]> {
        let t = self.tracks[k].as_ref()?;
        if input.seq.saturating_sub(t.seq) > MAX_TRACK_AGE_FRAMES {
            return None;
        }
        let shift = if k == 0 {
            // P is still.
            [PixelUv::new(0.0, 0.0); 2]
        } else {
            let d_robot = input.robot_mm? - t.robot_mm?;
            let d_rig = input.rig_from_robot * d_robot;
            input.motion.shift_px(t.px, &d_rig)?
        };
        Some([0, 1].map(|s| {
            let d = shift[s];
            Roi {
                centre: PixelUv::new(t.px[s].u + d.u, t.px[s].v + d.v),
                radius_px: ROI_BASE_PX + t.radius_px[s] + ROI_SHIFT_SHARE * d.u.hypot(d.v),
                blob_radius_px: t.radius_px[s],
            }
        }))
    }

    fn accept(&mut self, det: &MarkerDetections, input: &TrackInput) {
        for marker in Marker::BOTH {
            let k = index(marker);
            let (l, r) = (det.blob(marker, Side::Left), det.blob(marker, Side::Right));
            self.tracks[k] = Some(Track {
                seq: input.seq,
                px: [l.centroid, r.centroid],
                radius_px: [blob_radius_px(l), blob_radius_px(r)],
                robot_mm: input.robot_mm,
            });
            if let Some(p) = input.calibrated_p() {
                let d = (l.centroid.u - p.p1()) - (r.centroid.u - p.p3());
                if d > 1.0 {
                    let samples = &mut self.sizes[k];
                    samples.push_back(pair_radius_px(l, r) / d);
                    while samples.len() > SIZE_WINDOW {
                        samples.pop_front();
                    }
                }
            }
        }
    }
}

/// The target chosen by the rules, unless motion says it follows the robot: then the
/// best point of the frame that does not, or the frame skipped when there is none. When
/// the rules find the frame ambiguous and motion leaves one point that does not follow
/// the robot among points it has judged, that point.
fn target_by_motion(chosen: Result<(Blob, Blob), FrameSkip>, verdict: &CueVerdict) -> Result<(Blob, Blob), FrameSkip> {
    let not_following = || verdict.points.iter().filter(|(_, m)| *m != Motion::Follows);
    match chosen {
        Ok(c) if verdict.motion_of(&c) != Motion::Follows => Ok(c),
        Ok(_) => not_following().next().map(|(b, _)| (b[0], b[1])).ok_or(FrameSkip {
            marker: Marker::Target,
            side: Side::Left,
            reason: MarkerError::MovesWithRobot,
        }),
        Err(FrameSkip {
            reason: MarkerError::Ambiguous { .. },
            ..
        }) if verdict.points.iter().any(|(_, m)| *m == Motion::Follows) => {
            let rest: Vec<_> = not_following().collect();
            match rest[..] {
                [(b, Motion::Refuted)] => Ok((b[0], b[1])),
                _ => chosen,
            }
        }
        Err(e) => Err(e),
    }
}

/// The end-effector from the rules' choice `chosen` and the motion cue's verdict, and
/// whether the choice is provisional (see [`MarkerTracker::choose_frame`]).
fn end_effector_by_motion(
    chosen: Result<(Blob, Blob), FrameSkip>,
    verdict: &CueVerdict,
    track_known: bool,
    motion: &MotionModel,
) -> (Result<(Blob, Blob), FrameSkip>, bool) {
    let not_refuted = |pair: &(Blob, Blob)| verdict.motion_of(pair) != Motion::Refuted;
    let best_not_refuted = || {
        verdict
            .points
            .iter()
            .find(|(_, m)| *m != Motion::Refuted)
            .map(|(b, _)| (b[0], b[1]))
    };
    let hidden = FrameSkip {
        marker: Marker::EndEffector,
        side: Side::Left,
        reason: MarkerError::NotAtPrediction,
    };
    if verdict.is_decided {
        return match (verdict.decided, chosen) {
            (Some(d), Ok(c)) if same_point(&d, &c) => (Ok(c), false),
            (Some(d), _) => (Ok((d[0], d[1])), false),
            // Not seen where it is predicted: a point the rules chose that motion has not
            // refuted is a new one (the mark found again elsewhere, as by a moved rig).
            (None, Ok(c)) if not_refuted(&c) => (Ok(c), false),
            (None, Ok(_)) => (Err(hidden), false),
            (None, Err(e)) => (Err(e), false),
        };
    }
    if !verdict.contested {
        return (chosen, false);
    }
    if !track_known && let Some(n) = nearest_not_refuted(verdict, motion) {
        // The first provisional choice: the nearest point (see `nearest_not_refuted`),
        // followed by the tracking rules until motion decides.
        return (Ok((n[0], n[1])), true);
    }
    match chosen {
        Ok(c) if not_refuted(&c) => (Ok(c), true),
        Ok(_) => (best_not_refuted().ok_or(hidden), true),
        Err(FrameSkip {
            reason: MarkerError::Ambiguous { .. },
            ..
        }) if !track_known => match best_not_refuted() {
            Some(b) => (Ok(b), true),
            None => (chosen, false),
        },
        Err(e) => (Err(e), false),
    }
}

/// How much nearer than the best-scoring point another must be to be preferred to it as
/// the first provisional end-effector, in disparity, pixels: 2 px, ten times a centroid's
/// jitter in both views (≤ 0.1 px each), so that points at one depth (a tie) keep the
/// rules' order; at the working depths (d' ≈ 100–150 px for a 1–1.5 m range) it is
/// 15–30 mm of depth.
pub const NEARER_MARGIN_PX: f64 = 2.0;

/// The first provisional choice among the frame's same-hue points, before motion can
/// decide: the nearest to the rig (the largest disparity d' through `motion`) of those
/// motion has not refuted and that are stereo matches (see [`mutual_best`]), the
/// best-scoring of those within [`NEARER_MARGIN_PX`] of it. The end-effector is carried
/// through the working space in front of the rig, and what else has its colour is mostly
/// behind it (shelves, walls, a photograph's scene); the rules' order by size and shape
/// would take a larger, rounder object there. When a still same-hue object is nearer
/// than the mark, the first move is made from it, and the decision at that move corrects
/// the span.
fn nearest_not_refuted(verdict: &CueVerdict, motion: &MotionModel) -> Option<[Blob; 2]> {
    let all: Vec<&[Blob; 2]> = verdict.points.iter().map(|(b, _)| b).collect();
    let free: Vec<&[Blob; 2]> = verdict
        .points
        .iter()
        .filter(|(b, m)| *m != Motion::Refuted && mutual_best(b, &all))
        .map(|(b, _)| b)
        .collect();
    let d = |b: &[Blob; 2]| motion.disparity_px([b[0].centroid, b[1].centroid]);
    let nearest = free.iter().map(|b| d(b)).fold(f64::NEG_INFINITY, f64::max);
    free.into_iter().find(|b| d(b) >= nearest - NEARER_MARGIN_PX).copied()
}

/// Whether the point `b` is, for its left candidate and for its right one, the point of
/// `all` whose two views agree best (the least |v_left − v_right| + |r_left − r_right|,
/// pixels): the mutual best match. A pair made of two objects' candidates (the mark on
/// the left, a ball of its size at its height on the right) can pass the pair rules, but
/// each of its candidates agrees better with its own object's other view; its disparity
/// says nothing of a depth.
fn mutual_best(b: &[Blob; 2], all: &[&[Blob; 2]]) -> bool {
    let cost = |p: &[Blob; 2]| {
        (p[0].centroid.v - p[1].centroid.v).abs() + (blob_radius_px(&p[0]) - blob_radius_px(&p[1])).abs()
    };
    let mine = cost(b);
    all.iter().all(|p| {
        let shares = p[0].centroid == b[0].centroid || p[1].centroid == b[1].centroid;
        let itself = p[0].centroid == b[0].centroid && p[1].centroid == b[1].centroid;
        itself || !shares || cost(p) > mine + MATCH_TIE_PX
    })
}

/// Within how much two pairs' agreements ([`mutual_best`]) are a tie, pixels: a few times
/// the jitter of a centroid's v and of a radius (≤ 0.1 px each). Two objects of one size
/// at one height tie, and then neither pair is a match.
const MATCH_TIE_PX: f64 = 0.5;

fn index(marker: Marker) -> usize {
    match marker {
        Marker::Target => 0,
        Marker::EndEffector => 1,
    }
}
