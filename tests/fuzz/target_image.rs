//! Target `image`: PNG and JPEG files, decoded by `recording::decode_image` (what the
//! pipeline's decode stage calls) and, sometimes, as the frame of a directory recording.
//!
//! Bases: small images (1×1 to 64×64) encoded as PNG (RGB8 by the crate's encoder; grey,
//! grey+alpha, RGBA, 16-bit by the `image` encoder; any header — palette, low bit
//! depths, interlaced, bad filter bytes — built by hand with stored deflate blocks) and
//! as JPEG (colour at quality 1–100, grey).
//!
//! PNG mutations: IHDR width/height huge or zero, bit depth, colour type, compression,
//! filter and interlace methods, CRC fixed or not; chunk length fields lying; chunks
//! duplicated, removed, swapped, IEND moved; IDAT split, cut, bit-flipped, replaced by too
//! little or too much data; PLTE, tRNS, acTL/fcTL (huge frames), gAMA, iCCP, unknown
//! critical and ancillary chunks inserted. JPEG mutations: SOF height/width/precision/
//! component count/sampling factors/table ids, SOF type (progressive, lossless,
//! arithmetic), segment lengths lying, Huffman counts overflowing, quantisation tables
//! with bad ids or precision, restart intervals, SOS component lists, scan bits flipped,
//! cut, restart markers inserted, EOI removed. Plus byte-level havoc.
//!
//! Checks: a decoded image is within the limits (and of the expected size when one is
//! expected); anything else is a one-line issue; raw RGB pixels of any claimed size too.

use std::io::Cursor;

use image::{ExtendedColorType, ImageEncoder, Rgb, RgbImage};
use stereoservo::codec::{CompressedFormat, EncodedImage, Limits, decode_image, encode_jpeg, encode_png};

use crate::Depth;
use crate::common::{Input, note, one_line, reach, read_through, run_pipeline_on, work_dir};
use crate::mutate::{Rng, U16S, crc32, havoc, interesting_u32, zlib_stored};

/// How far a case gets, and the least share of cases that get there (`Depth::p_min`).
///
/// - sniffed as PNG or JPEG: the structure mutations rewrite the signature (PNG) or SOI
///   and a segment marker (JPEG) as they were, so only byte havoc (1 in 4) can lose it:
///   p ≥ 3/4.
/// - decoded: a base other than the hand-built PNG (5 of 6; its random filter bytes and
///   palette may not decode), changed by k = 1..3 mutations (uniform) that keep it a valid
///   file: for a PNG, IDAT split (1 of 11 kinds) or a tEXt chunk inserted (1/11 · 1/7),
///   q = 0.1039; for a JPEG, an APP1 segment inserted (1 of 11), q = 0.0909; so E[q^k] ≥
///   (0.0909 + 0.0083 + 0.0008) / 3 = 0.0333; no byte havoc (3/4): 5/6 · 0.0333 · 3/4 =
///   0.0208, taken as 0.02 (decoded under the default limits: bases are at most 64×64).
pub const DEPTHS: &[Depth] = &[
    Depth {
        name: "sniffed as PNG or JPEG",
        p_min: 0.75,
    },
    Depth {
        name: "decoded",
        p_min: 0.02,
    },
];

