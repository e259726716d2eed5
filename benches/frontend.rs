//! Criterion benchmarks of the front end and of the estimators, each group with an
//! in-process baseline so that figures can be reported as ratios:
//!
//! - `decoders`: our `decode_image` of a textured PNG and a 4:2:0 q85 JPEG pair vs
//!   `zune-png` and `zune-jpeg` called directly (each checked bit-exact first);
//! - `decode_pair`: our `decode_image` of a PNG and a JPEG pair vs the plain
//!   `image::load_from_memory(..).into_rgb8()` (the conversion the product makes: a move);
//! - `segment_pair`: `detect_markers` on a decoded pair vs the reference pipeline
//!   (label image + imageproc `connected_components`), a naive per-pixel float HSV
//!   conversion and threshold of the same pair, and imageproc's `connected_components`
//!   on the pair's class masks alone;
//! - `calibration`: one `calibrate` over a window of 30 stations vs the linear stage
//!   of eqs. (28)–(29) alone;
//! - `r_pq`: eq. (30) on one observation (`estimate_r_pq_rig_mm`) vs the window
//!   estimator (`estimate_relative_position`, Window) without and with the covariance
//!   propagation.
//!
//! Run with short settings on a shared machine:
//! `cargo bench --bench frontend -- --warm-up-time 1 --measurement-time 3`.

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use image::{GrayImage, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};
use nalgebra::{Matrix3, Vector3};
use stereoservo::calibration::{
    CalibrationConfig, HandEyeMode, ParameterPrior, RelativePositionEstimator, Station, UsableCalibration, WindowData,
    calibrate, estimate_relative_position, linear_p1_p5,
};
use stereoservo::model::{MarkerPixels, estimate_r_pq_rig_mm};
use stereoservo::recording::{CompressedFormat, EncodedImage, RecordingMeta, decode_image};
use stereoservo::rig::StereoRig;
use stereoservo::sim::point::Scenario;
use stereoservo::sim::render::{ChromaSampling, ImageEncoding, RenderConfig, encode_image};
use stereoservo::sim::rng::SimRng;
use stereoservo::vision::{VisionConfig, class_mask, detect_both_reference, detect_markers, segment_only};

fn encoded(bytes: Vec<u8>, format: CompressedFormat) -> EncodedImage {
    EncodedImage::Compressed {
        format,
        bytes,
        source: "bench".into(),
    }
}

/// The decoders side by side on the same textured, noisy frames (issue 14): the product's
/// `decode_image` (`png` and `zune-jpeg` through `image`), `zune-png`, and `zune-jpeg`
/// called directly. Each other decoder's output is checked bit-exact against ours first,
/// so a faster one that decodes differently would be found out here.
fn decoders(c: &mut Criterion) {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let scn = Scenario::paper();
    let mut r = common::renderer(&scn, RenderConfig::default());
    let pair = common::paper_pair(&mut r, &scn, 10, 60);
    let limits = RecordingMeta::new(640, 480).limits();
    let mut g = c.benchmark_group("decoders");
    let jpeg = |chroma| ImageEncoding::Jpeg { quality: 85, chroma };
    for (name, enc, format) in [
        ("png", ImageEncoding::Png, CompressedFormat::Png),
        ("jpeg_q85_420", jpeg(ChromaSampling::Half), CompressedFormat::Jpeg),
    ] {
        let bytes = [encode_image(&pair.left, enc), encode_image(&pair.right, enc)];
        let images = bytes.clone().map(|b| encoded(b, format));
        let ours = |e: &EncodedImage| decode_image(e, &limits).expect("decodes").into_raw();
        let rgb = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        let other = |b: &[u8]| -> Vec<u8> {
            match format {
                CompressedFormat::Png => zune_png::PngDecoder::new(ZCursor::new(b))
                    .decode_raw()
                    .expect("zune-png decodes"),
                CompressedFormat::Jpeg => zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(b), rgb)
                    .decode()
                    .expect("zune-jpeg decodes"),
            }
        };
        for (b, e) in bytes.iter().zip(&images) {
            assert!(
                other(b) == ours(e),
                "{name}: the other decoder's pixels differ from ours"
            );
        }
        g.bench_function(format!("ours_decode_image/{name}"), |bn| {
            bn.iter(|| (ours(black_box(&images[0])), ours(black_box(&images[1]))))
        });
        let other_name = if format == CompressedFormat::Png {
            "zune_png"
        } else {
            "zune_jpeg_direct"
        };
        g.bench_function(format!("{other_name}/{name}"), |bn| {
            bn.iter(|| (other(black_box(&bytes[0])), other(black_box(&bytes[1]))))
        });
    }
    g.finish();
}

