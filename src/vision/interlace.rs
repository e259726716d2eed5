//! Interlaced frames: an interlaced camera (PAL, 50 fields a second) exposes the even
//! rows and the odd rows of a frame 20 ms apart, so a mark that moves between the two
//! fields is *combed*: its even rows show it at one place, its odd rows at another. The
//! union is no disc (a mark 10 px apart between its fields fills 0.5 of its enclosing
//! circle), so the frame would be skipped as "not round", and its centroid would be
//! neither field's.
//!
//! A combed component is told by its two fields' centroids: a still disc's even-row and
//! odd-row centroids agree within 0.4 px in v (the rows' sampling, radius ≥ 6 px; any
//! still object's within a row) and exactly in u, and a still slanted object's disagree
//! in u only along its slant (taken out by the component's own regression of u on v).
//! When a component of a marker class is apart by more than [`COMB_PX`] in u, or by more
//! than a row and [`COMB_PX`] in v, and its box is a disc's widened by that offset (of 12
//! rows at least: a smaller mark is measured as in a progressive frame), the image is
//! measured per field: each field is
//! line-doubled (its missing rows the mean of the rows above and below, "bob"), the
//! candidates are found in each as in a progressive image, and each mark is the mean of
//! its two field measurements: the frame's mid time. Settled frames have no combed
//! component and keep the progressive path exactly.

use image::RgbImage;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::labelling::Segmentation;
use super::select::{Candidate, Candidates};
use super::{Blob, MarkerError, PixelUv};

/// A component whose fields' centroids are further apart than this in u (px, after its
/// slant is taken out), or than a row and this in v, is combed: 2.5× the 0.4 px that the
/// rows' sampling leaves between a still disc's fields.
pub const COMB_PX: f64 = 1.0;

/// The fewest rows of a component tested for combing: a disc of radius 6 px, the
/// smallest for which its fields' sampling is bounded by 0.4 px.
const MIN_COMBED_ROWS: u32 = 12;
/// The smallest area tested for combing, px: half a disc of radius 6 px.
const MIN_COMBED_AREA_PX: u64 = 56;

/// Whether frames are interlaced (`[vision] interlaced`: `"auto"`, `true` or `false`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Interlace {
    /// Look for combed marks on every image and measure those images per field.
    #[default]
    Auto,
    /// The frames are interlaced: every image is measured per field, settled or not.
    Always,
    /// Progressive frames: never look.
    Never,
}

impl Serialize for Interlace {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Interlace::Auto => s.serialize_str("auto"),
            Interlace::Always => s.serialize_bool(true),
            Interlace::Never => s.serialize_bool(false),
        }
    }
}