const PNG_SIG: &[u8] = &[0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

fn picture(rng: &mut Rng) -> RgbImage {
    let (w, h) = match rng.below(6) {
        0 => (1, 1),
        1 => (rng.range(1, 3) as u32, rng.range(1, 64) as u32),
        _ => (rng.range(1, 64) as u32, rng.range(1, 64) as u32),
    };
    let (cx, cy, r) = (rng.unit() * f64::from(w), rng.unit() * f64::from(h), rng.unit() * 20.0);
    let noise = rng.one_in(3);
    let mut img = RgbImage::new(w, h);
    for (x, y, p) in img.enumerate_pixels_mut() {
        *p = if noise {
            Rgb([rng.byte(), rng.byte(), rng.byte()])
        } else if (f64::from(x) - cx).hypot(f64::from(y) - cy) <= r {
            Rgb([230, 200, 30])
        } else {
            Rgb([(x * 4) as u8, (y * 4) as u8, 110])
        };
    }
    img
}

/// A PNG by hand: any header, scanlines of random filter bytes and pixels, stored deflate.
fn png_by_hand(rng: &mut Rng, w: u32, h: u32) -> Vec<u8> {
    let (depth, colour) = *rng.pick(&[
        (8u8, 2u8),
        (8, 0),
        (1, 0),
        (2, 0),
        (4, 0),
        (16, 0),
        (8, 3),
        (1, 3),
        (4, 3),
        (8, 4),
        (8, 6),
        (16, 2),
        (16, 6),
    ]);
    let interlace = u8::from(rng.one_in(3));
    let channels = match colour {
        0 | 3 => 1,
        4 => 2,
        2 => 3,
        _ => 4,
    };
    let row_bytes = (w as usize * channels * depth as usize).div_ceil(8);
    let mut raw = Vec::new();
    // Enough for the non-interlaced layout; an interlaced image gets about as much.
    for _ in 0..h {
        raw.push(if rng.one_in(10) { rng.byte() } else { rng.below(5) as u8 });
        raw.extend_from_slice(&rng.bytes(row_bytes));
    }
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, colour, 0, 0, interlace]);
    let mut out = PNG_SIG.to_vec();
    push_chunk(&mut out, b"IHDR", &ihdr);
    if colour == 3 {
        let n = *rng.pick(&[1usize, 2, 16, 256]);
        push_chunk(&mut out, b"PLTE", &rng.bytes(n * 3));
    }
    push_chunk(&mut out, b"IDAT", &zlib_stored(&raw));
    push_chunk(&mut out, b"IEND", &[]);
    out
}

fn push_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    out.extend_from_slice(&crc32(&[kind, data]).to_be_bytes());
}

fn encode_other(img: &RgbImage, colour: ExtendedColorType, jpeg: bool) -> Vec<u8> {
    let (w, h) = img.dimensions();
    let px = img.as_raw();
    let data: Vec<u8> = match colour {
        ExtendedColorType::L8 => px.chunks(3).map(|p| p[1]).collect(),
        ExtendedColorType::La8 => px.chunks(3).flat_map(|p| [p[1], p[0]]).collect(),
        ExtendedColorType::Rgba8 => px.chunks(3).flat_map(|p| [p[0], p[1], p[2], p[0] ^ 0x55]).collect(),
        ExtendedColorType::Rgb16 => px.iter().flat_map(|&v| [v, v ^ 0x0f]).collect(),
        _ => px.chunks(3).flat_map(|p| [p[1], p[2]]).collect(),
    };
    let mut out = Vec::new();
    if jpeg {
        let _ = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80).write_image(&data, w, h, colour);
    } else {
        let _ = image::codecs::png::PngEncoder::new(Cursor::new(&mut out)).write_image(&data, w, h, colour);
    }
    out
}

fn base(rng: &mut Rng) -> Vec<u8> {
    let img = picture(rng);
    match rng.below(6) {
        0 => encode_png(&img).expect("png"),
        1 => {
            let c = *rng.pick(&[
                ExtendedColorType::L8,
                ExtendedColorType::La8,
                ExtendedColorType::Rgba8,
                ExtendedColorType::Rgb16,
                ExtendedColorType::L16,
            ]);
            encode_other(&img, c, false)
        }
        2 => png_by_hand(rng, img.width(), img.height()),
        3 => encode_other(&img, ExtendedColorType::L8, true),
        _ => encode_jpeg(&img, rng.range(1, 100) as u8).expect("jpeg"),
    }
}

// ---- PNG ------------------------------------------------------------------------

struct Chunk {
    kind: [u8; 4],
    data: Vec<u8>,
    len: Option<u32>,
    crc: Option<u32>,
}

fn png_chunks(b: &[u8]) -> Option<(Vec<Chunk>, Vec<u8>)> {
    if !b.starts_with(PNG_SIG) {
        return None;
    }
    let mut pos = 8;
    let mut v = Vec::new();
    while pos + 12 <= b.len() {
        let len = u32::from_be_bytes(b[pos..pos + 4].try_into().ok()?) as usize;
        let end = pos.checked_add(12 + len).filter(|&e| e <= b.len())?;
        v.push(Chunk {
            kind: b[pos + 4..pos + 8].try_into().ok()?,
            data: b[pos + 8..pos + 8 + len].to_vec(),
            len: None,
            crc: None,
        });
        pos = end;
    }
    Some((v, b[pos..].to_vec()))
}