fn decode_pair(c: &mut Criterion) {
    let scn = Scenario::paper();
    let mut r = common::renderer(&scn, RenderConfig::default());
    let pair = common::paper_pair(&mut r, &scn, 10, 60);
    let limits = RecordingMeta::new(640, 480).limits();
    let mut g = c.benchmark_group("decode_pair");
    for (name, enc, format) in [
        ("png", ImageEncoding::Png, CompressedFormat::Png),
        (
            "jpeg_q90",
            ImageEncoding::Jpeg {
                quality: 90,
                chroma: ChromaSampling::Full,
            },
            CompressedFormat::Jpeg,
        ),
    ] {
        let l = encoded(encode_image(&pair.left, enc), format);
        let rt = encoded(encode_image(&pair.right, enc), format);
        g.bench_function(format!("ours_decode_image/{name}"), |b| {
            b.iter(|| {
                let a = decode_image(black_box(&l), &limits).expect("decodes");
                let b2 = decode_image(black_box(&rt), &limits).expect("decodes");
                (a, b2)
            })
        });
        let (EncodedImage::Compressed { bytes: lb, .. }, EncodedImage::Compressed { bytes: rb, .. }) = (&l, &rt) else {
            unreachable!()
        };
        g.bench_function(format!("baseline_image_load_from_memory/{name}"), |b| {
            b.iter(|| {
                let a = image::load_from_memory(black_box(lb)).expect("decodes").into_rgb8();
                let b2 = image::load_from_memory(black_box(rb)).expect("decodes").into_rgb8();
                (a, b2)
            })
        });
    }
    g.finish();
}

/// The naive front end's first step: per-pixel float HSV (OpenCV's definition, H in
/// degrees) and the two colour thresholds, into two masks.
fn naive_hsv_masks(img: &RgbImage, cfg: &VisionConfig) -> (GrayImage, GrayImage) {
    let (w, h) = img.dimensions();
    let (mut t, mut e) = (GrayImage::new(w, h), GrayImage::new(w, h));
    let inside = |c: &stereoservo::vision::ColorClass, hue: f32, s: f32, v: f32| {
        let (lo, hi) = (c.hue_min_deg as f32, c.hue_max_deg as f32);
        let hue_ok = if lo <= hi {
            hue >= lo && hue <= hi
        } else {
            hue >= lo || hue <= hi
        };
        hue_ok && s >= c.min_saturation as f32 && v >= c.min_value as f32
    };
    for ((px, tp), ep) in img.pixels().zip(t.pixels_mut()).zip(e.pixels_mut()) {
        let [r, g, b] = px.0.map(|x| x as f32);
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let c = max - min;
        let s = if max > 0.0 { c / max } else { 0.0 };
        let hue = if c == 0.0 {
            0.0
        } else if max == r {
            (60.0 * (g - b) / c).rem_euclid(360.0)
        } else if max == g {
            120.0 + 60.0 * (b - r) / c
        } else {
            240.0 + 60.0 * (r - g) / c
        };
        if c > 0.0 && inside(&cfg.target, hue, s, max) {
            *tp = Luma([255]);
        }
        if c > 0.0 && inside(&cfg.end_effector, hue, s, max) {
            *ep = Luma([255]);
        }
    }
    (t, e)
}

