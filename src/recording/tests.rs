//! Tests of both recording forms.

use std::fs;
use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Vector3};

use super::*;

pub(super) const W: u32 = 8;
pub(super) const H: u32 = 6;

pub(super) fn tiny_image(seed: u8) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| Rgb([seed, (x * 20) as u8, (y * 30) as u8 ^ seed]))
}

pub(super) fn tiny_png(seed: u8) -> Vec<u8> {
    encode_png(&tiny_image(seed)).unwrap()
}

pub(super) fn robot(i: u64) -> Option<Vector3<f64>> {
    (i != 2).then(|| Vector3::new(812.5 + i as f64, -40.0, 655.0 - 0.1 * i as f64))
}

pub(super) fn meta() -> RecordingMeta {
    let mut m = RecordingMeta::new(W, H);
    m.rig_from_robot = Some(Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0));
    m
}

/// A directory recording of `n` frames at 25 Hz; frame 2 has no robot reading.
pub(super) fn make_dir(dir: &Path, n: u64) {
    let mut w = DirectoryWriter::create(dir, &meta()).unwrap();
    for i in 0..n {
        w.write_frame(&EncodedFrame {
            frame: i,
            t_s: i as f64 * 0.04,
            robot_mm: robot(i),
            left: &tiny_png(i as u8 * 2),
            left_ext: "png",
            right: &tiny_png(i as u8 * 2 + 1),
            right_ext: "png",
        })
        .unwrap();
    }
    w.finish(None).unwrap();
}

pub(super) fn frames(rec: Recording) -> Vec<RawPair> {
    rec.filter_map(|e| match e {
        RecordingEvent::Frame(p) => Some(p),
        _ => None,
    })
    .collect()
}

fn issue(r: &Result<EncodedImage, FrameIssue>) -> String {
    match r {
        Ok(_) => String::new(),
        Err(e) => e.0.clone(),
    }
}

fn write_csv(dir: &Path, rows: &[&str]) {
    let mut text = String::from("frame,t_s,left,right,robot_x_mm,robot_y_mm,robot_z_mm\n");
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    fs::write(dir.join("frames.csv"), text).unwrap();
}

#[test]
fn directory_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 4);
    let rec = open_recording(tmp.path()).unwrap();
    assert_eq!(rec.form(), RecordingForm::Directory);
    assert_eq!(rec.meta(), &meta());
    assert_eq!(rec.frame_count(), Some(4));
    let limits = rec.limits();
    let pairs = frames(rec);
    assert_eq!(pairs.len(), 4);
    for (i, p) in pairs.iter().enumerate() {
        let i = i as u64;
        assert_eq!(p.frame, i);
        assert_eq!(p.t_s, i as f64 * 0.04);
        assert_eq!(p.robot_mm, robot(i));
        let l = decode_image(p.left.as_ref().unwrap(), &limits).unwrap();
        let r = decode_image(p.right.as_ref().unwrap(), &limits).unwrap();
        assert_eq!(l, tiny_image(i as u8 * 2));
        assert_eq!(r, tiny_image(i as u8 * 2 + 1));
    }
}

#[test]
fn a_corrupt_truth_is_noted_and_the_frames_are_still_read() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 3);
    fs::write(tmp.path().join("truth.json"), "{ \"rig\": ").unwrap();
    let rec = open_recording(tmp.path()).expect("a bad truth.json does not make the recording unreadable");
    assert!(rec.truth().is_none());
    let events: Vec<RecordingEvent> = rec.collect();
    let RecordingEvent::Note(note) = &events[0] else {
        panic!("{:?}", events[0])
    };
    assert!(
        note.contains("truth.json") && note.contains("without ground truth"),
        "{note}"
    );
    assert_eq!(
        events.iter().filter(|e| matches!(e, RecordingEvent::Frame(_))).count(),
        3
    );
    // The same in the MCAP form: the attachment is noted, the frames are read.
    let mcap = tmp.path().join("bad-truth.mcap");
    let mut w = McapWriter::create(&mcap, &meta()).unwrap();
    for i in 0..3u64 {
        write_tiny_frame(&mut w, i);
    }
    let mut truth = Truth::from_rig(&StereoRig::paper_nominal(), [40.0, 30.0, 1900.0]);
    truth.rig.baseline_mm = f64::NAN; // serialises as null: not a truth that reads back
    w.finish(Some(&truth)).unwrap();
    let rec = open_recording(&mcap).expect("a bad truth attachment does not make the file unreadable");
    assert!(rec.truth().is_none());
    let events: Vec<RecordingEvent> = rec.collect();
    assert!(
        matches!(&events[0], RecordingEvent::Note(n) if n.contains("without ground truth")),
        "{:?}",
        events[0]
    );
    assert_eq!(
        events.iter().filter(|e| matches!(e, RecordingEvent::Frame(_))).count(),
        3
    );
}

#[test]
fn a_frame_rate_outside_its_range_is_refused() {
    for fps in ["1e-9", "0.0", "1e6", "-25"] {
        let text =
            format!("{{\"format\": \"stereo-recording/1\", \"fps\": {fps}, \"image_width\": 8, \"image_height\": 6}}");
        let e = RecordingMeta::from_json(&text, Path::new("recording.json"))
            .expect_err(fps)
            .to_string();
        assert!(
            e.contains("recording.json") && e.contains("fps must be a number in [0.1, 1000]"),
            "{fps}: {e}"
        );
    }
    let ok = "{\"format\": \"stereo-recording/1\", \"fps\": 0.1, \"image_width\": 8, \"image_height\": 6}";
    assert!(RecordingMeta::from_json(ok, Path::new("recording.json")).is_ok());
}

