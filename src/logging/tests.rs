//! The sinks on a real pipeline run: a small rendered recording with one frame missing
//! its left image, processed with both sinks, then read back.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::*;
use crate::config::AppConfig;
use crate::control::ControllerKind;
use crate::pipeline::{FrameSink, RunReport, process_recording};
use crate::recording::ros2::{self, CameraInfo, CompressedImage, PointStamped, Vector3Stamped};
use crate::recording::{RecordingSource, open_recording};
use crate::sim::closed_loop::{RecordTo, RenderScenario, RenderedRunOptions, run_rendered};

/// A rendered recording of `steps` commands in `dir/rec`, with the left image of its
/// second frame deleted; returns the recording and the true target.
fn recording(dir: &Path, steps: usize) -> (PathBuf, [f64; 3]) {
    let rec = dir.join("rec");
    let scn = RenderScenario::by_name("paper").expect("paper scenario");
    run_rendered(
        &scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &RenderedRunOptions {
            max_steps: steps,
            record: Some(RecordTo::Directory(rec.clone())),
            ..Default::default()
        },
        vec![],
    )
    .expect("rendered run");
    let mut left: Vec<PathBuf> = std::fs::read_dir(rec.join("left"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    left.sort();
    assert!(left.len() >= 3, "{} frames", left.len());
    std::fs::remove_file(&left[1]).unwrap();
    let target = open_recording(&rec).unwrap().truth().expect("truth").target_rig_mm;
    (rec, target)
}

struct Run {
    report: RunReport,
    mcap: PathBuf,
    rrd: PathBuf,
    _dir: tempfile::TempDir,
}

fn run(steps: usize) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let (rec, target) = recording(dir.path(), steps);
    let cfg = AppConfig::default();
    let mcap = dir.path().join("log.mcap");
    let rrd = dir.path().join("log.rrd");
    let sinks: Vec<Box<dyn FrameSink>> = vec![
        Box::new(RrdSink::create(&rrd, &cfg.vision, Some(target)).unwrap()),
        Box::new(McapLogSink::create(&mcap, Some(target)).unwrap()),
    ];
    let report = process_recording(&rec, cfg.stages(), false, sinks, None).unwrap();
    Run {
        report,
        mcap,
        rrd,
        _dir: dir,
    }
}

#[test]
fn both_sinks_log_a_run_that_reads_back() {
    let r = run(5);
    let summary = &r.report.summary;
    let skipped: Vec<_> = summary.frames.iter().filter(|f| f.skipped.is_some()).collect();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    let reason = skipped[0].skipped.clone().unwrap();
    let n = summary.frames_total;
    let with_images = n - 1;
    let used = summary.frames_used;
    check_mcap(&r.mcap, n, with_images, used, &reason, summary.calibration.p);
    check_rrd(&r.rrd, n, with_images, used, &reason);
}

fn check_mcap(path: &Path, frames: usize, with_images: usize, used: usize, reason: &str, p: Option<[f64; 7]>) {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary section");
    let mut schema_of: BTreeMap<String, (String, String, String)> = BTreeMap::new();
    for ch in summary.channels.values() {
        let s = ch.schema.as_ref().expect("schema");
        schema_of.insert(
            ch.topic.clone(),
            (s.name.clone(), s.encoding.clone(), ch.message_encoding.clone()),
        );
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_info: BTreeMap<String, CameraInfo> = BTreeMap::new();
    let mut states = Vec::new();
    let mut commands = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        *counts.entry(topic.clone()).or_default() += 1;
        match topic.as_str() {
            STATE_TOPIC => states.push(serde_json::from_slice::<serde_json::Value>(&m.data).unwrap()),
            t if t.ends_with("camera_info") => {
                last_info.insert(t.to_string(), ros2::decode::<CameraInfo>(&m.data).unwrap());
            }
            t if t.ends_with("/compressed") => {
                let img: CompressedImage = ros2::decode(&m.data).unwrap();
                assert_eq!(img.format, "png");
                assert!(image::load_from_memory(&img.data.0).is_ok());
            }
            "/control/command" => {
                let v: Vector3Stamped = ros2::decode(&m.data).unwrap();
                assert_eq!(v.header.frame_id, "robot_base");
                commands += 1;
            }
            t if t.starts_with("/markers/") || t.starts_with("/rig/") => {
                let pt: PointStamped = ros2::decode(&m.data).unwrap();
                assert!(pt.point.x.is_finite());
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    eprintln!("mcap messages: {counts:?}");
    let expect_schema = |topic: &str, name: &str| {
        let (s, enc, msg_enc) = schema_of.get(topic).unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(s, name, "{topic}");
        if name == STATE_SCHEMA_NAME {
            assert_eq!((enc.as_str(), msg_enc.as_str()), ("jsonschema", "json"));
        } else {
            assert_eq!((enc.as_str(), msg_enc.as_str()), ("ros2msg", "cdr"));
        }
    };
    for side in ["left", "right"] {
        let img = format!("/stereo/{side}/image_raw/compressed");
        expect_schema(&img, ros2::COMPRESSED_NAME);
        assert_eq!(counts[&img], with_images, "{img}");
        for m in ["target", "end_effector"] {
            let t = format!("/markers/{side}/{m}");
            expect_schema(&t, ros2::POINT_STAMPED_NAME);
            assert_eq!(counts[&t], used, "{t}");
        }
    }
    expect_schema(STATE_TOPIC, STATE_SCHEMA_NAME);
    assert_eq!(counts[STATE_TOPIC], frames);
    expect_schema("/rig/truth/r_pq", ros2::POINT_STAMPED_NAME);
    assert_eq!(counts["/rig/truth/r_pq"], frames, "truth of every frame");
    if commands > 0 {
        expect_schema("/control/command", ros2::VECTOR3_STAMPED_NAME);
    }
    // The skipped frame's reason is in the state channel.
    let skipped: Vec<_> = states.iter().filter(|s| !s["skipped"].is_null()).collect();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0]["skipped"], reason);
    assert_eq!(skipped[0]["mode"], "none");
    for s in &states {
        for key in [
            "frame",
            "mode",
            "t_p",
            "valid",
            "invalidity",
            "p",
            "residual_px",
            "rel_sigma_zp",
        ] {
            assert!(s.get(key).is_some(), "{key} missing in {s}");
        }
    }
    // The camera models carry the calibration of the summary.
    match p {
        Some(p) => {
            expect_schema("/stereo/left/camera_info", ros2::CAMERA_INFO_NAME);
            assert!(states.iter().any(|s| s["valid"] == true));
            let l = &last_info["/stereo/left/camera_info"];
            assert_eq!(l.k, [p[4], 0.0, p[0], 0.0, p[4], p[1], 0.0, 0.0, 1.0]);
            assert_eq!(l.distortion_model, "plumb_bob");
            assert!(l.width > 0 && l.height > 0);
            let r = &last_info["/stereo/right/camera_info"];
            assert_eq!(r.k, [p[4], 0.0, p[2], 0.0, p[4], p[3], 0.0, 0.0, 1.0]);
            assert_eq!(r.p[3], -p[6] / 1000.0);
        }
        None => panic!("the run never calibrated: the test needs more steps"),
    }
}

/// Rows per entity path of an `.rrd` file, decoded with `re_log_encoding`, and the texts
/// logged at `/log`.
fn read_rrd(path: &Path) -> (BTreeMap<String, usize>, Vec<String>, BTreeSet<String>) {
    use rerun::log::{Chunk, LogMsg};
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut rows: BTreeMap<String, usize> = BTreeMap::new();
    let mut texts = Vec::new();
    let mut timelines = BTreeSet::new();
    for msg in re_log_encoding::DecoderApp::decode_lazy(file) {
        let LogMsg::ArrowMsg(_, arrow) = msg.unwrap() else {
            continue;
        };
        let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
        let entity = chunk.entity_path().to_string();
        *rows.entry(entity.clone()).or_default() += chunk.num_rows();
        for t in chunk.timelines().keys() {
            timelines.insert(t.to_string());
        }
        if entity == "/log" {
            let id = rerun::TextLog::descriptor_text().component;
            for batch in chunk.iter_component::<rerun::components::Text>(id) {
                texts.extend(batch.iter().map(|t| t.as_str().to_string()));
            }
        }
    }
    (rows, texts, timelines)
}

fn check_rrd(path: &Path, frames: usize, with_images: usize, used: usize, reason: &str) {
    let (rows, texts, timelines) = read_rrd(path);
    eprintln!("rrd rows: {rows:?}\n/log: {texts:?}");
    for t in [FRAME_TIMELINE, TIME_TIMELINE] {
        assert!(timelines.contains(t), "timeline {t} missing: {timelines:?}");
    }
    for side in ["left", "right"] {
        let image = format!("/camera/{side}/image");
        assert_eq!(rows.get(&image), Some(&with_images), "{image}: {rows:?}");
        for m in ["target", "end_effector"] {
            let mask = format!("/camera/{side}/markers/{m}/mask");
            assert_eq!(rows.get(&mask), Some(&with_images), "{mask}");
            let pt = format!("/camera/{side}/markers/{m}");
            assert_eq!(rows.get(&pt), Some(&used), "{pt}");
            let bx = format!("/camera/{side}/markers/{m}/box");
            assert_eq!(rows.get(&bx), Some(&used), "{bx}");
        }
    }
    for e in [
        "/rig/truth/q",
        "/rig/truth/p",
        "/rig/estimate/q",
        "/rig/estimate/p",
        "/rig/command",
        "/calibration/p1",
        "/calibration/p7",
        "/calibration/residual_px",
        "/calibration/rel_sigma_zp",
        "/calibration/valid",
        "/control/t_p/x",
        "/control/t_p/y",
        "/control/t_p/z",
        "/camera",
        "/summary",
    ] {
        assert!(rows.contains_key(e), "{e} missing: {:?}", rows.keys());
    }
    assert_eq!(rows["/control/mode"], frames);
    assert_eq!(rows["/rig/truth/q"], frames);
    assert_eq!(rows["/control/t_p/x"], used);
    assert_eq!(texts.len(), 1, "{texts:?}");
    assert!(texts[0].contains(reason), "{} vs {reason}", texts[0]);
}

#[test]
fn camera_info_follows_the_ros_convention() {
    let p = crate::model::ParamVector([320.0, 240.0, 330.0, 241.0, 1000.0, 80.0, 150_000.0]);
    let l = mcap_sink::camera_info(crate::rig::Side::Left, &p, 640, 480, Default::default());
    assert_eq!(l.p[3], 0.0);
    assert_eq!(l.k[2], 320.0);
    let r = mcap_sink::camera_info(crate::rig::Side::Right, &p, 640, 480, Default::default());
    assert_eq!(r.k[2], 330.0);
    assert_eq!(r.p[3], -150.0); // −fx·B with B = D' = 150 mm = 0.15 m
    let bytes = ros2::encode(&r).unwrap();
    assert_eq!(ros2::decode::<CameraInfo>(&bytes).unwrap(), r);
}

#[test]
fn sinks_refuse_to_overwrite_and_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    std::fs::write(&path, b"").unwrap();
    let Err(e) = McapLogSink::create(&path, None) else {
        panic!("overwrote");
    };
    assert!(e.to_string().contains("x.mcap"), "{e}");
    let cfg = AppConfig::default();
    let rrd = dir.path().join("x.rrd");
    std::fs::write(&rrd, b"keep").unwrap();
    let Err(e) = RrdSink::create(&rrd, &cfg.vision, None) else {
        panic!("overwrote");
    };
    assert!(e.to_string().contains("x.rrd"), "{e}");
    assert_eq!(std::fs::read(&rrd).unwrap(), b"keep");
    let missing = dir.path().join("no/such/dir/y.rrd");
    assert!(RrdSink::create(&missing, &cfg.vision, None).is_err());
    let missing = dir.path().join("no/such/dir/y.mcap");
    assert!(McapLogSink::create(&missing, None).is_err());
}

/// The cost of the sinks: pairs/s of `process_recording` on a rendered recording of
/// about 120 frames with no sink, the MCAP sink and the Rerun sink. Run with
/// `cargo test --lib logging::tests::measure_sink_cost -- --ignored --nocapture`.
#[test]
#[ignore = "measurement, not a check"]
fn measure_sink_cost() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let scn = RenderScenario::by_name("paper").unwrap();
    run_rendered(
        &scn,
        AppConfig::default().stages(),
        ControllerKind::Mixed,
        &RenderedRunOptions {
            max_steps: 11,
            record: Some(RecordTo::Directory(rec.clone())),
            ..Default::default()
        },
        vec![],
    )
    .unwrap();
    let target = open_recording(&rec).unwrap().truth().map(|t| t.target_rig_mm);
    let cfg = AppConfig::default();
    let run = |name: &str, sinks: Vec<Box<dyn FrameSink>>, file: Option<&Path>| {
        let r = process_recording(&rec, cfg.stages(), false, sinks, None).unwrap();
        let size = file.map_or(0, |f| std::fs::metadata(f).unwrap().len());
        println!(
            "{name:<10} {} pairs, {:.1} pairs/s, sink p50 {:.2} ms, file {:.1} MB",
            r.summary.frames_total,
            r.pairs_per_s,
            r.stages[3].p50_ms,
            size as f64 / 1e6
        );
    };
    run("none", vec![], None);
    let m = dir.path().join("log.mcap");
    run(
        "mcap",
        vec![Box::new(McapLogSink::create(&m, target).unwrap())],
        Some(&m),
    );
    let r = dir.path().join("log.rrd");
    run(
        "rrd png",
        vec![Box::new(RrdSink::create(&r, &cfg.vision, target).unwrap())],
        Some(&r),
    );
    let r2 = dir.path().join("raw.rrd");
    let raw = RrdOptions {
        image_encoding: RrdImageEncoding::Raw,
        ..Default::default()
    };
    run(
        "rrd raw",
        vec![Box::new(
            RrdSink::create_with_options(&r2, &cfg.vision, target, raw).unwrap(),
        )],
        Some(&r2),
    );
}