fn segment_pair(c: &mut Criterion) {
    let scn = Scenario::paper();
    let mut r = common::renderer(&scn, RenderConfig::default());
    let pair = common::paper_pair(&mut r, &scn, 10, 60);
    let cfg = VisionConfig::default();
    // The frames must be usable, and both pipelines agree.
    let d = detect_markers(&pair.left, &pair.right, &cfg).expect("markers in the paper frame");
    assert_eq!(detect_both_reference(&pair.left, &cfg).0, Ok(d.target_left));
    let (runs, comps) = segment_only(&pair.left, &cfg);
    let flagged = pair
        .left
        .pixels()
        .filter(|p| cfg.target.contains(p.0) || cfg.end_effector.contains(p.0))
        .count();
    eprintln!("left frame: {runs} runs, {comps} components, {flagged} class pixels");
    let mut g = c.benchmark_group("segment_pair");
    g.bench_function("ours_detect_markers", |b| {
        b.iter(|| detect_markers(black_box(&pair.left), black_box(&pair.right), &cfg))
    });
    // The same pair as a camera writes it (4:2:0 q85 JPEG, decoded as the pipeline does):
    // there the test of subsampled chroma runs on every blob.
    let (jl, jr) = (common::jpeg420_q85(&pair.left), common::jpeg420_q85(&pair.right));
    detect_markers(&jl, &jr, &cfg).expect("markers in the JPEG frame");
    g.bench_function("ours_detect_markers_jpeg420_q85", |b| {
        b.iter(|| detect_markers(black_box(&jl), black_box(&jr), &cfg))
    });
    g.bench_function("ours_stage_fused_pass_only", |b| {
        b.iter(|| {
            (
                segment_only(black_box(&pair.left), &cfg),
                segment_only(black_box(&pair.right), &cfg),
            )
        })
    });
    g.bench_function("baseline_reference_pipeline_imageproc", |b| {
        b.iter(|| {
            (
                detect_both_reference(black_box(&pair.left), &cfg),
                detect_both_reference(black_box(&pair.right), &cfg),
            )
        })
    });
    g.bench_function("baseline_naive_f32_hsv_masks", |b| {
        b.iter(|| {
            (
                naive_hsv_masks(black_box(&pair.left), &cfg),
                naive_hsv_masks(black_box(&pair.right), &cfg),
            )
        })
    });
    let masks = [
        class_mask(&pair.left, &cfg.target),
        class_mask(&pair.left, &cfg.end_effector),
        class_mask(&pair.right, &cfg.target),
        class_mask(&pair.right, &cfg.end_effector),
    ];
    g.bench_function("baseline_imageproc_connected_components_4_masks", |b| {
        b.iter(|| {
            masks
                .iter()
                .map(|m| connected_components(black_box(m), Connectivity::Eight, Luma([0u8])))
                .map(|l| l.as_raw().len())
                .sum::<usize>()
        })
    });
    g.finish();
}

const PRIOR: ParameterPrior = ParameterPrior {
    mean: [319.5, 239.5, 319.5, 239.5, 1000.0, 0.0, 0.0],
    sigma: [40.0, 40.0, 40.0, 40.0, 500.0, 0.0, 0.0],
};

/// 30 stations of an approach of the nominal rig (identity hand-eye), 3 frames each,
/// projections with 0.1 px noise.
fn stations(rig: &StereoRig) -> Vec<Station> {
    let target = Vector3::new(40.0, 30.0, 1500.0);
    let mut rng = SimRng::new(3);
    let mut q = Vector3::new(-150.0, 120.0, 900.0);
    let mut out = Vec::new();
    for k in 0..30 {
        let exact = MarkerPixels {
            target: rig.project(&target).expect("target in view"),
            end_effector: rig.project(&q).expect("mark in view"),
        };
        let mut noisy = || {
            let mut o = exact;
            for sp in [&mut o.target, &mut o.end_effector] {
                for v in [&mut sp.left.u, &mut sp.left.v, &mut sp.right.u, &mut sp.right.v] {
                    *v += rng.gaussian(0.1);
                }
            }
            o
        };
        let mut st = Station::new(q, &Matrix3::identity(), &noisy());
        for _ in 1..3 {
            st.add(&noisy());
        }
        out.push(st);
        let f = k as f64;
        q += Vector3::new(6.0 + 3.0 * (0.7 * f).sin(), -4.0 + 3.0 * (0.5 * f).cos(), 12.0);
    }
    out
}