impl<'de> Deserialize<'de> for Interlace {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Interlace;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("\"auto\", true or false")
            }
            fn visit_bool<E: serde::de::Error>(self, b: bool) -> Result<Interlace, E> {
                Ok(if b { Interlace::Always } else { Interlace::Never })
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<Interlace, E> {
                match s {
                    "auto" => Ok(Interlace::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(s), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// Per component, the pixel count, Σu and Σv of its even rows and of its odd rows.
#[derive(Debug, Clone, Copy, Default)]
struct FieldSums {
    n: [f64; 2],
    su: [f64; 2],
    sv: [f64; 2],
}

/// For the marker classes 1 and 2 (target, end-effector), whether a component of that
/// class (of area `min_area_px`..=`max_area_px`) in `seg` is combed (see the module
/// documentation); one pass over the runs for both.
pub(super) fn combed_classes(seg: &Segmentation, (min_area_px, max_area_px): (u64, u64)) -> [bool; 2] {
    let classes = [1u8, 2];
    // The 0.4 px of a still disc's fields holds from a radius of 6 px (12 rows) on; a
    // smaller mark is measured as a progressive one.
    let counted = |label: usize| {
        let m = &seg.moments[label];
        classes.contains(&m.class)
            && (min_area_px.max(MIN_COMBED_AREA_PX)..=max_area_px).contains(&m.n)
            && m.max_y - m.min_y + 1 >= MIN_COMBED_ROWS
    };
    if !(1..seg.moments.len()).any(counted) {
        return [false, false];
    }
    let mut sums = vec![FieldSums::default(); seg.moments.len()];
    for (run, &label) in seg.runs.iter().zip(&seg.run_label) {
        let label = label as usize;
        if label >= sums.len() || !counted(label) {
            continue;
        }
        let f = (run.y % 2) as usize;
        let n = f64::from(run.x1 - run.x0);
        let s = &mut sums[label];
        s.n[f] += n;
        s.su[f] += n * (f64::from(run.x0) + f64::from(run.x1) - 1.0) / 2.0;
        s.sv[f] += n * f64::from(run.y);
    }
    let is_combed = |(label, s): (usize, &FieldSums)| {
        if s.n[0] < 1.0 || s.n[1] < 1.0 {
            return false;
        }
        let m = &seg.moments[label];
        let n = m.n as f64;
        let (mu, mv) = (m.sx as f64 / n, m.sy as f64 / n);
        let var_v = m.syy as f64 / n - mv * mv;
        let cov_uv = m.sxy as f64 / n - mu * mv;
        // The component's slant (regression of u on v), which moves the fields' u apart
        // by as much as their v differ.
        let slant = if var_v > 1e-9 { cov_uv / var_v } else { 0.0 };
        let du = s.su[1] / s.n[1] - s.su[0] / s.n[0];
        let dv = s.sv[1] / s.n[1] - s.sv[0] / s.n[0];
        // A still object's odd rows sit up to a row below its even ones (a bar of even
        // width: 1; a disc: ≤ 0.4), so 1 px of dv is the rows' sampling.
        let apart = (du - slant * dv).abs() > COMB_PX || dv.abs() > 1.0 + COMB_PX;
        // A combed mark is a disc in each field: its box is the disc's (of the
        // component's area) widened by the fields' offset, within a quarter of the
        // diameter (the rim's digitisation and the colour threshold). Irregular still
        // regions of a photograph whose fields happen to differ are not.
        let diameter = 2.0 * (n / std::f64::consts::PI).sqrt();
        let fits = |side: u32, offset: f64| (f64::from(side) - (diameter + offset.abs())).abs() <= 0.25 * diameter;
        apart && fits(m.max_x - m.min_x + 1, du) && fits(m.max_y - m.min_y + 1, dv)
    };
    let mut combed = [false, false];
    for (label, s) in sums.iter().enumerate() {
        let class = seg.moments[label].class;
        if let Some(k) = classes.iter().position(|&c| c == class)
            && !combed[k]
            && is_combed((label, s))
        {
            combed[k] = true;
        }
    }
    combed
}

/// Field `f` (0: the even rows, 1: the odd rows) of `image` at full height, its missing
/// rows the rounded mean of the field's rows above and below (the one there is, at the
/// top and bottom).
pub(super) fn bob_field(image: &RgbImage, f: u32) -> RgbImage {
    let (w, h) = image.dimensions();
    let stride = 3 * w as usize;
    let src = image.as_raw();
    let row = |y: u32| &src[y as usize * stride..(y as usize + 1) * stride];
    let mut out = vec![0u8; src.len()];
    for (y, dst) in out.chunks_exact_mut(stride.max(1)).enumerate() {
        let y = y as u32;
        if y % 2 == f % 2 {
            dst.copy_from_slice(row(y));
            continue;
        }
        match (y.checked_sub(1), (y + 1 < h).then_some(y + 1)) {
            (Some(a), Some(b)) => {
                for ((d, &p), &q) in dst.iter_mut().zip(row(a)).zip(row(b)) {
                    *d = (u16::from(p) + u16::from(q)).div_ceil(2) as u8;
                }
            }
            (Some(a), None) | (None, Some(a)) => dst.copy_from_slice(row(a)),
            (None, None) => dst.copy_from_slice(row(y)),
        }
    }
    RgbImage::from_raw(w, h, out).unwrap_or_else(|| image.clone())
}

/// The candidates of one class measured per field: each candidate of field 0 with the
/// nearest of field 1 within twice its radius, their mean (the frame's mid time); a
/// candidate seen in one field only is dropped. The error of the first field that has
/// none, else "not found" when none pairs.
pub(super) fn merge_fields(
    field0: Result<Candidates, MarkerError>,
    field1: Result<Candidates, MarkerError>,
) -> Result<Candidates, MarkerError> {
    let (a, b) = (field0?, field1?);
    let mut taken = vec![false; b.len()];
    let mut out = Candidates::new();
    for ca in &a {
        let reach = 2.0 * (f64::from(ca.blob.area_px) / std::f64::consts::PI).sqrt();
        let near = b
            .iter()
            .enumerate()
            .filter(|&(j, _)| !taken[j])
            .map(|(j, cb)| (j, distance(ca.blob.centroid, cb.blob.centroid)))
            .filter(|&(_, d)| d <= reach)
            .min_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((j, _)) = near {
            taken[j] = true;
            out.push(mean_candidate(ca, &b[j]));
        }
    }
    if out.is_empty() {
        Err(MarkerError::NotFound)
    } else {
        Ok(out)
    }
}

fn distance(a: PixelUv, b: PixelUv) -> f64 {
    (a.u - b.u).hypot(a.v - b.v)
}

/// One mark from its two field measurements: the mean centroid, area and score, the
/// union of the boxes, the lesser roundness and confidence.
fn mean_candidate(a: &Candidate, b: &Candidate) -> Candidate {
    let (x, y) = (&a.blob, &b.blob);
    Candidate {
        blob: Blob {
            centroid: PixelUv {
                u: (x.centroid.u + y.centroid.u) / 2.0,
                v: (x.centroid.v + y.centroid.v) / 2.0,
            },
            area_px: ((u64::from(x.area_px) + u64::from(y.area_px)) / 2) as u32,
            min_x: x.min_x.min(y.min_x),
            min_y: x.min_y.min(y.min_y),
            max_x: x.max_x.max(y.max_x),
            max_y: x.max_y.max(y.max_y),
            roundness: x.roundness.min(y.roundness),
            confidence: x.confidence.min(y.confidence),
        },
        score: (a.score + b.score) / 2.0,
    }
}
