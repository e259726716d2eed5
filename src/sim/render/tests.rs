use image::RgbImage;
use nalgebra::Vector3;

use super::*;
use crate::model::PixelUv;
use crate::rig::{Side, StereoRig};
use crate::sim::silhouette::ideal_silhouette_ellipse;

const BEHIND: Vector3<f64> = Vector3::new(0.0, 0.0, -500.0);

/// Coverage of each pixel by a flat-shaded sphere of colour `a` over a uniform
/// background `bg`: the pixel is cov·a + (1 − cov)·bg, so cov is its projection on
/// a − bg.
fn coverage_map(img: &RgbImage, a: [u8; 3], bg: [u8; 3]) -> Vec<(f64, f64, f64)> {
    let d: Vec<f64> = (0..3).map(|c| a[c] as f64 - bg[c] as f64).collect();
    let dd: f64 = d.iter().map(|x| x * x).sum();
    img.enumerate_pixels()
        .filter_map(|(x, y, p)| {
            let cov = (0..3).map(|c| (p[c] as f64 - bg[c] as f64) * d[c]).sum::<f64>() / dd;
            (cov > 0.02).then_some((x as f64, y as f64, cov.min(1.0)))
        })
        .collect()
}

/// (area, centroid) weighted by coverage, and the same for the binary mask cov ≥ ½.
fn measure(cov: &[(f64, f64, f64)]) -> ((f64, PixelUv), (f64, PixelUv)) {
    let wsum = |f: &dyn Fn(f64) -> f64| {
        let (mut a, mut u, mut v) = (0.0, 0.0, 0.0);
        for &(x, y, c) in cov {
            let w = f(c);
            a += w;
            u += w * x;
            v += w * y;
        }
        (a, PixelUv::new(u / a, v / a))
    };
    (wsum(&|c| c), wsum(&|c| if c >= 0.5 { 1.0 } else { 0.0 }))
}

fn flat_renderer(rig: &StereoRig) -> StereoRenderer {
    StereoRenderer::new(rig, RenderConfig::flat(), 1).unwrap()
}

#[test]
fn centred_sphere_area_is_pi_ku_r_over_z_squared() {
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    let pair = r.render_pair(Vector3::new(-75.0, 0.0, 1500.0), BEHIND, 0);
    let cfg = r.config().clone();
    let cov = coverage_map(&pair.left, cfg.target.rgb, cfg.background.rgb);
    let ((area, c), (bin_area, _)) = measure(&cov);
    let expected = std::f64::consts::PI * (1000.0 * 35.0 / 1500.0f64).powi(2);
    // π(kuR/Z)² differs from the exact πku²tan²β by (R/Z)² ≈ 0.05 %; 4×4
    // supersampling leaves ±1/32 coverage errors on ~150 edge pixels that mostly
    // cancel (≪ 0.5 %); 8-bit rounding is ±0.5/190 per edge pixel; the binary mask
    // adds up to ±½ px per edge pixel, random along the rim (≈ 1 %)
    assert!((area / expected - 1.0).abs() < 0.005, "{area} vs {expected}");
    assert!((bin_area / expected - 1.0).abs() < 0.02, "{bin_area} vs {expected}");
    assert!(c.distance(&PixelUv::new(320.0, 240.0)) < 0.02, "{c:?}");
    let t = pair.truth.target.left;
    assert_eq!(t.visibility, Visibility::Full);
    assert!((t.visible_area_px / expected - 1.0).abs() < 0.005);
    assert!((t.silhouette_area_px.unwrap() / expected - 1.0).abs() < 0.001);
}

