//! Connected components of the classified pixels and their moments: run-length segments
//! per class and row, 8-connected labelling of the runs by union-find, raw moments per
//! component in closed form from the runs, and the moment-based roundness.

use image::RgbImage;
#[cfg(any(test, feature = "bench-internals"))]
use image::{ImageBuffer, Luma};

use super::classes::{ColorClass, IntClass, class_of};
use super::prefilter::{Prefilter, for_each_flagged_pixel};

/// Raw moments of one connected component.
#[derive(Debug, Clone, Copy)]
pub(super) struct Moments {
    pub(super) class: u8,
    pub(super) n: u64,
    pub(super) sx: u64,
    pub(super) sy: u64,
    pub(super) sxx: u64,
    pub(super) syy: u64,
    pub(super) sxy: u64,
    pub(super) min_x: u32,
    pub(super) min_y: u32,
    pub(super) max_x: u32,
    pub(super) max_y: u32,
}

/// Σ k² for k in 0..m.
#[inline]
fn sum_sq_below(m: u64) -> u64 {
    if m == 0 { 0 } else { m * (m - 1) * (2 * m - 1) / 6 }
}

impl Moments {
    pub(super) const EMPTY: Moments = Moments {
        class: 0,
        n: 0,
        sx: 0,
        sy: 0,
        sxx: 0,
        syy: 0,
        sxy: 0,
        min_x: u32::MAX,
        min_y: u32::MAX,
        max_x: 0,
        max_y: 0,
    };

    /// Adds the pixels of a run (closed-form sums).
    #[inline]
    pub(super) fn add_run(&mut self, run: &Run) {
        let (x0, x1, y) = (run.x0 as u64, run.x1 as u64, run.y as u64);
        let n = x1 - x0;
        let sx = (x0 + x1 - 1) * n / 2;
        self.n += n;
        self.sx += sx;
        self.sy += y * n;
        self.sxx += sum_sq_below(x1) - sum_sq_below(x0);
        self.syy += y * y * n;
        self.sxy += y * sx;
        self.min_x = self.min_x.min(run.x0);
        self.max_x = self.max_x.max(run.x1 - 1);
        self.min_y = self.min_y.min(run.y);
        self.max_y = self.max_y.max(run.y);
    }

    pub(super) fn roundness(&self) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let n = self.n as f64;
        let mx = self.sx as f64 / n;
        let my = self.sy as f64 / n;
        let cxx = self.sxx as f64 / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy as f64 / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy as f64 / n - mx * my;
        roundness_from_cov(n, cxx, cyy, cxy)
    }

    pub(super) fn touches_border(&self, w: u32, h: u32, margin: u32) -> bool {
        self.min_x < margin || self.min_y < margin || self.max_x + margin >= w || self.max_y + margin >= h
    }
}

/// The roundness of a blob from its area and second-moment matrix (see
/// [`Blob::roundness`](super::Blob::roundness)).
pub(super) fn roundness_from_cov(area: f64, cxx: f64, cyy: f64, cxy: f64) -> f64 {
    let tr = cxx + cyy;
    let det = cxx * cyy - cxy * cxy;
    let disc = ((cxx - cyy).powi(2) / 4.0 + cxy * cxy).sqrt();
    let l1 = tr / 2.0 + disc;
    let l2 = tr / 2.0 - disc;
    if !(l1 > 0.0 && l2 > 0.0 && det > 0.0) {
        return 0.0;
    }
    let axis = (l2 / l1).sqrt();
    let fill = (area / (4.0 * std::f64::consts::PI * det.sqrt())).min(1.0);
    (axis * fill).clamp(0.0, 1.0)
}

/// Where the refinement finds the pixels of a component.
#[derive(Clone, Copy)]
pub(super) enum CompSource<'a> {
    /// A label image (the reference pipeline of the tests and benchmarks).
    #[cfg(any(test, feature = "bench-internals"))]
    Labels(&'a ImageBuffer<Luma<u32>, Vec<u32>>),
    /// Run-length segments (the fast pipeline).
    Runs(&'a Segmentation),
}

/// A horizontal run of pixels of one class on one row: columns `x0..x1`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Run {
    pub(super) y: u32,
    pub(super) x0: u32,
    pub(super) x1: u32,
    pub(super) class: u8,
}

