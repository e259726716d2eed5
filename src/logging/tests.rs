//! The sinks on a real pipeline run: a small rendered recording with one frame missing
//! its left image, processed with both sinks, then read back.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::*;
use crate::config::AppConfig;
use crate::control::ControllerKind;
use crate::pipeline::{FrameSink, RunReport, process_recording};
use crate::recording::ros2::{
    self, CameraInfo, CompressedImage, ImageAnnotations, PointStamped, StringMsg, TfMessage, Vector3Stamped,
};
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
    // The wall-clock time of t_s = 0, as a recording from a real rig would give it.
    let json = rec.join("recording.json");
    let mut meta = crate::recording::RecordingMeta::from_json(&std::fs::read_to_string(&json).unwrap(), &json).unwrap();
    meta.t0_unix_ns = Some(T0_NS);
    std::fs::write(&json, meta.to_json()).unwrap();
    let target = open_recording(&rec).unwrap().truth().expect("truth").target_rig_mm;
    (rec, target)
}

/// The MCAP log options of a recording, as `process` makes them.
fn mcap_options(rec: &Path, target: [f64; 3]) -> McapLogOptions {
    let opened = open_recording(rec).unwrap();
    McapLogOptions::for_recording(Some(opened.meta()), Some(target))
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
        Box::new(McapLogSink::create_with_options(&mcap, mcap_options(&rec, target)).unwrap()),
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
    check_mcap(&r.mcap, summary, &reason);
    check_rrd(&r.rrd, n, with_images, used, &reason);
}

/// The t0 the test recording's `recording.json` is given (ns since the Unix epoch).
const T0_NS: i64 = 1_765_432_100_987_654_321;

/// The schema name of every channel, each checked against the ROS 2 profile.
fn channel_schemas(bytes: &[u8]) -> BTreeMap<String, String> {
    let header_profile = mcap::read::LinearReader::new(bytes)
        .unwrap()
        .find_map(|r| match r.unwrap() {
            mcap::records::Record::Header(h) => Some(h.profile),
            _ => None,
        });
    assert_eq!(header_profile.as_deref(), Some("ros2"));
    let summary = mcap::Summary::read(bytes).unwrap().expect("summary section");
    let mut schema_of: BTreeMap<String, String> = BTreeMap::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "ros2msg", "{}", ch.topic);
        assert_eq!(ch.message_encoding, "cdr", "{}", ch.topic);
        let qos = ch
            .metadata
            .get("offered_qos_profiles")
            .unwrap_or_else(|| panic!("{}: no QoS", ch.topic));
        let durability = if ch.topic == "/tf_static" {
            "transient_local"
        } else {
            "volatile"
        };
        assert!(
            qos.contains(&format!("durability: {durability}")),
            "{}: {qos}",
            ch.topic
        );
        schema_of.insert(ch.topic.clone(), schema.name.clone());
    }
    schema_of
}

/// What an MCAP log holds, every message decoded and checked on its own.
struct McapLog {
    schema_of: BTreeMap<String, String>,
    counts: BTreeMap<String, usize>,
    last_info: BTreeMap<String, CameraInfo>,
    states: Vec<serde_json::Value>,
    tf: Vec<TfMessage>,
    summary_text: Option<String>,
    frame_ids: BTreeSet<String>,
}