#[test]
fn off_axis_centroid_matches_the_analytic_ellipse() {
    let mut rig = StereoRig::paper_nominal();
    rig.right.yaw_rad = -0.03;
    let mut r = flat_renderer(&rig);
    let cfg = r.config().clone();
    for p in [Vector3::new(40.0, 30.0, 1500.0), Vector3::new(200.0, -120.0, 1000.0)] {
        let pair = r.render_pair(p, BEHIND, 0);
        for side in Side::BOTH {
            let e = ideal_silhouette_ellipse(rig.camera(side), &rig.camera_from_rig(side, &p), cfg.target.radius_mm)
                .unwrap();
            let cov = coverage_map(pair.image(side), cfg.target.rgb, cfg.background.rgb);
            let ((area, c), (_, cb)) = measure(&cov);
            // coverage weighting is unbiased up to the 1/16 supersampling steps, which
            // average out over the rim (≪ 0.03 px); the binary mask's ±½ px edge
            // decisions do not cancel as well (~0.05 px for a 25-px radius)
            assert!(c.distance(&e.centroid) < 0.03, "{side:?} {c:?} vs {:?}", e.centroid);
            assert!(cb.distance(&e.centroid) < 0.1, "{side:?} {cb:?} vs {:?}", e.centroid);
            assert!((area / e.area_px - 1.0).abs() < 0.005);
            let t = pair.truth.target.side(side);
            assert!(t.silhouette_centroid.unwrap().distance(&e.centroid) < 1e-3);
            assert!(t.visible_centroid.unwrap().distance(&e.centroid) < 0.03);
        }
    }
}

#[test]
fn distorted_corner_sphere_sits_where_project_side_says() {
    let mut rig = StereoRig::paper_nominal();
    rig.left.k1 = -0.15;
    rig.right.k1 = -0.15;
    let mut r = flat_renderer(&rig);
    let cfg = r.config().clone();
    // camera-1 point (420, 285, 1500): distorted pixel ≈ (595, 427), 23 px radius,
    // clear of the corner at (639, 479)
    let p = Vector3::new(345.0, 285.0, 1500.0);
    let pair = r.render_pair(p, BEHIND, 0);
    let projected = rig.project_side(Side::Left, &p).unwrap();
    assert!(projected.u > 580.0 && projected.v > 415.0, "{projected:?}");
    let cov = coverage_map(&pair.left, cfg.target.rgb, cfg.background.rgb);
    let ((_, c), _) = measure(&cov);
    let t = pair.truth.target.left;
    assert_eq!(t.visibility, Visibility::Full);
    // rendered vs the exact outline's centroid: supersampling only (≪ 0.05 px)
    assert!(c.distance(&t.silhouette_centroid.unwrap()) < 0.05);
    // rendered vs the projected centre: the silhouette centroid lies outward by about
    // ku β² tanφ sec²φ ≈ 1000 · 0.0233² · 0.34 · 1.12 ≈ 0.2 px, a little less after
    // the barrel distortion squeezes the outer rim
    let off = c.distance(&projected);
    eprintln!("distorted corner: centroid {c:?}, projected {projected:?}, off {off:.3} px");
    assert!(off < 0.5, "{off}");
}

fn lens_area(r1: f64, r2: f64, d: f64) -> f64 {
    let a1 = r1 * r1 * ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1)).acos();
    let a2 = r2 * r2 * ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2)).acos();
    let k = ((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)).sqrt() / 2.0;
    a1 + a2 - k
}

#[test]
fn nearer_sphere_occludes_the_farther() {
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    let cfg = r.config().clone();
    let target = Vector3::new(-75.0, 0.0, 1500.0); // centred in camera 1
    let mark = Vector3::new(-52.5, 0.0, 900.0); // 25 px to the right, nearer
    let pair = r.render_pair(target, mark, 0);
    let px = |u: u32, v: u32| pair.left.get_pixel(u, v).0;
    assert_eq!(px(320, 240), cfg.target.rgb);
    assert_eq!(px(340, 240), cfg.end_effector.rgb); // inside both: red wins
    let tl = pair.truth.target.left;
    let el = pair.truth.end_effector.left;
    assert_eq!(el.visibility, Visibility::Full);
    let (r1, r2) = (1000.0 * 35.0 / 1500.0, 1000.0 * 18.0 / 900.0);
    let expected = lens_area(r1, r2, 25.0) / (std::f64::consts::PI * r1 * r1);
    match tl.visibility {
        // the silhouettes are discs to 0.1 %, their centres within 0.1 px of the
        // projected centres, which moves the lens area by < 2 %
        Visibility::Occluded { hidden_fraction } => {
            assert!(
                (hidden_fraction / expected - 1.0).abs() < 0.03,
                "{hidden_fraction} vs {expected}"
            )
        }
        v => panic!("{v:?}"),
    }
    // the visible centroid moves away from the occluder; the whole-silhouette one
    // does not
    assert!(tl.visible_centroid.unwrap().u < 319.0);
    assert!(tl.silhouette_centroid.unwrap().distance(&PixelUv::new(320.0, 240.0)) < 1e-3);
    // swapped depths: the target hides the mark, partly (25 px off centre, 7.2 px
    // radius) or wholly (15 px off centre)
    let pair = r.render_pair(target, Vector3::new(-12.5, 0.0, 2500.0), 0);
    assert_eq!(pair.left.get_pixel(335, 240).0, cfg.target.rgb);
    assert!(
        matches!(pair.truth.end_effector.left.visibility, Visibility::Occluded { .. }),
        "{:?}",
        pair.truth.end_effector.left.visibility
    );
    assert_eq!(pair.truth.target.left.visibility, Visibility::Full);
    let pair = r.render_pair(target, Vector3::new(-37.5, 0.0, 2500.0), 0);
    assert_eq!(pair.left.get_pixel(335, 240).0, cfg.target.rgb);
    assert_eq!(pair.truth.end_effector.left.visibility, Visibility::NotVisible);
}