#[test]
fn missing_file_is_that_frames_issue() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 4);
    fs::remove_file(tmp.path().join("left/000001.png")).unwrap();
    let pairs = frames(open_recording(tmp.path()).unwrap());
    assert_eq!(pairs.len(), 4);
    assert_eq!(issue(&pairs[1].left), "left image left/000001.png: missing file");
    assert!(pairs[1].right.is_ok());
    assert!(pairs[0].left.is_ok() && pairs[2].left.is_ok() && pairs[3].left.is_ok());
}

#[test]
fn corrupt_png_is_a_decode_issue() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 2);
    let png = tiny_png(9);
    fs::write(tmp.path().join("right/000001.png"), &png[..png.len() / 2]).unwrap();
    let rec = open_recording(tmp.path()).unwrap();
    let limits = rec.limits();
    let pairs = frames(rec);
    let img = pairs[1].right.as_ref().unwrap();
    let e = decode_image(img, &limits).unwrap_err();
    assert!(
        e.0.starts_with("right image right/000001.png: truncated or corrupt"),
        "{e}"
    );
    assert!(decode_image(pairs[0].right.as_ref().unwrap(), &limits).is_ok());
}

#[test]
fn empty_robot_cells_are_none() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 2);
    write_csv(
        tmp.path(),
        &[
            "0,0.0,left/000000.png,right/000000.png,1,,3",
            "1,0.04,left/000001.png,right/000001.png,,,",
        ],
    );
    let pairs = frames(open_recording(tmp.path()).unwrap());
    assert_eq!(pairs[0].robot_mm, None);
    assert_eq!(pairs[1].robot_mm, None);
    assert!(pairs.iter().all(|p| p.left.is_ok() && p.right.is_ok()));
}

/// The reason each frame of a recording is skipped with, in order (None: not skipped).
fn row_issues(dir: &Path) -> Vec<(u64, f64, Option<String>)> {
    frames(open_recording(dir).unwrap())
        .iter()
        .map(|p| {
            let reason = p.left.as_ref().err().map(|e| e.0.clone());
            assert_eq!(reason, p.right.as_ref().err().map(|e| e.0.clone()));
            (p.frame, p.t_s, reason)
        })
        .collect()
}

#[test]
fn a_bad_robot_cell_skips_its_frame_only() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 4);
    write_csv(
        tmp.path(),
        &[
            "0,0.0,left/000000.png,right/000000.png,1,2,3",
            "1,0.04,left/000001.png,right/000001.png,1,x2,3",
            "2,0.08,left/000002.png,right/000002.png,nan,2,3",
            "3,0.12,left/000003.png,right/000003.png,1,2,-inf",
        ],
    );
    let rows = row_issues(tmp.path());
    let reasons: Vec<Option<&str>> = rows.iter().map(|r| r.2.as_deref()).collect();
    assert_eq!(
        reasons,
        [
            None,
            Some("robot reading y_mm \"x2\" is not a number (line 3)"),
            Some("non-finite robot reading x_mm \"nan\" (line 4)"),
            Some("non-finite robot reading z_mm \"-inf\" (line 5)"),
        ]
    );
    assert_eq!(rows.iter().map(|r| r.0).collect::<Vec<_>>(), [0, 1, 2, 3]);
    assert_eq!(rows[2].1, 0.08, "a skipped row keeps a t_s that reads");
}

#[test]
fn frame_numbers_out_of_order_or_taken_are_skipped_against_the_rows_that_kept_theirs() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 2);
    let (l, r) = ("left/000000.png", "right/000000.png");
    let rows: Vec<String> = [
        "10,0.40", "12,0.48", "15,0.60", "12,0.64", "11,0.68", "16,0.64", "17,0.72",
    ]
    .iter()
    .map(|ft| format!("{ft},{l},{r},1,2,3"))
    .collect();
    write_csv(tmp.path(), &rows.iter().map(String::as_str).collect::<Vec<_>>());
    let rows = row_issues(tmp.path());
    assert_eq!(
        rows,
        [
            (10, 0.40, None),
            (12, 0.48, None),
            (15, 0.60, None),
            (12, 0.64, Some("duplicate frame number 12 (line 5)".into())),
            (11, 0.68, Some("frame 11 out of order (after 15, line 6)".into())),
            (16, 0.64, None),
            (17, 0.72, None),
        ]
    );
}

#[test]
fn a_time_that_goes_back_or_does_not_read_skips_its_frame_without_moving_time_back() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 2);
    let (l, r) = ("left/000000.png", "right/000000.png");
    let rows: Vec<String> = ["0,0.44", "1,0.40", "2,abc", "3,nan", "4,0.48", "4,0.52"]
        .iter()
        .map(|ft| format!("{ft},{l},{r},1,2,3"))
        .collect();
    write_csv(tmp.path(), &rows.iter().map(String::as_str).collect::<Vec<_>>());
    let rows = row_issues(tmp.path());
    assert_eq!(
        rows,
        [
            (0, 0.44, None),
            (1, 0.44, Some("t_s 0.40 before the previous row's 0.44 (line 3)".into())),
            (2, 0.44, Some("t_s \"abc\" is not a number (line 4)".into())),
            (3, 0.44, Some("t_s \"nan\" is not a finite number (line 5)".into())),
            (4, 0.48, None),
            // The frames with a bad time kept their numbers: 4 is taken.
            (4, 0.52, Some("duplicate frame number 4 (line 7)".into())),
        ]
    );
}