fn png_bytes(chunks: &[Chunk], tail: &[u8]) -> Vec<u8> {
    let mut out = PNG_SIG.to_vec();
    for c in chunks {
        out.extend_from_slice(&c.len.unwrap_or(c.data.len() as u32).to_be_bytes());
        out.extend_from_slice(&c.kind);
        out.extend_from_slice(&c.data);
        let crc = c.crc.unwrap_or_else(|| crc32(&[&c.kind, &c.data]));
        out.extend_from_slice(&crc.to_be_bytes());
    }
    out.extend_from_slice(tail);
    out
}

fn mutate_png(rng: &mut Rng, chunks: &mut Vec<Chunk>) {
    let n = chunks.len();
    if n == 0 {
        return;
    }
    let idat = chunks.iter().position(|c| &c.kind == b"IDAT");
    match rng.below(11) {
        0 | 1 => {
            if let Some(c) = chunks.iter_mut().find(|c| &c.kind == b"IHDR" && c.data.len() >= 13) {
                match rng.below(3) {
                    0 => c.data[0..4].copy_from_slice(&interesting_u32(rng).to_be_bytes()),
                    1 => c.data[4..8].copy_from_slice(&interesting_u32(rng).to_be_bytes()),
                    _ => {
                        let i = rng.range(8, 12);
                        c.data[i] = *rng.pick(&[0u8, 1, 2, 3, 4, 5, 6, 7, 8, 16, 255]);
                    }
                }
                if rng.one_in(6) {
                    c.crc = Some(rng.next_u64() as u32);
                }
            }
        }
        2 => {
            let c = &mut chunks[rng.below(n)];
            let actual = c.data.len() as u32;
            c.len = Some(match rng.below(3) {
                0 => actual.wrapping_add(1),
                1 => actual.wrapping_sub(1),
                _ => interesting_u32(rng),
            });
        }
        3 => {
            let c = &chunks[rng.below(n)];
            let dup = Chunk {
                kind: c.kind,
                data: c.data.clone(),
                len: None,
                crc: None,
            };
            chunks.insert(rng.below(n + 1), dup);
        }
        4 => {
            chunks.remove(rng.below(n));
        }
        5 => chunks.swap(rng.below(n), rng.below(n)),
        6 => {
            if let Some(i) = idat {
                let data = std::mem::take(&mut chunks[i].data);
                chunks.remove(i);
                let parts = rng.range(2, 8);
                let step = data.len().div_ceil(parts).max(1);
                for (k, part) in data.chunks(step).enumerate() {
                    chunks.insert(
                        i + k,
                        Chunk {
                            kind: *b"IDAT",
                            data: part.to_vec(),
                            len: None,
                            crc: None,
                        },
                    );
                }
            }
        }
        7 => {
            if let Some(i) = idat {
                let d = &mut chunks[i].data;
                match rng.below(3) {
                    0 => d.truncate(rng.below(d.len() + 1)),
                    1 => havoc(rng, d, 3),
                    _ => {
                        let n = *rng.pick(&[0usize, 1, 7, 1000, 200_000]);
                        *d = zlib_stored(&rng.bytes(n))
                    }
                }
            }
        }
        8 => {
            let w = interesting_u32(rng);
            let h = interesting_u32(rng);
            let mut fctl = vec![0, 0, 0, 0];
            fctl.extend_from_slice(&w.to_be_bytes());
            fctl.extend_from_slice(&h.to_be_bytes());
            fctl.extend_from_slice(&[0; 8]);
            fctl.extend_from_slice(&[0, 1, 0, 1, 0, 0]);
            let actl = [0, 0, 0, 1, 0, 0, 0, 0];
            let at = rng.range(1.min(n), n);
            chunks.insert(
                at,
                Chunk {
                    kind: *b"fcTL",
                    data: fctl,
                    len: None,
                    crc: None,
                },
            );
            chunks.insert(
                at,
                Chunk {
                    kind: *b"acTL",
                    data: actl.to_vec(),
                    len: None,
                    crc: None,
                },
            );
        }
        9 => {
            let (kind, data): (&[u8; 4], Vec<u8>) = match rng.below(7) {
                0 => {
                    let n = *rng.pick(&[0usize, 3, 768, 771]);
                    (b"PLTE", rng.bytes(n))
                }
                1 => {
                    let n = *rng.pick(&[0usize, 1, 2, 6, 300]);
                    (b"tRNS", rng.bytes(n))
                }
                2 => (b"gAMA", vec![0, 0, 0, 0]),
                3 => (b"iCCP", [b"x\0\0".as_slice(), &rng.bytes(40)].concat()),
                4 => (b"ABCD", rng.bytes(8)),
                5 => (b"sBIT", vec![0, 9, 17]),
                _ => (b"tEXt", [b"k\0".as_slice(), &vec![b'x'; 100_000]].concat()),
            };
            let at = rng.range(1.min(n), n);
            chunks.insert(
                at,
                Chunk {
                    kind: *kind,
                    data,
                    len: None,
                    crc: None,
                },
            );
        }
        _ => {
            let c = &mut chunks[rng.below(n)];
            c.crc = Some(rng.next_u64() as u32);
        }
    }
}