#[test]
fn clipping_and_invisibility_are_reported() {
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    // centred on camera 1's right border u = 639.5: half outside
    let pair = r.render_pair(Vector3::new(404.25, 0.0, 1500.0), BEHIND, 0);
    match pair.truth.target.left.visibility {
        Visibility::Clipped { outside_fraction } => {
            assert!((outside_fraction - 0.5).abs() < 0.01, "{outside_fraction}")
        }
        v => panic!("{v:?}"),
    }
    let e = pair.truth.end_effector.left;
    assert_eq!(e.visibility, Visibility::NotVisible);
    assert!(e.projected_centre.is_none() && e.visible_centroid.is_none());
    assert!(pair.truth.projected_centres().is_none());
    // far off to the side: in front but outside the image
    let pair = r.render_pair(Vector3::new(3000.0, 0.0, 1500.0), BEHIND, 0);
    assert_eq!(pair.truth.target.left.visibility, Visibility::NotVisible);
    assert!(pair.truth.target.left.projected_centre.is_some());
}

#[test]
fn typical_geometry_centroid_offsets() {
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    let (target, mark) = (Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0));
    let pair = r.render_pair(target, mark, 0);
    for (name, p, radius, truth) in [
        ("target", target, 35.0, &pair.truth.target),
        ("mark", mark, 18.0, &pair.truth.end_effector),
    ] {
        for side in Side::BOTH {
            let t = truth.side(side);
            let (pc, sc) = (t.projected_centre.unwrap(), t.silhouette_centroid.unwrap());
            let off = sc.distance(&pc);
            // small-angle form of sin2φ/(cos2φ + cos2β) − tanφ
            let c = rig.camera_from_rig(side, &p);
            let tan_phi = c.x.hypot(c.y) / c.z;
            let beta = (radius / c.norm()).asin();
            let approx = 1000.0 * beta * beta * tan_phi * (1.0 + tan_phi * tan_phi);
            eprintln!(
                "{name} {side:?}: projected ({:.3}, {:.3}) silhouette ({:.3}, {:.3}) \
                 visible ({:.3}, {:.3}) offset {off:.4} px (approx {approx:.4})",
                pc.u,
                pc.v,
                sc.u,
                sc.v,
                t.visible_centroid.unwrap().u,
                t.visible_centroid.unwrap().v
            );
            assert!((off / approx - 1.0).abs() < 0.05, "{off} vs {approx}");
            assert!(off < 0.2);
            assert_eq!(t.visibility, Visibility::Full);
            assert!(t.visible_centroid.unwrap().distance(&sc) < 0.03);
        }
    }
}

fn busy_config() -> RenderConfig {
    RenderConfig {
        clutter: ClutterConfig {
            count: 9,
            ..ClutterConfig::default()
        },
        ramp: LightingRamp {
            spatial_amplitude: 0.2,
            temporal_amplitude: 0.1,
            temporal_period_frames: 50.0,
            ..LightingRamp::default()
        },
        ..RenderConfig::default()
    }
}

