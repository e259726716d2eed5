//! The temporal rules end to end: the bundled rendered approach (`fixtures/paper`, made
//! by `stereoservo simulate --render --record`, see `fixtures/fixture.toml`) with a second
//! round red disc composited into every frame from [`FIRST_DISTRACTED_FRAME`] on: a twin
//! of the end-effector mark (its radius and its disparity in that frame, so neither the
//! stereo nor the size rule can tell them apart) held still elsewhere in view. The
//! whole-image rules alone call every such frame ambiguous; with the prediction from the
//! previous frames (P still, Q moved by the robot's reported motion) every good frame is
//! kept, with the very pixels of the recording without the distractor.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use stereoservo::config::AppConfig;
use stereoservo::evaluate::evaluate;
use stereoservo::model::PixelUv;
use stereoservo::pipeline::{RunReport, process_recording};
use stereoservo::recording::Truth;
use stereoservo::vision::{MarkerDetections, VisionConfig, detect_markers};

/// The distractor is put in view from this frame on (the tracker has seen the markers
/// alone before: without any history two identical discs are ambiguous by any rule).
const FIRST_DISTRACTED_FRAME: u64 = 5;
/// Its colour: a red that passes the red class (hue 0°, S 0.85).
const DISTRACTOR_RGB: [u8; 3] = [200, 30, 30];
/// A blob other than the mark lies at least this far from it; the mark's own centroid
/// is well within it.
const WRONG_BLOB_PX: f64 = 2.0;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

fn process(path: &Path, workers: usize) -> RunReport {
    let mut cfg = AppConfig::default();
    cfg.pipeline.decode_workers = workers;
    cfg.pipeline.segment_workers = workers;
    cfg.pipeline.channel_capacity = workers.max(2) * 2;
    process_recording(path, cfg.stages(), false, Vec::new(), None).expect("process")
}

/// Paints a flat disc of radius `r` centred at (cx, cy) (pixel-centre convention), its
/// rim anti-aliased by 4×4 supersampling.
fn paint_disc(img: &mut RgbImage, cx: f64, cy: f64, r: f64, rgb: [u8; 3]) {
    let (w, h) = img.dimensions();
    let x0 = (cx - r - 2.0).floor().max(0.0) as u32;
    let y0 = (cy - r - 2.0).floor().max(0.0) as u32;
    let x1 = ((cx + r + 2.0).ceil() as u32).min(w - 1);
    let y1 = ((cy + r + 2.0).ceil() as u32).min(h - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let mut inside = 0;
            for j in 0..4 {
                for i in 0..4 {
                    let sx = x as f64 - 0.375 + 0.25 * i as f64;
                    let sy = y as f64 - 0.375 + 0.25 * j as f64;
                    inside += usize::from((sx - cx).hypot(sy - cy) <= r);
                }
            }
            if inside > 0 {
                let a = inside as f64 / 16.0;
                let bg = img.get_pixel(x, y).0;
                let px = std::array::from_fn(|c| (a * rgb[c] as f64 + (1.0 - a) * bg[c] as f64).round() as u8);
                img.put_pixel(x, y, Rgb(px));
            }
        }
    }
}

/// The distractor's least distance from the mark's path in the left view, px: the mark
/// moves up to ≈ 90 px per robot step in this recording, and the region of interest
/// reaches 8 px + its radius (≈ 15 px) + half the predicted shift (≤ 45 px) around a
/// prediction that may be a third off the true shift (≈ 30 px, the nominal rig's depth
/// before calibration): ≈ 100 px. The test places it just beyond that, the hardest
/// place the rules are designed for.
const CLEARANCE_PX: f64 = 110.0;