#[test]
fn a_row_without_a_frame_number_is_a_note_naming_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 3);
    write_csv(
        tmp.path(),
        &[
            "0,0.0,left/000000.png,right/000000.png,1,2,3",
            "x1,0.04,left/000001.png,right/000001.png,1,2,3",
            "-2,0.08,left/000002.png,right/000002.png,1,2,3",
            "2,0.08,left/000002.png,right/000002.png,1,2,3",
        ],
    );
    let rec = open_recording(tmp.path()).unwrap();
    assert_eq!(rec.frame_count(), Some(2));
    let events: Vec<RecordingEvent> = rec.collect();
    let notes: Vec<&str> = events
        .iter()
        .filter_map(|e| match e {
            RecordingEvent::Note(n) => Some(n.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(notes.len(), 2);
    assert!(
        notes[0].ends_with("frames.csv line 3: frame \"x1\" is not a whole number; the row is left out"),
        "{}",
        notes[0]
    );
    assert!(notes[1].contains("line 4: frame \"-2\""), "{}", notes[1]);
    let frames: Vec<u64> = events
        .iter()
        .filter_map(|e| match e {
            RecordingEvent::Frame(p) => Some(p.frame),
            _ => None,
        })
        .collect();
    assert_eq!(frames, [0, 2]);
}

#[test]
fn a_file_that_is_not_a_frame_list_is_still_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 2);
    fs::write(tmp.path().join("frames.csv"), "frame,t,left,right\n").unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(e.contains("frames.csv line 1: header is"), "{e}");
    write_csv(
        tmp.path(),
        &[
            "0,0.0,left/000000.png,right/000000.png,1,2,3",
            "1,0.04,left/000001.png,right/000001.png,1,2",
        ],
    );
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(
        e.ends_with("frames.csv line 3: a row of 6 cells, expected 7 (one per header column)"),
        "{e}"
    );
}

#[test]
fn paths_leaving_the_folder_are_refused() {
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("rec");
    make_dir(&dir, 2);
    fs::write(outer.path().join("outside.png"), tiny_png(1)).unwrap();
    let abs = outer.path().join("outside.png");
    #[cfg(unix)]
    std::os::unix::fs::symlink(&abs, dir.join("left/link.png")).unwrap();
    write_csv(
        &dir,
        &[
            "0,0.0,../outside.png,right/000000.png,1,2,3",
            &format!("1,0.04,left/000001.png,{},1,2,3", abs.display()),
            "2,0.08,left/link.png,right/000001.png,1,2,3",
        ],
    );
    let pairs = frames(open_recording(&dir).unwrap());
    assert!(
        issue(&pairs[0].left).contains("'..' refused"),
        "{}",
        issue(&pairs[0].left)
    );
    assert!(issue(&pairs[1].right).contains("absolute path refused"));
    assert!(pairs[1].left.is_ok());
    #[cfg(unix)]
    assert!(
        issue(&pairs[2].left).contains("symlink leads outside"),
        "{}",
        issue(&pairs[2].left)
    );
}

/// CRC-32 (PNG's) for patching chunks.
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn huge_header_is_refused_before_decoding() {
    let mut png = tiny_png(3);
    // IHDR data starts at 16 (8 signature + 4 length + 4 type); width, height are 4 bytes each.
    png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    let img = EncodedImage::Compressed {
        format: CompressedFormat::Png,
        bytes: png,
        source: "left image left/000000.png".into(),
    };
    let e = decode_image(&img, &Limits::default()).unwrap_err();
    assert_eq!(
        e.0,
        "left image left/000000.png: image 100000×100000 exceeds limit 8192×8192"
    );
    // A frame of the wrong size for the recording is refused too.
    let small = EncodedImage::Compressed {
        format: CompressedFormat::Png,
        bytes: tiny_png(1),
        source: "x".into(),
    };
    let lim = Limits {
        expected: Some((W + 1, H)),
        ..Limits::default()
    };
    assert!(decode_image(&small, &lim).unwrap_err().0.contains("recording says"));
}

#[test]
fn bad_recording_json_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 1);
    let json = tmp.path().join("recording.json");
    let text = fs::read_to_string(&json).unwrap();
    fs::write(&json, text.replace("stereo-recording/1", "stereo-recording/9")).unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(e.contains(&json.display().to_string()), "{e}");
    assert!(e.contains("expected \"stereo-recording/1\""), "{e}");
    fs::remove_file(&json).unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(e.starts_with(&format!("cannot read {}", json.display())), "{e}");
}

#[test]
fn meta_defaults_when_absent() {
    let m = RecordingMeta::from_json(
        r#"{"format":"stereo-recording/1","image_width":640,"image_height":480}"#,
        Path::new("recording.json"),
    )
    .unwrap();
    assert_eq!(m, RecordingMeta::new(640, 480));
    let bad = RecordingMeta::from_json(
        r#"{"format":"stereo-recording/1","image_width":640,"image_height":480,"rig_from_robot":[[2,0,0],[0,1,0],[0,0,1]]}"#,
        Path::new("recording.json"),
    );
    assert!(bad.is_err());
}

// ---------------------------------------------------------------------------------------
// MCAP form

use super::ros2;
use crate::rig::{Side, StereoRig};

fn decoded(p: &RawPair, limits: &Limits) -> (RgbImage, RgbImage) {
    (
        decode_image(p.left.as_ref().unwrap(), limits).unwrap(),
        decode_image(p.right.as_ref().unwrap(), limits).unwrap(),
    )
}

