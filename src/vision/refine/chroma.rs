//! The chroma side of the soft edges: luma and chroma of a pixel, memberships on luma or
//! chroma alone, and the three tests that choose the unmixing of a window (is its chroma
//! subsampled; does it carry white sensor noise; does its chroma show the 2×2 grid).

use super::{BAND_IN, BAND_OUT, HOLE, PURE_OUT, References, SoftEdge, Window};

/// Least luma contrast between a band pixel's marker and background colours, grey
/// levels, for luma unmixing: the luma noise (σ ≈ 1.3 for σ = 2 per channel, plus about
/// as much from q85 quantisation) is then at most ≈ 0.1 of the contrast per pixel.
pub(super) const MIN_LUMA_CONTRAST: f64 = 20.0;

/// Least chroma contrast (‖ΔCb, ΔCr‖, levels) for a band pixel to count in the test of
/// subsampled chroma.
const MIN_CHROMA_CONTRAST: f64 = 20.0;

/// Band pixels with both contrasts needed before the test of subsampled chroma decides.
const MIN_TEST_PIXELS: usize = 12;

/// Pure-inside pixels needed before the noise test decides.
const MIN_INTERIOR_PIXELS: usize = 24;

/// Least median luma roughness (|ΔΔY|, grey levels) for the noise test.
const MIN_LUMA_ROUGHNESS: f64 = 0.5;

/// Chroma roughness over luma roughness at or above which chroma noise is taken as
/// independent per pixel (see [`chroma_noise_is_white`]): between the JPEG windows'
/// ≤ 1.15 (4:2:0) and the lossless ones' ≥ 1.31 seen on the rendered markers.
const WHITE_CHROMA_NOISE_RATIO: f64 = 1.25;

/// Chroma fuzz over luma fuzz above which the chroma is taken as subsampled. With the
/// memberships measured against the nearest pure-inside pixel (the rim's own shading,
/// see [`chroma_is_subsampled`]) the ratio was, over every window of a run (seed 0 of
/// the rendered scenarios, the bundled fixtures): 0.9–1.5 on the noise-free PNG fixtures,
/// 0.8–1.6 on `photo-chelsea` (PNG), 1.0–1.9 with 4:4:4 q85 JPEG (7 of 428 windows above
/// the threshold), and 1.7–3.2 with 4:2:0 at q60, q85 and q95 (1 of 1332 windows under
/// it): a 2×2 box mean upsampled by a triangle filter turns a one-pixel chroma step into
/// ramps of 0.125–0.375 per pixel.
const FUZZ_RATIO_SUBSAMPLED: f64 = 1.75;