fn read_mcap_log(path: &Path) -> McapLog {
    let bytes = std::fs::read(path).unwrap();
    let schema_of = channel_schemas(&bytes);
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_info: BTreeMap<String, CameraInfo> = BTreeMap::new();
    let mut states = Vec::new();
    let mut tf: Vec<TfMessage> = Vec::new();
    let mut summary_text = None;
    let mut frame_ids = BTreeSet::new();
    let mut check_header = |h: &ros2::Header, log_time: u64| {
        assert_eq!(h.stamp.ns(), log_time as i64, "header stamp = log time");
        frame_ids.insert(h.frame_id.clone());
    };
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert!(
            m.log_time >= crate::recording::DEFAULT_T0_UNIX_NS as u64,
            "stamped before the epoch"
        );
        assert_eq!(m.log_time, m.publish_time);
        let topic = m.channel.topic.clone();
        *counts.entry(topic.clone()).or_default() += 1;
        match topic.as_str() {
            STATE_TOPIC => {
                let text: StringMsg = ros2::decode(&m.data).unwrap();
                let state: serde_json::Value = serde_json::from_str(&text.data).unwrap();
                // Log time = t0 + round(t_s·1e9).
                let t_s = state["t_s"].as_f64().unwrap();
                assert_eq!(m.log_time as i64, T0_NS + (t_s * 1e9).round() as i64);
                states.push(state);
            }
            SUMMARY_TOPIC => summary_text = Some(ros2::decode::<StringMsg>(&m.data).unwrap().data),
            "/tf_static" => {
                let msg: TfMessage = ros2::decode(&m.data).unwrap();
                tf.push(msg);
            }
            t if t.ends_with("camera_info") => {
                let info = ros2::decode::<CameraInfo>(&m.data).unwrap();
                check_header(&info.header, m.log_time);
                last_info.insert(t.to_string(), info);
            }
            t if t.ends_with("/compressed") => {
                let img: CompressedImage = ros2::decode(&m.data).unwrap();
                check_header(&img.header, m.log_time);
                assert_eq!(img.format, "png");
                assert!(image::load_from_memory(&img.data.0).is_ok());
            }
            t if t.ends_with("/annotations") => {
                let a: ImageAnnotations = ros2::decode(&m.data).unwrap();
                assert_eq!((a.circles.len(), a.points.len(), a.texts.len()), (2, 1, 2), "{t}");
                assert_eq!(a.points[0].points.len(), 2);
                for c in &a.circles {
                    assert_eq!(c.timestamp.ns(), m.log_time as i64);
                    // A marker blob of the rendered scenes: a few px to some tens of px across.
                    assert!((2.0..200.0).contains(&c.diameter), "diameter {} px", c.diameter);
                    assert!((0.0..=640.0).contains(&c.position.x) && (0.0..=480.0).contains(&c.position.y));
                }
            }
            "/control/command" => {
                let v: Vector3Stamped = ros2::decode(&m.data).unwrap();
                check_header(&v.header, m.log_time);
                assert_eq!(v.header.frame_id, "robot_base");
                // Metres: a step of the loop is clamped to 100 mm.
                let n = (v.vector.x.powi(2) + v.vector.y.powi(2) + v.vector.z.powi(2)).sqrt();
                assert!(n <= 0.1 + 1e-9, "command of {n} m");
            }
            t if t.starts_with("/rig/") => {
                let pt: PointStamped = ros2::decode(&m.data).unwrap();
                check_header(&pt.header, m.log_time);
                assert_eq!(pt.header.frame_id, "stereo_rig");
                // Metres: the scene is a couple of metres deep.
                let n = (pt.point.x.powi(2) + pt.point.y.powi(2) + pt.point.z.powi(2)).sqrt();
                assert!(n < 5.0, "r_pq of {n} m");
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    eprintln!("mcap messages: {counts:?}");
    for m in &tf {
        frame_ids.extend(m.transforms.iter().map(|t| t.header.frame_id.clone()));
    }
    McapLog {
        schema_of,
        counts,
        last_info,
        states,
        tf,
        summary_text,
        frame_ids,
    }
}

/// Every message of an MCAP log, checked against the ROS 2 profile and the run's summary.
fn check_mcap(path: &Path, s: &crate::summary::Summary, reason: &str) {
    let log = read_mcap_log(path);
    let McapLog {
        schema_of,
        counts,
        states,
        tf,
        frame_ids,
        ..
    } = &log;
    let expect_schema = |topic: &str, name: &str| {
        let schema = schema_of.get(topic).unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(schema, name, "{topic}");
    };
    let used = s.frames_used;
    let with_images = s.frames_total - 1;
    for side in ["left", "right"] {
        let img = format!("/stereo/{side}/image_raw/compressed");
        expect_schema(&img, ros2::COMPRESSED_NAME);
        assert_eq!(counts[&img], with_images, "{img}");
        let ann = format!("/stereo/{side}/annotations");
        expect_schema(&ann, ros2::IMAGE_ANNOTATIONS_NAME);
        assert_eq!(counts[&ann], used, "{ann}: one per frame with all four blobs");
    }
    expect_schema(STATE_TOPIC, ros2::STRING_NAME);
    assert_eq!(counts[STATE_TOPIC], s.frames_total);
    expect_schema("/rig/truth/r_pq", ros2::POINT_STAMPED_NAME);
    assert_eq!(counts["/rig/truth/r_pq"], s.frames_total, "truth of every frame");
    let commands = s.frames.iter().filter(|f| f.command_robot_mm.is_some()).count();
    assert!(commands > 0);
    expect_schema("/control/command", ros2::VECTOR3_STAMPED_NAME);
    assert_eq!(counts["/control/command"], commands, "every command issued");
    // The transform tree: first message at the first frame, every frame id in it.
    expect_schema("/tf_static", ros2::TF_MESSAGE_NAME);
    let children: BTreeSet<String> = tf
        .iter()
        .flat_map(|m| m.transforms.iter().map(|t| t.child_frame_id.clone()))
        .collect();
    let first_stamp = T0_NS + (states[0]["t_s"].as_f64().unwrap() * 1e9).round() as i64;
    for m in tf {
        assert!(m.transforms.iter().all(|t| t.header.stamp.ns() == first_stamp));
    }
    for id in frame_ids {
        assert!(
            id == "robot_base" || children.contains(id),
            "frame {id} not in /tf_static {children:?}"
        );
    }
    let first = &tf[0].transforms;
    assert!(first.len() == 3, "the whole tree at the first frame");
    assert_eq!(
        (first[0].header.frame_id.as_str(), first[0].child_frame_id.as_str()),
        ("robot_base", "stereo_rig")
    );
    // The skipped frame's reason is in the state channel.
    let skipped: Vec<_> = states.iter().filter(|s| !s["skipped"].is_null()).collect();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0]["skipped"], reason);
    assert_eq!(skipped[0]["mode"], "none");
    for st in states {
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
            assert!(st.get(key).is_some(), "{key} missing in {st}");
        }
    }
    check_camera_models(&log, s, commands);
}

