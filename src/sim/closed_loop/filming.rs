//! Where a move in transit is filmed: the positions of an interlaced frame's two fields
//! and of each exposure's samples (motion blur), shared by `simulate --render` and
//! `plant`.

use nalgebra::Vector3;

/// Positions sampled over a moving mark's exposure (motion blur): at 20 ms of a 100 mm
/// move in 4 frames the mark travels 12.5 mm, ~10 px at 1.2 m, about a pixel apart.
pub const EXPOSURE_SAMPLES: usize = 9;

/// What a frame in transit films of a move from `from` to `to` on the `filmed`-th
/// (0-based) of its `transit_frames` frames: each field's exposure (one for a progressive
/// frame; the even and the odd rows' for an interlaced one, a quarter of a frame's way
/// — half a field period, 10 ms at 25 Hz — before and after the frame's mid time),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exposure_spans_the_shutter_time_of_the_move_around_each_field() {
        let (from, to) = (Vector3::zeros(), Vector3::new(400.0, 0.0, 0.0));
        // Instantaneous, progressive: the frame's own position, k/(N + 1) of the way.
        assert_eq!(
            filmed_exposures(from, to, 1, 3, false, 0.0),
            vec![vec![Vector3::new(200.0, 0.0, 0.0)]]
        );
        // Instantaneous, interlaced: the two fields, a quarter of a frame (1/16 of the
        // move) before and after the frame's 1/4 of the way.
        assert_eq!(
            filmed_exposures(from, to, 0, 3, true, 0.0),
            vec![vec![Vector3::new(75.0, 0.0, 0.0)], vec![Vector3::new(125.0, 0.0, 0.0)]]
        );
        // A 20 ms shutter at 25 Hz (half a frame) over a move of 4 frame periods: 1/8 of
        // the move (50 mm), centred on each field, in evenly spaced samples.
        for (interlaced, centres) in [(false, vec![100.0]), (true, vec![75.0, 125.0])] {
            let e = filmed_exposures(from, to, 0, 3, interlaced, 0.5);
            assert_eq!(e.len(), centres.len());
            for (samples, c) in e.iter().zip(centres) {
                assert_eq!(samples.len(), EXPOSURE_SAMPLES);
                let xs: Vec<f64> = samples.iter().map(|p| p.x).collect();
                let mean = xs.iter().sum::<f64>() / xs.len() as f64;
                assert!((mean - c).abs() < 1e-9, "{xs:?}");
                let step = 50.0 / EXPOSURE_SAMPLES as f64;
                assert!(xs.windows(2).all(|w| (w[1] - w[0] - step).abs() < 1e-9), "{xs:?}");
                assert!((xs[0] - (c - 25.0 + step / 2.0)).abs() < 1e-9, "{xs:?}");
            }
        }
        // Clamped to the move's ends.
        let last = filmed_exposures(from, to, 2, 3, false, 4.0);
        assert!(last[0].iter().all(|p| (0.0..=400.0).contains(&p.x)));
        assert_eq!(last[0].last().unwrap().x, 400.0);
    }
}
