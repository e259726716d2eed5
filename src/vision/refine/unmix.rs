//! The two-colour unmixing of a band pixel (in RGB with a free or a fixed shading), the
//! per-channel median of its reference colours, and the test of a textured background.

use super::PURE_OUT;
use super::chroma::luma;

/// The reference colours of one band pixel (see [`SoftEdge::references`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct References {
    /// The strongest pure-inside component pixel: the marker's colour up to shading.
    pub(super) c_in: [u8; 3],
    /// The nearest pure-inside component pixel: the marker's colour with the shading
    /// nearest the rim.
    pub(super) c_near: [u8; 3],
    /// The per-channel median of the pure-outside pixels: the local background.
    pub(super) c_out: [u8; 3],
    /// The first weakest (by class strength) pure-outside pixel.
    pub(super) c_weak: [u8; 3],
}

/// Per channel, the `k`-th smallest (from 0) of the colours `px` (at most
/// [`super::OUTS_CAPACITY`], fewer than 256): what `select_nth_unstable(k)` gives on each
/// channel's values, found by counting instead of moving them — the values per high
/// nibble, then, in the nibble holding rank `k`, per low nibble.
pub(super) fn kth_smallest_rgb(px: &[[u8; 3]], k: usize) -> [u8; 3] {
    let mut high = [[0u8; 16]; 3];
    for p in px {
        for (counts, &x) in high.iter_mut().zip(p) {
            counts[usize::from(x >> 4)] += 1;
        }
    }
    std::array::from_fn(|ch| {
        let (nibble, below) = rank_in(&high[ch], k);
        let mut low = [0u8; 16];
        for p in px {
            let x = p[ch];
            low[usize::from(x & 15)] += u8::from(usize::from(x >> 4) == nibble);
        }
        let (l, _) = rank_in(&low, k - below);
        (nibble << 4 | l) as u8
    })
}

/// The bin of `counts` holding rank `k` (from 0), and the count below that bin.
fn rank_in(counts: &[u8; 16], k: usize) -> (usize, usize) {
    let mut below = 0;
    for (bin, &c) in counts.iter().enumerate() {
        if below + usize::from(c) > k {
            return (bin, below);
        }
        below += usize::from(c);
    }
    (15, below)
}

/// Least part of the background colour orthogonal to the marker's, ‖c_out⊥‖ (levels),
/// for the unmixing with a free shading [`rgb_unmix`]: α is then read from that part
/// alone, with a noise of about σ/‖c_out⊥‖ per pixel (≈ 0.13 for σ = 2 levels), which the
/// hundred-odd band pixels of a rim average down to well under 0.02 px of centroid. A
/// relative test (the angle between the colours) would refuse a bright background of a
/// hue near the marker's (orange fur beside a yellow ball), where the free shading is
/// still well determined, and fall back to a model that takes the rim's shading for
/// membership.
pub(super) const MIN_ORTHOGONAL_CONTRAST: f64 = 16.0;

/// The least-squares (β, α) of `p` ≈ β·c_in + (1 − α)·c_out in RGB, unclamped; `None`
/// when the part of c_out orthogonal to c_in is under [`MIN_ORTHOGONAL_CONTRAST`].
pub(super) fn rgb_unmix(c_in: [u8; 3], c_out: [u8; 3], p: [u8; 3]) -> Option<(f64, f64)> {
    let f = |c: [u8; 3]| [c[0] as f64, c[1] as f64, c[2] as f64];
    let (c, o, p) = (f(c_in), f(c_out), f(p));
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (cc, co, oo) = (dot(&c, &c), dot(&c, &o), dot(&o, &o));
    let det = cc * oo - co * co;
    // ‖c_out⊥‖² = oo − co²/cc = det/cc
    if det.is_nan() || cc <= 0.0 || det < MIN_ORTHOGONAL_CONTRAST * MIN_ORTHOGONAL_CONTRAST * cc {
        return None;
    }
    let beta = (oo * dot(&c, &p) - co * dot(&o, &p)) / det;
    let gamma = (cc * dot(&o, &p) - co * dot(&c, &p)) / det;
    Some((beta, 1.0 - gamma))
}

