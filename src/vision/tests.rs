//! Tests of the marker detector on synthetic frames rendered here: shaded spheres
//! (Lambert + ambient + a white specular highlight), anti-aliased by 4×4 supersampling
//! at the edge, on a mildly textured grey background.

use super::classes::{IntClass, IntHsv, class_of};
use super::labelling::segment;
use super::prefilter::{Prefilter, Simd, for_each_flagged_pixel};
use super::reference::{classify_reference, components, hue_by_division};
use super::*;
use crate::sim::rng::SimRng;
use image::Rgb;
use image::codecs::jpeg::JpegEncoder;

mod interlace;
mod photo_420;
mod track;

const W: u32 = 640;
const H: u32 = 480;

const RED: [f64; 3] = [200.0, 25.0, 25.0];
const YELLOW: [f64; 3] = [230.0, 200.0, 30.0];
const ORANGE: [f64; 3] = [240.0, 130.0, 20.0];
const BROWN: [f64; 3] = [130.0, 70.0, 30.0];

/// Grey background (110) with a low-frequency texture (±6) and per-pixel noise
/// (σ 2 common, σ 1 per channel).
fn background(seed: u64) -> RgbImage {
    let mut rng = SimRng::new(seed);
    let mut img = RgbImage::new(W, H);
    for y in 0..H {
        for x in 0..W {
            let t = 6.0 * ((x as f64 * 0.05).sin() * (y as f64 * 0.07).cos());
            let common = 110.0 + t + rng.gaussian(2.0);
            let mut p = [0u8; 3];
            for c in &mut p {
                *c = (common + rng.gaussian(1.0)).round().clamp(0.0, 255.0) as u8;
            }
            img.put_pixel(x, y, Rgb(p));
        }
    }
    img
}

/// The colour of a sphere of base colour `base` at the point (dx, dy)/r of its disc
/// (r ≤ 1): ambient 0.35 + Lambert with light from the upper left, plus a Phong-like
/// white highlight.
fn sphere_colour(base: &[f64; 3], nx: f64, ny: f64) -> [f64; 3] {
    let nz = (1.0 - nx * nx - ny * ny).max(0.0).sqrt();
    let l = {
        let v = [-1.0f64, -1.0, 1.2];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let ndotl = (nx * l[0] + ny * l[1] + nz * l[2]).max(0.0);
    let ambient = 0.35;
    let shade = ambient + (1.0 - ambient) * ndotl;
    // Half vector between light and viewer (0, 0, 1).
    let hv = [l[0], l[1], l[2] + 1.0];
    let hn = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]).sqrt();
    let ndoth = ((nx * hv[0] + ny * hv[1] + nz * hv[2]) / hn).max(0.0);
    let spec = 220.0 * ndoth.powi(60);
    [base[0] * shade + spec, base[1] * shade + spec, base[2] * shade + spec]
}

/// Paints a shaded sphere of radius `r` centred at (cx, cy) (pixel-centre convention),
/// 4×4 supersampled on the pixels near the rim.
fn paint_sphere(img: &mut RgbImage, cx: f64, cy: f64, r: f64, base: &[f64; 3]) {
    let x0 = ((cx - r - 2.0).floor().max(0.0)) as u32;
    let y0 = ((cy - r - 2.0).floor().max(0.0)) as u32;
    let x1 = ((cx + r + 2.0).ceil().min(W as f64 - 1.0)) as u32;
    let y1 = ((cy + r + 2.0).ceil().min(H as f64 - 1.0)) as u32;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = (x as f64 - cx).hypot(y as f64 - cy);
            if d > r + 1.0 {
                continue;
            }
            let bg = img.get_pixel(x, y).0;
            let n = if d < r - 1.0 { 1 } else { 4 };
            let mut acc = [0.0f64; 3];
            for j in 0..n {
                for i in 0..n {
                    let sx = x as f64 - 0.5 + (i as f64 + 0.5) / n as f64;
                    let sy = y as f64 - 0.5 + (j as f64 + 0.5) / n as f64;
                    let (nx, ny) = ((sx - cx) / r, (sy - cy) / r);
                    let c = if nx * nx + ny * ny <= 1.0 {
                        let c = sphere_colour(base, nx, ny);
                        [c[0].min(255.0), c[1].min(255.0), c[2].min(255.0)]
                    } else {
                        [bg[0] as f64, bg[1] as f64, bg[2] as f64]
                    };
                    for k in 0..3 {
                        acc[k] += c[k];
                    }
                }
            }
            let nn = (n * n) as f64;
            let p = [
                (acc[0] / nn).round().clamp(0.0, 255.0) as u8,
                (acc[1] / nn).round().clamp(0.0, 255.0) as u8,
                (acc[2] / nn).round().clamp(0.0, 255.0) as u8,
            ];
            img.put_pixel(x, y, Rgb(p));
        }
    }
}

