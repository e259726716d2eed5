//! Target `live` (feature `live`): the Zenoh payload decoders of `live::messages` —
//! `decode_robot` (PoseStamped, PointStamped), `decode_image` (CompressedImage on a
//! `…/compressed` key, Image otherwise), `decode_target`, `decode_increment`,
//! `decode_status` — and, for an image decoded, `codec::decode_image`.
//!
//! Input: `[kind][payload]`, kind (mod 7): 0 robot pose, 1 robot point, 2 compressed
//! image, 3 raw image, 4 target, 5 increment, 6 status.
//!
//! Bases: the messages as the library encodes them (`encode_robot`, `encode_target`,
//! `encode_increment`, `encode_status`, `encode_compressed_image` of a small PNG or JPEG,
//! `encode_raw_image` of 1×1 to 16×16 pixels), stamps from 0 to the i32 seconds' limits.
//! Mutations, on the message's CDR fields (written again by this target's own CDR writer,
//! 4-byte alignment from the body's start as the library's): numbers to NaN, ±inf,
//! 1e308, subnormals, u32/i32 limits; string and sequence length prefixes 0, huge,
//! u32::MAX, off by one; strings without their NUL, with NUL inside, invalid UTF-8, line
//! breaks, 64 KiB long; image width/height/step huge, zero, mismatched; encodings
//! changed; image data cut or grown; the encapsulation (CDR_BE, PL_CDR, XCDR2, random);
//! fields dropped; the payload cut anywhere or grown; the status's JSON with wrong types,
//! keys missing or unknown, numbers out of range, line breaks in strings, 10 000-deep
//! nesting, cut. Then sometimes byte havoc. 1 in 4 cases go through every decoder, not
//! only their kind's.
//!
//! Checks: every decoder returns `Ok` or an error of one line; a robot reading is finite;
//! a decoded image decodes to pixels within the limits or is a one-line issue.

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use stereoservo::codec::{Limits, decode_image as decode_pixels, encode_jpeg, encode_png};
use stereoservo::live::messages::{
    self, LEFT_KEY, RobotMsgType, RobotReading, Status, decode_increment, decode_robot, decode_status, decode_target,
};
use stereoservo::rig::Side;

use crate::Depth;
use crate::common::{Input, note, one_line, reach};
use crate::mutate::{F64S, Rng, havoc, interesting_f64, interesting_u32, odd_string};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// 1 in 4 cases is a message as the library encodes it, unchanged (no field mutation,
/// no havoc): its own decoder reads it back (the round trip `live::messages` tests), p ≥
/// 1/4. Of those, the image kinds (2 of the 7, drawn uniformly) hold a valid PNG, JPEG
/// or rgb8 image of at most 16×16, which decodes to pixels: 1/4 · 2/7 = 0.071.
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "decoded by its decoder",
        p_min: 0.25,
    },
    Depth {
        name: "image decoded to pixels",
        p_min: 0.07,
    },
];

const RAW_KEY: &str = "stereo/left/image_raw";

/// A CDR field, as this target writes it (a length that may lie).
#[derive(Clone, Debug)]
enum F {
    U8(u8),
    U32(u32),
    I32(i32),
    F64(f64),
    Str(Vec<u8>, Option<u32>),
    Seq(Vec<u8>, Option<u32>),
}

struct W(Vec<u8>);

impl W {
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn field(&mut self, f: &F) {
        match f {
            F::U8(v) => self.0.push(*v),
            F::U32(v) => {
                self.align(4);
                self.0.extend_from_slice(&v.to_le_bytes());
            }
            F::I32(v) => {
                self.align(4);
                self.0.extend_from_slice(&v.to_le_bytes());
            }
            F::F64(v) => {
                self.align(8);
                self.0.extend_from_slice(&v.to_le_bytes());
            }
            F::Str(s, len) => {
                self.align(4);
                self.0
                    .extend_from_slice(&len.unwrap_or(s.len() as u32 + 1).to_le_bytes());
                self.0.extend_from_slice(s);
                self.0.push(0);
            }
            F::Seq(s, len) => {
                self.align(4);
                self.0.extend_from_slice(&len.unwrap_or(s.len() as u32).to_le_bytes());
                self.0.extend_from_slice(s);
            }
        }
    }
}

