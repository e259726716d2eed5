//! Ordinary ROS 2 bags in: a bag written by rosbags' rosbag2 writer
//! (`fixtures/ros2-bag`, `fixtures/ros2-bag-tf`; `python3 tools/make_ros2_bag.py`),
//! without the project's metadata, read with the topics given or picked.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use stereoservo::recording::{
    Limits, RecordingEvent, RecordingOptions, RecordingSource, decode_image, open_recording_with,
};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_stereoservo"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

/// The hand-eye rotation of fixtures/paper (its recording.json), row-major.
const PAPER_RIG: &str = "0,-1,0,0,0,-1,1,0,0";
/// The frames of fixtures/paper that tools/make_ros2_bag.py put in the bag.
const BAG_FRAMES: usize = 60;
/// The wall-clock time of the bag's first stamp (tools/make_ros2_bag.py's T0_NS).
const T0_NS: i64 = 1_767_225_600 * 1_000_000_000;

/// The first `n` frames of fixtures/paper as a folder of its own.
fn paper_head(dir: &Path, n: usize) {
    let src = fixture("paper");
    std::fs::create_dir_all(dir.join("left")).unwrap();
    std::fs::create_dir_all(dir.join("right")).unwrap();
    std::fs::copy(src.join("recording.json"), dir.join("recording.json")).unwrap();
    let csv = std::fs::read_to_string(src.join("frames.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().take(n + 1).collect();
    for row in &lines[1..] {
        for cell in row.split(',').skip(2).take(2) {
            std::fs::copy(src.join(cell), dir.join(cell)).unwrap();
        }
    }
    std::fs::write(dir.join("frames.csv"), lines.join("\n") + "\n").unwrap();
}

/// Runs `process` and returns the summary, parsed, and stderr.
fn process(recording: &Path, args: &[&str], out: &Path) -> (serde_json::Value, String) {
    static RUN: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = RUN.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let summary = out.join(format!("summary-{k}.json"));
    let run = bin()
        .arg("process")
        .arg(recording)
        .args(args)
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr).to_string();
    assert!(run.status.success(), "{}: {stderr}", recording.display());
    let text = std::fs::read_to_string(&summary).unwrap();
    std::fs::remove_file(&summary).unwrap();
    (serde_json::from_str(&text).unwrap(), stderr)
}

fn frames(summary: &serde_json::Value) -> &Vec<serde_json::Value> {
    summary["frames"].as_array().expect("frames")
}

#[test]
fn a_rosbags_bag_processes_to_the_same_summary_as_its_frames_in_folder_form() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("paper-head");
    paper_head(&folder, BAG_FRAMES);
    let (want, _) = process(&folder, &[], tmp.path());
    let topics = [
        "--left-topic",
        "/cam/left/image_raw/compressed",
        "--right-topic",
        "/cam/right/image_raw/compressed",
        "--robot-topic",
        "/arm/tool_pose",
        "--rig-from-robot",
        PAPER_RIG,
    ];
    let (got, stderr) = process(&fixture("ros2-bag"), &topics, tmp.path());
    // The run means something: the calibration becomes valid and PBVS moves are issued.
    assert_eq!(want["calibration"]["valid"], true, "the folder run does not calibrate");
    assert!(
        frames(&want).iter().any(|f| f["mode"] == "pbvs"),
        "no PBVS frame in the folder run"
    );
    assert_eq!(frames(&want).len(), BAG_FRAMES);
    assert_eq!(frames(&got).len(), frames(&want).len(), "{stderr}");
    // The same frames (the same PNG bytes, stamps a whole number of ns, metres that give
    // back the mm exactly): every per-frame field equal, frame by frame, in order.
    for (g, w) in frames(&got).iter().zip(frames(&want)) {
        assert_eq!(g, w, "frame {}", w["frame"]);
    }
    assert_eq!(got["calibration"], want["calibration"]);
    assert_eq!(got["frames_used"], want["frames_used"]);
    assert!(stderr.contains("read as a ROS 2 bag"), "{stderr}");
    assert!(stderr.contains("25 Hz from the left stamps"), "{stderr}");

    // Without the topic flags the topics are picked by name and type (the camera_info
    // topics are passed over): the same summary.
    let (picked, stderr) = process(&fixture("ros2-bag"), &["--rig-from-robot", PAPER_RIG], tmp.path());
    assert!(
        stderr.contains(
            "left /cam/left/image_raw/compressed, right /cam/right/image_raw/compressed, robot /arm/tool_pose"
        ),
        "{stderr}"
    );
    assert_eq!(frames(&picked), frames(&got));

    // The same from the config's [recording] table, the command line overriding it.
    let cfg = tmp.path().join("bag.toml");
    let table = format!("[recording]\nleft_topic = \"/cam/left/camera_info\"\nrig_from_robot = [{PAPER_RIG}]\n");
    std::fs::write(&cfg, table).unwrap();
    let cfg_arg = cfg.display().to_string();
    let (from_table, _) = process(
        &fixture("ros2-bag"),
        &["--config", &cfg_arg, "--left-topic", "/cam/left/image_raw/compressed"],
        tmp.path(),
    );
    assert_eq!(frames(&from_table), frames(&got));
}

