//! The arcs of a subsampled-chroma window where nothing at full resolution tells the rim
//! from the background.
//!
//! With 4:2:0 chroma the soft edge is unmixed on luma ([`super::chroma::luma_alpha`]).
//! Where the rim's luma comes within [`super::chroma::MIN_LUMA_CONTRAST`] of the
//! background's (a yellow ball's rim, shaded from 160 to 66 grey levels, crosses a 110
//! background on two arcs; over a dark photograph its whole shaded half) only colour is
//! left, and the chroma is subsampled: spread over 3–4 px by the 2×2 means and the
//! decoder's upsampling, it reaches 1–2 px past the true edge, and the colour test
//! extends or shrinks the mask as far, depending on the phase of the 2×2 grid against
//! the edge. Clamped memberships on the one-pixel band then lose the part of the
//! marker's colour spread beyond it and count the background's spread into it.
//!
//! On those arcs (the band pixels whose luma contrast is too weak, grown by
//! [`OUTLINE_REACH_PX`] to cover the whole chroma transition and the mask's excursion)
//! the marker is a sphere, so its image is a disc: where the arcs are short (under
//! [`LINEAR_ZONE_SHARE`] of the band), each pixel's weight is its coverage by the disc
//! with the blob's own soft centroid and the radius of its soft area, iterated to the
//! fixed point ([`fill_with_disc`]); the arcs with luma contrast fix the disc, the weak
//! arcs follow it, with no noise and no dependence on the mask.
//!
//! Where the weak arcs are a large part of the rim (the yellow target's shaded half over
//! the dark `rocket` photograph: 0.41–0.46 of its band) that fixed point no longer pins
//! the centre along the zone's axis and keeps the starting (clamped) memberships' error,
//! 0.2–0.3 px. There every zone pixel, pure ones too, takes its RGB membership with a
//! free shading, unclamped, against a marker and a background colour from beyond the
//! zone ([`super::SoftEdge::zone_alpha`]). That membership is linear in the pixel's
//! colour, and both the 2×2 box mean and either upsampling (the centred triangle filter
//! or replication) keep the sum and the first moment of a linear quantity over a region
//! that holds the whole transition: the zone's Σα and Σα·x are those of the
//! full-resolution image, up to the within-block moments, which change sign with the
//! phase round the rim, and the coding noise (0.03–0.10 px on that target).

use super::{BAND_IN, BAND_OUT, HOLE, SoftEdge, Window};

/// Reach of the outline zone beyond the weak band pixels, pixels (chessboard): the chroma
/// transition is 3–4 px wide (±2 px about the edge), and the band pixels lie within 1 px
/// of the mask's boundary, itself up to 2 px past the true edge.
pub(super) const OUTLINE_REACH_PX: usize = 2;

/// The most fixed-point steps of [`fill_with_disc`]; each shrinks the centre's error by
/// about the zone's share of the rim (under a half), so 8 leave well under 0.01 of it.
const MAX_STEPS: usize = 8;

/// Change of the disc's centre, pixels, under which [`fill_with_disc`] stops.
const CENTRE_TOLERANCE_PX: f64 = 1e-4;

/// Least share of a window's band pixels without luma contrast for its zone to be
/// unmixed linearly ([`super::SoftEdge::zone_alpha`]) instead of following the disc
/// ([`fill_with_disc`]). The fill pins the centre along the zone's axis only through the
/// arcs outside it, and each fixed-point step shrinks the centre's error by about the
/// zone's share; a third keeps that factor, and the amplification 1/(1 − share) of the
/// fixed arcs' errors, at 1.5 or under. Measured shares (4:2:0 q85): the yellow mark over
/// the grey `cluttered-jpeg` background 0.17–0.23, the red one ≤ 0.22 (there the fill is
/// the better estimate: no noise; unmixed linearly, seed 3's red median went from 0.083
/// to 0.102 px); the yellow target over the dark `rocket` photograph 0.41–0.46, where the
/// fill kept 0.2 px of error and the linear unmixing leaves 0.06 px.
pub(super) const LINEAR_ZONE_SHARE: f64 = 1.0 / 3.0;

/// The outline zone of a window unmixed on luma: the window pixels within
/// [`OUTLINE_REACH_PX`] of a band pixel (holes apart) whose luma cannot be unmixed (too
/// little luma contrast, or no pure pixel of either kind nearby); `None` when every band
/// pixel has luma contrast. With it, the weak pixels' share of the band pixels.
pub(super) fn weak_luma_zone(win: &Window, kind: &[u8], edge: &SoftEdge<'_>) -> Option<(Vec<bool>, f64)> {
    let mut weak = vec![false; win.len()];
    let mut any = false;
    let (mut n_band, mut n_weak) = (0usize, 0usize);
    for y in win.y0..=win.y1 {
        for x in win.x0..=win.x1 {
            let i = win.idx(x, y);
            if !(kind[i] == BAND_IN || kind[i] == BAND_OUT) || edge.inside[i] == HOLE {
                continue;
            }
            n_band += 1;
            let p = edge.px[i];
            let on_luma = edge
                .references(x, y)
                .is_some_and(|refs| edge.luma_membership(x, y, &refs, p).is_some());
            if !on_luma {
                weak[i] = true;
                any = true;
                n_weak += 1;
            }
        }
    }
    any.then(|| {
        (
            dilate(&weak, win.ww, win.wh, OUTLINE_REACH_PX),
            n_weak as f64 / n_band as f64,
        )
    })
}

