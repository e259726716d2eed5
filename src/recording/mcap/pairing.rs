//! Pairing of the left and right images of an MCAP recording by header stamp, and of
//! the robot readings with the frames.

use nalgebra::Vector3;

use crate::recording::FrameIssue;

/// What the index pass keeps of an image message: where it is, its stamp, and why it
/// cannot be used, if so — not its pixels.
pub(super) struct ImgRec {
    /// Where its message is in the file.
    pub(super) loc: super::scan::Loc,
    pub(super) stamp_ns: i64,
    pub(super) topic: std::sync::Arc<str>,
    pub(super) compressed: bool,
    pub(super) bad: Option<String>,
    /// The length of its message's data (0 when over `u32`).
    pub(super) data_len: u32,
}

/// A left–right pairing decided at open.
pub(super) struct Paired {
    pub(super) stamp_ns: i64,
    pub(super) left: Result<ImgRec, FrameIssue>,
    pub(super) right: Result<ImgRec, FrameIssue>,
    pub(super) robot: Option<(u64, Vector3<f64>)>,
}

/// Pairs left and right images one-to-one by nearest stamp within half a frame period
/// (closest pairs first), keeps the unpaired ones as frames with an issue, sorts by stamp
/// and gives each frame the robot reading nearest to it (each reading goes to its
/// nearest frame; a frame that is nearest to several keeps the closest).
pub(super) fn pair(
    mut lefts: Vec<ImgRec>,
    mut rights: Vec<ImgRec>,
    robots: Vec<(i64, Vector3<f64>)>,
    fps: f64,
) -> Vec<Paired> {
    lefts.sort_by_key(|m| m.stamp_ns);
    rights.sort_by_key(|m| m.stamp_ns);
    let tol = (1e9 / (2.0 * fps)).round() as i64;
    let mut candidates = Vec::new();
    for (i, l) in lefts.iter().enumerate() {
        let start = rights.partition_point(|r| r.stamp_ns < l.stamp_ns.saturating_sub(tol));
        for (j, r) in rights.iter().enumerate().skip(start) {
            if r.stamp_ns > l.stamp_ns.saturating_add(tol) {
                break;
            }
            candidates.push((r.stamp_ns.abs_diff(l.stamp_ns), i, j));
        }
    }
    candidates.sort_unstable();
    let mut left_mate = vec![None; lefts.len()];
    let mut right_taken = vec![false; rights.len()];
    for (_, i, j) in candidates {
        if left_mate[i].is_none() && !right_taken[j] {
            left_mate[i] = Some(j);
            right_taken[j] = true;
        }
    }
    let mut rights: Vec<Option<ImgRec>> = rights.into_iter().map(Some).collect();
    let mut frames = Vec::with_capacity(lefts.len() + rights.len());
    for (l, mate) in lefts.into_iter().zip(left_mate) {
        let right = mate
            .and_then(|j| rights[j].take())
            .ok_or_else(|| FrameIssue::new("no right frame paired"));
        frames.push(Paired {
            stamp_ns: l.stamp_ns,
            left: Ok(l),
            right,
            robot: None,
        });
    }
    for r in rights.into_iter().flatten() {
        frames.push(Paired {
            stamp_ns: r.stamp_ns,
            left: Err(FrameIssue::new("no left frame paired")),
            right: Ok(r),
            robot: None,
        });
    }
    frames.sort_by_key(|f| f.stamp_ns);
    if !frames.is_empty() {
        for (t, p) in robots {
            let k = frames.partition_point(|f| f.stamp_ns < t);
            let nearest = if k == 0 {
                0
            } else if k == frames.len() || t.abs_diff(frames[k - 1].stamp_ns) <= frames[k].stamp_ns.abs_diff(t) {
                k - 1
            } else {
                k
            };
            let dt = t.abs_diff(frames[nearest].stamp_ns);
            let slot = &mut frames[nearest].robot;
            if slot.is_none_or(|(d, _)| dt < d) {
                *slot = Some((dt, p));
            }
        }
    }
    frames
}
