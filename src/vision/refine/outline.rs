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
//! the marker is a sphere, so its image is an ellipse (a disc on the optical axis, on
//! square pixels): where the arcs are short (under [`LINEAR_ZONE_SHARE`] of the band),
//! each pixel's weight is its coverage by the ellipse with the blob's own soft centroid,
//! the shape of its second moments and its soft area, iterated to the fixed point
//! ([`fill_with_ellipse`]); the arcs with luma contrast fix the ellipse, the weak arcs
//! follow it, with no noise and no dependence on the mask.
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

/// The most fixed-point steps of [`fill_with_ellipse`]; each shrinks the centre's error by
/// about the zone's share of the rim (under a half), so 8 leave well under 0.01 of it.
const MAX_STEPS: usize = 8;

/// Change of the ellipse's centre, pixels, under which [`fill_with_ellipse`] stops.
const CENTRE_TOLERANCE_PX: f64 = 1e-4;

/// Least share of a window's band pixels without luma contrast for its zone to be
/// unmixed linearly ([`super::SoftEdge::zone_alpha`]) instead of following the ellipse
/// ([`fill_with_ellipse`]). The fill pins the centre along the zone's axis only through the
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

/// The weighted sums (Σw, Σw·x, Σw·y) of a blob whose `fixed` part is known, as (Σw,
/// Σw·x, Σw·y, Σw·x², Σw·xy, Σw·y²), and whose `zone` pixels (x, y, starting weight)
/// take their coverage by an ellipse: of the shape of the blob's second moments with the
/// starting weights ([`Ellipse::of_moments`], held), of the blob's own soft centroid and
/// soft area, iterated to the fixed point as the centroid and the area move.
///
/// A sphere's image is a disc only on the optical axis: off it, perspective stretches it
/// along the line to the principal point by 1/cos θ (θ the ray's angle off the axis: 3 %
/// at 260 px from the centre of a 1000 px focal length), and non-square pixels stretch
/// it along v by kv/ku (9 % on PAL frames). A disc of the same area overfills the short
/// axis by about r·(√(a/b) − 1) and underfills the long one. Filled over a weak arc on
/// the short side (the lit upper left of the red mark over the `rocket` photograph at the
/// start of `same-hue-jpeg`) it pulled the centroid 0.13–0.2 px towards the arc, and on
/// PAL frames the yellow target's right-view centroid 0.25 px (0.13 px of disparity, 2 mm
/// of r_pq at 1.5 m). The shape is taken once, from the starting weights, whose error is
/// a pixel of the mask's excursion over a third of the rim at most; iterated with the
/// centre and area, it would be pinned only weakly (an arc short of the rim trades its
/// weight between the centre and the axis along it: steps shrank the error by 5 %, and
/// the fixed arcs' noise came back amplified twentyfold).
pub(super) fn fill_with_ellipse(fixed: [f64; 6], zone: &[(f64, f64, f64)]) -> [f64; 3] {
    let start = zone_sums(fixed, zone, |_, _, w0| w0);
    match Ellipse::of_moments(&start) {
        Some(e) => fill_with_shape(fixed, zone, start, e.shape()),
        None => [start[0], start[1], start[2]],
    }
}

/// The sums of [`fill_with_ellipse`] with the ellipse's shape S⁻¹ (determinant 1) given.
/// `start` is `fixed` with the zone's starting weights.
fn fill_with_shape(fixed: [f64; 6], zone: &[(f64, f64, f64)], start: [f64; 6], shape: [f64; 3]) -> [f64; 3] {
    let mut sums = start;
    for _ in 0..MAX_STEPS {
        let [s, sx, sy, ..] = sums;
        if s <= 0.0 {
            break;
        }
        let e = Ellipse::with_shape(sx / s, sy / s, shape, s);
        sums = zone_sums(fixed, zone, |x, y, _| e.coverage(x, y));
        let [s2, sx2, sy2, ..] = sums;
        if s2 <= 0.0 || (sx2 / s2 - e.cx).hypot(sy2 / s2 - e.cy) < CENTRE_TOLERANCE_PX {
            break;
        }
    }
    [sums[0], sums[1], sums[2]]
}

