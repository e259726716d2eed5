//! The sinks on a real pipeline run: a small rendered recording with one frame missing
//! its left image, processed with both sinks, then read back.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::rerun_api as rerun;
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
        Box::new(
            RrdSink::create_with_options(
                &rrd,
                &cfg.vision,
                Some(target),
                RrdOptions::for_recording(&rec, cfg.control.nominal),
            )
            .unwrap(),
        ),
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
    check_mcap(&r.mcap, summary, &reason);
    check_rrd(&r.rrd, summary, with_images, &reason);
}

/// What the viewer draws: the masks overlay the image instead of tinting it
/// (class 0 transparent, the mark classes translucent), the labels are the marks' letters
/// only (the numbers are in the `/frame` text), and the file carries an
/// activated default layout. Before: class 0 had no entry (the viewer gave it a colour and
/// drew it over every pixel at opacity 0.5), labels such as "Q (320.48, 200.87)" and
/// "area 384 px, roundness 0.98, confidence 0.98", and no blueprint.
#[test]
fn rrd_marks_overlay_the_image_with_short_labels_and_a_layout() {
    let r = run(3);
    let c = read_rrd(&r.rrd);
    let background = c.classes.get(&0).expect("class 0 in the annotation context");
    assert_eq!(background.1[3], 0, "class 0 transparent: {background:?}");
    for class in [1, 2] {
        let (label, rgba) = &c.classes[&class];
        // Modest: the image shows through (under half opacity), and the mark shows.
        assert!(rgba[3] > 0 && rgba[3] < 128, "class {class} ({label}): {rgba:?}");
    }
    let short: BTreeSet<String> = ["P", "Q"].iter().map(|s| s.to_string()).collect();
    for (entity, labels) in &c.labels {
        assert!(labels.is_subset(&short), "{entity}: {labels:?}");
    }
    for side in ["left", "right"] {
        for (mark, letter) in [("target", "P"), ("end_effector", "Q")] {
            let e = format!("/rig/{side}/image/markers/{mark}");
            assert_eq!(c.labels.get(&e).map(|l| l.len()), Some(1), "{e}: {:?}", c.labels);
            assert!(c.labels[&e].contains(letter), "{e}");
            assert!(!c.labels.contains_key(&format!("{e}/box")), "{e}/box labelled");
        }
    }
    // One label per mark in 3-D: the truth (known here).
    assert!(!c.labels.contains_key("/rig/estimate/q") && !c.labels.contains_key("/rig/command"));
    assert!(!c.labels.contains_key("/rig/measured/q"));
    assert!(c.labels["/rig/truth/q"].contains("Q"));
    assert_eq!(c.rows["/frame"], r.report.summary.frames_total);
    assert!(c.rows.contains_key("/legend") && c.rows.contains_key("/calibration/zp_mm"));
    assert!(c.blueprint_activated, "the default layout is activated");
    // The pinholes come before the 2-D content under them (a viewer loading the file
    // never holds a mark without its camera). Before: the first Points2D was the
    // second chunk of the file and the first Pinhole the 15th (fixtures/paper).
    let pinhole = c.first_chunk["Pinhole"];
    for archetype in ["Points2D", "Boxes2D", "SegmentationImage", "EncodedImage"] {
        assert!(pinhole < c.first_chunk[archetype], "{archetype}: {:?}", c.first_chunk);
    }
    assert!(c.blueprint_entities.contains("/viewport"), "{:?}", c.blueprint_entities);
    assert!(
        c.blueprint_entities.iter().filter(|e| e.starts_with("/view/")).count() >= 6,
        "{:?}",
        c.blueprint_entities
    );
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
            "/robot/end_effector" => {
                let pt: PointStamped = ros2::decode(&m.data).unwrap();
                check_header(&pt.header, m.log_time);
                assert_eq!(pt.header.frame_id, "robot_base");
                // Metres: the arm reaches a metre or so from its base.
                let n = (pt.point.x.powi(2) + pt.point.y.powi(2) + pt.point.z.powi(2)).sqrt();
                assert!(n < 5.0, "robot reading {n} m from the base");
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

/// What the tests read back from an `.rrd` file (decoded with `re_log_encoding`).
#[derive(Default)]
struct RrdContent {
    /// Rows per entity path.
    rows: BTreeMap<String, usize>,
    /// Non-empty cells per (entity path, component), e.g. ("/rig/left/image", "Pinhole:resolution").
    cells: BTreeMap<(String, String), usize>,
    /// The texts logged at `/log`.
    texts: Vec<String>,
    /// The `/summary` document.
    summary: Vec<String>,
    timelines: BTreeSet<String>,
    /// The recording ids of the data messages.
    recording_ids: BTreeSet<String>,
    /// Per camera entity, the pinhole projections (column-major 3×3) in log order.
    pinholes: BTreeMap<String, Vec<[f32; 9]>>,
    /// Per camera entity, the translations in log order.
    translations: BTreeMap<String, Vec<[f32; 3]>>,
    /// (frame, value) of `/calibration/valid`.
    valid: Vec<(i64, f64)>,
    /// Every label (`*:labels` component) per entity.
    labels: BTreeMap<String, BTreeSet<String>>,
    /// The annotation context at `/rig`: class id → (label, RGBA).
    classes: BTreeMap<u16, (String, [u8; 4])>,
    /// The entities of the blueprint store (the default layout), and whether it is activated.
    blueprint_entities: BTreeSet<String>,
    blueprint_activated: bool,
    /// Per archetype (`Pinhole`, `Points2D`, …), the position of its first chunk in the file.
    first_chunk: BTreeMap<String, usize>,
}

fn read_rrd(path: &Path) -> RrdContent {
    use rerun::external::arrow::array::Array as _;
    use rerun::log::{Chunk, LogMsg};
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut c = RrdContent::default();
    for (index, msg) in re_log_encoding::DecoderApp::decode_lazy(file).enumerate() {
        let msg = msg.unwrap();
        if let LogMsg::BlueprintActivationCommand(cmd) = &msg {
            c.blueprint_activated |= cmd.make_active && cmd.make_default;
            continue;
        }
        let LogMsg::ArrowMsg(store, arrow) = msg else {
            continue;
        };
        let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
        let entity = chunk.entity_path().to_string();
        if store.is_blueprint() {
            c.blueprint_entities.insert(entity);
            continue;
        }
        c.recording_ids.insert(store.recording_id().to_string());
        for column in chunk.components().0.values() {
            let component = column.descriptor.component.to_string();
            let archetype = component.split(':').next().unwrap_or_default().to_string();
            c.first_chunk.entry(archetype).or_insert(index);
        }
        let label_ids: Vec<_> = chunk
            .components()
            .0
            .values()
            .map(|column| column.descriptor.component)
            .filter(|id| id.to_string().ends_with(":labels"))
            .collect();
        for id in label_ids {
            for batch in chunk.iter_component::<rerun::components::Text>(id) {
                c.labels
                    .entry(entity.clone())
                    .or_default()
                    .extend(batch.iter().map(|t| t.as_str().to_string()));
            }
        }
        let context = rerun::AnnotationContext::descriptor_context().component;
        for batch in chunk.iter_component::<rerun::components::AnnotationContext>(context) {
            for ctx in batch.iter() {
                for elem in &ctx.0 {
                    let info = &elem.class_description.info;
                    let label = info.label.as_ref().map_or_else(String::new, |l| l.to_string());
                    let rgba = info.color.map_or([0; 4], |c| c.to_array());
                    c.classes.insert(elem.class_id.0, (label, rgba));
                }
            }
        }
        *c.rows.entry(entity.clone()).or_default() += chunk.num_rows();
        for t in chunk.timelines().keys() {
            c.timelines.insert(t.to_string());
        }
        for column in chunk.components().0.values() {
            let key = (entity.clone(), column.descriptor.component.to_string());
            *c.cells.entry(key).or_default() += column.list_array.len() - column.list_array.null_count();
        }
        let texts = |id| -> Vec<String> {
            chunk
                .iter_component::<rerun::components::Text>(id)
                .flat_map(|batch| batch.iter().map(|t| t.as_str().to_string()).collect::<Vec<_>>())
                .collect()
        };
        match entity.as_str() {
            "/log" => c.texts.extend(texts(rerun::TextLog::descriptor_text().component)),
            "/summary" => c
                .summary
                .extend(texts(rerun::TextDocument::descriptor_text().component)),
            "/calibration/valid" => {
                let id = rerun::Scalars::descriptor_scalars().component;
                let frames = chunk.iter_component_indices(FRAME_TIMELINE.into(), id);
                let values = chunk.iter_component::<rerun::components::Scalar>(id);
                for ((t, _), v) in frames.zip(values) {
                    c.valid.push((t.as_i64(), v[0].0.0));
                }
            }
            _ => {}
        }
        let pinhole = rerun::Pinhole::descriptor_image_from_camera().component;
        for batch in chunk.iter_component::<rerun::components::PinholeProjection>(pinhole) {
            let e = c.pinholes.entry(entity.clone()).or_default();
            e.extend(batch.iter().map(|m| m.0.0));
        }
        let translation = rerun::Transform3D::descriptor_translation().component;
        for batch in chunk.iter_component::<rerun::components::Translation3D>(translation) {
            let e = c.translations.entry(entity.clone()).or_default();
            e.extend(batch.iter().map(|v| v.0.0));
        }
    }
    c
}

/// Frames whose decision carries a command (the summary's `command_robot_mm`).
fn frames_with_command(summary: &crate::summary::Summary) -> usize {
    summary.frames.iter().filter(|f| f.command_robot_mm.is_some()).count()
}

fn check_rrd(path: &Path, summary: &crate::summary::Summary, with_images: usize, reason: &str) {
    let (frames, used) = (summary.frames_total, summary.frames_used);
    let c = read_rrd(path);
    eprintln!("rrd rows: {:?}\n/log: {:?}\n/summary: {:?}", c.rows, c.texts, c.summary);
    for t in [FRAME_TIMELINE, TIME_TIMELINE] {
        assert!(c.timelines.contains(t), "timeline {t} missing: {:?}", c.timelines);
    }
    let cells = |entity: &str, component: &str| {
        c.cells
            .get(&(entity.to_string(), component.to_string()))
            .copied()
            .unwrap_or(0)
    };
    for side in ["left", "right"] {
        // The image and the pinhole on the same entity, under the camera's transform.
        let image = format!("/rig/{side}/image");
        assert_eq!(
            cells(&image, "EncodedImage:blob"),
            with_images,
            "{image}: {:?}",
            c.cells
        );
        assert!(cells(&image, "Pinhole:image_from_camera") >= 1, "{image}: no pinhole");
        assert!(cells(&image, "Pinhole:resolution") >= 1, "{image}: no resolution");
        assert!(
            cells(&format!("/rig/{side}"), "Transform3D:translation") >= 1,
            "{side}: no transform"
        );
        // One mask of both marks per image (classes 1 and 2).
        let mask = format!("{image}/markers/mask");
        assert_eq!(cells(&mask, "SegmentationImage:buffer"), with_images, "{mask}");
        for m in ["target", "end_effector"] {
            let pt = format!("{image}/markers/{m}");
            assert_eq!(cells(&pt, "Points2D:positions"), used, "{pt}");
            let bx = format!("{image}/markers/{m}/box");
            assert_eq!(cells(&bx, "Boxes2D:half_sizes"), used, "{bx}");
        }
    }
    for e in [
        "/rig/truth/q",
        "/rig/truth/p",
        "/rig/estimate/q",
        "/rig/estimate/p",
        "/rig/measured/q",
        "/rig/measured/p",
        "/rig/command",
        "/calibration/p1",
        "/calibration/p7",
        "/calibration/residual_px",
        "/calibration/rel_sigma_zp",
        "/calibration/valid",
        "/control/t_p/x",
        "/control/t_p/y",
        "/control/t_p/z",
        "/rig",
        "/summary",
    ] {
        assert!(c.rows.contains_key(e), "{e} missing: {:?}", c.rows.keys());
    }
    assert!(
        !c.rows.keys().any(|e| e.starts_with("/camera")),
        "old paths: {:?}",
        c.rows.keys()
    );
    assert_eq!(c.rows["/control/mode"], frames);
    assert_eq!(c.rows["/rig/truth/q"], frames);
    assert_eq!(c.rows["/control/t_p/x"], used);
    // Every command is drawn, also those issued before the calibration.
    let commands = frames_with_command(summary);
    assert!(commands > 0);
    assert_eq!(cells("/rig/command", "Arrows3D:vectors"), commands);
    assert_eq!(cells("/rig/command", "Arrows3D:origins"), commands);
    assert_eq!(c.texts.len(), 1, "{:?}", c.texts);
    assert!(c.texts[0].contains(reason), "{} vs {reason}", c.texts[0]);
    check_rrd_cameras(&c, summary);
}

/// The cameras: nominal first, then the calibration of the summary; the summary text
/// names the first frame at which a valid calibration was in force.
fn check_rrd_cameras(c: &RrdContent, summary: &crate::summary::Summary) {
    let p = summary.calibration.p.expect("the run calibrated");
    let nominal = crate::control::NominalRig::default();
    // f32 storage: a relative error of a few 1e-7.
    let close = |a: f32, b: f64| (f64::from(a) - b).abs() <= 1e-6 * b.abs().max(1.0);
    for (side, (cu, cv), x) in [
        ("left", (p[0], p[1]), -p[6] / p[4] / 2.0),
        ("right", (p[2], p[3]), p[6] / p[4] / 2.0),
    ] {
        let pinholes = &c.pinholes[&format!("/rig/{side}/image")];
        let translations = &c.translations[&format!("/rig/{side}")];
        assert_eq!(pinholes.len(), translations.len(), "{side}: logged together");
        assert!(pinholes.len() >= 2, "{side}: nominal, then calibrated: {pinholes:?}");
        // First the nominal rig: ku0, the image centre (+0.5 px, Rerun's convention), −D0/2.
        let first = pinholes[0];
        assert!(
            close(first[0], nominal.ku_px) && close(first[4], nominal.ku_px),
            "{first:?}"
        );
        assert!(close(first[6], 320.0) && close(first[7], 240.0), "{first:?}");
        let sign = if side == "left" { -1.0 } else { 1.0 };
        assert!(close(translations[0][0], sign * nominal.baseline_mm / 2.0));
        // Last the summary's calibration.
        let last = pinholes[pinholes.len() - 1];
        assert!(close(last[0], p[4]) && close(last[4], p[4]), "{last:?} vs {p:?}");
        assert!(
            close(last[6], cu + 0.5) && close(last[7], cv + 0.5),
            "{last:?} vs {p:?}"
        );
        let t = translations[translations.len() - 1];
        assert!(close(t[0], x) && t[1] == 0.0 && t[2] == 0.0, "{t:?} vs {x}");
    }
    let first_valid = c.valid.iter().find(|(_, v)| *v == 1.0).map(|(f, _)| *f).expect("valid");
    let at = summary.calibration.at_frame.expect("at_frame");
    let text = c.summary.join("\n");
    assert!(text.contains(&format!("first valid at frame {first_valid};")), "{text}");
    assert!(
        text.contains(&format!("latest valid estimate made at frame {at}")),
        "{text}"
    );
    assert_eq!(c.recording_ids.len(), 1, "{:?}", c.recording_ids);
    assert!(
        c.recording_ids.contains(&recording_id_of("rec")),
        "{:?}",
        c.recording_ids
    );
}

#[test]
fn rrd_recording_id_follows_the_recording_name() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = AppConfig::default();
    let summary = crate::summary::Summary::new(
        vec![],
        crate::summary::CalibrationSummary {
            valid: false,
            at_frame: None,
            p: None,
            k1: None,
            k2: None,
            ..Default::default()
        },
    );
    let write = |file: &str, options: RrdOptions| {
        let path = dir.path().join(file);
        let mut sink = RrdSink::create_with_options(&path, &cfg.vision, None, options).unwrap();
        sink.finish(&summary).unwrap();
        read_rrd(&path).recording_ids
    };
    let nominal = crate::control::NominalRig::default();
    let a1 = write(
        "a1.rrd",
        RrdOptions::for_recording(Path::new("runs/one/approach"), nominal),
    );
    let a2 = write("a2.rrd", RrdOptions::named("approach", nominal));
    let b = write("b.rrd", RrdOptions::named("other", nominal));
    assert_eq!(a1.len(), 1, "{a1:?}");
    assert_eq!(a1, a2, "same recording name, same id");
    assert_ne!(a1, b);
    assert!(a1.contains(&recording_id_of("approach")));
    // Without a name, each sink gets its own random id.
    let r1 = write("r1.rrd", RrdOptions::default());
    let r2 = write("r2.rrd", RrdOptions::default());
    assert_ne!(r1, r2);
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