// ---- JPEG -----------------------------------------------------------------------

struct Segment {
    marker: u8,
    data: Vec<u8>,
    len: Option<u16>,
}

/// The segments up to and including SOS, and the entropy-coded rest (EOI included).
fn jpeg_segments(b: &[u8]) -> Option<(Vec<Segment>, Vec<u8>)> {
    if !b.starts_with(&[0xff, 0xd8]) {
        return None;
    }
    let mut pos = 2;
    let mut v = Vec::new();
    while pos + 4 <= b.len() {
        if b[pos] != 0xff {
            return None;
        }
        let marker = b[pos + 1];
        let len = u16::from_be_bytes([b[pos + 2], b[pos + 3]]) as usize;
        let end = pos + 2 + len;
        if len < 2 || end > b.len() {
            return None;
        }
        v.push(Segment {
            marker,
            data: b[pos + 4..end].to_vec(),
            len: None,
        });
        pos = end;
        if marker == 0xda {
            return Some((v, b[pos..].to_vec()));
        }
    }
    None
}

fn jpeg_bytes(segs: &[Segment], scan: &[u8]) -> Vec<u8> {
    let mut out = vec![0xff, 0xd8];
    for s in segs {
        out.extend_from_slice(&[0xff, s.marker]);
        out.extend_from_slice(&s.len.unwrap_or(s.data.len() as u16 + 2).to_be_bytes());
        out.extend_from_slice(&s.data);
    }
    out.extend_from_slice(scan);
    out
}

fn is_sof(m: u8) -> bool {
    (0xc0..=0xcf).contains(&m) && !matches!(m, 0xc4 | 0xc8 | 0xcc)
}