/// JPEG's luma Y of an RGB pixel (ITU-R BT.601 weights, as JFIF), grey levels.
pub(super) fn luma(p: [u8; 3]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// JPEG's chroma (Cb, Cr) of an RGB pixel (JFIF), levels about 0.
pub(super) fn chroma(p: [u8; 3]) -> [f64; 2] {
    let (r, g, b) = (p[0] as f64, p[1] as f64, p[2] as f64);
    [
        -0.168736 * r - 0.331264 * g + 0.5 * b,
        0.5 * r - 0.418688 * g - 0.081312 * b,
    ]
}

/// α of `p` between `c_in` and `c_out` on luma alone, clamped to [0, 1]; `None` when
/// their luma contrast is under [`MIN_LUMA_CONTRAST`].
pub(super) fn luma_alpha(c_in: [u8; 3], c_out: [u8; 3], p: [u8; 3]) -> Option<f64> {
    luma_alpha_of(luma(c_in), luma(c_out), p)
}

/// α of `p` between the lumas `yi` (marker) and `yo` (background), clamped to [0, 1];
/// `None` when their contrast is under [`MIN_LUMA_CONTRAST`].
pub(super) fn luma_alpha_of(yi: f64, yo: f64, p: [u8; 3]) -> Option<f64> {
    ((yi - yo).abs() >= MIN_LUMA_CONTRAST).then(|| ((luma(p) - yo) / (yi - yo)).clamp(0.0, 1.0))
}

/// α of `p` between `c_in` and `c_out` on chroma alone (the projection of its (Cb, Cr)
/// on the segment between theirs), clamped to [0, 1]; `None` when their chroma contrast
/// is under [`MIN_CHROMA_CONTRAST`].
fn chroma_alpha(c_in: [u8; 3], c_out: [u8; 3], p: [u8; 3]) -> Option<f64> {
    let (ci, co, cp) = (chroma(c_in), chroma(c_out), chroma(p));
    let d = [ci[0] - co[0], ci[1] - co[1]];
    let dd = d[0] * d[0] + d[1] * d[1];
    (dd >= MIN_CHROMA_CONTRAST * MIN_CHROMA_CONTRAST)
        .then(|| (((cp[0] - co[0]) * d[0] + (cp[1] - co[1]) * d[1]) / dd).clamp(0.0, 1.0))
}

/// Whether the window's chroma has a lower resolution than its luma (4:2:0 or 4:2:2
/// JPEG): over the band pixels (holes apart) whose marker and background differ in
/// both luma and chroma, the fuzz Σ 4α(1 − α) of the chroma memberships exceeds
/// [`FUZZ_RATIO_SUBSAMPLED`] times that of the luma ones. Noise raises the luma fuzz,
/// so a noisy or low-contrast window keeps the RGB unmixing; too few such pixels
/// (under [`MIN_TEST_PIXELS`]) say no.
///
/// Both memberships are taken against the nearest pure-inside pixel, as the luma
/// unmixing does: against the strongest (the lit side's), the shaded rim of a red mark
/// on grey, whose chroma falls with its brightness while its luma, under the grey's,
/// clamps at full membership, looked subsampled on noise-free lossless frames (ratio up
/// to 2.3 on `fixtures/distortion`), and unmixing it on luma moved the centroid by
/// 0.05–0.07 px.
pub(super) fn chroma_is_subsampled(win: &Window, kind: &[u8], edge: &SoftEdge<'_>) -> bool {
    let (mut fuzz_y, mut fuzz_c, mut n) = (0.0f64, 0.0f64, 0usize);
    for y in win.y0..=win.y1 {
        for x in win.x0..=win.x1 {
            let i = win.idx(x, y);
            if !(kind[i] == BAND_IN || kind[i] == BAND_OUT) || edge.inside[i] == HOLE {
                continue;
            }
            // the 5×5 and the weakest outside pixel, as the luma unmixing it decides for
            let Some(References {
                c_near: ci, c_weak: co, ..
            }) = edge.references_5x5(x, y)
            else {
                continue;
            };
            let p = edge.px[i];
            if let (Some(ay), Some(ac)) = (luma_alpha(ci, co, p), chroma_alpha(ci, co, p)) {
                fuzz_y += 4.0 * ay * (1.0 - ay);
                fuzz_c += 4.0 * ac * (1.0 - ac);
                n += 1;
            }
        }
    }
    n >= MIN_TEST_PIXELS && fuzz_c > FUZZ_RATIO_SUBSAMPLED * fuzz_y
}

/// Whether the window carries sensor noise independent per pixel in chroma as in luma
/// (a lossless image straight from a renderer or a 3-chip camera): along the rows of
/// the window's pure-outside pixels (the background around the marker, three in a row),
/// the median of the second difference's magnitude in chroma ‖ΔΔ(Cb, Cr)‖ is at least
/// [`WHITE_CHROMA_NOISE_RATIO`] times that in luma |ΔΔY|. (Until 2026-12-21 this said
/// the marker's pure-inside pixels; the code has always read the background's, and the
/// thresholds were measured so.)
///
/// Noise independent per pixel and channel gives a ratio near 1.65 (σ_Y ≈ 0.67σ,
/// σ_Cb ≈ σ_Cr ≈ 0.64σ; the medians of a half-normal and of a Rayleigh law). JPEG
/// coding smooths chroma more than luma: 0.6–1.3 on the rendered markers at q85, 4:4:4
/// or 4:2:0. Such a window keeps the RGB unmixing whatever [`chroma_is_subsampled`]
/// says; a window too small (under [`MIN_INTERIOR_PIXELS`]) or without luma noise (a
/// median under [`MIN_LUMA_ROUGHNESS`]) leaves the decision to it.
pub(super) fn chroma_noise_is_white(win: &Window, kind: &[u8], edge: &SoftEdge<'_>) -> bool {
    let interior = |i: usize| kind[i] == PURE_OUT;
    // Luma and chroma of each pixel that can enter a triple, once (each enters up to 3).
    let ycc: Vec<[f64; 3]> = (0..win.len())
        .map(|i| {
            if interior(i) {
                let p = edge.px[i];
                let c = chroma(p);
                [luma(p), c[0], c[1]]
            } else {
                [0.0; 3]
            }
        })
        .collect();
    let (mut dy, mut dc) = (Vec::with_capacity(win.len()), Vec::with_capacity(win.len()));
    for r in 0..win.wh {
        for c in 1..win.ww.saturating_sub(1) {
            let i = r * win.ww + c;
            if !(interior(i - 1) && interior(i) && interior(i + 1)) {
                continue;
            }
            let (a, b, d) = (ycc[i - 1], ycc[i], ycc[i + 1]);
            dy.push((a[0] - 2.0 * b[0] + d[0]).abs());
            let (cb, cr) = (a[1] - 2.0 * b[1] + d[1], a[2] - 2.0 * b[2] + d[2]);
            dc.push(cb * cb + cr * cr);
        }
    }
    if dy.len() < MIN_INTERIOR_PIXELS {
        return false;
    }
    // The median of ‖ΔΔ(Cb, Cr)‖ is the root of the median squared norm (same order).
    let (my, mc) = (median(&mut dy), median(&mut dc).sqrt());
    my >= MIN_LUMA_ROUGHNESS && mc >= WHITE_CHROMA_NOISE_RATIO * my
}

/// Least ratio of the chroma roughness at the two phases of the 2×2 grid for
/// [`chroma_shows_the_2x2_grid`] (the root of the ratio of the energies). Without a grid
/// the two phases are alike but for which rim crossings fall on which: a disc of radius
/// r crosses about 8r rows and columns, each crossing's energy on one phase or the other,
/// so the energy ratio strays from 1 by about ±2/√(8r) (±0.22 at r = 10), and its root by
/// half that; 1.5 is 4.5 such deviations at r = 10. Measured on the `same-hue-jpeg` scene
/// (seed 0, first frame): 1.01–1.03 on its windows lossless, 2.0–3.2 at 4:2:0 q85.
const GRID_RATIO_SUBSAMPLED: f64 = 1.5;

/// Whether the window's chroma carries the 2×2 grid of subsampled chroma, whatever the
/// background's texture. Decoders rebuild full-resolution chroma from the grid's values:
/// a centred triangle filter (zune-jpeg's, libjpeg's "fancy" upsampling) puts each
/// output pair (2k, 2k + 1) at ¾ of its own grid value and ¼ of the next one's, so the
/// third difference c(2k − 1) − 3c(2k) + 3c(2k + 1) − c(2k + 2) vanishes for every k
/// (up to rounding) while the one at the other phase does not; replication makes the
/// first difference within each pair vanish. Over every run of four (two) pixels of the
/// window along rows and columns (absolute image parity: the grid starts at the image's
/// origin), the chroma energy ‖ΔCb, ΔCr‖² of each difference is summed per phase; the
/// grid shows when, for either difference, the larger sum's root exceeds the smaller's
/// by [`GRID_RATIO_SUBSAMPLED`]. The marker's own rim dominates the sums, so a textured
/// background (which [`chroma_noise_is_white`] can take for white noise: median ratio
/// 1.3–1.5 over the `rocket` photograph at 4:2:0 q85) does not hide it.
pub(super) fn chroma_shows_the_2x2_grid(win: &Window, edge: &SoftEdge<'_>) -> bool {
    let c: Vec<[f64; 2]> = edge.px.iter().map(|&p| chroma(p)).collect();
    let energy = |a: [f64; 2]| a[0] * a[0] + a[1] * a[1];
    let d1 = |a: [f64; 2], b: [f64; 2]| [b[0] - a[0], b[1] - a[1]];
    let d3 = |a: [f64; 2], b: [f64; 2], e: [f64; 2], f: [f64; 2]| [0, 1].map(|k| f[k] - 3.0 * e[k] + 3.0 * b[k] - a[k]);
    let (mut e1, mut e3) = ([0.0f64; 2], [0.0f64; 2]);
    // along rows (phase: the first pixel's column parity), then along columns (row parity)
    for (len, step, outer, inner, origin) in [
        (win.ww, 1, win.wh, win.ww, win.x0 as usize),
        (win.wh, win.ww, win.ww, 1, win.y0 as usize),
    ] {
        for o in 0..outer {
            let base = o * inner;
            for t in 0..len.saturating_sub(1) {
                let i = base + t * step;
                let phase = (origin + t) % 2;
                e1[phase] += energy(d1(c[i], c[i + step]));
                if t + 3 < len {
                    e3[phase] += energy(d3(c[i], c[i + step], c[i + 2 * step], c[i + 3 * step]));
                }
            }
        }
    }
    let shows = |e: [f64; 2]| {
        let (lo, hi) = (e[0].min(e[1]), e[0].max(e[1]));
        hi > 0.0 && hi >= GRID_RATIO_SUBSAMPLED * GRID_RATIO_SUBSAMPLED * lo
    };
    shows(e1) || shows(e3)
}

/// The median of a non-empty slice (reordered).
fn median(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}