/// The camera models carry the calibration of the summary, unrectified; the baseline is
/// in the tree; the summary line names the first valid frame.
fn check_camera_models(log: &McapLog, s: &crate::summary::Summary, commands: usize) {
    let Some(p) = s.calibration.p else {
        panic!("the run never calibrated: the test needs more steps")
    };
    assert_eq!(log.schema_of["/stereo/left/camera_info"], ros2::CAMERA_INFO_NAME);
    let first_valid = log.states.iter().find(|st| st["valid"] == true).expect("a valid frame");
    let text = log.summary_text.as_deref().expect("summary line");
    assert!(
        text.contains(&format!("calibration valid from frame {}", first_valid["frame"])),
        "{text}"
    );
    assert!(text.contains(&format!("{commands} commands")), "{text}");
    let l = &log.last_info["/stereo/left/camera_info"];
    assert_eq!(l.k, [p[4], 0.0, p[0], 0.0, p[4], p[1], 0.0, 0.0, 1.0]);
    assert_eq!(l.distortion_model, "plumb_bob");
    let k = [s.calibration.k1.unwrap_or(0.0), s.calibration.k2.unwrap_or(0.0)];
    assert_eq!(l.d, vec![k[0], k[1], 0.0, 0.0, 0.0]);
    assert!(l.width > 0 && l.height > 0);
    let r = &log.last_info["/stereo/right/camera_info"];
    assert_eq!(r.k, [p[4], 0.0, p[2], 0.0, p[4], p[3], 0.0, 0.0, 1.0]);
    assert_eq!(
        r.p,
        [p[4], 0.0, p[2], 0.0, 0.0, p[4], p[3], 0.0, 0.0, 0.0, 1.0, 0.0],
        "P = [K|0]"
    );
    let right = log
        .tf
        .iter()
        .rev()
        .flat_map(|m| &m.transforms)
        .find(|t| t.child_frame_id == "stereo_right")
        .unwrap();
    let half_baseline_m = p[6] / p[4] / 2000.0;
    // Republished when it moves by more than 1 mm: within 0.5 mm of half the final one.
    assert!(
        (right.transform.translation.x - half_baseline_m).abs() <= 0.5e-3 + 1e-12,
        "{right:?}"
    );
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
fn camera_info_is_unrectified_and_the_baseline_in_the_tree() {
    let p = crate::model::ParamVector([320.0, 240.0, 330.0, 241.0, 1000.0, 80.0, 150_000.0]);
    let d = mcap_msgs::plumb_bob_d([-0.1, 0.01]);
    let l = mcap_msgs::camera_info(crate::rig::Side::Left, &p, d.clone(), 640, 480, Default::default());
    assert_eq!(l.p[3], 0.0);
    assert_eq!(l.k[2], 320.0);
    assert_eq!(l.d, [-0.1, 0.01, 0.0, 0.0, 0.0]);
    let r = mcap_msgs::camera_info(crate::rig::Side::Right, &p, d, 640, 480, Default::default());
    assert_eq!(r.k[2], 330.0);
    // Unrectified images: P = [K | 0] on both; the baseline D' = p7/p5 = 150 mm is in the tree.
    assert_eq!(
        r.p,
        [1000.0, 0.0, 330.0, 0.0, 0.0, 1000.0, 241.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    );
    assert_eq!(r.r, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    assert!((mcap_msgs::baseline_m(&p) - 0.15).abs() < 1e-12);
    let [tl, tr] = mcap_msgs::tf_cameras(Default::default(), 0.15);
    assert_eq!(
        (tl.transform.translation.x, tr.transform.translation.x),
        (-0.075, 0.075)
    );
    assert_eq!(
        (tl.header.frame_id.as_str(), tr.child_frame_id.as_str()),
        ("stereo_rig", "stereo_right")
    );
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