#[test]
fn mcap_round_trip_keeps_frames_robot_pixels_and_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rec");
    make_dir(&dir, 5);
    let truth = Truth::from_rig(&StereoRig::paper_nominal(), [40.0, 30.0, 1900.0]);
    fs::write(dir.join("truth.json"), truth.to_json()).unwrap();
    let mcap = tmp.path().join("rec.mcap");
    let rep = convert(&dir, &mcap).unwrap();
    assert_eq!((rep.frames_written, rep.robot_readings), (5, 4));
    assert!(rep.skipped.is_empty() && rep.truncated.is_none() && rep.truth_copied);

    let rec = open_recording(&mcap).unwrap();
    assert_eq!(rec.form(), RecordingForm::Mcap);
    // The folder had no t0: the MCAP is stamped from the fixed epoch, and its reader
    // takes t0 from the first frame's stamp.
    let stamped = RecordingMeta {
        t0_unix_ns: Some(super::DEFAULT_T0_UNIX_NS),
        ..meta()
    };
    assert_eq!(rec.meta(), &stamped);
    assert_eq!(rec.truth(), Some(&truth));
    assert_eq!(rec.frame_count(), Some(5));
    let events: Vec<_> = rec.collect();
    assert_eq!(events.len(), 5, "no notes, no truncation: {events:?}");

    let back = tmp.path().join("back");
    let rep = convert(&mcap, &back).unwrap();
    assert_eq!(rep.frames_written, 5);
    let a = open_recording(&dir).unwrap();
    let b = open_recording(&back).unwrap();
    assert_eq!(b.meta(), &stamped, "the folder from an MCAP keeps its t0");
    assert_eq!(a.meta(), &meta());
    let json = fs::read_to_string(back.join("recording.json")).unwrap();
    assert!(json.contains("\"t0_unix_ns\": 1700000000000000000"), "{json}");
    assert!(
        !fs::read_to_string(dir.join("recording.json"))
            .unwrap()
            .contains("t0_unix_ns")
    );
    assert_eq!(b.truth(), Some(&truth));
    let limits = a.limits();
    let (fa, fb) = (frames(a), frames(b));
    assert_eq!(fa.len(), fb.len());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.frame, y.frame);
        assert!((x.t_s - y.t_s).abs() < 1e-9, "{} vs {}", x.t_s, y.t_s);
        match (x.robot_mm, y.robot_mm) {
            (None, None) => {}
            (Some(p), Some(q)) => assert!((p - q).norm() < 1e-9),
            other => panic!("robot readings differ: {other:?}"),
        }
        assert_eq!(decoded(x, &limits), decoded(y, &limits));
    }
    // Refuses to overwrite.
    assert!(convert(&dir, &mcap).is_err());
}

#[test]
fn mcap_recordings_follow_the_ros2_profile_and_stamp_from_t0() {
    let tmp = tempfile::tempdir().unwrap();
    let t0 = 1_765_000_000_123_456_789_i64;
    let meta = RecordingMeta {
        t0_unix_ns: Some(t0),
        ..meta()
    };
    let path = tmp.path().join("t0.mcap");
    let mut w = McapWriter::create(&path, &meta).unwrap();
    for i in 0..3 {
        let img = tiny_image(i as u8);
        w.write_frame_rgb(i, 0.04 * i as f64, robot(i), &img, &img).unwrap();
    }
    w.finish(None).unwrap();
    let bytes = fs::read(&path).unwrap();
    let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.channels.len(), 3);
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(
            (schema.encoding.as_str(), ch.message_encoding.as_str()),
            ("ros2msg", "cdr")
        );
        let qos = &ch.metadata[super::mcap::QOS_KEY];
        assert!(
            qos.contains("reliability: reliable") && qos.contains("durability: volatile"),
            "{qos}"
        );
    }
    let mut stamps = Vec::new();
    for m in ::mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let head: ros2::PointStamped = match m.channel.topic.as_str() {
            super::mcap::ROBOT_TOPIC => ros2::decode(&m.data).unwrap(),
            _ => {
                let img: ros2::Image = ros2::decode(&m.data).unwrap();
                ros2::PointStamped {
                    header: img.header,
                    ..Default::default()
                }
            }
        };
        assert_eq!(head.header.stamp.ns(), m.log_time as i64);
        stamps.push(m.log_time as i64);
    }
    // t0 + round(t_s·1e9), t_s = 0, 0.04, 0.08 s.
    for i in 0..3 {
        assert!(stamps.contains(&(t0 + 40_000_000 * i)), "{stamps:?}");
    }
    let rec = open_recording(&path).unwrap();
    assert_eq!(rec.meta().t0_unix_ns, Some(t0));
    let t: Vec<f64> = frames(rec).iter().map(|f| f.t_s).collect();
    assert_eq!(t.len(), 3);
    assert!(
        t.iter().zip([0.0, 0.04, 0.08]).all(|(a, b)| (a - b).abs() < 1e-9),
        "{t:?}"
    );
}

#[test]
fn mcap_raw_images_rgb8_and_bgr8() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("raw.mcap");
    let mut w = McapWriter::create(&path, &meta()).unwrap();
    w.write_frame_rgb(0, 0.0, robot(0), &tiny_image(1), &tiny_image(2))
        .unwrap();
    // Frame at 0.04 s: left bgr8 with row padding, right rgb8.
    let img = tiny_image(3);
    let mut data = Vec::new();
    for y in 0..H {
        for x in 0..W {
            let p = img.get_pixel(x, y).0;
            data.extend_from_slice(&[p[2], p[1], p[0]]);
        }
        data.extend_from_slice(&[0, 0]);
    }
    let bgr = ros2::Image {
        height: H,
        width: W,
        encoding: "bgr8".into(),
        step: W * 3 + 2,
        data: ros2::Bytes(data),
        ..Default::default()
    };
    w.write_raw_message(Side::Left, 0.04, &bgr).unwrap();
    let rgb = ros2::Image {
        height: H,
        width: W,
        encoding: "rgb8".into(),
        step: W * 3,
        data: ros2::Bytes(tiny_image(4).into_raw()),
        ..Default::default()
    };
    w.write_raw_message(Side::Right, 0.041, &rgb).unwrap();
    w.finish(None).unwrap();
    let rec = open_recording(&path).unwrap();
    let limits = rec.limits();
    let pairs = frames(rec);
    assert_eq!(pairs.len(), 2);
    assert_eq!(decoded(&pairs[0], &limits), (tiny_image(1), tiny_image(2)));
    assert_eq!(pairs[0].robot_mm, robot(0));
    assert_eq!(decoded(&pairs[1], &limits), (tiny_image(3), tiny_image(4)));
    assert!((pairs[1].t_s - 0.04).abs() < 1e-12);
    assert_eq!(pairs[1].robot_mm, None);
}