/// `mask` grown by `r` pixels (chessboard), row-major `ww` × `wh`, clamped to it.
fn dilate(mask: &[bool], ww: usize, wh: usize, r: usize) -> Vec<bool> {
    let mut rows = vec![false; mask.len()];
    for (src, dst) in mask.chunks_exact(ww).zip(rows.chunks_exact_mut(ww)) {
        for (c, d) in dst.iter_mut().enumerate() {
            *d = src[c.saturating_sub(r)..=(c + r).min(ww - 1)].iter().any(|&b| b);
        }
    }
    let mut out = vec![false; mask.len()];
    for row in 0..wh {
        for c in 0..ww {
            out[row * ww + c] = (row.saturating_sub(r)..=(row + r).min(wh - 1)).any(|rr| rows[rr * ww + c]);
        }
    }
    out
}

/// The weighted sums (Σw, Σw·x, Σw·y) of a blob whose `fixed` part is known and whose
/// `zone` pixels (x, y, starting weight) take their coverage by the disc of the blob's
/// own centroid Σw·(x, y)/Σw and radius √(Σw/π), to the fixed point.
pub(super) fn fill_with_disc(fixed: [f64; 3], zone: &[(f64, f64, f64)]) -> [f64; 3] {
    let with = |w: &dyn Fn(f64, f64, f64) -> f64| {
        zone.iter().fold(fixed, |[s, sx, sy], &(x, y, w0)| {
            let w = w(x, y, w0);
            [s + w, sx + w * x, sy + w * y]
        })
    };
    let mut sums = with(&|_, _, w0| w0);
    for _ in 0..MAX_STEPS {
        let [s, sx, sy] = sums;
        if s <= 0.0 {
            break;
        }
        let (cx, cy, r) = (sx / s, sy / s, (s / std::f64::consts::PI).sqrt());
        sums = with(&|x, y, _| disc_coverage(x - cx, y - cy, r));
        let [s2, sx2, sy2] = sums;
        if s2 <= 0.0 || (sx2 / s2 - cx).hypot(sy2 / s2 - cy) < CENTRE_TOLERANCE_PX {
            break;
        }
    }
    sums
}

/// The part of the unit pixel centred at (dx, dy) from a disc's centre that the disc of
/// radius `r` covers, the rim taken as straight across the pixel (a chord of length
/// ℓ ≤ √2 leaves out a sagitta of ℓ³/(12·r); round the rim, Σℓ = 2πr, they add under
/// π/3 px², alike on every side so that the centre does not move): the distribution of n·u over the pixel's
/// points u, n the rim's normal (|n_x|, |n_y|) = (a, b), is the trapezoid of the sum of
/// two uniform laws of widths a and b, and the part inside is its distribution function
/// at r − ρ.
fn disc_coverage(dx: f64, dy: f64, r: f64) -> f64 {
    let rho = dx.hypot(dy);
    if rho < 1e-9 {
        return if r >= std::f64::consts::FRAC_1_SQRT_2 { 1.0 } else { 0.0 };
    }
    let t = r - rho;
    let (p, q) = ((dx / rho).abs(), (dy / rho).abs());
    let (a, b) = if p >= q { (p, q) } else { (q, p) };
    let (lo, hi) = ((a - b) / 2.0, (a + b) / 2.0);
    if t <= -hi {
        0.0
    } else if t >= hi {
        1.0
    } else if b < 1e-9 || (-lo..=lo).contains(&t) {
        (t / a + 0.5).clamp(0.0, 1.0)
    } else if t < 0.0 {
        (t + hi).powi(2) / (2.0 * a * b)
    } else {
        1.0 - (hi - t).powi(2) / (2.0 * a * b)
    }
}

#[cfg(test)]
mod tests {
    use super::{dilate, disc_coverage};

    /// The coverage of every pixel, summed, is the disc's area, and its first moment is
    /// the disc's centre, at any sub-pixel position: the straight-rim approximation adds
    /// a sagitta of ℓ³/(12·r) ≤ 2ℓ/(12·r) per rim pixel crossed over a chord ℓ ≤ √2, with
    /// Σℓ = 2πr: under π/3 px² in all, alike round the rim.
    #[test]
    fn disc_coverage_sums_to_the_area_and_centres_on_the_centre() {
        for (r, cx, cy) in [
            (5.0, 0.0, 0.0),
            (10.3, 0.37, -0.21),
            (24.1, 0.5, 0.5),
            (16.6, -0.13, 0.44),
        ] {
            let n = (r as i32) + 3;
            let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
            for y in -n..=n {
                for x in -n..=n {
                    let w = disc_coverage(x as f64 - cx, y as f64 - cy, r);
                    assert!((0.0..=1.0).contains(&w));
                    s += w;
                    sx += w * x as f64;
                    sy += w * y as f64;
                }
            }
            let area = std::f64::consts::PI * r * r;
            assert!(
                (s - area).abs() < std::f64::consts::FRAC_PI_3,
                "r {r}: area {s} against {area}"
            );
            assert!((sx / s - cx).hypot(sy / s - cy) < 1e-3, "r {r}: centre off");
        }
        // a pixel cut in half by a straight rim through its centre, at any angle
        for deg in [0.0f64, 10.0, 30.0, 45.0, 60.0, 90.0] {
            let (s, c) = deg.to_radians().sin_cos();
            assert!((disc_coverage(100.0 * c, 100.0 * s, 100.0) - 0.5).abs() < 1e-9);
        }
    }

    #[test]
    fn dilation_grows_by_the_reach_and_stops_at_the_border() {
        let mut m = vec![false; 7 * 5];
        m[2 * 7 + 3] = true;
        let d = dilate(&m, 7, 5, 2);
        let n = d.iter().filter(|&&b| b).count();
        assert_eq!(n, 25);
        let mut m = vec![false; 7 * 5];
        m[0] = true;
        assert_eq!(dilate(&m, 7, 5, 2).iter().filter(|&&b| b).count(), 9);
    }
}