fn mutate_jpeg(rng: &mut Rng, segs: &mut Vec<Segment>, scan: &mut Vec<u8>) {
    let n = segs.len();
    let sof = segs.iter().position(|s| is_sof(s.marker));
    match rng.below(11) {
        0..=2 => {
            if let Some(i) = sof {
                let d = &mut segs[i].data;
                if d.len() < 6 {
                    return;
                }
                match rng.below(6) {
                    0 => d[1..3].copy_from_slice(&rng.pick(U16S).to_be_bytes()),
                    1 => d[3..5].copy_from_slice(&rng.pick(U16S).to_be_bytes()),
                    2 => d[0] = *rng.pick(&[0u8, 1, 8, 12, 16, 255]),
                    3 => d[5] = *rng.pick(&[0u8, 1, 2, 3, 4, 5, 255]),
                    4 if d.len() >= 9 => {
                        let c = 6 + 3 * rng.below((d.len() - 6) / 3);
                        d[c + 1] = *rng.pick(&[0x00u8, 0x11, 0x12, 0x21, 0x22, 0x41, 0x44, 0x0f, 0xf0, 0xff]);
                    }
                    _ if d.len() >= 9 => {
                        let c = 6 + 3 * rng.below((d.len() - 6) / 3);
                        d[c + 2] = rng.byte() % 8;
                    }
                    _ => {}
                }
            }
        }
        3 => {
            if let Some(i) = sof {
                segs[i].marker = *rng.pick(&[0xc1u8, 0xc2, 0xc3, 0xc5, 0xc7, 0xc9, 0xca, 0xcb, 0xcd, 0xcf]);
            }
        }
        4 if n > 0 => {
            let s = &mut segs[rng.below(n)];
            let actual = s.data.len() as u16 + 2;
            s.len = Some(*rng.pick(&[0u16, 1, 2, actual.wrapping_add(1), actual.wrapping_sub(1), 0xffff]));
        }
        5 => {
            if let Some(s) = segs.iter_mut().find(|s| s.marker == 0xc4 && s.data.len() >= 17) {
                for k in 1..17 {
                    if rng.one_in(3) {
                        s.data[k] = *rng.pick(&[0u8, 1, 16, 255]);
                    }
                }
            } else if let Some(s) = segs.iter_mut().find(|s| s.marker == 0xdb && !s.data.is_empty()) {
                s.data[0] = *rng.pick(&[0x10u8, 0x04, 0x0f, 0xf0, 0x13]);
            }
        }
        6 => {
            let interval = *rng.pick(&[0u16, 1, 2, 0xffff]);
            let at = rng.below(n);
            segs.insert(
                at,
                Segment {
                    marker: 0xdd,
                    data: interval.to_be_bytes().to_vec(),
                    len: None,
                },
            );
        }
        7 if n > 0 => {
            let i = rng.below(n);
            match rng.below(3) {
                0 => {
                    let dup = Segment {
                        marker: segs[i].marker,
                        data: segs[i].data.clone(),
                        len: None,
                    };
                    segs.insert(rng.below(n + 1), dup);
                }
                1 if segs[i].marker != 0xda => {
                    segs.remove(i);
                }
                _ => segs.swap(i, rng.below(n)),
            }
        }
        8 => {
            if let Some(s) = segs.iter_mut().find(|s| s.marker == 0xda && !s.data.is_empty()) {
                let k = rng.below(s.data.len());
                s.data[k] = *rng.pick(&[0u8, 1, 3, 4, 0x3f, 0x40, 0xff, 0x11]);
            }
        }
        9 => match rng.below(4) {
            0 => scan.truncate(rng.below(scan.len() + 1)),
            1 => {
                let at = rng.below(scan.len() + 1);
                let m = [0xff, *rng.pick(&[0xd0u8, 0xd3, 0xd7, 0x00, 0xff, 0xd9, 0xc4])];
                scan.splice(at..at, m);
            }
            2 => {
                if scan.ends_with(&[0xff, 0xd9]) {
                    scan.truncate(scan.len() - 2);
                }
            }
            _ => havoc(rng, scan, 4),
        },
        _ => {
            let data = match rng.below(3) {
                0 => [b"Exif\0\0".as_slice(), &rng.bytes(64)].concat(),
                1 => vec![0xaa; 65000],
                _ => {
                    let n = rng.range(0, 200);
                    rng.bytes(n)
                }
            };
            segs.insert(
                0,
                Segment {
                    marker: 0xe1,
                    data,
                    len: None,
                },
            );
        }
    }
}

pub fn generate(rng: &mut Rng) -> Input {
    let mut bytes = base(rng);
    for _ in 0..rng.range(1, 3) {
        if let Some((mut chunks, tail)) = png_chunks(&bytes) {
            mutate_png(rng, &mut chunks);
            bytes = png_bytes(&chunks, &tail);
        } else if let Some((mut segs, mut scan)) = jpeg_segments(&bytes) {
            mutate_jpeg(rng, &mut segs, &mut scan);
            bytes = jpeg_bytes(&segs, &scan);
        }
    }
    if rng.one_in(4) {
        havoc(rng, &mut bytes, 4);
    }
    Input::Bytes(bytes)
}

/// The size the header claims, when it can be found (PNG IHDR, JPEG SOF).
fn header_size(b: &[u8]) -> Option<(u32, u32)> {
    if b.len() >= 24 && b.starts_with(PNG_SIG) && &b[12..16] == b"IHDR" {
        let w = u32::from_be_bytes(b[16..20].try_into().ok()?);
        let h = u32::from_be_bytes(b[20..24].try_into().ok()?);
        return Some((w, h));
    }
    let (segs, _) = jpeg_segments(b)?;
    let s = segs.iter().find(|s| is_sof(s.marker) && s.data.len() >= 5)?;
    let h = u16::from_be_bytes([s.data[1], s.data[2]]);
    let w = u16::from_be_bytes([s.data[3], s.data[4]]);
    Some((u32::from(w), u32::from(h)))
}