#[test]
fn same_seed_same_bytes() {
    let rig = StereoRig::paper_nominal();
    let (t, q) = (Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0));
    let mut a = StereoRenderer::new(&rig, busy_config(), 7).unwrap();
    let mut b = StereoRenderer::new(&rig, busy_config(), 7).unwrap();
    let mut c = StereoRenderer::new(&rig, busy_config(), 8).unwrap();
    let a1 = a.render_pair(t, q, 1);
    let a2 = a.render_pair(t, q, 2);
    let b2 = b.render_pair(t, q, 2);
    let c2 = c.render_pair(t, q, 2);
    assert_eq!(a.encode(&a2.left), b.encode(&b2.left));
    assert_eq!(a.encode(&a2.right), b.encode(&b2.right));
    assert_eq!(a2.truth, b2.truth);
    assert_ne!(a1.left.as_raw(), a2.left.as_raw()); // fresh noise each frame
    assert_ne!(a2.left.as_raw(), c2.left.as_raw()); // another seed
    let again = a.render_pair(t, q, 1);
    assert_eq!(again.left.as_raw(), a1.left.as_raw());
}

#[test]
fn jpeg_round_trip() {
    let rig = StereoRig::paper_nominal();
    let cfg = RenderConfig {
        encoding: ImageEncoding::Jpeg {
            quality: 90,
            chroma: ChromaSampling::Full,
        },
        ..busy_config()
    };
    let mut r = StereoRenderer::new(&rig, cfg, 3).unwrap();
    let pair = r.render_pair(Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0), 0);
    let jpg = r.encode(&pair.left);
    let png = encode_image(&pair.left, ImageEncoding::Png);
    assert_eq!(&jpg[..2], &[0xFF, 0xD8]);
    // a mostly smooth 640×480 frame with σ = 2 noise: tens of kB at q 90, well
    // below the lossless PNG
    assert!(
        jpg.len() > 5_000 && jpg.len() < png.len(),
        "{} vs {}",
        jpg.len(),
        png.len()
    );
    let back = image::load_from_memory(&jpg).unwrap().to_rgb8();
    assert_eq!(back.dimensions(), pair.left.dimensions());
    let mad = back
        .as_raw()
        .iter()
        .zip(pair.left.as_raw())
        .map(|(&a, &b)| (a as f64 - b as f64).abs())
        .sum::<f64>()
        / back.as_raw().len() as f64;
    assert!(mad < 3.0, "{mad}");
    let png_back = image::load_from_memory(&png).unwrap().to_rgb8();
    assert_eq!(png_back.as_raw(), pair.left.as_raw());
}

fn hue_deg(p: [u8; 3]) -> f64 {
    let [r, g, b] = p.map(|c| c as f64);
    let (mx, mn) = (r.max(g).max(b), r.min(g).min(b));
    if mx - mn < 1e-9 {
        return 0.0;
    }
    let h = if mx == r {
        (g - b) / (mx - mn)
    } else if mx == g {
        2.0 + (b - r) / (mx - mn)
    } else {
        4.0 + (r - g) / (mx - mn)
    };
    (h * 60.0).rem_euclid(360.0)
}