/// Least RGB distance (levels) between a band pixel's marker and background colours for
/// the fixed-shading unmixing [`rgb_project`]: with σ ≈ 2 levels of noise per channel, α
/// is then good to about 0.1 per pixel.
pub(super) const MIN_RGB_CONTRAST: f64 = 30.0;

/// α of `p` on the segment from `c_out` to `c_in` in RGB (the unmixing with the shading
/// β held at 1; called with the nearest inside pixel as c_in, whose shading is nearest
/// the rim's), unclamped: what is left when the background has too little colour
/// orthogonal to the marker's for [`rgb_unmix`] (a dark or nearly grey-scaled copy of
/// it); `None` when their distance is under [`MIN_RGB_CONTRAST`].
pub(super) fn rgb_project(c_in: [u8; 3], c_out: [u8; 3], p: [u8; 3]) -> Option<f64> {
    let d: [f64; 3] = std::array::from_fn(|k| c_in[k] as f64 - c_out[k] as f64);
    let e: [f64; 3] = std::array::from_fn(|k| p[k] as f64 - c_out[k] as f64);
    let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    (dd >= MIN_RGB_CONTRAST * MIN_RGB_CONTRAST).then(|| (e[0] * d[0] + e[1] * d[1] + e[2] * d[2]) / dd)
}

/// Whether the window's background is textured beyond its noise: the robust spread
/// (1.4826 × the median absolute deviation) of the pure-outside pixels' luma exceeds
/// [`TEXTURE_LUMA_SPREAD`]. Then the luma unmixing reads Y_out on each band pixel's ray;
/// over a flat or mildly textured background the weakest pure-outside pixel of the
/// neighbourhood stands (as before 2026-12-24), whose luma is the background's within
/// its noise.
pub(super) fn background_is_textured(kind: &[u8], px: &[[u8; 3]]) -> bool {
    let mut y: Vec<f64> = kind
        .iter()
        .zip(px)
        .filter(|(k, _)| **k == PURE_OUT)
        .map(|(_, &p)| luma(p))
        .collect();
    if y.len() < 2 {
        return false;
    }
    let mid = y.len() / 2;
    let med = *y.select_nth_unstable_by(mid, f64::total_cmp).1;
    let mut dev: Vec<f64> = y.iter().map(|v| (v - med).abs()).collect();
    let mad = *dev.select_nth_unstable_by(mid, f64::total_cmp).1;
    1.4826 * mad > TEXTURE_LUMA_SPREAD
}

/// Luma spread (levels) of a background that counts as textured: 3σ_Y, with σ_Y ≈ 3 the
/// luma noise after q85 coding ([`chroma::MIN_LUMA_CONTRAST`]). The renderer's grey
/// background (110 ± 6, a slow texture, and noise) spreads by about 5.
const TEXTURE_LUMA_SPREAD: f64 = 9.0;

#[cfg(test)]
mod tests {
    use super::super::OUTS_CAPACITY;
    use super::kth_smallest_rgb;

    #[test]
    fn counted_ranks_match_select_nth_on_every_count_and_rank() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for trial in 0..3000 {
            let n = 1 + trial % OUTS_CAPACITY;
            // narrow spreads give ties (at either end of the range), wide ones spread out
            let (base, spread) = [(0u64, 2u64), (254, 2), (120, 16), (0, 256)][trial % 4];
            let px: Vec<[u8; 3]> = (0..n)
                .map(|_| std::array::from_fn(|_| ((base + next() % spread) % 256) as u8))
                .collect();
            for k in [0, (n - 1) / 2, n - 1] {
                let want: [u8; 3] = std::array::from_fn(|ch| {
                    let mut v: Vec<u8> = px.iter().map(|p| p[ch]).collect();
                    *v.select_nth_unstable(k).1
                });
                assert_eq!(kth_smallest_rgb(&px, k), want, "n {n}, k {k}");
            }
        }
    }
}
