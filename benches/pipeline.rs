//! The whole `process` run on the bundled fixture, from PNG and from a raw-image MCAP
//! (made from the fixture in the set-up), beside an in-process baseline: the same frames
//! decoded and segmented in one plain loop on one thread, no pipeline.
//!
//! Then the same on textured, noisy frames (the rendered `paper` approach with the
//! renderer's default look, ~445 KB PNGs), as PNG, as 4:2:0 q85 JPEG and as a raw-image
//! MCAP of the same pixels, each beside the decoder's own throughput on the same cores:
//! every image of the recording decoded, no segmentation, the frames split between two
//! threads (issue 14: `process` ≥ 85 % of that; raw MCAP ≥ 3× the PNG pairs/s).
//!
//! cargo bench --bench pipeline -- --warm-up-time 1 --measurement-time 10
//!
//! `cargo bench --bench pipeline -- --decision-latency` instead prints the decoded pair →
//! decision latency of the bundled fixture with one pair in flight and no idle time
//! between pairs: the segment stage (one thread, then two) and the control stage as the
//! pipeline runs them, called in a loop on pre-decoded pairs, p50/p99/max over 5 runs of
//! the 120 pairs (the pipeline's `--realtime` figure adds the channel hand-offs and the
//! wake-up of threads idle for a frame period). With `--paced` too, the loop sleeps a
//! frame period (40 ms) before each pair, as a camera's frames come: what that idle time
//! alone adds on this machine.

use std::path::{Path, PathBuf};
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group};
use stereoservo::config::AppConfig;
use stereoservo::control::ControllerKind;
use stereoservo::pipeline::{
    ControlInput, ControlStage, ControlStageConfig, DecodeStage, ReplaySource, SegmentStage, Source, SourceEvent,
    both_sides, process_recording,
};
use stereoservo::recording::{McapWriter, RecordingEvent, RecordingSource, decode_image, open_recording};
use stereoservo::sim::closed_loop::{RecordTo, RenderScenario, RenderedRunOptions, run_rendered};
use stereoservo::sim::render::{ChromaSampling, ImageEncoding};
use stereoservo::vision::{FrameCandidates, ImageCandidates, VisionConfig, detect_markers};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join("paper")
}

/// A recording re-written as an MCAP with raw rgb8 images.
fn raw_mcap(from: &Path, dir: &Path) -> PathBuf {
    let src = open_recording(from).expect("recording");
    let limits = src.limits();
    let path = dir.join(format!(
        "{}-raw.mcap",
        from.file_name().and_then(|n| n.to_str()).unwrap_or("recording")
    ));
    let mut w = McapWriter::create(&path, src.meta()).expect("mcap");
    for ev in src {
        if let RecordingEvent::Frame(f) = ev {
            let (Ok(l), Ok(r)) = (f.left, f.right) else { continue };
            let (l, r) = (
                decode_image(&l, &limits).expect("left"),
                decode_image(&r, &limits).expect("right"),
            );
            w.write_frame_rgb(f.frame, f.t_s, f.robot_mm, &l, &r).expect("frame");
        }
    }
    w.finish(None).expect("finish");
    path
}

/// The baseline: read, decode and segment every pair in one loop on one thread.
fn plain_loop(path: &Path) -> usize {
    let rec = open_recording(path).expect("recording");
    let limits = rec.limits();
    let cfg = VisionConfig::default();
    let mut found = 0;
    for ev in rec {
        if let RecordingEvent::Frame(f) = ev {
            let (Ok(l), Ok(r)) = (f.left, f.right) else { continue };
            let (Ok(l), Ok(r)) = (decode_image(&l, &limits), decode_image(&r, &limits)) else {
                continue;
            };
            found += detect_markers(&l, &r, &cfg).is_ok() as usize;
        }
    }
    found
}

/// The rendered `paper` approach with the renderer's default look (texture, sensor
/// noise), recorded into `dir/name` with `encoding`.
fn textured(dir: &Path, name: &str, encoding: ImageEncoding) -> PathBuf {
    let mut scn = RenderScenario::by_name("paper").expect("scenario");
    scn.render.encoding = encoding;
    let path = dir.join(name);
    let opts = RenderedRunOptions {
        record: Some(RecordTo::Directory(path.clone())),
        ..RenderedRunOptions::default()
    };
    run_rendered(
        &scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &opts,
        Vec::new(),
    )
    .expect("rendered run");
    path
}