fn encode_fields(encap: [u8; 4], fields: &[F]) -> Vec<u8> {
    let mut w = W(encap.to_vec());
    for f in fields {
        w.field(f);
    }
    w.0
}

fn header(sec: i32, nanosec: u32, frame: &str) -> Vec<F> {
    vec![F::I32(sec), F::U32(nanosec), F::Str(frame.as_bytes().to_vec(), None)]
}

fn small_image(rng: &mut Rng) -> RgbImage {
    let (w, h) = (rng.range(1, 16) as u32, rng.range(1, 16) as u32);
    RgbImage::from_fn(w, h, |x, y| Rgb([(x * 16) as u8, (y * 16) as u8, rng.byte()]))
}

fn stamp(rng: &mut Rng) -> (i32, u32) {
    let sec = match rng.below(4) {
        0 => 0,
        1 => i32::MAX,
        2 => i32::MIN,
        _ => rng.range(0, 2_000_000_000) as i32,
    };
    (sec, rng.below(1_000_000_000) as u32)
}

fn status_json(rng: &mut Rng) -> String {
    let s = Status {
        frame: (!rng.one_in(4)).then(|| rng.below(100_000) as u64),
        stamp_ns: rng.next_u64() as i64 >> 2,
        mode: rng.pick(&["ibvs", "pbvs", "hold"]).to_string(),
        calibration_valid: rng.one_in(2),
        arrived: rng.one_in(2),
        moving: rng.one_in(2),
        reason: rng.one_in(2).then(|| "no frame for 200 ms".to_string()),
    };
    serde_json::to_string(&s).expect("a status serialises")
}

fn mutate_status_json(rng: &mut Rng, json: &str) -> String {
    // A text changed by an earlier mutation may not be a JSON object any more: cut it then.
    let mut v = match serde_json::from_str::<serde_json::Value>(json) {
        Ok(v) if v.is_object() => v,
        _ => return json[..json.floor_char_boundary(rng.below(json.len() + 1))].to_string(),
    };
    let keys = [
        "frame",
        "stamp_ns",
        "mode",
        "calibration_valid",
        "arrived",
        "moving",
        "reason",
    ];
    let key = *rng.pick(&keys);
    match rng.below(8) {
        0 => {
            if let Some(o) = v.as_object_mut() {
                o.remove(key);
            }
        }
        1 => v["extra"] = serde_json::json!(1),
        2 => {
            v[key] = rng
                .pick(&[
                    serde_json::json!(null),
                    serde_json::json!("text"),
                    serde_json::json!(-1),
                    serde_json::json!(1.5),
                    serde_json::json!(u64::MAX),
                    serde_json::json!(i64::MIN),
                    serde_json::json!([]),
                    serde_json::json!({}),
                ])
                .clone()
        }
        3 => v[key] = serde_json::json!(odd_string(rng)),
        4 => return format!("{}{}", "[".repeat(10_000), "]".repeat(rng.range(0, 10_000))),
        5 => return json[..json.floor_char_boundary(rng.below(json.len() + 1))].to_string(),
        6 => return json.replacen("\"stamp_ns\":", "\"stamp_ns\":1e999,\"x\":", 1),
        _ => return format!("{json}{}", rng.pick(&[" trailing", "}", "\n{}"])),
    }
    v.to_string()
}