#[test]
fn clutter_blobs_have_the_right_hues_and_keep_clear() {
    let rig = StereoRig::paper_nominal();
    let cfg = RenderConfig {
        clutter: ClutterConfig {
            count: 9,
            ..ClutterConfig::default()
        },
        noise_sigma: 0.0,
        ..RenderConfig::default()
    };
    let mut r = StereoRenderer::new(&rig, cfg, 11).unwrap();
    let pair = r.render_pair(Vector3::new(40.0, 30.0, 1500.0), Vector3::new(-150.0, 120.0, 900.0), 0);
    for side in Side::BOTH {
        let blobs = match side {
            Side::Left => &pair.truth.clutter_left,
            Side::Right => &pair.truth.clutter_right,
        };
        assert!(blobs.len() >= 6, "{side:?}: {}", blobs.len());
        let (mut orange, mut brown, mut white) = (0, 0, 0);
        for b in blobs {
            let p = pair
                .image(side)
                .get_pixel(b.centre.u.round() as u32, b.centre.v.round() as u32)
                .0;
            // blob centre: the blob's colour (rim darkening is < 1 % within ½ px
            // of the centre), unless a later blob overlaps it
            let h = hue_deg(p);
            let (mx, mn) = (*p.iter().max().unwrap(), *p.iter().min().unwrap());
            if mn > 200 {
                white += 1;
            } else if (20.0..30.0).contains(&h) && mx > 200 {
                orange += 1; // (230, 120, 30): hue 27°
            } else if (15.0..30.0).contains(&h) && mx < 140 {
                brown += 1; // (120, 70, 40): hue 22.5°
            }
            for m in [&pair.truth.target, &pair.truth.end_effector] {
                let c = m.side(side).silhouette_centroid.unwrap();
                let rad = (m.side(side).silhouette_area_px.unwrap() / std::f64::consts::PI).sqrt();
                assert!(b.centre.distance(&c) > rad + b.semi_major_px + 5.0);
            }
        }
        assert!(orange >= 1 && brown >= 1 && white >= 1, "{orange} {brown} {white}");
        // the markers themselves are untouched by clutter
        let t = pair.truth.target.side(side).projected_centre.unwrap();
        let p = pair.image(side).get_pixel(t.u.round() as u32, t.v.round() as u32).0;
        assert!(p[0] > 150 && p[1] > 120 && p[2] < 60, "{p:?}");
    }
}

#[test]
fn spatial_ramp_spans_plus_minus_a() {
    let rig = StereoRig::paper_nominal();
    let cfg = RenderConfig {
        ramp: LightingRamp {
            spatial_amplitude: 0.2,
            ..LightingRamp::default()
        },
        ..RenderConfig::flat()
    };
    let mut r = StereoRenderer::new(&rig, cfg, 1).unwrap();
    let pair = r.render_pair(BEHIND, BEHIND, 0);
    assert_eq!(pair.left.get_pixel(0, 100).0, [88; 3]); // 110 · 0.8
    assert_eq!(pair.left.get_pixel(639, 100).0, [132; 3]); // 110 · 1.2
}

#[test]
fn config_defaults_fill_missing_fields() {
    let cfg: RenderConfig =
        toml::from_str("width = 320\nnoise_sigma = 0.5\n[encoding]\nformat = \"jpeg\"\nquality = 85\n").unwrap();
    assert_eq!((cfg.width, cfg.height), (320, 480));
    assert_eq!(
        cfg.encoding,
        ImageEncoding::Jpeg {
            quality: 85,
            chroma: ChromaSampling::Half
        }
    );
    assert_eq!(cfg.target, RenderConfig::default().target);
    let json = serde_json::to_string(&RenderConfig::default()).unwrap();
    assert_eq!(
        serde_json::from_str::<RenderConfig>(&json).unwrap(),
        RenderConfig::default()
    );
    assert!(
        StereoRenderer::new(
            &StereoRig::paper_nominal(),
            RenderConfig {
                width: 0,
                ..RenderConfig::default()
            },
            0
        )
        .is_err()
    );
}

#[test]
fn sizes_and_counts_that_would_exhaust_memory_are_refused_before_building() {
    let rig = StereoRig::paper_nominal();
    let refused = |cfg: RenderConfig| match StereoRenderer::new(&rig, cfg, 0) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("accepted"),
    };
    // 65535 × 65535 would be 100 GB of ray tables; 640 × 65535 takes minutes to build.
    for (width, height) in [(65535, 65535), (640, 65535), (8193, 480)] {
        let e = refused(RenderConfig {
            width,
            height,
            ..RenderConfig::default()
        });
        assert!(e.contains("width and height"), "{e}");
    }
    let mut cfg = RenderConfig::default();
    cfg.clutter.count = usize::MAX / 2;
    assert!(refused(cfg.clone()).contains("clutter count"));
    cfg.clutter.count = 3;
    cfg.clutter.candidate_positions = usize::MAX;
    assert!(refused(cfg).contains("candidate_positions"));
}

