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
//! every pixel, pure ones too, takes its RGB membership with a free shading, unclamped,
//! against a marker and a background colour from beyond the zone
//! ([`super::SoftEdge::zone_alpha`]). That membership is linear in the pixel's colour,
//! and both the 2×2 box mean and either upsampling (the centred triangle filter or
//! replication) keep the sum and the first moment of a linear quantity over a region
//! that holds the whole transition: the zone's Σα and Σα·x are those of the
//! full-resolution image, up to the within-block moments, which change sign with the
//! phase round the rim, and the coding noise.
//!
//! Until 2026-12-24 the zone followed the disc of the blob's own centroid and soft area
//! (a fixed point). That holds where the zone is a short arc; where it is half the rim
//! (the yellow target's shaded half over the dark `rocket` photograph) the fixed point
//! does not pin the centre along the zone's axis, which kept the starting (clamped)
//! memberships' error: 0.2–0.3 px, against 0.03–0.10 px now.

use super::{BAND_IN, BAND_OUT, HOLE, SoftEdge, Window};

/// Reach of the outline zone beyond the weak band pixels, pixels (chessboard): the chroma
/// transition is 3–4 px wide (±2 px about the edge), and the band pixels lie within 1 px
/// of the mask's boundary, itself up to 2 px past the true edge.
pub(super) const OUTLINE_REACH_PX: usize = 2;

/// The outline zone of a window unmixed on luma: the window pixels within
/// [`OUTLINE_REACH_PX`] of a band pixel (holes apart) whose luma cannot be unmixed (too
/// little luma contrast, or no pure pixel of either kind nearby); `None` when every band
/// pixel has luma contrast.
pub(super) fn weak_luma_zone(win: &Window, kind: &[u8], edge: &SoftEdge<'_>) -> Option<Vec<bool>> {
    let mut weak = vec![false; win.len()];
    let mut any = false;
    for y in win.y0..=win.y1 {
        for x in win.x0..=win.x1 {
            let i = win.idx(x, y);
            if !(kind[i] == BAND_IN || kind[i] == BAND_OUT) || edge.inside[i] == HOLE {
                continue;
            }
            let p = edge.px[i];
            let on_luma = edge
                .references(x, y)
                .is_some_and(|refs| edge.luma_membership(x, y, &refs, p).is_some());
            if !on_luma {
                weak[i] = true;
                any = true;
            }
        }
    }
    any.then(|| dilate(&weak, win.ww, win.wh, OUTLINE_REACH_PX))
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

#[cfg(test)]
mod tests {
    use super::dilate;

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