#[test]
fn the_bag_reader_gives_the_folder_frames_stamps_and_wall_clock_start() {
    let opts = RecordingOptions::default();
    let rec = open_recording_with(&fixture("ros2-bag"), &opts).unwrap();
    let meta = rec.meta().clone();
    assert_eq!((meta.image_width, meta.image_height, meta.fps), (640, 480, 25.0));
    assert_eq!(meta.t0_unix_ns, Some(T0_NS));
    assert_eq!(rec.frame_count(), Some(BAG_FRAMES));
    let folder = stereoservo::recording::open_recording(&fixture("paper")).unwrap();
    let want: Vec<_> = folder
        .filter_map(|e| match e {
            RecordingEvent::Frame(p) => Some(p),
            _ => None,
        })
        .take(BAG_FRAMES)
        .collect();
    let got: Vec<_> = rec
        .filter_map(|e| match e {
            RecordingEvent::Frame(p) => Some(p),
            _ => None,
        })
        .collect();
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert_eq!((g.frame, g.t_s, g.robot_mm), (w.frame, w.t_s, w.robot_mm));
        let bytes = |p: &stereoservo::recording::RawPair| match (&p.left, &p.right) {
            (
                Ok(stereoservo::recording::EncodedImage::Compressed { bytes: l, .. }),
                Ok(stereoservo::recording::EncodedImage::Compressed { bytes: r, .. }),
            ) => (l.clone(), r.clone()),
            other => panic!("frame {}: {other:?}", p.frame),
        };
        assert_eq!(bytes(g), bytes(w), "frame {}", g.frame);
    }
}

/// One image message of `sensor_msgs/msg/Image` for `ambiguous_bag` (an empty 0×0
/// image: the index pass reads only the header).
fn image_cdr(sec: i32) -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend_from_slice(&sec.to_le_bytes());
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&1u32.to_le_bytes()); // frame_id "" (length 1, the NUL)
    b.extend_from_slice(&[0, 0, 0, 0]); // NUL + pad to 4
    b.extend_from_slice(&[0u8; 8]); // height, width
    b.extend_from_slice(&1u32.to_le_bytes()); // encoding ""
    b.extend_from_slice(&[0, 0]); // NUL, is_bigendian
    b.extend_from_slice(&[0, 0]); // pad to 4
    b.extend_from_slice(&0u32.to_le_bytes()); // step
    b.extend_from_slice(&0u32.to_le_bytes()); // data: empty
    b
}

/// A bag with the given (topic, schema) channels, one message each.
fn bag_with(path: &Path, channels: &[(&str, &str)]) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    for (k, (topic, schema)) in channels.iter().enumerate() {
        let s = w.add_schema(schema, "ros2msg", b"").unwrap();
        let c = w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: c,
            sequence: k as u32,
            log_time: 1_000_000_000,
            publish_time: 1_000_000_000,
        };
        w.write_to_known_channel(&header, &image_cdr(1)).unwrap();
    }
    w.finish().unwrap();
}

fn refused(path: &Path, args: &[&str]) -> String {
    let out = bin().arg("process").arg(path).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    stderr
}