/// The left-view centre of the distractor: of a grid of places whose disc stays 20 px
/// inside both views on every frame and at least 60 px clear of the target, the one
/// nearest to the mark's path while at least [`CLEARANCE_PX`] from it, in the
/// recording's truth.
fn place_distractor(truth: &Truth, clean: &[Clean], size: (u32, u32), scale: f64) -> PixelUv {
    let (w, h) = (size.0 as f64, size.1 as f64);
    let r_max = clean
        .iter()
        .map(|(_, _, d)| (d.end_effector_left.area_px as f64 / std::f64::consts::PI).sqrt())
        .fold(0.0, f64::max)
        * scale;
    let disparities: Vec<f64> = clean
        .iter()
        .map(|(_, _, d)| d.end_effector_left.centroid.u - d.end_effector_right.centroid.u)
        .collect();
    let (d_min, d_max) = disparities
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &d| (a.min(d), b.max(d)));
    let margin = r_max + 20.0;
    let mut best: Option<(f64, PixelUv)> = None;
    for gy in 0..=((h - 2.0 * margin) / 10.0) as usize {
        for gx in 0..=((w - 2.0 * margin) / 10.0) as usize {
            let c = PixelUv::new(margin + 10.0 * gx as f64, margin + 10.0 * gy as f64);
            // the right view's disc is the left one shifted by the mark's disparity
            if c.u - d_max < margin || c.u - d_min > w - margin {
                continue;
            }
            let mut clear = f64::MAX;
            let mut target_clear = f64::MAX;
            for f in &truth.frames {
                let [u, v] = f.end_effector_px.left;
                clear = clear.min(c.distance(&PixelUv::new(u, v)));
                let [u, v] = f.target_px.left;
                target_clear = target_clear.min(c.distance(&PixelUv::new(u, v)));
            }
            if target_clear >= 60.0 + 2.0 * r_max && clear >= CLEARANCE_PX && best.is_none_or(|(b, _)| clear < b) {
                best = Some((clear, c));
            }
        }
    }
    best.expect("a place for the distractor").1
}

/// Copies the recording `src` to `dst` with the mark's twin painted into the frames from
/// [`FIRST_DISTRACTED_FRAME`] on (left at `at`, right shifted by the mark's disparity
/// and row offset of that frame, each view with `scale` × the mark's radius in it).
/// Returns the number of frames changed.
fn composite(src: &Path, dst: &Path, at: PixelUv, clean: &[Clean], scale: f64) -> usize {
    std::fs::create_dir_all(dst.join("left")).unwrap();
    std::fs::create_dir_all(dst.join("right")).unwrap();
    for name in ["recording.json", "frames.csv", "truth.json"] {
        std::fs::copy(src.join(name), dst.join(name)).unwrap();
    }
    let csv = std::fs::read_to_string(src.join("frames.csv")).unwrap();
    let mut changed = 0;
    for (k, line) in csv.lines().skip(1).enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let frame: u64 = cells[0].parse().unwrap();
        let (left_path, right_path) = (cells[2], cells[3]);
        let (mut left, mut right, d) = clean[k].clone();
        if frame >= FIRST_DISTRACTED_FRAME {
            let radius = |b: &stereoservo::vision::Blob| scale * (b.area_px as f64 / std::f64::consts::PI).sqrt();
            let (ql, qr) = (d.end_effector_left.centroid, d.end_effector_right.centroid);
            paint_disc(&mut left, at.u, at.v, radius(&d.end_effector_left), DISTRACTOR_RGB);
            paint_disc(
                &mut right,
                at.u - (ql.u - qr.u),
                at.v + (qr.v - ql.v),
                radius(&d.end_effector_right),
                DISTRACTOR_RGB,
            );
            changed += 1;
        }
        left.save(dst.join(left_path)).unwrap();
        right.save(dst.join(right_path)).unwrap();
    }
    changed
}

/// One pair of the recording without the distractor and its markers.
type Clean = (RgbImage, RgbImage, MarkerDetections);

/// The bundled recording's truth and frames, each with the markers found in it.
fn clean_frames(src: &Path) -> (Truth, Vec<Clean>) {
    let truth = Truth::read(&src.join("truth.json")).unwrap();
    let vision = VisionConfig::default();
    let csv = std::fs::read_to_string(src.join("frames.csv")).unwrap();
    let clean = csv
        .lines()
        .skip(1)
        .enumerate()
        .map(|(k, line)| {
            let cells: Vec<&str> = line.split(',').collect();
            assert_eq!(cells[0], k.to_string(), "frames numbered from 0 in line order");
            let l = image::open(src.join(cells[2])).unwrap().to_rgb8();
            let r = image::open(src.join(cells[3])).unwrap().to_rgb8();
            let d = detect_markers(&l, &r, &vision).expect("the clean recording's markers");
            (l, r, d)
        })
        .collect();
    (truth, clean)
}

/// What the whole-image rules alone make of each distracted frame of `dir`.
fn whole_image(dir: &Path) -> Vec<(u64, Result<MarkerDetections, stereoservo::vision::FrameSkip>)> {
    let vision = VisionConfig::default();
    let csv = std::fs::read_to_string(dir.join("frames.csv")).unwrap();
    csv.lines()
        .skip(1)
        .filter_map(|line| {
            let cells: Vec<&str> = line.split(',').collect();
            let frame = cells[0].parse::<u64>().unwrap();
            (frame >= FIRST_DISTRACTED_FRAME).then(|| {
                let l = image::open(dir.join(cells[2])).unwrap().to_rgb8();
                let r = image::open(dir.join(cells[3])).unwrap().to_rgb8();
                (frame, detect_markers(&l, &r, &vision))
            })
        })
        .collect()
}