fn scale_lighting(img: &RgbImage, k: f64) -> RgbImage {
    let mut out = img.clone();
    for p in out.pixels_mut() {
        for c in &mut p.0 {
            *c = (*c as f64 * k).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

fn jpeg_roundtrip(img: &RgbImage, quality: u8) -> RgbImage {
    let mut buf = Vec::new();
    JpegEncoder::new_with_quality(&mut buf, quality)
        .encode_image(img)
        .unwrap();
    image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg)
        .unwrap()
        .to_rgb8()
}

/// image 0.25's JpegEncoder writes all three components at 1×1 sampling (4:4:4),
/// so camera-style 4:2:0 is emulated here: 4:2:0 chroma subsampling (JFIF YCbCr, chroma averaged over 2×2 blocks and
/// replicated back), then a JPEG round trip at `quality`.
fn jpeg420_roundtrip(img: &RgbImage, quality: u8) -> RgbImage {
    let (w, h) = img.dimensions();
    let ycc = |p: [u8; 3]| {
        let (r, g, b) = (p[0] as f64, p[1] as f64, p[2] as f64);
        (
            0.299 * r + 0.587 * g + 0.114 * b,
            -0.168736 * r - 0.331264 * g + 0.5 * b,
            0.5 * r - 0.418688 * g - 0.081312 * b,
        )
    };
    let mut out = img.clone();
    for by in (0..h).step_by(2) {
        for bx in (0..w).step_by(2) {
            let mut px = Vec::new();
            for y in by..(by + 2).min(h) {
                for x in bx..(bx + 2).min(w) {
                    px.push((x, y, ycc(img.get_pixel(x, y).0)));
                }
            }
            let n = px.len() as f64;
            let cb = px.iter().map(|p| p.2.1).sum::<f64>() / n;
            let cr = px.iter().map(|p| p.2.2).sum::<f64>() / n;
            for (x, y, (yy, _, _)) in px {
                let r = yy + 1.402 * cr;
                let g = yy - 0.344136 * cb - 0.714136 * cr;
                let b = yy + 1.772 * cb;
                let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
                out.put_pixel(x, y, Rgb([q(r), q(g), q(b)]));
            }
        }
    }
    jpeg_roundtrip(&out, quality)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Centroid errors over a sweep of sub-pixel positions and radii 8..40 px, for one
/// colour, after an optional JPEG round trip at quality `jpeg` (`100 + q`: with 4:2:0
/// chroma subsampling first).
fn sweep(base: &[f64; 3], class: &ColorClass, cfg: &VisionConfig, jpeg: Option<u8>) -> Vec<(f64, f64)> {
    let mut rng = SimRng::new(42);
    let radii = [8.0, 11.0, 15.0, 20.0, 27.0, 34.0, 40.0];
    let mut errs = Vec::new();
    let bg = background(7);
    for (k, &r) in radii.iter().enumerate() {
        for i in 0..20 {
            let cx = rng.uniform_in(60.0, W as f64 - 60.0);
            let cy = rng.uniform_in(60.0, H as f64 - 60.0);
            let r = r + 0.37 * ((i + k) % 3) as f64;
            let mut img = bg.clone();
            paint_sphere(&mut img, cx, cy, r, base);
            let img = match jpeg {
                Some(q) if q > 100 => jpeg420_roundtrip(&img, q - 100),
                Some(q) => jpeg_roundtrip(&img, q),
                None => img,
            };
            let b = detect_marker(&img, class, cfg).unwrap_or_else(|e| panic!("r {r} at ({cx:.2}, {cy:.2}): {e}"));
            errs.push((b.centroid.u - cx, b.centroid.v - cy));
        }
    }
    errs
}

fn stats(errs: &[(f64, f64)]) -> (f64, f64) {
    let mut e: Vec<f64> = errs.iter().map(|(x, y)| x.hypot(*y)).collect();
    let max = e.iter().copied().fold(0.0, f64::max);
    (median(&mut e), max)
}

#[test]
fn pixel_centre_convention() {
    let mut img = RgbImage::from_pixel(20, 20, Rgb([110, 110, 110]));
    for y in 8..11 {
        for x in 2..5 {
            img.put_pixel(x, y, Rgb([200, 20, 20]));
        }
    }
    let cfg = VisionConfig {
        min_area_px: 1,
        ..VisionConfig::default()
    };
    let b = detect_marker(&img, &ColorClass::red(), &cfg).unwrap();
    assert!((b.centroid.u - 3.0).abs() < 1e-9, "{:?}", b.centroid);
    assert!((b.centroid.v - 9.0).abs() < 1e-9, "{:?}", b.centroid);
    assert_eq!((b.min_x, b.max_x, b.min_y, b.max_y), (2, 4, 8, 10));
    assert_eq!(b.area_px, 9);
}

#[test]
fn colour_classes_separate_the_scene_colours() {
    let (red, yellow) = (ColorClass::red(), ColorClass::yellow());
    for k in [0.35 * 0.8, 0.5, 1.0, 1.2] {
        let s = |c: &[f64; 3]| {
            [
                (c[0] * k).min(255.0) as u8,
                (c[1] * k).min(255.0) as u8,
                (c[2] * k).min(255.0) as u8,
            ]
        };
        assert!(red.contains(s(&RED)), "red ×{k}");
        assert!(yellow.contains(s(&YELLOW)), "yellow ×{k}");
        for d in [ORANGE, BROWN] {
            assert!(!red.contains(s(&d)) && !yellow.contains(s(&d)), "{d:?} ×{k}");
        }
        assert!(!red.contains(s(&[110.0, 110.0, 110.0])));
        assert!(!yellow.contains(s(&[110.0, 110.0, 110.0])));
    }
    assert!(!red.contains([255, 255, 255]) && !yellow.contains([255, 255, 255]));
}

#[test]
fn clean_centroid_accuracy() {
    let cfg = VisionConfig::default();
    for (base, class) in [(RED, ColorClass::red()), (YELLOW, ColorClass::yellow())] {
        let errs = sweep(&base, &class, &cfg, None);
        let (med, max) = stats(&errs);
        eprintln!("clean {class:?}: median {med:.3} max {max:.3} px");
        assert!(med <= 0.15, "median {med}");
    }
}

#[test]
fn jpeg_centroid_accuracy() {
    let cfg = VisionConfig::default();
    for (base, class) in [(RED, ColorClass::red()), (YELLOW, ColorClass::yellow())] {
        for q in [85, 185] {
            let errs = sweep(&base, &class, &cfg, Some(q));
            let (med, max) = stats(&errs);
            eprintln!("jpeg {q} {base:?}: median {med:.3} max {max:.3} px");
            assert!(med <= 0.5, "median {med}");
        }
    }
}

fn bias(errs: &[(f64, f64)]) -> (f64, f64) {
    let n = errs.len() as f64;
    (
        errs.iter().map(|e| e.0).sum::<f64>() / n,
        errs.iter().map(|e| e.1).sum::<f64>() / n,
    )
}

#[test]
#[ignore = "diagnostic: prints bias of soft and binary centroids"]
fn diagnostic_bias() {
    for soft in [true, false] {
        let cfg = VisionConfig {
            soft_edges: soft,
            ..VisionConfig::default()
        };
        for (base, class) in [(RED, ColorClass::red()), (YELLOW, ColorClass::yellow())] {
            for jpeg in [None, Some(85), Some(185)] {
                let errs = sweep(&base, &class, &cfg, jpeg);
                let (med, max) = stats(&errs);
                let (bx, by) = bias(&errs);
                eprintln!(
                    "soft {soft} {:?} jpeg {jpeg:?}: median {med:.3} max {max:.3} bias ({bx:.3}, {by:.3})",
                    base
                );
            }
        }
    }
}

/// A scene: the red mark and the yellow ball, plus optional extra discs.
fn scene(seed: u64, extra: &[(f64, f64, f64, [f64; 3])]) -> RgbImage {
    let mut img = background(seed);
    paint_sphere(&mut img, 210.3, 240.6, 20.0, &RED);
    paint_sphere(&mut img, 420.7, 200.2, 40.0, &YELLOW);
    for (cx, cy, r, c) in extra {
        paint_sphere(&mut img, *cx, *cy, *r, c);
    }
    img
}

const RED_AT: PixelUv = PixelUv { u: 210.3, v: 240.6 };
const YELLOW_AT: PixelUv = PixelUv { u: 420.7, v: 200.2 };

#[test]
fn highlight_is_part_of_the_blob() {
    let img = scene(1, &[]);
    // The highlight's core is white, hence outside both classes ...
    let mask = class_mask(&img, &ColorClass::yellow());
    let holes = (380..460)
        .flat_map(|x| (160..240).map(move |y| (x, y)))
        .filter(|&(x, y)| {
            let (dx, dy) = (x as f64 - YELLOW_AT.u, y as f64 - YELLOW_AT.v);
            dx.hypot(dy) < 30.0 && mask.get_pixel(x, y)[0] == 0
        })
        .count();
    assert!(holes > 5, "the test scene should have a highlight hole, {holes}");
    // ... but the filled blob has the disc's area (π 40² = 5027; ±2 % for the rim).
    let b = detect_marker(&img, &ColorClass::yellow(), &VisionConfig::default()).unwrap();
    let disc = std::f64::consts::PI * 40.0 * 40.0;
    assert!((b.area_px as f64 - disc).abs() < 0.02 * disc, "{}", b.area_px);
    assert!(b.roundness > 0.95, "{}", b.roundness);
    assert!(b.confidence > 0.9, "{}", b.confidence);
}

#[test]
fn both_markers_under_lighting_changes() {
    let cfg = VisionConfig::default();
    let base = scene(2, &[]);
    for k in [0.8, 1.0, 1.2] {
        let img = scale_lighting(&base, k);
        let (t, e) = detect_both(&img, &cfg);
        let (t, e) = (t.unwrap(), e.unwrap());
        // Clipping at 1.2 and shading change the rim colour only slightly: stay well
        // under the clean-frame tolerance scaled by 2.
        assert!(t.centroid.distance(&YELLOW_AT) < 0.3, "×{k}: {:?}", t.centroid);
        assert!(e.centroid.distance(&RED_AT) < 0.3, "×{k}: {:?}", e.centroid);
    }
}

#[test]
fn orange_and_brown_distractors_are_ignored() {
    let cfg = VisionConfig::default();
    // Larger than the markers, so that they would win if they passed the colour test.
    let extra = [
        (100.0, 100.0, 45.0, ORANGE),
        (540.0, 380.0, 45.0, BROWN),
        (300.0, 400.0, 30.0, ORANGE),
        (120.0, 380.0, 30.0, BROWN),
    ];
    let base = scene(3, &extra);
    for k in [0.8, 1.0, 1.2] {
        for jpeg in [false, true] {
            let img = scale_lighting(&base, k);
            let img = if jpeg { jpeg_roundtrip(&img, 85) } else { img };
            let (t, e) = detect_both(&img, &cfg);
            let t = t.unwrap_or_else(|err| panic!("×{k} jpeg {jpeg}: target {err}"));
            let e = e.unwrap_or_else(|err| panic!("×{k} jpeg {jpeg}: end-effector {err}"));
            assert!(t.centroid.distance(&YELLOW_AT) < 0.5, "{:?}", t.centroid);
            assert!(e.centroid.distance(&RED_AT) < 0.5, "{:?}", e.centroid);
            assert!(t.confidence > 0.8 && e.confidence > 0.8, "{t:?} {e:?}");
        }
    }
}

#[test]
fn missing_marker_is_not_found() {
    let mut img = background(4);
    paint_sphere(&mut img, 420.7, 200.2, 40.0, &YELLOW);
    paint_sphere(&mut img, 200.0, 200.0, 25.0, &ORANGE);
    let cfg = VisionConfig::default();
    assert_eq!(
        detect_marker(&img, &ColorClass::red(), &cfg),
        Err(MarkerError::NotFound)
    );
    let err = detect_markers(&img, &img, &cfg).unwrap_err();
    assert_eq!(err.marker, Marker::EndEffector);
    assert_eq!(err.side, Side::Left);
    assert_eq!(err.to_string(), "end-effector not found in left image");
}

#[test]
fn marker_cut_by_the_border_is_clipped() {
    let cfg = VisionConfig::default();
    for (cx, cy) in [(10.0, 240.0), (630.5, 100.0), (300.0, 5.0), (300.0, 490.0)] {
        let mut img = background(5);
        paint_sphere(&mut img, cx, cy, 25.0, &RED);
        assert_eq!(
            detect_marker(&img, &ColorClass::red(), &cfg),
            Err(MarkerError::Clipped),
            "at ({cx}, {cy})"
        );
    }
    // A region touching the border never competes, however large: a round disc inside
    // the image is the marker.
    let mut img = background(5);
    paint_sphere(&mut img, 10.0, 240.0, 60.0, &RED);
    paint_sphere(&mut img, 300.0, 240.0, 12.0, &RED);
    let b = detect_marker(&img, &ColorClass::red(), &cfg).unwrap();
    assert!(
        b.centroid.distance(&PixelUv::new(300.0, 240.0)) < 0.3,
        "{:?}",
        b.centroid
    );
}

#[test]
fn two_equal_balls_are_ambiguous() {
    let cfg = VisionConfig::default();
    let img = scene(6, &[(150.0, 100.0, 40.0, YELLOW)]);
    assert_eq!(
        detect_marker(&img, &ColorClass::yellow(), &cfg),
        Err(MarkerError::Ambiguous {
            candidates: 2,
            colour: "yellow"
        })
    );
    // In a pair, a second ball 100 rows away cannot be the target of the other view: the
    // stereo pairing resolves it. On the same row, it stays ambiguous.
    let d = detect_markers(&scene(6, &[]), &img, &cfg).unwrap();
    assert!(d.target_right.centroid.distance(&YELLOW_AT) < 0.3);
    let same_row = scene(6, &[(250.0, 200.2, 40.0, YELLOW)]);
    let err = detect_markers(&scene(6, &[]), &same_row, &cfg).unwrap_err();
    assert_eq!(
        err.to_string(),
        "target ambiguous: 2 round yellow candidates in right image"
    );
    // The red mark is unaffected.
    assert!(detect_marker(&img, &ColorClass::red(), &cfg).is_ok());
    // A clearly smaller second ball is not ambiguous, but lowers the confidence.
    let img = scene(6, &[(150.0, 100.0, 20.0, YELLOW)]);
    let b = detect_marker(&img, &ColorClass::yellow(), &cfg).unwrap();
    assert!(b.centroid.distance(&YELLOW_AT) < 0.3);
    assert!(b.confidence < 0.8, "{}", b.confidence);
}

#[test]
fn detect_markers_returns_the_four_blobs() {
    let cfg = VisionConfig::default();
    let left = scene(7, &[]);
    let mut right = background(8);
    paint_sphere(&mut right, 180.0, 240.0, 20.0, &RED);
    paint_sphere(&mut right, 380.0, 200.0, 40.0, &YELLOW);
    let d = detect_markers(&left, &right, &cfg).unwrap();
    let px = d.pixels();
    assert!(px.target.left.distance(&YELLOW_AT) < 0.3);
    assert!(px.end_effector.left.distance(&RED_AT) < 0.3);
    assert!(px.target.right.distance(&PixelUv::new(380.0, 200.0)) < 0.3);
    assert!(px.end_effector.right.distance(&PixelUv::new(180.0, 240.0)) < 0.3);
    assert!(d.min_confidence() > 0.8);
    assert_eq!(d.blob(Marker::Target, Side::Right), &d.target_right);
}

#[test]
fn small_and_odd_blobs_are_reported() {
    let cfg = VisionConfig::default();
    let mut img = background(9);
    paint_sphere(&mut img, 300.0, 200.0, 3.0, &RED);
    assert!(matches!(
        detect_marker(&img, &ColorClass::red(), &cfg),
        Err(MarkerError::TooSmall { .. })
    ));
    // A thin bar: right size, not round.
    let mut img = background(9);
    for y in 200..206 {
        for x in 100..200 {
            img.put_pixel(x, y, Rgb([200, 25, 25]));
        }
    }
    assert!(matches!(
        detect_marker(&img, &ColorClass::red(), &cfg),
        Err(MarkerError::NotRound { .. })
    ));
}

#[test]
fn config_loads_from_a_partial_toml_table() {
    #[derive(Deserialize)]
    struct File {
        vision: VisionConfig,
    }
    let f: File = toml::from_str("[vision]\nmin_area_px = 80\n[vision.end_effector]\nhue_max_deg = 15.0\n").unwrap();
    assert_eq!(f.vision.min_area_px, 80);
    assert_eq!(f.vision.end_effector.hue_max_deg, 15.0);
    assert_eq!(f.vision.end_effector.hue_min_deg, 340.0);
    assert_eq!(f.vision.target, ColorClass::yellow());
    assert_eq!(f.vision.tables.target, ColorClassTable::default());
    assert_eq!(f.vision.tables.end_effector.hue_max_deg, Some(15.0));
    assert_eq!(f.vision.tables.end_effector.hue_min_deg, None);
    let s = toml::to_string(&VisionConfig::default()).unwrap();
    let back: VisionConfig = toml::from_str(&s).unwrap();
    // Written out, every field of the marker tables is given.
    assert_eq!(
        VisionConfig {
            tables: MarkerTables::default(),
            ..back
        },
        VisionConfig::default()
    );
}

#[test]
fn every_marker_colour_has_a_preset_and_no_two_presets_share_a_hue() {
    for name in MARKER_COLOURS {
        assert!(ColorClass::preset(name).is_some(), "{name}");
    }
    assert_eq!(ColorClass::preset(" Red "), Some(ColorClass::red()));
    assert_eq!(ColorClass::preset("purple"), None);
    let presets: Vec<ColorClass> = MARKER_COLOURS.iter().filter_map(|n| ColorClass::preset(n)).collect();
    // Saturated colours of every hue (HSV with S = 0.8, V = 200), a quarter degree apart.
    for q in 0..1440 {
        let h = q as f64 / 4.0;
        let (v, s) = (200.0, 0.8);
        let c = v * s;
        let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
        let (r, g, b) = match (h / 60.0) as u32 {
            0 => (c, x, 0.0),
            1 => (x, c, 0.0),
            2 => (0.0, c, x),
            3 => (0.0, x, c),
            4 => (x, 0.0, c),
            _ => (c, 0.0, x),
        };
        let m = v - c;
        let rgb = [(r + m).round() as u8, (g + m).round() as u8, (b + m).round() as u8];
        let n = presets.iter().filter(|p| p.contains(rgb)).count();
        assert!(n <= 1, "hue {h}: {rgb:?} in {n} presets");
    }
}

#[test]
fn green_and_blue_markers_are_found_with_their_presets() {
    const GREEN: [f64; 3] = [40.0, 170.0, 60.0];
    const BLUE: [f64; 3] = [40.0, 70.0, 200.0];
    let cfg = VisionConfig::default().for_marker_colours("green", "blue").unwrap();
    assert_eq!(
        (&cfg.target, &cfg.end_effector),
        (&ColorClass::green(), &ColorClass::blue())
    );
    let draw = |shift: f64, seed: u64| {
        let mut img = background(seed);
        paint_sphere(&mut img, 210.3 + shift, 240.6, 20.0, &BLUE);
        paint_sphere(&mut img, 420.7 + shift, 200.2, 40.0, &GREEN);
        img
    };
    let d = detect_markers(&draw(0.0, 3), &draw(-30.0, 4), &cfg).unwrap();
    let px = d.pixels();
    assert!(px.target.left.distance(&YELLOW_AT) < 0.3, "{:?}", px.target.left);
    assert!(
        px.end_effector.left.distance(&RED_AT) < 0.3,
        "{:?}",
        px.end_effector.left
    );
    assert!(px.target.right.distance(&PixelUv::new(390.7, 200.2)) < 0.3);
    assert!(px.end_effector.right.distance(&PixelUv::new(180.3, 240.6)) < 0.3);
    // The default classes find neither.
    assert!(detect_markers(&draw(0.0, 3), &draw(-30.0, 4), &VisionConfig::default()).is_err());
}

#[test]
fn marker_colours_swap_the_classes_and_keep_the_tables_tweaks() {
    let d = VisionConfig::default();
    assert_eq!(d.for_marker_colours("yellow", "red").unwrap(), d);
    assert_eq!(d.for_marker_colours("YELLOW", " red").unwrap(), d);
    let swapped = d.for_marker_colours("red", "yellow").unwrap();
    assert_eq!(
        (&swapped.target, &swapped.end_effector),
        (&ColorClass::red(), &ColorClass::yellow())
    );
    // A table's fields apply over the colour the recording names; a marker of its
    // default colour keeps its class, set in a file or in code.
    #[derive(Deserialize)]
    struct File {
        vision: VisionConfig,
    }
    let f: File = toml::from_str(
        "[vision.target]
min_saturation = 0.5
[vision.end_effector]
min_value = 60
",
    )
    .unwrap();
    let v = f.vision.for_marker_colours("blue", "red").unwrap();
    assert_eq!(
        v.target,
        ColorClass {
            min_saturation: 0.5,
            ..ColorClass::blue()
        }
    );
    assert_eq!(
        v.end_effector,
        ColorClass {
            min_value: 60,
            ..ColorClass::red()
        }
    );
    assert_eq!(v.for_marker_colours("blue", "red").unwrap(), v, "idempotent");
    let in_code = VisionConfig {
        target: ColorClass {
            hue_min_deg: 45.0,
            ..ColorClass::yellow()
        },
        ..VisionConfig::default()
    };
    assert_eq!(in_code.for_marker_colours("yellow", "red").unwrap(), in_code);

    let e = d.for_marker_colours("purple", "red").unwrap_err().to_string();
    assert_eq!(
        e,
        "markers.target \"purple\" is not a supported marker colour (supported: red, yellow, green, blue)"
    );
    let e = d.for_marker_colours("yellow", "").unwrap_err().to_string();
    assert!(e.starts_with("markers.end_effector \"\" is not"), "{e}");
    let e = d.for_marker_colours("red", "Red").unwrap_err();
    assert!(matches!(e, MarkerColourError::Same { .. }), "{e}");
}

#[test]
fn orange_ball_highlight_is_not_a_target() {
    let cfg = VisionConfig::default();
    for r in [15.0, 25.0, 35.0, 45.0, 60.0] {
        let mut img = background(10);
        paint_sphere(&mut img, 300.3, 220.6, r, &ORANGE);
        for k in [0.8, 1.0, 1.2] {
            let img = scale_lighting(&img, k);
            for jpeg in [false, true] {
                let img = if jpeg { jpeg_roundtrip(&img, 85) } else { img.clone() };
                // White added to orange clips R and turns the highlight's rim
                // yellow (hue ≈ 50°): a ring, which the roundness test rejects.
                let res = detect_marker(&img, &ColorClass::yellow(), &cfg);
                assert!(
                    matches!(res, Err(MarkerError::TooSmall { .. } | MarkerError::NotRound { .. })),
                    "orange r {r} ×{k} jpeg {jpeg}: {res:?}"
                );
                let res = detect_marker(&img, &ColorClass::red(), &cfg);
                assert!(res.is_err(), "orange r {r} ×{k} jpeg {jpeg}: {res:?}");
            }
        }
    }
}

#[test]
#[ignore = "timing sanity check; meaningful only in release"]
fn timing_sanity() {
    let cfg = VisionConfig::default();
    let img = scene(11, &[(100.0, 100.0, 45.0, ORANGE)]);
    let n = 20;
    let t0 = std::time::Instant::now();
    for _ in 0..n {
        let (t, e) = detect_both(&img, &cfg);
        assert!(t.is_ok() && e.is_ok());
    }
    let per = t0.elapsed().as_secs_f64() / n as f64;
    let t1 = std::time::Instant::now();
    for _ in 0..n {
        std::hint::black_box(classify(&img, &[&cfg.target, &cfg.end_effector]));
    }
    let cls = t1.elapsed().as_secs_f64() / n as f64;
    let labels = classify(&img, &[&cfg.target, &cfg.end_effector]);
    let t2 = std::time::Instant::now();
    for _ in 0..n {
        std::hint::black_box(components(&labels));
    }
    let comp = t2.elapsed().as_secs_f64() / n as f64;
    eprintln!(
        "per image: {:.2} ms (classify {:.2} ms, components+moments {:.2} ms)",
        per * 1e3,
        cls * 1e3,
        comp * 1e3
    );
}

#[test]
fn touching_markers_do_not_bias_each_other() {
    let cfg = VisionConfig::default();
    // The red mark in front of the yellow ball's rim, as when Q reaches P.
    for (dx, dy) in [(55.0, 0.0), (0.0, 58.0), (-42.0, -42.0)] {
        let mut img = background(12);
        paint_sphere(&mut img, 300.0, 240.0, 40.0, &YELLOW);
        let (qx, qy) = (300.3 + dx, 240.6 + dy);
        paint_sphere(&mut img, qx, qy, 20.0, &RED);
        let e = detect_marker(&img, &ColorClass::red(), &cfg).unwrap();
        // The unoccluded red mark keeps the clean-frame accuracy.
        assert!(
            e.centroid.distance(&PixelUv::new(qx, qy)) < 0.15,
            "({dx}, {dy}): {:?}",
            e.centroid
        );
    }
}

/// The fast pipeline (runs + union-find) gives exactly the reference pipeline's
/// (imageproc labelling) results, on clean, JPEG, cluttered and failing frames.
#[test]
fn fast_pipeline_matches_the_reference() {
    let cfg = VisionConfig::default();
    let extra = [
        (100.0, 100.0, 45.0, ORANGE),
        (540.0, 380.0, 45.0, BROWN),
        (300.0, 400.0, 30.0, ORANGE),
        (150.0, 300.0, 20.0, YELLOW),
        (500.0, 100.0, 6.0, RED),
    ];
    let mut frames = vec![
        scene(20, &[]),
        scene(21, &extra),
        scene(6, &[(150.0, 100.0, 40.0, YELLOW)]),
    ];
    frames.push(jpeg_roundtrip(&frames[1], 85));
    frames.push(jpeg420_roundtrip(&frames[0], 85));
    frames.push(scale_lighting(&frames[1], 1.2));
    let mut clipped = background(22);
    paint_sphere(&mut clipped, 10.0, 240.0, 25.0, &RED);
    paint_sphere(&mut clipped, 639.0, 479.0, 30.0, &YELLOW);
    frames.push(clipped);
    let mut touching = background(12);
    paint_sphere(&mut touching, 300.0, 240.0, 40.0, &YELLOW);
    paint_sphere(&mut touching, 355.3, 240.6, 20.0, &RED);
    frames.push(touching);
    frames.push(RgbImage::from_pixel(7, 5, Rgb([200, 20, 20])));
    frames.push(RgbImage::from_pixel(9, 1, Rgb([200, 20, 20])));
    for (i, img) in frames.iter().enumerate() {
        assert_eq!(detect_both(img, &cfg), detect_both_reference(img, &cfg), "frame {i}");
        let classes = [&cfg.target, &cfg.end_effector];
        assert_eq!(classify(img, &classes), classify_reference(img, &classes), "frame {i}");
    }
    // A random label pattern stresses the run labelling (diagonal contacts, class
    // boundaries inside a run).
    let mut rng = SimRng::new(23);
    let mut img = RgbImage::from_pixel(64, 48, Rgb([110, 110, 110]));
    for p in img.pixels_mut() {
        let u = rng.uniform_in(0.0, 1.0);
        if u < 0.3 {
            *p = Rgb([200, 25, 25]);
        } else if u < 0.55 {
            *p = Rgb([230, 200, 30]);
        }
    }
    let labels = classify(&img, &[&cfg.target, &cfg.end_effector]);
    let reference = components(&labels);
    let seg = segment(&img, &[&cfg.target, &cfg.end_effector]);
    assert_eq!(seg.moments.len(), reference.moments.len());
    for (a, b) in seg.moments.iter().zip(&reference.moments) {
        assert_eq!(
            (
                a.class, a.n, a.sx, a.sy, a.sxx, a.syy, a.sxy, a.min_x, a.max_x, a.min_y, a.max_y
            ),
            (
                b.class, b.n, b.sx, b.sy, b.sxx, b.syy, b.sxy, b.min_x, b.max_x, b.min_y, b.max_y
            )
        );
    }
    let small = VisionConfig {
        min_area_px: 1,
        min_roundness: 0.0,
        ambiguity_ratio: 2.0,
        ..VisionConfig::default()
    };
    assert_eq!(detect_both(&img, &small), detect_both_reference(&img, &small));
}

/// The prefilter is a superset of both colour tests, and the row form (over byte
/// offsets) agrees with the per-pixel form, on every RGB colour.
#[test]
fn row_prefilter_matches_the_pixel_prefilter() {
    let ints = [IntClass::new(&ColorClass::yellow()), IntClass::new(&ColorClass::red())];
    let pre = Prefilter::new(&ints);
    let mut row = vec![0u8; 3 * 257];
    let mut flags = vec![0u8; 3 * 257];
    let mut flagged = Vec::new();
    for r in 0..=255u8 {
        for g in 0..=255u8 {
            for b in 0..=255u8 {
                row[3 * b as usize..3 * b as usize + 3].copy_from_slice(&[r, g, b]);
            }
            row[768..771].copy_from_slice(&[g, r, 7]);
            pre.test_row(&row, &mut flags);
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                if simd > Simd::detect() {
                    continue;
                }
                let mut other = vec![0u8; flags.len()];
                Prefilter { simd, ..pre }.test_row(&row, &mut other);
                assert_eq!(flags[..row.len() - 2], other[..row.len() - 2], "{simd:?} r {r} g {g}");
            }
            flagged.clear();
            for_each_flagged_pixel(&flags, 257, |x| flagged.push(x));
            let expect: Vec<usize> = (0..257)
                .filter(|&x| pre.test(row[3 * x], row[3 * x + 1], row[3 * x + 2]))
                .collect();
            assert_eq!(flagged, expect, "r {r} g {g}");
            for x in 0..257 {
                let px = [row[3 * x], row[3 * x + 1], row[3 * x + 2]];
                if class_of(&ints, px) != 0 {
                    assert!(pre.test(px[0], px[1], px[2]), "{px:?}");
                }
            }
        }
    }
}

/// The integer HSV with the reciprocal table gives exactly the hue of the plain `i32`
/// divisions, on every RGB colour.
#[test]
fn reciprocal_hue_matches_integer_division() {
    for r in 0..=255u8 {
        for g in 0..=255u8 {
            for b in 0..=255u8 {
                let p = IntHsv::of([r, g, b]);
                let (ri, gi, bi) = (r as i32, g as i32, b as i32);
                let max = ri.max(gi).max(bi);
                let c = max - ri.min(gi).min(bi);
                assert_eq!((p.max, p.c), (max, c));
                if c == 0 {
                    continue;
                }
                assert_eq!(p.h, hue_by_division([ri, gi, bi], max, c), "({r}, {g}, {b})");
            }
        }
    }
}

/// The centroid error (u, v) of a red and a yellow sphere at the sub-pixel offsets
/// k/4 px (k = 0..8, both phases of the 2×2 chroma grid, along u and along v at once),
/// radius `r`, after a round trip through the renderer's 4:2:0 q85 encoder and the
/// pipeline's decoder.
fn errors_420(cfg: &VisionConfig, r: f64) -> Vec<(f64, f64)> {
    let bg = background(11);
    let mut errs = Vec::new();
    for (base, class) in [(RED, ColorClass::red()), (YELLOW, ColorClass::yellow())] {
        for k in 0..8 {
            let (cx, cy) = (301.0 + k as f64 / 4.0, 203.0 + k as f64 / 4.0);
            let mut img = bg.clone();
            paint_sphere(&mut img, cx, cy, r, &base);
            let bytes = crate::codec::encode_jpeg_with(&img, 85, crate::codec::ChromaSampling::Half).expect("encodes");
            let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
                .expect("decodes")
                .to_rgb8();
            let b = detect_marker(&img, &class, cfg).expect("found");
            errs.push((b.centroid.u - cx, b.centroid.v - cy));
        }
    }
    errs
}

/// The phase spread a centroid may show under 4:2:0 q85, from the physics of the luma
/// unmixing (the bound of [`centroids_under_420_jpeg_do_not_depend_on_the_chroma_grid_phase`]).
///
/// Under the luma unmixing a band pixel's membership is α = (Y − Y_out)/(Y_in − Y_out) on
/// full-resolution luma, which chroma subsampling does not touch, so what is left to
/// depend on the disc's position is luma noise:
/// - σ_Y: the background's noise (σ 2 common, σ 1 per channel: √(2² + 0.447) = 2.1
///   levels of luma) and about as much from q85 quantisation (`MIN_LUMA_CONTRAST`'s
///   figure): σ_Y = 2.1·√2 ≈ 3 levels;
/// - σ_α = σ_Y / ΔY per band pixel, ΔY the least luma contrast between the rim and the
///   background;
/// - the centroid: the band is two rings (inside and outside the mask) of 2πr pixels at
///   radius r, each pixel's α error moving the centroid by δα·(x − c)/(πr²), so
///   σ_c = σ_α·√(Σ(x − c)²)/(πr²) = σ_α·√(2πr³)/(πr²) = σ_α·√(2/(πr));
/// - the spread is the range of 8 such errors (one per phase): its 99th percentile is
///   5.0 σ for 8 independent normal values (4.97 by simulation; neighbouring phases share
///   the background, which only narrows it).
///
/// So the bound is 5.0·(σ_Y/ΔY)·√(2/(πr)). The red mark's luma (77 at full shade, 65 on
/// the lit rim, 27 on the dark one) stays under the background's (110 ± 6) all round:
/// ΔY ≥ 104 − 65 = 39, bound 0.095 / 0.075 / 0.062 px at r = 10.3 / 16.6 / 24.1. The
/// yellow one's (190 at full shade, 160 lit, 66 dark) crosses the background's on two
/// arcs, where luma is used down to `MIN_LUMA_CONTRAST` = 20 levels (under it the rim
/// follows the disc's outline, which adds no noise): ΔY ≥ 20, bound 0.185 / 0.145 /
/// 0.121 px.
fn phase_spread_bound_px(r: f64, least_luma_contrast: f64) -> f64 {
    let sigma_y = 2.1 * std::f64::consts::SQRT_2;
    5.0 * (sigma_y / least_luma_contrast) * (2.0 / (std::f64::consts::PI * r)).sqrt()
}

/// Least luma contrast between the rim and the background of `errors_420`'s marks (see
/// [`phase_spread_bound_px`]): red, yellow.
const LEAST_LUMA_CONTRAST: [f64; 2] = [39.0, 20.0];

/// Under 4:2:0 the error of a centroid depends on the phase of the chroma grid against
/// the disc, so two views of one mark disagree: a disparity bias, hence a depth bias
/// (10 mm per px of disparity at 1 m on the paper's rig: Z²/(f·b) = 1000²/(800·120)).
/// Two views of one mark fall on two phases; the disparity error along u is the
/// difference of their errors. The bars (r_pq median 2 mm, centroid median
/// 0.15 px) ask that a typical pair of views differ by well under 0.15 px: the median
/// over the 28 pairs of the 8 phases must stay under 0.1 px (measured: ≤ 0.07 px), and
/// every error under 0.2 px. The worst pair (the spread, max − min over the phases) is
/// held to [`phase_spread_bound_px`], derived from the luma noise, for both marks: red
/// measured 0.070 / 0.042 / 0.028 px against 0.095 / 0.075 / 0.062, yellow 0.143 /
/// 0.076 / 0.055 against 0.185 / 0.145 / 0.121 (0.151 / 0.153 / 0.180 before its weak
/// arcs followed the disc's outline, see
/// [`yellow_centroid_under_420_jpeg_is_within_its_noise_bound`]). Over radii 10–24 px
/// the RGB unmixing's worst error is 0.39–0.46 px (the yellow ball) and its spread up
/// to 0.28 px.
#[test]
fn centroids_under_420_jpeg_do_not_depend_on_the_chroma_grid_phase() {
    let cfg = VisionConfig::default();
    assert_eq!(cfg.edge_unmixing, EdgeUnmixing::Auto);
    for r in [10.3, 16.6, 24.1] {
        let errs = errors_420(&cfg, r);
        for ((half, name), dy) in errs.chunks(8).zip(["red", "yellow"]).zip(LEAST_LUMA_CONTRAST) {
            for (coord, f) in [("u", (|e: &(f64, f64)| e.0) as fn(&(f64, f64)) -> f64), ("v", |e| e.1)] {
                let v: Vec<f64> = half.iter().map(f).collect();
                let mut pairs: Vec<f64> = (0..v.len())
                    .flat_map(|i| (i + 1..v.len()).map(move |j| (i, j)))
                    .map(|(i, j)| (v[i] - v[j]).abs())
                    .collect();
                pairs.sort_by(f64::total_cmp);
                let (median, spread) = (pairs[pairs.len() / 2], pairs[pairs.len() - 1]);
                assert!(
                    median <= 0.1,
                    "{name} r {r}: median pair difference along {coord} {median:.3} px"
                );
                let bound = phase_spread_bound_px(r, dy);
                assert!(
                    spread <= bound,
                    "{name} r {r}: spread along {coord} {spread:.3} px over {bound:.3}"
                );
            }
            let worst = half.iter().map(|e| e.0.hypot(e.1)).fold(0.0, f64::max);
            assert!(worst <= 0.2, "{name} r {r}: error up to {worst:.3} px");
        }
    }
}

/// The yellow mark's phase spread under 4:2:0 q85 within [`phase_spread_bound_px`] (ΔY
/// ≥ 20), along u and v. Failed before the outline fill (`refine/outline.rs`): along u
/// 0.153 px at r = 16.6 (bound 0.145) and 0.180 px at r = 24.1 (bound 0.121), the
/// errors falling steadily from +0.10 to −0.08 px over the 8 phases. Per 22.5° sector of
/// the rim, the phase-dependent part came from the arcs where the rim's luma meets the
/// background's (lower left, upper right): there the colour test, on chroma spread by
/// the subsampling, extends the mask 1–2 px past the edge, the band falls back to the
/// RGB unmixing, and pixels with no coverage weighed 0.3–0.6 while partly covered rim
/// pixels weighed 1. Widening the unmixing over the chroma transition, on RGB, made it
/// worse (0.23–0.29 px: q85 chroma quantisation is as phase-dependent as the upsampling);
/// removing the band-inside pixels that luma calls background, or unmixing one ring
/// deeper against a deeper Y_in, still failed at one radius and moved the common error
/// by +0.1–0.3 px. Now those arcs take their coverage from the disc the arcs with luma
/// contrast fix: 0.143 / 0.076 / 0.052 px along u, 0.130 / 0.065 / 0.055 along v, at
/// r = 10.3 / 16.6 / 24.1.
#[test]
fn yellow_centroid_under_420_jpeg_is_within_its_noise_bound() {
    let cfg = VisionConfig::default();
    for r in [10.3, 16.6, 24.1] {
        let errs = errors_420(&cfg, r);
        let bound = phase_spread_bound_px(r, LEAST_LUMA_CONTRAST[1]);
        for coord in 0..2 {
            let v: Vec<f64> = errs[8..].iter().map(|e| if coord == 0 { e.0 } else { e.1 }).collect();
            let spread = v.iter().copied().fold(f64::MIN, f64::max) - v.iter().copied().fold(f64::MAX, f64::min);
            assert!(
                spread <= bound,
                "yellow r {r}: spread along {} {spread:.3} px over {bound:.3}",
                ["u", "v"][coord]
            );
        }
    }
}

/// A noise-free lossless frame (a flat grey background, as a renderer writes with its
/// noise off) is not taken for subsampled chroma: the shaded rim of the red mark lowers
/// its chroma (Cr scales with brightness) while its luma, already under the grey's,
/// passes the inside colour's and clamps, so the fuzz ratio measured against the lit
/// side's colour reached 2.3 on `fixtures/distortion` (threshold then 2.1) and the luma
/// unmixing moved the left centroid by 0.05–0.07 px at 4 of its 12 stations. Measured
/// against the nearest inside pixel (the rim's own shading) the ratio is 0.9–1.5 on the
/// noise-free fixtures and 1.9–3.1 on rendered 4:2:0 q85. Here, on every station of that
/// fixture, both views, both marks, the automatic choice must give exactly the RGB
/// unmixing's centroid.
#[test]
fn noise_free_lossless_frames_keep_the_rgb_unmixing() {
    let rgb = VisionConfig {
        edge_unmixing: EdgeUnmixing::Rgb,
        ..VisionConfig::default()
    };
    let auto = VisionConfig::default();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/distortion");
    for frame in (9..120).step_by(10) {
        for side in ["left", "right"] {
            let path = dir.join(side).join(format!("{frame:06}.png"));
            let img = image::open(&path).expect("fixture frame").to_rgb8();
            for class in [ColorClass::red(), ColorClass::yellow()] {
                let a = detect_marker(&img, &class, &auto).expect("found");
                let b = detect_marker(&img, &class, &rgb).expect("found");
                assert_eq!(a.centroid, b.centroid, "{}: auto unmixed on luma", path.display());
            }
        }
    }
}

/// Fills the pixels of `img` where `inside(x, y)` with a flat colour.
fn paint_region(img: &mut RgbImage, rgb: [u8; 3], inside: impl Fn(f64, f64) -> bool) {
    for (x, y, p) in img.enumerate_pixels_mut() {
        if inside(x as f64, y as f64) {
            *p = Rgb(rgb);
        }
    }
}

/// A pair of views of the two markers: left as [`scene`], right shifted 60 px left
/// (disparity 60 px), each with `extra` painted over it.
fn pair_with(extra: impl Fn(&mut RgbImage, f64)) -> (RgbImage, RgbImage) {
    let mut left = scene(30, &[]);
    extra(&mut left, 0.0);
    let mut right = background(31);
    paint_sphere(&mut right, RED_AT.u - 60.0, RED_AT.v, 20.0, &RED);
    paint_sphere(&mut right, YELLOW_AT.u - 60.0, YELLOW_AT.v, 40.0, &YELLOW);
    extra(&mut right, -40.0);
    (left, right)
}

fn assert_markers_found(left: &RgbImage, right: &RgbImage) {
    let d = detect_markers(left, right, &VisionConfig::default()).unwrap();
    let px = d.pixels();
    let shifted = |p: PixelUv| PixelUv::new(p.u - 60.0, p.v);
    assert!(px.end_effector.left.distance(&RED_AT) < 0.3, "{:?}", px.end_effector);
    assert!(
        px.end_effector.right.distance(&shifted(RED_AT)) < 0.3,
        "{:?}",
        px.end_effector
    );
    assert!(px.target.left.distance(&YELLOW_AT) < 0.3, "{:?}", px.target);
    assert!(px.target.right.distance(&shifted(YELLOW_AT)) < 0.3, "{:?}", px.target);
}

#[test]
fn a_bigger_red_region_touching_the_border_does_not_win() {
    // An orange-red region 8 times the mark's area, cut by the left and bottom borders
    // (a suit, a motorcycle), in both views.
    let (left, right) = pair_with(|img, du| {
        paint_region(img, [215, 60, 30], |x, y| (x - 40.0 - du).hypot(y - 470.0) < 160.0);
    });
    assert_markers_found(&left, &right);
}

#[test]
fn a_bigger_red_region_that_is_not_a_disc_does_not_win() {
    // A red square (round by its moments, but it overfills its circle) and a red bar,
    // both larger than the mark, inside the image.
    let (left, right) = pair_with(|img, du| {
        paint_region(img, [200, 30, 25], |x, y| {
            (460.0..530.0).contains(&(x - du)) && (330.0..400.0).contains(&y)
        });
        paint_region(img, [200, 30, 25], |x, y| {
            (60.0..160.0).contains(&(x - du)) && (60.0..80.0).contains(&y)
        });
    });
    assert_markers_found(&left, &right);
}

#[test]
fn two_round_red_discs_on_the_same_row_are_ambiguous() {
    let (left, right) = pair_with(|img, du| paint_sphere(img, 320.0 + du, RED_AT.v, 20.0, &RED));
    let err = detect_markers(&left, &right, &VisionConfig::default()).unwrap_err();
    assert_eq!(err.marker, Marker::EndEffector);
    assert_eq!(
        err.reason,
        MarkerError::Ambiguous {
            candidates: 2,
            colour: "red"
        }
    );
    // A clearly smaller red disc is no rival.
    let (left, right) = pair_with(|img, du| paint_sphere(img, 320.0 + du, RED_AT.v, 9.0, &RED));
    assert_markers_found(&left, &right);
}

#[test]
fn a_partly_hidden_mark_is_occluded() {
    // The yellow ball in front of half of the red mark, in the left view.
    let mut left = background(32);
    paint_sphere(&mut left, 300.0, 240.0, 20.0, &RED);
    paint_sphere(&mut left, 345.0, 240.0, 40.0, &YELLOW);
    let (_, right) = pair_with(|_, _| {});
    let err = detect_markers(&left, &right, &VisionConfig::default()).unwrap_err();
    assert_eq!((err.marker, err.side), (Marker::EndEffector, Side::Left));
    assert_eq!(err.reason, MarkerError::Occluded);
    assert_eq!(
        err.to_string(),
        "end-effector occluded by the other marker in left image"
    );
}

#[test]
fn a_disc_on_the_wrong_row_of_the_other_view_is_no_match() {
    let left = scene(33, &[]);
    let mut right = background(34);
    paint_sphere(&mut right, YELLOW_AT.u - 60.0, YELLOW_AT.v, 40.0, &YELLOW);
    // 80 rows below the left view's mark: no near-parallel rig puts it there.
    paint_sphere(&mut right, RED_AT.u - 60.0, RED_AT.v + 80.0, 20.0, &RED);
    let err = detect_markers(&left, &right, &VisionConfig::default()).unwrap_err();
    assert_eq!((err.marker, err.side), (Marker::EndEffector, Side::Right));
    assert!(
        matches!(err.reason, MarkerError::NoStereoMatch { row_offset_px, .. } if (row_offset_px - 80.0).abs() < 0.5),
        "{err}"
    );
    // The same disc at the right row is matched; so it is at a row offset a rig can have.
    let mut right = background(34);
    paint_sphere(&mut right, YELLOW_AT.u - 60.0, YELLOW_AT.v, 40.0, &YELLOW);
    paint_sphere(&mut right, RED_AT.u - 60.0, RED_AT.v + 20.0, 20.0, &RED);
    assert!(detect_markers(&left, &right, &VisionConfig::default()).is_ok());
    // A disc of twice the radius is no match either.
    let mut right = background(34);
    paint_sphere(&mut right, YELLOW_AT.u - 60.0, YELLOW_AT.v, 40.0, &YELLOW);
    paint_sphere(&mut right, RED_AT.u - 60.0, RED_AT.v, 40.0, &RED);
    let err = detect_markers(&left, &right, &VisionConfig::default()).unwrap_err();
    assert!(matches!(err.reason, MarkerError::NoStereoMatch { .. }), "{err}");
}

/// A background of fur: an orange-peach of a hue near the yellow class's (≈ 30°, as the
/// chelsea photograph beside the ball), with a texture of ±18 levels per pixel over a
/// slow gradient, and σ 2 noise per channel.
fn fur_background(seed: u64) -> RgbImage {
    let mut rng = SimRng::new(seed);
    let mut img = RgbImage::new(W, H);
    for y in 0..H {
        for x in 0..W {
            let slow = 25.0 * ((x as f64 * 0.03).sin() + (y as f64 * 0.021).cos());
            let grain = rng.gaussian(9.0).clamp(-18.0, 18.0);
            let base = [185.0, 125.0, 60.0];
            let mut p = [0u8; 3];
            for (k, c) in p.iter_mut().enumerate() {
                let v = base[k] * (1.0 + (slow + grain) / 200.0) + rng.gaussian(2.0);
                *c = v.round().clamp(0.0, 255.0) as u8;
            }
            img.put_pixel(x, y, Rgb(p));
        }
    }
    img
}

/// The yellow ball on orange fur: the soft-edge unmixing must neither take the ball's
/// dark rim for background (the free-shading model refused because the two hues are
/// close, with a class-strength fallback that reads orange as yellow) nor pick the
/// least yellow hair as a band pixel's background. The bar on real photographs
/// is a centroid error median of 0.2 px; over 8 sub-pixel phases each error stays under it
/// (measured: worst 0.017 px; the former unmixing was 0.21 px off at the second phase
/// here, and 0.33 px on the chelsea photograph).
#[test]
fn yellow_ball_on_orange_fur_keeps_its_centroid() {
    let cfg = VisionConfig::default();
    let mut worst = 0.0f64;
    for k in 0..8 {
        let (cx, cy) = (320.0 + k as f64 / 8.0, 240.0 + k as f64 * 3.0 / 8.0);
        let mut img = fur_background(40 + k);
        paint_sphere(&mut img, cx, cy, 23.0, &YELLOW);
        let b = detect_marker(&img, &ColorClass::yellow(), &cfg).expect("found");
        let e = (b.centroid.u - cx).hypot(b.centroid.v - cy);
        worst = worst.max(e);
        assert!(
            e <= 0.2,
            "phase {k}: centroid ({:.3}, {:.3}) off by {e:.3} px",
            b.centroid.u,
            b.centroid.v
        );
    }
    eprintln!("yellow on fur: worst error {worst:.3} px");
}
