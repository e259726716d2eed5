//! The whole `process` run on the bundled fixture, from PNG and from a raw-image MCAP
//! (made from the fixture in the set-up), beside an in-process baseline: the same frames
//! decoded and segmented in one plain loop on one thread, no pipeline.
//!
//! cargo bench --bench pipeline -- --warm-up-time 1 --measurement-time 10

use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use stereoservo::config::AppConfig;
use stereoservo::pipeline::process_recording;
use stereoservo::recording::{McapWriter, RecordingEvent, RecordingSource, decode_image, open_recording};
use stereoservo::vision::{VisionConfig, detect_markers};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join("paper")
}

/// The fixture re-written as an MCAP with raw rgb8 images.
fn raw_mcap(dir: &Path) -> PathBuf {
    let src = open_recording(&fixture()).expect("fixture");
    let limits = src.limits();
    let path = dir.join("paper-raw.mcap");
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

fn pipeline(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mcap = raw_mcap(dir.path());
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

criterion_group!(benches, pipeline);
criterion_main!(benches);