/// `fixed` plus the sums over the `zone` pixels (x, y, starting weight) of the weights
/// `w(x, y, starting weight)`.
fn zone_sums(fixed: [f64; 6], zone: &[(f64, f64, f64)], w: impl Fn(f64, f64, f64) -> f64) -> [f64; 6] {
    zone.iter().fold(fixed, |[s, sx, sy, sxx, sxy, syy], &(x, y, w0)| {
        let w = w(x, y, w0);
        [
            s + w,
            sx + w * x,
            sy + w * y,
            sxx + w * x * x,
            sxy + w * x * y,
            syy + w * y * y,
        ]
    })
}

/// The largest ratio of the axes of a zone's ellipse ([`fill_with_ellipse`]): a sphere
/// 35° off the axis on PAL pixels is stretched 1.22 × 1.09 = 1.33; moments more
/// elongated than this are not a sphere's image, and the fill takes the disc instead.
const MAX_AXIS_RATIO: f64 = 1.4;

/// The region a blob's zone pixels are filled with: {d : dᵀ S⁻¹ d ≤ R²}, d the offset
/// from the centre, S of determinant 1 (the shape), πR² the area.
struct Ellipse {
    cx: f64,
    cy: f64,
    /// S⁻¹ / R² (symmetric: xx, xy, yy).
    m: [f64; 3],
}

impl Ellipse {
    /// The ellipse of the weighted sums (Σw, Σw·x, Σw·y, Σw·x², Σw·xy, Σw·y²): their
    /// centroid, the shape of their covariance (each pixel's own 1/12 added: the sums are
    /// over pixel centres), and the area Σw; a disc of that area when the covariance is
    /// degenerate or more elongated than [`MAX_AXIS_RATIO`]. `None` for no weight.
    fn of_moments(&[s, sx, sy, sxx, sxy, syy]: &[f64; 6]) -> Option<Self> {
        if s <= 0.0 {
            return None;
        }
        let (cx, cy) = (sx / s, sy / s);
        let cxx = sxx / s - cx * cx + 1.0 / 12.0;
        let cxy = sxy / s - cx * cy;
        let cyy = syy / s - cy * cy + 1.0 / 12.0;
        let det = cxx * cyy - cxy * cxy;
        let r2 = s / std::f64::consts::PI;
        let disc = Self {
            cx,
            cy,
            m: [1.0 / r2, 0.0, 1.0 / r2],
        };
        if !(det > 0.0 && cxx > 0.0) {
            return Some(disc);
        }
        // Eigenvalues of the covariance, for the axis ratio √(λ₁/λ₂).
        let (half_trace, gap) = ((cxx + cyy) / 2.0, ((cxx - cyy) / 2.0).hypot(cxy));
        let ratio2 = (half_trace + gap) / (half_trace - gap);
        if !(ratio2.is_finite() && ratio2 <= MAX_AXIS_RATIO * MAX_AXIS_RATIO) {
            return Some(disc);
        }
        // S = C/√det C, S⁻¹ = adj(C)/√det C.
        let k = det.sqrt() / det / r2;
        Some(Self {
            cx,
            cy,
            m: [cyy * k, -cxy * k, cxx * k],
        })
    }

    /// The shape S⁻¹ (determinant 1) of the ellipse: M scaled to determinant 1.
    fn shape(&self) -> [f64; 3] {
        let [mxx, mxy, myy] = self.m;
        let k = 1.0 / (mxx * myy - mxy * mxy).sqrt();
        [mxx * k, mxy * k, myy * k]
    }

    /// The ellipse of centre (cx, cy), shape S⁻¹ = `shape` (determinant 1) and area `area`.
    fn with_shape(cx: f64, cy: f64, shape: [f64; 3], area: f64) -> Self {
        let r2 = area / std::f64::consts::PI;
        Self {
            cx,
            cy,
            m: shape.map(|v| v / r2),
        }
    }