fn calibration(c: &mut Criterion) {
    let rig = StereoRig::paper_nominal();
    let st = stations(&rig);
    let cfg = CalibrationConfig::default();
    let prior = Some(PRIOR);
    let est = calibrate(&st, &cfg, prior.as_ref());
    let p = *est.p.as_ref().expect("an estimate");
    let data = WindowData::from_stations(&st);
    let steps: Vec<(usize, usize)> = (1..data.len()).map(|j| (j - 1, j)).collect();
    let mut g = c.benchmark_group("calibration");
    g.bench_function("ours_calibrate_30_stations", |b| {
        b.iter(|| calibrate(black_box(&st), &cfg, prior.as_ref()))
    });
    // The same without the nuisance models of the lens and the toe-in (issue 10): the
    // paper's eqs. (28)–(29), (38) and the validity test alone.
    let mut paper_only = cfg.clone();
    paper_only.distortion.estimate_k1 = false;
    paper_only.distortion.estimate_toe = false;
    g.bench_function("ours_calibrate_30_stations_without_k1_and_toe_in", |b| {
        b.iter(|| calibrate(black_box(&st), &paper_only, prior.as_ref()))
    });
    // The hand-eye rotation (and then kv/ku too) as unknowns of eq. (38), profiled out by
    // Gauss–Newton (`calibration::hand_eye`): the stated rotation is the truth here.
    let mut rotation = cfg.clone();
    rotation.hand_eye = HandEyeMode::Estimate;
    g.bench_function("ours_calibrate_30_stations_hand_eye_estimated", |b| {
        b.iter(|| calibrate(black_box(&st), &rotation, prior.as_ref()))
    });
    let mut rotation_and_aspect = rotation.clone();
    rotation_and_aspect.estimate_kv_over_ku = stereoservo::calibration::KvOverKuEstimation::Estimate;
    g.bench_function("ours_calibrate_30_stations_hand_eye_and_kv_over_ku_estimated", |b| {
        b.iter(|| calibrate(black_box(&st), &rotation_and_aspect, prior.as_ref()))
    });
    // A rig toed in ±20 mrad, whose lens model keeps a toe-in: with the rotation estimated,
    // the lens found moves from round to round, so every round of
    // `fit_rotation_and_lens` runs, from both starts.
    let mut toed_in = StereoRig::paper_nominal();
    toed_in.left.yaw_rad = 0.02;
    toed_in.right.yaw_rad = -0.02;
    let st_toed_in = stations(&toed_in);
    g.bench_function("ours_calibrate_30_stations_toed_in", |b| {
        b.iter(|| calibrate(black_box(&st_toed_in), &cfg, prior.as_ref()))
    });
    g.bench_function("ours_calibrate_30_stations_toed_in_hand_eye_estimated", |b| {
        b.iter(|| calibrate(black_box(&st_toed_in), &rotation, prior.as_ref()))
    });
    g.bench_function("baseline_linear_p1_p5_only", |b| {
        b.iter(|| linear_p1_p5(black_box(&data), &steps, p.p6(), p.p7(), Some((&PRIOR, 0.1))))
    });
    g.finish();

    let last = data.len() - 1;
    let obs = st[last].observation();
    let without_cov = UsableCalibration {
        p,
        noise_px: 0.1,
        rel_sigma: 0.0,
        covariance: None,
    };
    let with_cov = UsableCalibration {
        covariance: est.covariance,
        ..without_cov
    };
    let mut g = c.benchmark_group("r_pq");
    g.bench_function("baseline_eq30_single_observation", |b| {
        b.iter(|| estimate_r_pq_rig_mm(black_box(&p), black_box(&obs)))
    });
    g.bench_function("ours_window_estimator", |b| {
        b.iter(|| estimate_relative_position(black_box(&data), last, RelativePositionEstimator::Window, &without_cov))
    });
    g.bench_function("ours_window_estimator_with_covariance", |b| {
        b.iter(|| estimate_relative_position(black_box(&data), last, RelativePositionEstimator::Window, &with_cov))
    });
    g.finish();
}

criterion_group!(benches, decoders, decode_pair, segment_pair, calibration);
criterion_main!(benches);
