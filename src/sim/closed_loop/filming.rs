//! Where a move in transit is filmed: the positions of an interlaced frame's two fields
//! and of each exposure's samples (motion blur), shared by `simulate --render` and
//! `plant`.

use nalgebra::Vector3;

/// Where an interlaced frame's two fields film a move from `from` to `to` on the
/// `filmed`-th (0-based) of its `transit_frames` frames in transit: a quarter of a frame's
/// way (half a field period, 10 ms at 25 Hz) before and after the frame's mid time, at
/// (filmed + 1)/(transit_frames + 1) of the way.
pub fn field_positions(
    from: Vector3<f64>,
    to: Vector3<f64>,
    filmed: usize,
    transit_frames: usize,
) -> [Vector3<f64>; 2] {
    let n = (transit_frames + 1) as f64;
    let at = |s: f64| from + (to - from) * s.clamp(0.0, 1.0);
    let s = (filmed + 1) as f64 / n;
    [at(s - 0.25 / n), at(s + 0.25 / n)]
}

/// Positions sampled over a moving mark's exposure (motion blur): at 20 ms of a 100 mm
/// move in 4 frames the mark travels 12.5 mm, ~10 px at 1.2 m, about a pixel apart.
pub const EXPOSURE_SAMPLES: usize = 9;

/// What a frame in transit films of a move from `from` to `to` on the `filmed`-th
/// (0-based) of its `transit_frames` frames: each field's exposure (one for a progressive
/// frame; the even and the odd rows' for an interlaced one, at [`field_positions`]),
/// each `shutter_frames` frame periods long (the shutter's time over the frame's) and
/// sampled at [`EXPOSURE_SAMPLES`] evenly spaced times (one position when the shutter
/// is instantaneous). Positions in the frame of `from` and `to`; the move is linear in
/// time, clamped to its two ends.
pub fn filmed_exposures(
    from: Vector3<f64>,
    to: Vector3<f64>,
    filmed: usize,
    transit_frames: usize,
    interlaced: bool,
    shutter_frames: f64,
) -> Vec<Vec<Vector3<f64>>> {
    let n = (transit_frames + 1) as f64;
    let at = |s: f64| from + (to - from) * s.clamp(0.0, 1.0);
    let centre = (filmed + 1) as f64 / n;
    let centres = if interlaced {
        vec![centre - 0.25 / n, centre + 0.25 / n]
    } else {
        vec![centre]
    };
    let width = (shutter_frames / n).max(0.0);
    centres
        .into_iter()
        .map(|c| {
            if width > 0.0 {
                (0..EXPOSURE_SAMPLES)
                    .map(|i| at(c + width * ((i as f64 + 0.5) / EXPOSURE_SAMPLES as f64 - 0.5)))
                    .collect()
            } else {
                vec![at(c)]
            }
        })
        .collect()
}