/// The decoder's own throughput: every image of the recording read and decoded (raw
/// images: read and checked), no segmentation, the frames split between two threads.
fn decode_only_two_threads(path: &Path) -> usize {
    let rec = open_recording(path).expect("recording");
    let limits = rec.limits();
    let frames: Vec<_> = rec
        .filter_map(|ev| match ev {
            RecordingEvent::Frame(f) => Some(f),
            _ => None,
        })
        .collect();
    let half = frames.len().div_ceil(2);
    std::thread::scope(|sc| {
        let workers: Vec<_> = frames
            .chunks(half.max(1))
            .map(|part| {
                let limits = &limits;
                sc.spawn(move || {
                    let mut decoded = 0;
                    for f in part {
                        for img in [&f.left, &f.right].into_iter().flatten() {
                            decoded += decode_image(img, limits).is_ok() as usize;
                        }
                    }
                    decoded
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().expect("decoder thread")).sum()
    })
}

fn textured_frames(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let png = textured(dir.path(), "textured-png", ImageEncoding::Png);
    let jpeg = textured(
        dir.path(),
        "textured-jpeg",
        ImageEncoding::Jpeg {
            quality: 85,
            chroma: ChromaSampling::Half,
        },
    );
    let raw = raw_mcap(&png, dir.path());
    for (name, path) in [("png", png), ("jpeg_q85_420", jpeg), ("raw_mcap", raw)] {
        let pairs = open_recording(&path).expect("recording").frame_count().unwrap_or(0) as u64;
        let mut g = c.benchmark_group(format!("textured_{name}"));
        g.throughput(Throughput::Elements(pairs));
        g.sample_size(10);
        g.bench_function("ours_pipeline", |b| {
            b.iter(|| {
                process_recording(&path, AppConfig::default().stages(), false, Vec::new(), None).expect("process")
            })
        });
        g.bench_function("baseline_decode_only_two_threads", |b| {
            b.iter(|| decode_only_two_threads(&path))
        });
        g.finish();
    }
}

fn pipeline(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mcap = raw_mcap(&fixture(), dir.path());
    let pairs = open_recording(&fixture())
        .expect("fixture")
        .frame_count()
        .unwrap_or(120) as u64;
    for (name, path) in [("png_directory", fixture()), ("raw_mcap", mcap)] {
        let mut g = c.benchmark_group(format!("process_{name}"));
        g.throughput(Throughput::Elements(pairs));
        g.sample_size(10);
        g.bench_function("ours_pipeline", |b| {
            b.iter(|| {
                process_recording(&path, AppConfig::default().stages(), false, Vec::new(), None).expect("process")
            })
        });
        g.bench_function("baseline_plain_loop_one_thread", |b| b.iter(|| plain_loop(&path)));
        g.finish();
    }
}

/// How the decision-latency loop segments a pair.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Split {
    /// Both images on the calling thread.
    No,
    /// The right image on the stage's persistent second thread.
    Worker,
    /// The right image on a thread started for the pair (`pipeline::both_sides`).
    Scoped,
}

/// The decoded pair → decision latency, one pair in flight (see the module's doc).
fn decision_latency(paced: bool) {
    let rec = open_recording(&fixture()).expect("fixture");
    let (meta, limits) = (rec.meta().clone(), rec.limits());
    let mut src = ReplaySource::new(rec);
    let mut pairs = Vec::new();
    while let Some(ev) = src.next_event().expect("fixture") {
        if let SourceEvent::Pair(p) = ev {
            pairs.push(p);
        }
    }
    let decode = DecodeStage::new(limits);
    let decoded: Vec<_> = pairs
        .iter_mut()
        .map(|p| decode.process(p).expect("decoded pair"))
        .collect();
    let stages = AppConfig::default().stages();
    let variants = [
        ("segment on one thread", Split::No),
        ("segment on two threads, a persistent second one", Split::Worker),
        ("segment on two threads, a scoped one per pair", Split::Scoped),
    ];
    for (label, split) in variants {
        let segment = SegmentStage::new(stages.vision.clone()).on_two_threads(split == Split::Worker);
        let mut ms = Vec::new();
        for _ in 0..5 {
            let mut control = ControlStage::new(ControlStageConfig {
                controller: ControllerKind::Mixed,
                control: stages.control.clone(),
                calibration: stages.calibration.clone(),
                rig_from_robot: meta.rig_from_robot,
                image_size_px: (meta.image_width, meta.image_height),
                size_from_first_images: false,
                keep_images: false,
                vision: stages.vision.clone(),
                robot_lag_s: None,
            });
            for (seq, (pair, images)) in pairs.iter().zip(&decoded).enumerate() {
                if paced {
                    std::thread::sleep(std::time::Duration::from_millis(40));
                }
                let t0 = Instant::now();
                let candidates = match split {
                    Split::Scoped => {
                        let [l, r] = both_sides(true, [&*images[0], &*images[1]], |img| {
                            ImageCandidates::of(img, &stages.vision)
                        });
                        Ok(FrameCandidates::from_sides(l, r, &stages.vision))
                    }
                    Split::No | Split::Worker => segment.process(images),
                };
                let outcome = control.process(ControlInput {
                    seq: seq as u64,
                    pair: pair.clone(),
                    images: Ok(images.clone()),
                    candidates,
                });
                ms.push(t0.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(outcome);
            }
        }
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        println!(
            "decision latency{}, {label}: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms over {} decisions",
            if paced { " (paced)" } else { "" },
            at(0.5),
            at(0.99),
            at(1.0),
            ms.len()
        );
    }
}

criterion_group!(benches, pipeline, textured_frames);

fn main() {
    if std::env::args().any(|a| a == "--decision-latency") {
        decision_latency(std::env::args().any(|a| a == "--paced"));
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