#[test]
fn raw_images_are_read_into_the_buffers_given_back() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("raw.mcap");
    let mut w = McapWriter::create(&path, &meta()).unwrap();
    for i in 0..3u8 {
        w.write_frame_rgb(
            u64::from(i),
            0.04 * f64::from(i),
            robot(u64::from(i)),
            &tiny_image(i),
            &tiny_image(10 + i),
        )
        .unwrap();
    }
    w.finish(None).unwrap();
    let mut rec = open_recording(&path).unwrap();
    let pool = rec.buffer_pool().expect("an MCAP recording has a pool");
    let mut next_pair = || loop {
        match rec.next() {
            Some(RecordingEvent::Frame(f)) => break f,
            Some(_) => continue,
            None => panic!("fewer frames than written"),
        }
    };
    let pixels = |img: Result<EncodedImage, FrameIssue>| match img.unwrap() {
        EncodedImage::Rgb8 { pixels, .. } => pixels,
        other => panic!("not raw: {other:?}"),
    };
    let first = next_pair();
    let (left, right) = (pixels(first.left), pixels(first.right));
    let ptrs = [left.as_ptr(), right.as_ptr()];
    pool.give(left);
    pool.give(right);
    let second = next_pair();
    let (left, right) = (pixels(second.left), pixels(second.right));
    assert!(
        ptrs.contains(&left.as_ptr()) && ptrs.contains(&right.as_ptr()),
        "both buffers reused"
    );
    assert_eq!(left, tiny_image(1).into_raw(), "and filled with the frame's own pixels");
    assert_eq!(right, tiny_image(11).into_raw());
    // nothing given back: fresh buffers, the same pixels
    let third = next_pair();
    assert_eq!(pixels(third.left), tiny_image(2).into_raw());
    assert_eq!(pool.held().0, 0);
    // the directory form reads files into fresh images
    let dir = tmp.path().join("dir");
    crate::recording::convert(&path, &dir).unwrap();
    assert!(open_recording(&dir).unwrap().buffer_pool().is_none());
}

/// Frame `i` of two tiny PNGs at 25 Hz, with the robot reading of [`robot`].
fn write_tiny_frame(w: &mut dyn FrameWriter, i: u64) {
    w.write_encoded_frame(&EncodedFrame {
        frame: i,
        t_s: i as f64 * 0.04,
        robot_mm: robot(i),
        left: &tiny_png(1),
        left_ext: "png",
        right: &tiny_png(2),
        right_ext: "png",
    })
    .unwrap();
}

#[test]
fn unpaired_left_frame_and_mono8_are_frame_issues() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("odd.mcap");
    let mut w = McapWriter::create(&path, &meta()).unwrap();
    for i in 0..3u64 {
        write_tiny_frame(&mut w, i);
    }
    let mono = ros2::Image {
        height: H,
        width: W,
        encoding: "mono8".into(),
        step: W,
        data: ros2::Bytes(vec![7; (W * H) as usize]),
        ..Default::default()
    };
    // A left frame 30 ms after the last pair (more than half a period from any right).
    w.write_raw_message(Side::Left, 0.11, &mono).unwrap();
    w.finish(None).unwrap();
    let pairs = frames(open_recording(&path).unwrap());
    assert_eq!(pairs.len(), 4);
    assert!(pairs[..3].iter().all(|p| p.left.is_ok() && p.right.is_ok()));
    let last = &pairs[3];
    assert_eq!((last.frame, issue(&last.right).as_str()), (3, "no right frame paired"));
    let e = issue(&last.left);
    assert!(e.contains("mono8 image encoding not supported"), "{e}");
    // The robot reading of frame 2 (at 0.08 s) is nearer frame 2 than frame 3.
    assert_eq!(pairs[2].robot_mm, robot(2));
    assert_eq!(last.robot_mm, None);
}

fn truncated_case(options: McapWriteOptions) {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("cut.mcap");
    let mut w = McapWriter::create_with_options(&path, &meta(), options).unwrap();
    for i in 0..10u64 {
        write_tiny_frame(&mut w, i);
    }
    w.finish(None).unwrap();
    let bytes = fs::read(&path).unwrap();
    fs::write(&path, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let events: Vec<_> = open_recording(&path).unwrap().collect();
    let Some(RecordingEvent::Truncated(why)) = events.last() else {
        panic!("no truncation report: {events:?}")
    };
    assert!(why.contains("cut.mcap") && why.contains("messages"), "{why}");
    let good = events
        .iter()
        .filter(|e| matches!(e, RecordingEvent::Frame(p) if p.left.is_ok() && p.right.is_ok()))
        .count();
    assert!((3..10).contains(&good), "{good} complete frames before the cut");
    for (i, e) in events.iter().take(good).enumerate() {
        let RecordingEvent::Frame(p) = e else { panic!() };
        assert_eq!(p.frame, i as u64);
    }
}

#[test]
fn truncated_mcap_yields_what_came_before_and_says_where() {
    truncated_case(McapWriteOptions {
        chunk_size: None,
        compression: None,
    });
    truncated_case(McapWriteOptions {
        chunk_size: Some(200),
        compression: None,
    });
}

/// The offsets of every top-level chunk record of an MCAP file, walked by length prefix.
fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == ::mcap::records::op::CHUNK {
            out.push(at);
        }
        at += 9 + len;
    }
    out
}