    /// The part of the unit pixel centred at (x, y) inside the ellipse, its rim taken as
    /// straight across the pixel: at the signed distance t = (1 − q)/|∇q| from it along
    /// the normal ∇q/|∇q|, q(d) = √(dᵀ M d) ([`half_plane_coverage`]).
    fn coverage(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.cx, y - self.cy);
        let [mxx, mxy, myy] = self.m;
        let (gx, gy) = (mxx * dx + mxy * dy, mxy * dx + myy * dy);
        let q = (dx * gx + dy * gy).max(0.0).sqrt();
        if q < 1e-9 {
            // the centre: inside unless the ellipse is under a pixel across
            return if 1.0 / mxx.max(myy).sqrt() >= std::f64::consts::FRAC_1_SQRT_2 {
                1.0
            } else {
                0.0
            };
        }
        // ∇q = M d / q
        let g = gx.hypot(gy) / q;
        half_plane_coverage((1.0 - q) / g, gx, gy)
    }
}

/// The part of a unit pixel on the inner side of a straight rim at signed distance `t`
/// from its centre (positive inside), the rim's normal along (nx, ny) (any length): the
/// distribution of n·u over the pixel's points u, (|n_x|, |n_y|) = (a, b) normalised, is
/// the trapezoid of the sum of two uniform laws of widths a and b, and the part inside
/// is its distribution function at t. On a disc of radius r (t = r − ρ) the chords
/// leave out a sagitta of ℓ³/(12·r) each (ℓ ≤ √2), Σℓ = 2πr: under π/3 px² in all,
/// alike round the rim, so that the centre does not move.
fn half_plane_coverage(t: f64, nx: f64, ny: f64) -> f64 {
    let n = nx.hypot(ny);
    if n < 1e-12 {
        return if t >= 0.0 { 1.0 } else { 0.0 };
    }
    let (p, q) = ((nx / n).abs(), (ny / n).abs());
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
    use super::{Ellipse, dilate, fill_with_ellipse, fill_with_shape, half_plane_coverage, zone_sums};

    /// The ellipse {d : dᵀ M d ≤ 1} of semi-axes (a, b), the a axis at `deg` from u.
    fn ellipse(cx: f64, cy: f64, a: f64, b: f64, deg: f64) -> Ellipse {
        let (s, c) = deg.to_radians().sin_cos();
        let (ia, ib) = (1.0 / (a * a), 1.0 / (b * b));
        Ellipse {
            cx,
            cy,
            m: [c * c * ia + s * s * ib, c * s * (ia - ib), s * s * ia + c * c * ib],
        }
    }

    /// The sums (Σw, Σw·x, Σw·y, Σw·x², Σw·xy, Σw·y²) of the coverage of `e` over the
    /// pixels of a square of half-width `n` about the origin, and the pixels themselves.
    fn sums_of(e: &Ellipse, n: i32) -> ([f64; 6], Vec<(f64, f64, f64)>) {
        let mut sums = [0.0; 6];
        let mut px = Vec::new();
        for y in -n..=n {
            for x in -n..=n {
                let (fx, fy) = (x as f64, y as f64);
                let w = e.coverage(fx, fy);
                assert!((0.0..=1.0).contains(&w));
                for (k, v) in [1.0, fx, fy, fx * fx, fx * fy, fy * fy].into_iter().enumerate() {
                    sums[k] += w * v;
                }
                px.push((fx, fy, w));
            }
        }
        (sums, px)
    }

    /// The coverage of every pixel, summed, is the ellipse's area, its first moment the
    /// ellipse's centre, at any sub-pixel position and orientation (discs among them): the
    /// straight-rim approximation adds a sagitta of ℓ³/(12·ρ) per rim pixel crossed over a
    /// chord ℓ ≤ √2, ρ the rim's radius of curvature (b²/a at the least), alike on opposite
    /// sides; and the ellipse of those sums ([`Ellipse::of_moments`]) is the ellipse.
    #[test]
    fn ellipse_coverage_sums_to_the_area_and_centres_on_the_centre() {
        for (a, b, deg, cx, cy) in [
            (5.0, 5.0, 0.0, 0.0, 0.0),
            (10.3, 10.3, 0.0, 0.37, -0.21),
            (24.1, 24.1, 0.0, 0.5, 0.5),
            (18.6, 18.0, 28.0, -0.13, 0.44),
            (19.6, 18.0, 90.0, 0.21, -0.4),
            (14.0, 11.0, -61.0, -0.45, 0.08),
        ] {
            let e = ellipse(cx, cy, a, b, deg);
            let (sums, _) = sums_of(&e, (a as i32) + 3);
            let area = std::f64::consts::PI * a * b;
            let curvature_radius = b * b / a;
            let perimeter = std::f64::consts::PI * (a + b);
            let sagittae = perimeter * 2.0 / (12.0 * curvature_radius);
            assert!(
                (sums[0] - area).abs() < sagittae,
                "{a}×{b}: area {} against {area}",
                sums[0]
            );
            let (mx, my) = (sums[1] / sums[0], sums[2] / sums[0]);
            assert!(
                (mx - cx).hypot(my - cy) < 1e-3,
                "{a}×{b} at {deg}°: centre ({mx}, {my})"
            );
            let found = Ellipse::of_moments(&sums).expect("an ellipse");
            let probe = |e: &Ellipse, x: f64, y: f64| e.coverage(x, y);
            for (x, y) in [(a * 0.9, 0.0), (0.0, b * 0.95), (a * 0.7, b * 0.7), (-a, 0.3)] {
                let (want, got) = (probe(&e, x, y), probe(&found, x, y));
                assert!(
                    (want - got).abs() < 0.05,
                    "{a}×{b} at {deg}°: coverage at ({x}, {y}) {got} against {want}"
                );
            }
        }
        // a pixel cut in half by a straight rim through its centre, at any angle
        for deg in [0.0f64, 10.0, 30.0, 45.0, 60.0, 90.0] {
            let (s, c) = deg.to_radians().sin_cos();
            assert!((half_plane_coverage(0.0, c, s) - 0.5).abs() < 1e-9);
        }
    }

    /// A sphere's image off the axis (an ellipse 3.3 % long towards the principal point,
    /// what perspective gives 260 px from it at a 1000 px focal length; 9 % along v, PAL
    /// pixels) whose weak arc on a short-axis side starts from the binary mask (what the
    /// clamped memberships are when no colour can be unmixed): the fill puts its centroid
    /// within 0.05 px of the ellipse's centre, where a disc of the same area (the fill
    /// before) is off by 0.3 px or more from the same start, and still from the exact
    /// weights. A mask a pixel out along the whole arc (its shape then taken from it) is
    /// 0.4 px off, as the disc is (0.24–0.91 px): the shape is held, not fitted.
    #[test]
    fn the_fill_follows_an_elongated_image() {
        for (a, b, deg) in [(18.6, 18.0, 152.0), (16.0, 17.5, 0.0)] {
            let e = ellipse(0.23, -0.17, a, b, deg);
            let (_, px) = sums_of(&e, 24);
            // the weak arc: the rim's pixels within 60° of the short axis, on one side
            let short = (deg + 90.0).to_radians();
            let in_zone = |x: f64, y: f64| {
                let (dx, dy) = (x - e.cx, y - e.cy);
                let r = dx.hypot(dy);
                let cos = (dx * short.cos() + dy * short.sin()) / r.max(1e-9);
                (r - a.min(b)).abs() < 3.0 && cos > 0.5
            };
            let mut fixed = [0.0; 6];
            let mut zone_true = Vec::new();
            for &(x, y, w) in &px {
                if in_zone(x, y) {
                    zone_true.push((x, y, w));
                } else {
                    for (k, v) in [1.0, x, y, x * x, x * y, y * y].into_iter().enumerate() {
                        fixed[k] += w * v;
                    }
                }
            }
            assert!(zone_true.len() > 20);
            let binary: Vec<_> = zone_true
                .iter()
                .map(|&(x, y, w)| (x, y, f64::from(u8::from(w >= 0.5))))
                .collect();
            let off = |[s, sx, sy]: [f64; 3]| (sx / s - e.cx).hypot(sy / s - e.cy);
            let ellipse_err = off(fill_with_ellipse(fixed, &binary));
            assert!(
                ellipse_err < 0.05,
                "{a}×{b} at {deg}°: the ellipse {ellipse_err:.3} px off"
            );
            for (what, zone) in [("binary", &binary), ("exact", &zone_true)] {
                let start = zone_sums(fixed, zone, |_, _, w0| w0);
                let disc_err = off(fill_with_shape(fixed, zone, start, [1.0, 0.0, 1.0]));
                assert!(
                    disc_err > 0.3,
                    "{a}×{b}: the disc from the {what} start only {disc_err:.3} px off"
                );
            }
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