#[test]
fn render_time_per_pair() {
    // timing only, not asserted (debug build, shared machine)
    let rig = StereoRig::paper_nominal();
    let t0 = std::time::Instant::now();
    let mut r = StereoRenderer::new(&rig, busy_config(), 5).unwrap();
    let build = t0.elapsed();
    let n = 5;
    let t1 = std::time::Instant::now();
    for k in 0..n {
        let _ = r.render_pair(
            Vector3::new(40.0, 30.0, 1500.0),
            Vector3::new(-150.0 + k as f64, 120.0, 900.0),
            k,
        );
    }
    let per = t1.elapsed() / n as u32;
    eprintln!("renderer build {build:?}, render_pair {per:?} per pair");
}

#[test]
fn a_photo_background_lies_on_its_plane_in_both_views() {
    use super::PhotoBackground;
    let rig = crate::sim::point::Scenario::paper().rig;
    let depth_mm = 3000.0;
    let cfg = RenderConfig {
        photo: Some(PhotoBackground {
            image: "astronaut".into(),
            depth_mm,
        }),
        ..RenderConfig::default()
    };
    let r = StereoRenderer::new(&rig, cfg, 1).expect("bundled photo");
    let (l, rt) = (r.background(Side::Left), r.background(Side::Right));
    // A plane point at X seen by camera i (yaw a_i, optical centre at ∓D/2) falls on
    // u_i ≈ u0_i + ku ((X ± D/2)/Z − a_i), so right(u) = left(u + s) with
    // s = ku D / Z + (u0_l − u0_r) − ku (a_l − a_r): 48 px on the paper's rig at 3 m.
    let c = (&rig.left, &rig.right);
    let expected = c.0.ku * rig.baseline_mm / depth_mm + (c.0.u0 - c.1.u0) - c.0.ku * (c.0.yaw_rad - c.1.yaw_rad);
    let mad = |s: i64| {
        let mut sum = 0.0;
        let mut n = 0.0;
        for y in (40..440).step_by(4) {
            for x in (60..560).step_by(2) {
                let (a, b) = (rt.get_pixel(x, y).0, l.get_pixel((x as i64 + s) as u32, y).0);
                sum += (0..3).map(|k| (a[k] as f64 - b[k] as f64).abs()).sum::<f64>();
                n += 1.0;
            }
        }
        sum / n
    };
    let best = (0..=70).min_by(|&a, &b| mad(a).total_cmp(&mad(b))).unwrap();
    assert!(
        (best as f64 - expected).abs() <= 1.0,
        "shift {best} px, expected {expected:.1}"
    );
    // Nearly the same picture once shifted (rows differ by the principal points' 5 px).
    let v_shift = (c.1.v0 - c.0.v0).round() as u32;
    let mut diff = 0.0;
    for y in (40..440).step_by(4) {
        for x in (60..560).step_by(2) {
            let (a, b) = (rt.get_pixel(x, y + v_shift).0, l.get_pixel(x + best as u32, y).0);
            diff += (0..3).map(|k| (a[k] as f64 - b[k] as f64).abs()).sum::<f64>();
        }
    }
    let mean = diff / (100.0 * 250.0 * 3.0);
    assert!(mean < 6.0, "mean |difference| {mean:.1} grey levels");
}