#[test]
fn a_damaged_chunk_is_said_where_it_is_whichever_thread_read_it() {
    // The index pass reads every other chunk on a helper thread: damage in one it reads
    // (the fourth, odd from 0) and in the next, which the pass reads itself, is reported
    // the same way, after the messages of the chunks before it.
    for compression in [None, Some(::mcap::Compression::Zstd)] {
        let mut seen = Vec::new();
        for damaged in [3usize, 4] {
            let tmp = tempfile::tempdir().unwrap();
            let path = tmp.path().join("damaged.mcap");
            let options = McapWriteOptions {
                chunk_size: Some(600),
                compression,
            };
            let mut w = McapWriter::create_with_options(&path, &meta(), options).unwrap();
            for i in 0..8u64 {
                write_tiny_frame(&mut w, i);
            }
            w.finish(None).unwrap();
            let mut bytes = fs::read(&path).unwrap();
            let chunks = chunk_offsets(&bytes);
            assert!(chunks.len() > 5, "{} chunks", chunks.len());
            let at = chunks[damaged];
            let end = at + 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            bytes[end - 1] ^= 0x5a; // the last byte of its records
            fs::write(&path, &bytes).unwrap();
            let events: Vec<_> = open_recording(&path).unwrap().collect();
            let Some(RecordingEvent::Truncated(why)) = events.last() else {
                panic!("no damage report: {events:?}")
            };
            assert!(
                why.contains("chunk CRC does not match") || why.contains("does not decompress"),
                "{why}"
            );
            let after: usize = why
                .split("after ")
                .nth(1)
                .and_then(|t| t.split(' ').next())
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no message count: {why}"));
            let complete = frames_of(&events).filter(|p| p.left.is_ok() && p.right.is_ok()).count();
            seen.push((after, complete));
        }
        let [(after3, frames3), (after4, frames4)] = seen[..] else {
            unreachable!()
        };
        assert!(0 < after3 && after3 < after4, "messages before the damage: {seen:?}");
        assert!(0 < frames3 && frames3 <= frames4, "complete frames: {seen:?}");
    }
}

/// The frames among a recording's events.
fn frames_of(events: &[RecordingEvent]) -> impl Iterator<Item = &RawPair> {
    events.iter().filter_map(|e| match e {
        RecordingEvent::Frame(p) => Some(p),
        _ => None,
    })
}

/// The offset of the first top-level record with `opcode` in an MCAP file.
fn record_offset(bytes: &[u8], opcode: u8) -> usize {
    let mut at = ::mcap::MAGIC.len();
    while bytes[at] != opcode {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
        at += 9 + len as usize;
    }
    at
}

/// A valid 5-frame recording, unchunked, with `tail` spliced in before its data end
/// (and everything after the splice dropped).
fn mcap_with_tail(dir: &Path, name: &str, tail: &[u8]) -> std::path::PathBuf {
    let path = dir.join(name);
    let options = McapWriteOptions {
        chunk_size: None,
        compression: None,
    };
    let mut w = McapWriter::create_with_options(&path, &meta(), options).unwrap();
    for i in 0..5u64 {
        write_tiny_frame(&mut w, i);
    }
    w.finish(None).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    bytes.truncate(record_offset(&bytes, 0x0F));
    bytes.extend_from_slice(tail);
    fs::write(&path, &bytes).unwrap();
    path
}

fn record_head(opcode: u8, len: u64) -> Vec<u8> {
    let mut v = vec![opcode];
    v.extend_from_slice(&len.to_le_bytes());
    v
}

#[test]
fn mcap_record_lengths_are_bounded_by_the_file_and_a_cap() {
    let tmp = tempfile::tempdir().unwrap();
    // A 20-byte file claiming a 2^40-byte header record: refused at once, no allocation.
    let tiny = tmp.path().join("tiny.mcap");
    let mut bytes = ::mcap::MAGIC.to_vec();
    bytes.extend(record_head(0x01, 1 << 40));
    bytes.extend_from_slice(b"abc");
    fs::write(&tiny, &bytes).unwrap();
    let e = open_recording(&tiny)
        .err()
        .expect("no frame at all is an error")
        .to_string();
    assert!(
        e.contains("tiny.mcap") && e.contains("claims 1099511627776 bytes"),
        "{e}"
    );
    assert!(!e.contains('\n'), "one line: {e}");

    // After five good frames: a message claiming nearly u64::MAX bytes; a chunk holding a
    // message record of 2^40 bytes (beyond the cap, though the chunk itself is small).
    let mut chunk_body = Vec::new();
    chunk_body.extend_from_slice(&0u64.to_le_bytes()); // start time
    chunk_body.extend_from_slice(&0u64.to_le_bytes()); // end time
    let inner = [record_head(0x05, 1 << 40), vec![0; 16]].concat();
    chunk_body.extend_from_slice(&(inner.len() as u64).to_le_bytes()); // uncompressed size
    chunk_body.extend_from_slice(&0u32.to_le_bytes()); // crc (none)
    chunk_body.extend_from_slice(&0u32.to_le_bytes()); // compression ""
    chunk_body.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    chunk_body.extend_from_slice(&inner);
    let huge_chunked = [record_head(0x06, chunk_body.len() as u64), chunk_body].concat();
    let near_max = [record_head(0x05, u64::MAX - 3), vec![1, 2, 3]].concat();
    for (name, tail, says) in [
        ("near-max.mcap", near_max, "claims"),
        ("chunked.mcap", huge_chunked, "claims 1099511627776 bytes"),
    ] {
        let path = mcap_with_tail(tmp.path(), name, &tail);
        let events: Vec<_> = open_recording(&path).unwrap().collect();
        let Some(RecordingEvent::Truncated(why)) = events.last() else {
            panic!("no truncation report: {events:?}")
        };
        assert!(why.contains(name) && why.to_lowercase().contains(says), "{why}");
        let good = events
            .iter()
            .filter(|e| matches!(e, RecordingEvent::Frame(p) if p.left.is_ok() && p.right.is_ok()))
            .count();
        assert_eq!(good, 5, "the frames before the damage are all read: {why}");
    }
}

