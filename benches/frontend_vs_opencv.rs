//! Our front end on a recording, for `tools/compare.sh`: decodes and segments every
//! frame pair of a directory recording and prints per-pair times and centroids as JSON
//! (the same JSON as `tools/opencv_baseline.py`). Not a criterion benchmark
//! (`harness = false`); arguments after `--`:
//!
//! - `--make-recording DIR [--frames N] [--jpeg Q] [--truth FILE]`: renders the paper
//!   scenario's approach (N pairs, default 60; PNG, or JPEG at quality Q) into a new
//!   recording DIR, and the renderer's visible-area centroids into FILE (JSON);
//! - `--recording DIR [--repeat K] [--out FILE]`: times decode and segmentation of every
//!   pair, each the minimum over K runs (default 5), single thread;
//! - `--stages`: minimum-of-N timings of the stages on one rendered pair.
//!
//! e.g. `cargo bench --bench frontend_vs_opencv -- --recording /tmp/rec --repeat 5`.

mod common;

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;
use stereoservo::recording::{
    DirectoryWriter, EncodedFrame, FRAME_RATE_HZ, RecordingEvent, RecordingMeta, decode_image, open_recording,
};
use stereoservo::sim::point::Scenario;
use stereoservo::sim::render::{ChromaSampling, ImageEncoding, RenderConfig};
use stereoservo::vision::{Blob, MarkerError, VisionConfig, detect_both, detect_both_reference, segment_only};