#[test]
fn a_missing_or_bad_photo_is_an_error() {
    use super::PhotoBackground;
    let rig = crate::sim::point::Scenario::paper().rig;
    for (image, depth_mm) in [
        ("/nonexistent/photo.jpg", 3000.0),
        ("chelsea", -1.0),
        ("chelsea", f64::NAN),
    ] {
        let cfg = RenderConfig {
            photo: Some(PhotoBackground {
                image: image.into(),
                depth_mm,
            }),
            ..RenderConfig::default()
        };
        let e = StereoRenderer::new(&rig, cfg, 1).unwrap_err();
        assert!(matches!(e, RenderError::Photo(_)), "{e}");
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot a png").unwrap();
    let cfg = RenderConfig {
        photo: Some(PhotoBackground {
            image: bad.display().to_string(),
            depth_mm: 3000.0,
        }),
        ..RenderConfig::default()
    };
    assert!(matches!(StereoRenderer::new(&rig, cfg, 1), Err(RenderError::Photo(_))));
}

#[test]
fn an_interlaced_pair_weaves_its_two_fields_and_carries_the_mid_times_truth() {
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    let target = Vector3::new(-75.0, 0.0, 1500.0);
    let (early, late) = (Vector3::new(60.0, 20.0, 1200.0), Vector3::new(72.0, 26.0, 1180.0));
    let mid = (early + late) / 2.0;
    let pair = r.render_interlaced_pair(target, [early, mid, late], 3);
    let a = r.render_pair(target, early, 3);
    let b = r.render_pair(target, late, 3);
    for (y, row) in pair.left.rows().enumerate() {
        let from = if y % 2 == 0 { &a.left } else { &b.left };
        assert!(row.eq(from.rows().nth(y).unwrap()), "row {y}");
    }
    let q = pair.truth.end_effector.left;
    assert_eq!(q.projected_centre, rig.project_side(Side::Left, &mid));
    let (qa, qb) = (a.truth.end_effector.left, b.truth.end_effector.left);
    let mean_u = (qa.visible_centroid.unwrap().u + qb.visible_centroid.unwrap().u) / 2.0;
    assert!((q.visible_centroid.unwrap().u - mean_u).abs() < 1e-12);
    // The still target is the same in both fields.
    assert_eq!(pair.truth.target.right, a.truth.target.right);
}

#[test]
fn an_exposed_pair_smears_the_moving_mark_along_its_path() {
    // The mark moves 12 mm along the rig's X at 1.2 m during the exposure (≈ 10 px): the
    // blurred image is the mean of the samples' (to their 8-bit rounding), longer along u
    // than along v by about the path's length, its coverage centroid the samples' mean;
    // one sample is `render_pair` byte for byte.
    let rig = StereoRig::paper_nominal();
    let mut r = flat_renderer(&rig);
    let target = Vector3::new(-75.0, 0.0, 1500.0);
    let (a, b) = (Vector3::new(40.0, 20.0, 1200.0), Vector3::new(52.0, 20.0, 1200.0));
    let path: Vec<_> = (0..9).map(|i| a + (b - a) * ((i as f64 + 0.5) / 9.0)).collect();
    let mid = (a + b) / 2.0;
    let one = r.render_exposed_pair(target, &[mid], mid, 2);
    assert_eq!(one.left, r.render_pair(target, mid, 2).left);
    let blurred = r.render_exposed_pair(target, &path, mid, 2);
    let samples: Vec<_> = path.iter().map(|q| r.render_pair(target, *q, 2).left).collect();
    for (i, p) in blurred.left.as_raw().iter().enumerate() {
        let mean = samples.iter().map(|s| s.as_raw()[i] as f64).sum::<f64>() / 9.0;
        // Each sample rounded to 8 bits (±½), and the blurred mean rounded once (±½).
        assert!((*p as f64 - mean).abs() <= 1.0 + 1e-9, "byte {i}: {p} against {mean}");
    }
    let cfg = r.config().clone();
    let q = blurred.truth.end_effector.left;
    let centre = q.projected_centre.unwrap();
    // Only the mark's neighbourhood (the yellow target projects on red too).
    let cov: Vec<_> = coverage_map(&blurred.left, cfg.end_effector.rgb, cfg.background.rgb)
        .into_iter()
        .filter(|&(x, y, _)| (x - centre.u).hypot(y - centre.v) < 40.0)
        .collect();
    let ((area, c), _) = measure(&cov);
    assert_eq!(q.projected_centre, rig.project_side(Side::Left, &mid));
    assert!(c.distance(&q.visible_centroid.unwrap()) < 0.05, "{c:?} against {q:?}");
    let (du, dv) = cov.iter().fold((0.0f64, 0.0f64), |(su, sv), &(x, y, w)| {
        (su + w * (x - c.u).powi(2), sv + w * (y - c.v).powi(2))
    });
    let (su, sv) = ((du / area).sqrt(), (dv / area).sqrt());
    // A disc of radius ρ smeared over L: var_u = ρ²/4 + L²/12, var_v = ρ²/4.
    let length_px = 1000.0 * 12.0 / 1200.0;
    let expected_su = (sv * sv + length_px * length_px / 12.0).sqrt();
    assert!(
        (su / expected_su - 1.0).abs() < 0.05,
        "σu {su} against {expected_su} (σv {sv})"
    );
}
