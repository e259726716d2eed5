//! Interlaced frames: a combed mark is measured at the frame's mid time; settled frames
//! and still slanted objects keep the progressive path.

use super::*;
use crate::sim::render::weave;

/// The scene with the red mark at `c − d/2` on the even rows and `c + d/2` on the odd
/// rows (its two fields, the mark moving by `d` between them).
fn combed(seed: u64, c: PixelUv, d: (f64, f64)) -> RgbImage {
    let field = |s: f64| {
        let mut img = background(seed);
        paint_sphere(&mut img, c.u + s * d.0, c.v + s * d.1, 20.0, &RED);
        paint_sphere(&mut img, YELLOW_AT.u, YELLOW_AT.v, 40.0, &YELLOW);
        img
    };
    weave(&field(-0.5), &field(0.5))
}

#[test]
fn a_combed_mark_is_measured_at_the_frames_mid_time() {
    let cfg = VisionConfig::default();
    let progressive = VisionConfig {
        interlaced: Interlace::Never,
        ..VisionConfig::default()
    };
    // Apart by 2–14 px between its fields (up to 0.7 of its radius), along u, v and both.
    for (k, d) in [
        (4.0, 0.0),
        (8.0, 0.0),
        (14.0, 0.0),
        (0.0, 6.0),
        (0.0, -10.0),
        (7.0, 7.0),
        (-9.0, 4.0),
        (2.0, 0.0),
    ]
    .into_iter()
    .enumerate()
    {
        let img = combed(k as u64, RED_AT, d);
        let (t, e) = detect_both(&img, &cfg);
        let e = e.unwrap_or_else(|err| panic!("d = {d:?}: {err}"));
        let t = t.unwrap_or_else(|err| panic!("d = {d:?}: target {err}"));
        // Each field's line-doubled image samples the mark on every other row: its
        // centroid is off by at most the rows' sampling of a still disc (0.4 px in v,
        // see the `interlace` module); the mean of two fields by less.
        let err = (e.centroid.u - RED_AT.u).hypot(e.centroid.v - RED_AT.v);
        assert!(
            err < 0.4,
            "d = {d:?}: mark at ({:.2}, {:.2}), {err:.2} px off",
            e.centroid.u,
            e.centroid.v
        );
        let err_t = (t.centroid.u - YELLOW_AT.u).hypot(t.centroid.v - YELLOW_AT.v);
        assert!(err_t < 0.4, "d = {d:?}: the still target {err_t:.2} px off");
        // A class with no combed mark keeps the frame's measurement: the still target is
        // measured as in a progressive frame (on PAL frames the line-doubled fields' rows
        // moved it 0.2 px, and its steps in transit failed the rig-change test).
        let still = detect_both(&img, &progressive).0.expect("target");
        assert_eq!(
            (t.centroid.u, t.centroid.v),
            (still.centroid.u, still.centroid.v),
            "d = {d:?}: the still target not measured on the frame"
        );
        // Progressive, the union of the fields is no disc once they are half a radius
        // apart, or its centroid is not the mid time's.
        if d.0.hypot(d.1) >= 10.0 {
            let p = detect_both(&img, &progressive).1;
            assert!(
                p.as_ref()
                    .map_or(true, |b| (b.centroid.u - RED_AT.u).hypot(b.centroid.v - RED_AT.v) > err),
                "d = {d:?}: progressive {p:?}"
            );
        }
    }
}

#[test]
fn settled_frames_and_still_slanted_objects_keep_the_progressive_path() {
    let progressive = VisionConfig {
        interlaced: Interlace::Never,
        ..VisionConfig::default()
    };
    let auto = VisionConfig::default();
    for seed in 0..6 {
        let mut img = scene(seed, &[(120.0 + 20.0 * seed as f64, 90.0, 14.0, RED)]);
        // A still red bar slanted by 1–3 px a row (a cloth's edge, a cable): its rows'
        // fields are apart in u along its slant only.
        let slope = 1.0 + 0.4 * seed as f64;
        for y in 300..380u32 {
            let x0 = 480.0 + slope * f64::from(y - 300);
            for x in (x0 as u32)..(x0 as u32 + 12) {
                img.put_pixel(x.min(W - 1), y, Rgb([200, 25, 25]));
            }
        }
        let seg = segment(&img, &[&auto.target, &auto.end_effector]);
        assert!(
            crate::vision::interlace::combed_classes(&seg, (50, 40_000)) == [false, false],
            "seed {seed}: slope {slope}"
        );
        assert_eq!(detect_both(&img, &auto), detect_both(&img, &progressive), "seed {seed}");
    }
}

#[test]
fn interlaced_is_auto_true_or_false_in_a_config() {
    let parse = |s: &str| toml::from_str::<VisionConfig>(s).map(|c| c.interlaced);
    assert_eq!(parse("").unwrap(), Interlace::Auto);
    assert_eq!(parse("interlaced = \"auto\"").unwrap(), Interlace::Auto);
    assert_eq!(parse("interlaced = true").unwrap(), Interlace::Always);
    assert_eq!(parse("interlaced = false").unwrap(), Interlace::Never);
    let err = parse("interlaced = \"yes\"").unwrap_err().to_string();
    assert!(err.contains("\"auto\", true or false"), "{err}");
}