/// The fields of a message of `kind` (valid values), and the library's own encoding.
fn base(rng: &mut Rng, kind: u8) -> (Vec<F>, Vec<u8>) {
    let (sec, nanosec) = stamp(rng);
    let stamp_ns = i64::from(sec) * 1_000_000_000 + i64::from(nanosec);
    let p = Vector3::new(
        (rng.unit() - 0.5) * 2000.0,
        (rng.unit() - 0.5) * 2000.0,
        rng.unit() * 1500.0,
    );
    let m = p / 1000.0;
    let mut fields = header(sec, nanosec, if kind >= 4 || kind <= 1 { "robot_base" } else { "left" });
    let bytes = match kind {
        0 | 1 => {
            let kind = if kind == 0 {
                RobotMsgType::Pose
            } else {
                RobotMsgType::Point
            };
            fields.extend([F::F64(m.x), F::F64(m.y), F::F64(m.z)]);
            if kind == RobotMsgType::Pose {
                fields.extend([F::F64(0.0), F::F64(0.0), F::F64(0.0), F::F64(1.0)]);
            }
            let reading = RobotReading {
                stamp_ns,
                position_robot_mm: p,
            };
            messages::encode_robot(kind, &reading).expect("encodes")
        }
        2 => {
            let img = small_image(rng);
            let (format, data) = if rng.one_in(2) {
                ("png", encode_png(&img).expect("png"))
            } else {
                ("jpeg", encode_jpeg(&img, rng.range(1, 100) as u8).expect("jpeg"))
            };
            fields.extend([F::Str(format.as_bytes().to_vec(), None), F::Seq(data.clone(), None)]);
            messages::encode_compressed_image(stamp_ns, "left", format, &data).expect("encodes")
        }
        3 => {
            let img = small_image(rng);
            fields.extend([
                F::U32(img.height()),
                F::U32(img.width()),
                F::Str(b"rgb8".to_vec(), None),
                F::U8(0),
                F::U32(img.width() * 3),
                F::Seq(img.as_raw().clone(), None),
            ]);
            messages::encode_raw_image(stamp_ns, "left", &img).expect("encodes")
        }
        4 => {
            fields.extend([F::F64(m.x), F::F64(m.y), F::F64(m.z)]);
            messages::encode_target(stamp_ns, &p).expect("encodes")
        }
        5 => {
            fields.extend([F::F64(m.x), F::F64(m.y), F::F64(m.z)]);
            messages::encode_increment(stamp_ns, &p).expect("encodes")
        }
        _ => {
            let json = status_json(rng);
            fields = vec![F::Str(json.clone().into_bytes(), None)];
            let status: Status = serde_json::from_str(&json).expect("our own JSON");
            messages::encode_status(&status).expect("encodes")
        }
    };
    (fields, bytes)
}

fn lying_len(rng: &mut Rng, actual: usize) -> Option<u32> {
    let a = actual as u32;
    Some(match rng.below(4) {
        0 => a.wrapping_add(1),
        1 => a.wrapping_sub(1),
        2 => 0,
        _ => interesting_u32(rng),
    })
}

fn mutate_field(rng: &mut Rng, f: &mut F) {
    match f {
        F::U8(v) => *v = rng.byte(),
        F::U32(v) => *v = interesting_u32(rng),
        F::I32(v) => *v = *rng.pick(&[0, -1, 1, i32::MAX, i32::MIN, i32::MIN + 1]),
        F::F64(v) => {
            *v = if rng.one_in(2) {
                *rng.pick(F64S)
            } else {
                interesting_f64(rng)
            }
        }
        F::Str(s, len) => match rng.below(6) {
            0 => *len = lying_len(rng, s.len() + 1),
            1 => *s = odd_string(rng).into_bytes(),
            2 => *s = vec![0xff, 0xfe, b'a'],
            3 => {
                *s = rng
                    .pick(&["bgr8", "mono8", "rgb16", "rgba8", "", "png\n", "jpeg\r\nx", "tiff"])
                    .as_bytes()
                    .to_vec()
            }
            4 => s.push(0),
            _ => *s = vec![b'x'; 65536],
        },
        F::Seq(d, len) => match rng.below(4) {
            0 => *len = lying_len(rng, d.len()),
            1 => d.truncate(rng.below(d.len() + 1)),
            2 => havoc(rng, d, 4),
            _ => {
                let n = rng.range(1, 64);
                d.extend(rng.bytes(n));
            }
        },
    }
}

