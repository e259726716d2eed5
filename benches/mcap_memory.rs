//! Peak memory of reading an MCAP recording whose messages are in the worst order for a
//! reader (all left images, then all right ones), against the same frames in order, in
//! one process. The bound asserted: peak RSS while reading stays under `BOUND_MB`, however
//! long the file — it holds a few open cursors and the frame being yielded, never the
//! images it reads past.
//!
//! cargo bench --bench mcap_memory            (1,000 pairs of 640×480 rgb8, ~1.8 GB each file)
//! STEREOSERVO_BENCH_PAIRS=200 cargo bench --bench mcap_memory
//! STEREOSERVO_BENCH_PAIRS=100 STEREOSERVO_BENCH_SIZE=1920x1080 cargo bench --bench mcap_memory
//!
//! Linux only (reads VmHWM from /proc/self/status and resets it through clear_refs).

use std::path::Path;
use std::time::Instant;

use image::{Rgb, RgbImage};
use stereoservo::config::AppConfig;
use stereoservo::pipeline::process_recording;
use stereoservo::recording::{McapWriter, RecordingEvent, RecordingMeta, open_recording};
use stereoservo::rig::Side;

/// Peak RSS allowed while reading, whatever the length and the order (issue 11/14).
const BOUND_MB: f64 = 150.0;

/// The image size: `STEREOSERVO_BENCH_SIZE=WxH`, 640×480 by default.
fn size() -> (u32, u32) {
    std::env::var("STEREOSERVO_BENCH_SIZE")
        .ok()
        .and_then(|v| {
            let (w, h) = v.split_once('x')?;
            Some((w.parse().ok()?, h.parse().ok()?))
        })
        .unwrap_or((640, 480))
}

/// A memory figure of /proc/self/status (`VmHWM`, `VmRSS`), MB.
fn status_mb(key: &str) -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn peak_rss_mb() -> f64 {
    status_mb("VmHWM")
}

fn current_rss_mb() -> f64 {
    status_mb("VmRSS")
}

/// Resets the peak to the current RSS.
fn reset_peak() {
    if let Err(e) = std::fs::write("/proc/self/clear_refs", "5") {
        eprintln!("cannot reset the peak RSS ({e}); figures include the set-up");
    }
}

/// A textured frame, different for every index and side.
fn image((w, h): (u32, u32), i: u32, side: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let v = (x.wrapping_mul(7) ^ y.wrapping_mul(13) ^ i.wrapping_mul(31) ^ side) as u8;
        Rgb([v, v.wrapping_add(40), v.wrapping_add(80)])
    })
}

fn write(path: &Path, pairs: u32, worst: bool) {
    let wh = size();
    let meta = RecordingMeta::new(wh.0, wh.1);
    let mut w = McapWriter::create(path, &meta).expect("create");
    let t = |i: u32| f64::from(i) / 25.0;
    if worst {
        for side in Side::BOTH {
            for i in 0..pairs {
                w.write_image_rgb(side, t(i), &image(wh, i, side as u32))
                    .expect("write");
            }
        }
    } else {
        for i in 0..pairs {
            w.write_frame_rgb(u64::from(i), t(i), None, &image(wh, i, 0), &image(wh, i, 1))
                .expect("write");
        }
    }
    w.finish(None).expect("finish");
}

/// Reads every frame (the images as the pipeline gets them); returns complete pairs.
fn read_all(path: &Path) -> usize {
    let rec = open_recording(path).expect("open");
    rec.filter(|e| matches!(e, RecordingEvent::Frame(p) if p.left.is_ok() && p.right.is_ok()))
        .count()
}

fn main() {
    let pairs: u32 = std::env::var("STEREOSERVO_BENCH_PAIRS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let dir = tempfile::tempdir().expect("tempdir");
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "mcap_memory: {pairs} pairs of {}×{} rgb8, load average {}",
        size().0,
        size().1,
        load.trim()
    );
    let mut failed = false;
    for (name, worst) in [("in order", false), ("worst order", true)] {
        let path = dir.path().join(format!("{}.mcap", name.replace(' ', "-")));
        write(&path, pairs, worst);
        let size_mb = std::fs::metadata(&path).map_or(f64::NAN, |m| m.len() as f64 / 1048576.0);
        let base = current_rss_mb();
        reset_peak();
        let t0 = Instant::now();
        let complete = read_all(&path);
        let read_s = t0.elapsed().as_secs_f64();
        let read_peak = peak_rss_mb();
        reset_peak();
        let t0 = Instant::now();
        let report = process_recording(&path, AppConfig::default().stages(), false, Vec::new(), None).expect("process");
        let process_s = t0.elapsed().as_secs_f64();
        let process_peak = peak_rss_mb();
        println!(
            "  {name:>11}: file {size_mb:.0} MB; {complete}/{pairs} pairs read; RSS before {base:.1} MB; \
             peak while reading {read_peak:.1} MB ({:.1}/s), while processing {process_peak:.1} MB \
             ({} frames used, {:.1} pairs/s); peak/file = {:.3}",
            f64::from(pairs) / read_s,
            report.summary.frames_used,
            f64::from(pairs) / process_s,
            process_peak.max(read_peak) / size_mb
        );
        if complete != pairs as usize || read_peak > BOUND_MB || process_peak > BOUND_MB {
            println!("  FAILED: every pair must be read with peak RSS ≤ {BOUND_MB} MB");
            failed = true;
        }
        let _ = std::fs::remove_file(&path);
    }
    if failed {
        std::process::exit(1);
    }
}