#[test]
fn an_ambiguous_or_incomplete_bag_is_refused_in_one_line_listing_the_candidates() {
    let tmp = tempfile::tempdir().unwrap();
    let img = "sensor_msgs/msg/Image";
    let pose = "geometry_msgs/msg/PoseStamped";
    let two_lefts = tmp.path().join("two-lefts.mcap");
    bag_with(
        &two_lefts,
        &[
            ("/a/left/image_raw", img),
            ("/b/left/image_raw", img),
            ("/a/right/image_raw", img),
            ("/arm/pose", pose),
        ],
    );
    let e = refused(&two_lefts, &[]);
    assert!(
        e.starts_with("error: ")
            && e.contains("two-lefts.mcap")
            && e.contains("2 image topics have \"left\" in their names (/a/left/image_raw, /b/left/image_raw)")
            && e.contains("--left-topic"),
        "{e}"
    );
    // A topic that is not there, or not an image, is refused naming the image topics.
    let e = refused(&two_lefts, &["--left-topic", "/arm/pose"]);
    assert!(
        e.contains("--left-topic /arm/pose: is geometry_msgs/msg/PoseStamped, not an image"),
        "{e}"
    );
    let e = refused(&two_lefts, &["--left-topic", "/nope"]);
    assert!(e.contains("no such topic") && e.contains("/b/left/image_raw"), "{e}");

    let no_robot = tmp.path().join("no-robot.mcap");
    bag_with(
        &no_robot,
        &[("/left", img), ("/right", img), ("/tf", "tf2_msgs/msg/TFMessage")],
    );
    let e = refused(&no_robot, &[]);
    assert!(
        e.contains("no robot pose topic") && e.contains("--tf-parent and --tf-child for /tf"),
        "{e}"
    );
    let two_robots = tmp.path().join("two-robots.mcap");
    bag_with(
        &two_robots,
        &[
            ("/left", img),
            ("/right", img),
            ("/p1", pose),
            ("/p2", "geometry_msgs/msg/PointStamped"),
        ],
    );
    let e = refused(&two_robots, &[]);
    assert!(
        e.contains("2 robot pose topics (/p1, /p2)") && e.contains("--robot-topic"),
        "{e}"
    );
    // Half a tf pair is refused by the argument parser (exit 2 too).
    let out = bin()
        .arg("process")
        .arg(&two_robots)
        .args(["--tf-parent", "base_link"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_bag_split_over_two_files_with_raw_images_and_tf_reads_as_one() {
    let bag = fixture("ros2-bag-tf");
    let opts = RecordingOptions {
        tf_parent: Some("base_link".into()),
        tf_child: Some("tool0".into()),
        ..Default::default()
    };
    let rec = open_recording_with(&bag, &opts).unwrap();
    let meta = rec.meta().clone();
    // tools/make_ros2_bag.py: 6 frames of 16×12 at 25 Hz, (x·8 + k, y·8, 100 + k) RGB,
    // tool0 at (0.1 + 0.01k, −0.2, 0.5 − 0.005k) m in base_link.
    assert_eq!((meta.image_width, meta.image_height, meta.fps), (16, 12, 25.0));
    assert_eq!(meta.t0_unix_ns, Some(T0_NS));
    let pairs: Vec<_> = rec
        .filter_map(|e| match e {
            RecordingEvent::Frame(p) => Some(p),
            RecordingEvent::Truncated(t) => panic!("{t}"),
            RecordingEvent::Note(_) => None,
        })
        .collect();
    assert_eq!(pairs.len(), 6);
    let limits = Limits::for_size(16, 12);
    for (k, p) in pairs.iter().enumerate() {
        assert_eq!(p.frame, k as u64);
        // Stamps are whole ns: t_s exact to the f64 of k·0.04.
        assert!((p.t_s - 0.04 * k as f64).abs() < 1e-12, "frame {k}: t_s {}", p.t_s);
        let mm = p.robot_mm.expect("a robot reading");
        let want = [100.0 + 10.0 * k as f64, -200.0, 500.0 - 5.0 * k as f64];
        // m → mm in f64: a few ulps of the value.
        for (got, want) in mm.iter().zip(want) {
            assert!((got - want).abs() < 1e-9, "frame {k}: robot {mm:?}");
        }
        for (side, image) in [("left", &p.left), ("right", &p.right)] {
            let img = decode_image(image.as_ref().expect("an image"), &limits).unwrap();
            for (x, y, px) in img.enumerate_pixels() {
                let want = [(x * 8) as u8 + k as u8, (y * 8) as u8, 100 + k as u8];
                assert_eq!(px.0, want, "frame {k} {side} ({x}, {y})");
            }
        }
    }
    // Without the tf frames, /tf is no robot topic; with a pair it has not, refused.
    let e = open_recording_with(&bag, &RecordingOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("no robot pose topic") && e.contains("/tf, /tf_static"),
        "{e}"
    );
    let other = RecordingOptions {
        tf_parent: Some("base_link".into()),
        tf_child: Some("elbow".into()),
        ..Default::default()
    };
    let e = open_recording_with(&bag, &other).err().unwrap().to_string();
    assert!(e.contains("no tf message has the transform base_link → elbow"), "{e}");
}

#[test]
fn a_bag_folder_whose_file_list_leaves_it_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let bag = tmp.path().join("bag");
    std::fs::create_dir(&bag).unwrap();
    let src = fixture("ros2-bag").join("ros2-bag.mcap");
    std::fs::copy(&src, tmp.path().join("outside.mcap")).unwrap();
    std::fs::write(
        bag.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths:\n  - ../outside.mcap\n",
    )
    .unwrap();
    let e = refused(&bag, &[]);
    assert!(
        e.contains("metadata.yaml") && e.contains("leaves the bag folder"),
        "{e}"
    );
}