#[test]
fn not_a_recording_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("x.mcap");
    fs::write(&p, b"hello").unwrap();
    let e = open_recording(&p).err().unwrap().to_string();
    assert!(e.contains("x.mcap") && e.contains("not an MCAP file"), "{e}");
    let q = tmp.path().join("x.txt");
    fs::write(&q, b"hello").unwrap();
    assert!(open_recording(&q).is_err());
}

fn raw_rgb(seed: u8) -> ros2::Image {
    ros2::Image {
        height: H,
        width: W,
        encoding: "rgb8".into(),
        step: W * 3,
        data: ros2::Bytes(tiny_image(seed).into_raw()),
        ..Default::default()
    }
}

#[test]
fn mcap_frames_come_in_stamp_order_whatever_the_log_order() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("scrambled.mcap");
    let mut w = McapWriter::create(&path, &meta()).unwrap();
    // All the right images first, newest first, then the left ones oldest first.
    for i in (0..4u8).rev() {
        w.write_raw_message(Side::Right, f64::from(i) * 0.04, &raw_rgb(100 + i))
            .unwrap();
    }
    for i in 0..4u8 {
        w.write_raw_message(Side::Left, f64::from(i) * 0.04 + 0.001, &raw_rgb(i))
            .unwrap();
    }
    w.finish(None).unwrap();
    let rec = open_recording(&path).unwrap();
    assert_eq!(rec.frame_count(), Some(4));
    let limits = rec.limits();
    let pairs = frames(rec);
    assert_eq!(pairs.len(), 4);
    for (i, p) in pairs.iter().enumerate() {
        assert_eq!(p.frame, i as u64);
        assert_eq!(decoded(p, &limits), (tiny_image(i as u8), tiny_image(100 + i as u8)));
    }
}

/// Writes `n` frames with all the left images first, then all the right ones (the worst
/// order for a reader that keeps what it reads past).
fn worst_order_mcap(path: &Path, n: u64) {
    let mut w = McapWriter::create(path, &meta()).unwrap();
    for side in Side::BOTH {
        for i in 0..n {
            w.write_raw_message(side, i as f64 * 0.04, &raw_rgb(i as u8)).unwrap();
        }
    }
    w.finish(None).unwrap();
}

/// Raw images in uncompressed chunks are read straight from the file into their buffers
/// (no cursor scans the chunks), with the pixels written; a file cut after it was opened
/// gives the frames past the cut an issue each, read the ordinary way, and no panic.
#[test]
fn raw_images_are_read_straight_from_the_file_and_a_file_cut_since_is_said() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("raw.mcap");
    let mut w = McapWriter::create(&path, &meta()).unwrap();
    for i in 0..6u8 {
        w.write_frame_rgb(
            u64::from(i),
            0.04 * f64::from(i),
            robot(u64::from(i)),
            &tiny_image(i),
            &tiny_image(20 + i),
        )
        .unwrap();
    }
    w.finish(None).unwrap();
    let pixels = |img: Result<EncodedImage, FrameIssue>| match img {
        Ok(EncodedImage::Rgb8 { pixels, .. }) => Ok(pixels),
        Ok(other) => panic!("not raw: {other:?}"),
        Err(e) => Err(e.0),
    };
    let frames_of = |path: &Path| {
        let Inner::Mcap(frames) = open_recording(path).unwrap().inner else {
            panic!("not mcap")
        };
        frames
    };
    let mut frames = frames_of(&path);
    let mut n = 0u8;
    for ev in frames.by_ref() {
        if let RecordingEvent::Frame(p) = ev {
            assert_eq!(pixels(p.left), Ok(tiny_image(n).into_raw()), "frame {n}");
            assert_eq!(pixels(p.right), Ok(tiny_image(20 + n).into_raw()), "frame {n}");
            n += 1;
        }
    }
    assert_eq!(n, 6);
    assert_eq!(frames.held().1, (0, 0), "no cursor was needed");

    let frames = frames_of(&path);
    let len = fs::metadata(&path).unwrap().len();
    fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let (mut good, mut said) = (0, 0);
    for ev in frames {
        if let RecordingEvent::Frame(p) = ev {
            match pixels(p.left) {
                Ok(_) => good += 1,
                Err(e) => {
                    assert!(e.contains("could not be read"), "{e}");
                    said += 1;
                }
            }
        }
    }
    assert!(good >= 1 && said >= 1 && good + said == 6, "{good} read, {said} said");
}

#[test]
fn mcap_reading_holds_no_image_ahead_and_never_rereads_whatever_the_order() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, worst) in [("in-order.mcap", false), ("worst-order.mcap", true)] {
        let path = tmp.path().join(name);
        if worst {
            worst_order_mcap(&path, 40);
        } else {
            let mut w = McapWriter::create(&path, &meta()).unwrap();
            for i in 0..40u64 {
                w.write_frame_rgb(i, i as f64 * 0.04, robot(i), &tiny_image(1), &tiny_image(2))
                    .unwrap();
            }
            w.finish(None).unwrap();
        }
        let Inner::Mcap(mut frames) = open_recording(&path).unwrap().inner else {
            panic!("not mcap")
        };
        let mut n = 0;
        while let Some(ev) = frames.next() {
            if let RecordingEvent::Frame(p) = ev {
                n += 1;
                assert!(p.left.is_ok() && p.right.is_ok(), "{name} frame {n}");
                let (held, (open, opened)) = frames.held();
                assert_eq!(held, 0, "{name} frame {n}: images held ahead");
                // One cursor follows the file in order; in the worst order one follows
                // the left run and one the right run: two seeks in all, whatever the length.
                let most = if worst { 2 } else { 1 };
                assert!(
                    open <= most && opened <= most,
                    "{name} frame {n}: {open} open, {opened} opened"
                );
            }
        }
        assert_eq!(n, 40, "{name}");
    }
}