/// Processes the distracted recording `dir` and checks that every frame is used with the
/// pixels of the clean run and that the result does not depend on the workers; prints
/// and returns the evaluation's line.
fn check_tracked(dir: &Path, src: &Path, truth: &Truth) -> String {
    let clean_run = process(src, 2).summary;
    let run = process(dir, 1).summary;
    assert_eq!(clean_run.frames_used, clean_run.frames_total);
    assert_eq!(run.frames_total, clean_run.frames_total);
    let skipped: Vec<String> = run
        .frames
        .iter()
        .filter_map(|f| f.skipped.as_ref().map(|s| format!("frame {}: {s}", f.frame)))
        .collect();
    assert!(skipped.is_empty(), "{skipped:?}");
    for (f, g) in run.frames.iter().zip(&clean_run.frames) {
        assert_eq!(f.end_effector_px, g.end_effector_px, "frame {}", f.frame);
        assert_eq!(f.target_px, g.target_px, "frame {}", f.frame);
    }
    let e = evaluate(&run, truth, [0.0; 3]);
    let q = &e.centroids.end_effector;
    assert!(q.max.is_some_and(|m| m <= WRONG_BLOB_PX), "{q:?}");
    assert!(run.calibration.valid);
    assert!(e.r_pq.norm_mm.median.is_some_and(|m| m <= 2.0), "{:?}", e.r_pq.norm_mm);
    // Deterministic whatever the number of workers.
    let many = process(dir, 4).summary;
    assert_eq!(run.to_json(), many.to_json());
    format!(
        "tracked: frames {}/{} used, centroid Q median {:.3} max {:.3} px, P median {:.3} px, r_pq median {:.2} p95 {:.2} mm",
        e.frames_used,
        e.frames_total,
        q.median.unwrap_or(f64::NAN),
        q.max.unwrap_or(f64::NAN),
        e.centroids.target.median.unwrap_or(f64::NAN),
        e.r_pq.norm_mm.median.unwrap_or(f64::NAN),
        e.r_pq.norm_mm.p95.unwrap_or(f64::NAN),
    )
}

#[test]
fn a_twin_of_the_mark_in_view_is_told_apart_by_the_prediction_and_every_good_frame_is_kept() {
    let src = fixture("paper");
    let (truth, clean) = clean_frames(&src);
    let at = place_distractor(&truth, &clean, clean[0].0.dimensions(), 1.0);
    let dir = tempfile::tempdir().unwrap();
    let distracted = dir.path().join("distracted");
    let changed = composite(&src, &distracted, at, &clean, 1.0);
    assert!(changed >= 100, "{changed} frames with the distractor");
    // The whole-image rules alone: every distracted frame is ambiguous.
    for (frame, got) in whole_image(&distracted) {
        match got {
            Err(e) if e.to_string() == "end-effector ambiguous: 2 round red candidates in left image" => {}
            other => panic!("frame {frame}: the whole-image rules gave {other:?}"),
        }
    }
    let line = check_tracked(&distracted, &src, &truth);
    eprintln!(
        "twin at ({:.0}, {:.0}): whole-image ambiguous {changed}/{changed}; {line}",
        at.u, at.v
    );
}

#[test]
fn a_larger_red_ball_in_view_does_not_take_the_marks_place() {
    // Twice the mark's radius at its disparity: by area it wins the whole-image choice on
    // every frame (the mark has a quarter of its area, no rival), a wrong blob; the
    // region of interest (radius within 1.35× of the last) and, once calibrated, the size
    // rule keep the mark.
    let src = fixture("paper");
    let (truth, clean) = clean_frames(&src);
    let at = place_distractor(&truth, &clean, clean[0].0.dimensions(), 2.0);
    let dir = tempfile::tempdir().unwrap();
    let distracted = dir.path().join("distracted");
    let changed = composite(&src, &distracted, at, &clean, 2.0);
    let mut wrong = 0;
    for (frame, got) in whole_image(&distracted) {
        // the recording's frames are numbered from 0 in line order
        let k = frame as usize;
        let d = got.unwrap_or_else(|e| panic!("frame {frame}: {e}"));
        if d.end_effector_left
            .centroid
            .distance(&clean[k].2.end_effector_left.centroid)
            > WRONG_BLOB_PX
        {
            wrong += 1;
        }
    }
    assert_eq!(wrong, changed, "frames where the whole-image rules take the large ball");
    let line = check_tracked(&distracted, &src, &truth);
    eprintln!(
        "2x ball at ({:.0}, {:.0}): whole-image wrong blob {wrong}/{changed}; {line}",
        at.u, at.v
    );
}
