//! Tests of both recording forms.

use std::fs;
use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Vector3;

use super::*;

pub(super) const W: u32 = 8;
pub(super) const H: u32 = 6;

pub(super) fn tiny_image(seed: u8) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| {
        Rgb([seed, (x * 20) as u8, (y * 30) as u8 ^ seed])
    })
}

pub(super) fn tiny_png(seed: u8) -> Vec<u8> {
    encode_png(&tiny_image(seed)).unwrap()
}

pub(super) fn robot(i: u64) -> Option<Vector3<f64>> {
    (i != 2).then(|| Vector3::new(812.5 + i as f64, -40.0, 655.0 - 0.1 * i as f64))
}

pub(super) fn meta() -> RecordingMeta {
    let mut m = RecordingMeta::new(W, H);
    m.rig_from_robot = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
    m
}

/// A directory recording of `n` frames at 25 Hz; frame 2 has no robot reading.
pub(super) fn make_dir(dir: &Path, n: u64) {
    let mut w = DirectoryWriter::create(dir, &meta()).unwrap();
    for i in 0..n {
        w.write_frame(
            i,
            i as f64 * 0.04,
            robot(i),
            &tiny_png(i as u8 * 2),
            "png",
            &tiny_png(i as u8 * 2 + 1),
            "png",
        )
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
fn missing_file_is_that_frames_issue() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 4);
    fs::remove_file(tmp.path().join("left/000001.png")).unwrap();
    let pairs = frames(open_recording(tmp.path()).unwrap());
    assert_eq!(pairs.len(), 4);
    assert_eq!(
        issue(&pairs[1].left),
        "left image left/000001.png: missing file"
    );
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
fn empty_robot_cells_are_none_and_bad_numbers_are_errors() {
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

    write_csv(
        tmp.path(),
        &[
            "0,0.0,left/000000.png,right/000000.png,1,2,3",
            "1,0.04,left/000001.png,right/000001.png,1,x2,3",
        ],
    );
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(
        e.ends_with("frames.csv line 3: robot_y_mm \"x2\" is not a number"),
        "{e}"
    );

    write_csv(
        tmp.path(),
        &[
            "6,0.0,left/000000.png,right/000000.png,1,2,3",
            "5,0.04,left/000001.png,right/000001.png,1,2,3",
        ],
    );
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(
        e.ends_with("frames.csv line 3: frame number 5 is not after 6"),
        "{e}"
    );

    fs::write(tmp.path().join("frames.csv"), "frame,t,left,right\n").unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(e.contains("frames.csv line 1: header is"), "{e}");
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
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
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
    assert!(
        decode_image(&small, &lim)
            .unwrap_err()
            .0
            .contains("recording says")
    );
}

#[test]
fn bad_recording_json_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    make_dir(tmp.path(), 1);
    let json = tmp.path().join("recording.json");
    let text = fs::read_to_string(&json).unwrap();
    fs::write(
        &json,
        text.replace("stereo-recording/1", "stereo-recording/9"),
    )
    .unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(e.contains(&json.display().to_string()), "{e}");
    assert!(e.contains("expected \"stereo-recording/1\""), "{e}");
    fs::remove_file(&json).unwrap();
    let e = open_recording(tmp.path()).err().unwrap().to_string();
    assert!(
        e.starts_with(&format!("cannot read {}", json.display())),
        "{e}"
    );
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