/// `Ok(true)`: decoded; `Ok(false)`: refused with a one-line issue.
fn decode_checked(img: &EncodedImage, limits: &Limits) -> Result<bool, String> {
    match decode_image(img, limits) {
        Ok(rgb) => {
            note("image decoded", 1);
            let (w, h) = rgb.dimensions();
            if w > limits.max_width || h > limits.max_height {
                return Err(format!("decoded {w}×{h} over the limit {limits:?}"));
            }
            if limits.expected.is_some_and(|e| e != (w, h)) {
                return Err(format!("decoded {w}×{h}, expected {:?}", limits.expected));
            }
            Ok(true)
        }
        Err(issue) => {
            note("image refused", 1);
            one_line("decode issue", &issue.0).map(|()| false)
        }
    }
}

fn as_frame_of_a_recording(bytes: &[u8], (w, h): (u32, u32), pipeline: bool) -> Result<(), String> {
    let dir = work_dir().join("image-rec");
    std::fs::create_dir_all(dir.join("left")).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(dir.join("right")).map_err(|e| e.to_string())?;
    let json = format!("{{\"format\": \"stereo-recording/1\", \"image_width\": {w}, \"image_height\": {h}}}");
    std::fs::write(dir.join("recording.json"), json).map_err(|e| e.to_string())?;
    let csv = "frame,t_s,left,right,robot_x_mm,robot_y_mm,robot_z_mm\n0,0,left/0.png,right/0.jpg,1,2,3\n";
    std::fs::write(dir.join("frames.csv"), csv).map_err(|e| e.to_string())?;
    std::fs::write(dir.join("left/0.png"), bytes).map_err(|e| e.to_string())?;
    std::fs::write(dir.join("right/0.jpg"), bytes).map_err(|e| e.to_string())?;
    read_through(&dir)?;
    if pipeline {
        run_pipeline_on(&dir, stereoservo::config::AppConfig::default().stages())?;
    }
    Ok(())
}

pub fn execute(input: &Input) -> Result<(), String> {
    let bytes = input.bytes();
    let digest = input.digest();
    let sniffed = CompressedFormat::sniff(bytes);
    if sniffed.is_some() {
        reach(1);
    }
    let mut formats = match sniffed {
        Some(f) => vec![f],
        None => vec![CompressedFormat::Png, CompressedFormat::Jpeg],
    };
    if sniffed.is_some() && digest.is_multiple_of(4) {
        formats.push(match sniffed {
            Some(CompressedFormat::Png) => CompressedFormat::Jpeg,
            _ => CompressedFormat::Png,
        });
    }
    let claimed = header_size(bytes).unwrap_or((64, 48));
    let small = Limits {
        max_width: 32,
        max_height: 32,
        ..Limits::default()
    };
    let expected = Limits::for_size(claimed.0.clamp(1, 8192), claimed.1.clamp(1, 8192));
    // An image that really is near the 8192×8192 limit is legitimate and slow to decode
    // (tens of megapixels): decode it once, not once per limit, to keep within the time cap.
    let huge = u64::from(claimed.0) * u64::from(claimed.1) > 16 << 20;
    let limits = if huge {
        vec![expected, small]
    } else {
        vec![Limits::default(), expected, small]
    };
    for format in formats {
        let img = EncodedImage::Compressed {
            format,
            bytes: bytes.to_vec(),
            source: "fuzz image".into(),
        };
        for l in &limits {
            if decode_checked(&img, l)? {
                reach(2);
            }
        }
    }
    if bytes.len() >= 8 {
        let w = u32::from_le_bytes(bytes[0..4].try_into().expect("4 bytes")) % 256;
        let h = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes")) >> (digest % 32);
        let raw = EncodedImage::Rgb8 {
            width: w,
            height: h,
            pixels: bytes[8..].to_vec(),
            source: "fuzz raw image".into(),
        };
        decode_checked(&raw, &Limits::default())?;
    }
    if digest % 16 == 7 {
        as_frame_of_a_recording(bytes, claimed, digest % 64 == 7)?;
    }
    Ok(())
}