/// The run-length segmentation of one image.
pub(super) struct Segmentation {
    /// All runs, in raster order.
    pub(super) runs: Vec<Run>,
    /// Component label of each run (1-based, in order of first appearance).
    pub(super) run_label: Vec<u32>,
    /// `runs[row_start[y]..row_start[y + 1]]` are the runs of row y (height + 1 entries).
    pub(super) row_start: Vec<u32>,
    /// Indexed by component label (0 unused).
    pub(super) moments: Vec<Moments>,
}

/// Appends the runs of one image row to `runs`. `flags` is a scratch buffer of the
/// row's length in bytes.
fn row_runs(row: &[u8], y: u32, ints: &[IntClass], pre: &Prefilter, flags: &mut [u8], runs: &mut Vec<Run>) {
    if !pre.test_row(row, flags) {
        return;
    }
    // The open run: (class, x0, x1).
    let mut open: Option<(u8, u32, u32)> = None;
    for_each_flagged_pixel(flags, row.len() / 3, |x| {
        let k = class_of(ints, [row[3 * x], row[3 * x + 1], row[3 * x + 2]]);
        let x = x as u32;
        match open {
            Some((c, _, ref mut x1)) if c == k && *x1 == x => *x1 = x + 1,
            _ => {
                if let Some((class, x0, x1)) = open.take() {
                    runs.push(Run { y, x0, x1, class });
                }
                if k != 0 {
                    open = Some((k, x, x + 1));
                }
            }
        }
    });
    if let Some((class, x0, x1)) = open {
        runs.push(Run { y, x0, x1, class });
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

/// Joins the sets of runs `a` and `b`; the root is the smaller index (the set's first
/// run in raster order).
fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

/// The fused pass: colour test of every pixel (division-free prefilter, the exact
/// integer hue test only on saturated pixels), run-length segments per class and row,
/// 8-connected labelling of the runs by union-find, moments per component from the runs.
/// Components and moments are identical to those of imageproc's 8-connected labelling
/// of [`classify`](super::classify)'s label image.
pub(super) fn segment(image: &RgbImage, classes: &[&ColorClass]) -> Segmentation {
    let ints: Vec<IntClass> = classes.iter().take(254).map(|c| IntClass::new(c)).collect();
    let pre = Prefilter::new(&ints);
    let (w, h) = image.dimensions();
    let stride = 3 * w as usize;
    let mut flags = vec![0u8; stride];
    let mut runs: Vec<Run> = Vec::new();
    let mut row_start: Vec<u32> = Vec::with_capacity(h as usize + 1);
    let mut parent: Vec<u32> = Vec::new();
    let mut prev = 0..0usize;
    for (y, row) in image.as_raw().chunks_exact(stride.max(1)).take(h as usize).enumerate() {
        let start = runs.len();
        row_start.push(start as u32);
        row_runs(row, y as u32, &ints, &pre, &mut flags, &mut runs);
        let cur = start..runs.len();
        parent.extend(cur.clone().map(|i| i as u32));
        // 8-connectivity between rows: [a, b) on row y − 1 touches [c, d) on row y iff
        // a ≤ d and c ≤ b.
        let mut p = prev.start;
        for i in cur.clone() {
            let r = runs[i];
            while p < prev.end && runs[p].x1 < r.x0 {
                p += 1;
            }
            let mut j = p;
            while j < prev.end && runs[j].x0 <= r.x1 {
                if runs[j].class == r.class {
                    union(&mut parent, j as u32, i as u32);
                }
                j += 1;
            }
        }
        prev = cur;
    }
    row_start.push(runs.len() as u32);
    // Labels in order of first appearance; the root of a set is its first run.
    let mut moments = vec![Moments::EMPTY];
    let mut run_label = vec![0u32; runs.len()];
    for i in 0..runs.len() {
        let root = find(&mut parent, i as u32) as usize;
        let label = if root == i {
            moments.push(Moments {
                class: runs[i].class,
                ..Moments::EMPTY
            });
            (moments.len() - 1) as u32
        } else {
            run_label[root]
        };
        run_label[i] = label;
        moments[label as usize].add_run(&runs[i]);
    }
    Segmentation {
        runs,
        run_label,
        row_start,
        moments,
    }
}