fn arg_value(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn parse<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> Result<T> {
    match arg_value(args, name) {
        Some(v) => v.parse().ok().with_context(|| format!("bad value for {name}: {v}")),
        None => Ok(default),
    }
}

/// Minimum wall time of `f` over `k` runs, ms, and its last result.
fn min_ms<T>(k: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..k.max(1) {
        let t = Instant::now();
        let r = black_box(f());
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        out = Some(r);
    }
    (best, out.expect("at least one run"))
}

fn make_recording(dir: &Path, frames: usize, jpeg: Option<u8>, truth_out: Option<&Path>) -> Result<()> {
    let scn = Scenario::paper();
    let encoding = match jpeg {
        Some(quality) => ImageEncoding::Jpeg {
            quality,
            chroma: ChromaSampling::Full,
        },
        None => ImageEncoding::Png,
    };
    let config = RenderConfig {
        encoding,
        ..RenderConfig::default()
    };
    let mut r = common::renderer(&scn, config);
    std::fs::create_dir_all(dir)?;
    let mut meta = RecordingMeta::new(640, 480);
    meta.rig_from_robot = scn.stated_rig_from_robot;
    let mut w = DirectoryWriter::create(dir, &meta)?;
    let ext = encoding.extension();
    let mut truth = Vec::new();
    for k in 0..frames {
        let q_rig = common::end_effector_rig_mm(&scn, k, frames);
        let robot = scn.rig_from_robot.transpose() * (q_rig - scn.robot_origin_rig_mm);
        let pair = common::paper_pair(&mut r, &scn, k, frames);
        let (l, rt) = (r.encode(&pair.left), r.encode(&pair.right));
        let c = |m: &stereoservo::sim::render::MarkerTruth| m.visible_centroid.map(|p| [p.u, p.v]);
        truth.push(json!({
            "frame": k,
            "centroids": {
                "target_left": c(&pair.truth.target.left),
                "end_effector_left": c(&pair.truth.end_effector.left),
                "target_right": c(&pair.truth.target.right),
                "end_effector_right": c(&pair.truth.end_effector.right),
            },
        }));
        w.write_frame(&EncodedFrame {
            frame: k as u64,
            t_s: k as f64 / FRAME_RATE_HZ,
            robot_mm: Some(robot),
            left: &l,
            left_ext: ext,
            right: &rt,
            right_ext: ext,
        })?;
    }
    let path = w.finish(None)?;
    eprintln!("wrote {frames} pairs to {}", path.display());
    if let Some(t) = truth_out {
        let doc = json!({ "what": "rendered visible-area centroids (renderer ground truth)", "pairs": truth });
        std::fs::write(t, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("cannot write {}", t.display()))?;
    }
    Ok(())
}

fn blob_json(b: &Result<Blob, MarkerError>) -> serde_json::Value {
    match b {
        Ok(b) => json!([b.centroid.u, b.centroid.v]),
        Err(_) => serde_json::Value::Null,
    }
}

fn run_recording(dir: &Path, repeat: usize, out: Option<PathBuf>) -> Result<()> {
    let rec = open_recording(dir)?;
    let limits = rec.limits();
    let cfg = VisionConfig::default();
    let mut pairs = Vec::new();
    for ev in rec {
        let RecordingEvent::Frame(raw) = ev else { continue };
        let (Ok(l), Ok(r)) = (&raw.left, &raw.right) else {
            eprintln!("frame {}: unreadable image, skipped", raw.frame);
            continue;
        };
        let (decode_ms, decoded) = min_ms(repeat, || (decode_image(l, &limits), decode_image(r, &limits)));
        let (Ok(li), Ok(ri)) = decoded else {
            eprintln!("frame {}: undecodable image, skipped", raw.frame);
            continue;
        };
        let (segment_ms, ((tl, el), (tr, er))) = min_ms(repeat, || (detect_both(&li, &cfg), detect_both(&ri, &cfg)));
        pairs.push(json!({
            "frame": raw.frame,
            "decode_ms": decode_ms,
            "segment_ms": segment_ms,
            "centroids": {
                "target_left": blob_json(&tl),
                "end_effector_left": blob_json(&el),
                "target_right": blob_json(&tr),
                "end_effector_right": blob_json(&er),
            },
        }));
    }
    let doc = json!({
        "tool": "stereoservo",
        "recording": dir.display().to_string(),
        "repeat": repeat,
        "threads": 1,
        "pairs": pairs,
    });
    let text = serde_json::to_string_pretty(&doc)?;
    match out {
        Some(p) => std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?,
        None => println!("{text}"),
    }
    Ok(())
}

fn stages() {
    let scn = Scenario::paper();
    let mut r = common::renderer(&scn, RenderConfig::default());
    let pair = common::paper_pair(&mut r, &scn, 10, 60);
    let cfg = VisionConfig::default();
    let n = 200;
    let (full, _) = min_ms(n, || (detect_both(&pair.left, &cfg), detect_both(&pair.right, &cfg)));
    let hard = VisionConfig {
        soft_edges: false,
        ..cfg.clone()
    };
    let (binary, _) = min_ms(n, || (detect_both(&pair.left, &hard), detect_both(&pair.right, &hard)));
    let (pass, _) = min_ms(n, || (segment_only(&pair.left, &cfg), segment_only(&pair.right, &cfg)));
    let (reference, _) = min_ms(n / 4, || {
        (
            detect_both_reference(&pair.left, &cfg),
            detect_both_reference(&pair.right, &cfg),
        )
    });
    println!(
        "per pair, min of {n}: detect {full:.3} ms (fused pass {pass:.3} ms, select+refine {:.3} ms; binary centroids {binary:.3} ms), reference {reference:.3} ms, ratio {:.2}",
        full - pass,
        reference / full
    );
    // The same pair as cameras write it: 4:2:0 q85 JPEG, where the test of subsampled
    // chroma runs on every blob.
    let (jl, jr) = (common::jpeg420_q85(&pair.left), common::jpeg420_q85(&pair.right));
    let (jfull, _) = min_ms(n, || (detect_both(&jl, &cfg), detect_both(&jr, &cfg)));
    let (jpass, _) = min_ms(n, || (segment_only(&jl, &cfg), segment_only(&jr, &cfg)));
    println!(
        "4:2:0 q85 JPEG pair, min of {n}: detect {jfull:.3} ms (fused pass {jpass:.3} ms, select+refine {:.3} ms)",
        jfull - jpass
    );
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Some(dir) = arg_value(&args, "--make-recording") {
        let frames = parse(&args, "--frames", 60usize)?;
        let jpeg = arg_value(&args, "--jpeg").map(|q| q.parse::<u8>()).transpose()?;
        let truth = arg_value(&args, "--truth").map(PathBuf::from);
        return make_recording(&PathBuf::from(dir), frames, jpeg, truth.as_deref());
    }
    if let Some(dir) = arg_value(&args, "--recording") {
        let repeat = parse(&args, "--repeat", 5usize)?;
        return run_recording(
            &PathBuf::from(dir),
            repeat,
            arg_value(&args, "--out").map(PathBuf::from),
        );
    }
    if args.iter().any(|a| a == "--stages") {
        stages();
        return Ok(());
    }
    // No mode (e.g. `cargo bench` or `cargo test --benches` running every bench
    // target): nothing to do, not an error.
    eprintln!(
        "frontend_vs_opencv: usage: --make-recording DIR [--frames N] [--jpeg Q] [--truth FILE] | --recording DIR [--repeat K] [--out FILE] | --stages"
    );
    Ok(())
}