pub fn generate(rng: &mut Rng) -> Input {
    let kind = rng.below(7) as u8;
    let (mut fields, lib) = base(rng, kind);
    let mut out = vec![kind];
    if rng.one_in(4) {
        // The control share: the library's own bytes.
        out.extend_from_slice(&lib);
        return Input::Bytes(out);
    }
    let mut encap = [0u8, 1, 0, 0];
    for _ in 0..rng.range(1, 3) {
        match rng.below(10) {
            0..=5 if !fields.is_empty() => {
                let i = rng.below(fields.len());
                if let (6, F::Str(s, _)) = (kind, &mut fields[i])
                    && rng.one_in(2)
                {
                    let json = String::from_utf8_lossy(s).into_owned();
                    *s = mutate_status_json(rng, &json).into_bytes();
                } else {
                    mutate_field(rng, &mut fields[i]);
                }
            }
            6 => {
                encap = *rng.pick(&[
                    [0u8, 0, 0, 0],
                    [0, 2, 0, 0],
                    [0, 3, 0, 0],
                    [0, 7, 0, 0],
                    [1, 1, 0, 0],
                    [0, 1, 0, 3],
                ]);
                if rng.one_in(4) {
                    encap = [rng.byte(), rng.byte(), rng.byte(), rng.byte()];
                }
            }
            7 if !fields.is_empty() => {
                fields.remove(rng.below(fields.len()));
            }
            8 => {
                let i = rng.below(fields.len() + 1);
                fields.insert(i, F::U32(rng.next_u64() as u32));
            }
            _ => {}
        }
    }
    let mut payload = encode_fields(encap, &fields);
    match rng.below(6) {
        0 => payload.truncate(rng.below(payload.len() + 1)),
        1 => {
            let n = rng.range(1, 16);
            payload.extend(rng.bytes(n));
        }
        2 => havoc(rng, &mut payload, 3),
        _ => {}
    }
    out.extend_from_slice(&payload);
    Input::Bytes(out)
}

fn pixels(img: &stereoservo::codec::EncodedImage) -> Result<bool, String> {
    let limits = Limits::default();
    match decode_pixels(img, &limits) {
        Ok(rgb) => {
            if rgb.width() > limits.max_width || rgb.height() > limits.max_height {
                return Err(format!("decoded {}×{} over the limits", rgb.width(), rgb.height()));
            }
            note("image decoded", 1);
            Ok(true)
        }
        Err(issue) => one_line("pixel decode issue", &issue.0).map(|()| false),
    }
}

/// Runs the decoder of `kind` on `payload`: `Ok(true)` when it decoded it. `own`: the
/// payload is of that kind (its depth counts).
fn decode(kind: u8, payload: &[u8], own: bool) -> Result<bool, String> {
    let err = |what: &str, e: String| one_line(what, &e).map(|()| false);
    match kind {
        0 | 1 => {
            let k = if kind == 0 {
                RobotMsgType::Pose
            } else {
                RobotMsgType::Point
            };
            match decode_robot(k, payload) {
                Ok(r) if r.position_robot_mm.iter().all(|v| v.is_finite()) => Ok(true),
                Ok(r) => Err(format!("a robot reading not finite: {r:?}")),
                Err(e) => err("decode_robot error", e),
            }
        }
        2 | 3 => {
            let key = if kind == 2 { LEFT_KEY } else { RAW_KEY };
            match messages::decode_image(Side::Left, key, payload) {
                Ok((_, img)) => {
                    if pixels(&img)? && own {
                        reach(2);
                    }
                    Ok(true)
                }
                Err(issue) => err("decode_image issue", issue.0),
            }
        }
        4 => match decode_target(payload) {
            Ok((_, t)) => {
                if !t.iter().all(|v| v.is_finite()) {
                    note("non-finite target decoded", 1);
                }
                Ok(true)
            }
            Err(e) => err("decode_target error", e),
        },
        5 => match decode_increment(payload) {
            Ok((_, u)) => {
                if !u.iter().all(|v| v.is_finite()) {
                    note("non-finite increment decoded", 1);
                }
                Ok(true)
            }
            Err(e) => err("decode_increment error", e),
        },
        _ => match decode_status(payload) {
            Ok(_) => Ok(true),
            Err(e) => err("decode_status error", e),
        },
    }
}

pub fn execute(input: &Input) -> Result<(), String> {
    let bytes = input.bytes();
    let Some((&k, payload)) = bytes.split_first() else {
        return Ok(());
    };
    let kind = k % 7;
    if decode(kind, payload, true)? {
        note("payload decoded", 1);
        reach(1);
    }
    if input.digest().is_multiple_of(4) {
        for other in (0..7).filter(|&o| o != kind) {
            decode(other, payload, false)?;
        }
    }
    Ok(())
}