#[test]
fn a_rotation_orthonormal_only_to_the_tolerance_is_orthonormalised_at_load_and_said() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 3);
    let json = tmp.path().join("recording.json");
    let mut m = RecordingMeta::from_json(&fs::read_to_string(&json).unwrap(), &json).unwrap();
    let exact = m.rig_from_robot.unwrap();
    let mut off = exact;
    off[(0, 1)] += -3e-4;
    off[(2, 2)] += 2e-4;
    m.rig_from_robot = Some(off);
    fs::write(&json, m.to_json()).unwrap();
    let rec = open_recording(tmp.path()).unwrap();
    let r = rec.meta().rig_from_robot.unwrap();
    assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
    assert!((r - exact).abs().max() < 5e-4, "the nearest rotation: {r}");
    let first = rec.into_iter().next();
    let Some(RecordingEvent::Note(note)) = first else {
        panic!("no note: {first:?}")
    };
    assert!(note.contains("orthonormalised") && note.contains("e-4"), "{note}");
    // An exact rotation is left bit for bit as it is, with nothing said.
    make_dir(&tmp.path().join("exact"), 3);
    let rec = open_recording(&tmp.path().join("exact")).unwrap();
    assert_eq!(rec.meta().rig_from_robot, Some(exact));
    assert!(matches!(rec.into_iter().next(), Some(RecordingEvent::Frame(_))));
}

#[test]
fn the_mcap_index_costs_a_small_constant_per_frame() {
    // What the index pass keeps per frame: two image locations and stamps, a robot
    // reading. At 25 Hz, ten hours (900,000 frames) cost this many bytes × 900,000.
    let per_frame = super::mcap::McapFrames::PLAN_BYTES_PER_FRAME;
    eprintln!("{per_frame} bytes per frame planned");
    assert!(per_frame <= 256, "{per_frame} bytes per frame");
}

#[test]
fn a_bag_over_two_files_holds_no_image_ahead_and_keeps_few_cursors() {
    // fixtures/ros2-bag-tf: 6 frames over two MCAP files, frame 3 straddling them.
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/ros2-bag-tf");
    let opts = RecordingOptions {
        tf_parent: Some("base_link".into()),
        tf_child: Some("tool0".into()),
        ..Default::default()
    };
    let rec = open_recording_with(&bag, &opts).unwrap();
    assert_eq!(rec.form(), RecordingForm::Bag);
    let Inner::Mcap(mut frames) = rec.inner else {
        panic!("not mcap")
    };
    let mut n = 0;
    while let Some(ev) = frames.next() {
        if let RecordingEvent::Frame(p) = ev {
            n += 1;
            assert!(p.left.is_ok() && p.right.is_ok(), "frame {n}");
            let (held, (open, opened)) = frames.held();
            assert_eq!(held, 0, "frame {n}: images held ahead");
            // One cursor per file followed in order, and the one that read the first
            // image's size at open: never more than the fetcher's three.
            assert!(open <= 3 && opened <= 3, "frame {n}: {open} open, {opened} opened");
        }
    }
    assert_eq!(n, 6);
}

/// `"rig_from_robot": "unknown"` (the spec's word for no known rotation): before, a
/// string there made recording.json unreadable. Both forms now read it as no rotation
/// and write it back as the word; any other word is refused naming the field.
#[test]
fn an_unknown_rotation_reads_and_writes_in_both_forms() {
    let tmp = tempfile::tempdir().unwrap();
    let mut m = meta();
    m.rig_from_robot = None;
    let text = m.to_json();
    assert!(text.contains("\"rig_from_robot\": \"unknown\""), "{text}");
    let back = RecordingMeta::from_json(&text, Path::new("recording.json")).unwrap();
    assert_eq!(back, m);
    assert_eq!(back.clone().orthonormalise(), 0.0);
    let bad = RecordingMeta::from_json(&text.replace("\"unknown\"", "\"unkown\""), Path::new("recording.json"));
    let e = bad.unwrap_err().to_string();
    assert!(
        e.contains("recording.json") && e.contains("rig_from_robot") && e.contains("\"unkown\""),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // Absent is still the identity.
    let absent = RecordingMeta::from_json(
        r#"{"format":"stereo-recording/1","image_width":8,"image_height":6}"#,
        Path::new("recording.json"),
    )
    .unwrap();
    assert_eq!(absent.rig_from_robot, Some(Matrix3::identity()));
    // The directory form, then the MCAP form.
    let dir = tmp.path().join("dir");
    let mut w = DirectoryWriter::create(&dir, &m).unwrap();
    for i in 0..2u64 {
        write_tiny_frame(&mut w, i);
    }
    w.finish(None).unwrap();
    assert_eq!(open_recording(&dir).unwrap().meta().rig_from_robot, None);
    let mcap = tmp.path().join("unknown.mcap");
    let mut w = McapWriter::create(&mcap, &m).unwrap();
    for i in 0..2u64 {
        write_tiny_frame(&mut w, i);
    }
    w.finish(None).unwrap();
    let rec = open_recording(&mcap).unwrap();
    assert_eq!(rec.meta().rig_from_robot, None);
    assert_eq!(frames(rec).len(), 2);
}

/// A stated matrix must still be a rotation (to 1e-3) where "unknown" is allowed too:
/// recording.json and the MCAP record refuse a reflection, naming the file.
#[test]
fn a_stated_matrix_that_is_not_a_rotation_is_refused_beside_unknown() {
    let reflection = r#"{"format":"stereo-recording/1","image_width":8,"image_height":6,"rig_from_robot":[[1,0,0],[0,1,0],[0,0,-1]]}"#;
    let e = RecordingMeta::from_json(reflection, Path::new("x/recording.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("x/recording.json") && e.contains("not a rotation"), "{e}");
}
